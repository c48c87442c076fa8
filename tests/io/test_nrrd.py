"""NRRD headers as other tools write them (issue 14, items 6 and 7): spacings that are
zero, negative or unknown are errors or warnings naming the axis, never silently 1; the
orientation of ``space directions`` (flips and axis permutations, as 3D Slicer writes
left-posterior-superior files) and ``space origin`` are honoured, and a rotation that an
axis-aligned volume cannot hold is stated in a warning.

Method: write a small random grid with pynrrd, read it back, and check that every sample
of the file lies at the world position the header gives it — sample (i, j, k) at
``space origin + i·d_0 + j·d_1 + k·d_2`` — by trilinear sampling of the loaded volume at
that position (exact at voxel centres).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dvr import io
from dvr.model import Volume
from dvr.model.volume import sample_trilinear_np

nrrd = pytest.importorskip("nrrd")

DATA = np.random.default_rng(3).random((2, 3, 4)).astype(np.float32)  # file [k, j, i]


def _write(tmp_path, header, name="v.nrrd"):
    p = tmp_path / name
    nrrd.write(str(p), DATA, header, index_order="C")
    return p


def _max_misplacement(path, dirs, origin):
    data, sp, org = io.read_volume_file(path)
    vol = Volume(data, sp, org, value_range=(0.0, 1.0))
    d = np.asarray(dirs, dtype=np.float64)
    worst = 0.0
    for k in range(DATA.shape[0]):
        for j in range(DATA.shape[1]):
            for i in range(DATA.shape[2]):
                pos = np.asarray(origin) + i * d[0] + j * d[1] + k * d[2]
                worst = max(worst, abs(float(sample_trilinear_np(data, vol, pos[None])[0]) - DATA[k, j, i]))
    return worst, data, sp, org


@pytest.mark.parametrize("dirs", [
    [[-0.5, 0, 0], [0, -2.0, 0], [0, 0, 3.0]],   # LPS-style flips of x and y
    [[0.5, 0, 0], [0, 2.0, 0], [0, 0, -3.0]],    # z reversed
    [[0, 0, 1.5], [-0.7, 0, 0], [0, 2.0, 0]],    # a permutation with a flip
])
def test_flips_and_permutations_are_honoured(tmp_path, dirs):
    p = _write(tmp_path, {"space": "left-posterior-superior", "space directions": np.array(dirs),
                          "space origin": np.array([10.0, -20.0, 30.0])})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to warn about: it is represented exactly
        worst, data, sp, org = _max_misplacement(p, dirs, [10.0, -20.0, 30.0])
    assert worst < 1e-6, (worst, sp, org)
    assert sorted(sp) == sorted(float(np.linalg.norm(r)) for r in dirs)


def test_a_rotation_is_stated_at_load_time(tmp_path):
    th = np.radians(10.0)
    rot = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th), np.cos(th), 0], [0, 0, 1.0]])
    p = _write(tmp_path, {"space directions": rot, "space origin": np.zeros(3)})
    with pytest.warns(UserWarning, match=r"rotated 10 degrees.*axis-aligned.*move by up to"):
        data, sp, org = io.read_volume_file(p)
    assert sp == pytest.approx((1.0, 1.0, 1.0)) and data.shape == DATA.shape


@pytest.mark.parametrize("spacings,axis", [([1.0, 0.0, 1.0], "axis 1, y"),
                                           ([1.0, 1.0, np.inf], "axis 2, z")])
def test_zero_or_infinite_spacing_is_an_error_naming_the_axis(tmp_path, spacings, axis):
    p = _write(tmp_path, {"spacings": spacings})
    with pytest.raises(ValueError, match=rf"'spacings \({axis}\)' got .*; in .*v\.nrrd"):
        io.read_volume_file(p)


def test_negative_and_unknown_spacings_are_stated(tmp_path):
    p = _write(tmp_path, {"spacings": [2.0, np.nan, -1.0]})
    with pytest.warns(UserWarning) as w:
        data, sp, org = io.read_volume_file(p)
    msgs = " | ".join(str(x.message) for x in w)
    assert "v.nrrd'): spacings (axis 1, y) is NaN (unknown); read as spacing 1" in msgs
    assert "spacings (axis 2, z) is -1: read as spacing 1 with the axis reversed" in msgs
    assert sp == (2.0, 1.0, 1.0)
    np.testing.assert_array_equal(data, DATA[::-1])  # z runs the other way


def test_zero_direction_is_an_error_naming_the_axis(tmp_path):
    p = _write(tmp_path, {"space directions": np.array([[1.0, 0, 0], [0, 0, 0], [0, 0, 1.0]])})
    with pytest.raises(ValueError, match=r"space directions \(axis 1, y\)"):
        io.read_volume_file(p)


def test_a_nonfinite_space_origin_is_an_error(tmp_path):
    p = _write(tmp_path, {"space directions": np.eye(3), "space origin": np.array([0.0, np.nan, 0.0])})
    with pytest.raises(ValueError, match="space origin"):
        io.read_volume_file(p)
