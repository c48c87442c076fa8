"""The replayed adjoint (``RenderOp.backward``), the forward-mode pass and the Jacobian
replay, each checked against independent oracles.

Method. For each case (a small config: scene, TF, camera, thresholds) and the scalar loss
``L = Σ W ⊙ image`` with fixed random weights W:

1. float64 central differences of the float64 primal (``ε = 1e-6``, the primal's
   relative error is ~1e-15, so the difference quotient is good to ~1e-9) against the
   float64 replay adjoint, on TF knots and on voxels;
2. Dr.Jit's own reverse-mode AD through the symbolic loop (``render_rays_autodiff``, which
   stores the trajectory) against the replay, in float32;
3. forward mode (``dr.forward``) against the reverse gradient along random directions;
4. the Jacobian replay against the reverse gradient (``J^T W``).

Scores are relative to the largest gradient entry, ``|a − b| / max|b|``, with a mean and
a max threshold, as Mitsuba's AD integrator tests do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import drjit as dr
import numpy as np
import pytest

import dvr
from dvr.march import types
from dvr.render import Rays, render_rays, render_rays_autodiff


@dataclass
class Case:
    name: str
    data: np.ndarray
    emission: np.ndarray
    absorption: np.ndarray
    cameras: list
    step: float = 0.37
    background: tuple = (0.2, 0.3, 0.4)
    spacing: tuple = (1.0, 1.2, 0.9)
    fd_voxels: bool = True  # False where samples sit on TF kinks
    fd_max: float = 1e-6
    ad_max: float = 2e-5
    extra: dict = field(default_factory=dict)

    @property
    def volume(self):
        return dvr.Volume(self.data, spacing=self.spacing, value_range=(0.0, 1.0))


def _cases():
    rng = np.random.default_rng(7)
    R = 6
    data = rng.random((6, 7, 8))
    q = rng.random((R, 3))
    k = rng.random(R) * 0.8
    v = dvr.Volume(data, spacing=(1.0, 1.2, 0.9), value_range=(0.0, 1.0))
    c = tuple(v.center)
    # Wide field of view: the corner rays miss the box.
    outside = dvr.Camera((c[0] + 14, c[1] + 3, c[2] + 2), c, width=7, height_px=6, fov=70)
    inside = dvr.Camera(tuple(v.center + 0.31), (0.0, 0.0, 0.0), width=5, height_px=4, fov=80)
    cases = [
        Case("outside_with_misses", data, q, k, [outside]),
        Case("camera_inside", data, q, k, [inside]),
        # Near-opaque: κ up to 40 per unit, T_end ~ 1e-30 through the volume.
        Case("near_opaque", data, q, k * 50, [outside], step=0.2),
        # κ → 0: every step uses the series branch of w and ∂w/∂κ.
        Case("kappa_to_zero", data, q, k * 1e-5, [outside]),
    ]
    # Samples exactly on knots: voxel values k/(R−1), an orthographic camera down −z with
    # pixel centres on voxel centres, unit spacing and unit steps: the midpoints are voxel
    # centres, so every sample has s = s_k exactly (the segment rule picks k, f = 0).
    nz, ny, nx = 5, 4, 3
    # Interior knots only: at s = 0 and s = 1 the clamp adds a second kink where
    # AD's tie-breaking of min/max and the segment rule legitimately differ.
    on = rng.integers(1, R - 1, size=(nz, ny, nx)) / (R - 1)
    cam = dvr.Camera((nx / 2, ny / 2, nz + 3.0), (nx / 2, ny / 2, 0.0), up=(0, 1, 0),
                     width=nx, height_px=ny, projection="orthographic", height=float(ny))
    cases.append(Case("samples_on_knots", on, q, k, [cam], step=1.0, spacing=(1, 1, 1),
                      fd_voxels=False))
    return cases


CASES = _cases()


def _loss(m, case, st, rays, W, grid, q, k, autodiff=False):
    render = render_rays_autodiff if autodiff else render_rays
    out = render(case.volume, q, k, rays, st, grid=grid)
    return dr.sum(dr.sum(out * m.Array4f(*W.T)))


def _grads(case, double, autodiff=False, seed=0):
    m = types(double)
    v = case.volume
    rays = Rays.from_cameras(case.cameras, v)
    st = dvr.RenderSettings(step=case.step, background=case.background, double=double)
    W = np.random.default_rng(seed).random((rays.count, 4))
    g = m.Float(v.normalized().ravel())
    q = m.Float(case.emission.ravel())
    k = m.Float(case.absorption)
    dr.enable_grad(g, q, k)
    L = _loss(m, case, st, rays, W, g, q, k, autodiff)
    dr.backward(L)
    return (g.grad.numpy(), q.grad.numpy(), k.grad.numpy()), (m, st, rays, W)


def _score(a, b):
    scale = max(np.abs(b).max(), 1e-30)
    err = np.abs(a - b) / scale
    return float(err.mean()), float(err.max())


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_replay_vs_float64_central_differences(case):
    (gg, gq, gk), (m, st, rays, W) = _grads(case, double=True)
    v = case.volume
    s0 = v.normalized().ravel().astype(np.float64)
    q0, k0 = case.emission.ravel().astype(np.float64), case.absorption.astype(np.float64)
    eps = 1e-6

    def L(s, q, k):
        with dr.suspend_grad():
            return _loss(m, case, st, rays, W, m.Float(s), m.Float(q), m.Float(k))[0]

    def fd(vec, put):
        out = np.empty(vec.size)
        for i in range(vec.size):
            e = np.zeros(vec.size)
            e[i] = eps
            out[i] = (put(vec + e) - put(vec - e)) / (2 * eps)
        return out

    fk = fd(k0, lambda x: L(s0, q0, x))
    fq = fd(q0, lambda x: L(s0, x, k0))
    mk, xk = _score(gk, fk)
    mq, xq = _score(gq, fq)
    print(f"\n[{case.name}] float64 replay vs central differences: "
          f"kappa mean/max {mk:.1e}/{xk:.1e}, q mean/max {mq:.1e}/{xq:.1e}", end="")
    assert xk < case.fd_max and xq < case.fd_max
    if case.fd_voxels:
        idx = np.random.default_rng(1).choice(s0.size, 24, replace=False)
        fg = np.array([(L(s0 + eps * np.eye(1, s0.size, i)[0], q0, k0)
                        - L(s0 - eps * np.eye(1, s0.size, i)[0], q0, k0)) / (2 * eps) for i in idx])
        mg, xg = _score(gg[idx], fg)
        print(f", voxels mean/max {mg:.1e}/{xg:.1e}", end="")
        assert xg < 1e3 * case.fd_max  # voxel FD may straddle a TF kink: 1e-3 of the max
        assert mg < case.fd_max * 10


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_replay_vs_autodiff_through_loop(case):
    replay, _ = _grads(case, double=False)
    ad, _ = _grads(case, double=False, autodiff=True)
    for name, a, b in zip(("voxels", "q", "kappa"), replay, ad):
        mean, mx = _score(a, b)
        print(f"\n[{case.name}] replay vs Dr.Jit AD through the loop ({name}): mean {mean:.1e} max {mx:.1e}",
              end="")
        assert mx < case.ad_max and mean < case.ad_max / 10


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_forward_mode_matches_reverse(case):
    (gg, gq, gk), (m, st, rays, W) = _grads(case, double=False)
    rng = np.random.default_rng(3)
    v = case.volume
    for _ in range(2):
        dg, dq, dk = (rng.standard_normal(n) for n in (gg.size, gq.size, gk.size))
        g = m.Float(v.normalized().ravel())
        q = m.Float(case.emission.ravel())
        k = m.Float(case.absorption)
        dr.enable_grad(g, q, k)
        L = _loss(m, case, st, rays, W, g, q, k)
        dr.set_grad(g, m.Float(dg))
        dr.set_grad(q, m.Float(dq))
        dr.set_grad(k, m.Float(dk))
        dr.forward_to(L)
        jvp = float(dr.grad(L)[0])
        ref = float(gg @ dg + gq @ dq + gk @ dk)
        scale = np.abs(gg) @ np.abs(dg) + np.abs(gq) @ np.abs(dq) + np.abs(gk) @ np.abs(dk)
        rel = abs(jvp - ref) / scale
        print(f"\n[{case.name}] forward vs reverse directional derivative: rel {rel:.1e}", end="")
        assert rel < 1e-5


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_jacobian_replay_matches_reverse(case):
    from dvr.jax import DrjitRenderer

    (_, gq, gk), (m, st, rays, W) = _grads(case, double=False)
    r = DrjitRenderer(case.volume, case.cameras, len(case.absorption),
                      dvr.RenderSettings(step=case.step, background=case.background))
    img, Jq, Jk = r.jacobian(case.emission, case.absorption)
    ref = r.render(case.emission, case.absorption)
    assert np.abs(img - ref).max() <= 1e-6 * max(1.0, np.abs(ref).max())
    jq = np.einsum("nc,nk->kc", W[:, :3], Jq).ravel()
    jk = np.einsum("nc,nkc->k", W, Jk)
    mq, xq = _score(jq, gq)
    mk, xk = _score(jk, gk)
    print(f"\n[{case.name}] Jacobian replay vs reverse: q max {xq:.1e}, kappa max {xk:.1e}", end="")
    assert xq < 1e-5 and xk < 1e-5
