"""Checks of ``dvr.modes.preintegration`` (pre-integrated transfer functions).

Method: the table against closed forms (constant TF; τ of a linear κ) and against an
independent NumPy integration with 4096 sub-steps; the render mode against EA at a fine
step (smooth TF) and on a field that is linear along the rays (where pre-integration is
exact for any step); the TF-knot gradient (two chained CustomOps: table and render)
against float64 central differences; and the point of it all, fewer steps for the same
error on a sharp TF. Run ``pytest -s`` to see the figures.
"""

import drjit as dr
import numpy as np

import dvr
from dvr.analytic import blob_transfer, blob_volume, ortho_view, sharp_transfer
from dvr.march import types
from dvr.model import Rays, RenderSettings
from dvr.modes import render_mode
from dvr.modes.preintegration import (error_curve, preintegrate, render_preintegrated_rays,
                                      steps_for_error)


def rmse(a, b) -> float:
    """RMS difference of the RGB channels of two images."""
    return float(np.sqrt(np.mean((np.asarray(a)[..., :3] - np.asarray(b)[..., :3]) ** 2)))


def test_constant_tf_table_is_the_closed_form():
    """Constant q, κ: C = q·(1 − e^{−κΔ})/κ, α = 1 − e^{−κΔ} for every (s_f, s_b)."""
    q, k, D = np.array([0.2, 0.5, 0.7]), 0.8, 1.7
    tab = preintegrate(dvr.TransferFunction.constant(q, k, knots=5), D, resolution=9)
    err = max(np.abs(tab[..., :3] - q * (-np.expm1(-k * D)) / k).max(),
              np.abs(tab[..., 3] + np.expm1(-k * D)).max())
    print(f"constant TF table: max error {err:.1e}")
    assert tab.shape == (9, 9, 4) and err < 1e-12


def test_linear_absorption_has_exact_optical_depth():
    """κ(s) = 2s (one knot segment), s linear over the segment: the midpoint rule is exact,
    τ = Δ·(κ(s_f) + κ(s_b))/2."""
    tf = dvr.TransferFunction(np.zeros((2, 3)), np.array([0.0, 2.0]))
    D, n = 0.6, 11
    tab = preintegrate(tf, D, resolution=n, samples=7)
    s = np.linspace(0, 1, n)
    tau = D * (s[:, None] + s[None, :])
    err = np.abs(-np.log1p(-tab[..., 3]) - tau).max()
    print(f"linear κ: max |τ − exact| {err:.1e}")
    assert err < 1e-12


def test_table_matches_fine_numpy_integration():
    """A random 12-knot TF: the 64-sub-step table vs a NumPy front-to-back integration
    with 4096 sub-steps of the same segment (error of the 64-point midpoint rule)."""
    rng = np.random.default_rng(4)
    tf = dvr.TransferFunction(rng.random((12, 3)), 2 * rng.random(12))
    D, n = 0.8, 17
    tab = preintegrate(tf, D, resolution=n)
    s = np.linspace(0, 1, n)
    N = 4096
    u = (np.arange(N) + 0.5) / N
    worst = 0.0
    for a in range(0, n, 4):
        for b in range(0, n, 3):
            ss = s[a] + (s[b] - s[a]) * u
            k, q = tf.absorption_at(ss), tf.emission_at(ss)
            d = D / N
            T = np.exp(-np.concatenate([[0.0], np.cumsum(k * d)[:-1]]))
            C = np.sum(q * (T * (-np.expm1(-k * d)) / k)[:, None], axis=0)
            alpha = -np.expm1(-np.sum(k * d))
            worst = max(worst, np.abs(tab[a, b, :3] - C).max(), abs(tab[a, b, 3] - alpha))
    print(f"table vs 4096-sub-step NumPy integration: max error {worst:.2e}")
    assert worst < 4e-4  # the 64-point midpoint rule on a 12-knot TF, Δ = 0.8, κ ≤ 2


def test_preintegrated_mode_agrees_with_ea():
    vol = blob_volume(16, size=16.0)
    tf = blob_transfer()
    cam = ortho_view(vol, size=16)
    ref = render_mode("ea", vol, tf, cam, step=1 / 32)[0]
    err = rmse(render_mode("preintegrated", vol, tf, cam, step=0.5)[0], ref)
    errj = rmse(render_mode("preintegrated", vol, tf, cam, step=0.5, jitter_seed=3)[0], ref)
    print(f"pre-integrated vs EA (smooth TF, step 0.5): RMSE {err:.2e}, jittered {errj:.2e}")
    assert err < 2e-4 and errj < 2e-4


def test_preintegration_is_exact_where_s_is_linear_along_the_ray():
    """s = x/L (a ramp; trilinear reproduces it away from the outer half voxels) seen
    along +x: s is linear on every step, so a step of 4 voxels is as good as EA at 1/64
    (up to the table's bilinear interpolation and the 64-point rule), while plain EA at
    the same step misses the sharp peaks."""
    n = 32
    x = (np.arange(n) + 0.5) / n
    data = np.broadcast_to(x[None, None, :], (8, 8, n)).astype(np.float32)
    vol = dvr.Volume(data, value_range=(0.5 / n, 1 - 0.5 / n))
    tf = sharp_transfer()
    cam = dvr.Camera((-10.0, 4.0, 4.0), (16.0, 4.0, 4.0), width=4, height_px=4,
                     projection="orthographic", height=6.0)
    ref = render_mode("ea", vol, tf, cam, step=1 / 64)[0]
    pre = rmse(render_mode("preintegrated", vol, tf, cam, step=4.0)[0], ref)
    plain = rmse(render_mode("ea", vol, tf, cam, step=4.0)[0], ref)
    print(f"linear s: pre-integrated step 4 RMSE {pre:.2e}, plain EA step 4 {plain:.2e} "
          f"(pixel value {ref[0, 0, :3]})")
    assert pre < 1e-3 * ref[..., :3].max() and plain > 30 * pre


def test_preintegrated_tf_gradient_matches_finite_differences():
    """∂(Σ w·RGBA)/∂knots through PreintTableOp → PreintRenderOp, float64, jittered
    rays (so the first and last steps are both directly integrated), h = 1e-6."""
    vol = blob_volume(8, size=8.0)
    R = 5
    rng = np.random.default_rng(12)
    q0, k0 = rng.random(3 * R) * 0.3, rng.random(R) * 0.5
    cam = ortho_view(vol, azimuth=-50, elevation=14, size=5)
    m = types(True)
    rays = Rays.from_cameras([cam], vol, jitter_seed=9)
    st = RenderSettings(step=0.8, background=(0.2, 0.1, 0.3), double=True)
    W = rng.random((rays.count, 4))

    def loss(out):
        return dr.sum(out.x * m.Float(W[:, 0]) + out.y * m.Float(W[:, 1])
                      + out.z * m.Float(W[:, 2]) + out.w * m.Float(W[:, 3]))

    kw = dict(resolution=17, samples=12)
    e, a = m.Float(q0), m.Float(k0)
    dr.enable_grad(e, a)
    dr.backward(loss(render_preintegrated_rays(vol, e, a, rays, st, **kw)))
    ad = np.concatenate([dr.grad(e).numpy(), dr.grad(a).numpy()])
    x0 = np.concatenate([q0, k0])
    h, fd = 1e-6, np.zeros_like(x0)
    with dr.suspend_grad():
        for j in range(x0.size):
            xp, xm = x0.copy(), x0.copy()
            xp[j] += h
            xm[j] -= h
            fp = loss(render_preintegrated_rays(vol, m.Float(xp[:3 * R]), m.Float(xp[3 * R:]),
                                                rays, st, **kw))[0]
            fm = loss(render_preintegrated_rays(vol, m.Float(xm[:3 * R]), m.Float(xm[3 * R:]),
                                                rays, st, **kw))[0]
            fd[j] = (fp - fm) / (2 * h)
    err = np.abs(ad - fd).max() / np.abs(fd).max()
    print(f"pre-integrated TF gradient: reverse vs FD max rel. error {err:.2e}")
    assert err < 1e-7


def test_fewer_steps_for_the_same_error_on_a_sharp_tf():
    """The sharp TF (two one-knot-wide κ peaks) on the 24³ blob: steps per ray needed for
    an RGB RMSE of 1e-3 (and 3e-3) against EA at step 1/64, plain vs pre-integrated."""
    curve = error_curve()
    print("steps/ray  plain      pre-integrated")
    for n, a, b in zip(curve["steps_per_ray"], curve["plain"], curve["preintegrated"]):
        print(f"{n:8.0f}  {a:.3e}  {b:.3e}")
    for target in (3e-3, 1e-3):
        n_plain = steps_for_error(curve, "plain", target)
        n_pre = steps_for_error(curve, "preintegrated", target)
        print(f"target {target:g}: plain {n_plain:.0f} steps, pre-integrated {n_pre:.0f} "
              f"steps, ratio {n_plain / n_pre:.2f}")
        assert n_plain >= 2 * n_pre
