"""Checks of ``dvr.io.presets`` (ParaView presets and CSV control points).

Method: the unit mapping by rendering (a slab of thickness u of an imported opacity α has
opacity α); the colour spaces against published values (Moreland's "Cool to Warm" is grey
0.865 in the middle) and against their own definitions (Lab round trip, HSV short way
round the hue circle); vtkPiecewiseFunction's midpoint/sharpness rules at chosen points;
and round trips TF → preset → TF, preset → TF → preset and TF → CSV → TF.
"""

import json

import numpy as np
import pytest

import dvr
from dvr.io.presets import (eval_color, eval_opacity, from_paraview, kappa_to_opacity,
                            opacity_to_kappa, read_csv, to_paraview, write_csv, write_paraview)

COOL_TO_WARM = {
    "Name": "Cool to Warm", "ColorSpace": "Diverging", "NanColor": [1, 1, 0],
    "RGBPoints": [0.0, 0.231373, 0.298039, 0.752941, 1.0, 0.705882, 0.0156863, 0.14902],
    "Points": [0.0, 0.0, 0.5, 0.0, 1.0, 0.8, 0.5, 0.0],
}


def _random_tf(R=9, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    k = 0.05 + rng.random(R)
    c = rng.random((R, 3))
    return dvr.TransferFunction(scale * c * k[:, None], k)


def test_opacity_unit_distance_by_rendering():
    """α = 0.3 per u = 4 world units → κ = −ln(0.7)/4; an orthographic ray through a slab
    of thickness 4 of that material has A = 0.3, and a colour-c slab RGB = c·α."""
    u, alpha, c = 4.0, 0.3, (0.2, 0.9, 0.5)
    preset = {"ColorSpace": "RGB", "RGBPoints": [0, *c, 1, *c],
              "Points": [0, alpha, 0.5, 0, 1, alpha, 0.5, 0]}
    tf = from_paraview(preset, knots=4, unit_distance=u)
    np.testing.assert_allclose(tf.absorption, -np.log(1 - alpha) / u, rtol=1e-12)
    vol = dvr.Volume(np.full((4, 4, 4), 0.5, np.float32), spacing=(1.0, 1.0, 1.0), value_range=(0.0, 1.0))
    cam = dvr.Camera((2.0, -10.0, 2.0), (2.0, 2.0, 2.0), width=2, height_px=2,
                     projection="orthographic", height=1.0)
    img = dvr.render(vol, tf, cam, step=0.25)
    print(f"slab of thickness u: A = {img[0, 0, 3]:.6f} (α = {alpha}), RGB {img[0, 0, :3]} "
          f"(c·α = {np.multiply(c, alpha)})")
    np.testing.assert_allclose(img[..., 3], alpha, atol=1e-6)
    np.testing.assert_allclose(img[0, 0, :3], np.multiply(c, alpha), atol=1e-6)
    np.testing.assert_allclose(kappa_to_opacity(opacity_to_kappa([0.0, 0.5, 0.9], u), u),
                               [0.0, 0.5, 0.9], atol=1e-15)
    assert np.isfinite(opacity_to_kappa(1.0))


def test_diverging_cool_to_warm_midpoint():
    pts = np.asarray(COOL_TO_WARM["RGBPoints"]).reshape(-1, 4)
    c = eval_color(pts, [0.0, 0.5, 1.0], "Diverging")
    print(f"Cool to Warm at 0, 0.5, 1: {np.round(c, 4).tolist()}")
    np.testing.assert_allclose(c[0], pts[0, 1:], atol=1e-12)
    np.testing.assert_allclose(c[2], pts[1, 1:], atol=1e-12)
    np.testing.assert_allclose(c[1], 0.8654, atol=2e-3)


def test_lab_and_hsv_interpolation():
    pts = np.array([[0, 1, 0, 0], [1, 0, 0, 1]], float)  # red → blue
    lab = eval_color(pts, [0.0, 1.0], "Lab")
    np.testing.assert_allclose(lab, [[1, 0, 0], [0, 0, 1]], atol=1e-3)
    # HSV: red (h 0) → blue (h 2/3) goes the short way through magenta (h 5/6)
    hsv = eval_color(pts, [0.5], "HSV")[0]
    np.testing.assert_allclose(hsv, [1, 0, 1], atol=1e-12)
    step = eval_color(pts, [0.3, 0.99], "Step")
    np.testing.assert_allclose(step, [[1, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError, match="parameter 'color_space'"):
        eval_color(pts, [0.5], "Luv")


def test_piecewise_function_midpoint_and_sharpness():
    lin = np.array([[0, 0, 0.5, 0], [1, 1, 0.5, 0]], float)
    np.testing.assert_allclose(eval_opacity(lin, [0.25, 0.5]), [0.25, 0.5])
    mid = np.array([[0, 0, 0.25, 0], [1, 1, 0.5, 0]], float)
    np.testing.assert_allclose(eval_opacity(mid, [0.25, 0.125, 0.625]), [0.5, 0.25, 0.75])
    step = np.array([[0, 0, 0.5, 1], [1, 1, 0.5, 0]], float)
    np.testing.assert_allclose(eval_opacity(step, [0.49, 0.51]), [0, 1])
    sharp = np.array([[0, 0.2, 0.5, 0.5], [1, 0.8, 0.5, 0]], float)
    v = eval_opacity(sharp, [0.1, 0.5, 0.9])
    print(f"sharpness 0.5 at 0.1, 0.5, 0.9: {v}")
    assert v[1] == pytest.approx(0.5) and 0.2 <= v[0] < 0.2 + 0.6 * 0.1 and v[2] > 0.8 - 0.6 * 0.1


def test_tf_to_preset_to_tf_round_trip(tmp_path):
    """dvr-to-dvr with the opt-in emission scale "auto": colours up to 2.5 are kept by a
    scale of about 2.5 recorded in the file, and the TF comes back exactly."""
    tf = _random_tf(scale=2.5)
    path = tmp_path / "preset.json"
    lost = write_paraview(path, tf, name="rt", unit_distance=3.0, emission_scale="auto")
    doc = json.loads(path.read_text())
    raw = (tf.emission / tf.absorption[:, None]).max()
    assert doc[0]["Name"] == "rt" and doc[0]["dvrEmissionScale"] == pytest.approx(raw, rel=1e-12)
    assert lost == []
    back = from_paraview(path, knots=tf.knots)  # scale and unit distance from the file
    e = max(np.abs(back.emission - tf.emission).max(),
            np.abs(back.absorption - tf.absorption).max())
    print(f"TF → ParaView JSON → TF: max error {e:.1e} (emission scale "
          f"{doc[0]['dvrEmissionScale']:.4f})")
    assert e < 1e-12
    assert from_paraview(path, name="rt", knots=tf.knots).knots == tf.knots
    with pytest.raises(ValueError, match="parameter 'name'"):
        from_paraview(path, name="nope")
    with pytest.raises(ValueError, match="to_paraview.*parameter 'emission_scale'"):
        to_paraview(tf, emission_scale=0.0)
    # the default, scale 1 (what ParaView renders): colours above 1 are clipped and reported
    pv = to_paraview(tf, unit_distance=3.0)
    assert pv["dvrEmissionScale"] == 1.0 and max(pv["RGBPoints"][1::4] + pv["RGBPoints"][2::4]
                                                 + pv["RGBPoints"][3::4]) == 1.0


def test_preset_to_tf_to_preset_round_trip():
    """A preset with one point per knot and an RGB space comes back as it was."""
    R = 11
    rng = np.random.default_rng(2)
    x = np.linspace(-1.0, 3.0, R)
    rgb = np.column_stack([x, rng.random((R, 3))])
    op = np.column_stack([x, 0.9 * rng.random(R), np.full(R, 0.5), np.zeros(R)])
    preset = {"Name": "p", "ColorSpace": "RGB", "RGBPoints": rgb.ravel().tolist(),
              "Points": op.ravel().tolist()}
    tf = from_paraview(preset, knots=R, unit_distance=2.0)
    out = to_paraview(tf, value_range=(-1.0, 3.0), unit_distance=2.0, emission_scale=1.0)
    e = max(np.abs(np.asarray(out["RGBPoints"]) - rgb.ravel()).max(),
            np.abs(np.asarray(out["Points"]) - op.ravel()).max())
    print(f"ParaView preset → TF → preset: max error {e:.1e}")
    assert e < 1e-12
    # Cool to Warm as a list, first preset, default ramp when "Points" is absent
    tf2 = from_paraview([{k: v for k, v in COOL_TO_WARM.items() if k != "Points"}], knots=5)
    np.testing.assert_allclose(kappa_to_opacity(tf2.absorption),
                               np.linspace(0, 1, 5).clip(0, 1 - 1e-6))


def test_value_range_maps_raw_values():
    preset = {"ColorSpace": "RGB", "RGBPoints": [1000, 1, 1, 1, 2000, 1, 1, 1],
              "Points": [1000, 0.0, 0.5, 0.0, 2000, 0.5, 0.5, 0.0]}
    tf = from_paraview(preset, knots=5, value_range=(0.0, 4000.0))
    # s = 0.25 ↔ 1000, s = 0.5 ↔ 2000: α(0.5) = 0.5, α(0.75) = 0.5 (clamped), α(0) = 0
    np.testing.assert_allclose(kappa_to_opacity(tf.absorption), [0, 0, 0.5, 0.5, 0.5], atol=1e-12)


@pytest.mark.parametrize("columns", ["emission", "kappa", "opacity"])
def test_csv_round_trip(tmp_path, columns):
    tf = _random_tf(R=7, seed=3)
    path = tmp_path / f"tf_{columns}.csv"
    write_csv(path, tf, columns=columns, unit_distance=2.0)
    head = path.read_text().splitlines()[0]
    back = read_csv(path, knots=tf.knots, unit_distance=2.0)
    e = max(np.abs(back.emission - tf.emission).max(),
            np.abs(back.absorption - tf.absorption).max())
    print(f"CSV ({head}): max round-trip error {e:.1e}")
    assert e < 1e-12


def test_csv_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("s,red,green,blue,kappa\n0,0,0,0,0\n1,1,1,1,1\n")
    with pytest.raises(ValueError, match="parameter 'header'"):
        read_csv(p)
    p.write_text("value,r,g,b,opacity\n0,0,0,0,0\n10,1,1,1,0.5\n")
    with pytest.raises(ValueError, match="parameter 'value_range'"):
        read_csv(p)
    tf = read_csv(p, knots=3, value_range=(0, 10))
    np.testing.assert_allclose(kappa_to_opacity(tf.absorption), [0, 0.25, 0.5], atol=1e-12)
    with pytest.raises(FileNotFoundError):
        read_csv(tmp_path / "missing.csv")
