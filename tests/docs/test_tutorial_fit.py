"""The printed lines of the fit tutorial (``docs/tutorial_fit.md``) still hold.

Method: the tutorial is read as a sequence of fenced blocks. Every ```` ```text ```` block
is the output of the nearest ```` ```bash ```` or ```` ```python ```` block before it; such a
pair is run as a user would — in one temporary folder that links ``scenes/`` (so the
``out/…`` paths of the tutorial land there), the pairs in the order of the page (later
commands read earlier runs' folders) — and its output is compared with the text block
line by line: the same words, and the same numbers (:func:`_number_problem`).

The runs are made deterministic: Dr.Jit on one thread (:data:`ONE_THREAD`; with several,
its float32 sums are accumulated in a thread-dependent order, which moves Adam's results by
a few per cent from run to run). The page shows such runs, and says that a run with
every thread may differ in the last digits. So the numbers can be held tight: integers
exactly (iteration counts of a fit that stalled or converged within 10 %, a change of
machine may move the stopping iteration), a PSNR within 0.2 dB, TF errors, losses and
other reals within 1 % — except at float32 round-off, where the digits are noise: a PSNR
above 90 dB, a TF error below 1e-2, a loss below 1e-8 and any real below 1e-4 only need
to stay there (within a factor 3). The expected values are only in the tutorial, so a
change of the code or of the page without the other fails here; the tutorial's Adam line
of an older version (49.42 dB, loss 0.003058, κ 0.0592) fails against today's run
(:func:`test_the_comparison_itself`).

``dvr fit`` runs get ``--no-progress`` (the bar is on stderr and is not part of what is
compared); of their output, stdout and the ``[fit]`` line of stderr are compared (the
``[fit]`` line first, as on a terminal), of a Python block stdout.

By default only the first :data:`CHEAP` pairs run (the first synthetic fit and the block
that reads its ``metrics.json``: about a minute on 2 cores, nearly all of it the fit);
the others are marked ``slow`` and need ``DVR_TUTORIAL_FIT=all`` (several minutes: every
fit of the page, the Adam baseline included).
"""

from __future__ import annotations

import math
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "tutorial_fit.md"

#: pairs run by default (in page order); the others need DVR_TUTORIAL_FIT=all
CHEAP = 2
RUN_ALL = os.environ.get("DVR_TUTORIAL_FIT", "") == "all"

FENCE = re.compile(r"^```(\w*)\n(.*?)^```\s*$", re.S | re.M)
NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
TOKEN = re.compile(r"\[[^\]]*\]|[^\s,()]+")


def _pairs(text: str) -> list[tuple[str, str, str]]:
    """``(language, code, expected output)`` of every text block and the code block
    before it, in page order."""
    pairs, last = [], None
    for m in FENCE.finditer(text):
        lang, body = m.group(1), m.group(2)
        if lang in ("bash", "python"):
            last = (lang, body)
        elif lang == "text" and last is not None:
            pairs.append((last[0], last[1], body))
            last = None
    return pairs


PAIRS = _pairs(PAGE.read_text(encoding="utf-8"))


def _dvr() -> str:
    exe = Path(sys.executable).parent / "dvr"
    return str(exe) if exe.is_file() else shutil.which("dvr") or "dvr"


def _tokens(line: str) -> list[str]:
    return TOKEN.findall(line)


def _is_number(tok: str) -> bool:
    return NUMBER.fullmatch(tok) is not None


def _number_problem(e: str, a: str, prev: str, nxt: str) -> str | None:
    """Why the printed number ``a`` does not hold the tutorial's ``e`` (None: it does);
    ``prev``: the token before it, ``nxt``: the two after it (they say what it is: module
    docstring)."""
    x, y = float(e), float(a)

    def rel(tol):
        return x == y or (x != 0 and abs(y - x) <= tol * abs(x))

    def round_off(lim):  # both at float32 round-off: within a factor 3 of each other
        return abs(x) < lim and abs(y) < lim and (x == y or (x * y > 0 and abs(math.log(y / x)) <= math.log(3)))

    first = nxt.split()[0] if nxt.split() else ""
    if first.startswith("iteration"):
        ok = x == y if "max_steps" in nxt else abs(y - x) <= 0.1 * x
        what = "iterations differ"
    elif first == "dB":
        ok = abs(y - x) <= 0.2 or (x > 90 and y > 90)
        what = "PSNRs differ by more than 0.2 dB"
    elif prev in ("κ", "q"):
        ok = rel(0.01) or round_off(1e-2)
        what = "TF errors differ by more than 1 %"
    elif prev == "loss":
        ok = rel(0.01) or round_off(1e-8)
        what = "losses differ by more than 1 %"
    elif re.fullmatch(r"[-+]?\d+", e):
        ok, what = x == y, "integers differ"
    else:
        ok = rel(0.01) or round_off(1e-4)
        what = "values differ by more than 1 %"
    return None if ok else f"{what}: tutorial {e}, now {a}"


def _compare(expected: str, actual: str) -> list[str]:
    """Problems of the printed ``actual`` against the tutorial's ``expected``."""
    exp = [ln for ln in expected.splitlines() if ln.strip()]
    act = [ln for ln in actual.splitlines() if ln.strip()]
    if len(exp) != len(act):
        return [f"{len(act)} lines printed, the tutorial shows {len(exp)}"]
    problems = []
    for e_line, a_line in zip(exp, act, strict=True):
        et, at = _tokens(e_line), _tokens(a_line)
        if len(et) != len(at) or any(_is_number(x) != _is_number(y) for x, y in zip(et, at, strict=True)):
            problems.append(f"line differs:\n  tutorial: {e_line}\n  now:      {a_line}")
            continue
        for i, (x, y) in enumerate(zip(et, at, strict=True)):
            if not _is_number(x):
                why = None if x == y else f"{x!r} is now {y!r}"
            else:
                nxt = " ".join(et[i + 1:i + 3])  # "iterations (max_steps)" tells a capped run
                why = _number_problem(x, y, et[i - 1] if i else "", nxt)
            if why:
                problems.append(f"{why}\n  tutorial: {e_line}\n  now:      {a_line}")
    return problems


#: Dr.Jit on one thread before anything runs: deterministic sums (module docstring)
ONE_THREAD = "import sys, dvr, drjit; drjit.set_thread_count(1)\n"


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONUNBUFFERED="1")
    p = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, (f"{shlex.join(args)} exited with {p.returncode}:\n"
                               f"{p.stdout[-2000:]}\n{p.stderr[-4000:]}")
    return p


def _output(lang: str, code: str, cwd: Path) -> str:
    """What the block prints, as the tutorial shows it."""
    if lang == "python":
        return _run([sys.executable, "-c", ONE_THREAD + code], cwd).stdout
    out = []
    for line in code.splitlines():
        line = line.split(" #")[0].strip()
        if not line:
            continue
        argv = shlex.split(line)
        assert argv[0] == ".venv/bin/dvr", f"not a dvr command: {line}"
        argv = ([sys.executable, "-c", ONE_THREAD + "from dvr.cli import main; sys.exit(main())", *argv[1:]]
                + (["--no-progress"] if argv[1] == "fit" else []))
        p = _run(argv, cwd)
        out += [ln for ln in p.stderr.splitlines() if ln.startswith("[fit]")]
        out += p.stdout.splitlines()
    return "\n".join(out)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Runs the pairs in page order in one folder, each once."""
    cwd = tmp_path_factory.mktemp("tutorial_fit")
    (cwd / "scenes").symlink_to(ROOT / "scenes")
    done: dict[int, str] = {}

    def output(i: int) -> str:
        for j in range(i + 1):
            if j not in done:
                done[j] = _output(PAIRS[j][0], PAIRS[j][1], cwd)
        return done[i]

    return output


def test_the_tutorial_shows_output_to_check():
    assert len(PAIRS) >= CHEAP, "docs/tutorial_fit.md lost its ```text output blocks"
    lang, code, expected = PAIRS[0]
    assert lang == "bash" and "dvr fit scenes/analytic.toml" in code and "[fit]" in expected
    assert PAIRS[1][0] == "python" and "metrics.json" in PAIRS[1][1]


def _id(i: int) -> str:
    lang, code, _ = PAIRS[i]
    if lang == "python":
        return f"{i}-python"
    return f"{i}-" + " ".join(ln.removeprefix(".venv/bin/") for ln in code.split("\n") if ln.strip())[:70]


@pytest.mark.parametrize("i", [pytest.param(i, marks=[pytest.mark.slow] if i >= CHEAP else [])
                               for i in range(len(PAIRS))], ids=_id)
def test_printed_lines_still_hold(session, i):
    if i >= CHEAP and not RUN_ALL:
        pytest.skip("slow tutorial step: DVR_TUTORIAL_FIT=all runs it")
    lang, code, expected = PAIRS[i]
    problems = _compare(expected, session(i))
    assert not problems, f"docs/tutorial_fit.md, the output of\n{code}\n" + "\n".join(problems)


@pytest.mark.parametrize("expected, printed, holds", [
    ("[fit] lm: 40 iterations (stalled), loss 2.671e-09, held-out PSNR 99.09 dB, TF error κ 0.00157 q 0.00129",
     "[fit] lm: 43 iterations (stalled), loss 3.1e-09, held-out PSNR 97.5 dB, TF error κ 0.0009 q 0.0009", True),
    ("[fit] lm: 40 iterations (stalled), loss 2.671e-09",
     "[fit] lm: 60 iterations (stalled), loss 2.671e-09", False),
    ("[fit] lm: 40 iterations (stalled), loss 2.671e-09",
     "[fit] lm: 40 iterations (converged), loss 2.671e-09", False),
    ("[fit] lm: 4 iterations (max_steps), loss 1.337e-05", "[fit] lm: 5 iterations (max_steps), loss 1.337e-05", False),
    ("held-out PSNR 49.33 dB", "held-out PSNR 49.21 dB", True),
    ("held-out PSNR 99.1 dB", "held-out PSNR 95.9 dB", True),
    ("held-out PSNR 38.79 dB", "held-out PSNR 39.1 dB", False),
    ("held-out PSNR 118.6 dB", "held-out PSNR 123.2 dB", True),
    ("TF error κ 0.108 q 0.0883", "TF error κ 0.1085 q 0.0881", True),
    ("TF error κ 0.108 q 0.0883", "TF error κ 0.112 q 0.0883", False),
    ("TF error κ 3e-06 q 2.7e-06", "TF error κ 5e-06 q 9e-07", True),
    ("unobserved knots [55, 56, 57]", "unobserved knots [55, 56]", False),
    ("256 unknowns; 8 training views", "255 unknowns; 8 training views", False),
    ("out/fit", "out/fit", True),
    # the Adam line of an older tutorial against a run of today's code: stale
    ("[fit] adam: 200 iterations (max_steps), loss 0.003058, held-out PSNR 49.42 dB, TF error κ 0.0592 q 0.0434",
     "[fit] adam: 200 iterations (max_steps), loss 0.003141, held-out PSNR 48.55 dB, TF error κ 0.0574 q 0.051", False),
])
def test_the_comparison_itself(expected, printed, holds):
    assert (not _compare(expected, printed)) == holds
