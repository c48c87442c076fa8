"""Tests for dvr.io: atomic writes, EXR, PNG/tone mapping, NRRD/npy/.vol volumes."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from dvr import io

CT_HEAD = Path(__file__).resolve().parents[2] / "scenes" / "data" / "ct_head.nrrd"


def _listing(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


# -- atomic writes ------------------------------------------------------------------------
def test_atomic_write_bytes_creates_parents_and_replaces(tmp_path):
    target = tmp_path / "a" / "b" / "x.bin"
    io.atomic_write_bytes(target, b"first")
    io.atomic_write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    assert _listing(target.parent) == ["x.bin"]


def test_atomic_path_keeps_suffix_and_cleans_up_on_error(tmp_path):
    target = tmp_path / "img.exr"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="midway"):
        with io.atomic_path(target) as tmp:
            assert Path(tmp).parent == tmp_path and tmp.endswith(".exr")
            Path(tmp).write_bytes(b"half-writ")
            raise RuntimeError("midway")
    assert target.read_bytes() == b"old"  # untouched
    assert _listing(tmp_path) == ["img.exr"]  # no temp file left


def test_atomic_path_no_file_when_new_target_fails(tmp_path):
    with pytest.raises(KeyError):
        with io.atomic_path(tmp_path / "new.png") as tmp:
            Path(tmp).write_bytes(b"x")
            raise KeyError("boom")
    assert _listing(tmp_path) == []


def test_atomic_write_bytes_rejects_str(tmp_path):
    with pytest.raises(TypeError, match=r"atomic_write_bytes\(\): parameter 'data'"):
        io.atomic_write_bytes(tmp_path / "x", "text")
    assert _listing(tmp_path) == []


# -- EXR ----------------------------------------------------------------------------------
def test_exr_round_trip_exact_rgba(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(0)
    img = (rng.standard_normal((5, 7, 4)) * 1e3).astype(np.float32)
    img[0, 0] = [0.0, -0.0, 1e-30, 3.4e38]
    p = tmp_path / "out" / "img.exr"
    io.write_exr(p, img)
    back = io.read_exr(p)
    assert back.dtype == np.float32 and back.shape == (5, 7, 4)
    np.testing.assert_array_equal(back, img)
    chans = io.read_exr_channels(p)
    assert sorted(chans) == ["A", "B", "G", "R"]
    for i, n in enumerate("RGBA"):
        np.testing.assert_array_equal(chans[n], img[:, :, i])
    f = OpenEXR.File(str(p), separate_channels=True)
    assert all(c.type() == OpenEXR.FLOAT for c in f.channels().values())
    assert _listing(p.parent) == ["img.exr"]


def test_exr_rgb(tmp_path):
    img = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3)
    p = tmp_path / "rgb.exr"
    io.write_exr(p, img)
    assert sorted(io.read_exr_channels(p)) == ["B", "G", "R"]
    np.testing.assert_array_equal(io.read_exr(p), img)


@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_exr_nonfinite_leaves_no_file(tmp_path, bad_value):
    img = np.ones((4, 4, 4), np.float32)
    img[1, 2, 0] = bad_value
    with pytest.raises(ValueError, match=r"write_exr\(\): parameter 'rgba'.*NaN/inf"):
        io.write_exr(tmp_path / "x.exr", img)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("shape", [(4, 4), (4, 4, 2), (4, 4, 5), (0, 4, 4), (2, 2, 2, 4)])
def test_exr_bad_shapes(tmp_path, shape):
    with pytest.raises(ValueError, match=r"write_exr\(\): parameter 'rgba'"):
        io.write_exr(tmp_path / "x.exr", np.zeros(shape, np.float32))
    assert _listing(tmp_path) == []


def test_exr_float64_overflow_rejected(tmp_path):
    with pytest.raises(ValueError, match="write_exr"):
        io.write_exr(tmp_path / "x.exr", np.full((2, 2, 3), 1e300))


def test_read_exr_corrupt(tmp_path):
    p = tmp_path / "junk.exr"
    p.write_bytes(np.random.default_rng(1).bytes(4096))
    with pytest.raises(ValueError, match=r"read_exr\(\): parameter 'path'.*junk\.exr"):
        io.read_exr(p)
    with pytest.raises(ValueError, match=r"read_exr_channels\(\)"):
        io.read_exr_channels(p)


def test_read_exr_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"read_exr\(\): parameter 'path'.*nope\.exr"):
        io.read_exr(tmp_path / "nope.exr")


# -- tone mapping and PNG -----------------------------------------------------------------
def test_srgb_curve_values():
    c = np.array([0.0, 0.001, 0.0031308, 0.5, 1.0])
    want = [0.0, 0.01292, 12.92 * 0.0031308, 1.055 * 0.5 ** (1 / 2.4) - 0.055, 1.0]
    np.testing.assert_allclose(io.srgb_encode(c), want, rtol=1e-12, atol=1e-12)


def test_tonemap_known_values():
    img = np.array([[[0.0, 1.0, 0.5, 0.5], [2.0, -1.0, 0.25, 1.0]]], np.float32)
    out = io.tonemap(img)
    assert out.dtype == np.uint8 and out.shape == (1, 2, 4)
    assert out[0, 0].tolist() == [0, 255, 188, 128]  # alpha linear: 0.5 -> 128
    # 2 clips to 1, negative to 0, sRGB(0.25) = 0.537 -> 137
    assert out[0, 1].tolist() == [255, 0, 137, 255]
    # exposure scales colour, never alpha
    out2 = io.tonemap(img, exposure=2.0)
    assert out2[0, 0].tolist() == [0, 255, 255, 128]
    assert io.tonemap(img[..., :3]).shape == (1, 2, 3)


def test_tonemap_rejects_bad_input():
    with pytest.raises(ValueError, match=r"tonemap\(\): parameter 'exposure'"):
        io.tonemap(np.zeros((2, 2, 3)), exposure=0.0)
    with pytest.raises(ValueError, match=r"tonemap\(\): parameter 'rgba'"):
        io.tonemap(np.full((2, 2, 3), np.nan))


def test_auto_exposure():
    img = np.zeros((20, 20, 4), np.float32)
    img[..., 1] = 2.0
    img[..., 3] = 100.0  # alpha is ignored
    assert io.auto_exposure(img) == pytest.approx(0.5)
    assert io.auto_exposure(np.zeros((3, 3, 3))) == 1.0  # black image guarded


def test_png_float_and_uint8(tmp_path):
    from PIL import Image

    img = np.zeros((3, 5, 4), np.float32)
    img[..., :3] = 0.5
    img[..., 3] = 1.0
    p = tmp_path / "sub" / "a.png"
    io.write_png(p, img, exposure=1.0)
    with Image.open(p) as im:
        assert im.format == "PNG" and im.mode == "RGBA" and im.size == (5, 3)
        arr = np.asarray(im)
    assert arr[0, 0].tolist() == [188, 188, 188, 255]

    # auto exposure maps the bright level to 1
    io.write_png(tmp_path / "b.png", np.full((4, 4, 3), 7.0, np.float32))
    with Image.open(tmp_path / "b.png") as im:
        assert im.mode == "RGB" and np.all(np.asarray(im) == 255)

    u8 = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    io.write_png(tmp_path / "c.png", u8)
    with Image.open(tmp_path / "c.png") as im:
        np.testing.assert_array_equal(np.asarray(im), u8)
    assert _listing(tmp_path) == ["b.png", "c.png", "sub"] and _listing(p.parent) == ["a.png"]


def test_png_nan_leaves_no_file(tmp_path):
    with pytest.raises(ValueError, match="write_png"):
        io.write_png(tmp_path / "x.png", np.full((2, 2, 3), np.nan, np.float32))
    assert _listing(tmp_path) == []


# -- volumes: NRRD and npy ----------------------------------------------------------------
def test_nrrd_ct_head():
    data, sp, org = io.read_volume_file(CT_HEAD)
    assert data.shape == (93, 64, 64) and data.dtype == np.float32
    assert sp == pytest.approx((3.2, 3.2, 1.5))
    assert org == (0.0, 0.0, 0.0)


def test_nrrd_axis_mapping_and_origin(tmp_path):
    import nrrd

    data = np.arange(2 * 3 * 4, dtype=np.uint16).reshape(2, 3, 4)  # [z, y, x]
    p = tmp_path / "v.nrrd"
    nrrd.write(str(p), data, {"space dimension": 3,
                              "space directions": np.diag([0.5, 2.0, 3.0]),  # x, y, z
                              "space origin": np.array([10.0, 20.0, 30.0])},
               index_order="C")
    d, sp, org = io.read_volume_file(p)
    np.testing.assert_array_equal(d, data)
    assert sp == (0.5, 2.0, 3.0)
    # NRRD's origin is the first sample's centre; ours is the box's low corner
    assert org == (9.75, 19.0, 28.5)

    p2 = tmp_path / "s.nrrd"
    nrrd.write(str(p2), data.astype(np.float32), {"spacings": [0.5, 2.0, 3.0]}, index_order="C")
    _, sp2, org2 = io.read_volume_file(p2)
    assert sp2 == (0.5, 2.0, 3.0) and org2 == (0.0, 0.0, 0.0)


def test_nrrd_corrupt(tmp_path):
    p = tmp_path / "bad.nrrd"
    p.write_bytes(b"NRRD0004\ntype: float\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n\n\x00\x01")
    with pytest.raises(ValueError, match=r"bad\.nrrd"):
        io.read_volume_file(p)


def test_npy_round_trip(tmp_path):
    a = np.random.default_rng(2).random((3, 4, 5)).astype(np.float32)
    np.save(tmp_path / "v.npy", a)
    d, sp, org = io.read_volume_file(tmp_path / "v.npy")
    np.testing.assert_array_equal(d, a)
    assert sp == (1.0, 1.0, 1.0) and org == (0.0, 0.0, 0.0)
    np.save(tmp_path / "c.npy", a[..., None].astype(np.float64))  # trailing channel axis
    np.testing.assert_array_equal(io.read_volume_file(tmp_path / "c.npy")[0], a)
    np.save(tmp_path / "two.npy", a[:, :, 0])
    with pytest.raises(ValueError, match=r"two\.npy.*3-D"):
        io.read_volume_file(tmp_path / "two.npy")
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match=r"junk\.npy"):
        io.read_volume_file(tmp_path / "junk.npy")


def test_unknown_suffix_and_missing(tmp_path):
    p = tmp_path / "v.raw"
    p.write_bytes(b"\0" * 8)
    with pytest.raises(ValueError, match=r"read_volume_file\(\).*\.nrrd.*\.nhdr.*\.npy.*\.vol"):
        io.read_volume_file(p)
    with pytest.raises(FileNotFoundError, match="read_volume_file"):
        io.read_volume_file(tmp_path / "missing.nrrd")


# -- volumes: Mitsuba .vol ----------------------------------------------------------------
def _asym(shape=(2, 3, 4)):
    return (np.arange(int(np.prod(shape)), dtype=np.float32).reshape(shape) * 1.5 - 7.0)


def test_vol_layout_and_round_trip(tmp_path):
    a = _asym()
    p = tmp_path / "g.vol"
    io.write_vol(p, a, (-1.0, 0.0, 2.0), (3.0, 6.0, 4.0))
    raw = p.read_bytes()
    assert raw[:4] == b"VOL\x03"
    assert struct.unpack("<iiiii", raw[4:24]) == (1, 4, 3, 2, 1)  # float32, x, y, z, C
    assert struct.unpack("<6f", raw[24:48]) == (-1.0, 0.0, 2.0, 3.0, 6.0, 4.0)
    # x fastest: voxel (x=1, y=0, z=0) is the second float
    vals = np.frombuffer(raw[48:], "<f4")
    assert vals[1] == a[0, 0, 1] and vals[4] == a[0, 1, 0] and vals[12] == a[1, 0, 0]

    d, lo, hi = io.read_vol(p)
    np.testing.assert_array_equal(d, a)
    assert lo.tolist() == [-1.0, 0.0, 2.0] and hi.tolist() == [3.0, 6.0, 4.0]
    d2, sp, org = io.read_volume_file(p)
    np.testing.assert_array_equal(d2, a)
    assert sp == (1.0, 2.0, 1.0) and org == (-1.0, 0.0, 2.0)

    m = np.stack([a, -a, 2 * a], axis=-1)
    io.write_vol(tmp_path / "m.vol", m)
    np.testing.assert_array_equal(io.read_vol(tmp_path / "m.vol")[0], m)
    with pytest.raises(ValueError, match="one-channel"):
        io.read_volume_file(tmp_path / "m.vol")
    assert _listing(tmp_path) == ["g.vol", "m.vol"]


@pytest.fixture
def mi_scalar():
    from dvr.verify.mitsuba import load_mitsuba

    mi = load_mitsuba()  # after dvr._llvm has chosen a libLLVM; the scalar variant next
    previous = mi.variant()
    mi.set_variant("scalar_rgb")
    yield mi
    if previous is not None:
        mi.set_variant(previous)


def test_vol_readable_by_mitsuba(tmp_path, mi_scalar):
    mi = mi_scalar
    a = _asym()
    p = tmp_path / "g.vol"
    io.write_vol(p, a, (0, 0, 0), (4, 3, 2))
    g = mi.VolumeGrid(str(p))
    assert list(g.size()) == [4, 3, 2] and g.channel_count() == 1
    arr = np.array(g)
    np.testing.assert_array_equal(arr.reshape(a.shape), a)  # same [z, y, x] order
    assert arr.size == a.size and g.max() == a.max()

    m = np.stack([a, -a, 2 * a], axis=-1)
    io.write_vol(tmp_path / "m.vol", m)
    gm = mi.VolumeGrid(str(tmp_path / "m.vol"))
    assert gm.channel_count() == 3
    np.testing.assert_array_equal(np.array(gm), m)


def test_vol_written_by_mitsuba(tmp_path, mi_scalar):
    mi = mi_scalar
    a = _asym((3, 5, 2))[..., None]
    p = tmp_path / "from_mi.vol"
    mi.VolumeGrid(np.ascontiguousarray(a)).write(str(p))
    d, lo, hi = io.read_vol(p, squeeze=False)
    np.testing.assert_array_equal(d, a)
    d3, sp, org = io.read_volume_file(p)
    np.testing.assert_array_equal(d3, a[..., 0])
    assert lo.tolist() == [0, 0, 0] and hi.tolist() == [1, 1, 1]
    assert sp == pytest.approx((1 / 2, 1 / 5, 1 / 3))


def test_vol_truncated_and_corrupt(tmp_path):
    p = tmp_path / "t.vol"
    io.write_vol(p, _asym())
    raw = p.read_bytes()
    p.write_bytes(raw[:-4])
    with pytest.raises(ValueError, match=r"read_vol\(\).*t\.vol.*truncated"):
        io.read_vol(p)
    with pytest.raises(ValueError, match="truncated"):
        io.read_volume_file(p)
    p.write_bytes(raw[:20])
    with pytest.raises(ValueError, match="header"):
        io.read_vol(p)
    p.write_bytes(raw + b"\0\0\0\0")
    with pytest.raises(ValueError, match="trailing"):
        io.read_vol(p)
    p.write_bytes(b"XYZ" + raw[3:])
    with pytest.raises(ValueError, match="b'VOL'"):
        io.read_vol(p)
    p.write_bytes(raw[:4] + struct.pack("<i", 2) + raw[8:])
    with pytest.raises(ValueError, match="encoding"):
        io.read_vol(p)


def test_write_vol_validation(tmp_path):
    with pytest.raises(ValueError, match=r"write_vol\(\): parameter 'data'.*NaN"):
        io.write_vol(tmp_path / "x.vol", np.full((2, 2, 2), np.nan))
    with pytest.raises(ValueError, match=r"write_vol\(\): parameter 'box_max'"):
        io.write_vol(tmp_path / "x.vol", np.zeros((2, 2, 2)), (0, 0, 0), (1, 0, 1))
    with pytest.raises(ValueError, match=r"write_vol\(\): parameter 'data'"):
        io.write_vol(tmp_path / "x.vol", np.zeros((2, 2)))
    assert _listing(tmp_path) == []


def test_volume_load_save_round_trip(tmp_path):
    from dvr.io import load_volume, save_vol
    from dvr.model import Volume

    v = Volume(_asym(), spacing=(0.5, 1.0, 2.0), origin=(1.0, -2.0, 0.0))
    save_vol(tmp_path / "v.vol", v)
    w = load_volume(tmp_path / "v.vol")
    np.testing.assert_array_equal(w.data, v.data)
    assert w.spacing == pytest.approx(v.spacing) and w.origin == pytest.approx(v.origin)
