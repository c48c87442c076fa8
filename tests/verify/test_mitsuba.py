"""Mitsuba 3 as the physical cross-check of dvr (``dvr/mitsuba.py``, ``dvr/crosscheck.py``).

Method. Mitsuba renders with Monte Carlo (delta / ratio tracking, no quadrature), so its
images are compared statistically, never with a fixed tolerance: each Mitsuba image is B
independent batches (seeds); per pixel the batch spread gives a standard error, and
``dvr.verify.mitsuba.compare_mc`` requires the mean bias within 3 standard errors and per-pixel
z-scores with mean ≈ 0, std ≈ 1 and max |z| below the Bonferroni bound for N pixels.
dvr's reference is the pixel *average* (``dvr_pixel_average``: sub-pixel centres), since
Mitsuba's box filter draws positions uniformly in the pixel, with a fine step (0.1) so
that quadrature error is far below the noise. Where Mitsuba's grid interpolates κ(s) per
voxel and dvr takes κ of the interpolated s, the transfer functions are affine in s so
that both describe the same field. Every statistical test is paired with a *power* check:
a reference that is wrong by ~1 % (or rotated / mirrored) must fail the same test.

Figures are printed (run with ``-s``).
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import dvr
from dvr.model import Rays, RenderSettings, sample_trilinear_np
from dvr.render import render_rays
from dvr.verify import mitsuba as dm

mi = dm.load_mitsuba()
import drjit as dr  # noqa: E402  (after dvr, which points Dr.Jit at libLLVM)

ROOT = Path(__file__).resolve().parents[2]
SIZE = 48
BG = (1.0, 0.8, 0.6)
KAPPA = 0.02  # κ = KAPPA·s per mm: T through the head ≈ 0.3–1


def _ct_head() -> dvr.Volume:
    """The shipped CT head as stored (raw value range, not flipped)."""
    return dvr.load_volume(ROOT / "scenes" / "data" / "ct_head.nrrd", spacing=(3.2, 3.2, 1.5))


@pytest.fixture(scope="module")
def head():
    vol = _ct_head()
    cam = dvr.orbit(1, vol.center, 600.0, elevation=15, azimuth=30, width=SIZE, height_px=SIZE,
                    fov=24)[0]
    return vol, cam


def _linear_tf(c=KAPPA, q0=(0.0, 0.0, 0.0), q1=(0.0, 0.0, 0.0)):
    return dvr.TransferFunction(np.array([q0, np.add(q0, q1)]), np.array([0.0, c]))


def _show(name, st):
    print("\n  " + dm.format_stats(name, st))


# ---------------------------------------------------------------------------------------
# conventions: grid axis order and box, camera mapping, orientation
# ---------------------------------------------------------------------------------------
def test_gridvolume_axis_order_and_box():
    """A (z, y, x) array goes into VolumeGrid unchanged and to_world = translate(o)·scale(n·sp)
    puts voxel (i, j, k) at o + (i + ½, j + ½, k + ½)·sp, with clamp-to-edge outside."""
    rng = np.random.default_rng(1)
    vol = dvr.Volume(rng.random((3, 4, 5)).astype(np.float32), spacing=(0.5, 2.0, 1.5),
                     origin=(-1.0, 3.0, 0.25), value_range=(0.0, 1.0))
    tf = _linear_tf(1.0)
    d = dm.mitsuba_scene_dict(vol, tf, dvr.Camera((20, 0, 0), tuple(vol.center)), spp=1)
    g = mi.load_dict(d["medium"]["sigma_t"])
    pts = rng.uniform(vol.box_min - 0.7, vol.box_max + 0.7, size=(500, 3))
    centres = vol.box_min + (np.stack(np.meshgrid(np.arange(5), np.arange(4), np.arange(3),
                                                  indexing="ij"), -1).reshape(-1, 3) + 0.5) * vol.spacing
    pts = np.concatenate([pts, centres])
    it = dr.zeros(mi.Interaction3f, len(pts))
    it.p = mi.Point3f(*(mi.Float(pts[:, a].astype(np.float32)) for a in range(3)))
    got = np.array(g.eval_1(it))
    want = sample_trilinear_np(vol.normalized(), vol, pts)
    err = np.abs(got - want).max()
    print(f"\n  gridvolume vs theory §2 trilinear: max |Δ| = {err:.1e} over {len(pts)} points")
    assert err < 1e-5


def test_resample_s_is_trilinear_at_fine_centres():
    rng = np.random.default_rng(2)
    vol = dvr.Volume(rng.random((4, 3, 5)).astype(np.float32), spacing=(1.0, 0.7, 2.0),
                     origin=(0.5, -1.0, 2.0))
    for f in (2, 4):
        fine = dm.resample_s(vol, f)
        assert fine.shape == (16 if f == 4 else 8, 3 * f, 5 * f)
        idx = np.stack(np.meshgrid(np.arange(5 * f), np.arange(3 * f), np.arange(4 * f),
                                   indexing="ij"), -1).reshape(-1, 3)
        pts = vol.box_min + (idx + 0.5) * np.asarray(vol.spacing) / f
        want = sample_trilinear_np(vol.normalized(), vol, pts)
        np.testing.assert_allclose(fine[idx[:, 2], idx[:, 1], idx[:, 0]], want, atol=1e-12)
    np.testing.assert_array_equal(dm.resample_s(vol, 1), vol.normalized())


@pytest.mark.parametrize("projection", ["pinhole", "orthographic"])
def test_camera_rays_hit_pixel_centres_on_average(projection):
    """Mitsuba's sensor reproduces theory §4: the mean ray origin (orthographic) or the mean
    direction scaled to unit length along forward (pinhole; linear in the film position)
    of each pixel is our pixel-centre ray, within the Monte Carlo error of uniform
    positions in the pixel (std = pixel size/√12 per axis)."""
    W, H, spp = 7, 5, 4096
    cam = dvr.Camera((30.0, -20.0, 15.0), (2.0, 5.0, 6.0), (0.3, 0.1, 1.0), width=W, height_px=H,
                     projection=projection, fov=25.0, height=7.0)
    vol = dvr.Volume(np.zeros((2, 2, 2), np.float32), value_range=(0.0, 1.0))
    fwd, right, upv = cam.frame
    d = dm.mitsuba_scene_dict(vol, _linear_tf(0.0), cam, spp=spp)
    quantity = "origin" if projection == "orthographic" else "direction"
    d["integrator"] = {"type": "dvr_raydebug", "quantity": quantity, "forward": fwd.tolist()}
    img = np.array(mi.render(mi.load_dict(d), spp=spp, seed=0), dtype=np.float64)
    o, dirs = cam.rays()
    if projection == "orthographic":
        near = d["sensor"]["near_clip"]
        want = (o + near * fwd).reshape(H, W, 3)
        pix = cam.height / H  # world size of a pixel
    else:
        want = (dirs / (dirs @ fwd)[:, None]).reshape(H, W, 3)
        pix = 2 * np.tan(np.radians(cam.fov) / 2) / H
    err = img - want
    se = pix / np.sqrt(12 * spp)
    z = np.stack([err @ right, err @ upv], -1) / se
    along = np.abs(err @ fwd).max()
    print(f"\n  {projection}: max |z| of pixel-mean ray vs centre ray = {np.abs(z).max():.2f} "
          f"(std {z.std():.2f}, {z.size} values); along forward {along:.1e}")
    assert np.abs(z).max() < 4.5
    assert 0.7 < z.std() < 1.3
    assert along < 1e-4 * max(1.0, pix * W)


def _asymmetric_volume():
    """An L-shaped bar plus a blob in one corner: no mirror or rotation symmetry."""
    nz, ny, nx = 10, 12, 14
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    v = np.zeros((nz, ny, nx), np.float32)
    v[(x >= 2) & (x <= 11) & (y >= 2) & (y <= 3) & (z >= 3) & (z <= 6)] = 1.0   # bar along x
    v[(x >= 2) & (x <= 3) & (y >= 2) & (y <= 9) & (z >= 3) & (z <= 6)] = 1.0    # bar along y
    v += 0.8 * np.exp(-((x - 10) ** 2 + (y - 9) ** 2 + (z - 7) ** 2) / 3.0)      # blob
    return dvr.Volume(v, spacing=(1.0, 0.8, 1.3), origin=(-2.0, 1.0, 0.5), value_range=(0.0, 1.0))


@pytest.mark.parametrize("projection", ["pinhole", "orthographic"])
def test_asymmetric_scene_orientation(projection):
    """No flip and no rotation between dvr's camera convention and Mitsuba's: the
    transmittance of an asymmetric scene agrees pixel by pixel, and the same statistical
    test rejects the image rotated by 180° or mirrored."""
    vol = _asymmetric_volume()
    tf = _linear_tf(0.35)
    cam = dvr.Camera(tuple(vol.center + np.array([-14.0, -22.0, 12.0])), tuple(vol.center),
                     (0.2, 0.1, 1.0), width=40, height_px=26, projection=projection,
                     fov=38.0, height=17.0)
    ref = dm.dvr_pixel_average(vol, tf, cam, step=0.1, background=BG, supersample=16)[..., :3]
    sc = dm.mitsuba_scene(vol, tf, cam, spp=64, background=BG)
    _, _, bt = dm.render_batches(sc, 1024, 16, seed=5)
    st = dm.compare_mc(bt, ref)
    _show(f"asymmetric {projection}", st)
    assert st["passed"], st["checks"]
    assert 0.05 < (1 - ref.mean() / np.mean(BG)) < 0.9  # the scene is neither empty nor opaque
    for name, wrong in (("rot180", ref[::-1, ::-1]), ("mirror-x", ref[:, ::-1]),
                        ("mirror-y", ref[::-1])):
        bad = dm.compare_mc(bt, wrong)
        print(f"  vs {name}: max|z| {bad['z_max_abs']:.1f}, z std {bad['z_std']:.1f} -> rejected")
        assert not bad["passed"]


# ---------------------------------------------------------------------------------------
# transmittance on the CT head (stock volpath / prbvolpath)
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def head_transmittance(head):
    vol, cam = head
    tf = _linear_tf()
    ref = dm.dvr_pixel_average(vol, tf, cam, step=0.1, background=BG, supersample=16)[..., :3]
    tf_hi = _linear_tf(KAPPA * 1.01)
    ref_hi = dm.dvr_pixel_average(vol, tf_hi, cam, step=0.1, background=BG, supersample=4)[..., :3]
    return ref, ref_hi


@pytest.mark.parametrize("integrator", ["volpath", "prbvolpath"])
def test_transmittance_ct_head(head, head_transmittance, integrator):
    """Albedo 0, backlit: Mitsuba's T·background vs dvr's, κ = 0.02·s (linear, so Mitsuba's
    interpolated κ(s_voxel) is κ of the interpolated s). 4096 spp in 16 batches, 48×48."""
    import time

    vol, cam = head
    ref, ref_hi = head_transmittance
    sc = dm.mitsuba_scene(vol, _linear_tf(), cam, spp=256, background=BG, integrator=integrator)
    t0 = time.perf_counter()
    _, _, bt = dm.render_batches(sc, 4096, 16, seed=11)
    t = time.perf_counter() - t0
    st = dm.compare_mc(bt, ref)
    _show(f"transmittance {integrator} ({t:.1f} s)", st)
    assert st["passed"], st["checks"]
    # power: κ 1 % too large moves the mean by many standard errors
    hi = dm.compare_mc(bt, ref_hi)
    print(f"  power: vs κ·1.01 the bias is {hi['bias_in_se']:+.1f} SE -> rejected")
    assert not hi["checks"]["bias"]


# ---------------------------------------------------------------------------------------
# emission: the dvr_emission integrator
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kappa", [0.0, 0.05, 0.3])
def test_emission_closed_form(kappa):
    """Constant q and κ in a cube of side L = 10, seen along an axis (every ray crosses L):
    I = q(1 − e^{−κL})/κ + bg·e^{−κL}, and q·L + bg for κ = 0 (the medium's majorant is
    then 0: only the auxiliary process of rate ν samples the emission)."""
    L = 10.0
    vol = dvr.Volume(np.zeros((8, 8, 8), np.float32), spacing=(L / 8,) * 3, value_range=(0.0, 1.0))
    q = np.array([0.3, 0.5, 0.7])
    bg = np.array([0.2, 0.1, 0.4])
    tf = dvr.TransferFunction.constant(q, kappa)
    cam = dvr.Camera((30.0, 5.0, 5.0), (5.0, 5.0, 5.0), (0.0, 0.0, 1.0), width=16, height_px=16,
                     projection="orthographic", height=8.0)
    sc = dm.mitsuba_scene(vol, tf, cam, spp=256, background=bg, integrator="dvr_emission")
    _, _, bt = dm.render_batches(sc, 4096, 16, seed=3)
    exact = (q * L if kappa == 0 else q * (1 - np.exp(-kappa * L)) / kappa) + bg * np.exp(-kappa * L)
    st = dm.compare_mc(bt, np.broadcast_to(exact, (16, 16, 3)))
    _show(f"emission closed form κ={kappa} (exact {exact.mean():.4f})", st)
    assert st["passed"], st["checks"]
    d_dvr = dvr.render(vol, tf, cam, step=0.1, background=bg)[..., :3].mean((0, 1))
    np.testing.assert_allclose(d_dvr, exact, rtol=2e-5)


def test_emission_ct_head(head):
    """dvr_emission vs dvr on the CT head with κ = 0.02·s and q = q0 + q1·s (affine, and
    q > 0 where κ = 0: the air emits without absorbing). Power: q 1 % too large fails."""
    import time

    vol, cam = head
    bg = (0.3, 0.4, 0.5)
    q0, q1 = (0.004, 0.003, 0.002), (0.02, 0.012, 0.006)
    tf = _linear_tf(KAPPA, q0, q1)
    ref = dm.dvr_pixel_average(vol, tf, cam, step=0.1, background=bg, supersample=16)[..., :3]
    sc = dm.mitsuba_scene(vol, tf, cam, spp=256, background=bg, integrator="dvr_emission")
    t0 = time.perf_counter()
    _, _, bt = dm.render_batches(sc, 4096, 16, seed=21)
    t = time.perf_counter() - t0
    st = dm.compare_mc(bt, ref)
    _show(f"emission CT head ({t:.1f} s)", st)
    assert st["passed"], st["checks"]
    tf_hi = _linear_tf(KAPPA, 1.01 * np.array(q0), 1.01 * np.array(q1))
    ref_hi = dm.dvr_pixel_average(vol, tf_hi, cam, step=0.1, background=bg, supersample=4)[..., :3]
    hi = dm.compare_mc(bt, ref_hi)
    print(f"  power: vs q·1.01 the bias is {hi['bias_in_se']:+.1f} SE -> rejected")
    assert not hi["checks"]["bias"]


def test_emission_camera_inside_box_and_roulette(head):
    """The emission integrator starts rays inside the medium (dvr: t_start = 0), and its
    Russian roulette on T keeps it unbiased (thick medium, κ = 0.1·s)."""
    vol, _ = head
    cam = dvr.Camera(tuple(vol.center + np.array([0.0, -60.0, 10.0])), tuple(vol.center),
                     (0.0, 0.0, 1.0), width=24, height_px=24, fov=60.0)
    tf = _linear_tf(0.1, (0.002, 0.002, 0.002), (0.05, 0.03, 0.02))
    ref = dm.dvr_pixel_average(vol, tf, cam, step=0.1, background=BG, supersample=8)[..., :3]
    sc = dm.mitsuba_scene(vol, tf, cam, spp=256, background=BG, integrator="dvr_emission",
                          rr_threshold=0.05)
    _, _, bt = dm.render_batches(sc, 4096, 16, seed=8)
    st = dm.compare_mc(bt, ref)
    _show("emission, camera inside the box, roulette below T = 0.05", st)
    assert st["passed"], st["checks"]
    with pytest.raises(ValueError, match="outside the volume box"):
        dm.mitsuba_scene_dict(vol, tf, cam, spp=4, integrator="volpath")


# ---------------------------------------------------------------------------------------
# gradients: prbvolpath vs dvr's replay adjoint
# ---------------------------------------------------------------------------------------
def _cos(a, b):
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


@pytest.mark.slow
def test_gradient_prbvolpath_vs_dvr(head):
    """∂L/∂κ_voxel for L = Σ_pixels w_p·(R + G + B), w fixed random. Mitsuba: prbvolpath's
    gradient w.r.t. ``medium.sigma_t.data``; dvr: replay adjoint w.r.t. the s grid, divided
    by c (κ = c·s, so ∂/∂κ_v = (1/c)·∂/∂s_v), summed over 4×4 sub-pixel rays (the pixel
    average Mitsuba's box filter estimates).

    Threshold from the noise: two independent Mitsuba runs g1, g2 = g + n_i with
    |n_i|² = σ² give ρ = cos(g1, g2) ≈ |g|²/(|g|² + σ²). If dvr is right, their mean
    ḡ (noise σ²/2) has expected cos(ḡ, g_dvr) = 1/√(1 + (1/ρ − 1)/2) and expected relative
    error √((1/ρ − 1)/2). We require cos within 0.02 below that and relative error within
    25 % above it; a wrong gradient (here: the sign of half the voxels, or a 5 % scale)
    is far outside."""
    import time

    vol, cam = head
    bg = (1.0, 1.0, 1.0)
    tf = _linear_tf()
    w = np.random.default_rng(0).random((SIZE, SIZE)).astype(np.float32)
    # dvr
    ss = 4
    m = dvr.backend()
    rays = Rays.from_cameras([cam.with_size(SIZE * ss, SIZE * ss)], vol)
    grid = m.Float(vol.normalized().ravel())
    dr.enable_grad(grid)
    t0 = time.perf_counter()
    out = render_rays(vol, tf.emission, tf.absorption, rays,
                      RenderSettings(step=0.1, background=bg), grid=grid)
    wss = np.repeat(np.repeat(w, ss, 0), ss, 1).ravel() / ss ** 2
    dr.backward(dr.sum((out.x + out.y + out.z) * m.Float(wss)))
    g_dvr = dr.grad(grid).numpy().astype(np.float64) / KAPPA
    t_dvr = time.perf_counter() - t0
    # Mitsuba, two independent runs
    sc = dm.mitsuba_scene(vol, tf, cam, spp=1024, background=bg, integrator="prbvolpath")
    params = mi.traverse(sc)
    key = "medium.sigma_t.data"
    assert key in params
    wt = mi.TensorXf(np.repeat(w[..., None], 3, 2))
    gs, t0 = [], time.perf_counter()
    for seed in (0, 1):
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(sc, params, spp=1024, seed=seed)
        dr.backward(dr.sum(img * wt, axis=None))
        gs.append(np.array(dr.grad(params[key]), dtype=np.float64).ravel())
        dr.disable_grad(params[key])
    t_mi = (time.perf_counter() - t0) / 2
    rho = _cos(gs[0], gs[1])
    g = 0.5 * (gs[0] + gs[1])
    c = _cos(g, g_dvr)
    rel = float(np.linalg.norm(g - g_dvr) / np.linalg.norm(g_dvr))
    scale = float(g @ g_dvr / (g_dvr @ g_dvr))
    exp_cos = 1 / np.sqrt(1 + (1 / rho - 1) / 2)
    exp_rel = np.sqrt((1 / rho - 1) / 2)
    print(f"\n  gradient: cos(g1, g2) = {rho:.4f}; cos(mean, dvr) = {c:.4f} (noise-only "
          f"expectation {exp_cos:.4f}); single runs {_cos(gs[0], g_dvr):.4f}, "
          f"{_cos(gs[1], g_dvr):.4f}; relative error {rel:.3f} (expected {exp_rel:.3f}); "
          f"projection scale {scale:.4f}; {g.size} voxels, {int((g_dvr != 0).sum())} nonzero "
          f"in dvr; dvr {t_dvr:.1f} s, Mitsuba {t_mi:.1f} s per 1024-spp run")
    assert c >= exp_cos - 0.02
    assert rel <= 1.25 * exp_rel
    assert abs(scale - 1) < 0.03
    # power: wrong gradients fail the same criteria
    flip = np.where(np.arange(g_dvr.size) % 2 == 0, g_dvr, -g_dvr)
    assert _cos(g, flip) < exp_cos - 0.1
    assert abs(scale / 1.05 - 1) > 0.03  # the same run against a 5 % larger gradient


# ---------------------------------------------------------------------------------------
# export and the crosscheck command
# ---------------------------------------------------------------------------------------
def _small_scene(width=24):
    vol = _asymmetric_volume()
    tf = dvr.TransferFunction.from_control_points(
        [0.0, 0.3, 0.6, 1.0], [[0.0, 0.0, 0.0], [0.1, 0.05, 0.0], [0.2, 0.2, 0.1], [0.3, 0.3, 0.3]],
        [0.0, 0.05, 0.3, 0.4], knots=16)
    cams = [dvr.Camera(tuple(vol.center + np.array([-14.0, -22.0, 12.0])), tuple(vol.center),
                       (0.0, 0.0, 1.0), width=width, height_px=width - 6, fov=38.0),
            dvr.Camera(tuple(vol.center + np.array([25.0, 5.0, 3.0])), tuple(vol.center),
                       (0.0, 0.0, 1.0), width=width, height_px=width, projection="orthographic",
                       height=18.0)]
    return dvr.Scene(vol, tf, cams, width, width,
                     RenderSettings(step=0.5, background=(0.1, 0.2, 0.3)))


def test_write_mitsuba_scene_xml_matches_dict(tmp_path):
    """The XML + .vol export renders the same image as the in-memory dict scene (same seed;
    up to float32 rounding of the text form); transmittance.xml is backlit in white by
    default, emission.xml has the scene's background."""
    s = _small_scene()
    paths = dm.write_mitsuba_scene(s, tmp_path, spp=16)
    assert {p.name for p in paths} == {"sigma_t.vol", "emission.vol", "transmittance.xml",
                                       "emission.xml"}
    for name, integ in (("transmittance.xml", "volpath"), ("emission.xml", "dvr_emission")):
        scx = mi.load_file(str(tmp_path / name))
        for i, cam in enumerate(s.cameras):
            a = np.array(mi.render(scx, sensor=i, spp=16, seed=4))
            b = np.array(mi.render(dm.mitsuba_scene(s.volume, s.transfer, cam, spp=16,
                                                    background=(1.0, 1.0, 1.0) if integ == "volpath"
                                                    else s.settings.background, integrator=integ),
                                   spp=16, seed=4))
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    from dvr.io import read_vol

    got = read_vol(tmp_path / "sigma_t.vol")
    kap = got[0] if isinstance(got, tuple) else got
    np.testing.assert_allclose(np.squeeze(kap), dm.kappa_grid(s.volume, s.transfer), rtol=1e-6)


@pytest.mark.parametrize("mode", ["transmittance", "emission"])
def test_crosscheck_outputs_and_exit_status(tmp_path, monkeypatch, mode):
    """``crosscheck`` writes the images and metrics and passes on a correct renderer; the
    command's exit status is 1 when dvr's image is off by 2 %."""
    from dvr.verify import crosscheck as cc

    s = _small_scene()
    m = cc.crosscheck(s, 1024, tmp_path / "ok", mode=mode, progress=False)
    print(f"\n  crosscheck {mode}: " + dm.format_stats(mode, m)
          + f"; dvr {m['time_dvr_s']:.2f} s, Mitsuba {m['time_mitsuba_s']:.2f} s")
    assert m["passed"], m["checks"]
    for f in ("dvr.exr", "mitsuba.exr", "mitsuba_se.exr", "error.png", "zscore.png", "metrics.json"):
        assert (tmp_path / "ok" / f).is_file(), f
    on_disk = json.loads((tmp_path / "ok" / "metrics.json").read_text())
    for k in ("mean_bias", "bias_se", "rmse", "z_max_abs", "spp", "time_dvr_s", "time_mitsuba_s"):
        assert k in on_disk
    assert not list((tmp_path / "ok").glob(".*tmp*"))  # atomic writes leave no temporaries

    from dvr.cli import crosscheck as cli

    monkeypatch.setattr(cli, "load_scene", lambda path: s)
    real = cc._render_dvr
    monkeypatch.setattr(cc, "_render_dvr", lambda *a, **k: real(*a, **k) * 1.02)
    args = SimpleNamespace(scene="unused.toml", spp=1024, out=str(tmp_path / "bad"), mode=mode,
                           integrator=None, tf=None, camera=1, width=None, batches=16, step=0.1,
                           supersample=8, upsample=1, seed=0, quiet=True)
    assert cli.run(args) == 1
    assert json.loads((tmp_path / "bad" / "metrics.json").read_text())["passed"] is False


def test_crosscheck_shipped_scene_cli(tmp_path):
    """``dvr crosscheck scenes/ct_head.toml`` through the command line (small image)."""
    from dvr.cli import main

    rc = main(["crosscheck", str(ROOT / "scenes" / "ct_head.toml"), "--spp", "512", "--width",
               "32", "--out", str(tmp_path), "--quiet", "--mode", "emission"])
    m = json.loads((tmp_path / "metrics.json").read_text())
    print("\n  ct_head emission (affine TF): " + dm.format_stats("emission", m))
    assert rc == 0 and m["passed"]
    rc = main(["mitsuba-scene", str(ROOT / "scenes" / "ct_head.toml"), "--out", str(tmp_path / "xml")])
    assert rc == 0 and (tmp_path / "xml" / "transmittance.xml").is_file()


def test_scene_dict_rejects_bad_arguments(head):
    vol, cam = head
    tf = _linear_tf()
    with pytest.raises(ValueError, match="integrator"):
        dm.mitsuba_scene_dict(vol, tf, cam, spp=4, integrator="path")
    with pytest.raises(ValueError, match="albedo"):
        dm.mitsuba_scene_dict(vol, tf, cam, spp=4, albedo=1.5)
    with pytest.raises(ValueError, match="background"):
        dm.mitsuba_scene_dict(vol, tf, cam, spp=4, background=(1.0, -1.0, 0.0))
    with pytest.raises(ValueError, match="upsampling"):
        dm.resample_s(vol, 0)
    d = dm.mitsuba_scene_dict(vol, tf, cam, spp=4, albedo=0.5)
    assert d["integrator"]["max_depth"] == -1
    assert dm.mitsuba_scene_dict(vol, tf, cam, spp=4)["integrator"]["max_depth"] == 1


@pytest.mark.slow
def test_scattering_study_smoke(tmp_path):
    """The scattering study (``docs/figures/scattering.py``) runs and scattering only ever
    adds light to EA(κ = σ_t)."""
    import sys

    sys.path.insert(0, str(ROOT / "docs" / "figures"))
    from scattering import scattering_study

    r = scattering_study(tmp_path, width=16, spp=64, albedos=(0.9,), progress=False)
    assert (tmp_path / "scattering.md").is_file() and (tmp_path / "scattering_montage.png").is_file()
    rows = {(x["albedo"], x["paths"]): x for x in r["rows"]}
    assert rows[(0.9, "multiple")]["mean_diff"] > rows[(0.9, "single")]["mean_diff"] > 0.01
