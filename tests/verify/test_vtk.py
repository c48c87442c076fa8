"""VTK as dvr's peer renderer (``dvr/verify/vtk.py``, ``docs/vtk.md``).

Method: every shipped scene is rendered by VTK's GPU ray caster (offscreen, EGL) and by
dvr at matched conventions (the "points" box, steps of the sample distance centred on
VTK's samples, ``render_matched``); the two must agree to >= 50 dB PSNR (RGB, peak = dvr's
image maximum) and to a few 8-bit levels per pixel. The conventions are shown to matter:
with dvr's own box ("cells") or its own midpoint sample placement the PSNR on data that
touches the faces drops clearly. The CPU mapper is held to the bar it meets. An
asymmetric volume (a bright block in one corner) must appear where the camera formulas
of ``docs/theory.md`` §4 project it, in VTK's image and in dvr's. Backgrounds follow dvr's
``C + (1 − A)·background``, which is also what VTK's own framebuffer holds. ``.vti`` and
legacy ``.vtk`` files written by VTK's writers read back with dvr's origin convention.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("vtk")

import dvr  # noqa: E402
from dvr.io import load_scene, scene_from_dict  # noqa: E402
from dvr.verify import vtk as V  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SCENES = sorted((ROOT / "scenes").glob("*.toml"))
SIZE = 40


def _views(scene, n=2, size=SIZE):
    """The first ``n`` views of volume 0, at ``size``² pixels."""
    idx = [i for i, v in enumerate(scene.camera_volumes) if v == 0][:n]
    return [scene.cameras[i].with_size(size, size) for i in idx]


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_every_shipped_scene_matches_vtk_gpu(path):
    scene = load_scene(path)
    vol, tf = scene.volume, scene.transfer
    cams = _views(scene)
    d = scene.settings.step * min(vol.spacing)
    vtk_img = V.render_vtk(vol, tf, cams, sample_distance=d)
    dvr_img = V.render_matched(vol, tf, cams, sample_distance=d)
    for i, (a, b) in enumerate(zip(vtk_img, dvr_img)):
        p = V.psnr(a, b)
        print(f"\n  {path.stem} view {i}: {p:.1f} dB, max |Δ| = {np.abs(a - b).max() * 255:.2f}/255")
        assert b[..., 3].max() > 0.3, "the view shows too little of the volume to test anything"
        assert p >= 50.0
        assert np.abs(a - b).max() <= 4 / 255  # 8-bit rounding and VTK's tables


def test_vtk_takes_floor_length_over_d_samples():
    """Closed form: a constant field along x (κ per world unit, points box of length
    L = 31) seen straight down x; VTK's samples t_in + k·d, k = 1..⌊L/d⌋, give
    A = 1 − e^{−κ·d·⌊L/d⌋}. With d = 1.1, one sample more or fewer moves A by three 8-bit
    levels; dvr on ``vtk_rays`` takes exactly those samples."""
    vol = dvr.Volume(np.ones((16, 16, 32), np.float32), value_range=(0.0, 2.0))
    kap, d = 0.02, 1.1
    tf = dvr.TransferFunction(np.array([[kap] * 3, [kap] * 3]), np.array([kap, kap]))
    cam = dvr.Camera((-60.0, 8.0, 8.0), (16.0, 8.0, 8.0), (0, 0, 1), 12, 12, "orthographic",
                     height=10.0)
    n = np.floor(31 / d)
    want = 1 - np.exp(-kap * d * n)
    rays = V.vtk_rays([cam], vol, d)
    assert np.allclose(rays.t_far - rays.t_start, n * d)
    a = V.render_vtk(vol, tf, [cam], sample_distance=d)[0]
    b = V.render_matched(vol, tf, [cam], sample_distance=d)[0]
    assert np.abs(a[..., 3] - want).max() <= 1.01 / 255
    assert np.abs(b[..., 3] - want).max() <= 1e-5
    assert np.abs(a[..., :3] - want).max() <= 1.01 / 255  # c = q/κ = 1: RGB = A


def test_the_conventions_matter():
    """On the chest CT (data at the faces), dvr's default box or its own sample placement
    is clearly further from VTK than the matched render: the test above could fail."""
    scene = load_scene(ROOT / "scenes" / "ct_chest.toml")
    vol, tf = scene.volume, scene.transfer
    cams = _views(scene)
    d = scene.settings.step * min(vol.spacing)
    ref = V.render_vtk(vol, tf, cams, sample_distance=d)
    matched = V.render_matched(vol, tf, cams, sample_distance=d)
    pts, st = V.matched_settings(vol, d)
    assert pts.box == "points" and st.samples == "vtk" and st.step * min(vol.spacing) == pytest.approx(d)
    mid_st = st.with_(samples="midpoints")
    midpoint = dvr.render(pts, tf, cams, mid_st)
    cells = dvr.render(vol.with_box("cells"), tf, cams, mid_st)
    for i in range(len(cams)):
        good, mid, bad = (V.psnr(ref[i], x[i]) for x in (matched, midpoint, cells))
        print(f"\n  ct_chest view {i}: matched {good:.1f} dB, dvr's midpoints {mid:.1f} dB, "
              f"box 'cells' {bad:.1f} dB")
        assert good >= 55.0 and bad <= good - 12.0 and mid <= good - 5.0


def test_cpu_mapper():
    """``vtkFixedPointVolumeRayCastMapper`` (15-bit fixed point, its own sample placement,
    silhouettes spread by about a pixel): measured 34.1 dB on the CT head at 128² (28.6
    to 30.4 dB at 48², 38 to 41 dB on the fuel scene), its total opacity 2 % above dvr's;
    the bar is what it meets at 128²."""
    scene = load_scene(ROOT / "scenes" / "ct_head.toml")
    vol, tf = scene.volume, scene.transfer
    cams = _views(scene, n=1, size=128)
    d = scene.settings.step * min(vol.spacing)
    a = V.render_vtk(vol, tf, cams, sample_distance=d, mapper="cpu")[0]
    b = V.render_matched(vol, tf, cams, sample_distance=d)[0]
    p = V.psnr(a, b)
    ratio = a[..., 3].sum() / b[..., 3].sum()
    print(f"\n  ct_head CPU mapper 128²: {p:.1f} dB, total opacity × {ratio:.4f}")
    assert p >= 32.0
    assert abs(ratio - 1) < 0.03


def _corner_volume():
    """A 14 × 12 × 10 volume (x, y, z), zero but for a bright 2³ block at high x, low y,
    high z; non-unit spacing and origin. Returns the volume and the block's world centre."""
    nx, ny, nz = 14, 12, 10
    data = np.zeros((nz, ny, nx), np.float32)
    data[nz - 3:nz - 1, 1:3, nx - 3:nx - 1] = 1.0
    vol = dvr.Volume(data, spacing=(1.0, 1.5, 2.0), origin=(-3.0, 2.0, 1.0), value_range=(0, 1))
    centre = vol.cells_min + (np.array([nx - 2, 2, nz - 2])) * np.asarray(vol.spacing)
    return vol, centre


def _project(cam, p):
    """Pixel (column, row) of world point ``p`` by the camera formulas of theory §4."""
    fwd, right, up = cam.frame
    v = np.asarray(p) - np.asarray(cam.eye)
    if cam.projection == "pinhole":
        h = np.tan(np.radians(cam.fov) / 2)
        z = v @ fwd
        x, y = (v @ right) / z, (v @ up) / z
    else:
        h = cam.height / 2
        x, y = v @ right, v @ up
    W, H = cam.width, cam.height_px
    return (x / (h * W / H) + 1) * W / 2 - 0.5, (1 - y / h) * H / 2 - 0.5


def _centroid(img):
    w = img[..., 3].astype(np.float64)
    r, c = np.mgrid[:w.shape[0], :w.shape[1]]
    return (w * c).sum() / w.sum(), (w * r).sum() / w.sum()


@pytest.mark.parametrize("projection", ["pinhole", "orthographic"])
def test_orientation_with_an_asymmetric_volume(projection):
    """The block must appear where the camera projects it (not mirrored, not upside down),
    in VTK's image and dvr's, for a non-square image."""
    vol, centre = _corner_volume()
    tf = dvr.TransferFunction(np.array([[0, 0, 0]] * 7 + [[2.0, 1.0, 0.5]]),
                              np.array([0.0] * 7 + [2.0]))
    kw = {"fov": 20.0} if projection == "pinhole" else {"height": 20.0}
    cam = dvr.Camera(tuple(vol.center + np.array([40.0, -25.0, 18.0])), tuple(vol.center),
                     (0, 0, 1), 48, 36, projection, **kw)
    want = np.array(_project(cam, centre))
    a = V.render_vtk(vol, tf, [cam], sample_distance=0.25)[0]
    b = V.render_matched(vol, tf, [cam], sample_distance=0.25)[0]
    got_vtk, got_dvr = np.array(_centroid(a)), np.array(_centroid(b))
    print(f"\n  {projection}: projected {want.round(2)}, VTK {got_vtk.round(2)}, dvr {got_dvr.round(2)}")
    mirrored = np.array([cam.width - 1, cam.height_px - 1]) - want
    assert np.all(np.abs(mirrored - want) > 6)  # off-centre: a flipped axis moves it far
    assert np.abs(got_vtk - want).max() < 1.0 and np.abs(got_dvr - want).max() < 1.0
    assert V.psnr(a, b) >= 50.0


def test_background_is_composited_as_dvr_does():
    """VTK's own framebuffer over a coloured background holds C + (1 − A)·bg (to 8-bit
    rounding), which is what ``render_vtk`` returns; and that agrees with dvr's pixel."""
    from vtkmodules.vtkRenderingCore import vtkVolume

    scene = load_scene(ROOT / "scenes" / "fuel.toml")
    vol, tf = scene.volume, scene.transfer
    cam = _views(scene, n=1, size=32)[0]
    bg = (0.2, 0.45, 0.8)
    got = V.render_vtk(vol, tf, [cam], sample_distance=0.5, background=bg)[0]
    actor = vtkVolume()
    actor.SetMapper(V._mapper("gpu", V.vtk_image_data(vol), 0.5))
    actor.SetProperty(V.vtk_volume_property(tf, 1.0))
    win, ren = V._window(actor)
    ren.SetBackground(*bg)
    win.SetSize(32, 32)
    V._set_camera(ren, cam)
    win.Render()
    native = V._read_rgba(win, 32, 32)
    win.Finalize()
    assert got[..., 3].max() > 0.5 and got[0, 0, :3] == pytest.approx(bg, abs=1e-6)
    assert np.abs(native - got).max() <= 1.5 / 255
    ref = V.render_matched(vol, tf, [cam], sample_distance=0.5, background=bg)[0]
    assert V.psnr(got, ref) >= 50.0


def test_screenshots_are_the_framebuffer_on_the_background(tmp_path):
    """``screenshot_vtk`` writes 8-bit RGB PNGs (no alpha), row 0 at the top, that are
    ``render_vtk``'s ``C + (1 − A)·bg`` to the 8-bit level; they read back as fit targets
    (RGB only) and a dvr render at matched settings agrees with them to ≥ 45 dB."""
    from PIL import Image

    from fit.targets import read_targets

    scene = load_scene(ROOT / "scenes" / "ct_head.toml")
    vol, tf = scene.volume, scene.transfer
    cams = _views(scene, n=2, size=36)
    cams = [cams[0], cams[1].with_size(30, 20)]  # W ≠ H: rows and columns not swapped
    bg = (0.32, 0.34, 0.43)
    d = 0.5 * min(vol.spacing)
    paths = V.screenshot_vtk(vol, tf, cams, tmp_path / "shots", sample_distance=d, background=bg)
    assert [p.name for p in paths] == ["view_000.png", "view_001.png"]
    assert sorted(p.name for p in (tmp_path / "shots").iterdir()) == ["view_000.png", "view_001.png"]
    for p, cam in zip(paths, cams):
        im = Image.open(p)
        assert im.mode == "RGB" and im.size == (cam.width, cam.height_px)
    floats = V.render_vtk(vol, tf, cams, sample_distance=d, background=bg)
    dvr_imgs = V.render_matched(vol, tf, cams, sample_distance=d, background=bg)
    for p, f, m in zip(paths, floats, dvr_imgs):
        px = np.asarray(Image.open(p), np.float32) / 255.0
        assert np.abs(px - f[..., :3]).max() <= 1.5 / 255
        assert px[0, 0] == pytest.approx(bg, abs=0.6 / 255)
        assert V.psnr(px, m[..., :3], peak=1.0) >= 45.0
    t = read_targets(paths[:1], 1, 36, 36, background=bg)
    assert t.images.shape == (1, 36, 36, 4) and not t.has_alpha.any()
    assert t.step == pytest.approx(1 / 255)
    with pytest.raises(ValueError, match="screenshot_vtk.*background"):
        V.screenshot_vtk(vol, tf, cams, tmp_path / "x", sample_distance=d, background=(2, 0, 0))


def _write(writer_cls, image, path):
    w = writer_cls()
    w.SetFileName(str(path))
    if hasattr(w, "SetFileTypeToBinary"):  # legacy writers: ASCII keeps 6 digits only
        w.SetFileTypeToBinary()
    w.SetInputData(image)
    assert w.Write() == 1


def test_vti_and_legacy_vtk_round_trip(tmp_path):
    from vtkmodules.vtkIOLegacy import vtkStructuredPointsWriter
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter

    rng = np.random.default_rng(3)
    data = rng.random((5, 4, 3)).astype(np.float32) * 100
    vol = dvr.Volume(data, spacing=(0.5, 1.25, 2.0), origin=(1.0, -2.0, 3.5))
    img = V.vtk_image_data(vol, values="raw")
    assert img.GetOrigin() == pytest.approx((1.25, -1.375, 4.5))  # the first voxel centre
    for cls, name in ((vtkXMLImageDataWriter, "v.vti"), (vtkStructuredPointsWriter, "v.vtk")):
        _write(cls, img, tmp_path / name)
        got = dvr.load_volume(tmp_path / name)
        np.testing.assert_array_equal(got.data, data)
        assert got.spacing == pytest.approx(vol.spacing) and got.origin == pytest.approx(vol.origin)
        assert got.box == "cells"
    s = scene_from_dict({"volume": {"path": "v.vti", "box": "points"},
                         "views": {"count": 1}}, base_dir=tmp_path)
    assert s.volume.box == "points" and s.volume.origin == pytest.approx(vol.origin)


def test_vtk_reader_errors(tmp_path):
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkFiltersSources import vtkSphereSource
    from vtkmodules.vtkIOLegacy import vtkPolyDataWriter
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter, vtkXMLPolyDataWriter

    sphere = vtkSphereSource()
    sphere.Update()
    _write(vtkPolyDataWriter, sphere.GetOutput(), tmp_path / "poly.vtk")
    with pytest.raises(ValueError, match=r"read_vtk_legacy\(\).*STRUCTURED_POINTS.*POLYDATA"):
        dvr.load_volume(tmp_path / "poly.vtk")
    _write(vtkXMLPolyDataWriter, sphere.GetOutput(), tmp_path / "poly.vti")
    with pytest.raises(ValueError, match=r"read_vti\(\).*ImageData"):
        dvr.load_volume(tmp_path / "poly.vti")
    vol = dvr.Volume(np.ones((3, 3, 3), np.float32), value_range=(0, 1))
    img = V.vtk_image_data(vol)
    rgb = numpy_support.numpy_to_vtk(np.ones((27, 3), np.float32), deep=True)
    img.GetPointData().SetScalars(rgb)
    _write(vtkXMLImageDataWriter, img, tmp_path / "rgb.vti")
    with pytest.raises(ValueError, match=r"read_vti\(\).*one-component.*3 components"):
        dvr.load_volume(tmp_path / "rgb.vti")
    img.GetPointData().RemoveArray(0)
    _write(vtkXMLImageDataWriter, img, tmp_path / "empty.vti")
    with pytest.raises(ValueError, match=r"read_vti\(\).*one scalar point array.*no data arrays"):
        dvr.load_volume(tmp_path / "empty.vti")
    (tmp_path / "junk.vtk").write_text("not a vtk file\n")
    with pytest.raises(ValueError, match=r"read_vtk_legacy\(\).*legacy VTK file"):
        dvr.load_volume(tmp_path / "junk.vtk")


def test_without_vtk_the_error_names_the_extra(tmp_path, monkeypatch, capsys):
    """VTK missing: one clear error naming the 'vtk' extra, from the readers, the renderer
    and the command line (exit 2, one line)."""
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter

    from dvr.cli import main
    from dvr.io.vtkfiles import VTKMissing

    vol = dvr.Volume(np.ones((3, 3, 3), np.float32), value_range=(0, 1))
    _write(vtkXMLImageDataWriter, V.vtk_image_data(vol), tmp_path / "v.vti")
    monkeypatch.setitem(sys.modules, "vtk", None)  # `import vtk` now fails
    with pytest.raises(VTKMissing, match=r"read_vti\(\): parameter 'vtk'.*'vtk' extra"):
        dvr.load_volume(tmp_path / "v.vti")
    with pytest.raises(ImportError, match=r"render_vtk\(\).*pip install -e '\.\[vtk\]'"):
        V.render_vtk(vol, dvr.TransferFunction.constant(0.1, 0.1), dvr.Camera((9, 9, 9), (1, 1, 1)),
                     sample_distance=0.5)
    capsys.readouterr()
    assert main(["crosscheck", str(ROOT / "scenes" / "fuel.toml"), "--renderer", "vtk",
                 "--out", str(tmp_path / "xc")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'vtk' extra" in err[0], err


def test_property_and_argument_errors():
    scene = load_scene(ROOT / "scenes" / "fuel.toml")
    vol, tf = scene.volume, scene.transfer
    cam = _views(scene, n=1, size=8)[0]
    with pytest.raises(ValueError, match=r"render_vtk\(\): parameter 'mapper' got 'metal'"):
        V.render_vtk(vol, tf, [cam], sample_distance=0.5, mapper="metal")
    with pytest.raises(ValueError, match=r"render_vtk\(\): parameter 'sample_distance' got -1"):
        V.render_vtk(vol, tf, [cam], sample_distance=-1)
    with pytest.raises(ValueError, match=r"vtk_volume_property\(\): parameter 'unit_distance'"):
        V.vtk_volume_property(tf, 0.0)
    glow = dvr.TransferFunction(np.full((2, 3), 0.1), np.zeros(2))  # emission, no absorption
    with pytest.warns(UserWarning, match="emits .* where it does not absorb"):
        V.vtk_volume_property(glow, 1.0)
    bright = dvr.TransferFunction(np.full((2, 3), 0.2), np.full(2, 0.1))  # colour q/κ = 2
    with pytest.warns(UserWarning, match="colour q/κ reaches 2.*clamps"):
        V.vtk_volume_property(bright, 1.0)
    # c = q/κ on the samples; α = 1 − exp(−κu)
    prop = V.vtk_volume_property(tf, 2.0, samples=64)
    s = 0.6
    rgb = prop.GetRGBTransferFunction().GetColor(s)
    kap = tf.absorption_at(s)
    assert rgb == pytest.approx(tf.emission_at(s) / kap, rel=2e-3)
    assert prop.GetScalarOpacity().GetValue(s) == pytest.approx(1 - np.exp(-2 * kap), rel=2e-3)


def test_cli_crosscheck_vtk(tmp_path, capsys):
    from dvr.cli import main

    scene = str(ROOT / "scenes" / "nucleon.toml")
    rc = main(["crosscheck", scene, "--renderer", "vtk", "--width", "32", "--camera", "2",
               "--out", str(tmp_path / "xc"), "--quiet"])
    assert rc == 0
    m = json.loads((tmp_path / "xc" / "metrics.json").read_text())
    assert m["passed"] and m["views"][0]["camera"] == 2 and m["views"][0]["psnr_db"] >= 50
    html = (tmp_path / "xc" / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') == 3 and "PASSED" in html
    assert (tmp_path / "xc" / "vtk_2.exr").is_file() and (tmp_path / "xc" / "dvr_2.exr").is_file()
    capsys.readouterr()
    # a bar it cannot meet fails the check (exit 1) rather than passing silently
    assert main(["crosscheck", scene, "--renderer", "vtk", "--width", "16", "--camera", "0",
                 "--min-psnr", "200", "--out", str(tmp_path / "hi"), "--quiet"]) == 1
    for bad in (["--renderer", "blender"], ["--vtk-mapper", "cpu"],
                ["--renderer", "vtk", "--vtk-mapper", "metal"],
                ["--renderer", "vtk", "--mode", "emission"],
                ["--renderer", "vtk", "--camera", "99"]):
        capsys.readouterr()
        assert main(["crosscheck", scene, "--out", str(tmp_path / "no"), *bad]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("dvr crosscheck: error:"), err
