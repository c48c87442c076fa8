"""Checks of the export of fitted transfer functions to ParaView and 3D Slicer
(``dvr.io.presets.export_colors``/``to_paraview``, ``dvr.io.slicer``).

Method: closed forms — an exported visible colour is q/κ of its knot, an opacity
α = 1 − e^{−κu}, an invisible knot's colour the linear interpolation of its visible
neighbours' — checked to 1e-12; the regression of the main job (an air knot of κ = 2.5e-11
with q/κ = 23 made the old export divide every colour by 23); round trips through
``from_paraview`` and ``.vp`` files; and the CT-Bone preset against the numbers of
Slicer's ``presets.xml``, typed here from that file.
"""

import json

import numpy as np
import pytest

import dvr
from dvr.io.presets import ALPHA_FLOOR, export_colors, from_paraview, to_paraview, write_paraview
from dvr.io.slicer import (SLICER_PRESETS, SlicerProperty, parse_vp, read_slicer_preset, read_vp,
                           slicer_preset_names, to_slicer, write_vp)

VR = (-1024.0, 3071.0)


def _fitted_tf():
    """An air knot (κ = 2.5e-11, q/κ = 23, the main job's), visible knots with colours in
    [0, 1], one with q/κ = 1.6 in red, and a κ = 0 knot with emission."""
    k = np.array([2.5e-11, 0.02, 0.05, 0.3, 0.0, 0.8, 1.2])
    c = np.array([[23.0, 23.0, 23.0], [0.9, 0.5, 0.2], [0.7, 0.6, 0.1], [1.6, 0.8, 0.4],
                  [0.0, 0.0, 0.0], [0.3, 0.9, 0.5], [1.0, 1.0, 1.0]])
    q = c * k[:, None]
    q[4] = [0.05, 0.04, 0.03]  # emission where κ = 0
    return dvr.TransferFunction(q, k)


def test_air_knot_does_not_set_the_colours():
    """The regression: exported colours of the visible knots are their q/κ (scale 1)."""
    tf, u = _fitted_tf(), 2.0
    pv = to_paraview(tf, value_range=VR, unit_distance=u)
    rgb = np.asarray(pv["RGBPoints"]).reshape(-1, 4)
    op = np.asarray(pv["Points"]).reshape(-1, 4)
    assert pv["dvrEmissionScale"] == 1.0
    np.testing.assert_allclose(rgb[:, 0], VR[0] + tf.positions * (VR[1] - VR[0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(op[:, 1], -np.expm1(-tf.absorption * u), rtol=1e-14, atol=0)
    vis = [1, 2, 5, 6]  # α ≥ 1e-3 per u = 2, colour ≤ 1
    want = tf.emission[vis] / tf.absorption[vis, None]
    print(f"visible colours exported {rgb[vis, 1:].round(6).tolist()}, q/κ {want.round(6).tolist()}")
    np.testing.assert_allclose(rgb[vis, 1:], want, rtol=0, atol=1e-6)
    np.testing.assert_allclose(rgb[vis, 1:], want, rtol=1e-12, atol=0)
    # the air knot takes the colour of its visible neighbour (constant beyond the first)
    np.testing.assert_allclose(rgb[0, 1:], want[0], rtol=1e-12)
    # the κ = 0 knot: linear between knots 3 (clipped (1, 0.8, 0.4)) and 5
    np.testing.assert_allclose(rgb[4, 1:], 0.5 * (np.array([1.0, 0.8, 0.4]) + want[2]), rtol=1e-12)


def test_clipped_and_lost_are_reported():
    tf = _fitted_tf()
    ex = export_colors(tf, unit_distance=2.0, value_range=VR)
    kinds = {(e.knot, e.kind) for e in ex.losses}
    for e in ex.losses:
        print(e)
    assert kinds == {(3, "clipped"), (4, "emission")}
    clip = next(e for e in ex.losses if e.kind == "clipped")
    assert clip.amount == pytest.approx(1.6, rel=1e-12) and "clipped to (1, 0.8, 0.4)" in clip.text
    np.testing.assert_allclose(ex.color[3], [1.0, 0.8, 0.4], rtol=1e-12)
    lost = next(e for e in ex.losses if e.kind == "emission")
    assert lost.amount == pytest.approx(0.05) and "κ = 0 has no ParaView" in lost.text
    assert "value 1706)" in lost.text  # -1024 + (4/6)·4095
    # an identifiability mask: knot 5 (visible, colour (0.3, 0.9, 0.5)) stops setting it
    mask = np.ones(tf.knots, bool)
    mask[5] = False
    ex2 = export_colors(tf, unit_distance=2.0, visible=mask)
    np.testing.assert_allclose(ex2.color[5], 0.5 * (ex2.color[4] + ex2.color[6]), rtol=1e-12)
    assert (5, "emission") in {(e.knot, e.kind) for e in ex2.losses}
    assert not ex2.visible[5] and ex.visible[5] and not ex.visible[0]
    # the floor: the air knot's α is far below it; an opaque knot is reported too
    assert 1 - np.exp(-2.5e-11 * 2.0) < ALPHA_FLOOR
    opaque = dvr.TransferFunction([[0.1] * 3, [1.0] * 3], [0.1, 20.0])
    assert [e.kind for e in export_colors(opaque).losses] == ["opaque"]
    with pytest.raises(ValueError, match=r"export_colors\(\): parameter 'visible'"):
        export_colors(tf, visible=[True, False])
    with pytest.raises(ValueError, match=r"to_paraview\(\): parameter 'value_range'"):
        to_paraview(tf, value_range=(5.0, 5.0))


def test_paraview_round_trip_with_the_value_range(tmp_path):
    """Visible knots with c ≤ 1 come back from from_paraview to float precision."""
    tf, u = _fitted_tf(), 0.5
    path = tmp_path / "fit.json"
    lost = write_paraview(path, tf, value_range=VR, unit_distance=u)
    assert [e.kind for e in lost] == ["clipped", "emission"]
    back = from_paraview(path, knots=tf.knots, value_range=VR, unit_distance=u)
    np.testing.assert_allclose(back.absorption, tf.absorption, rtol=1e-12, atol=1e-18)
    good = [1, 2, 5, 6]
    e = np.abs(back.emission[good] - tf.emission[good]).max() / tf.emission[good].max()
    print(f"ParaView round trip: κ max rel. error "
          f"{np.abs(back.absorption / np.maximum(tf.absorption, 1e-300) - 1)[tf.absorption > 0].max():.1e}, "
          f"q of visible knots {e:.1e}")
    assert e < 1e-12
    # the file holds raw values: read without value_range, x_0..x_last still maps to 0..1
    np.testing.assert_allclose(from_paraview(path, knots=tf.knots, unit_distance=u).absorption,
                               back.absorption, rtol=1e-12)
    assert json.loads(path.read_text())[0]["dvrUnitDistance"] == u


def test_vp_write_read_round_trip(tmp_path):
    tf = _fitted_tf()
    path = tmp_path / "fit.vp"
    lost = write_vp(path, tf, value_range=VR, name="fit")
    lines = path.read_text().splitlines()
    assert len(lines) == 9 and lines[:2] == ["1", "0"] and lines[7] == "4 0.0 1.0 255.0 1.0"
    assert lines[6].split()[0] == str(2 * tf.knots) and lines[8].split()[0] == str(4 * tf.knots)
    prop = read_vp(path)
    want, _ = to_slicer(tf, value_range=VR)
    for a in ("scalar_opacity", "gradient_opacity", "color"):
        assert np.array_equal(getattr(prop, a), getattr(want, a)), a  # exact: repr is exact
    np.testing.assert_allclose(prop.scalar_opacity[:, 1], -np.expm1(-tf.absorption), rtol=1e-14)
    assert {e.kind for e in lost} == {"clipped", "emission"}
    back = prop.transfer_function(knots=tf.knots, value_range=VR)
    np.testing.assert_allclose(back.absorption, tf.absorption, rtol=1e-12, atol=1e-18)
    g, gamma = prop.gradient
    assert g.tolist() == [0.0, 255.0] and gamma.tolist() == [1.0, 1.0]
    # a property is written as it is
    p2 = tmp_path / "again.vp"
    write_vp(p2, prop)
    assert p2.read_text() == path.read_text()


def test_slicer_ct_bone_is_the_file_s_numbers(tmp_path):
    """CT-Bone of Slicer's presets.xml: scalarOpacity="8 -3024 0 -16.4458 0 641.385
    0.715686 3071 0.705882", colorTransfer="16 -3024 0 0 0 -16.4458 0.729412 0.254902
    0.301961 641.385 0.905882 0.815686 0.552941 3071 1 1 1", gradientOpacity="4 0 1 255 1",
    shade 1, ambient 0.1, diffuse 0.9, specular 0.2, specular power 10."""
    assert slicer_preset_names() == ["CT-AAA", "CT-Bone", "MR-Default"]
    p = read_slicer_preset("CT-Bone")
    assert p.name == "CT-Bone"
    assert p.scalar_opacity.tolist() == [[-3024, 0], [-16.4458, 0], [641.385, 0.715686],
                                         [3071, 0.705882]]
    assert p.color.tolist() == [[-3024, 0, 0, 0], [-16.4458, 0.729412, 0.254902, 0.301961],
                                [641.385, 0.905882, 0.815686, 0.552941], [3071, 1, 1, 1]]
    assert p.gradient_opacity.tolist() == [[0, 1], [255, 1]]
    assert (p.interpolation, p.shade, p.ambient, p.diffuse, p.specular, p.specular_power) == (
        1, 1, 0.1, 0.9, 0.2, 10.0)
    # its TF at raw values: α(641.385) = 0.715686 per 1 mm, colour there the file's
    tf = p.transfer_function(knots=3, value_range=(641.385 - 1000, 641.385 + 1000))
    assert tf.absorption[1] == pytest.approx(-np.log(1 - 0.715686), rel=1e-12)
    np.testing.assert_allclose(tf.emission[1] / tf.absorption[1], [0.905882, 0.815686, 0.552941],
                               rtol=1e-12)
    # the same from the XML file by name, from a .vp Slicer would write, and the errors
    assert read_slicer_preset(SLICER_PRESETS, name="CT-Bone").color.tolist() == p.color.tolist()
    assert read_slicer_preset(SLICER_PRESETS).name == "CT-AAA"
    vp = tmp_path / "bone.vp"
    vp.write_text("1\n1\n0.9\n0.1\n0.2\n10\n8 -3024 0 -16.4458 0 641.385 0.715686 3071 0.705882\n"
                  "4 0 1 255 1\n16 -3024 0 0 0 -16.4458 0.729412 0.254902 0.301961 641.385 "
                  "0.905882 0.815686 0.552941 3071 1 1 1\n")
    q = read_slicer_preset(vp)
    assert q.color.tolist() == p.color.tolist() and (q.diffuse, q.ambient) == (0.9, 0.1)
    assert read_slicer_preset("MR-Default").scalar_opacity[-1].tolist() == [1024, 0.5]
    with pytest.raises(ValueError, match=r"read_slicer_preset\(\): parameter 'name_or_file' got "
                                         r"'CT-Nope'; valid: one of the presets"):
        read_slicer_preset("CT-Nope")
    with pytest.raises(ValueError, match=r"parse_vp\(\): parameter 'line 7 \(scalar opacity\)'"):
        parse_vp("1\n1\n0.9\n0.1\n0.2\n10\n8 0 0 1\n4 0 1 255 1\n8 0 0 0 0 1 1 1 1\n")
    with pytest.raises(ValueError, match="the 9 lines"):
        parse_vp("1\n1\n")
    with pytest.raises(FileNotFoundError):
        read_vp(tmp_path / "missing.vp")
    assert isinstance(p, SlicerProperty)


def test_the_reimported_preset_renders_as_the_fit():
    """What ParaView shows (the preset read back at emission scale 1, as ParaView ignores
    dvrEmissionScale) renders like the TF itself: only the air knot's emission, 23·2.5e-11
    per world unit, is lost. The old export (scale 23 from the air knot) was 23× darker."""
    k = np.array([2.5e-11, 0.02, 0.3, 0.8])
    c = np.array([[23.0] * 3, [0.9, 0.5, 0.2], [0.4, 0.8, 0.6], [1.0, 0.9, 0.7]])
    tf = dvr.TransferFunction(c * k[:, None], k)
    data = np.linspace(0.0, 1.0, 6 ** 3).reshape(6, 6, 6).astype(np.float32)
    vol = dvr.Volume(data, spacing=(1.0, 1.0, 1.0), value_range=(0.0, 1.0))
    cam = dvr.Camera((3.0, -12.0, 3.0), (3.0, 3.0, 3.0), width=4, height_px=4,
                     projection="orthographic", height=5.0)
    u = 1.0
    back = from_paraview(to_paraview(tf, unit_distance=u), knots=tf.knots, unit_distance=u,
                         emission_scale=1.0)
    img, img_back = dvr.render(vol, tf, cam, step=0.25), dvr.render(vol, back, cam, step=0.25)
    d = np.abs(img_back - img).max()
    print(f"fit vs re-imported preset: max |ΔRGBA| {d:.1e} (image peak {img[..., :3].max():.3f})")
    assert img[..., :3].max() > 0.1 and d < 1e-6
    old = dvr.TransferFunction(tf.emission / 23.0, tf.absorption)  # the old export, in ParaView
    assert np.abs(dvr.render(vol, old, cam, step=0.25)[..., :3] - img[..., :3]).max() > 0.05
