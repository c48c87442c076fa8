"""Ctrl-C twice at random moments: ``dvr fit`` exits with 130 and a complete report, every
time (issue 14, item 3).

Each run starts ``dvr fit`` in a subprocess (as a user's shell does) on a small synthetic
scene with a fit that cannot finish on its own (tolerances 0, a large ``--max-steps``),
waits for the first checkpoint (the fit is under way), then sends SIGINT after a random
delay and a second one after another random delay: the second one lands anywhere, inside
a Dr.Jit loop in a ``jax.pure_callback``, in the solver, in the checkpoint writer, or in
the report writer after the fit stopped. Every run must exit with 130 and leave a run
folder whose ``metrics.json`` parses and says ``interrupted``, whose ``transfer.toml``
loads with the fitted knot count, with every plot and page of the report (and, in every
other run, its images) and no staging folder. Two runs go at a time; the seeds are
fixed, so a failure can be rerun.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import tomli_w

from dvr.io import load_transfer

RUNS = 8 if os.environ.get("DVR_LONG") == "1" else 4  # CI's budget: 4 (DVR_LONG=1: 8)
SOLVERS = ("bfgs", "lm", "adam", "bfgs", "lm", "bfgs", "adam", "lm")

SCENE = {
    "volume": {"analytic": "gaussian_blobs", "shape": [20, 20, 20], "range": [0.0, 1.0]},
    "transfer": {"points": [0.0, 0.3, 0.6, 1.0], "absorption": [0.0, 0.08, 0.4, 0.6],
                 "emission": [[0, 0, 0], [0.08, 0.06, 0.04], [0.4, 0.38, 0.35], [0.6, 0.6, 0.58]],
                 "knots": 6},
    "render": {"width": 32, "height": 32, "step": 0.25},
    "views": {"kind": "orbit", "count": 3, "distance": 1.3, "elevation": 20.0},
}


def _one(k: int, scene: Path, root: Path) -> str | None:
    """Run k; None when it kept the promise, else what went wrong."""
    rng = random.Random(1000 + k)
    out = root / f"run_{k}"
    cmd = [sys.executable, "-c", "import sys; from dvr.cli import main; sys.exit(main())",
           "fit", str(scene), "--out", str(out), "--solver", SOLVERS[k % len(SOLVERS)],
           "--knots", "6", "--heldout", "1", "--max-steps", "100000", "--rtol", "0",
           "--atol", "0", "--time-budget", "60", "--no-progress"] + (["--no-images"] if k % 2 else [])
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (out / "checkpoint.npz").exists() and p.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.01)
    d1, d2 = rng.uniform(0.0, 0.8), rng.uniform(0.0, 0.6)
    time.sleep(d1)
    p.send_signal(signal.SIGINT)
    time.sleep(d2)
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        p.kill()
        return f"run {k}: did not stop within 90 s of the second Ctrl-C"
    where = f"run {k} ({SOLVERS[k % len(SOLVERS)]}, Ctrl-C after {d1:.2f} s and {d2:.2f} s more)"
    tail = " | ".join(err.strip().splitlines()[-3:])
    if p.returncode != 130:
        return f"{where}: exit status {p.returncode}, expected 130: {tail}"
    try:
        m = json.loads((out / "metrics.json").read_text())
        tf = load_transfer(out / "transfer.toml")
    except (OSError, ValueError) as e:
        return f"{where}: no complete result ({e}): {tail}"
    if m.get("status") != "interrupted" or tf.knots != 6:
        return f"{where}: status {m.get('status')!r}, {tf.knots} knots: {tail}"
    want = ["fit_tf.png", "fit_loss.png", "report.html", "checkpoint.npz"]
    if not k % 2:  # every other run writes the images too (the report's longest part)
        want += ["views/train_002.png", "views/heldout_000.png", "fitted/view_002.exr",
                 "targets/view_002.exr"]
    missing = [f for f in want if not (out / f).is_file()]
    leftovers = [e.name for e in out.iterdir() if e.name.startswith(".")]
    if missing or leftovers:
        return f"{where}: missing {missing}, left over {leftovers}: {tail}"
    return None


def test_two_ctrl_c_at_random_moments_always_write_the_result(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_bytes(tomli_w.dumps(SCENE).encode())
    with ThreadPoolExecutor(max_workers=2) as pool:
        problems = [r for r in pool.map(lambda k: _one(k, scene, tmp_path), range(RUNS)) if r]
    assert not problems, "\n".join(problems)
