"""Where the training rays sample s, and how much of it the images can see.

- [`sample_histogram`][fit.sampling.sample_histogram] replays the marcher's step placement (``docs/theory.md`` §5.3:
  boundaries ``b_0 = t_start``, ``b_i = min(t_start + (i − ξ)Δ, t_far)``, samples at the
  midpoints) over the rays that hit the box and bins the trilinear s values —
  geometry only, no transfer function; its knot weights decide which knots a fit without
  a prior can recover.
- [`visible_histogram`][fit.sampling.visible_histogram] weights every sample by what the images see of it, ``T·w``
  (path length times the transmittance in front of it, under a transfer function; a
  Dr.Jit pass, ``dvr.march.passes.visibility``): samples behind opaque material leave no
  trace in any image, so they carry no weight in the TF-error metric
  (``fit.metrics.tf_error``).

For a volume series (``fit.problem``: every view sees one volume of several that share a
box), [`series_sample_histogram`][fit.sampling.series_sample_histogram] and [`series_visible_histogram`][fit.sampling.series_visible_histogram] sum the two
over the views' volumes: each ray is sampled in the volume of its view.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

import drjit as dr

from dvr.errors import bad
from dvr.march import (MarchSettings, VolumeRays, device_grid, device_rays, pack_table,
                       sample_counts, types, visibility)
from dvr.model import Rays, Volume

__all__ = ["sample_histogram", "visible_histogram", "series_sample_histogram",
           "series_visible_histogram", "HIST_BINS"]

#: bins of the sampled-value histogram over s ∈ [0, 1]
HIST_BINS = 1024


def sample_histogram(volume: Volume, rays: Rays, step_length: float, bins: int = HIST_BINS,
                     knots: int | None = None):
    """Histogram of the s values at every sample point the marcher visits (theory §5.3:
    boundaries ``b_0 = t_start``, ``b_i = min(t_start + (i − ξ)Δ, t_far)``, samples at the
    midpoints), over the rays that hit the box. Early termination is ignored (every
    sample up to the exit is counted). A Dr.Jit pass (``dvr.march.passes.sample_counts``:
    the marcher's own step placement and trilinear lookup, in float32).

    Returns ``(counts (bins,), edges (bins + 1,), knot_weight (knots,) or None)`` where
    ``knot_weight[k]`` is the sum over samples of knot k's hat-function weight (1 − f or f):
    how much the images can tell about knot k."""
    m, m64 = types(), types(double=True)
    R = 2 if knots is None else int(knots)
    st = replace(MarchSettings.of(volume, R, None), step=float(step_length))
    with dr.suspend_grad():
        counts = dr.zeros(m.UInt32, int(bins))
        weight = dr.zeros(m64.Float, R)
        path = VolumeRays(m, device_grid(volume, m), device_rays(rays, m), st)
        sample_counts(m, path, R, int(bins), counts, weight, m64.Float)
        c, w = counts.numpy().astype(np.float64), weight.numpy().astype(np.float64)
    return c, np.linspace(0.0, 1.0, int(bins) + 1), (w if knots is not None else None)


def visible_histogram(volume: Volume, tf, rays: Rays, settings, bins: int = HIST_BINS):
    """``(weights (bins,), edges (bins + 1,))``: Σ over the samples of ``rays`` in each bin
    of s of ``T·w`` (world units) under ``tf`` (module docstring)."""
    m = types()
    st = MarchSettings.of(volume, tf.knots, settings)
    with dr.suspend_grad():
        table = pack_table(m, m.Float(tf.emission.ravel().astype(np.float32)),
                           m.Float(tf.absorption.astype(np.float32)))
        out = dr.zeros(m.Float, int(bins))
        path = VolumeRays(m, device_grid(volume, m), device_rays(rays, m), st)
        visibility(m, path, table, tf.knots, int(bins), out)
        w = out.numpy().astype(np.float64)
    return w, np.linspace(0.0, 1.0, int(bins) + 1)


def _groups(volumes, ray_volume, rays):
    """``(volume, its rays)`` per volume of a series that some ray samples."""
    rv = np.asarray(ray_volume)
    if rv.shape != (rays.count,):
        raise bad("series_sample_histogram", "ray_volume", rv, f"{rays.count} volume indices, one per ray")
    for v in np.unique(rv):
        yield volumes[int(v)], rays.subset(rv == v, volumes[int(v)])


def series_sample_histogram(volumes, ray_volume, rays: Rays, step_length: float,
                            bins: int = HIST_BINS, knots: int | None = None):
    """[`sample_histogram`][fit.sampling.sample_histogram] of a series: ray i sampled in ``volumes[ray_volume[i]]``
    (the volumes share one box), the counts and knot weights summed over the volumes. One
    volume is exactly [`sample_histogram`][fit.sampling.sample_histogram]."""
    if len(volumes) == 1:
        return sample_histogram(volumes[0], rays, step_length, bins, knots)
    counts = np.zeros(bins, dtype=np.float64)
    kw = np.zeros(knots, dtype=np.float64) if knots else None
    edges = np.linspace(0.0, 1.0, bins + 1)
    for vol, r in _groups(volumes, ray_volume, rays):
        c, _, k = sample_histogram(vol, r, step_length, bins, knots)
        counts += c
        if kw is not None:
            kw += k
    return counts, edges, kw


def series_visible_histogram(volumes, ray_volume, tf, rays: Rays, settings,
                             bins: int = HIST_BINS):
    """[`visible_histogram`][fit.sampling.visible_histogram] of a series (ray i in ``volumes[ray_volume[i]]``), summed
    over the volumes. One volume is exactly [`visible_histogram`][fit.sampling.visible_histogram]."""
    if len(volumes) == 1:
        return visible_histogram(volumes[0], tf, rays, settings, bins)
    w = np.zeros(int(bins), dtype=np.float64)
    for vol, r in _groups(volumes, ray_volume, rays):
        w += visible_histogram(vol, tf, r, settings, bins)[0]
    return w, np.linspace(0.0, 1.0, int(bins) + 1)
