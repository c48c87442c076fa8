"""The benchmark numbers in the docs are the committed JSON's, not typed by hand.

``docs/generated/bench_*.md`` (included by ``docs/benchmarks.md`` and ``docs/fitting.md``)
must be exactly what ``docs/figures/benchmarks.py`` makes of ``docs/generated/bench/*.json``
today; every JSON there is one line with the command that wrote it and the load average;
the benchmark pages (benchmarks, fitting, scaling) include every snippet and carry no hand-typed measurements in
their prose (a number followed by a unit of time, speed or quality)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GEN = ROOT / "docs" / "generated"
sys.path.insert(0, str(ROOT / "docs" / "figures"))

import benchmarks  # noqa: E402


def _data():
    return {p.stem: json.loads(p.read_text()) for p in sorted((GEN / "bench").glob("*.json"))}


def test_bench_json_is_one_line_with_its_command():
    files = sorted((GEN / "bench").glob("*.json"))
    assert files, "no benchmark JSON committed in docs/generated/bench (run bench/all.sh)"
    for p in files:
        lines = p.read_text().strip().splitlines()
        assert len(lines) == 1, f"{p.name}: {len(lines)} lines, expected one JSON line"
        d = json.loads(lines[0])
        assert d.get("command"), f"{p.name}: no 'command'"
        assert any(k.startswith("load_avg") for k in d) or "load_average" in (d.get("machine") or {}), p.name


def test_generated_tables_match_the_json():
    for name, text in benchmarks.tables(_data()).items():
        path = GEN / f"{name}.md"
        assert path.is_file(), f"{path} missing: run docs/figures/make.py --only bench"
        assert path.read_text() == text, (f"{path.name} is stale: rerun "
                                          "`.venv/bin/python docs/figures/make.py --only bench`")


MEASUREMENT = re.compile(r"\b\d+(?:\.\d+)?(?:\s?(?:s|ms|dB|MB|GB|it/s)(?![\w²])|×(?!\d))")


@pytest.mark.parametrize("page", ["benchmarks.md", "fitting.md", "scaling.md"])
def test_pages_quote_no_hand_typed_measurements(page):
    text = (ROOT / "docs" / page).read_text()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks: commands, not results
    hits = [m.group(0) for m in MEASUREMENT.finditer(text)]
    assert not hits, f"docs/{page} types measurements by hand: {hits} (generate them from JSON)"


def test_every_snippet_is_included():
    pages = "".join((ROOT / "docs" / p).read_text() for p in ("benchmarks.md", "fitting.md", "scaling.md"))
    for name in benchmarks.SNIPPETS:
        assert f'"generated/{name}.md"' in pages, f"{name}.md is included by no page"


def test_tuned_adam_defaults_are_the_tuning_result():
    from fit.runners import ADAM_TUNED

    best = json.loads((GEN / "bench" / "adam_tuning.json").read_text())["best"]
    assert (ADAM_TUNED["lr"], ADAM_TUNED["loss"]) == (best["lr"], best["loss"])
