"""The scripts of ``examples/`` (the page *Inverse rendering from Python*) run as written.

Each script checks its own result with ``assert`` (a gradient against a central
difference, a loss that falls, recovered knots within 5 %), so a zero exit status means
the example is right, not only that it ran. Each runs in a fresh interpreter from the
repository root, as a reader would run it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


def test_every_example_is_on_the_page():
    page = (ROOT / "docs" / "inverse_rendering.md").read_text(encoding="utf-8")
    assert len(EXAMPLES) >= 4
    for p in EXAMPLES:
        assert f'--8<-- "examples/{p.name}"' in page, p.name


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(script):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True,
                       env=env, timeout=600)
    assert r.returncode == 0, f"{script.name} failed:\n{(r.stdout + r.stderr)[-3000:]}"
    print(r.stdout)
