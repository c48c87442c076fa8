"""Texture slicing, the object-order renderers of the lecture (NumPy).

Both render the emission–absorption model of ``docs/theory.md`` with a stack of parallel
planes instead of rays. Each plane is a *slab* of thickness h; a pixel's ray of unit
direction d crosses it over the path length ``ℓ = h/|d·n|`` (n the plane normal), samples
s once at the crossing point and treats the slab as a constant segment:

    α_k = 1 − e^{−κ(s_k)·ℓ},   C_k = q(s_k)·(1 − e^{−κ(s_k)·ℓ})/κ(s_k)   (opacity-weighted)

which is the ray caster's step rule with the step ℓ: "opacity correction" by the path
length through the slab, so the image does not depend on the slice spacing except through
the sampling. Slabs are composited **back to front** with the over operator
(``docs/theory.md`` §7): ``C ← C_k + (1 − α_k)·C``, ``T ← (1 − α_k)·T``, and the pixel is
``RGB = C + T·background``, ``A = 1 − T``. A crossing outside the box contributes nothing.

- [`render_slices_2d`][dvr.modes.slicing.render_slices_2d] — **2D texture slicing**: planes perpendicular to the volume
  axis most parallel to the view direction (the box face most orthogonal to the view, the
  lecture's "base plane"), one stack for the whole image. With ``step = 1`` the planes are
  the voxel planes and the in-slice lookup is bilinear (a trilinear lookup whose weight
  along the stack axis is 0/1); a smaller step inserts intermediate planes whose values
  are the linear blend of the two neighbouring slices (Rezk-Salama et al. 2000's
  multi-texture interpolation, which equals trilinear). The sample spacing along a ray is
  ``ℓ = h/|d_a|``: it grows to √2·h at 45° and then the stack switches axis, so the
  sample positions jump ("artifacts when the stack is viewed close to 45°").
- [`render_slices_3d`][dvr.modes.slicing.render_slices_3d] — **3D texture slicing**: view-aligned planes perpendicular to
  the camera's forward vector f, spacing h, trilinear lookups. For an orthographic camera
  ℓ = h for every pixel: the ray caster with its sample points on planes.

Cost: every plane is evaluated for every pixel whose crossing lies in the box
(``O(planes × pixels)`` trilinear lookups).
"""

from __future__ import annotations

import numpy as np

from ..errors import bad
from ..model import Camera, TransferFunction, Volume, sample_trilinear_np

_AXES = {"x": 0, "y": 1, "z": 2, 0: 0, 1: 1, 2: 2}


def slab_weights(kappa: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """``w(κ, ℓ) = (1 − e^{−κℓ})/κ`` (→ ℓ as κ → 0), float64."""
    x = kappa * ell
    small = x < 1e-6
    return np.where(small, ell * (1 - 0.5 * x), -np.expm1(-x) / np.where(small, 1.0, kappa))


def _check(func, volume, tf, camera, background):
    if not isinstance(volume, Volume):
        raise bad(func, "volume", volume, "a dvr.Volume")
    if not isinstance(tf, TransferFunction):
        raise bad(func, "tf", tf, "a dvr.TransferFunction")
    if not isinstance(camera, Camera):
        raise bad(func, "camera", camera, "a dvr.Camera")
    bg = np.asarray(background, dtype=np.float64).ravel()
    if bg.shape != (3,) or not np.all(np.isfinite(bg)) or np.any(bg < 0):
        raise bad(func, "background", background, "three finite RGB values >= 0")
    return bg


class _Compositor:
    """Back-to-front over operator on opacity-weighted colours."""

    def __init__(self, n):
        self.C = np.zeros((n, 3))
        self.T = np.ones(n)

    def add(self, pix, q, kappa, ell):
        a = -np.expm1(-kappa * ell)
        self.C[pix] = q * slab_weights(kappa, ell)[:, None] + (1.0 - a)[:, None] * self.C[pix]
        self.T[pix] *= 1.0 - a

    def image(self, camera, bg):
        rgb = self.C + self.T[:, None] * bg[None, :]
        img = np.concatenate([rgb, (1.0 - self.T)[:, None]], axis=1)
        return img.reshape(camera.height_px, camera.width, 4).astype(np.float32)


def stack_axis(camera: Camera) -> int:
    """The axis (0 = x, 1 = y, 2 = z) most parallel to the view direction."""
    return int(np.argmax(np.abs(camera.frame[0])))


def render_slices_2d(volume: Volume, tf: TransferFunction, camera: Camera, *, step: float = 1.0,
                     background=(0.0, 0.0, 0.0), axis=None) -> np.ndarray:
    """2D (object-aligned) texture slicing → float32 ``(H, W, 4)``.

    ``step``: slice spacing as a fraction of the voxel spacing along the stack axis
    (1: one slice per voxel plane); ``axis``: force the stack axis (``"x"``/``"y"``/``"z"``
    or 0/1/2; default: [`stack_axis`][dvr.modes.slicing.stack_axis])."""
    f = "render_slices_2d"
    bg = _check(f, volume, tf, camera, background)
    if not (np.isfinite(step) and 0 < step <= 4):
        raise bad(f, "step", step, "a slice spacing in voxels, 0 < step <= 4")
    if axis is None:
        a = stack_axis(camera)
    elif axis in _AXES:
        a = _AXES[axis]
    else:
        raise bad(f, "axis", axis, "None, 'x', 'y', 'z', 0, 1 or 2")
    grid = volume.normalized().astype(np.float64)
    o, d = camera.rays()
    n_a = volume.shape_xyz[a]
    N = int(np.ceil(n_a / step - 1e-9))
    lo, hi = volume.box_min, volume.box_max
    h = (hi[a] - lo[a]) / N
    comp = _Compositor(o.shape[0])
    da = d[:, a]
    ok = np.abs(da) > 1e-12
    ell_all = h / np.where(ok, np.abs(da), 1.0)
    order = range(N - 1, -1, -1) if camera.frame[0][a] > 0 else range(N)
    others = [b for b in range(3) if b != a]
    for j in order:
        c = lo[a] + (j + 0.5) * h
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (c - o[:, a]) / np.where(ok, da, 1.0)
        p = o + t[:, None] * d
        inside = ok & (t > 0)
        for b in others:
            inside &= (p[:, b] >= lo[b]) & (p[:, b] <= hi[b])
        pix = np.nonzero(inside)[0]
        if pix.size == 0:
            continue
        pts = p[pix]
        pts[:, a] = c
        s = sample_trilinear_np(grid, volume, pts)
        comp.add(pix, tf.emission_at(s), tf.absorption_at(s), ell_all[pix])
    return comp.image(camera, bg)


def render_slices_3d(volume: Volume, tf: TransferFunction, camera: Camera, *, step: float = 0.5,
                     background=(0.0, 0.0, 0.0), spacing: float | None = None) -> np.ndarray:
    """3D (view-aligned) texture slicing → float32 ``(H, W, 4)``.

    Planes ``(x − eye)·f = z_k``, ``z_k = z_min + (k + ½)·h`` over the box's depth range,
    ``h = spacing`` (world units) or ``step · min(voxel spacing)``."""
    f = "render_slices_3d"
    bg = _check(f, volume, tf, camera, background)
    if spacing is None:
        h = volume.step_length(step)
    elif np.isfinite(spacing) and spacing > 0:
        h = float(spacing)
    else:
        raise bad(f, "spacing", spacing, "None or a plane spacing > 0 in world units")
    grid = volume.normalized().astype(np.float64)
    o, d = camera.rays()
    fwd = camera.frame[0]
    eye = np.asarray(camera.eye)
    lo, hi = volume.box_min, volume.box_max
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    depth = (corners - eye) @ fwd
    z0, z1 = max(depth.min(), 0.0), depth.max()
    N = int(np.ceil((z1 - z0) / h - 1e-9))
    if N > 100000:
        raise bad(f, "spacing", h, f"a spacing giving at most 100000 planes (got {N})")
    cos = d @ fwd  # > 0 for every pixel ray of both projections
    off = (o - eye) @ fwd  # 0: pinhole origins are the eye, orthographic ones its plane
    ell = h / cos
    comp = _Compositor(o.shape[0])
    for k in range(N - 1, -1, -1):
        z = z0 + (k + 0.5) * h
        t = (z - off) / cos
        p = o + t[:, None] * d
        inside = (t > 0) & np.all((p >= lo) & (p <= hi), axis=1)
        pix = np.nonzero(inside)[0]
        if pix.size == 0:
            continue
        s = sample_trilinear_np(grid, volume, p[pix])
        comp.add(pix, tf.emission_at(s), tf.absorption_at(s), ell[pix])
    return comp.image(camera, bg)
