"""File input/output: atomic writes, OpenEXR and PNG images, volume files.

Conventions (``docs/theory.md`` section 2):

- Images are arrays ``(H, W, C)``, row 0 at the top, channels R, G, B(, A); HDR images are
  float32 in linear radiance units (whatever the renderer produced, no tone mapping).
- Volumes are float32 arrays ``(nz, ny, nx)`` indexed ``[z, y, x]``; spacing and origin are
  tuples in x, y, z order and world units; ``origin`` is the low corner of the world box
  ``[origin, origin + (nx, ny, nz)·spacing]`` (voxel centres at ``origin + (i + ½)·spacing``).

Every writer is atomic: it writes a temporary file next to the target and renames it onto
the target only after the whole file has been written and flushed to disk, so a reader never
sees a half-written file and a failed write leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import struct
from pathlib import Path

import numpy as np

from .errors import bad

__all__ = [
    "atomic_path", "atomic_write_bytes",
    "write_exr", "read_exr", "read_exr_channels",
    "tonemap", "auto_exposure", "srgb_encode", "write_png",
    "read_volume_file", "read_nrrd", "read_npy", "write_vol", "read_vol",
    "VOLUME_SUFFIXES",
]

VOLUME_SUFFIXES = (".nrrd", ".nhdr", ".npy", ".vol")


# ---------------------------------------------------------------------------------------
# paths and atomic writes
# ---------------------------------------------------------------------------------------
def _as_path(func: str, path, param: str = "path") -> Path:
    if isinstance(path, (str, os.PathLike)) and not isinstance(path, bytes):
        p = Path(path)
        if str(p) not in ("", "."):
            return p
    raise bad(func, param, path, "a file path (str or os.PathLike)", TypeError)


def _existing_file(func: str, path) -> Path:
    p = _as_path(func, path)
    if not p.is_file():
        raise bad(func, "path", str(path), "an existing file", FileNotFoundError)
    return p


def _fsync_dir(directory: Path) -> None:
    """Flush a directory entry (the rename) to disk; best effort (not on every OS)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path):
    """Context manager for writing ``path`` atomically with any library.

    Yields a temporary path (``str``) in the same directory as ``path``, with the same
    suffix (libraries that choose the format by extension still work). The temporary file
    exists (empty, created with the usual umask permissions); the body writes or overwrites
    it. When the body returns, the file is fsynced and ``os.replace``d onto ``path``
    (atomic on POSIX and Windows); when the body raises (any exception, including
    ``KeyboardInterrupt``) the temporary file is deleted and the exception re-raised, so
    ``path`` is either the complete new file or untouched. Parent directories are created.

    >>> with atomic_path("out/image.png") as tmp:
    ...     Image.fromarray(pixels).save(tmp)
    """
    p = _as_path("atomic_path", path)
    p = p.parent.resolve() / p.name
    if p.is_dir():
        raise bad("atomic_path", "path", str(path), "a file path, not a directory", IsADirectoryError)
    p.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = p.with_name(f".{p.stem}.tmp-{secrets.token_hex(6)}{p.suffix}")
        try:
            os.close(os.open(tmp, flags, 0o666))  # mode 0o666 & ~umask, like open()
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 48 random bits
        raise FileExistsError(f"atomic_path(): could not create a temporary file next to {p}")
    try:
        yield str(tmp)
        if not tmp.is_file():
            raise bad("atomic_path", "path", str(path),
                      "a body that leaves the temporary file in place (it was removed or renamed)",
                      FileNotFoundError)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(p.parent)


def atomic_write_bytes(path, data) -> None:
    """Write ``data`` (``bytes``, ``bytearray`` or ``memoryview``) to ``path`` atomically
    (see :func:`atomic_path`); parent directories are created."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise bad("atomic_write_bytes", "data", data, "bytes, bytearray or memoryview", TypeError)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()


# ---------------------------------------------------------------------------------------
# OpenEXR
# ---------------------------------------------------------------------------------------
def _image_array(func: str, param: str, image, channels=(3, 4), allow_gray=False,
                 dtype=np.float32) -> np.ndarray:
    """Check an image's rank, channel count, size and finiteness; return it as ``dtype``."""
    try:
        a = np.asarray(image)
    except (TypeError, ValueError):
        raise bad(func, param, image, "a numeric array (H, W, C)") from None
    if a.dtype.kind not in "biuf":
        raise bad(func, param, a, "a real numeric array (H, W, C)")
    ranks = "(H, W), " if allow_gray else ""
    if not (a.ndim == 3 or (allow_gray and a.ndim == 2)):
        raise bad(func, param, a, f"an array of shape {ranks}(H, W, {' or '.join(map(str, channels))})")
    if a.ndim == 3 and a.shape[2] not in channels:
        raise bad(func, param, a, f"{' or '.join(map(str, channels))} channels in the last axis")
    if a.size == 0:
        raise bad(func, param, a, "a non-empty image (H, W >= 1)")
    with np.errstate(over="ignore", invalid="ignore"):
        out = a.astype(dtype)
    if out.dtype.kind == "f" and not np.all(np.isfinite(out)):
        n = int(out.size - np.count_nonzero(np.isfinite(out)))
        raise bad(func, param, a, f"finite values representable as {np.dtype(dtype).name} "
                                  f"(found {n} NaN/inf)")
    return out


def write_exr(path, rgba) -> None:
    """Write an HDR image as a single-part scanline OpenEXR file (ZIP compression).

    Args:
        path: target file (conventionally ``.exr``); written atomically, parents created.
        rgba: float array ``(H, W, 4)`` (channels R, G, B, A) or ``(H, W, 3)`` (R, G, B), in
            linear units; stored as 32-bit float channels named ``R``, ``G``, ``B``(, ``A``),
            bit-exact for float32 input. Every value must be finite (NaN and ±inf are
            rejected, as are float64 values that overflow float32).
    """
    import OpenEXR

    f = "write_exr"
    a = _image_array(f, "rgba", rgba)
    names = "RGBA"[: a.shape[2]]
    channels = {n: np.ascontiguousarray(a[:, :, i]) for i, n in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        OpenEXR.File(header, channels).write(tmp)


def _open_exr(func: str, path):
    import OpenEXR

    p = _existing_file(func, path)
    try:
        exr = OpenEXR.File(str(p), separate_channels=True)
        channels = exr.channels()
    except Exception as e:  # the library raises RuntimeError (and others) on bad files
        raise bad(func, "path", str(path), f"a readable OpenEXR file (OpenEXR said: {e})") from e
    return {name: ch.pixels for name, ch in channels.items()}


def read_exr_channels(path) -> dict:
    """Read the first part of an OpenEXR file as ``{channel name: array (H, W)}``.

    Arrays keep the stored pixel type (float32 for FLOAT, float16 for HALF, uint32 for
    UINT). A missing file raises ``FileNotFoundError``, a corrupt or non-EXR file
    ``ValueError``.
    """
    return _open_exr("read_exr_channels", path)


def read_exr(path) -> np.ndarray:
    """Read an OpenEXR file (first part) as a float32 array ``(H, W, C)``.

    Channel order: those of ``R, G, B, A`` that are present, in that order, then any other
    channels sorted by name (an RGBA file gives ``(H, W, 4)`` in R, G, B, A order; an RGB
    file ``(H, W, 3)``). A missing file raises ``FileNotFoundError``, a corrupt or non-EXR
    file (or channels of different resolutions) ``ValueError``.
    """
    f = "read_exr"
    chans = _open_exr(f, path)
    first = [n for n in "RGBA" if n in chans]
    order = first + sorted(n for n in chans if n not in first)
    if not order:
        raise bad(f, "path", str(path), "an OpenEXR file with at least one channel")
    shapes = {chans[n].shape for n in order}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise bad(f, "path", str(path), "channels that are all 2-D and of one resolution "
                                        f"(found shapes {sorted(shapes)}); use read_exr_channels")
    return np.stack([np.asarray(chans[n], dtype=np.float32) for n in order], axis=-1)


# ---------------------------------------------------------------------------------------
# tone mapping and PNG
# ---------------------------------------------------------------------------------------
def srgb_encode(linear) -> np.ndarray:
    """IEC 61966-2-1 sRGB transfer curve on values in [0, 1] (clipped first), float64:
    ``12.92·c`` for ``c <= 0.0031308``, else ``1.055·c^(1/2.4) − 0.055``."""
    c = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def _rgb_part(a: np.ndarray) -> np.ndarray:
    return a if a.ndim == 2 else a[..., :3]


def auto_exposure(rgb) -> float:
    """Exposure that maps the 99.5th percentile of ``max(R, G, B)`` per pixel to 1.

    ``rgb``: float array ``(H, W, 3)``, ``(H, W, 4)`` (alpha ignored) or ``(H, W)`` (gray),
    finite. Returns ``1 / p99.5``, or 1.0 when that percentile is <= 0 (a black image).
    """
    a = _image_array("auto_exposure", "rgb", rgb, allow_gray=True, dtype=np.float64)
    m = _rgb_part(a)
    m = m if m.ndim == 2 else m.max(axis=-1)
    p = float(np.percentile(m, 99.5))
    return 1.0 / p if p > 0 and np.isfinite(1.0 / p) else 1.0


def tonemap(rgba, exposure: float = 1.0) -> np.ndarray:
    """Linear HDR image to 8-bit sRGB.

    ``rgba``: float array ``(H, W, 3)``, ``(H, W, 4)`` or ``(H, W)`` (gray), finite.
    Colour: ``round(255 · srgb(clip(c · exposure, 0, 1)))`` with the IEC 61966-2-1 curve
    (:func:`srgb_encode`), so 0 → 0, 1 → 255, 0.5 → 188. Alpha (channel 3) is not exposed
    or gamma-encoded: ``round(255 · clip(a, 0, 1))``. RGB values are written as given (no
    un-premultiplication). ``exposure``: finite, > 0. Returns uint8 of the input's shape.
    """
    f = "tonemap"
    a = _image_array(f, "rgba", rgba, allow_gray=True, dtype=np.float64)
    try:
        e = float(exposure)
    except (TypeError, ValueError):
        raise bad(f, "exposure", exposure, "a finite number > 0") from None
    if not (np.isfinite(e) and e > 0):
        raise bad(f, "exposure", exposure, "a finite number > 0")
    out = np.empty(a.shape, dtype=np.uint8)
    enc = srgb_encode(_rgb_part(a) * e)
    if a.ndim == 2:
        out[...] = np.rint(enc * 255.0)
    else:
        out[..., :3] = np.rint(enc * 255.0)
        if a.shape[2] == 4:
            out[..., 3] = np.rint(np.clip(a[..., 3], 0.0, 1.0) * 255.0)
    return out


def write_png(path, image, exposure: float | None = None) -> None:
    """Write an 8-bit PNG (via Pillow), atomically.

    ``image``: uint8 ``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)``, written as is (gray, RGB,
    RGBA); or a float array of those shapes, tone-mapped with :func:`tonemap` at
    ``exposure`` (``None``: :func:`auto_exposure`). ``exposure`` must be ``None`` for uint8.
    """
    from PIL import Image

    f = "write_png"
    if isinstance(image, np.ndarray) and image.dtype == np.uint8:
        if exposure is not None:
            raise bad(f, "exposure", exposure, "None for a uint8 image (it is written as is)")
        px = _image_array(f, "image", image, allow_gray=True, dtype=np.uint8)
    else:
        try:
            fa = np.asarray(image)
        except (TypeError, ValueError):
            raise bad(f, "image", image, "a uint8 or float array (H, W[, 3 or 4])") from None
        if fa.dtype.kind != "f":
            raise bad(f, "image", fa, "a uint8 array (written as is) or a float array (tone-mapped)")
        fa = _image_array(f, "image", fa, allow_gray=True, dtype=np.float64)
        px = tonemap(fa, auto_exposure(fa) if exposure is None else exposure)
    img = Image.fromarray(np.ascontiguousarray(px))
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")


# ---------------------------------------------------------------------------------------
# volumes
# ---------------------------------------------------------------------------------------
def _volume_array(func: str, path, a) -> np.ndarray:
    """Rank-3 float32 view of a loaded grid: a 4-D array with a length-1 axis in front or
    at the end (a channel axis) is squeezed."""
    a = np.asarray(a)
    if a.dtype.kind not in "biuf":
        raise bad(func, "path", str(path), f"a real numeric grid (the file holds dtype {a.dtype})")
    if a.ndim == 4 and a.shape[-1] == 1:
        a = a[..., 0]
    elif a.ndim == 4 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 3:
        raise bad(func, "path", str(path),
                  f"a 3-D scalar grid (nz, ny, nx) (the file holds shape {a.shape})")
    if a.size == 0:
        raise bad(func, "path", str(path), f"a non-empty grid (the file holds shape {a.shape})")
    with np.errstate(over="ignore", invalid="ignore"):
        return np.ascontiguousarray(a, dtype=np.float32)


def read_nrrd(path) -> tuple:
    """Read a NRRD (``.nrrd``, or ``.nhdr`` with its detached data) volume.

    Returns ``(data, spacing, origin)`` like :func:`read_volume_file`. The header lists axes
    fastest first (x, y, z); pynrrd with ``index_order='C'`` reverses the *data* to
    ``[z, y, x]`` but leaves the header as written, so row ``i`` of ``space directions``
    (and entry ``i`` of ``spacings``) belongs to axis x, y, z for i = 0, 1, 2. Spacing is
    the norm of each row (orientation, i.e. rotation or flips, is not kept), else
    ``spacings``, else 1. NRRD's ``space origin`` is the *centre of the first sample*; the
    returned origin is the box's low corner, ``space origin − ½·spacing`` per axis (0 when
    the header has no origin). A length-1 non-spatial axis (first or last in the file's
    order) is dropped.
    """
    import nrrd

    f = "read_nrrd"
    p = _existing_file(f, path)
    try:
        data, header = nrrd.read(str(p), index_order="C")
    except Exception as e:
        raise bad(f, "path", str(path), f"a readable NRRD file (pynrrd said: {e})") from e
    data = np.asarray(data)
    nd = data.ndim
    # per-axis spacing in the header's (Fortran, fastest-first) order; NaN = unknown
    sp = np.full(nd, np.nan)
    try:
        if header.get("space directions") is not None:
            dirs = np.asarray(header["space directions"], dtype=np.float64)
            if dirs.ndim == 2 and dirs.shape[0] == nd:
                sp = np.linalg.norm(dirs, axis=1)  # 'none' rows are NaN -> NaN
        elif header.get("spacings") is not None:
            s = np.asarray(header["spacings"], dtype=np.float64).ravel()
            if s.shape == (nd,):
                sp = np.abs(s)
    except (TypeError, ValueError) as e:
        raise bad(f, "path", str(path), f"a NRRD header with numeric spacing ({e})") from e
    # drop a length-1 non-spatial axis: C axis 0 is Fortran axis nd-1 and vice versa
    if nd == 4 and data.shape[-1] == 1:  # Fortran axis 0 (e.g. a 1-channel axis)
        data, sp = data[..., 0], sp[1:]
    elif nd == 4 and data.shape[0] == 1:
        data, sp = data[0], sp[:3]
    data = _volume_array(f, path, data)
    sp = np.where(np.isfinite(sp) & (sp != 0), sp, 1.0) if sp.shape == (3,) else np.ones(3)
    org = np.zeros(3)
    so = header.get("space origin")
    if so is not None:
        try:
            so = np.asarray(so, dtype=np.float64).ravel()
        except (TypeError, ValueError) as e:
            raise bad(f, "path", str(path), f"a NRRD header with a numeric space origin ({e})") from e
        if so.shape == (3,) and np.all(np.isfinite(so)):
            org = so - 0.5 * sp
    return data, tuple(float(v) for v in sp), tuple(float(v) for v in org)


def read_npy(path) -> tuple:
    """Read a NumPy ``.npy`` grid ``(nz, ny, nx)`` (``allow_pickle=False``); spacing
    ``(1, 1, 1)``, origin ``(0, 0, 0)``. Returns ``(data, spacing, origin)``."""
    f = "read_npy"
    p = _existing_file(f, path)
    try:
        a = np.load(p, allow_pickle=False)
    except Exception as e:
        raise bad(f, "path", str(path), f"a readable .npy file (NumPy said: {e})") from e
    if not isinstance(a, np.ndarray):  # e.g. an .npz archive renamed to .npy
        raise bad(f, "path", str(path), "a .npy file holding one array")
    return _volume_array(f, path, a), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)


# Mitsuba .vol: b"VOL", uint8 version 3, int32 encoding (1 = float32), int32 xres, yres,
# zres, channels, float32 bbox (xmin, ymin, zmin, xmax, ymax, zmax), then float32 data
# indexed ((z·yres + y)·xres + x)·channels + c, all little endian.
_VOL_HEADER = struct.Struct("<3sBiiiii6f")  # 48 bytes


def _vec3(func: str, param: str, x) -> np.ndarray:
    try:
        v = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
        raise bad(func, param, x, "three finite numbers (x, y, z)")
    return v


def write_vol(path, data, box_min=(0.0, 0.0, 0.0), box_max=(1.0, 1.0, 1.0)) -> None:
    """Write a Mitsuba 3 grid volume file (``.vol``, version 3, float32), atomically.

    ``data``: finite array ``(nz, ny, nx)`` or ``(nz, ny, nx, C)`` indexed ``[z, y, x(, c)]``,
    stored as float32 (a C-order ``[z, y, x]`` array already has the file's layout, x
    fastest). ``box_min``, ``box_max``: world box in x, y, z order, ``box_max > box_min``
    (stored as float32; dvr reads spacing and origin from it). Mitsuba 3.9's
    ``gridvolume`` ignores the stored box: its ``to_world`` alone places the grid (see
    ``dvr.mitsuba``).
    """
    f = "write_vol"
    try:
        a = np.asarray(data)
    except (TypeError, ValueError):
        raise bad(f, "data", data, "a numeric array (nz, ny, nx) or (nz, ny, nx, C)") from None
    if a.dtype.kind not in "biuf":
        raise bad(f, "data", a, "a real numeric array (nz, ny, nx) or (nz, ny, nx, C)")
    if a.ndim == 3:
        a = a[..., None]
    if a.ndim != 4:
        raise bad(f, "data", a, "an array of shape (nz, ny, nx) or (nz, ny, nx, C)")
    if a.size == 0:
        raise bad(f, "data", a, "a non-empty array (every axis >= 1)")
    with np.errstate(over="ignore", invalid="ignore"):
        a = np.ascontiguousarray(a, dtype="<f4")
    if not np.all(np.isfinite(a)):
        n = int(a.size - np.count_nonzero(np.isfinite(a)))
        raise bad(f, "data", np.asarray(data), f"finite float32 values (found {n} NaN/inf)")
    lo, hi = _vec3(f, "box_min", box_min), _vec3(f, "box_max", box_max)
    if not np.all(hi > lo):
        raise bad(f, "box_max", box_max, f"greater than box_min {tuple(lo.tolist())} on every axis")
    nz, ny, nx, c = a.shape
    head = _VOL_HEADER.pack(b"VOL", 3, 1, nx, ny, nz, c, *lo.tolist(), *hi.tolist())
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(head)
            fh.write(a.tobytes(order="C"))
            fh.flush()


def read_vol(path, squeeze: bool = True) -> tuple:
    """Read a Mitsuba grid volume file (``.vol``, version 3, float32 encoding).

    Returns ``(data, box_min, box_max)``: ``data`` float32 ``(nz, ny, nx, C)``, or
    ``(nz, ny, nx)`` when C = 1 and ``squeeze``; ``box_min``, ``box_max`` float64 arrays
    (x, y, z). A missing file raises ``FileNotFoundError``; a bad magic, version or
    encoding, or a size that does not match the header (truncated or trailing bytes),
    ``ValueError``.
    """
    f = "read_vol"
    p = _existing_file(f, path)
    with open(p, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        raw = fh.read(_VOL_HEADER.size)
        if len(raw) < _VOL_HEADER.size:
            raise bad(f, "path", str(path), f"a .vol file with a {_VOL_HEADER.size}-byte header "
                                            f"(the file has {size} bytes)")
        magic, version, enc, nx, ny, nz, c, *box = _VOL_HEADER.unpack(raw)
        if magic != b"VOL":
            raise bad(f, "path", str(path), f"a file starting with b'VOL' (it starts with {magic!r})")
        if version != 3:
            raise bad(f, "path", str(path), f"a .vol file of version 3 (it has version {version})")
        if enc != 1:
            raise bad(f, "path", str(path), f"a .vol file with encoding 1 = float32 (it has {enc})")
        if min(nx, ny, nz, c) < 1:
            raise bad(f, "path", str(path), f"positive resolution and channel count "
                                            f"(header says {nx}x{ny}x{nz}, {c} channels)")
        n = nx * ny * nz * c
        want = _VOL_HEADER.size + 4 * n
        if size != want:
            what = "truncated" if size < want else "has trailing bytes"
            raise bad(f, "path", str(path),
                      f"a .vol file of {want} bytes for {nx}x{ny}x{nz}x{c} float32 voxels "
                      f"(it has {size}: {what})")
        a = np.fromfile(fh, dtype="<f4", count=n)
    if a.size != n:  # the file shrank while we read it
        raise bad(f, "path", str(path), f"{n} float32 voxels (read {a.size})")
    a = a.astype(np.float32).reshape(nz, ny, nx, c)
    if squeeze and c == 1:
        a = a[..., 0]
    box = np.asarray(box, dtype=np.float64)
    return a, box[:3].copy(), box[3:].copy()


def read_volume_file(path) -> tuple:
    """Read a scalar volume file, choosing the reader by suffix (case-insensitive).

    Suffixes: ``.nrrd``/``.nhdr`` (:func:`read_nrrd`), ``.npy`` (:func:`read_npy`), ``.vol``
    (Mitsuba grid, :func:`read_vol`; spacing ``(box_max − box_min)/(nx, ny, nz)``, origin
    ``box_min``; one channel only).

    Returns ``(data, spacing, origin)``: ``data`` float32 ``(nz, ny, nx)`` indexed
    ``[z, y, x]`` (values not checked for NaN here: ``Volume`` does that), ``spacing``
    ``(sx, sy, sz)`` and ``origin`` ``(ox, oy, oz)`` tuples of floats in world units, the
    origin being the low corner of the world box. A 4-D grid whose first or last axis has
    length 1 is squeezed to 3-D. Raises ``FileNotFoundError`` for a missing file and
    ``ValueError`` for an unknown suffix or a corrupt file (the message names the file).
    """
    f = "read_volume_file"
    p = _as_path(f, path)
    suffix = p.suffix.lower()
    if suffix not in VOLUME_SUFFIXES:
        raise bad(f, "path", str(path), "a file ending in " + ", ".join(VOLUME_SUFFIXES))
    if not p.is_file():
        raise bad(f, "path", str(path), "an existing volume file", FileNotFoundError)
    if suffix in (".nrrd", ".nhdr"):
        return read_nrrd(p)
    if suffix == ".npy":
        return read_npy(p)
    data, lo, hi = read_vol(p, squeeze=False)
    if data.shape[3] != 1:
        raise bad(f, "path", str(path), f"a one-channel .vol grid (the file has {data.shape[3]} "
                                        "channels; use read_vol)")
    data = _volume_array(f, path, data[..., 0])
    nz, ny, nx = data.shape
    sp = (hi - lo) / np.array([nx, ny, nz], dtype=np.float64)
    return data, tuple(float(v) for v in sp), tuple(float(v) for v in lo)
