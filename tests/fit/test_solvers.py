"""The solvers recover the TF of the tiny scene (``tests/fit/conftest.py``).

Stated tolerances (histogram-weighted relative L2 TF error, ``fit.metrics.tf_error``):
LM and GN without the prior recover the TF exactly up to float32 round-off (< 1e-4);
with the default prior (λ from the evidence) LM stays within 1e-3; BFGS (first-order curvature from
gradients only) stalls early (< 0.3, held-out PSNR > 35 dB); Adam (DiffDVR protocol, 200
iterations, L1 + 0.4 × RGB smoothness, random start) only has to reduce its loss and get
κ within 0.5 (its prior and parametrisation bias the TF), the tuned Adam to cut its
loss five-fold within its time budget. The three Jacobian paths and LM-JAX take the same
steps; the compressed normal equations are the Gauss–Newton model of the full residuals."""

from __future__ import annotations

import numpy as np
import pytest

from fit.driver import fit
from fit.model import DrjitModel

@pytest.mark.parametrize("solver", ["lm", "gn"])
def test_second_order_recovers_exactly(exact_problem, solver, tf_err):
    problem = exact_problem
    res = fit(problem, solver, progress=False)
    e = tf_err(res, problem)
    assert e["kappa"] < 1e-4 and e["q"] < 1e-4, e
    assert res.status in ("converged", "stalled")
    assert res.history[-1]["heldout_psnr"] > 80
    # one primal render + one Jacobian replay per iteration, nothing else
    assert res.renderer_calls["jacobian"] == res.iterations
    assert res.renderer_calls["adjoint"] == 0 and res.renderer_calls["jvp"] == 0


def test_lm_with_default_prior(problem, tf_err):
    assert problem.smoothness == "auto"  # the evidence chooses λ
    res = fit(problem, "lm", progress=False)
    e = tf_err(res, problem)
    assert e["kappa"] < 1e-3 and e["q"] < 1e-3, e


def test_bfgs_recovers_roughly(problem, tf_err):
    res = fit(problem, "bfgs", max_steps=400, progress=False)
    e = tf_err(res, problem)
    assert e["kappa"] < 0.3 and e["q"] < 0.3, e
    assert res.history[-1]["heldout_psnr"] > 35
    assert res.renderer_calls["adjoint"] > 0


def test_adam_baseline_descends(problem, tf_err):
    res = fit(problem, "adam", seed=3, progress=False)
    assert res.iterations == 200 and res.options["adam_lr"] == 0.8
    losses = [h["loss"] for h in res.history]
    assert losses[-1] < 0.5 * losses[0]
    assert tf_err(res, problem)["kappa"] < 0.5
    # DiffDVR's parametrisation: q = colour_scale · c · κ with the colour c in [0, 1]
    scale = float(np.max(problem.targets[..., :3]))
    k = res.tf.absorption
    c = res.tf.emission[k > 1e-6] / (scale * k[k > 1e-6, None])
    assert c.size and np.all(c <= 1 + 1e-5) and np.all(c >= 0)
    again = fit(problem, "adam", seed=3, max_steps=5, progress=False)
    assert np.allclose([h["loss"] for h in again.history], losses[:5], rtol=1e-4)  # seeded


def test_tuned_adam_runs_to_its_time_budget(problem):
    """The tuned Adam: the problem's parametrisation, the flat start (the same first loss
    as LM's), its own learning rate and loss, stopped by the time budget."""
    from fit.runners import ADAM_TUNED

    res = fit(problem, "adam_tuned", time_budget=3.0, progress=False, trace_heldout=False)
    assert res.status == "time_budget" and res.iterations > 20
    assert res.options["adam_lr"] == ADAM_TUNED["lr"]
    losses = [h["loss"] for h in res.history]
    assert losses[-1] < 0.2 * losses[0]
    if ADAM_TUNED["loss"] == "l2":  # the problem's own loss L (no prior) at the flat start
        m = DrjitModel(problem, problem.start_z("flat"))
        r = m.raw_residuals(problem.params.y_of(problem.start_z("flat")))
        L0 = 0.5 * float(np.sum(r.astype(np.float64) ** 2)) / problem.n_residuals + problem.miss_loss()
        assert np.isclose(losses[0], L0, rtol=1e-4)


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


def test_reference_blocks_match_drjit_blocks(problem):
    """LM-JAX's evaluator (JAX reference, jacfwd over 2R tangents, padded blocks) builds the
    normal-equation sums of the Dr.Jit replay: the same Gram matrix to float32 round-off."""
    from fit.model import LocalBlocks, NormalBlocks
    from fit.reference_blocks import ReferenceBlocks

    z = problem.params.flat_z() + 0.3 * np.random.default_rng(1).standard_normal((problem.knots, 4))
    q, k = problem.params.qk(z)
    ref = ReferenceBlocks(problem, block_rays=300)  # several blocks, the last one padded
    assert ref.n_blocks > 1 and ref.n_blocks * 300 > ref.n
    a = sum(LocalBlocks(problem).normal_blocks(q, k), NormalBlocks.zeros(problem.knots))
    b = sum(ref.normal_blocks(q, k), NormalBlocks.zeros(problem.knots))
    Ha, ga, sa = a.theta_system()
    Hb, gb, sb = b.theta_system()
    assert np.allclose(Hb, Ha, rtol=2e-5, atol=2e-6 * np.abs(Ha).max())  # measured 2e-7
    assert np.allclose(gb, ga, rtol=2e-5, atol=2e-6 * np.abs(ga).max())
    assert np.isclose(sb, sa, rtol=1e-6)
    assert np.allclose(ref.images(q, k), LocalBlocks(problem).images(q, k), atol=1e-5)
