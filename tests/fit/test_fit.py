"""Transfer-function fitting (``fit``): recovery, checkpoints, bad targets, Ctrl-C.

A tiny synthetic scene (24³ Gaussian-blob volume, 4 views of 24², a skin-and-bone TF on
R = 8 knots, 2 held-out views) keeps the whole file well under two minutes. Stated
tolerances (histogram-weighted relative L2 TF error, ``fit.metrics.tf_error``):

- LM and GN without the smoothness prior recover the TF exactly up to float32 round-off:
  error < 1e-4; with the default tie-breaker prior (λ = 1e-12) LM stays within 1e-3;
- BFGS (first-order curvature from gradients only) stalls early: error < 0.3, and the
  held-out PSNR must reach 35 dB;
- Adam (the DiffDVR baseline, 200 iterations, L1 + 0.4 × RGB smoothness prior, random
  start) only has to reduce its loss and get κ within 0.2 (its prior biases q).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from dvr.io import load_transfer, read_exr, scene_from_dict, write_exr
from fit import cli as fit_cli
from fit.checkpoint import load_checkpoint
from fit.driver import fit
from fit.metrics import psnr, ssim, tf_error
from fit.model import DrjitModel
from fit.problem import FitProblem
from fit.sampling import sample_histogram
from fit.targets import load_targets

R = 8

SCENE = {
    "volume": {"analytic": "gaussian_blobs", "shape": [24, 24, 24], "range": [0.0, 1.0]},
    "transfer": {
        "points": [0.0, 0.1, 0.3, 0.45, 0.6, 1.0],
        "absorption": [0.0, 0.0, 0.08, 0.0, 0.4, 0.6],
        "emission": [[0, 0, 0], [0, 0, 0], [0.08, 0.06, 0.04], [0, 0, 0], [0.4, 0.38, 0.35],
                     [0.6, 0.6, 0.58]],
        "knots": R,
    },
    "render": {"width": 24, "height": 24, "step": 0.5},
    "views": {"kind": "orbit", "count": 4, "distance": 1.3, "elevation": 20.0},
}


def _scene_file(tmp_path) -> Path:
    import tomli_w

    p = tmp_path / "tiny.toml"
    p.write_bytes(tomli_w.dumps(SCENE).encode())
    return p


@pytest.fixture(scope="module")
def scene():
    return scene_from_dict(SCENE)


@pytest.fixture(scope="module")
def problem(scene):
    return FitProblem.from_scene(scene, knots=R, heldout=2)


@pytest.fixture(scope="module")
def exact_problem(scene):
    return FitProblem.from_scene(scene, knots=R, heldout=2, smoothness=0.0)


def _err(res, problem):
    return tf_error(res.tf, problem.true_tf, problem.hist_counts, problem.hist_edges)


def _args(scene_path, out, **kw):
    p = argparse.ArgumentParser()
    fit_cli.add_arguments(p)
    argv = [str(scene_path), "--out", str(out), "--knots", str(R), "--no-progress"]
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        argv += [flag] if v is True else [flag, str(v)]
    return p.parse_args(argv)


# -- recovery -------------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["lm", "gn"])
def test_second_order_recovers_exactly(exact_problem, solver):
    problem = exact_problem
    res = fit(problem, solver, progress=False)
    e = _err(res, problem)
    assert e["kappa"] < 1e-4 and e["q"] < 1e-4, e
    assert res.status in ("converged", "stalled")
    assert res.history[-1]["heldout_psnr"] > 80
    # one primal render + one Jacobian replay per iteration, nothing else
    assert res.renderer_calls["jacobian"] == res.iterations
    assert res.renderer_calls["adjoint"] == 0 and res.renderer_calls["jvp"] == 0


def test_lm_with_default_prior(problem):
    assert problem.smoothness == 1e-12
    res = fit(problem, "lm", progress=False)
    e = _err(res, problem)
    assert e["kappa"] < 1e-3 and e["q"] < 1e-3, e


def test_bfgs_recovers_roughly(problem):
    res = fit(problem, "bfgs", max_steps=400, progress=False)
    e = _err(res, problem)
    assert e["kappa"] < 0.3 and e["q"] < 0.3, e
    assert res.history[-1]["heldout_psnr"] > 35
    assert res.renderer_calls["adjoint"] > 0


def test_adam_baseline_descends(problem):
    res = fit(problem, "adam", seed=3, progress=False)
    assert res.iterations == 200
    losses = [h["loss"] for h in res.history]
    assert losses[-1] < 0.5 * losses[0]
    assert _err(res, problem)["kappa"] < 0.2
    again = fit(problem, "adam", seed=3, max_steps=5, progress=False)
    assert np.allclose([h["loss"] for h in again.history], losses[:5], rtol=1e-4)  # seeded


def test_jacobian_paths_agree(problem):
    """compressed / full / bridge Jacobians give the same LM iterates."""
    runs = {j: fit(problem, "lm", max_steps=4, jacobian=j, progress=False, trace_heldout=False)
            for j in ("compressed", "full", "bridge")}
    ref = np.array([h["loss"] for h in runs["compressed"].history])
    for j in ("full", "bridge"):
        assert np.allclose([h["loss"] for h in runs[j].history], ref, rtol=1e-3), j


def test_compressed_model_is_the_gauss_newton_model(problem):
    z = problem.params.flat_z()
    y = problem.params.y_of(z).astype(np.float32) + 0.2 * np.random.default_rng(0).standard_normal(
        problem.n_params).astype(np.float32)
    mc, mf = DrjitModel(problem, z, "compressed"), DrjitModel(problem, z, "full")
    rc, Jc = mc.compressed(y)
    r, JT = mf.residual_full(y).astype(np.float64), mf.jacobian_T(y).astype(np.float64)
    assert np.isclose(np.linalg.norm(rc), np.linalg.norm(r), rtol=1e-5)
    for seed in range(3):
        d = np.random.default_rng(seed).standard_normal(problem.n_params) * 0.05
        assert np.isclose(np.linalg.norm(Jc @ d + rc), np.linalg.norm(JT.T @ d + r), rtol=1e-5)
    # the full Jacobian against central differences of the residual
    j = 5
    h = 1e-2
    e = np.zeros(problem.n_params, np.float32)
    e[j] = h
    fd = (mf.residual_full(y + e).astype(np.float64) - mf.residual_full(y - e)) / (2 * h)
    assert np.allclose(fd, JT[j], atol=2e-3 * np.abs(JT[j]).max())


def test_lm_jax_matches_lm(problem):
    a = fit(problem, "lm", max_steps=3, progress=False, trace_heldout=False)
    b = fit(problem, "lm_jax", max_steps=3, progress=False, trace_heldout=False)
    assert np.allclose([h["loss"] for h in a.history], [h["loss"] for h in b.history], rtol=1e-3)


def test_histogram_counts_marcher_samples(problem):
    """Knot weights of the NumPy sample pass = Σ_rays ∂RGB/∂q_k / Δ at κ = 0 (T = 1, every
    sample counted with its hat weight and length δ ≈ Δ)."""
    from dvr.jax import DrjitRenderer

    r = DrjitRenderer(problem.volume, problem.cameras, R, problem.settings)
    _, Jq, _ = r.jacobian(np.full((R, 3), 1.0), np.zeros(R))
    path = Jq.sum(axis=0) / problem.step_length
    assert np.allclose(path, problem.knot_weight, rtol=0.03, atol=3.0)
    counts, edges, _ = sample_histogram(problem.volume, problem.rays, problem.step_length, bins=16)
    assert counts.sum() == problem.hist_counts.sum() and edges.shape == (17,)


# -- metrics --------------------------------------------------------------------------
def test_psnr_ssim():
    rng = np.random.default_rng(1)
    a = rng.random((2, 20, 20, 4)).astype(np.float32)
    assert psnr(a, a) == float("inf") and ssim(a, a) == pytest.approx(1.0)
    b = a.copy()
    b[..., :3] += 0.01
    assert psnr(b, a, peak=1.0) == pytest.approx(40.0, abs=1e-3)
    noisy = a + 0.1 * rng.standard_normal(a.shape).astype(np.float32)
    assert 0 < ssim(noisy, a) < ssim(0.5 * (noisy + a), a) < 1
    assert ssim(b, a) == pytest.approx(ssim(a, b), rel=1e-6)


# -- checkpoints ----------------------------------------------------------------------
@pytest.mark.parametrize("solver,n,k", [("lm", 30, 5), ("adam", 30, 11), ("bfgs", 30, 13)])
def test_resume_equals_uninterrupted(problem, tmp_path, solver, n, k):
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
    # Dr.Jit's float32 scatter order is not deterministic: equal up to round-off
    assert np.allclose(la, lb, rtol=1e-3, atol=1e-12), (la[-3:], lb[-3:])
    assert np.allclose(full.tf.absorption, rest.tf.absorption, rtol=1e-3, atol=1e-6)


def test_resume_refuses_another_problem(problem, scene, tmp_path):
    fit(problem, "lm", max_steps=2, run_dir=tmp_path, progress=False)
    other = FitProblem.from_scene(scene, knots=R, heldout=2, smoothness=1e-3)
    with pytest.raises(ValueError, match="resume"):
        fit(other, "lm", max_steps=4, run_dir=tmp_path, resume=True, progress=False)
    with pytest.raises(FileNotFoundError):
        fit(problem, "lm", run_dir=tmp_path / "none", resume=True, progress=False)


# -- Ctrl-C ---------------------------------------------------------------------------
def test_interrupt_keeps_best_on_disk(tmp_path):
    sp = _scene_file(tmp_path)
    out = tmp_path / "run"
    seen = []

    def cb(info):
        seen.append(info["loss"])
        if info["iteration"] == 6:
            raise KeyboardInterrupt

    rc = fit_cli.run(_args(sp, out, heldout=2, no_images=True), callback=cb)
    assert rc == 130
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["iterations"] == 6
    assert m["final_loss"] == pytest.approx(min(seen), rel=1e-6)
    tf = load_transfer(out / "transfer.toml")
    meta, arrays = load_checkpoint(out / "checkpoint.npz")
    assert meta["best_iteration"] == m["best_iteration"]
    prob = fit_cli.build_problem(_args(sp, out, heldout=2))
    best = prob.z_to_tf(prob.params.z_of_y(arrays["y_best"], arrays["z_fixed"]))
    assert np.allclose(tf.absorption, best.absorption) and np.allclose(tf.emission, best.emission)
    # and it can be continued
    rc = fit_cli.run(_args(sp, out, heldout=2, no_images=True, resume=True, max_steps=10))
    assert rc == 0
    assert json.loads((out / "metrics.json").read_text())["resumed_from"] == 6


# -- the command line and bad targets --------------------------------------------------
def test_cli_synthetic_then_targets(tmp_path):
    sp = _scene_file(tmp_path)
    out = tmp_path / "syn"
    assert fit_cli.run(_args(sp, out, heldout=2, max_steps=60)) == 0
    for f in ("transfer.toml", "metrics.json", "fit_tf.png", "fit_loss.png", "checkpoint.npz",
              "views/train_000.png", "views/heldout_001.png", "fitted/view_003.exr",
              "targets/view_000.exr"):
        assert (out / f).is_file(), f
    m = json.loads((out / "metrics.json").read_text())
    assert m["tf_error"]["kappa"] < 1e-3 and m["heldout"]["psnr"] > 60 and m["train"]["ssim"] > 0.999
    assert set(m["renderer_calls"]) == {"forward", "adjoint", "jvp", "jacobian"}
    assert len(m["trace"]) == m["iterations"]
    # refit from the written targets: the scene TF is only a start point now
    out2 = tmp_path / "tg"
    assert fit_cli.run(_args(sp, out2, targets=out / "targets", init="scene", max_steps=3,
                             no_images=True)) == 0
    m2 = json.loads((out2 / "metrics.json").read_text())
    assert m2["tf_error"] is None and m2["problem"]["views"] == 2 and m2["heldout"]["views"] == 2
    assert m2["heldout"]["psnr"] > 60  # started at the truth


def _targets(tmp_path, n=4, size=(24, 24), channels=4):
    d = tmp_path / "tg"
    d.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        write_exr(d / f"view_{i:03d}.exr", np.full(size + (channels,), 0.1, np.float32))
    return d


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if any rendering or sampling starts."""
    import fit.problem as fp

    def boom(*a, **k):
        raise AssertionError("work started before the targets were validated")

    monkeypatch.setattr(fp, "sample_histogram", boom)
    monkeypatch.setattr(fp, "render", boom)


def test_bad_targets_rejected_before_work(tmp_path, no_work):
    sp = _scene_file(tmp_path)
    out = tmp_path / "run"
    cases = []
    d = _targets(tmp_path, n=3)  # one view short
    cases.append((d, FileNotFoundError, "view_003.exr"))
    d = _targets(tmp_path / "b", n=5)  # one too many
    cases.append((d, ValueError, "exactly 4 target views"))
    d = _targets(tmp_path / "c", size=(20, 24))
    cases.append((d, ValueError, r"\(height, width\) = \(24, 24\)"))
    d = _targets(tmp_path / "d", channels=3)
    cases.append((d, ValueError, "RGBA"))
    d = _targets(tmp_path / "e")
    img = read_exr(d / "view_002.exr")
    img[5, 7, 1] = np.nan
    write_exr_nan = tmp_path / "e" / "tg" / "view_002.exr"
    _write_raw_exr(write_exr_nan, img)
    cases.append((d, ValueError, "NaN"))
    cases.append((tmp_path / "missing", FileNotFoundError, "existing directory"))
    for d, exc, msg in cases:
        with pytest.raises(exc, match=msg) as ei:
            fit_cli.run(_args(sp, out, targets=d))
        assert "load_targets()" in str(ei.value)
    assert not out.exists()


def _write_raw_exr(path, img):
    """write_exr refuses NaN; write one anyway with OpenEXR directly."""
    import OpenEXR

    ch = {c: np.ascontiguousarray(img[:, :, i]) for i, c in enumerate("RGBA")}
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 ch).write(str(path))


def test_bad_arrays_rejected(scene):
    good = np.zeros((4, 24, 24, 4), np.float32)
    with pytest.raises(ValueError, match="4 images"):
        FitProblem.from_scene(scene, targets=good[:3], knots=R)
    bad = good.copy()
    bad[1, 0, 0, 3] = np.inf
    with pytest.raises(ValueError, match="NaN/inf"):
        FitProblem.from_scene(scene, targets=bad, knots=R)
    with pytest.raises(ValueError, match="heldout"):
        FitProblem.from_scene(scene, targets=good, knots=R, heldout=4)
    tgt = load_targets  # noqa: F841 - public API is importable
