"""8/16-bit images read as linear floats (``dvr.io.screenshots``): exact values of PNG,
JPEG and TIFF round trips, the sRGB EOTF against its closed form, the quantisation step,
alpha handling and every refusal's message."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from dvr.io import Screenshot, read_screenshot, srgb_decode

RNG = np.random.default_rng(7)


def codes8(h=12, w=10, c=3):
    return RNG.integers(0, 256, size=(h, w, c), dtype=np.uint8)


@pytest.mark.parametrize("suffix", [".png", ".tif", ".tiff"])
def test_rgb8_round_trip_exact(tmp_path, suffix):
    c = codes8()
    p = tmp_path / f"view{suffix}"
    Image.fromarray(c).save(p)
    s = read_screenshot(p)
    assert isinstance(s, Screenshot) and s.bits == 8 and s.alpha is None
    assert s.rgb.dtype == np.float32 and s.rgb.shape == (12, 10, 3)
    np.testing.assert_array_equal(s.rgb, (c / 255.0).astype(np.float32))
    assert s.step == 1 / 255 and s.encoding == "linear"


def test_jpeg_round_trip_exact(tmp_path):
    # 8×8 blocks of one grey level: a JPEG at quality 100 keeps each block's DC exactly
    levels = np.array([[0, 37, 128], [200, 255, 91]], dtype=np.uint8)
    c = np.kron(levels, np.ones((8, 8), np.uint8))
    for name in ("v.jpg", "v.jpeg"):
        Image.fromarray(c).save(tmp_path / name, quality=100)
        s = read_screenshot(tmp_path / name)
        np.testing.assert_array_equal(s.rgb, np.repeat((c / 255.0)[..., None], 3, 2).astype(np.float32))


def test_grey_and_16bit(tmp_path):
    g = codes8(c=1)[..., 0]
    Image.fromarray(g).save(tmp_path / "g.png")
    s = read_screenshot(tmp_path / "g.png")
    np.testing.assert_array_equal(s.rgb, np.repeat((g / 255.0)[..., None], 3, 2).astype(np.float32))
    g16 = RNG.integers(0, 65536, size=(9, 7), dtype=np.uint16)
    for name in ("g16.png", "g16.tif"):
        Image.fromarray(g16).save(tmp_path / name)
        s = read_screenshot(tmp_path / name)
        assert s.bits == 16 and s.step == 1 / 65535
        np.testing.assert_array_equal(s.rgb[..., 1], (g16 / 65535.0).astype(np.float32))


def test_alpha_opaque_is_no_alpha_and_straight_alpha_kept(tmp_path):
    c = codes8(c=4)
    c[..., 3] = 255
    Image.fromarray(c).save(tmp_path / "opaque.png")
    s = read_screenshot(tmp_path / "opaque.png")
    assert s.alpha is None
    np.testing.assert_array_equal(s.rgb, (c[..., :3] / 255.0).astype(np.float32))
    c[0, 0, 3] = 17
    Image.fromarray(c).save(tmp_path / "alpha.png")
    s = read_screenshot(tmp_path / "alpha.png")
    np.testing.assert_array_equal(s.alpha, (c[..., 3] / 255.0).astype(np.float32))


def test_palette_converted(tmp_path):
    c = codes8(6, 5)
    im = Image.fromarray(c).quantize(colors=256, method=Image.Quantize.MAXCOVERAGE)
    assert im.mode == "P"
    im.save(tmp_path / "p.png")
    want = np.asarray(im.convert("RGB")) / 255.0
    np.testing.assert_array_equal(read_screenshot(tmp_path / "p.png").rgb, want.astype(np.float32))


def test_srgb_decoding_closed_form(tmp_path):
    v = np.array([0, 10, 128, 255], dtype=np.uint8)
    want = [0.0, 10 / 255 / 12.92, ((128 / 255 + 0.055) / 1.055) ** 2.4, 1.0]
    np.testing.assert_allclose(srgb_decode(v / 255.0), want, rtol=1e-15, atol=0)
    assert abs(want[2] - 0.21586050011389926) < 1e-15
    c = np.full((4, 4, 3), 128, np.uint8)
    Image.fromarray(c).save(tmp_path / "s.png")
    s = read_screenshot(tmp_path / "s.png", "srgb")
    np.testing.assert_allclose(s.rgb, np.float32(want[2]), rtol=1e-7)
    # one code everywhere: the step is the linear width of its code interval
    width = ((128.5 / 255 + 0.055) / 1.055) ** 2.4 - ((127.5 / 255 + 0.055) / 1.055) ** 2.4
    assert s.step == pytest.approx(width, rel=1e-12) and s.encoding == "srgb"


def _png16_rgb(path, a):
    """A 16-bit RGB PNG written by hand (PNG spec: IHDR, one IDAT, filter 0 rows)."""
    h, w, _ = a.shape
    raw = b"".join(b"\x00" + a[r].astype(">u2").tobytes() for r in range(h))

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def test_rgb16_png_exact_and_tiff_refused(tmp_path):
    """16-bit colour: a PNG written by hand reads back exactly, row 0 at the top (Pillow's
    8-bit reading is its high bytes); a 16-bit colour TIFF (written by VTK) is refused."""
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    a = RNG.integers(0, 65536, size=(5, 7, 3)).astype(np.uint16)
    _png16_rgb(tmp_path / "c.png", a)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "c.png")), a >> 8)
    s = read_screenshot(tmp_path / "c.png")
    assert s.bits == 16 and s.step == 1 / 65535 and s.alpha is None
    np.testing.assert_array_equal(s.rgb, (a / 65535.0).astype(np.float32))
    img = vtk.vtkImageData()
    img.SetDimensions(7, 5, 1)
    img.GetPointData().SetScalars(numpy_to_vtk(a[::-1].reshape(-1, 3).copy(), deep=1,
                                               array_type=vtk.VTK_UNSIGNED_SHORT))
    w = vtk.vtkTIFFWriter()
    w.SetFileName(str(tmp_path / "c.tif"))
    w.SetInputData(img)
    w.Write()
    with pytest.raises(ValueError, match=r"read_screenshot\(\): parameter 'path' got '.*c\.tif'; valid: .*"
                                         r"this is a 16-bit colour TIFF, which is not read"):
        read_screenshot(tmp_path / "c.tif")


def _msg(ei) -> str:
    return str(ei.value)


def test_refusals_name_function_parameter_file_and_valid(tmp_path):
    la = tmp_path / "la.png"
    Image.new("LA", (4, 3)).save(la)
    cmyk = tmp_path / "c.tif"
    Image.new("CMYK", (4, 3)).save(cmyk)
    flt = tmp_path / "f.tif"
    Image.fromarray(np.zeros((3, 4), np.float32)).save(flt)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image at all")
    cases = [(la, "2-channel grey + alpha"), (cmyk, "CMYK"), (flt, "floating-point"),
             (junk, "a readable PNG, JPEG or TIFF image")]
    for p, why in cases:
        with pytest.raises(ValueError) as ei:
            read_screenshot(p, func="load_targets", param="directory (x.png)")
        m = _msg(ei)
        assert m.startswith("load_targets(): parameter 'directory (x.png)' got ") and str(p) in m, m
        assert "valid: " in m and why in m, m
    with pytest.raises(FileNotFoundError, match=r"read_screenshot\(\): parameter 'path' got .*nope.png"):
        read_screenshot(tmp_path / "nope.png")
    Image.fromarray(codes8()).save(tmp_path / "ok.png")
    with pytest.raises(ValueError, match=r"read_screenshot\(\): parameter 'encoding' got 'gamma'; "
                                         r"valid: one of \['linear', 'srgb'\]"):
        read_screenshot(tmp_path / "ok.png", "gamma")


def test_border_color_is_the_median_edge(tmp_path):
    c = np.zeros((10, 12, 3), np.uint8)
    c[:] = (51, 102, 153)
    c[3:7, 4:8] = 255          # the volume, inside
    c[0, :3] = 0               # an overlay touching the border: a minority of edge pixels
    Image.fromarray(c).save(tmp_path / "b.png")
    np.testing.assert_allclose(read_screenshot(tmp_path / "b.png").border_color(),
                               [0.2, 0.4, 0.6], atol=1e-7)
