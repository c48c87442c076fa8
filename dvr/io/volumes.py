"""Volume files: NRRD (``.nrrd``/``.nhdr``), NumPy ``.npy``, Mitsuba ``.vol`` and VTK
image data (``.vti``, legacy ``.vtk``: [`dvr.io.vtkfiles`][dvr.io.vtkfiles]).

Volumes are float32 arrays ``(nz, ny, nx)`` indexed ``[z, y, x]``; spacing and origin are
tuples in x, y, z order and world units; ``origin`` is the low corner of the world box
``[origin, origin + (nx, ny, nz)·spacing]`` (voxel centres at ``origin + (i + ½)·spacing``,
``docs/theory.md`` section 2). [`load_volume`][dvr.io.volumes.load_volume] reads any of them into a
[`dvr.Volume`][dvr.model.volume.Volume].
"""

from __future__ import annotations

import os
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np

from ..errors import bad
from ..model import Volume
from .files import as_path, atomic_path, existing_file

__all__ = ["VOLUME_SUFFIXES", "load_volume", "save_vol", "read_volume_file", "read_nrrd",
           "read_npy", "write_vol", "read_vol"]

VOLUME_SUFFIXES = (".nrrd", ".nhdr", ".npy", ".vol", ".vti", ".vtk")

#: what the NRRD and NumPy readers raise on a file that is not what its suffix says
_READ_ERRORS = (ValueError, TypeError, KeyError, IndexError, EOFError, OSError, zlib.error,
                UnicodeDecodeError)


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


_AXES = "xyz"


def _nrrd_axes(f: str, path, dirs, spacings) -> tuple:
    """How the three file axes (x, y, z: fastest first) lie in the world: ``(perm, sign,
    spacing, oblique)`` with file axis ``i`` along world axis ``perm[i]``, running
    towards ``sign[i]`` (±1), ``spacing[i]`` > 0 world units apart; ``oblique`` is the
    largest angle (degrees) between an axis and the world axis it was given (0 when the
    file's grid is axis-aligned). Unknown spacings (NaN) become 1 with a warning; zero,
    infinite or linearly dependent ones are errors naming the axis."""
    perm, sign, sp, angle = [0, 1, 2], [1, 1, 1], [1.0, 1.0, 1.0], 0.0
    if dirs is not None:
        for i, row in enumerate(dirs):
            name = f"space directions (axis {i}, {_AXES[i]})"
            if not np.all(np.isfinite(row)):
                if np.all(np.isnan(row)):
                    warnings.warn(f"read_nrrd({str(path)!r}): {name} is 'none' for a spatial "
                                  "axis: its direction and spacing are unknown; read as "
                                  f"+{_AXES[i]} with spacing 1", stacklevel=4)
                    perm[i] = i
                    continue
                raise bad(f, name, row.tolist(), f"finite numbers (in {path})")
            n = float(np.linalg.norm(row))
            if n == 0:
                raise bad(f, name, row.tolist(), "a non-zero vector (its length is the voxel "
                                                 f"spacing along that axis; in {path})")
            j = int(np.argmax(np.abs(row)))
            perm[i], sign[i], sp[i] = j, int(np.sign(row[j])), n
            angle = max(angle, float(np.degrees(np.arccos(min(1.0, abs(row[j]) / n)))))
        if sorted(perm) != [0, 1, 2]:
            raise bad(f, "space directions", np.asarray(dirs).tolist(),
                      "three directions along different world axes (these are closest to "
                      f"world axes {[_AXES[j] for j in perm]}; in {path})")
        return perm, sign, sp, angle
    if spacings is not None:
        for i, v in enumerate(spacings):
            name = f"spacings (axis {i}, {_AXES[i]})"
            if np.isnan(v):
                warnings.warn(f"read_nrrd({str(path)!r}): {name} is NaN (unknown); read as "
                              "spacing 1", stacklevel=4)
            elif not np.isfinite(v) or v == 0:
                raise bad(f, name, float(v), "a finite spacing != 0 (the voxel spacing along "
                                             f"that axis; in {path})")
            else:
                sign[i], sp[i] = (1 if v > 0 else -1), abs(float(v))
                if v < 0:
                    warnings.warn(f"read_nrrd({str(path)!r}): {name} is {v:g}: read as "
                                  f"spacing {abs(v):g} with the axis reversed (samples run "
                                  f"towards -{_AXES[i]})", stacklevel=4)
    return perm, sign, sp, angle


def _check_nrrd_tail(f, p, header, nbytes: int) -> None:
    """Refuse bytes after the data of a ``.nrrd`` file with attached raw or gzip data
    (pynrrd reads the data it needs and ignores what follows: a truncated copy, two files
    concatenated). Detached data and byte or line skips are not checked."""
    enc = str(header.get("encoding", "raw")).lower()
    if header.get("data file") or header.get("datafile") or "byte skip" in header \
            or "line skip" in header or enc not in ("raw", "gzip", "gz"):
        return
    with open(p, "rb") as fh:
        head = fh.read(1 << 20)
    end = head.find(b"\n\n")
    if end < 0:
        return
    if enc == "raw":
        extra = p.stat().st_size - (end + 2) - nbytes
    else:
        body = p.read_bytes()[end + 2:]
        import zlib

        d = zlib.decompressobj(zlib.MAX_WBITS | 32)
        try:
            d.decompress(body)
        except zlib.error:
            return  # pynrrd has read it; nothing more to say
        extra = len(d.unused_data)
    if extra > 0:
        raise bad(f, "path", str(p), f"a NRRD file that ends with its data (this one has {extra:,} "
                                     "bytes after it: a damaged or concatenated file)")


def read_nrrd(path) -> tuple:
    """Read a NRRD (``.nrrd``, or ``.nhdr`` with its detached data) volume.

    Returns ``(data, spacing, origin)`` like [`read_volume_file`][dvr.io.volumes.read_volume_file], in the coordinates
    of the file's ``space`` (for ``left-posterior-superior``, as 3D Slicer and DICOM write
    it, world +x is left, +y posterior, +z superior; no frame is converted into another).

    The header lists axes fastest first (x, y, z); pynrrd with ``index_order='C'`` reverses
    the *data* to ``[z, y, x]`` and leaves the header as written, so row ``i`` of ``space
    directions`` (and entry ``i`` of ``spacings``) belongs to file axis i = x, y, z.

    Orientation is honoured where a dvr volume (an axis-aligned grid) can hold it: a
    direction along a world axis, with either sign and in any order (flips and
    permutations, e.g. ``(-0.5,0,0) (0,-0.5,0) (0,0,2)``), reorders and reverses the data
    so that it runs along +x, +y, +z of the world with spacing = the row's length. A
    rotated (oblique) grid cannot be held: it is read as the nearest axis-aligned one
    (each axis along the world axis closest to its direction) with a warning that says by
    how many degrees and how far the corners move. Without ``space directions``,
    ``spacings`` give the spacing (a negative one reverses the axis, with a warning); NaN
    or ``none`` (unknown) spacings are read as 1 with a warning; zero or infinite ones are
    errors naming the axis. ``space origin`` is the world position of the *centre of the
    first sample*; the returned origin is the box's low corner (0 when the header has no
    origin). A length-1 non-spatial axis (first or last in the file's order) is dropped.
    """
    import nrrd

    f = "read_nrrd"
    p = existing_file(f, path)
    try:
        data, header = nrrd.read(str(p), index_order="C")
    except _READ_ERRORS + (nrrd.NRRDError,) as e:
        raise bad(f, "path", str(path), f"a readable NRRD file (pynrrd said: {e})") from e
    data = np.asarray(data)
    _check_nrrd_tail(f, p, header, data.nbytes)
    nd = data.ndim
    dirs = spacings = None
    try:  # per-axis rows in the header's (Fortran, fastest-first) order
        if header.get("space directions") is not None:
            dirs = np.asarray(header["space directions"], dtype=np.float64)
        elif header.get("spacings") is not None:
            spacings = np.asarray(header["spacings"], dtype=np.float64).ravel()
    except (TypeError, ValueError) as e:
        raise bad(f, "path", str(path), f"a NRRD header with numeric spacing ({e})") from e
    if dirs is not None and (dirs.ndim != 2 or dirs.shape[0] != nd):
        raise bad(f, "space directions", dirs.tolist(),
                  f"one row per axis ({nd} rows; in {path})")
    if spacings is not None and spacings.shape != (nd,):
        raise bad(f, "spacings", spacings.tolist(),
                  f"one spacing per axis ({nd}; in {path})")
    # drop a length-1 non-spatial axis: C axis 0 is Fortran axis nd-1 and vice versa
    if nd == 4 and data.shape[-1] == 1:  # Fortran axis 0 (e.g. a 1-channel axis)
        data, keep = data[..., 0], slice(1, None)
    elif nd == 4 and data.shape[0] == 1:
        data, keep = data[0], slice(0, 3)
    else:
        keep = slice(None)
    dirs = None if dirs is None else dirs[keep]
    spacings = None if spacings is None else spacings[keep]
    data = _volume_array(f, path, data)
    if dirs is not None and dirs.shape[1] != 3:
        raise bad(f, "space directions", dirs.tolist(),
                  f"3-D directions (space dimension 3; in {path})")
    perm, sign, sp, angle = _nrrd_axes(f, path, dirs, spacings)
    so = header.get("space origin")
    if so is not None:
        try:
            so = np.asarray(so, dtype=np.float64).ravel()
        except (TypeError, ValueError) as e:
            raise bad(f, "path", str(path), f"a NRRD header with a numeric space origin ({e})") from e
        if so.shape != (3,) or not np.all(np.isfinite(so)):
            raise bad(f, "space origin", so.tolist(), f"three finite numbers (x, y, z; in {path})")
    # file axis i is C axis 2 - i; world axis j must become C axis 2 - j
    src = [0, 0, 0]
    for i, j in enumerate(perm):
        src[2 - j] = 2 - i
    data = np.transpose(data, src)
    n_file = [data.shape[2 - perm[i]] for i in range(3)]  # samples along file axis i
    spacing, origin = [0.0] * 3, [0.0] * 3
    for i, j in enumerate(perm):
        if sign[i] < 0:
            data = np.flip(data, axis=2 - j)
        spacing[j] = sp[i]
        if so is not None:  # lowest sample centre along world axis j, minus half a voxel
            extent = sign[i] * (n_file[i] - 1) * sp[i]
            origin[j] = so[j] + min(0.0, extent) - 0.5 * sp[i]
    if angle > 1e-6:
        corner = 0.0
        for i, j in enumerate(perm):  # how far the far end of each axis moves
            row = dirs[i] * (n_file[i] - 1)
            aligned = np.zeros(3)
            aligned[j] = sign[i] * sp[i] * (n_file[i] - 1)
            corner += float(np.linalg.norm(row - aligned))
        warnings.warn(f"read_nrrd({str(path)!r}): the grid is rotated {angle:.3g} degrees "
                      "from the world axes (oblique 'space directions'); dvr volumes are "
                      "axis-aligned, so it is read as the nearest axis-aligned grid "
                      f"(spacing {tuple(round(float(v), 6) for v in spacing)}, origin "
                      f"{tuple(round(float(v), 6) for v in origin)}); voxels move by up to "
                      f"{corner:.3g} world units from where the file puts them",
                      stacklevel=3)
    data = np.ascontiguousarray(data)
    return data, tuple(float(v) for v in spacing), tuple(float(v) for v in origin)


def read_npy(path) -> tuple:
    """Read a NumPy ``.npy`` grid ``(nz, ny, nx)`` (``allow_pickle=False``); spacing
    ``(1, 1, 1)``, origin ``(0, 0, 0)``. Returns ``(data, spacing, origin)``."""
    f = "read_npy"
    p = existing_file(f, path)
    try:
        a = np.load(p, allow_pickle=False)
    except _READ_ERRORS as e:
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
    p = existing_file(f, path)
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

    Suffixes: ``.nrrd``/``.nhdr`` ([`read_nrrd`][dvr.io.volumes.read_nrrd]), ``.npy`` ([`read_npy`][dvr.io.volumes.read_npy]), ``.vol``
    (Mitsuba grid, [`read_vol`][dvr.io.volumes.read_vol]; spacing ``(box_max − box_min)/(nx, ny, nz)``, origin
    ``box_min``; one channel only), ``.vti`` and legacy ``.vtk`` structured points (VTK
    image data, [`dvr.io.vtkfiles.read_vti`][dvr.io.vtkfiles.read_vti] / ``read_vtk_legacy``, needs the ``vtk``
    extra; VTK's Origin is the first voxel *centre*, so the origin returned is
    ``Origin − ½·spacing``). ParaView and 3D Slicer render such a volume in the
    ``"points"`` box: set ``[volume] box = "points"`` in a scene to see what they see.

    Returns ``(data, spacing, origin)``: ``data`` float32 ``(nz, ny, nx)`` indexed
    ``[z, y, x]`` (values not checked for NaN here: ``Volume`` does that), ``spacing``
    ``(sx, sy, sz)`` and ``origin`` ``(ox, oy, oz)`` tuples of floats in world units, the
    origin being the low corner of the world box. A 4-D grid whose first or last axis has
    length 1 is squeezed to 3-D. Raises ``FileNotFoundError`` for a missing file and
    ``ValueError`` for an unknown suffix or a corrupt file (the message names the file).
    """
    f = "read_volume_file"
    p = as_path(f, path)
    suffix = p.suffix.lower()
    if suffix not in VOLUME_SUFFIXES:
        raise bad(f, "path", str(path), "a file ending in " + ", ".join(VOLUME_SUFFIXES))
    if not p.is_file():
        raise bad(f, "path", str(path), "an existing volume file", FileNotFoundError)
    if suffix in (".nrrd", ".nhdr"):
        return read_nrrd(p)
    if suffix == ".npy":
        return read_npy(p)
    if suffix in (".vti", ".vtk"):
        from .vtkfiles import read_vti, read_vtk_legacy

        data, sp, org = (read_vti if suffix == ".vti" else read_vtk_legacy)(p)
        return _volume_array(f, path, data), sp, org
    data, lo, hi = read_vol(p, squeeze=False)
    if data.shape[3] != 1:
        raise bad(f, "path", str(path), f"a one-channel .vol grid (the file has {data.shape[3]} "
                                        "channels; use read_vol)")
    data = _volume_array(f, path, data[..., 0])
    nz, ny, nx = data.shape
    sp = (hi - lo) / np.array([nx, ny, nz], dtype=np.float64)
    return data, tuple(float(v) for v in sp), tuple(float(v) for v in lo)


def load_volume(path, *, value_range=None, spacing=None, origin=None) -> Volume:
    """Load NRRD (``.nrrd``/``.nhdr``), NumPy ``.npy``, Mitsuba ``.vol`` or VTK image data
    (``.vti``, legacy ``.vtk``) as a [`dvr.Volume`][dvr.model.volume.Volume] named after the file.

    Spacing and origin come from the file where it has them (NRRD ``space directions``
    and ``space origin``; ``.vol`` bounding box; VTK ``Spacing`` and ``Origin − ½·spacing``)
    and can be overridden. The box is dvr's ``"cells"`` (pass ``.with_box("points")`` for
    VTK's)."""
    p = Path(path)
    if not p.is_file():
        raise bad("load_volume", "path", str(path), "an existing volume file", FileNotFoundError)
    data, sp, org = read_volume_file(p)
    return Volume(data, spacing if spacing is not None else sp,
                  origin if origin is not None else org, value_range, name=p.stem)


def save_vol(path, volume: Volume) -> None:
    """Write the volume's raw grid as a Mitsuba ``.vol`` file with its cells' box."""
    write_vol(path, volume.data, volume.cells_min, volume.cells_max)
