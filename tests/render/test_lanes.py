"""The balanced lane order (``dvr.march.lane_order``): a permutation that changes nothing
but the speed — the image to the bit, reverse- and forward-mode gradients to 1e-4
(float32 atomics summing ~25 600 rays in another order; a wrong permutation of ∂L/∂RGBA
or of the tangent gives O(1) differences) — on a view large enough to use it."""

from __future__ import annotations

from pathlib import Path

import importlib

import drjit as dr
import numpy as np
import pytest

import dvr
from dvr.march import lane_order, types
from dvr.render import render_rays

be = importlib.import_module("dvr.march.backend")  # the module (dvr.march.backend is also a function)


def test_lane_order_is_a_permutation_of_whole_chunks():
    m = types()
    n = 3 * be.LLVM_WORK_UNIT + 1000
    order = lane_order(n, m)
    if dr.thread_count() < 2:
        assert order is None
        return
    assert np.array_equal(np.sort(order), np.arange(n))
    # chunks stay contiguous, and unit u starts with chunk u
    assert np.all(np.diff(order[:be.LANE_CHUNK]) == 1) and order[0] == 0
    assert order[be.LANE_CHUNK] == 4 * be.LANE_CHUNK  # 4 units: unit 0 deals chunks 0, 4, 8, ...
    assert lane_order(be.LLVM_WORK_UNIT, m) is None  # one unit: nothing to balance


def _setup(size=160):
    sc = dvr.load_scene(Path(__file__).resolve().parents[2] / "scenes" / "analytic.toml")
    return sc, sc.cameras[0].with_size(size, size)


@pytest.mark.skipif(dr.thread_count() < 2, reason="the lane order is used on several threads only")
def test_permuted_lanes_change_nothing_but_speed(monkeypatch):
    sc, cam = _setup()
    m = types()
    tf = sc.transfer
    rng = np.random.default_rng(0)
    w = rng.random((cam.pixels, 4)).astype(np.float32)
    tq = rng.standard_normal(tf.emission.size).astype(np.float32)
    tk = rng.standard_normal(tf.absorption.size).astype(np.float32)

    def run():
        rays = dvr.Rays.from_cameras([cam], sc.volume)  # fresh: the lane order is cached per Rays
        q, k = m.Float(tf.emission.ravel().astype(np.float32)), m.Float(tf.absorption.astype(np.float32))
        dr.enable_grad(q, k)
        out = render_rays(sc.volume, q, k, rays, sc.settings)
        W = m.Array4f(*w.T)
        dr.backward(dr.sum(dr.sum(out * W)))
        img = np.stack([c.numpy() for c in out], 1)
        gq, gk = q.grad.numpy(), k.grad.numpy()
        q2, k2 = m.Float(tf.emission.ravel().astype(np.float32)), m.Float(tf.absorption.astype(np.float32))
        dr.enable_grad(q2, k2)
        out2 = render_rays(sc.volume, q2, k2, rays, sc.settings)
        dr.set_grad(q2, m.Float(tq))
        dr.set_grad(k2, m.Float(tk))
        dr.forward_to(out2)
        jv = np.stack([c.numpy() for c in dr.grad(out2)], 1)
        return img, gq, gk, jv, be.lanes_for(rays, m)[1]

    img, gq, gk, jv, lanes = run()
    assert lanes is not None  # 25 600 rays on >= 2 threads: permuted
    monkeypatch.setattr(be, "lane_order", lambda n, m: None)
    img0, gq0, gk0, jv0, lanes0 = run()
    assert lanes0 is None
    assert img.any() and np.array_equal(img, img0)
    np.testing.assert_allclose(gq, gq0, rtol=1e-4, atol=1e-6 * np.abs(gq0).max())
    np.testing.assert_allclose(gk, gk0, rtol=1e-4, atol=1e-6 * np.abs(gk0).max())
    np.testing.assert_allclose(jv, jv0, rtol=1e-4, atol=1e-6 * np.abs(jv0).max())
