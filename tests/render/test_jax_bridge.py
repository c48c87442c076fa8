"""The Dr.Jit renderer called from JAX (``dvr.jax``) against the JAX reference.

``jax_render_vjp``: ``jax.grad`` of a weighted image loss vs ``jax.grad`` through
``dvr.verify.reference.render_rays`` (float32, relative error ≤ 1e-4 of the largest entry).
``jax_render_jvp``: ``jax.jvp`` (one tangent: Dr.Jit forward mode) and ``jax.jacfwd``
(a batch of tangents: one Jacobian replay) vs the reference's, same tolerance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dvr
from dvr.jax import DrjitRenderer, jax_render_jvp, jax_render_vjp
from dvr.verify import reference


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(4)
    v = dvr.Volume(rng.random((6, 7, 8)), spacing=(1.0, 1.1, 0.9), value_range=(0.0, 1.0))
    R = 6
    q = rng.random((R, 3)).astype(np.float32)
    k = (rng.random(R) * 0.7).astype(np.float32)
    cams = dvr.orbit(2, v.center, 2.5 * v.diagonal, width=8, height_px=6, fov=30)
    r = DrjitRenderer(v, cams, R, dvr.RenderSettings(step=0.4, background=(0.1, 0.2, 0.3)))
    o, d = r.rays.origins.astype(np.float32), r.rays.directions.astype(np.float32)

    def ref(qq, kk):
        return reference.render_rays(jnp.asarray(v.normalized()), qq, kk, o, d, spacing=v.spacing,
                                     origin=v.origin, step_length=v.step_length(0.4),
                                     background=r.settings.background)
    W = jnp.asarray(rng.random((r.n, 4)), jnp.float32)
    return r, ref, q, k, W, rng


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))


def test_images_match_reference(setup):
    r, ref, q, k, W, _ = setup
    e = _rel(jax.jit(jax_render_vjp(r))(q, k), ref(q, k))
    print(f"\nbridge image vs reference: {e:.1e}")
    assert e < 5e-6


def test_grad_through_custom_vjp(setup):
    r, ref, q, k, W, _ = setup
    f = jax_render_vjp(r)
    before = r.counts.adjoint
    g = jax.jit(jax.grad(lambda a, b: jnp.sum(W * f(a, b)), argnums=(0, 1)))(q, k)
    g_ref = jax.grad(lambda a, b: jnp.sum(W * ref(a, b)), argnums=(0, 1))(q, k)
    eq, ek = _rel(g[0], g_ref[0]), _rel(g[1], g_ref[1])
    print(f"\ncustom_vjp grad vs reference: q {eq:.1e}, kappa {ek:.1e}")
    assert eq < 1e-4 and ek < 1e-4
    assert r.counts.adjoint == before + 1


def test_jvp_single_tangent_runs_forward_mode(setup):
    r, ref, q, k, W, rng = setup
    f = jax_render_jvp(r)
    tq = rng.standard_normal(q.shape).astype(np.float32)
    tk = rng.standard_normal(k.shape).astype(np.float32)
    before = (r.counts.jvp, r.counts.jacobian)
    _, dy = jax.jvp(f, (q, k), (tq, tk))
    _, dy_ref = jax.jvp(ref, (q, k), (tq, tk))
    e = _rel(dy, dy_ref)
    print(f"\ncustom_jvp single tangent vs reference jvp: {e:.1e}")
    assert e < 1e-4
    assert (r.counts.jvp, r.counts.jacobian) == (before[0] + 1, before[1])


def test_jacfwd_uses_one_jacobian_replay(setup):
    r, ref, q, k, W, _ = setup
    f = jax_render_jvp(r)
    before = r.counts.jacobian
    Jq, Jk = jax.jit(jax.jacfwd(f, argnums=(0, 1)))(q, k)
    Rq, Rk = jax.jacfwd(ref, argnums=(0, 1))(q, k)
    eq, ek = _rel(Jq, Rq), _rel(Jk, Rk)
    print(f"\njacfwd vs reference jacfwd: q {eq:.1e}, kappa {ek:.1e}")
    assert eq < 1e-4 and ek < 1e-4
    assert r.counts.jacobian == before + 1


def test_bad_shapes_are_rejected(setup):
    r, *_ = setup
    with pytest.raises(ValueError, match="DrjitRenderer.*emission/absorption"):
        r.render(np.zeros((3, 3)), np.zeros(3))
