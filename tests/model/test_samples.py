"""Where the steps sit on a ray: ``RenderSettings.samples = "midpoints" | "vtk"``.

``"vtk"`` puts dvr's steps of Δ around the samples ``t_in + k·Δ`` (k = 1 … max(⌊L/Δ⌋, 1)) of
VTK's GPU ray caster. Checked: the moved intervals against the closed form, a closed form
for a constant κ (n·Δ of absorption where "midpoints" integrates L), the Dr.Jit renderer
against the independent JAX reference, gradients against the reference's, the scene key
(read, written back, errors) and the jitter ban.
"""

from __future__ import annotations

import numpy as np
import pytest

import dvr
from dvr.io.scene import scene_from_dict
from dvr.verify import reference as ref


def _volume(box="points"):
    rng = np.random.default_rng(5)
    data = rng.random((7, 8, 9)).astype(np.float32)
    return dvr.Volume(data, spacing=(0.6, 0.5, 0.7), origin=(0.2, 0.1, -0.3), box=box)


def test_placed_intervals():
    v = _volume()
    mid = v.center
    o = np.array([[-10.0, mid[1], mid[2]], [-10.0, 50.0, 50.0], [mid[0] + 2.25, mid[1], mid[2]]])
    d = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    rays = dvr.Rays(o, d, v)
    L = rays.segment_lengths
    step = 0.35
    p = rays.placed("vtk", step)
    n = max(np.floor(L[0] / step), 1)
    assert p.t_start[0] == pytest.approx(rays.t_start[0] + step / 2, abs=1e-12)
    assert p.t_far[0] - p.t_start[0] == pytest.approx(n * step, abs=1e-12)
    assert not p.hit[1] and p.t_far[1] == p.t_start[1]  # a miss stays a miss
    assert L[2] < step and p.t_far[2] - p.t_start[2] == pytest.approx(step)  # one sample at least
    assert rays.placed("midpoints", step) is rays
    with pytest.raises(ValueError, match="Rays.placed.*samples"):
        rays.placed("center", step)
    jit = dvr.Rays(o, d, v, np.full(3, 0.3))
    with pytest.raises(ValueError, match="jitter"):
        jit.placed("vtk", step)


def test_constant_kappa_closed_form():
    """κ constant: VTK's n samples absorb n·Δ·κ, dvr's midpoints the whole length L·κ."""
    data = np.ones((4, 5, 6), np.float32)
    v = dvr.Volume(data, spacing=(0.5, 0.5, 0.5), value_range=(0.0, 1.0), box="points")
    tf = dvr.TransferFunction(np.zeros((2, 3)), np.array([0.7, 0.7]))
    mid = v.center
    cam = dvr.Camera((-10.0, mid[1], mid[2]), tuple(mid), (0.0, 0.0, 1.0), width=1, height_px=1,
                     projection="orthographic", height=1e-6)
    L = 5 * 0.5
    for step in (0.3, 0.45, 0.7):
        dl = step * 0.5
        n = np.floor(L / dl)
        for samples, length in (("midpoints", L), ("vtk", n * dl)):
            img = dvr.render(v, tf, cam, dvr.RenderSettings(step=step, samples=samples))
            assert 1 - float(img[0, 0, 3]) == pytest.approx(np.exp(-0.7 * length), rel=3e-6), (step, samples)


@pytest.mark.parametrize("box", ["cells", "points"])
def test_drjit_matches_reference(box):
    v = _volume(box)
    rng = np.random.default_rng(9)
    R = 8
    tf = dvr.TransferFunction(rng.random((R, 3)) * 2, rng.random(R) * 1.5)
    cams = dvr.orbit(3, tuple(v.center), 3 * v.diagonal, elevation=25.0, width=12, height_px=10,
                     fov=25.0)
    st = dvr.RenderSettings(step=0.3, samples="vtk")
    for cam in cams:
        a = dvr.render(v, tf, cam, st)
        b = ref.render(v, tf, cam, step=0.3, samples="vtk")
        c = ref.render(v, tf, cam, step=0.3)
        np.testing.assert_allclose(a, b, rtol=0, atol=3e-5 * max(1.0, float(np.abs(b).max())))
        assert np.abs(b - c).max() > 1e-3  # the placements differ: the test can tell them apart


def test_gradient_matches_reference():
    """The replayed adjoint of the "vtk" placement (``dvr.jax.DrjitRenderer.vjp``, float32)
    against ``jax.grad`` through the reference: relative error ≤ 1e-4 of the largest entry
    (the "midpoints" gradient differs from it by far more, checked)."""
    import jax
    import jax.numpy as jnp

    from dvr.jax import DrjitRenderer

    v = _volume("points")
    rng = np.random.default_rng(2)
    R = 6
    q0 = rng.random((R, 3)).astype(np.float32)
    k0 = (rng.random(R) * 1.2).astype(np.float32)
    cams = dvr.orbit(2, tuple(v.center), 3 * v.diagonal, elevation=20.0, width=8, height_px=8, fov=25.0)
    r = DrjitRenderer(v, cams, R, dvr.RenderSettings(step=0.4, samples="vtk"))
    o, d = r.rays.origins.astype(np.float32), r.rays.directions.astype(np.float32)
    w = rng.random((r.n, 4)).astype(np.float32)
    gq, gk = r.vjp(q0, k0, w)

    def grads(samples):
        def loss(q, k):
            img = ref.render_rays(jnp.asarray(v.normalized()), q, k, o, d, spacing=v.spacing,
                                  origin=v.origin, step_length=v.step_length(0.4), box="points",
                                  samples=samples)
            return jnp.sum(img * w)
        return jax.grad(loss, argnums=(0, 1))(jnp.asarray(q0), jnp.asarray(k0))

    def rel(a, b):
        return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())

    rq, rk = grads("vtk")
    assert rel(gq, rq) < 1e-4 and rel(gk, rk) < 1e-4
    mq, mk = grads("midpoints")
    assert max(rel(mq, rq), rel(mk, rk)) > 1e-2


def test_scene_key():
    doc = {"volume": {"analytic": "sphere", "shape": [8, 8, 8], "box": "points"},
           "transfer": {"emission": [[0, 0, 0], [1, 1, 1]], "absorption": [0, 1]},
           "render": {"width": 4, "height": 4, "samples": "vtk"},
           "views": {"count": 2}}
    sc = scene_from_dict(doc)
    assert sc.settings.samples == "vtk"
    assert sc.to_dict()["render"]["samples"] == "vtk"
    assert scene_from_dict(sc.to_dict()).settings.samples == "vtk"
    doc["render"]["samples"] = "centres"
    with pytest.raises(ValueError, match=r"\[render\].samples.*centres"):
        scene_from_dict(doc)
    doc["render"].update(samples="vtk", jitter_seed=3)
    with pytest.raises(ValueError, match=r"\[render\].jitter_seed"):
        scene_from_dict(doc)
    with pytest.raises(ValueError, match="RenderSettings.*samples"):
        dvr.RenderSettings(samples="center")
    with pytest.raises(ValueError, match="RenderSettings.*jitter_seed"):
        dvr.RenderSettings(samples="vtk", jitter_seed=1)
