"""The printed lines of the gradcheck and crosscheck tutorials still hold.

Method: as ``test_tutorial_fit.py`` (whose pair reader, runner and comparison this uses):
every ```` ```text ```` block of ``docs/tutorial_gradcheck.md`` and
``docs/tutorial_crosscheck.md`` is the output of the ```` ```bash ```` block before it; the
command is run on one Dr.Jit thread in a temporary folder that links ``scenes/``, and its
stdout and its ``[crosscheck]`` lines of stderr are compared with the page: the same words,
``pass``/``fail`` exactly, the numbers as ``test_tutorial_fit._number_problem`` holds them
(reals within 1 %, round-off level values — below 1e-4 — within a factor 3). Two things
are not compared: wall times (a number followed by ``s``, which depends on the machine and
its load) and the lines a ``…`` line of the page stands for (the progress of the Mitsuba
batches).

Each pair renders for tens of seconds (the crosscheck runs Mitsuba at 1024 spp), so they
are marked ``slow`` and run with ``DVR_TUTORIALS=all``; the comparison itself always runs.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import pytest
from test_tutorial_fit import ONE_THREAD, _compare, _pairs, _run

ROOT = Path(__file__).resolve().parents[2]
PAGES = ("tutorial_gradcheck.md", "tutorial_crosscheck.md")
RUN_ALL = os.environ.get("DVR_TUTORIALS", "") == "all"
TIME = re.compile(r"\b\d+(?:\.\d+)?(?= s\b)")

CASES = [(page, i) for page in PAGES
         for i in range(len(_pairs((ROOT / "docs" / page).read_text(encoding="utf-8"))))]


def compare(expected: str, printed: str) -> list[str]:
    """``test_tutorial_fit._compare`` with wall times masked and ``…`` lines of
    ``expected`` matching any number of printed lines."""
    exp = [ln for ln in TIME.sub("T", expected).splitlines() if ln.strip()]
    got = [ln for ln in TIME.sub("T", printed).splitlines() if ln.strip()]
    if "…" in exp:
        k = exp.index("…")
        head, tail = exp[:k], exp[k + 1:]
        if len(got) < len(head) + len(tail):
            return [f"{len(got)} lines printed, the page shows at least {len(head) + len(tail)}"]
        got = got[:len(head)] + (got[len(got) - len(tail):] if tail else [])
        exp = head + tail
    return _compare("\n".join(exp), "\n".join(got))


def _output(code: str, cwd: Path) -> str:
    out = []
    for line in code.splitlines():
        line = line.split(" #")[0].strip()
        if not line:
            continue
        argv = line.split()
        assert argv[0] == ".venv/bin/dvr", f"not a dvr command: {line}"
        p = _run([sys.executable, "-c", ONE_THREAD + "from dvr.cli import main; sys.exit(main())",
                  *argv[1:]], cwd)
        out += [ln for ln in p.stderr.splitlines() if ln.startswith("[crosscheck]")]
        out += p.stdout.splitlines()
    return "\n".join(out)


def test_the_pages_show_output_to_check():
    assert [p for p, _ in CASES] == list(PAGES), CASES  # one printed block per page


@pytest.mark.slow
@pytest.mark.parametrize("page, i", CASES, ids=[f"{p.removesuffix('.md')}-{i}" for p, i in CASES])
def test_printed_lines_still_hold(page, i, tmp_path):
    if not RUN_ALL:
        pytest.skip("slow tutorial step: DVR_TUTORIALS=all runs it")
    (tmp_path / "scenes").symlink_to(ROOT / "scenes")
    lang, code, expected = _pairs((ROOT / "docs" / page).read_text(encoding="utf-8"))[i]
    assert lang == "bash"
    problems = compare(expected, _output(code, tmp_path))
    assert not problems, f"docs/{page}, the output of\n{code}\n" + "\n".join(problems)


@pytest.mark.parametrize("expected, printed, holds", [
    ("[crosscheck] dvr: 4.41 s\n…\n[crosscheck] PASSED", "[crosscheck] dvr: 9.1 s\na\nb\n[crosscheck] PASSED", True),
    ("[crosscheck] dvr: 4.41 s\n…\n[crosscheck] PASSED", "[crosscheck] dvr: 9.1 s\n[crosscheck] FAILED", False),
    ("mean bias -8.494e-05 (SE 8.90e-05, -0.95 SE) of mean 0.8167", "mean bias -8.1e-05 (SE 8.93e-05, -0.95 SE) of mean 0.8168", True),
    ("of mean 0.8167", "of mean 0.8367", False),
    ("grad q  jax.grad float32  8.13e-07  7.34e-06  1.0000000  pass", "grad q  jax.grad float32  9e-07  5e-06  1.0000000  pass", True),
    ("grad q  jax.grad float32  8.13e-07  7.34e-06  1.0000000  pass", "grad q  jax.grad float32  8.13e-07  7.34e-06  1.0000000  FAIL", False),
])
def test_the_comparison_itself(expected, printed, holds):
    assert (not compare(expected, printed)) == holds
