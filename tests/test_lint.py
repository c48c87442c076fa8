"""``ruff check`` (the rules of ``pyproject.toml``: pyflakes and syntax errors) finds
nothing in the library, the tests, the benchmarks, the examples or the figure scripts."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_is_clean():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is not installed (it comes with the test extra: pip install -e .[test])"
    r = subprocess.run([ruff, "check", "dvr", "fit", "tests", "bench", "examples", "docs/figures"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
