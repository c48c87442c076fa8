"""ParaView state (``.pvsm``) and camera (``.pvcc``) files (``dvr.io.paraview_state``): the
fixtures' numbers, the transfer function at its knots by hand, cameras whose renders put a
point where the projection says, ``dvr scene-from-paraview`` and its one-line errors."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from dvr import TransferFunction, Volume, render
from dvr.cli import main
from dvr.io import load_scene, read_paraview_camera, read_paraview_state
from dvr.io.paraview_state import DEFAULT_STEP, scene_doc_from_paraview

DATA = Path(__file__).parent / "data"
PVSM = DATA / "volume_view.pvsm"
PVCC = DATA / "side_ortho.pvcc"
U = 1.7320508075688772  # ScalarOpacityUnitDistance of the fixture


def test_state_numbers():
    s = read_paraview_state(PVSM)
    (c,) = s.cameras
    assert c.position == (8.0, -33.0, 16.0) and c.focal_point == (8.0, 7.0, 6.0)
    assert c.view_up == (0.0, 0.0, 1.0) and c.view_angle == 32.0
    assert c.parallel_projection is False and c.parallel_scale == 11.5 and c.view_size == (32, 24)
    assert s.background == (0.1, 0.2, 0.3) and s.color_space == "Diverging"
    assert s.rgb_points[:4] == [10.0, 0.231373, 0.298039, 0.752941] and len(s.rgb_points) == 12
    assert s.opacity_points == [10.0, 0.0, 0.5, 0.0, 40.0, 0.2, 0.5, 0.0, 110.0, 0.8, 0.5, 0.0]
    assert s.unit_distance == U and s.sample_distance is None and s.value_range == (10.0, 110.0)
    assert s.orientation_axes is True
    cam = c.to_camera(32, 24)
    assert cam.projection == "pinhole" and cam.fov == 32.0 and (cam.width, cam.height_px) == (32, 24)


def test_camera_file_numbers():
    c = read_paraview_camera(PVCC)
    assert c.position == (48.0, 7.0, 6.0) and c.focal_point == (8.0, 7.0, 6.0)
    assert c.parallel_projection is True and c.parallel_scale == 8.0 and c.view_size is None
    cam = c.to_camera(32, 24)
    assert cam.projection == "orthographic" and cam.height == 16.0  # 2 · ParallelScale


def test_transfer_at_knots_by_hand():
    # 11 knots over x in [10, 110]: knot k is x = 10 + 10 k; the opacity is linear between
    # its points (midpoint 0.5, sharpness 0), κ = −ln(1 − α)/u, q = colour · κ
    tf = read_paraview_state(PVSM).transfer(11)
    alpha = np.interp(10 + 10 * np.arange(11), [10, 40, 110], [0.0, 0.2, 0.8])
    np.testing.assert_allclose(tf.absorption, -np.log1p(-alpha) / U, rtol=1e-12, atol=1e-15)
    assert tf.absorption[3] == pytest.approx(-math.log(0.8) / U, rel=1e-12)
    # x = 60 is the Diverging map's middle point, grey 0.865003 (to the 1e-5 of its Lab round trip)
    np.testing.assert_allclose(tf.emission[5], 0.865003 * tf.absorption[5], rtol=5e-5)
    np.testing.assert_allclose(tf.emission[0], 0.0)


def test_uninitialised_opacity_range_is_rescaled_and_sample_distance(tmp_path):
    text = PVSM.read_text()
    text = text.replace('<Element index="0" value="10"/>\n        <Element index="1" value="0"/>',
                        '<Element index="0" value="0"/>\n        <Element index="1" value="0"/>')
    text = text.replace('<Element index="4" value="40"/>\n        <Element index="5" value="0.2"/>',
                        '<Element index="4" value="0.3"/>\n        <Element index="5" value="0.2"/>')
    text = text.replace('<Element index="8" value="110"/>\n        <Element index="9" value="0.8"/>',
                        '<Element index="8" value="1"/>\n        <Element index="9" value="0.8"/>')
    i = text.index('id="7000.ScalarRangeInitialized"')
    text = text[:i] + text[i:].replace('value="1"', 'value="0"', 1)
    rep = '<Property name="Visibility" id="5000.Visibility"'
    text = text.replace(rep, '<Property name="AutoAdjustSampleDistances" id="5000.A" number_of_elements="1">'
                             '<Element index="0" value="0"/></Property>'
                             '<Property name="SampleDistance" id="5000.S" number_of_elements="1">'
                             '<Element index="0" value="0.3"/></Property>' + rep)
    p = tmp_path / "s.pvsm"
    p.write_text(text)
    s = read_paraview_state(p)
    np.testing.assert_allclose(s.opacity_points[::4], [10.0, 40.0, 110.0], rtol=1e-15)
    assert s.sample_distance == 0.3
    # the fixed sample distance in world units becomes dvr's step in units of the smallest
    # spacing: 0.3 / 0.5 = 0.6
    import nrrd

    vol = tmp_path / "v.nrrd"
    nrrd.write(str(vol), np.zeros((4, 5, 6), np.float32), {"spacings": [0.5, 0.75, 2.0]})
    doc = scene_doc_from_paraview(s, vol, tmp_path / "s.toml")
    assert doc["render"]["step"] == pytest.approx(0.6, rel=1e-12)
    assert doc["render"]["samples"] == "vtk"  # VTK's sample positions
    assert scene_doc_from_paraview(read_paraview_state(PVSM), vol, tmp_path / "s.toml")[
        "render"]["step"] == 1.0  # automatic: one (smallest) voxel spacing


def _blob_volume(center, shape=(13, 15, 17), sigma=1.0):
    """A Gaussian blob at ``center`` (world units); voxel centres on the integers
    (origin −0.5, spacing 1), data [z, y, x]."""
    z, y, x = np.meshgrid(*(np.arange(n, dtype=np.float64) for n in shape), indexing="ij")
    r2 = (x - center[0]) ** 2 + (y - center[1]) ** 2 + (z - center[2]) ** 2
    return Volume(np.exp(-r2 / (2 * sigma ** 2)).astype(np.float32), (1.0, 1.0, 1.0),
                  (-0.5, -0.5, -0.5), (0.0, 1.0), box="points")


def _centroid(img):
    w = img[..., 0].astype(np.float64)
    r, c = np.mgrid[:w.shape[0], :w.shape[1]] + 0.5  # pixel centres
    return float((w * c).sum() / w.sum()), float((w * r).sum() / w.sum())


EMIT = TransferFunction(np.linspace(0, 1, 8)[:, None] ** 2 * np.ones((1, 3)), np.zeros(8))


def test_focal_point_lands_in_the_image_centre():
    cam = read_paraview_state(PVSM).cameras[0].to_camera(32, 24)
    img = render(_blob_volume((8.0, 7.0, 6.0)), EMIT, [cam])[0]
    x, y = _centroid(img)
    assert abs(x - 16.0) < 0.02 and abs(y - 12.0) < 0.02, (x, y)


def test_orthographic_offset_by_hand():
    # looking down −x with up +z: right = forward × up = +y; one world unit is
    # H / (2·ParallelScale) = 24/16 = 1.5 pixels; row 0 is the top
    cam = read_paraview_camera(PVCC).to_camera(32, 24)
    img = render(_blob_volume((8.0, 10.0, 8.0)), EMIT, [cam])[0]
    x, y = _centroid(img)
    assert abs(x - (16 + 3 * 1.5)) < 0.02 and abs(y - (12 - 2 * 1.5)) < 0.02, (x, y)


def test_cli_writes_a_scene_that_loads(tmp_path, capsys):
    vol = tmp_path / "vol" / "blob.npy"
    vol.parent.mkdir()
    np.save(vol, 10 + 100 * _blob_volume((8.0, 7.0, 6.0)).data)
    out = tmp_path / "scene" / "pv.toml"
    out.parent.mkdir()
    with pytest.warns(UserWarning) as rec:
        assert main(["scene-from-paraview", str(PVSM), "--volume", str(vol), "--out", str(out),
                     "--camera", str(PVCC), "--knots", "16"]) == 0
    assert [str(w.message) for w in rec] == [
        "volume_view.pvsm shows the orientation axes (OrientationAxesVisibility = 1): leave them "
        "out of the fit with dvr fit --mask-rect VIEW:x0,y0,x1,y1 (or hide them before the screenshots)"]
    assert capsys.readouterr().out.strip() == str(out)
    sc = load_scene(out)
    assert sc.doc["volume"]["path"] == "../vol/blob.npy" and sc.doc["volume"]["box"] == "points"
    assert sc.volume.value_range == (10.0, 110.0) and (sc.width, sc.height) == (32, 24)
    assert sc.settings.background == (0.1, 0.2, 0.3) and sc.settings.step == DEFAULT_STEP == 1.0
    assert len(sc.cameras) == 2 and sc.cameras[1].projection == "orthographic"
    assert sc.cameras[1].height == 16.0 and sc.cameras[0].fov == 32.0
    want = read_paraview_state(PVSM).transfer(16)
    np.testing.assert_allclose(sc.transfer.absorption, want.absorption, rtol=1e-12)
    np.testing.assert_allclose(sc.transfer.emission, want.emission, rtol=1e-12)
    # again without --overwrite: refused; with it: replaced
    assert main(["scene-from-paraview", str(PVSM), "--volume", str(vol), "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    no_axes = _edit(tmp_path, '<Element index="0" value="1"/>\n        <Domain name="bool" '
                              'id="4242.OrientationAxesVisibility.bool"/>',
                    '<Element index="0" value="0"/>\n        <Domain name="bool" '
                    'id="4242.OrientationAxesVisibility.bool"/>')
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no axes: no warning
        assert main(["scene-from-paraview", str(no_axes), "--volume", str(vol), "--out", str(out),
                     "--overwrite"]) == 0
    assert len(load_scene(out).cameras) == 1


def _edit(tmp_path, old, new):
    """The fixture with ``old`` replaced by ``new``, as a new file of ``tmp_path``."""
    t = PVSM.read_text()
    assert old in t
    p = tmp_path / f"bad_{len(list(tmp_path.glob('bad_*')))}.pvsm"
    p.write_text(t.replace(old, new, 1))
    return p


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    vol = tmp_path / "v.npy"
    np.save(vol, np.zeros((4, 4, 4), np.float32))
    notxml = tmp_path / "n.pvsm"
    notxml.write_text("<ParaView><unclosed></ParaView>")
    twoviews = tmp_path / "two.pvcc"
    twoviews.write_text(PVCC.read_text().replace("</PVCameraConfiguration>",
                        '<Proxy group="views" type="RenderView" id="1"/></PVCameraConfiguration>'))
    cases = [
        ([str(tmp_path / "none.pvsm")], "parameter 'path'", "an existing ParaView file"),
        ([str(notxml)], "parameter 'path'", "not well-formed"),
        ([str(PVCC)], "parameter 'path'", "root element is <ParaView> or <ServerManagerState>"),
        ([str(_edit(tmp_path, 'type="RenderView"', 'type="SpreadSheetView"'))], "parameter 'path'",
         "a render view"),
        ([str(_edit(tmp_path, '<Element index="0" value="Volume"/>', '<Element index="0" value="Surface"/>'))],
         "parameter 'path'", "UniformGridRepresentation 5000: Surface"),
        ([str(_edit(tmp_path, '<Element index="0" value="32"/>\n      </Property>',
                    '<Element index="0" value="200"/>\n      </Property>'))],
         "CameraViewAngle", "in (0, 180) degrees (found 200.0)"),
        ([str(_edit(tmp_path, '<Element index="0" value="3"/>\n        <Domain name="enum"',
                    '<Element index="0" value="4"/>\n        <Domain name="enum"'))],
         "ColorSpace", "Lab/CIEDE2000"),
        ([str(_edit(tmp_path, 'name="ViewSize" id="4242.ViewSize" number_of_elements="2">\n'
                              '        <Element index="0" value="32"/>',
                    'name="ViewSize" id="4242.ViewSize" number_of_elements="2">\n'
                    '        <Element index="0" value="3.5"/>'))], "ViewSize", "whole pixel counts"),
        ([str(PVSM), "--camera", str(twoviews)], "read_paraview_camera(): parameter 'path'",
         'one <Proxy group="views"> (found 2)'),
        ([str(PVSM), "--knots", "1"], "parameter '--knots' got 1", "an integer R >= 2"),
    ]
    for extra, where, why in cases:
        argv = ["scene-from-paraview", *extra[:1], "--volume", str(vol), "--out",
                str(tmp_path / "o.toml"), *extra[1:]]
        assert main(argv) == 2, extra
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("dvr scene-from-paraview: error: "), err
        assert where in err and why in err and "valid: " in err, err
        assert not (tmp_path / "o.toml").exists()
    assert main(["scene-from-paraview", str(PVSM), "--volume", str(tmp_path / "no.npy"), "--out",
                 str(tmp_path / "o.toml")]) == 2
    err = capsys.readouterr().err
    assert "dvr scene-from-paraview(): parameter 'volume' got" in err and "no.npy" in err
    assert main(["scene-from-paraview", str(PVSM), "--volume", str(vol), "--out",
                 str(tmp_path / "o.txt")]) == 2
    assert "ending in .toml" in capsys.readouterr().err


def test_palette_background_warns(tmp_path):
    p = _edit(tmp_path, '<Element index="0" value="0"/>\n        <Domain name="bool" '
                        'id="4242.UseColorPaletteForBackground.bool"/>',
              '<Element index="0" value="1"/>\n        <Domain name="bool" '
              'id="4242.UseColorPaletteForBackground.bool"/>')
    with pytest.warns(UserWarning, match=r"read_paraview_state\(\): bad_0\.pvsm: the view takes its "
                                         r"background from the colour palette .* using its Background "
                                         r"property \[0\.1, 0\.2, 0\.3\]"):
        assert read_paraview_state(p).background == (0.1, 0.2, 0.3)
