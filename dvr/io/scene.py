"""Scene files: a volume, a transfer function, cameras and render settings in TOML.

A scene file has the tables below; every key is optional unless marked *required*, and
any key not listed here is an error (``ValueError`` naming the table, the key and the
valid keys). Lengths are world units (the unit of the voxel spacing: millimetres for the
shipped CT scans), angles are degrees, vectors are ``[x, y, z]``. Relative paths are
relative to the directory of the scene file.

``[volume]`` — *required*; exactly one of ``path``, ``paths``, ``glob`` and ``analytic``
(``paths``, ``glob`` and an analytic series make a *volume series*, below):

=================  ===========================================================  ==========
key                meaning (unit)                                               default
=================  ===========================================================  ==========
``path``           volume file (``.nrrd``/``.nhdr``/``.npy``/``.vol``), read    —
                   with ``Volume.load``; a missing file is ``FileNotFoundError``
``paths``          a series: a list of volume files, one per time step          —
``glob``           a series: a file pattern (``"data/series_*.nrrd"``), the     —
                   matches sorted by name; no match is ``FileNotFoundError``
``analytic``       name of a generated field: ``"gaussian_blobs"`` or           —
                   ``"sphere"``, or of a series: ``"blob_series"`` (formulas
                   below)
``shape``          analytic only: voxels per axis ``[nx, ny, nz]``              [32, 32, 32]
``steps``          ``blob_series`` only: time steps (integer >= 1)              4
``blobs``          ``gaussian_blobs``: rows ``[cx, cy, cz, sigma, amp]``;       see below
                   ``blob_series``: rows ``[cx, cy, cz, vx, vy, vz, sigma,
                   growth, amp]``
``radius``         ``sphere`` only: ball radius (normalized coordinates)        0.6
``softness``       ``sphere`` only: edge width (normalized coordinates)         0.08
``range``          ``[lo, hi]`` raw values mapped to s = 0 and s = 1            data min..max
                   (*required* with ``paths`` and ``glob``: one range for the
                   whole series; an analytic series defaults to its min..max)
``spacing``        voxel size ``[sx, sy, sz]`` (world units), overrides file    file, else 1
``origin``         low corner of the voxel cells ``[ox, oy, oz]`` (world        file, else 0
                   units; the first voxel centre is ``origin + spacing/2``,
                   VTK's image-data Origin)
``box``            the rendered box: ``"cells"`` (the voxel cells, dvr's and    "cells"
                   Mitsuba's) or ``"points"`` (the outer voxel centres, as
                   VTK, ParaView and 3D Slicer; nothing is extrapolated)
``flip``           axes to reverse, a list of ``"x"``, ``"y"``, ``"z"`` (e.g.    []
                   ``["x", "z"]`` turns a scan stored head-down upright: a
                   180° rotation about y; one axis alone mirrors the volume)
=================  ===========================================================  ==========

Analytic fields (``gaussian_blobs``, ``sphere``) and the series ``blob_series`` are
defined in [`dvr.analytic`][dvr.analytic].

**Volume series.** ``paths``, ``glob`` or ``analytic = "blob_series"`` give several
volumes (a simulation's time steps, a 4D CT) that one transfer function is fitted to
(``fit.problem``). Every volume of a series has the same shape, spacing and origin (so
all views share one box) and the same value range; ``spacing``, ``origin`` and ``flip``
apply to each. Every view belongs to one volume: a ``[[camera]]`` names it with
``volume = i`` (default 0), and ``[views]`` generates its views for each volume listed in
its ``volumes`` key (default ``"all"``: the same views of every volume, volume by volume).
`Scene.volume` is the first volume, for everything that expects one;
`Scene.volumes` is the series and `Scene.camera_volumes` each view's index
into it.

``[transfer]`` — optional (a scene without one can only be rendered with a transfer
function given separately); the table of [`TransferFunction.from_dict`][dvr.model.transfer.TransferFunction.from_dict]: either knot
lists ``absorption = [κ_0, …, κ_{R−1}]`` (per world unit, ≥ 0, R ≥ 2) and
``emission = [[r, g, b], …]`` (R rows, radiance per world unit, ≥ 0), or control points
``points = [s_0, …]`` (increasing in [0, 1]) with ``absorption``/``emission`` values at
them and ``knots`` (default 64) uniform knots to bake them to.

``[render]`` — optional (the [`dvr.RenderSettings`][dvr.model.settings.RenderSettings] of the scene and the image size):

=======================  =====================================================  ==========
key                      meaning (unit)                                         default
=======================  =====================================================  ==========
``width``, ``height``    image size (pixels, integers >= 1)                     256, 256
``step``                 step length as a fraction of the smallest spacing      0.5
``background``           RGB radiance behind the volume (>= 0)                  [0, 0, 0]
``jitter_seed``          integer seed of per-ray jitter offsets; absent: none   none
``early_termination``    stop a ray when T < ε, ε in [0, 1); absent: off        off
``samples``              where the steps sit: ``"midpoints"`` (dvr) or ``"vtk"``     midpoints
                         (the samples of VTK's GPU ray caster, ``t_in + k·Δ``;
                         with ``step`` = VTK's sample distance / smallest
                         spacing, dvr then sums exactly what VTK sums)
=======================  =====================================================  ==========

``[[camera]]`` — repeatable (an array of tables), one view each:

=================  ===========================================================  ==========
key                meaning (unit)                                               default
=================  ===========================================================  ==========
``eye``            *required*: camera position (world units)                    —
``target``         point looked at (world units)                                box centre
``up``             up direction                                                 [0, 0, 1]
``projection``     ``"pinhole"`` or ``"orthographic"``                          pinhole
``fov``            pinhole only: vertical field of view (degrees, 0..180)       30
``height``         orthographic only: vertical view extent (world units)        box diagonal
``volume``         the volume of a series this view sees (index from 0)         0
``image``          this view's target image for ``dvr fit`` (``.png``, ``.jpg``,  none
                   ``.tif``, ``.exr``; relative to the scene file): every
                   ``[[camera]]`` names one or none does, and a scene with
                   images has no ``[views]``; the file is read by the fit
=================  ===========================================================  ==========

``[views]`` — optional generated views, appended after the ``[[camera]]`` ones
(``docs/theory.md`` section 4):

===================  =========================================================  ==========
key                  meaning (unit)                                             default
===================  =========================================================  ==========
``kind``             ``"orbit"`` or ``"fibonacci"``                             orbit
``count``            number of views (integer >= 1)                             8
``distance``         eye distance from the target, in box diagonals             2.0
``distance_world``   eye distance in world units (instead of ``distance``)      —
``target``           point looked at (world units)                              box centre
``elevation``        orbit only: elevation above the x-y plane (degrees)        20
``azimuth``          orbit only: azimuth of the first view (degrees)            0
``projection``       ``"pinhole"`` or ``"orthographic"``                        pinhole
``fov``              pinhole only: vertical field of view (degrees)             30
``height``           orthographic only: vertical view extent (world units)      box diagonal
``volumes``          a series: ``"all"`` or a list of volume indices; the       "all"
                     views are generated for each of them, in that order
===================  =========================================================  ==========

A scene needs at least one view (``[[camera]]`` or ``[views]``). Top-level keys other
than these tables and ``description`` (a free-text string) are errors.
"""

from __future__ import annotations

import glob as globmod
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..analytic import ANALYTIC_FIELDS, ANALYTIC_SERIES, analytic_field, analytic_series
from ..errors import bad
from ..model import Camera, RenderSettings, TransferFunction, Volume, fibonacci_sphere, orbit
from ..model.camera import check_view_count
from ..model.settings import SAMPLES
from ..model.volume import BOXES, WORLD_LIMIT
from ..render import render
from .transfers import read_toml
from .volumes import load_volume

__all__ = ["Scene", "load_scene", "read_scene_doc", "scene_from_dict", "save_scene"]

_TOP_KEYS = ("description", "volume", "transfer", "render", "camera", "views")
_VOLUME_KEYS = ("path", "paths", "glob", "analytic", "shape", "steps", "blobs", "radius",
                "softness", "range", "spacing", "origin", "flip", "box")
_SOURCES = ("path", "paths", "glob", "analytic")
_ANALYTIC_ONLY = ("shape", "steps", "blobs", "radius", "softness")
_ANALYTIC_KEYS = {k: ("shape",) + v for k, v in {**ANALYTIC_FIELDS, **ANALYTIC_SERIES}.items()}
_RENDER_KEYS = ("width", "height", "step", "background", "jitter_seed", "early_termination",
                "samples")
_CAMERA_KEYS = ("eye", "target", "up", "projection", "fov", "height", "volume", "image")
_VIEWS_KEYS = ("kind", "count", "distance", "distance_world", "target", "elevation",
               "azimuth", "projection", "fov", "height", "volumes")

_F = "scene_from_dict"


# ---------------------------------------------------------------------------------------
# the scene
# ---------------------------------------------------------------------------------------
@dataclass
class Scene:
    """A loaded scene (see the module docstring for the file format).

    Attributes:
        volume: the scalar volume (the first of a series).
        transfer: the scene's transfer function, or None when the file has none.
        cameras: the views, explicit ``[[camera]]`` ones first, then the generated ones;
            each has ``width × height`` pixels.
        width, height: image size in pixels.
        settings: the [`dvr.RenderSettings`][dvr.model.settings.RenderSettings] of ``[render]`` (step, background,
            jitter seed, early termination).
        path: the scene file, or None for a scene built from a dict.
        doc: the (validated) document the scene was built from.
        base_dir: directory that relative paths in ``doc`` are relative to.
        volumes: every volume of a series (``[volume]`` first); ``[volume]`` alone when
            the scene has one.
        camera_volumes: per camera, the index into ``volumes`` of the volume it sees
            (all 0 without a series).
        camera_images: per camera, its target image (an absolute ``Path``, from
            ``[[camera]] image``), or None when the scene names none.
    """

    volume: Volume
    transfer: TransferFunction | None
    cameras: list
    width: int = 256
    height: int = 256
    settings: RenderSettings = field(default_factory=RenderSettings)
    path: Path | None = None
    doc: dict = field(default_factory=dict, repr=False)
    base_dir: Path | None = field(default=None, repr=False)
    volumes: list | None = field(default=None, repr=False)
    camera_volumes: list | None = field(default=None, repr=False)
    camera_images: list | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.volumes is None:
            self.volumes = [self.volume]
        if self.camera_volumes is None:
            self.camera_volumes = [0] * len(self.cameras)
        self.volumes = list(self.volumes)
        self.camera_volumes = [int(i) for i in self.camera_volumes]

    @property
    def is_series(self) -> bool:
        """Whether the scene has more than one volume."""
        return len(self.volumes) > 1

    def volume_of(self, index: int) -> Volume:
        """The volume camera ``index`` sees."""
        return self.volumes[self.camera_volumes[index]] if self.is_series else self.volume

    def _tf(self, func, transfer):
        tf = self.transfer if transfer is None else transfer
        if tf is None:
            raise bad(func, "transfer", None,
                      "a TransferFunction (this scene has no [transfer] table)")
        return tf

    def render(self, transfer: TransferFunction | None = None, cameras=None, volumes=None) -> list:
        """Render every view (or ``cameras``) with ``transfer`` (default: the scene's).

        ``volumes``: per camera, the index of the volume of a series it sees (default: the
        scene's `camera_volumes` for its own views, volume 0 for ``cameras``).
        Returns a list of float32 ``(H, W, 4)`` RGBA images (``dvr.render``); with jitter,
        every view keeps the offsets it has among all of them."""
        cams = self.cameras if cameras is None else list(cameras)
        tf = self._tf("Scene.render", transfer)
        if volumes is None:
            volumes = self.camera_volumes[:len(cams)] if cameras is None else [0] * len(cams)
        volumes = [int(i) for i in volumes]
        if len(volumes) != len(cams) or not all(0 <= i < len(self.volumes) for i in volumes):
            raise bad("Scene.render", "volumes", volumes,
                      f"{len(cams)} volume indices in [0, {len(self.volumes)})")
        if not self.is_series:
            return render(self.volume, tf, cams, self.settings)
        out: list = [None] * len(cams)
        for v in sorted(set(volumes)):
            idx = [i for i, w in enumerate(volumes) if w == v]
            for i, img in zip(idx, render(self.volumes[v], tf, cams, self.settings, only=idx)):
                out[i] = img
        return out

    def render_view(self, index: int, transfer: TransferFunction | None = None) -> np.ndarray:
        """Render view ``index`` alone, exactly as it comes out of [`render`][dvr.render.render] (with
        jitter, the offsets of its rays are its slice of the offsets of all views)."""
        tf = self._tf("Scene.render_view", transfer)
        n = len(self.cameras)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not -n <= index < n:
            raise bad("Scene.render_view", "index", index, f"a view index in [0, {n})")
        i = int(index) % n
        return render(self.volume_of(i), tf, self.cameras, self.settings, only=[i])[0]

    def to_dict(self, base_dir=None) -> dict:
        """A scene document for this scene with every view as an explicit ``[[camera]]``.

        The volume path is written relative to ``base_dir`` when given (e.g. the directory
        the document will be saved in), else absolute. The transfer table is this scene's
        (possibly edited) transfer function."""
        src = self.doc.get("volume", {})
        vol: dict = {}

        def where(path):
            p = Path(path)
            if not p.is_absolute() and self.base_dir is not None:
                p = Path(self.base_dir) / p
            p = p.resolve()
            return os.path.relpath(p, Path(base_dir).resolve()) if base_dir is not None else str(p)

        if "path" in src:
            vol["path"] = where(src["path"])
        if "paths" in src or "glob" in src:  # a glob is written as the files it matched
            vol["paths"] = [where(f) for f in _series_files(src, Path(self.base_dir or "."))]
        for k in _VOLUME_KEYS:
            if k in src and k not in ("path", "paths", "glob", "range", "spacing", "origin"):
                vol[k] = src[k]
        vol["range"] = [float(v) for v in self.volume.value_range]
        vol["spacing"] = [float(v) for v in self.volume.spacing]
        vol["origin"] = [float(v) for v in self.volume.origin]
        doc: dict = {}
        if "description" in self.doc:
            doc["description"] = self.doc["description"]
        doc["volume"] = vol
        if self.transfer is not None:
            doc["transfer"] = self.transfer.to_dict()
        st = self.settings
        rend = {"width": int(self.width), "height": int(self.height), "step": st.step,
                "background": list(st.background)}
        if st.jitter_seed is not None:
            rend["jitter_seed"] = st.jitter_seed
        if st.early_termination is not None:
            rend["early_termination"] = st.early_termination
        if st.samples != "midpoints":
            rend["samples"] = st.samples
        doc["render"] = rend
        cams = []
        for i, c in enumerate(self.cameras):
            t = {"eye": list(c.eye), "target": list(c.target), "up": list(c.up),
                 "projection": c.projection}
            if c.projection == "pinhole":
                t["fov"] = float(c.fov)
            else:
                t["height"] = float(c.height)
            if self.is_series:
                t["volume"] = self.camera_volumes[i]
            if self.camera_images:
                t["image"] = where(self.camera_images[i])
            cams.append(t)
        doc["camera"] = cams
        return doc

    def with_transfer(self, transfer: TransferFunction | None) -> "Scene":
        return replace(self, transfer=transfer)


# ---------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------
def read_scene_doc(path) -> dict:
    """Parse a scene file's TOML (no validation): ``FileNotFoundError`` if it is missing,
    ``ValueError`` if it is not valid TOML."""
    return read_toml("load_scene", path)


def load_scene(path) -> Scene:
    """Read and validate a scene file (format: the module docstring)."""
    p = Path(path)
    doc = read_scene_doc(p)
    scene = scene_from_dict(doc, p.resolve().parent)
    scene.path = p
    return scene


def _check_keys(table, where: str, valid) -> None:
    if not isinstance(table, dict):
        raise bad(_F, where, table, "a TOML table")
    for key in table:
        if key not in valid:
            raise bad(_F, f"{where}.{key}", key, f"a key of {where} among {sorted(valid)} (unknown key)")


def _number(where, v, *, lo=None, hi=None, lo_open=False, hi_open=False, what="a number"):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise bad(_F, where, v, what)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise bad(_F, where, v, what)
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise bad(_F, where, v, what)
    return float(v)


def _integer(where, v, lo, what):
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise bad(_F, where, v, what)
    return int(v)


def _vec(where, v, n=3, what="three numbers [x, y, z]", positive=False, nonneg=False):
    ok = isinstance(v, (list, tuple)) and len(v) == n and all(
        not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in v)
    if ok and positive:
        ok = all(x > 0 for x in v)
    if ok and nonneg:
        ok = all(x >= 0 for x in v)
    if not ok:
        raise bad(_F, where, v, what)
    return tuple(float(x) for x in v)


def _volumes(t: dict, base_dir: Path) -> list:
    """The ``[volume]`` table's volume, or the volumes of a series (module docstring)."""
    vols = _volumes_unflipped(t, base_dir)
    flip = t.get("flip", [])
    if not (isinstance(flip, list) and all(a in ("x", "y", "z") for a in flip)
            and len(set(flip)) == len(flip)):
        raise bad(_F, "[volume].flip", flip, 'a list of distinct axes among "x", "y", "z"')
    if flip:
        axes = tuple({"x": 2, "y": 1, "z": 0}[a] for a in flip)  # data is [z, y, x]
        vols = [v.with_data(np.flip(v.data, axis=axes)) for v in vols]
    box = t.get("box", "cells")
    if box not in BOXES:
        raise bad(_F, "[volume].box", box, f"one of {list(BOXES)}: the voxel cells (dvr, Mitsuba) "
                                           "or the outer voxel centres (VTK, ParaView, Slicer)")
    if box != "cells":
        vols = [v.with_box(box) for v in vols]
    v0 = vols[0]
    for i, v in enumerate(vols[1:], 1):
        for what, a, b in (("shape [nz, ny, nx]", v.data.shape, v0.data.shape),
                           ("spacing", v.spacing, v0.spacing), ("origin", v.origin, v0.origin),
                           ("value range", v.value_range, v0.value_range)):
            if a != b:
                raise bad(_F, "[volume]", f"volume {i} ({v.name}) with {what} {a}",
                          f"a series whose volumes share one box: {what} {b} like volume 0 ({v0.name})")
    return vols


def _series_files(t: dict, base_dir: Path) -> list:
    """The files of ``paths`` or ``glob`` (absolute, in series order)."""
    w = "[volume]"
    if "paths" in t:
        ps = t["paths"]
        if not (isinstance(ps, list) and ps and all(isinstance(x, str) and x for x in ps)):
            raise bad(_F, f"{w}.paths", ps, "a non-empty list of volume file paths")
        files = []
        for i, x in enumerate(ps):
            p = Path(x) if Path(x).is_absolute() else base_dir / x
            if not p.is_file():
                raise bad(_F, f"{w}.paths[{i}]", x,
                          f"an existing volume file (relative paths are relative to the scene "
                          f"file's folder; this one is {p})", FileNotFoundError)
            files.append(p)
        return files
    pat = t["glob"]
    if not isinstance(pat, str) or not pat:
        raise bad(_F, f"{w}.glob", pat, 'a file pattern such as "data/series_*.nrrd"')
    full = pat if Path(pat).is_absolute() else str(base_dir / pat)
    files = [Path(f) for f in sorted(globmod.glob(full)) if Path(f).is_file()]
    if not files:
        raise bad(_F, f"{w}.glob", pat, f"a pattern that matches volume files (none match {full})",
                  FileNotFoundError)
    return files


def _volumes_unflipped(t: dict, base_dir: Path) -> list:
    w = "[volume]"
    _check_keys(t, w, _VOLUME_KEYS)
    given = [k for k in _SOURCES if k in t]
    if len(given) != 1:
        raise bad(_F, w, sorted(t), "a [volume] table with exactly one of 'path' and 'analytic' "
                                    "(or, for a series, 'paths' or 'glob')")
    src = given[0]
    vr = None
    if "range" in t:
        vr = _vec(f"{w}.range", t["range"], 2, "[lo, hi] with hi > lo")
        if not vr[1] > vr[0]:
            raise bad(_F, f"{w}.range", t["range"], "[lo, hi] with hi > lo")
    sp = _vec(f"{w}.spacing", t["spacing"], what="three positive numbers [sx, sy, sz]",
              positive=True) if "spacing" in t else None
    org = _vec(f"{w}.origin", t["origin"]) if "origin" in t else None
    if src != "analytic":
        for k in _ANALYTIC_ONLY:
            if k in t:
                raise bad(_F, f"{w}.{k}", t[k], f"no such key with '{src}' (only for 'analytic' volumes)")
    if src == "path":
        if not isinstance(t["path"], str) or not t["path"]:
            raise bad(_F, f"{w}.path", t["path"], "a file path string")
        p = Path(t["path"])
        if not p.is_absolute():
            p = base_dir / p
        if not p.is_file():
            raise bad(_F, f"{w}.path", t["path"],
                      f"an existing volume file (relative paths are relative to the scene "
                      f"file's folder; this one is {p})", FileNotFoundError)
        return [load_volume(p, value_range=vr, spacing=sp, origin=org)]
    if src in ("paths", "glob"):
        if vr is None:
            raise bad(_F, f"{w}.range", None, f"[lo, hi]: a series ('{src}') needs one value "
                                               "range shared by its volumes")
        return [load_volume(p, value_range=vr, spacing=sp, origin=org)
                for p in _series_files(t, base_dir)]
    kind = t["analytic"]
    if kind not in _ANALYTIC_KEYS:
        raise bad(_F, f"{w}.analytic", kind, f"one of {sorted(_ANALYTIC_KEYS)}")
    for k in _ANALYTIC_ONLY:
        if k in t and k not in _ANALYTIC_KEYS[kind]:
            raise bad(_F, f"{w}.{k}", t[k], f"a key of analytic = {kind!r} among "
                                            f"{sorted(_ANALYTIC_KEYS[kind])}")
    shape = t.get("shape", [32, 32, 32])
    if not (isinstance(shape, list) and len(shape) == 3 and all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in shape)):
        raise bad(_F, f"{w}.shape", shape, "three integers >= 1 [nx, ny, nz]")
    series = kind in ANALYTIC_SERIES
    kw = {}
    if "blobs" in t:
        b = t["blobs"]
        n, row = (9, "[cx, cy, cz, vx, vy, vz, sigma > 0, growth > -1, amplitude]") if series \
            else (5, "[cx, cy, cz, sigma > 0, amplitude]")
        if not (isinstance(b, list) and b and all(isinstance(r, list) for r in b)):
            raise bad(_F, f"{w}.blobs", b, f"a non-empty list of rows {row}")
        rows = [_vec(f"{w}.blobs[{i}]", r, n, f"a row {row}") for i, r in enumerate(b)]
        for i, r in enumerate(rows):
            if r[n - 3 if series else 3] <= 0 or (series and r[7] <= -1):
                raise bad(_F, f"{w}.blobs[{i}]", b[i], f"a row {row}")
        kw["blobs"] = rows
    if "radius" in t:
        kw["radius"] = _number(f"{w}.radius", t["radius"], lo=0, lo_open=True, what="a radius > 0")
    if "softness" in t:
        kw["softness"] = _number(f"{w}.softness", t["softness"], lo=0, lo_open=True,
                                 what="an edge width > 0")
    sp = sp if sp is not None else (1.0, 1.0, 1.0)
    org = org if org is not None else (0.0, 0.0, 0.0)
    if not series:
        return [Volume(analytic_field(kind, shape, **kw), sp, org, vr, name=kind)]
    steps = _integer(f"{w}.steps", t.get("steps", 4), 1, "an integer number of time steps >= 1")
    fields = analytic_series(kind, shape, steps=steps, **kw)
    if vr is None:  # one range for the whole series
        lo, hi = min(float(f.min()) for f in fields), max(float(f.max()) for f in fields)
        vr = (lo, hi if hi > lo else lo + 1.0)
    return [Volume(f, sp, org, vr, name=f"{kind}[{j}]") for j, f in enumerate(fields)]


def _projection(t: dict, where: str, volume: Volume) -> dict:
    proj = t.get("projection", "pinhole")
    if proj not in ("pinhole", "orthographic"):
        raise bad(_F, f"{where}.projection", proj, "'pinhole' or 'orthographic'")
    if proj == "pinhole":
        if "height" in t:
            raise bad(_F, f"{where}.height", t["height"],
                      "no 'height' for a pinhole view (use 'fov', or projection = 'orthographic')")
        fov = _number(f"{where}.fov", t.get("fov", 30.0), lo=0, hi=180, lo_open=True, hi_open=True,
                      what="a vertical field of view in degrees, 0 < fov < 180")
        return {"projection": proj, "fov": fov}
    if "fov" in t:
        raise bad(_F, f"{where}.fov", t["fov"],
                  "no 'fov' for an orthographic view (use 'height', the view extent)")
    h = _number(f"{where}.height", t.get("height", volume.diagonal), lo=0, lo_open=True,
                what="a view height > 0 in world units")
    return {"projection": proj, "height": h}


def _camera(t: dict, where: str, volume: Volume, W: int, H: int) -> Camera:
    _check_keys(t, where, _CAMERA_KEYS)
    if "eye" not in t:
        raise bad(_F, where, sorted(t), "a camera table with an 'eye' key")
    eye = _vec(f"{where}.eye", t["eye"])
    tgt = _vec(f"{where}.target", t["target"]) if "target" in t else tuple(volume.center)
    up = _vec(f"{where}.up", t.get("up", [0.0, 0.0, 1.0]))
    try:
        return Camera(eye, tgt, up, width=W, height_px=H, **_projection(t, where, volume))
    except ValueError as e:
        raise ValueError(f"{_F}(): {where}: {e}") from None


def _camera_volume(t: dict, where: str, n_volumes: int) -> int:
    return _index(f"{where}.volume", t.get("volume", 0), n_volumes)


def _index(where: str, v, n: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < n:
        raise bad(_F, where, v, f"a volume index in [0, {n}) (the scene has {n} volume"
                                f"{'s' if n != 1 else ''})")
    return int(v)


def _views_volumes(t: dict, n_volumes: int) -> list:
    """The volume indices ``[views]`` generates its views for (``volumes``)."""
    v = t.get("volumes", "all")
    if v == "all":
        return list(range(n_volumes))
    if not (isinstance(v, list) and v and len(set(map(repr, v))) == len(v)):
        raise bad(_F, "[views].volumes", v, f"'all' or a list of distinct volume indices in [0, {n_volumes})")
    return [_index(f"[views].volumes[{i}]", x, n_volumes) for i, x in enumerate(v)]


def _views(t: dict, volume: Volume, W: int, H: int) -> list:
    w = "[views]"
    _check_keys(t, w, _VIEWS_KEYS)
    kind = t.get("kind", "orbit")
    if kind not in ("orbit", "fibonacci"):
        raise bad(_F, f"{w}.kind", kind, "'orbit' or 'fibonacci'")
    if kind == "fibonacci":
        for k in ("elevation", "azimuth"):
            if k in t:
                raise bad(_F, f"{w}.{k}", t[k], "no such key for kind = 'fibonacci' (orbit only)")
    n = _integer(f"{w}.count", t.get("count", 8), 1, "an integer number of views >= 1")
    if "distance" in t and "distance_world" in t:
        raise bad(_F, f"{w}.distance_world", t["distance_world"],
                  "only one of 'distance' (box diagonals) and 'distance_world' (world units)")
    if "distance_world" in t:
        d = _number(f"{w}.distance_world", t["distance_world"], lo=0, lo_open=True, hi=WORLD_LIMIT,
                    what=f"a distance > 0 in world units, at most {WORLD_LIMIT:g}")
    else:
        d = _number(f"{w}.distance", t.get("distance", 2.0), lo=0, lo_open=True,
                    hi=WORLD_LIMIT / volume.diagonal,
                    what=f"a distance > 0 in box diagonals, at most {WORLD_LIMIT:g} world units") * volume.diagonal
    tgt = _vec(f"{w}.target", t["target"]) if "target" in t else tuple(volume.center)
    check_view_count(_F, f"{w}.count", n, W, H)  # before a million cameras are made
    kw = dict(width=W, height_px=H, **_projection(t, w, volume))
    if kind == "orbit":
        el = _number(f"{w}.elevation", t.get("elevation", 20.0), lo=-90, hi=90, lo_open=True,
                     hi_open=True, what="an elevation in degrees, -90 < elevation < 90")
        az = _number(f"{w}.azimuth", t.get("azimuth", 0.0), what="an azimuth in degrees")
        return orbit(n, tgt, d, elevation=el, azimuth=az, **kw)
    return fibonacci_sphere(n, tgt, d, **kw)


def scene_from_dict(doc: dict, base_dir=".") -> Scene:
    """Validate a scene document (the parsed TOML) and build the [`Scene`][dvr.io.scene.Scene].

    ``base_dir``: the directory relative volume paths are resolved against."""
    base = Path(base_dir)
    _check_keys(doc, "scene", _TOP_KEYS)
    if "description" in doc and not isinstance(doc["description"], str):
        raise bad(_F, "scene.description", doc["description"], "a string")
    if "volume" not in doc:
        raise bad(_F, "scene", sorted(doc), "a scene with a [volume] table")
    volumes = _volumes(doc["volume"], base)
    volume = volumes[0]

    tf = None
    if "transfer" in doc:
        if not isinstance(doc["transfer"], dict):
            raise bad(_F, "[transfer]", doc["transfer"], "a TOML table")
        tf = TransferFunction.from_dict(doc["transfer"])

    r = doc.get("render", {})
    _check_keys(r, "[render]", _RENDER_KEYS)
    W = _integer("[render].width", r.get("width", 256), 1, "an image width in pixels >= 1")
    H = _integer("[render].height", r.get("height", 256), 1, "an image height in pixels >= 1")
    step = _number("[render].step", r.get("step", 0.5), lo=0, lo_open=True,
                   what="a step > 0 (fraction of the smallest voxel spacing)")
    bg = _vec("[render].background", r.get("background", [0.0, 0.0, 0.0]),
              what="three RGB values >= 0", nonneg=True)
    seed = None
    if "jitter_seed" in r:
        seed = _integer("[render].jitter_seed", r["jitter_seed"], 0, "an integer seed >= 0")
    ert = None
    if "early_termination" in r:
        ert = _number("[render].early_termination", r["early_termination"], lo=0, hi=1,
                      hi_open=True, what="a transmittance threshold in [0, 1)")
    samples = r.get("samples", "midpoints")
    if samples not in SAMPLES:
        raise bad(_F, "[render].samples", samples, f"one of {list(SAMPLES)}: dvr's step midpoints, "
                                                   "or the sample positions of VTK's GPU ray caster")
    if samples != "midpoints" and seed is not None:
        raise bad(_F, "[render].jitter_seed", seed, "absent with samples = 'vtk' (VTK's samples "
                                                    "sit at fixed positions)")

    cams, cam_vol = [], []
    ctabs = doc.get("camera", [])
    if isinstance(ctabs, dict):
        ctabs = [ctabs]
    if not isinstance(ctabs, list):
        raise bad(_F, "[[camera]]", ctabs, "an array of camera tables")
    for i, t in enumerate(ctabs):
        cams.append(_camera(t, f"[[camera]][{i}]", volume, W, H))
        cam_vol.append(_camera_volume(t, f"[[camera]][{i}]", len(volumes)))
    images = _camera_images(ctabs, base, "views" in doc)
    if "views" in doc:
        generated = _views(doc["views"], volume, W, H)
        for v in _views_volumes(doc["views"], len(volumes)):
            cams += generated
            cam_vol += [v] * len(generated)
    if not cams:
        raise bad(_F, "scene", sorted(doc), "at least one view: a [[camera]] table or a [views] table")
    settings = RenderSettings(step=step, background=bg, jitter_seed=seed, early_termination=ert,
                              samples=samples)
    return Scene(volume, tf, cams, W, H, settings, None, doc, base, volumes, cam_vol, images)


def _camera_images(ctabs: list, base: Path, has_views: bool) -> list | None:
    """The ``image`` of every ``[[camera]]`` (absolute paths), or None when none has one;
    all cameras or none, and no ``[views]`` beside them (their views would have none)."""
    named = [i for i, t in enumerate(ctabs) if isinstance(t, dict) and "image" in t]
    if not named:
        return None
    if len(named) != len(ctabs):
        lack = [i for i in range(len(ctabs)) if i not in named]
        raise bad(_F, f"[[camera]][{lack[0]}].image", None,
                  f"an image for every [[camera]] or for none ({len(named)} of {len(ctabs)} "
                  f"name one; missing at {lack[:5]})")
    if has_views:
        raise bad(_F, "[views]", "a [views] table", "no [views] in a scene whose cameras name their "
                                                    "target images (the generated views have none)")
    out = []
    for i, t in enumerate(ctabs):
        v = t["image"]
        if not isinstance(v, str) or not v:
            raise bad(_F, f"[[camera]][{i}].image", v, "an image file path (relative to the scene file)")
        q = Path(v)
        out.append((q if q.is_absolute() else base / q).resolve())
    return out


# ---------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------
def save_scene(scene, path) -> None:
    """Write a scene document (a dict, or a [`Scene`][dvr.io.scene.Scene] via ``to_dict`` with paths
    relative to the target directory) to ``path`` as TOML, atomically.

    A dict is checked for unknown keys (tables and their keys) before writing."""
    import tomli_w

    from .files import atomic_write_bytes

    p = Path(path)
    if isinstance(scene, Scene):
        doc = scene.to_dict(base_dir=p.resolve().parent)
    elif isinstance(scene, dict):
        doc = scene
        _check_keys(doc, "scene", _TOP_KEYS)
        if "volume" in doc:
            _check_keys(doc["volume"], "[volume]", _VOLUME_KEYS)
        if "render" in doc:
            _check_keys(doc["render"], "[render]", _RENDER_KEYS)
        if "views" in doc:
            _check_keys(doc["views"], "[views]", _VIEWS_KEYS)
        for i, t in enumerate(doc.get("camera", [])):
            _check_keys(t, f"[[camera]][{i}]", _CAMERA_KEYS)
    else:
        raise bad("save_scene", "scene", scene, "a Scene or a scene document (dict)", TypeError)
    atomic_write_bytes(p, tomli_w.dumps(doc).encode("utf-8"))
