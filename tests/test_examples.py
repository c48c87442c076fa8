"""The scripts of ``examples/`` (the page *Inverse rendering from Python*) run as written,
and print what the page shows.

Each script checks its own result with ``assert`` (a gradient against a central
difference, a loss that falls, recovered knots within 5 %), so a zero exit status means
the example is right, not only that it ran. Each runs in a fresh interpreter from the
repository root, as a reader would run it. Its stdout is then compared with the
```` ```text ```` block under the script's include on the page: the same words, the same
integers, and every real number within a few units of the last digit the page shows
(:func:`same_printout`) — Dr.Jit's float32 sums are accumulated in a thread-dependent
order, which moves the last digits, not more.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
PAGE = ROOT / "docs" / "inverse_rendering.md"
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")

#: how many units of the page's last printed digit a real number may move
LAST_DIGITS = 30


def page_output(name: str) -> str:
    """The ```` ```text ```` block after the include of ``examples/NAME`` on the page."""
    text = PAGE.read_text(encoding="utf-8")
    m = re.search(r'--8<-- "examples/' + re.escape(name) + r'"\n```\n(.*?)```text\n(.*?)```',
                  text, re.S)
    assert m and "--8<--" not in m.group(1), f"docs/inverse_rendering.md shows no output for {name}"
    return m.group(2)


def _unit(tok: str) -> float:
    """One unit of the last digit of ``tok`` (``"2.452e-04"`` → 1e-7)."""
    mant, _, exp = tok.lower().partition("e")
    dec = len(mant.split(".")[1]) if "." in mant else 0
    return 10.0 ** (int(exp or 0) - dec)


def same_printout(expected: str, printed: str) -> list[str]:
    """Problems of ``printed`` against the page's ``expected`` (empty: it holds)."""
    exp = [ln for ln in expected.splitlines() if ln.strip()]
    got = [ln for ln in printed.splitlines() if ln.strip()]
    if len(exp) != len(got):
        return [f"{len(got)} lines printed, the page shows {len(exp)}"]
    out = []
    for e, g in zip(exp, got, strict=True):
        if NUMBER.sub("#", e) != NUMBER.sub("#", g):
            out.append(f"the words differ:\n  page: {e}\n  now:  {g}")
            continue
        for x, y in zip(NUMBER.findall(e), NUMBER.findall(g), strict=True):
            integer = re.fullmatch(r"[-+]?\d+", x) is not None
            ok = x == y if integer else abs(float(x) - float(y)) <= LAST_DIGITS * _unit(x)
            if not ok:
                out.append(f"{x} is now {y}:\n  page: {e}\n  now:  {g}")
    return out


def test_every_example_is_on_the_page():
    page = PAGE.read_text(encoding="utf-8")
    assert len(EXAMPLES) >= 4
    for p in EXAMPLES:
        assert f'--8<-- "examples/{p.name}"' in page, p.name
        assert page_output(p.name).strip()


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(script):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True,
                       env=env, timeout=600)
    assert r.returncode == 0, f"{script.name} failed:\n{(r.stdout + r.stderr)[-3000:]}"
    problems = same_printout(page_output(script.name), r.stdout)
    assert not problems, (f"{script.name} no longer prints what docs/inverse_rendering.md "
                          "shows:\n" + "\n".join(problems))


@pytest.mark.parametrize("expected, printed, holds", [
    ("loss 2.452e-04 of 54 knots", "loss 2.452e-04 of 54 knots", True),
    ("loss 2.452e-04 of 54 knots", "loss 2.460e-04 of 54 knots", True),   # 8 units of 1e-7
    ("loss 2.452e-04 of 54 knots", "loss 2.502e-04 of 54 knots", False),  # 2 %: stale
    ("loss 2.452e-04 of 54 knots", "loss 2.452e-04 of 55 knots", False),
    ("error 0.0344 of max", "error 0.0352 of max", True),
    ("error 0.0344 of max", "error 0.0392 of max", False),
    ("|JAX - Dr.Jit| = 0.00e+00", "|JAX - Dr.Jit| = 3.00e-07", True),
    ("a\nb 1", "a", False),
    ("shapes (64, 3)", "shapes (64, 4)", False),
])
def test_the_comparison_itself(expected, printed, holds):
    assert (not same_printout(expected, printed)) == holds
