"""Scene files (``dvr.io.scene``) and the shipped scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dvr
from dvr.analytic import DEFAULT_BLOBS, analytic_field
from dvr.io import Scene, load_scene, save_scene, scene_from_dict
from scene_docs import make_analytic_doc

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "scenes"


# -- shipped scenes ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["ct_head", "ct_chest", "analytic"])
def test_shipped_scene_loads_and_renders(name):
    sc = load_scene(SCENES / f"{name}.toml")
    assert isinstance(sc, Scene) and sc.path == SCENES / f"{name}.toml"
    tf = sc.transfer
    assert tf is not None and tf.knots == 64
    assert tf.absorption[0] == 0.0 and np.all(tf.emission[0] == 0.0)  # air is invisible
    assert len(sc.cameras) == 8
    assert all(c.width == sc.width and c.height_px == sc.height for c in sc.cameras)
    # A small render of view 0: neither black nor fully opaque everywhere.
    img = sc.render(cameras=[sc.cameras[0].with_size(24, 24)])[0]
    assert img.shape == (24, 24, 4) and np.all(np.isfinite(img))
    a = img[..., 3]
    assert 0.9 < a.max() <= 1.0
    assert np.mean((a > 0.05) & (a < 0.9)) > 0.02  # partial opacity (skin) exists
    assert img[..., :3].max() > 0.05


def test_ct_head_scene_geometry():
    sc = load_scene(SCENES / "ct_head.toml")
    v = sc.volume
    assert v.data.shape == (93, 64, 64)
    assert v.spacing == (3.2, 3.2, 1.5) and v.origin == (0.0, 0.0, 0.0)
    assert v.value_range == (0.0, 4095.0)
    raw = dvr.load_volume(SCENES / "data" / "ct_head.nrrd")
    assert raw.value_range == (0.0, 3926.0)
    np.testing.assert_array_equal(v.data, raw.data[::-1, :, ::-1])  # flip = ["x", "z"]
    assert (sc.width, sc.height) == (128, 128)
    # orbit: distance 2 box diagonals from the box centre, elevation 15°
    for c in sc.cameras:
        off = np.asarray(c.eye) - v.center
        assert np.linalg.norm(off) == pytest.approx(2.0 * v.diagonal)
        assert np.degrees(np.arcsin(off[2] / np.linalg.norm(off))) == pytest.approx(15.0)
        assert np.allclose(c.target, v.center) and c.fov == 24.0


def test_credits_list_the_shipped_files():
    credits = (SCENES / "data" / "CREDITS.md").read_text()
    for name in ("ct_head.nrrd", "ct_chest.nrrd"):
        assert (SCENES / "data" / name).is_file()
        assert f"| {name} |" in credits
    assert "LIDC-IDRI" in credits and "vtk-data" in credits


# -- format --------------------------------------------------------------------------------
def test_analytic_volume_formula_and_defaults():
    sc = scene_from_dict(make_analytic_doc())
    v = sc.volume
    assert v.data.shape == (6, 8, 10)  # shape is [nx, ny, nz]
    assert v.spacing == (1.0, 1.0, 1.0) and v.origin == (0.0, 0.0, 0.0)
    # voxel (i, j, k) = (3, 5, 1): u = 2(i + ½)/n − 1
    u = np.array([2 * 3.5 / 10 - 1, 2 * 5.5 / 8 - 1, 2 * 1.5 / 6 - 1])
    expected = sum(a * np.exp(-np.sum((u - np.array(c)) ** 2) / (2 * s * s))
                   for *c, s, a in DEFAULT_BLOBS)
    assert v.data[1, 5, 3] == pytest.approx(expected, rel=1e-6)
    sph = analytic_field("sphere", (9, 9, 9), radius=0.5, softness=0.1)
    assert sph[4, 4, 4] == pytest.approx(0.5 * (1 - np.tanh(-5.0)), rel=1e-6)
    doc = make_analytic_doc(volume={"analytic": "sphere", "shape": [8, 8, 8], "radius": 0.4,
                                "spacing": [2.0, 1.0, 0.5], "origin": [1.0, 2.0, 3.0],
                                "range": [0.0, 2.0]})
    v = scene_from_dict(doc).volume
    assert v.spacing == (2.0, 1.0, 0.5) and v.origin == (1.0, 2.0, 3.0) and v.value_range == (0.0, 2.0)


def test_views_are_generated_and_appended_after_cameras():
    doc = make_analytic_doc(camera=[{"eye": [30.0, 4.0, 3.0]},
                                {"eye": [4, 30, 3], "target": [1, 2, 3], "up": [0, 1, 1], "fov": 40.0},
                                {"eye": [4, 4, 30], "up": [0, 1, 0], "projection": "orthographic",
                                 "height": 7.5}],
                        views={"kind": "orbit", "count": 5, "distance_world": 40.0,
                               "elevation": 10.0, "azimuth": 30.0})
    sc = scene_from_dict(doc)
    assert len(sc.cameras) == 8
    c0, c1, c2 = sc.cameras[:3]
    assert np.allclose(c0.target, sc.volume.center) and c0.up == (0.0, 0.0, 1.0) and c0.fov == 30.0
    assert c1.target == (1.0, 2.0, 3.0) and c1.fov == 40.0
    assert c2.projection == "orthographic" and c2.height == 7.5
    eyes = [np.asarray(c.eye) - sc.volume.center for c in sc.cameras[3:]]
    assert all(np.linalg.norm(e) == pytest.approx(40.0) for e in eyes)
    az = [np.degrees(np.arctan2(e[1], e[0])) % 360 for e in eyes]
    np.testing.assert_allclose(az, [30, 102, 174, 246, 318], atol=1e-9)
    fib = scene_from_dict(make_analytic_doc(views={"kind": "fibonacci", "count": 6, "distance": 1.5,
                                               "projection": "orthographic"}))
    assert len(fib.cameras) == 6
    assert all(np.linalg.norm(np.asarray(c.eye) - fib.volume.center) == pytest.approx(1.5 * fib.volume.diagonal)
               for c in fib.cameras)
    assert all(c.projection == "orthographic" and c.height == pytest.approx(fib.volume.diagonal)
               for c in fib.cameras)


@pytest.mark.parametrize("where, patch, table, key", [
    ("top", {"colour": 1}, "scene", "colour"),
    ("volume", {"spacng": [1, 1, 1]}, "[volume]", "spacng"),
    ("render", {"widht": 3}, "[render]", "widht"),
    ("views", {"counts": 3}, "[views]", "counts"),
    ("camera", {"fovy": 3}, "[[camera]][0]", "fovy"),
])
def test_unknown_keys_name_table_key_and_valid_keys(where, patch, table, key):
    doc = make_analytic_doc(camera=[{"eye": [30.0, 4.0, 3.0]}])
    if where == "top":
        doc.update(patch)
    elif where == "camera":
        doc["camera"][0].update(patch)
    else:
        doc[where] = dict(doc[where], **patch)
    with pytest.raises(ValueError) as e:
        scene_from_dict(doc)
    msg = str(e.value)
    assert msg.startswith("scene_from_dict()") and f"{table}.{key}" in msg and "unknown key" in msg, msg
    assert "among [" in msg  # the valid keys are listed


def test_unknown_transfer_key():
    doc = make_analytic_doc()
    doc["transfer"]["absorbtion"] = [0, 1, 2]
    with pytest.raises(ValueError, match=r"\[transfer\].*absorbtion"):
        scene_from_dict(doc)


def test_invalid_values():
    bad = [
        ({"render": {"width": 0, "height": 10}}, r"\[render\]\.width"),
        ({"render": {"width": 10, "height": 0}}, r"\[render\]\.height"),
        ({"render": {"width": 10.5}}, r"\[render\]\.width"),
        ({"render": {"step": 0}}, r"\[render\]\.step"),
        ({"render": {"background": [0, -1, 0]}}, r"\[render\]\.background"),
        ({"render": {"early_termination": 1.0}}, r"\[render\]\.early_termination"),
        ({"views": {"count": 0}}, r"\[views\]\.count"),
        ({"views": {"kind": "spiral"}}, r"\[views\]\.kind"),
        ({"views": {"kind": "fibonacci", "elevation": 3.0}}, r"\[views\]\.elevation"),
        ({"views": {"distance": 2.0, "distance_world": 3.0}}, r"\[views\]\.distance_world"),
        ({"views": {"projection": "orthographic", "fov": 3.0}}, r"\[views\]\.fov"),
        ({"views": {"height": 3.0}}, r"\[views\]\.height"),
        ({"volume": {"analytic": "cube"}}, r"\[volume\]\.analytic"),
        ({"volume": {"analytic": "sphere", "blobs": [[0, 0, 0, 1, 1]]}}, r"\[volume\]\.blobs"),
        ({"volume": {"analytic": "sphere", "shape": [0, 3, 3]}}, r"\[volume\]\.shape"),
        ({"volume": {"analytic": "sphere", "spacing": [1, 0, 1]}}, r"\[volume\]\.spacing"),
        ({"volume": {"analytic": "sphere", "range": [1, 1]}}, r"\[volume\]\.range"),
        ({"volume": {"analytic": "sphere", "flip": ["w"]}}, r"\[volume\]\.flip"),
        ({"volume": {"analytic": "sphere", "path": "x.nrrd"}}, r"exactly one of 'path' and 'analytic'"),
        ({"volume": None}, r"\[volume\] table"),
    ]
    for patch, pattern in bad:
        doc = make_analytic_doc(**patch)
        with pytest.raises(ValueError, match=pattern):
            scene_from_dict(doc)


def test_zero_size_image_and_no_cameras_raise():
    with pytest.raises(ValueError, match=r"scene_from_dict\(\).*\[render\]\.width.*>= 1"):
        scene_from_dict(make_analytic_doc(render={"width": 0, "height": 0}))
    with pytest.raises(ValueError, match=r"at least one view"):
        scene_from_dict(make_analytic_doc(views=None))


def test_missing_files_raise_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="load_scene"):
        load_scene(tmp_path / "nope.toml")
    (tmp_path / "s.toml").write_text('[volume]\npath = "data/missing.nrrd"\n[[camera]]\neye = [0, 0, 100]\n')
    with pytest.raises(FileNotFoundError, match=r"\[volume\]\.path.*missing\.nrrd"):
        load_scene(tmp_path / "s.toml")
    (tmp_path / "bad.toml").write_text("[volume\n")
    with pytest.raises(ValueError, match="valid TOML"):
        load_scene(tmp_path / "bad.toml")


def test_relative_volume_path_and_save_round_trip(tmp_path):
    src = load_scene(SCENES / "ct_head.toml")
    out = tmp_path / "sub" / "copy.toml"
    save_scene(src, out)
    back = load_scene(out)
    np.testing.assert_array_equal(back.volume.data, src.volume.data)
    assert back.volume.spacing == src.volume.spacing and back.volume.value_range == src.volume.value_range
    np.testing.assert_array_equal(back.transfer.absorption, src.transfer.absorption)
    np.testing.assert_array_equal(back.transfer.emission, src.transfer.emission)
    assert len(back.cameras) == 8 and (back.width, back.height) == (src.width, src.height)
    for a, b in zip(back.cameras, src.cameras):
        assert np.allclose(a.eye, b.eye) and np.allclose(a.target, b.target) and a.fov == b.fov
    with pytest.raises(ValueError, match=r"\[render\]\.bogus"):
        save_scene({"render": {"bogus": 1}}, tmp_path / "x.toml")
    assert not (tmp_path / "x.toml").exists()


def test_render_view_matches_render_with_jitter():
    sc = scene_from_dict(make_analytic_doc(render={"width": 12, "height": 10, "jitter_seed": 4,
                                               "step": 0.9}))
    all_views = sc.render()
    for i in range(3):
        np.testing.assert_array_equal(sc.render_view(i), all_views[i])
    plain = scene_from_dict(make_analytic_doc(render={"width": 12, "height": 10, "step": 0.9}))
    assert not np.array_equal(sc.render_view(0), plain.render_view(0))  # jitter is on
    with pytest.raises(ValueError, match=r"Scene\.render_view\(\).*'index'"):
        sc.render_view(3)


def test_scene_render_without_transfer_raises():
    sc = scene_from_dict(make_analytic_doc(transfer=None))
    assert sc.transfer is None
    with pytest.raises(ValueError, match=r"Scene\.render\(\).*'transfer'"):
        sc.render()
    imgs = sc.render(dvr.TransferFunction.constant(1.0, 0.1))
    assert len(imgs) == 3 and all(i.shape == (10, 12, 4) for i in imgs)
