"""Checks of ``dvr.modes`` (every mode behind ``render_mode``) and ``dvr.modes.shading``.

Method: the projection modes (mip, minip, average, xray) against a plain NumPy evaluation
of theory §5.3's sample points; the iso-surface against an analytic sphere; the shaded EA
against plain EA (shading off) and its TF gradient against float64 central differences
and Dr.Jit forward mode; the MIP voxel gradient against float64 central differences away
from ties; and the step convergence of EA ("opacity correction": κ·δ is physical, so
images converge as δ → 0) with its observed order. Run ``pytest -s`` to see the figures.
"""

import drjit as dr
import numpy as np
import pytest

import dvr
from dvr.analytic import blob_transfer, blob_volume, ortho_view
from dvr.march import MarchSettings, device_rays, types
from dvr.model import Rays, RenderSettings, sample_trilinear_np
from dvr.modes import MODES, render_mode
from dvr.modes.iso import iso_hits
from dvr.modes.shading import Shading, render_shaded_rays
from dvr.modes.stats import mip_rays
from dvr.render import render_rays


def rmse(a, b) -> float:
    """RMS difference of the RGB channels of two images."""
    return float(np.sqrt(np.mean((np.asarray(a)[..., :3] - np.asarray(b)[..., :3]) ** 2)))


@pytest.fixture(scope="module")
def scene():
    vol = blob_volume(12, size=12.0)
    return vol, blob_transfer(), ortho_view(vol, size=10)


def _weights(n, seed=0):
    return np.random.default_rng(seed).random((n, 4))


def _loss(out, W, m):
    return dr.sum(out.x * m.Float(W[:, 0]) + out.y * m.Float(W[:, 1])
                  + out.z * m.Float(W[:, 2]) + out.w * m.Float(W[:, 3]))


# ---------------------------------------------------------------------------------------
# dispatch
# ---------------------------------------------------------------------------------------
def test_unknown_mode_lists_every_mode(scene):
    vol, tf, cam = scene
    with pytest.raises(ValueError) as e:
        render_mode("phong", vol, tf, cam)
    msg = str(e.value)
    assert msg.startswith("render_mode(): parameter 'mode' got 'phong'")
    for m in MODES:
        assert repr(m) in msg
    with pytest.raises(ValueError, match="an option of mode 'mip'"):
        render_mode("mip", vol, tf, cam, shininess=3)
    with pytest.raises(ValueError, match="only mode 'iso' uses it"):
        render_mode("ea", vol, tf, cam, iso=0.3)


def test_every_mode_renders(scene):
    vol, tf, cam = scene
    # a view whose corners miss the box
    cam = cam.with_size(9, 7)
    for mode in MODES:
        imgs = render_mode(mode, vol, tf, [cam, cam], background=(0.1, 0.2, 0.3))
        assert len(imgs) == 2
        for img in imgs:
            assert img.shape == (7, 9, 4) and img.dtype == np.float32, mode
            assert np.all(np.isfinite(img)), mode
        corner = imgs[0][0, 0]
        print(f"{mode:14s} centre {np.round(imgs[0][3, 4], 4)} corner {np.round(corner, 4)}")
        if mode != "xray":
            np.testing.assert_allclose(corner, [0.1, 0.2, 0.3, 0.0], atol=1e-6, err_msg=mode)


# ---------------------------------------------------------------------------------------
# projections against NumPy
# ---------------------------------------------------------------------------------------
def _numpy_samples(vol, rays, st, j):
    """Sample points and lengths of ray j (theory §5.3, ξ = rays.xi[j])."""
    ts, tf_, xi, D = rays.t_start[j], rays.t_far[j], float(rays.xi[j]), vol.step_length(st.step)
    b = [ts]
    i = 1
    while b[-1] < tf_:
        b.append(min(ts + (i - xi) * D, tf_))
        i += 1
    b = np.asarray(b)
    t = 0.5 * (b[:-1] + b[1:])
    p = rays.origins[j] + t[:, None] * rays.directions[j]
    return sample_trilinear_np(vol.normalized().astype(np.float64), vol, p), np.diff(b)


def test_projections_match_numpy(scene):
    vol, tf, cam = scene
    vol = vol.with_data(vol.data + 0.3 * np.random.default_rng(3).random(vol.data.shape))
    cam = cam.with_size(6, 6)
    rays = Rays.from_cameras([cam], vol, jitter_seed=5)
    st = RenderSettings(step=0.7)
    imgs = {m: render_mode(m, vol, tf, cam, step=0.7, jitter_seed=5)[0].reshape(-1, 4)
            for m in ("mip", "minip", "average", "xray")}
    worst = 0.0
    for j in range(rays.count):
        if not rays.t_far[j] > rays.t_start[j]:
            assert imgs["mip"][j, 3] == 0 and imgs["xray"][j, 0] == 1
            continue
        s, d = _numpy_samples(vol, rays, st, j)
        expect = {"mip": s.max(), "minip": s.min(), "average": np.sum(s * d) / np.sum(d),
                  "xray": np.exp(-np.sum(tf.absorption_at(s) * d))}
        for m, v in expect.items():
            worst = max(worst, abs(imgs[m][j, 0] - v))
            assert abs(imgs[m][j, 0] - v) < 2e-5 * max(1.0, abs(v)), (m, j)
        assert imgs["mip"][j, 3] == 1.0
        assert abs(imgs["xray"][j, 3] - (1 - expect["xray"])) < 2e-5
    print(f"projections vs NumPy: max |diff| {worst:.2e}")


def test_mip_voxel_gradient_matches_finite_differences():
    """∂(Σ w·MIP)/∂voxel in float64 vs central differences (h = 1e-6) on a random 5³ grid,
    where the maximum sample of each ray is unique (ties have probability 0)."""
    rng = np.random.default_rng(7)
    vol = dvr.Volume(rng.random((5, 5, 5)).astype(np.float32), value_range=(0.0, 1.0))
    cam = ortho_view(vol, azimuth=-63, elevation=21, size=5)
    m = types(True)
    rays = Rays.from_cameras([cam], vol)
    st = RenderSettings(step=0.6, double=True)
    g0 = vol.normalized().ravel().astype(np.float64)
    w = rng.random(rays.count)
    for kind in ("max", "min"):
        grid = m.Float(g0)
        dr.enable_grad(grid)
        loss = dr.sum(mip_rays(vol, grid, rays, st, kind) * m.Float(w))
        dr.backward(loss)
        ad = dr.grad(grid).numpy()
        fd = np.zeros_like(g0)
        h = 1e-6
        with dr.suspend_grad():
            for v in range(g0.size):
                gp, gm = g0.copy(), g0.copy()
                gp[v] += h
                gm[v] -= h
                fp = float(np.dot(w, mip_rays(vol, m.Float(gp), rays, st, kind).numpy()))
                fm = float(np.dot(w, mip_rays(vol, m.Float(gm), rays, st, kind).numpy()))
                fd[v] = (fp - fm) / (2 * h)
        err = np.abs(ad - fd).max() / np.abs(fd).max()
        print(f"MIP ({kind}) voxel gradient: max rel. error {err:.2e} over {g0.size} voxels, "
              f"{np.count_nonzero(fd)} non-zero")
        assert err < 1e-6
        assert np.count_nonzero(fd) > 10


# ---------------------------------------------------------------------------------------
# iso-surface
# ---------------------------------------------------------------------------------------
def test_iso_surface_of_a_sphere():
    """s = clamp(1 − r/ρ) (radial, linear); iso = 0.5 is the sphere r = ρ/2. The centre
    ray of an orthographic view hits it at distance d_c − ρ/2 from the eye plane, the
    normal faces the viewer (n·l = 1): RGB = colour·(k_a + k_d) + k_s."""
    n, size = 32, 32.0
    c = (np.arange(n) + 0.5) * (size / n)
    Z, Y, X = np.meshgrid(c, c, c, indexing="ij")
    rho = 12.0
    r = np.sqrt((X - 16) ** 2 + (Y - 16) ** 2 + (Z - 16) ** 2)
    vol = dvr.Volume(np.clip(1 - r / rho, 0, 1).astype(np.float32), value_range=(0.0, 1.0))
    cam = dvr.Camera((16.0, -40.0, 16.0), (16.0, 16.0, 16.0), width=33, height_px=33,
                     projection="orthographic", height=32.0)
    tf = dvr.TransferFunction.constant((0.0, 0.0, 0.0), 0.0)
    img = render_mode("iso", vol, tf, cam, iso=0.5, ambient=0.2, diffuse=0.6, specular=0.25)[0]
    centre = img[16, 16]
    np.testing.assert_allclose(centre[:3], 0.2 + 0.6 + 0.25, atol=2e-3)  # white colour
    m = types()
    rays = Rays.from_cameras([cam], vol)
    st = MarchSettings.of(vol, 2, RenderSettings(step=0.5))
    found, t = iso_hits(m, m.Float(vol.normalized().ravel()), device_rays(rays, m), st, 0.5)
    j = 16 * 33 + 16
    # t runs along the Dr.Jit ray from its origin (whatever device_rays makes it): compare
    # hit points, ray.o + t·ray.d, in world coordinates
    o_dr = np.array([c.numpy()[j] for c in device_rays(rays, m).o], dtype=np.float64)
    t_c = float(np.dot(o_dr + t.numpy()[j] * rays.directions[j] - rays.origins[j],
                       rays.directions[j]))
    # the root of the NumPy trilinear field along that ray, by 60 bisections
    o, d = rays.origins[j], rays.directions[j]
    grid = vol.normalized().astype(np.float64)
    lo_t, hi_t = 48.0, 52.0  # s(lo) < 0.5 < s(hi)
    for _ in range(60):
        mid = 0.5 * (lo_t + hi_t)
        if sample_trilinear_np(grid, vol, o + mid * d) >= 0.5:
            hi_t = mid
        else:
            lo_t = mid
    exact = 56.0 - rho / 2  # eye plane y = −40, centre y = 16; the sampled cone is 0.04 off
    print(f"iso sphere: centre hit at t = {t_c:.5f}; root of the trilinear field {lo_t:.5f}; "
          f"of the continuous cone {exact}; RGB {centre[:3]}")
    assert abs(t_c - lo_t) < 2e-4
    assert abs(t_c - exact) < 0.1
    # the hit mask is the disc of radius ρ/2 = 6 (pixel size 32/33)
    yy, xx = np.mgrid[0:33, 0:33]
    rad = np.hypot(xx - 16, yy - 16) * (32.0 / 33)
    assert np.all(img[rad < 5.5, 3] == 1) and np.all(img[rad > 6.5, 3] == 0)
    # more bisection steps move the hit less than the bracket
    _, t0 = iso_hits(m, m.Float(vol.normalized().ravel()), device_rays(rays, m), st, 0.5,
                     bisection=0)
    t0c = float(np.dot(o_dr + t0.numpy()[j] * d - o, d))
    print(f"  without bisection (secant only): t = {t0c:.5f}")
    assert abs(t0c - lo_t) < 0.05


# ---------------------------------------------------------------------------------------
# shaded EA
# ---------------------------------------------------------------------------------------
def test_shaded_without_lighting_is_ea(scene):
    vol, tf, cam = scene
    a = render_mode("ea_shaded", vol, tf, cam, ambient=1.0, diffuse=0.0, specular=0.0)[0]
    b = render_mode("ea", vol, tf, cam)[0]
    print(f"unlit shaded vs EA: max |diff| {np.abs(a - b).max():.2e}")
    np.testing.assert_allclose(a, b, atol=1e-6)
    lit = render_mode("ea_shaded", vol, tf, cam, gradient_opacity=1.0)[0]
    assert np.abs(lit - b).max() > 1e-2


@pytest.mark.parametrize("p", [0.0, 0.8])
def test_shaded_tf_gradient_matches_finite_differences(p):
    """Reverse (replay) and forward mode of shaded EA (RenderOp + ShadedMaterial) vs float64 central
    differences (h = 1e-6) of Σ w·RGBA over every emission and absorption knot."""
    vol = blob_volume(8, size=8.0)
    R = 6
    rng = np.random.default_rng(11)
    q0, k0 = rng.random(3 * R) * 0.3, rng.random(R) * 0.4
    cam = ortho_view(vol, azimuth=-58, elevation=17, size=6)
    m = types(True)
    rays = Rays.from_cameras([cam], vol, jitter_seed=2)
    st = RenderSettings(step=0.7, background=(0.1, 0.2, 0.3), jitter_seed=2, double=True)
    sh = Shading(gradient_opacity=p, specular=0.5, shininess=8)
    W = _weights(rays.count, 1)

    def f(q, k):
        with dr.suspend_grad():
            return float(_loss(render_shaded_rays(vol, m.Float(q), m.Float(k), rays, st, sh),
                               W, m)[0])

    e, a = m.Float(q0), m.Float(k0)
    dr.enable_grad(e, a)
    dr.backward(_loss(render_shaded_rays(vol, e, a, rays, st, sh), W, m))
    ad = np.concatenate([dr.grad(e).numpy(), dr.grad(a).numpy()])
    x0 = np.concatenate([q0, k0])
    h = 1e-6
    fd = np.zeros_like(x0)
    for j in range(x0.size):
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        fd[j] = (f(xp[:3 * R], xp[3 * R:]) - f(xm[:3 * R], xm[3 * R:])) / (2 * h)
    err = np.abs(ad - fd).max() / np.abs(fd).max()
    # forward mode along a random direction
    v = rng.standard_normal(x0.size)
    e2, a2 = m.Float(q0), m.Float(k0)
    dr.enable_grad(e2, a2)
    L = _loss(render_shaded_rays(vol, e2, a2, rays, st, sh), W, m)
    dr.set_grad(e2, m.Float(v[:3 * R]))
    dr.set_grad(a2, m.Float(v[3 * R:]))
    fwd = float(dr.forward_to(L)[0])
    ferr = abs(fwd - ad @ v) / abs(ad @ v)
    print(f"shaded EA (p = {p}) TF gradient: reverse vs FD max rel. {err:.2e}; "
          f"forward vs reverse {ferr:.2e}")
    assert err < 1e-7 and ferr < 1e-9


# ---------------------------------------------------------------------------------------
# step convergence (opacity correction)
# ---------------------------------------------------------------------------------------
def _ea64(vol, tf, cam, step):
    from dvr.march import rgba_numpy

    rays = Rays.from_cameras([cam], vol)
    o = render_rays(vol, tf.emission, tf.absorption, rays, RenderSettings(step=step, double=True))
    return rgba_numpy(o)


def test_ea_converges_as_the_step_shrinks():
    """EA images (float64 marcher) against a step-1/256 reference: the error falls
    monotonically and the least-squares slope of log(error) against log(step) is ≈ 2 (the
    midpoint rule). The per-halving orders scatter (≈ 1.3 … 2.7) because the trilinear
    field has kinks at the voxel faces, which the samples straddle differently at each
    step; float32 images follow the same curve down to ~1e-6."""
    vol = blob_volume(16, size=16.0)
    tf = blob_transfer(kappa=0.4)
    cam = ortho_view(vol, azimuth=-61, elevation=23, size=16)
    ref = _ea64(vol, tf, cam, 1 / 256)
    steps = (2.0, 1.0, 0.5, 0.25, 0.125, 0.0625)
    errs = [rmse(_ea64(vol, tf, cam, s), ref) for s in steps]
    orders = [np.log2(errs[i] / errs[i + 1]) for i in range(len(errs) - 1)]
    slope = np.polyfit(np.log(steps), np.log(errs), 1)[0]
    print("EA step convergence: steps", steps, "RMSE", ["%.2e" % e for e in errs],
          "orders per halving", ["%.2f" % o for o in orders], f"fitted order {slope:.2f}")
    assert all(errs[i + 1] < errs[i] for i in range(len(errs) - 1))
    assert slope > 1.6
    # float32 (the renderer's default) agrees at the coarse steps
    e32 = rmse(render_mode("ea", vol, tf, cam, step=1.0)[0].reshape(-1, 4), ref)
    assert abs(e32 - errs[1]) < 0.05 * errs[1]
