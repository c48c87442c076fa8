"""Where the training rays sample s: the histogram behind every TF-error metric and the
knot weights that decide which knots a fit can recover.

:func:`sample_histogram` replays the marcher's step placement (``docs/theory.md`` §5.3:
boundaries ``b_0 = t_start``, ``b_i = min(t_start + (i − ξ)Δ, t_far)``, samples at the
midpoints) in NumPy over the rays that hit the box and bins the trilinear s values.
"""

from __future__ import annotations

import numpy as np

from dvr.model import Rays, Volume, sample_trilinear_np

__all__ = ["sample_histogram", "HIST_BINS"]

#: bins of the sampled-value histogram over s ∈ [0, 1]
HIST_BINS = 1024


def sample_histogram(volume: Volume, rays: Rays, step_length: float, bins: int = HIST_BINS,
                     knots: int | None = None, chunk: int = 4096):
    """Histogram of the s values at every sample point the marcher visits (theory §5.3:
    boundaries ``b_0 = t_start``, ``b_i = min(t_start + (i − ξ)Δ, t_far)``, samples at the
    midpoints), over the rays that hit the box. Early termination is ignored (every
    sample up to the exit is counted).

    Returns ``(counts (bins,), edges (bins + 1,), knot_weight (knots,) or None)`` where
    ``knot_weight[k]`` is the sum over samples of knot k's hat-function weight (1 − f or f):
    how much the images can tell about knot k."""
    grid = volume.normalized()
    D = float(step_length)
    hit = np.nonzero(rays.t_far > rays.t_start)[0]
    counts = np.zeros(bins, dtype=np.float64)
    kw = np.zeros(knots, dtype=np.float64) if knots else None
    edges = np.linspace(0.0, 1.0, bins + 1)
    for a in range(0, hit.size, chunk):
        idx = hit[a:a + chunk]
        ts, tf = rays.t_start[idx], rays.t_far[idx]
        xi = rays.xi[idx].astype(np.float64)
        L = tf - ts
        n = np.maximum(np.ceil(L / D + xi).astype(np.int64), 1)
        i = np.arange(int(n.max()))[None, :]
        b0 = np.where(i == 0, 0.0, np.minimum((i - xi[:, None]) * D, L[:, None]))
        b1 = np.minimum((i + 1 - xi[:, None]) * D, L[:, None])
        valid = (i < n[:, None]) & (b0 < L[:, None])
        tm = ts[:, None] + 0.5 * (b0 + b1)
        r, j = np.nonzero(valid)
        p = rays.origins[idx][r] + tm[r, j][:, None] * rays.directions[idx][r]
        s = np.clip(sample_trilinear_np(grid, volume, p), 0.0, 1.0)
        counts += np.histogram(s, bins=bins, range=(0.0, 1.0))[0]
        if kw is not None:
            u = s * (knots - 1)
            k = np.minimum(np.floor(u).astype(np.int64), knots - 2)
            f = u - k
            kw += np.bincount(k, weights=1 - f, minlength=knots)
            kw += np.bincount(k + 1, weights=f, minlength=knots)
    return counts, edges, kw
