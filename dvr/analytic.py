"""Analytic volumes and transfer functions for tests, docs and tutorials.

Fields are evaluated at the voxel centres in normalized coordinates
``u = 2·(i + ½)/n − 1 ∈ (−1, 1)`` per axis (independent of the spacing):

- ``gaussian_blobs``: ``v(u) = Σ_j a_j · exp(−|u − c_j|² / (2 σ_j²))`` over rows
  ``[cx, cy, cz, σ, a]`` (default `DEFAULT_BLOBS`, a head-like phantom: a large
  soft blob with three small dense ones);
- ``sphere``: ``v(u) = ½ · (1 − tanh((|u| − radius) / softness))``, a ball with a smooth
  edge (v ≈ 1 inside, ≈ 0 outside).

A time series (one volume per step, fitted with one TF: ``fit.problem``):

- ``blob_series``: ``steps`` volumes of moving, growing Gaussian blobs. At time
  ``t = j/(steps − 1)`` (t = 0 for a single step) row ``[cx, cy, cz, vx, vy, vz, σ, g, a]``
  is the blob ``a · exp(−|u − c − t·v|² / (2 (σ·(1 + g·t))²))`` (default
  `DEFAULT_SERIES`: a fixed soft blob and three dense ones that drift and swell):
  [`blob_series`][dvr.analytic.blob_series].

[`blob_volume`][dvr.analytic.blob_volume] is a single Gaussian blob with s = v; [`blob_transfer`][dvr.analytic.blob_transfer] and
[`sharp_transfer`][dvr.analytic.sharp_transfer] are a smooth and a sharp TF for it; [`ortho_view`][dvr.analytic.ortho_view] frames a
volume orthographically.
"""

from __future__ import annotations

import numpy as np

from .errors import bad
from .model import Camera, TransferFunction, Volume, check_knots

__all__ = ["DEFAULT_BLOBS", "ANALYTIC_FIELDS", "analytic_field", "blob_volume",
           "blob_transfer", "sharp_transfer", "ortho_view", "DEFAULT_SERIES", "ANALYTIC_SERIES",
           "blob_series", "analytic_series"]

#: Default ``gaussian_blobs``: rows ``[cx, cy, cz, sigma, amplitude]`` in normalized
#: coordinates: a large soft blob ("skin and tissue") and three small dense ones ("bone").
DEFAULT_BLOBS = (
    (0.0, 0.0, 0.0, 0.42, 0.40),
    (0.30, 0.25, 0.20, 0.12, 0.65),
    (-0.30, 0.15, -0.25, 0.15, 0.55),
    (0.05, -0.35, 0.05, 0.10, 0.60),
)

#: the analytic fields and the keyword parameters each takes
ANALYTIC_FIELDS = {"gaussian_blobs": ("blobs",), "sphere": ("radius", "softness")}

#: Default ``blob_series``: rows ``[cx, cy, cz, vx, vy, vz, sigma, growth, amplitude]``
#: (normalized coordinates; the centre moves by v over the series, σ grows by the factor
#: 1 + growth): a fixed soft blob and three dense ones that drift and swell. The sum stays
#: below 0.85, so ``range = [0, 1]`` holds every step.
DEFAULT_SERIES = (
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.42, 0.0, 0.40),
    (0.35, 0.30, 0.20, -0.15, -0.45, 0.0, 0.10, 0.6, 0.50),
    (-0.40, 0.10, -0.25, 0.15, 0.30, 0.25, 0.12, 0.4, 0.45),
    (0.10, -0.45, 0.10, 0.25, 0.15, -0.20, 0.08, 1.0, 0.50),
)

#: the analytic series and the keyword parameters each takes (besides ``shape``)
ANALYTIC_SERIES = {"blob_series": ("steps", "blobs")}


def _coords(shape_xyz, where: str = "analytic_field", steps: int = 1):
    """Coordinates in [-1, 1] of the voxel centres, float64 ``(nz, ny, nx)`` each; the
    shape (and the ``steps`` float32 fields a series adds) checked against the memory
    available before anything is allocated."""
    from .model.memory import check_memory

    nx, ny, nz = (int(n) for n in shape_xyz)
    nvox = nx * ny * nz
    check_memory(nvox * (8 * 6 + 4 * int(steps)), where, "steps" if steps > 1 else "shape",
                 f"{int(steps):,} steps of {nx} x {ny} x {nz} voxels" if steps > 1
                 else f"{nx} x {ny} x {nz} voxels",
                 "use fewer time steps ([volume] steps) or a smaller shape ([volume] shape)"
                 if steps > 1 else "use a smaller shape ([volume] shape)")
    ux = 2 * (np.arange(nx) + 0.5) / nx - 1
    uy = 2 * (np.arange(ny) + 0.5) / ny - 1
    uz = 2 * (np.arange(nz) + 0.5) / nz - 1
    Z, Y, X = np.meshgrid(uz, uy, ux, indexing="ij")
    return X, Y, Z


def analytic_field(kind: str, shape_xyz, *, blobs=None, radius: float = 0.6,
                   softness: float = 0.08) -> np.ndarray:
    """The analytic fields of the module docstring as float32 ``(nz, ny, nx)``."""
    if kind not in ANALYTIC_FIELDS:
        raise bad("analytic_field", "kind", kind, f"one of {sorted(ANALYTIC_FIELDS)}")
    X, Y, Z = _coords(shape_xyz)
    if kind == "gaussian_blobs":
        v = np.zeros(Z.shape)
        for cx, cy, cz, sigma, amp in (DEFAULT_BLOBS if blobs is None else blobs):
            r2 = (X - cx) ** 2 + (Y - cy) ** 2 + (Z - cz) ** 2
            v += amp * np.exp(-r2 / (2 * sigma * sigma))
    else:
        r = np.sqrt(X * X + Y * Y + Z * Z)
        v = 0.5 * (1 - np.tanh((r - radius) / softness))
    return v.astype(np.float32)


def blob_volume(n: int = 24, size: float = 24.0, sigma: float = 0.3,
                center=(0.15, 0.0, -0.1)) -> Volume:
    """A Gaussian blob ``v(u) = exp(−|u − c|²/(2σ²))`` on an n³ grid over a cube of edge
    ``size`` (world units); the value range is (0, 1) so s = v. (σ = 0.3 leaves
    s ≈ 0.02 at the face centres.)"""
    X, Y, Z = _coords((n, n, n))
    c = np.asarray(center, dtype=np.float64)
    d2 = (X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2
    return Volume(np.exp(-d2 / (2 * sigma ** 2)).astype(np.float32), spacing=(size / n,) * 3,
                  value_range=(0.0, 1.0), name=f"blob{n}")


def _blob_colour(s):
    return np.stack([0.3 + 0.7 * s, np.full_like(s, 0.6), 1 - s], axis=1)


def blob_transfer(knots: int = 17, kappa: float = 0.25) -> TransferFunction:
    """A smooth TF: κ = kappa·s, colour (0.3 + 0.7s, 0.6, 1 − s), q = colour·κ (zero at
    s = 0, so the empty box emits nothing)."""
    s = np.linspace(0.0, 1.0, check_knots("blob_transfer", "knots", knots))
    k = kappa * s
    return TransferFunction(_blob_colour(s) * k[:, None], k)


def sharp_transfer(knots: int = 64) -> TransferFunction:
    """A sharp TF: two one-knot-wide peaks of κ (1 at s = 32/63, 0.5 at s = 50/63 for
    64 knots), colour as [`blob_transfer`][dvr.analytic.blob_transfer], q = colour·κ."""
    s = np.linspace(0.0, 1.0, check_knots("sharp_transfer", "knots", knots))
    k = np.zeros(knots)
    k[round(32 / 63 * (knots - 1))] = 1.0
    k[round(50 / 63 * (knots - 1))] = 0.5
    return TransferFunction(_blob_colour(s) * k[:, None], k)


def ortho_view(volume: Volume, azimuth: float = -70.0, elevation: float = 10.0,
               size: int = 32, margin: float = 1.05) -> Camera:
    """An orthographic camera on the volume's centre from (azimuth, elevation) degrees,
    framing the box's bounding sphere (``margin`` × its diameter)."""
    a, e = np.radians(azimuth), np.radians(elevation)
    c = volume.center
    eye = c + 2 * volume.diagonal * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a),
                                              np.sin(e)])
    return Camera(tuple(eye), tuple(c), (0.0, 0.0, 1.0), width=size, height_px=size,
                  projection="orthographic", height=margin * volume.diagonal)


def blob_series(steps: int = 4, shape_xyz=(32, 32, 32), blobs=None) -> list[np.ndarray]:
    """``steps`` float32 fields ``(nz, ny, nx)`` of moving, growing Gaussian blobs (module
    docstring; ``blobs``: rows ``[cx, cy, cz, vx, vy, vz, σ, growth, amplitude]``, default
    `DEFAULT_SERIES`), step j at time ``t = j/(steps − 1)``."""
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise bad("blob_series", "steps", steps, "an integer number of time steps >= 1")
    rows = np.asarray(DEFAULT_SERIES if blobs is None else blobs, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 9 or not np.all(np.isfinite(rows)) \
            or np.any(rows[:, 6] <= 0) or np.any(1 + rows[:, 7] <= 0):
        raise bad("blob_series", "blobs", blobs,
                  "rows [cx, cy, cz, vx, vy, vz, sigma > 0, growth > -1, amplitude]")
    X, Y, Z = _coords(shape_xyz, "blob_series", int(steps))
    out = []
    for j in range(int(steps)):
        t = j / (steps - 1) if steps > 1 else 0.0
        v = np.zeros(Z.shape)
        for cx, cy, cz, vx, vy, vz, sigma, growth, amp in rows:
            sg = sigma * (1 + growth * t)
            r2 = (X - cx - t * vx) ** 2 + (Y - cy - t * vy) ** 2 + (Z - cz - t * vz) ** 2
            v += amp * np.exp(-r2 / (2 * sg * sg))
        out.append(v.astype(np.float32))
    return out


def analytic_series(kind: str, shape_xyz, *, steps: int = 4, blobs=None) -> list[np.ndarray]:
    """The analytic series of the module docstring (`ANALYTIC_SERIES`) as a list of
    float32 ``(nz, ny, nx)`` fields, one per time step."""
    if kind not in ANALYTIC_SERIES:
        raise bad("analytic_series", "kind", kind, f"one of {sorted(ANALYTIC_SERIES)}")
    return blob_series(steps, shape_xyz, blobs)
