"""The red team's file cases of round 3 (issue 23): values that used to be read silently
wrong (true/false as 1/0, ParaView midpoints out of [0, 1], a NRRD with bytes after its
data) and messages that blamed the wrong parameter."""

from __future__ import annotations


import numpy as np
import pytest

from dvr import io
from refusals import refused  # tests/refusals.py


def test_booleans_in_a_transfer_file_are_not_numbers(tmp_path):
    p = tmp_path / "tf.toml"
    p.write_text("[transfer]\nabsorption = [true, false]\nemission = [[0, 0, 0], [1, 1, 1]]\n")
    m = refused("parameter 'absorption'", lambda: io.load_transfer(p))
    assert "true/false" in m
    p.write_text("[transfer]\nabsorption = [0.0, 1.0]\nemission = [[0, 0, 0], [1, true, 1]]\n")
    refused("parameter 'emission'", lambda: io.load_transfer(p))
    p.write_text("[transfer]\nabsorption = [0.0, 1.0]\nemission = [[0, 0, 0], [1, 1, 1]]\n")
    tf = io.load_transfer(p)
    np.testing.assert_array_equal(tf.absorption, [0.0, 1.0])


PRESET = {"Name": "x", "ColorSpace": "RGB", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1],
          "Points": [0, 0, 0.5, 0, 1, 0.8, 0.5, 0]}


@pytest.mark.parametrize("change,key,words", [
    ({"Points": [0, 0, 7, 0, 1, 0.8, 0.5, 0]}, "Points", "midpoint within [0, 1] (found 7)"),
    ({"Points": [0, 0, 0.5, -3, 1, 0.8, 0.5, 0]}, "Points", "sharpness within [0, 1] (found -3)"),
    ({"Points": [0, "a", 0.5, 0, 1, 0.8, 0.5, 0]}, "Points", "a flat list of numbers"),
    ({"RGBPoints": [0, "red", 0, 0, 1, 1, 1, 1]}, "RGBPoints", "a flat list of numbers"),
    ({"RGBPoints": [0, -1, 0, 0, 1, 1, 1, 1]}, "RGBPoints", "within [0, 1]"),
    ({"RGBPoints": [0, 0, 0, 0, 1, 1, True, 1]}, "RGBPoints", "a flat list of numbers"),
])
def test_paraview_points_are_checked_naming_the_key(tmp_path, change, key, words):
    m = refused(f"from_paraview(): parameter '{key}'", lambda: io.from_paraview(dict(PRESET, **change)))
    assert words in m
    assert io.from_paraview(PRESET).knots == 256  # the unchanged preset reads


@pytest.mark.parametrize("row,col", [("0.5,1,0.5,0,-0.4", "kappa"), ("0.5,-1,0.5,0,0.4", "r")])
def test_a_negative_csv_column_names_the_column(tmp_path, row, col):
    p = tmp_path / "tf.csv"
    p.write_text(f"s,r,g,b,kappa\n0,0,0,0,0\n{row}\n1,1,1,1,1\n")
    m = refused(f"read_csv(): parameter '{col}'", lambda: io.read_csv(p))
    assert "row 3" in m and "emission" not in m


def test_a_nrrd_with_bytes_after_its_data_is_refused(tmp_path):
    import nrrd

    a = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    for enc in ("raw", "gzip"):
        good, tail = tmp_path / f"{enc}.nrrd", tmp_path / f"{enc}_tail.nrrd"
        nrrd.write(str(good), a, {"encoding": enc}, index_order="C")
        tail.write_bytes(good.read_bytes() + b"\0" * 1000)
        np.testing.assert_array_equal(io.read_nrrd(good)[0], a)
        m = refused("read_nrrd(): parameter 'path'", lambda: io.read_nrrd(tail))
        assert "1,000 bytes after" in m or "Size of the data" in m
    assert "1,000 bytes after" in refused("parameter 'path'", lambda: io.read_nrrd(tmp_path / "gzip_tail.nrrd"))
