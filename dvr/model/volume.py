"""The scalar grid: spacing, origin, value range and trilinear sampling.

Conventions (``docs/theory.md`` section 2): ``data`` is indexed ``[z, y, x]`` with shape
``(nz, ny, nx)``; ``spacing`` and ``origin`` are in x, y, z order and world units; the
voxel cells span ``[origin, origin + (nx, ny, nz)·spacing]`` and the voxel centres sit at
``origin + (i + ½)·spacing`` — whatever the box convention. The rendered box is

- ``box = "cells"`` (dvr's and Mitsuba's default): the cells,
  ``[origin, origin + n·spacing]``; the field is clamped (held constant) over the outer
  half voxel;
- ``box = "points"`` (VTK, ParaView, 3D Slicer): the outer voxel centres,
  ``[origin + ½·spacing, origin + (n − ½)·spacing]``; nothing is extrapolated. VTK's
  image-data ``Origin`` is the first voxel centre, ``origin + ½·spacing`` here.

Raw values map per voxel to ``s = clamp((v − lo)/(hi − lo), 0, 1)`` before trilinear
interpolation.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import bad, finite_array, positive_vec3

#: the box conventions (module docstring)
BOXES = ("cells", "points")
#: the largest world coordinate a box or camera may have (beyond it the ray geometry's
#: float64 products overflow; 1e15 also keeps float32 steps along a ray meaningful)
WORLD_LIMIT = 1e15


@dataclass(frozen=True)
class Volume:
    """A scalar volume.

    Attributes:
        data: float32 array ``(nz, ny, nx)``, raw values (finite).
        spacing: voxel size ``(sx, sy, sz)`` in world units, > 0.
        origin: world position of the box's low corner ``(ox, oy, oz)``.
        value_range: ``(lo, hi)`` mapped to s = 0 and s = 1; default the data's min..max
            (a constant volume without a range maps every voxel to s = 0, with a warning).
        name: a label (the file's stem), not compared.
        box: the rendered box, ``"cells"`` or ``"points"`` (module docstring).

    Files: [`dvr.io.load_volume`][dvr.io.volumes.load_volume] reads NRRD, ``.npy``, Mitsuba ``.vol`` and VTK
    ``.vti``/``.vtk`` image data.
    """

    data: np.ndarray
    spacing: tuple = (1.0, 1.0, 1.0)
    origin: tuple = (0.0, 0.0, 0.0)
    value_range: tuple | None = None
    name: str = field(default="volume", compare=False)
    box: str = "cells"
    #: device copies of the s grid made by the marcher (``dvr.march.device_grid``)
    cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        f = "Volume"
        d = finite_array(f, "data", self.data, ndim=3, dtype=np.float32)
        if min(d.shape) < 1:
            raise bad(f, "data", d, "every axis of length >= 1")
        sp = positive_vec3(f, "spacing", self.spacing)
        org = finite_array(f, "origin", self.origin, ndim=1)
        if org.shape != (3,):
            raise bad(f, "origin", self.origin, "three numbers (x, y, z)")
        if np.any(np.abs(org) > WORLD_LIMIT):
            raise bad(f, "origin", self.origin, f"coordinates within ±{WORLD_LIMIT:g} world units "
                                                "(the geometry's float64 arithmetic overflows beyond)")
        if np.any(np.abs(org + sp * np.asarray(d.shape[::-1])) > WORLD_LIMIT):
            raise bad(f, "spacing", self.spacing, f"a voxel size whose box (origin + (nx, ny, nz)·"
                                                  f"spacing) stays within ±{WORLD_LIMIT:g} world units")
        if self.value_range is None:
            lo, hi = float(d.min()), float(d.max())
            if hi <= lo:
                warnings.warn(f"Volume({self.name!r}): the data is constant ({lo:g} everywhere) "
                              "and no value_range was given, so every voxel maps to s = 0; "
                              "pass value_range=(lo, hi) to place it elsewhere", stacklevel=3)
                hi = lo + 1.0
        else:
            vr = finite_array(f, "value_range", self.value_range, ndim=1)
            if vr.shape != (2,) or not vr[1] > vr[0]:
                raise bad(f, "value_range", self.value_range, "(lo, hi) with hi > lo")
            lo, hi = float(vr[0]), float(vr[1])
        if self.box not in BOXES:
            raise bad(f, "box", self.box, f"one of {list(BOXES)} (the voxel cells, or the outer "
                                          "voxel centres as VTK/ParaView/Slicer)")
        if self.box == "points" and min(d.shape) < 2:
            raise bad(f, "box", self.box, f"'cells' for a volume with an axis of one voxel "
                                          f"(shape [nz, ny, nx] = {list(d.shape)}): the 'points' "
                                          "box spans the outer voxel centres, which needs >= 2 per axis")
        object.__setattr__(self, "data", np.ascontiguousarray(d))
        object.__setattr__(self, "spacing", tuple(float(v) for v in sp))
        object.__setattr__(self, "origin", tuple(float(v) for v in org))
        object.__setattr__(self, "value_range", (lo, hi))

    # -- geometry ---------------------------------------------------------------------
    @property
    def shape_xyz(self) -> tuple:
        nz, ny, nx = self.data.shape
        return (nx, ny, nz)

    @property
    def cells_min(self) -> np.ndarray:
        """Low corner of the voxel cells, ``origin`` (float64 x, y, z)."""
        return np.asarray(self.origin, dtype=np.float64)

    @property
    def cells_max(self) -> np.ndarray:
        """High corner of the voxel cells, ``origin + n·spacing``."""
        return self.cells_min + np.asarray(self.shape_xyz) * np.asarray(self.spacing)

    @property
    def box_min(self) -> np.ndarray:
        """Low corner of the rendered box: the cells' (``box = "cells"``) or the first voxel
        centre (``"points"``), world units."""
        inset = 0.5 if self.box == "points" else 0.0
        return self.cells_min + inset * np.asarray(self.spacing)

    @property
    def box_max(self) -> np.ndarray:
        """High corner of the rendered box (see [`box_min`][dvr.model.volume.Volume.box_min])."""
        inset = 0.5 if self.box == "points" else 0.0
        return self.cells_max - inset * np.asarray(self.spacing)

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.box_min + self.box_max)

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.box_max - self.box_min))

    def step_length(self, step: float) -> float:
        """World step length ``Δ = step · min(spacing)``."""
        if not (np.isfinite(step) and step > 0):
            raise bad("Volume.step_length", "step", step, "a finite fraction > 0 of the smallest voxel spacing")
        return float(step) * min(self.spacing)

    # -- values -----------------------------------------------------------------------
    def normalized(self) -> np.ndarray:
        """The s grid ``clamp((v − lo)/(hi − lo), 0, 1)``, float32 ``(nz, ny, nx)``."""
        lo, hi = self.value_range
        return np.clip((self.data.astype(np.float64) - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)

    def with_data(self, data) -> "Volume":
        """Same geometry and value range, other raw values."""
        return Volume(data, self.spacing, self.origin, self.value_range, self.name, box=self.box)

    def with_box(self, box: str) -> "Volume":
        """The same voxels rendered in the box convention ``box``."""
        return Volume(self.data, self.spacing, self.origin, self.value_range, self.name, box=box)

    def histogram(self, bins: int = 64, weights=None) -> tuple[np.ndarray, np.ndarray]:
        """Histogram of s over [0, 1]: ``(counts, edges)``."""
        return np.histogram(self.normalized().ravel(), bins=bins, range=(0.0, 1.0), weights=weights)


def sample_trilinear_np(grid: np.ndarray, volume: Volume, points: np.ndarray) -> np.ndarray:
    """NumPy trilinear sampling of ``grid`` (``(nz, ny, nx)``) at world ``points`` (..., 3).

    A slow, plain implementation of ``docs/theory.md`` section 2, for tests and tools.
    """
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(volume.shape_xyz)
    u = (p - volume.cells_min) / np.asarray(volume.spacing) - 0.5
    u = np.clip(u, 0.0, n - 1)
    i0 = np.minimum(np.floor(u), np.maximum(n - 2, 0)).astype(np.int64)
    i1 = np.minimum(i0 + 1, n - 1)
    f = u - i0
    out = 0.0
    for cz in (0, 1):
        for cy in (0, 1):
            for cx in (0, 1):
                ix = i1[..., 0] if cx else i0[..., 0]
                iy = i1[..., 1] if cy else i0[..., 1]
                iz = i1[..., 2] if cz else i0[..., 2]
                w = ((f[..., 0] if cx else 1 - f[..., 0]) * (f[..., 1] if cy else 1 - f[..., 1])
                     * (f[..., 2] if cz else 1 - f[..., 2]))
                out = out + w * grid[iz, iy, ix]
    return out
