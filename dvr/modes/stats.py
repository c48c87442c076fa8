"""Statistics of the EA marcher's samples along each ray: MIP, MinIP, average, X-ray.

The same rays and the same step boundaries and sample points as the EA marcher
(``docs/theory.md`` §5, [`dvr.march.VolumeRays`][dvr.march.paths.VolumeRays]):

- ``mip`` / ``minip``: maximum / minimum of s over the sample points, written to R, G, B;
  A = 1 where the ray meets the box;
- ``average``: ``Σ s_i δ_i / Σ δ_i`` (the mean ``(1/L)∫ s dt`` with the midpoint rule);
- ``xray``: the attenuation-only image ``T = e^{−Σ κ_i δ_i}`` in R, G, B (a white
  back-light, whatever ``background`` is), A = 1 − T.

Rays that miss the box are ``background`` with A = 0 (``xray``: T = 1). The maximum
(and minimum) projection is also differentiable with respect to the s grid
([`mip_rays`][dvr.modes.stats.mip_rays]): almost everywhere the extreme is one sample, so its eight trilinear
corner weights carry the whole gradient.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from ..errors import bad
from ..march import (MarchSettings, Ray, VolumeRays, device_floats, device_grid, device_rays,
                     pack_table, sample_s, tf_lookup, types)
from ..model import Rays, TransferFunction, Volume
from ..render import cameras_list, resolve_settings, split_views

__all__ = ["march_stats", "render_stats", "mip_rays"]


def march_stats(m, grid, table, ray: Ray, st, what=("max", "min", "mean", "tau")):
    """One pass over the EA marcher's samples collecting, per ray, the statistics named in
    ``what`` (the loop carries only those): ``"max"`` → ``(s_max, i_max)``, ``"min"`` →
    ``(s_min, i_min)`` (the step index of the first extreme sample), ``"mean"`` →
    ``(Σ s δ, Σ δ)``, ``"tau"`` → ``Σ κ δ``. Returns a dict of those."""
    hit = ray.t_far > ray.t_start
    init = {"max": (m.Float(-1.0), m.UInt32(0)), "min": (m.Float(2.0), m.UInt32(0)),
            "mean": (m.Float(0.0), m.Float(0.0)), "tau": (m.Float(0.0),)}
    keys = [k for k in ("max", "min", "mean", "tau") if k in what]
    flat = [v for k in keys for v in init[k]]

    path = VolumeRays(m, grid, ray, st)

    def body(i, active, *vals):
        b1, delta, p = path.geometry(i)
        s = sample_s(m, grid, p, st, active)
        vals, out = list(vals), []
        for k in keys:
            if k == "max" or k == "min":
                v, iv = vals.pop(0), vals.pop(0)
                better = active & ((s > v) if k == "max" else (s < v))
                out += [dr.select(better, s, v), dr.select(better, i, iv)]
            elif k == "mean":
                ss, ls = vals.pop(0), vals.pop(0)
                out += [dr.select(active, dr.fma(s, delta, ss), ss),
                        dr.select(active, ls + delta, ls)]
            else:
                _, _, val, _ = tf_lookup(m, table, s, st.knots, active)
                tau = vals.pop(0)
                out.append(dr.select(active, dr.fma(val.w, delta, tau), tau))
        return (i + 1, active & (b1 < ray.t_far), *out)

    res = dr.while_loop(state=(m.UInt32(0), m.Bool(hit), *flat), cond=lambda i, a, *v: a,
                        body=body, label="dvr_stats")
    vals, out = list(res[2:]), {}
    for k in keys:
        out[k] = tuple(vals.pop(0) for _ in init[k])
    return out


def render_stats(mode: str, volume: Volume, tf: TransferFunction, cameras, settings=None,
                 **overrides) -> list:
    """Images (list of float32 ``(H, W, 4)``) of ``mode``: ``"mip"``, ``"minip"``,
    ``"average"`` or ``"xray"`` (module docstring)."""
    keys = {"mip": "max", "minip": "min", "average": "mean", "xray": "tau"}
    if mode not in keys:
        raise bad("render_stats", "mode", mode, "one of " + ", ".join(map(repr, keys)))
    cams, _ = cameras_list("render_stats", cameras)
    s = resolve_settings("render_stats", settings, **overrides)
    m = types(s.double)
    rays = Rays.for_settings(cams, volume, s)
    st = MarchSettings.of(volume, tf.knots, s)
    key = keys[mode]
    with dr.suspend_grad():
        table = pack_table(m, device_floats(m, tf.emission), device_floats(m, tf.absorption))
        res = march_stats(m, device_grid(volume, m), table, device_rays(rays, m), st, (key,))[key]
    hit = rays.t_far > rays.t_start
    if mode == "xray":
        T = np.where(hit, np.exp(-res[0].numpy().astype(np.float64)), 1.0)
        img = np.stack([T, T, T, 1.0 - T], axis=1)
    else:
        v = res[0].numpy() if mode != "average" else \
            res[0].numpy() / np.maximum(res[1].numpy(), 1e-30)
        bg = np.asarray(s.background, dtype=np.float64)
        rgb = np.where(hit[:, None], v[:, None], bg[None, :])
        img = np.concatenate([rgb, hit[:, None].astype(np.float64)], axis=1)
    return split_views(img, cams)


def mip_rays(volume: Volume, grid, rays: Rays, settings=None, kind: str = "max"):
    """Maximum (``kind="max"``) or minimum (``"min"``) of s over each ray's samples
    (Float per ray, 0 for a miss), differentiable w.r.t. ``grid`` (a Float of the
    volume's nz·ny·nx s values) by plain AD: the loop
    finds the step of the extreme sample (without AD), the value is then re-sampled at
    that step outside the loop, so ∂/∂grid is the sample's eight trilinear weights
    (exact wherever the extreme sample is unique; at ties the first one wins)."""
    if kind not in ("max", "min"):
        raise bad("mip_rays", "kind", kind, "'max' or 'min'")
    s = resolve_settings("mip_rays", settings)
    m = types(s.double)
    st = MarchSettings.of(volume, 2, s)
    ray = device_rays(rays, m)
    with dr.suspend_grad():
        i_ext = march_stats(m, dr.detach(grid), None, ray, st, (kind,))[kind][1]
    hit = ray.t_far > ray.t_start
    _, _, p = VolumeRays(m, grid, ray, st).geometry(i_ext)
    return dr.select(hit, sample_s(m, grid, p, st, hit), 0.0)
