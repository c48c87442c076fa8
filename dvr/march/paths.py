"""What a pass marches along: the steps and samples of a path.

A path tells a pass (``dvr.march.passes``) which steps are taken ([`alive`][dvr.march.paths.VolumeRays.alive]) and what
each step samples ([`sample`][dvr.march.paths.VolumeRays.sample]: its length δ and the scalar s). Two kinds:

- [`VolumeRays`][dvr.march.paths.VolumeRays] — rays through the s grid (``docs/theory.md`` §5.3): boundaries
  ``b_0 = t_start``, ``b_i = min(t_start + (i − ξ)Δ, t_far)``; step i spans
  ``[b_i, b_{i+1}]`` and samples the trilinear field at its midpoint; it is taken while
  ``b_i < t_far`` (for i = 0 the hit test) and, with early termination ε, ``T ≥ ε``.
- [`Segments`][dvr.march.paths.Segments] — segments of length L along which s is linear from ``s_f`` to
  ``s_b``, cut into ``n`` equal sub-steps sampled at their midpoints
  ``s_f + (s_b − s_f)·(j + ½)/n`` (pre-integration tables).
"""

from __future__ import annotations

from types import SimpleNamespace

import drjit as dr

from .step import gather_trilinear, trilinear_setup

__all__ = ["VolumeRays", "Segments"]


class VolumeRays:
    """Rays ``ray`` (a [`dvr.march.backend.Ray`][dvr.march.backend.Ray]) through ``grid`` (flat Float s)."""

    differentiable_grid = True

    def __init__(self, m, grid, ray, st):
        self.m, self.grid, self.ray, self.st = m, grid, ray, st

    def boundary(self, i):
        """``b_i`` (theory §5.3)."""
        r = self.ray
        return dr.select(i == 0, r.t_start,
                         dr.minimum(dr.fma(self.m.Float(i) - r.xi, self.st.step, r.t_start), r.t_far))

    def geometry(self, i):
        """``(b_{i+1}, δ_i, sample point)`` of step ``i``."""
        r = self.ray
        b0 = self.boundary(i)
        b1 = dr.minimum(dr.fma(self.m.Float(i) + 1.0 - r.xi, self.st.step, r.t_start), r.t_far)
        return b1, b1 - b0, dr.fma(r.d, 0.5 * (b0 + b1), r.o)

    def alive(self, i, T):
        """Whether step ``i`` is taken (module docstring)."""
        ok = self.boundary(i) < self.ray.t_far
        if self.st.early_termination > 0:
            ok &= T >= self.st.early_termination
        return ok

    def sample(self, i, active):
        """Step ``i``: ``delta``, the sample point ``p``, its trilinear corners
        ``idx``/``wts`` and ``s``."""
        _, delta, p = self.geometry(i)
        idx, wts = trilinear_setup(self.m, p, self.st)
        s = gather_trilinear(self.m, self.grid, idx, wts, active)
        return SimpleNamespace(delta=delta, p=p, idx=idx, wts=wts, s=s)

    def scatter_grid(self, grad_grid, g_s, smp, active):
        """Add ``g_s·w`` to the eight voxels of the sample (∂L/∂grid)."""
        for ci, wi in zip(smp.idx, smp.wts):
            dr.scatter_add(grad_grid, g_s * wi, ci, active)

    def tangent_s(self, tangent_grid, smp, active):
        """The sample's tangent for a tangent of the grid."""
        return gather_trilinear(self.m, tangent_grid, smp.idx, smp.wts, active)


class Segments:
    """Segments of length ``length`` with s linear from ``s_f`` to ``s_b`` (Floats), each
    cut into ``n_sub`` midpoint sub-steps; ``active`` (Bool) selects the segments."""

    differentiable_grid = False

    def __init__(self, m, s_f, s_b, length, n_sub: int, active):
        self.m, self.s_f, self.n_sub = m, s_f, int(n_sub)
        self.delta = length * (1.0 / self.n_sub)
        self.ds = (s_b - s_f) * (1.0 / self.n_sub)
        self.active = m.Bool(active)

    def alive(self, i, T):
        return self.active & (i < self.n_sub)

    def sample(self, i, active):
        return SimpleNamespace(delta=self.delta,
                               s=dr.fma(self.m.Float(i) + 0.5, self.ds, self.s_f))
