"""Checkpoints, resume and Ctrl-C: a resumed fit equals an uninterrupted one, a
checkpoint of another problem is refused, an interrupt keeps the best iterate on disk."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dvr.io import load_transfer
from fit import cli as fit_cli
from fit.checkpoint import load_checkpoint
from fit.driver import fit
from fit.problem import FitProblem

R = 8

@pytest.fixture
def one_thread():
    """Dr.Jit on one thread: its float atomics then add in one order, so two runs of a
    fit are the same to the bit (on several threads the adjoint's sums differ by
    round-off, which Adam's and BFGS's trajectories amplify)."""
    import drjit as dr

    n = dr.thread_count()
    dr.set_thread_count(1)
    yield
    dr.set_thread_count(n)


@pytest.mark.parametrize("solver,n,k", [("lm", 30, 5), ("adam", 30, 11), ("bfgs", 30, 13)])
def test_resume_equals_uninterrupted(problem, tmp_path, one_thread, solver, n, k):
    full = fit(problem, solver, max_steps=n, run_dir=tmp_path / "a", progress=False)
    part = fit(problem, solver, max_steps=k, run_dir=tmp_path / "b", progress=False)
    assert part.iterations == k
    meta, arrays = load_checkpoint(tmp_path / "b" / "checkpoint.npz")
    assert meta["iteration"] == k and meta["n_state"] > 0
    rest = fit(problem, solver, max_steps=n, run_dir=tmp_path / "b", resume=True, progress=False)
    assert rest.resumed_from == k
    assert rest.iterations == full.iterations and len(rest.history) == full.iterations
    assert rest.status == full.status
    la = np.array([h["loss"] for h in full.history])
    lb = np.array([h["loss"] for h in rest.history])
    # one thread (the fixture): the resumed fit is the uninterrupted one, to round-off of
    # the checkpoint's float64 state
    assert np.allclose(la, lb, rtol=1e-9, atol=0), (la[-3:], lb[-3:])
    assert np.allclose(full.tf.absorption, rest.tf.absorption, rtol=1e-9, atol=0)


def test_resume_refuses_another_problem(problem, scene, tmp_path):
    fit(problem, "lm", max_steps=2, run_dir=tmp_path, progress=False)
    other = FitProblem.from_scene(scene, knots=R, heldout=2, smoothness=1e-3)
    with pytest.raises(ValueError, match="resume"):
        fit(other, "lm", max_steps=4, run_dir=tmp_path, resume=True, progress=False)
    with pytest.raises(FileNotFoundError):
        fit(problem, "lm", run_dir=tmp_path / "none", resume=True, progress=False)


# -- Ctrl-C ---------------------------------------------------------------------------
def test_interrupt_keeps_best_on_disk(tmp_path, cli_args, scene_file):
    sp = scene_file
    out = tmp_path / "run"
    seen = []

    def cb(info):
        seen.append(info["loss"])
        if info["iteration"] == 6:
            raise KeyboardInterrupt

    rc = fit_cli.run(cli_args(sp, out, heldout=2, no_images=True), callback=cb)
    assert rc == 130
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["iterations"] == 6
    assert m["final_loss"] == pytest.approx(min(seen), rel=1e-6)
    tf = load_transfer(out / "transfer.toml")
    meta, arrays = load_checkpoint(out / "checkpoint.npz")
    assert meta["best_iteration"] == m["best_iteration"]
    prob = fit_cli.build_problem(cli_args(sp, out, heldout=2))
    best = prob.z_to_tf(prob.params.z_of_y(arrays["y_best"], arrays["z_fixed"]))
    assert np.allclose(tf.absorption, best.absorption) and np.allclose(tf.emission, best.emission)
    # and it can be continued
    rc = fit_cli.run(cli_args(sp, out, heldout=2, no_images=True, resume=True, max_steps=10))
    assert rc == 0
    assert json.loads((out / "metrics.json").read_text())["resumed_from"] == 6
