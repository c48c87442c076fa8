"""Shaded first-hit iso-surfaces of the trilinear field.

The sample sequence ``s(b_0), s(t_0), s(t_1), …`` (the entry point, then the EA
marcher's midpoints, ``docs/theory.md`` §5) is searched for the first sign change of
``s − iso``; the bracket is refined by ``bisection`` (default 8) bisection steps and a
final secant step, and the hit is shaded with headlight Blinn–Phong
([`dvr.modes.shading`][dvr.modes.shading]) from the normalized central-difference gradient. Colour:
``color`` if given, else the TF emission at ``iso`` scaled to a largest channel of 1
(white where it is 0). A = 1 on a hit; misses are the background with A = 0.
"""

from __future__ import annotations

import numbers

import drjit as dr
import numpy as np

from ..errors import bad
from ..march import MarchSettings, Ray, VolumeRays, device_grid, device_rays, sample_s, types
from ..model import Rays, TransferFunction, Volume
from ..render import cameras_list, resolve_settings, split_views
from .shading import Shading, blinn_phong, gradient

__all__ = ["iso_hits", "render_iso"]

_SHADING_KEYS = ("ambient", "diffuse", "specular", "shininess")


def iso_hits(m, grid, ray: Ray, st, iso: float, bisection: int = 8):
    """``(found: Bool, t_hit: Float)`` of the first crossing of ``iso`` (module docstring);
    ``t_hit`` is measured along ``ray`` from ``ray.o``."""
    hit = ray.t_far > ray.t_start
    path = VolumeRays(m, grid, ray, st)
    s_in = sample_s(m, grid, dr.fma(ray.d, ray.t_start, ray.o), st, hit)
    inside0 = hit & (s_in >= iso)

    def body(i, t_prev, s_prev, found, t_a, t_b, s_a, s_b, active):
        b1, delta, p = path.geometry(i)
        t = b1 - 0.5 * delta  # the sample's ray parameter (midpoint of the step)
        s = sample_s(m, grid, p, st, active)
        cross = active & ((s >= iso) != (s_prev >= iso))
        t_a, s_a = dr.select(cross, t_prev, t_a), dr.select(cross, s_prev, s_a)
        t_b, s_b = dr.select(cross, t, t_b), dr.select(cross, s, s_b)
        found = found | cross
        i = i + 1
        return (i, dr.select(active, t, t_prev), dr.select(active, s, s_prev), found,
                t_a, t_b, s_a, s_b, active & ~cross & (b1 < ray.t_far))

    out = dr.while_loop(
        state=(m.UInt32(0), m.Float(ray.t_start), s_in, m.Bool(inside0), m.Float(ray.t_start),
               m.Float(ray.t_start), s_in, s_in, hit & ~inside0),
        cond=lambda *s: s[-1], body=body, label="dvr_iso")
    _, _, _, found, t_a, t_b, s_a, s_b, _ = out
    refine = found & ~inside0
    up = s_b >= iso  # orientation of the crossing: s − iso changes sign from a to b
    for _ in range(int(bisection)):
        t_m = 0.5 * (t_a + t_b)
        s_m = sample_s(m, grid, dr.fma(ray.d, t_m, ray.o), st, refine)
        right = (s_m >= iso) == up  # the crossing lies in [t_a, t_m]
        t_b, s_b = dr.select(right, t_m, t_b), dr.select(right, s_m, s_b)
        t_a, s_a = dr.select(right, t_a, t_m), dr.select(right, s_a, s_m)
    ds = s_b - s_a
    frac = dr.select(dr.abs(ds) > 0, (iso - s_a) / dr.select(dr.abs(ds) > 0, ds, 1.0), 0.5)
    t_hit = dr.select(refine, dr.fma(dr.clip(frac, 0.0, 1.0), t_b - t_a, t_a), ray.t_start)
    return found, t_hit


def render_iso(volume: Volume, tf: TransferFunction, cameras, settings=None, *,
               iso: float = 0.5, bisection: int = 8, color=None, **options) -> list:
    """Shaded first-hit iso-surface images (module docstring)."""
    f = "render_iso"
    if not (isinstance(iso, numbers.Real) and np.isfinite(iso) and 0 <= iso <= 1):
        raise bad(f, "iso", iso, "an iso-value s in [0, 1]")
    if not (isinstance(bisection, (int, np.integer)) and 0 <= bisection <= 64):
        raise bad(f, "bisection", bisection, "an integer number of bisection steps 0..64")
    sh = Shading(**{k: options.pop(k) for k in list(options) if k in _SHADING_KEYS})
    s = resolve_settings(f, settings, **options)
    if color is None:
        q = tf.emission_at(np.array([iso]))[0]
        col = q / q.max() if q.max() > 0 else np.ones(3)
    else:
        col = np.asarray(color, dtype=np.float64)
        if col.shape != (3,) or not np.all(np.isfinite(col)) or np.any(col < 0):
            raise bad(f, "color", color, "None (TF emission at iso) or RGB values >= 0")
    cams, _ = cameras_list(f, cameras)
    m = types(s.double)
    rays = Rays.for_settings(cams, volume, s)
    st = MarchSettings.of(volume, tf.knots, s)
    grid = device_grid(volume, m)
    ray = device_rays(rays, m)
    with dr.suspend_grad():
        found, t_hit = iso_hits(m, grid, ray, st, float(iso), bisection)
        p = dr.fma(ray.d, t_hit, ray.o)
        A, B = blinn_phong(m, gradient(m, grid, p, st, found), ray.d, sh)
        dr.eval(found, A, B)
    hit = found.numpy()
    A, B = A.numpy().astype(np.float64), B.numpy().astype(np.float64)
    rgb = col[None, :] * A[:, None] + B[:, None]
    bg = np.asarray(s.background, dtype=np.float64)
    rgb = np.where(hit[:, None], rgb, bg[None, :])
    return split_views(np.concatenate([rgb, hit[:, None].astype(np.float64)], axis=1), cams)
