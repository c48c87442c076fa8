"""EXR channels are read by name, never by sorted position (issue 23): ``r, g, b, a``
was read as a, b, g, r (alpha in R), ``beauty.R …`` and ``X, Y, Z, W`` likewise, and
R, G, B + a depth ``Z`` used the depth as alpha."""

from __future__ import annotations

import numpy as np
import pytest

from dvr import io


def _write(path, channels: dict):
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {k: np.ascontiguousarray(v, np.float32) for k, v in channels.items()}).write(str(path))
    return path


@pytest.fixture
def planes():
    rng = np.random.default_rng(3)
    return {c: rng.random((3, 5)).astype(np.float32) + i for i, c in enumerate("RGBA")}


@pytest.mark.parametrize("names", [
    ("R", "G", "B", "A"), ("r", "g", "b", "a"), ("beauty.R", "beauty.G", "beauty.B", "beauty.A"),
    ("rgba.r", "rgba.g", "rgba.b", "rgba.a"),
])
def test_rgba_by_name_in_any_case_or_layer(tmp_path, planes, names):
    p = _write(tmp_path / "x.exr", dict(zip(names, planes.values())))
    img = io.read_exr(p)
    assert img.shape == (3, 5, 4)
    for i, c in enumerate("RGBA"):
        np.testing.assert_array_equal(img[..., i], planes[c])


def test_a_depth_channel_is_not_alpha(tmp_path, planes):
    depth = np.full((3, 5), 7.0, np.float32)
    p = _write(tmp_path / "x.exr", {"R": planes["R"], "G": planes["G"], "B": planes["B"], "Z": depth})
    img = io.read_exr(p)
    assert img.shape == (3, 5, 3)  # RGB, no alpha: the depth is not read
    np.testing.assert_array_equal(img[..., 2], planes["B"])
    # with alpha and other layers beside the default one, the default layer's RGBA
    p = _write(tmp_path / "y.exr", {**planes, "Z": depth, "diffuse.R": depth, "diffuse.G": depth,
                                    "diffuse.B": depth})
    np.testing.assert_array_equal(io.read_exr(p), np.stack([planes[c] for c in "RGBA"], -1))


@pytest.mark.parametrize("names,words", [
    (("X", "Y", "Z", "W"), ["no layer with channels R, G and B", "found are W, X, Y, Z"]),
    (("R", "G", "Z"), ["no layer with channels R, G and B", "found are G, R, Z"]),
    (("a.R", "a.G", "a.B", "b.R", "b.G", "b.B"), ["several layers with R, G and B (a, b)"]),
    (("R", "r", "G", "B"), ["one channel per colour (found R and r)"]),
])
def test_anything_else_names_the_channels_found(tmp_path, planes, names, words):
    p = _write(tmp_path / "x.exr", {n: planes["R"] for n in names})
    with pytest.raises(ValueError) as e:
        io.read_exr(p)
    msg = str(e.value)
    assert msg.startswith("read_exr(): parameter 'path'") and "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)
