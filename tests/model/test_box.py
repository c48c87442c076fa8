"""The two box conventions of :class:`dvr.Volume` (``box = "cells"`` and ``"points"``).

The "points" box (VTK, ParaView, 3D Slicer) spans the outer voxel centres
``[origin + ½·sp, origin + (n − ½)·sp]``; the voxels stay where they are. Checked: the ray
interval of each convention against the closed form, the Dr.Jit renderer against the
independent JAX reference on data that reaches the box faces (where the two conventions
differ most), a closed form for a linear ramp, the scene key and its errors.
"""

from __future__ import annotations

import numpy as np
import pytest

import dvr
from dvr.verify import reference as ref

SPACING = (0.5, 0.7, 1.3)


def _ramp(box="cells"):
    """A 6 × 5 × 4 (x, y, z) ramp in x that reaches the faces: value = x index."""
    data = np.broadcast_to(np.arange(6, dtype=np.float32), (4, 5, 6)).copy()
    return dvr.Volume(data, spacing=SPACING, origin=(1.0, -2.0, 0.5), value_range=(0.0, 5.0), box=box)


def test_box_corners():
    c, p = _ramp("cells"), _ramp("points")
    n = np.array([6, 5, 4])
    np.testing.assert_allclose(c.box_min, (1.0, -2.0, 0.5))
    np.testing.assert_allclose(c.box_max, np.array((1.0, -2.0, 0.5)) + n * SPACING)
    np.testing.assert_allclose(p.box_min, c.box_min + 0.5 * np.array(SPACING))
    np.testing.assert_allclose(p.box_max, c.box_max - 0.5 * np.array(SPACING))
    np.testing.assert_allclose(p.cells_min, c.cells_min)
    np.testing.assert_allclose(p.cells_max, c.cells_max)


def test_ray_interval_along_x():
    """A ray along +x through the middle travels (n − 1)·sx in the points box, n·sx in the
    cells box."""
    for box, length in (("cells", 6 * 0.5), ("points", 5 * 0.5)):
        v = _ramp(box)
        mid = v.center
        rays = dvr.Rays(np.array([[-10.0, mid[1], mid[2]]]), np.array([[1.0, 0.0, 0.0]]), v)
        assert rays.segment_lengths[0] == pytest.approx(length, abs=1e-12)


def test_points_box_closed_form_ramp():
    """κ(s) = a·s on the ramp, seen along +x in the points box: s runs linearly from 0 to 1
    over the (n − 1)·sx of the box, so τ = a·(n − 1)·sx/2 exactly (the midpoint rule is
    exact for a linear integrand); the cells box adds the clamped half voxels at s = 0 and
    s = 1, τ = a·(sx/2 + (n − 1)·sx/2)."""
    a = 0.9
    tf = dvr.TransferFunction(np.zeros((2, 3)), np.array([0.0, a]))
    for box, tau in (("points", a * 5 * 0.5 / 2), ("cells", a * (0.25 + 5 * 0.5 / 2))):
        v = _ramp(box)
        mid = v.center
        cam = dvr.Camera((-10.0, mid[1], mid[2]), tuple(mid), (0.0, 0.0, 1.0), width=1, height_px=1,
                         projection="orthographic", height=1e-6)
        img = dvr.render(v, tf, cam, dvr.RenderSettings(step=0.1))
        assert 1.0 - float(img[0, 0, 3]) == pytest.approx(np.exp(-tau), rel=2e-6)


@pytest.mark.parametrize("box", ["cells", "points"])
def test_drjit_matches_reference(box):
    """Dr.Jit and the JAX reference agree in either box on data at the faces (float32)."""
    rng = np.random.default_rng(3)
    data = rng.random((7, 8, 9)).astype(np.float32)
    v = dvr.Volume(data, spacing=(0.6, 0.5, 0.7), origin=(0.2, 0.1, -0.3), box=box)
    R = 8
    tf = dvr.TransferFunction(rng.random((R, 3)) * 2, rng.random(R) * 1.5)
    cams = dvr.orbit(3, tuple(v.center), 3 * v.diagonal, elevation=25.0, width=12, height_px=10,
                     fov=25.0)
    st = dvr.RenderSettings(step=0.3)
    for cam in cams:
        a = dvr.render(v, tf, cam, st)
        b = ref.render(v, tf, cam, step=0.3)
        np.testing.assert_allclose(a, b, rtol=0, atol=3e-5 * max(1.0, float(np.abs(b).max())))


def test_conventions_differ_where_data_reaches_faces():
    """The half voxel outside the points box is what makes VTK and dvr disagree: the two
    renders must differ on such data (a test that cannot fail otherwise)."""
    rng = np.random.default_rng(5)
    data = rng.random((6, 6, 6)).astype(np.float32)
    tf = dvr.TransferFunction(np.ones((4, 3)), np.full(4, 2.0))
    cam = dvr.orbit(1, (3.0, 3.0, 3.0), 20.0, width=8, height_px=8, fov=30.0)[0]
    a = dvr.render(dvr.Volume(data, box="cells"), tf, cam)
    b = dvr.render(dvr.Volume(data, box="points"), tf, cam)
    assert float(np.abs(a - b).max()) > 0.01


def test_bad_box_errors():
    with pytest.raises(ValueError, match=r"Volume\(\): parameter 'box' got 'voxels'.*cells.*points"):
        dvr.Volume(np.zeros((2, 2, 2), np.float32), value_range=(0, 1), box="voxels")
    with pytest.raises(ValueError, match="box.*points.*>= 2 per axis"):
        dvr.Volume(np.zeros((1, 3, 3), np.float32), value_range=(0, 1), box="points")


def test_scene_box_key(tmp_path):
    from dvr.io import load_scene

    text = ('[volume]\nanalytic = "sphere"\nshape = [8, 8, 8]\nbox = "points"\n'
            '[[camera]]\neye = [30, 0, 0]\n')
    (tmp_path / "s.toml").write_text(text)
    sc = load_scene(tmp_path / "s.toml")
    assert sc.volume.box == "points"
    assert sc.to_dict()["volume"]["box"] == "points"
    (tmp_path / "b.toml").write_text(text.replace('"points"', '"centres"'))
    with pytest.raises(ValueError, match=r"\[volume\]\.box.*'centres'.*cells.*points"):
        load_scene(tmp_path / "b.toml")
