"""The passes of the marcher, each a short loop over the EA step of ``dvr.march.step``.

Every pass walks a *path* (``dvr.march.paths``: rays through the grid, or linear-s
segments) front to back as one symbolic ``dr.while_loop``; the TF table (Float 4R, see
[`dvr.march.step.pack_table`][dvr.march.step.pack_table]) and the grid are captured from the enclosing scope,
not loop state (tables in loop state break Dr.Jit's AD bookkeeping). Per step the pass
samples s, reads the TF, turns it into the step's material (a [`Material`][dvr.march.passes.Material]: plain
EA uses (q, κ) as they are; shading modulates them) and applies the step's formula:

- [`primal`][dvr.march.passes.primal] → ``(C, T_end)`` (optionally also τ = Σ κδ, summed);
- [`adjoint`][dvr.march.passes.adjoint] — the replayed adjoint: walks the ray again with the final
  ``(C, T_end)`` and keeps only running sums (``C_after = C_final − C_so_far``), so its
  memory does not depend on the step count (path replay, Vicini et al. 2021);
- [`tangent`][dvr.march.passes.tangent] → ``(dC, dlogT_end)``, forward mode for tangents of the table and/or
  the grid;
- [`jacobian`][dvr.march.passes.jacobian] — every ray's derivative with respect to every knot in one replay
  (each sample touches the two knots of its segment);
- [`visibility`][dvr.march.passes.visibility] — how much of each s value the images see: every sample's weight
  ``T·w`` (its path length, with the attenuation inside the step, times the transmittance
  in front of it) added to a histogram over s;
- [`sample_counts`][dvr.march.passes.sample_counts] — where the rays sample s, without a transfer function: integer
  counts per bin of s and each knot's summed hat weight.

Mitsuba's PRB integrators serve primal and adjoint from one ``sample()``; here the
step's pieces (sample, TF, weights, adjoint and tangent terms) are shared functions and
the passes only say what to accumulate.
"""

from __future__ import annotations

import drjit as dr

from ..errors import bad
from .step import (adjoint_terms, contribute, ea_step, gather_hat, scatter_hat, tangent_terms,
                   tf_lookup)

__all__ = ["Material", "EA", "primal", "adjoint", "tangent", "jacobian", "visibility",
           "sample_counts", "JACOBIAN_COLUMNS"]


class Material:
    """How a step's TF value (q, κ) becomes the material it composites.

    Plain emission–absorption uses it as it is. A subclass (``dvr.modes.shading``) may
    compute per-sample factors in `prepare` and apply them in `effective`,
    which must be *linear* in (q, κ) (it is applied to tangents too); `pullback` is
    its transpose, applied to the adjoints ∂L/∂(q̃, κ̃)."""

    def prepare(self, m, path, smp, active):
        return None

    def effective(self, m, ctx, q, kappa):
        return q, kappa

    def pullback(self, m, ctx, g_q, g_k):
        return g_q, g_k


#: plain emission–absorption
EA = Material()


def _rgb(m, v):
    return m.Array3f(v.x, v.y, v.z)


def _material(m, path, table, knots, smp, active, material):
    k, f, val, slope = tf_lookup(m, table, smp.s, knots, active)
    ctx = material.prepare(m, path, smp, active)
    q, kappa = material.effective(m, ctx, _rgb(m, val), val.w)
    return k, f, slope, ctx, q, kappa


def primal(m, path, table, knots: int, *, material: Material = EA, with_tau: bool = False,
           max_iterations=None):
    """``(C: Array3f, T_end: Float)`` per ray, or ``(C, T_end, τ)`` with ``with_tau``
    (τ = Σ κδ summed, not −log T). ``max_iterations`` lets Dr.Jit's own AD differentiate
    the loop (the independent oracle of the replay, ``render.render_rays_autodiff``)."""

    def body(i, C, T, *tau):
        active = path.alive(i, T)
        smp = path.sample(i, active)
        _, _, _, _, q, kappa = _material(m, path, table, knots, smp, active, material)
        stp = ea_step(m, kappa, smp.delta)
        C = dr.select(active, dr.fma(q, T * stp.w, C), C)
        T = dr.select(active, T * stp.att, T)
        if with_tau:
            tau = (dr.select(active, tau[0] + stp.x, tau[0]),)
        return (i + 1, C, T, *tau)

    state = (m.UInt32(0), m.Array3f(0.0), m.Float(1.0)) + ((m.Float(0.0),) if with_tau else ())
    out = dr.while_loop(state=state, cond=lambda i, C, T, *_: path.alive(i, T), body=body,
                        label="dvr_primal", max_iterations=max_iterations)
    return tuple(out[1:])


def adjoint(m, path, table, knots: int, C_final, dC, dTT, grad_table, *, grad_grid=None,
            material: Material = EA):
    """Replay with the primal's final colour ``C_final`` (Array3f), ``dC = ∂L/∂C``
    (Array3f) and ``dTT = (∂L/∂T_end)·T_end`` (Float; the same for every step, −∂L/∂τ
    for τ = −log T_end); scatter-add ∂L/∂table into ``grad_table`` (Float 4R) and, when
    given, ∂L/∂grid into ``grad_grid`` (paths through the grid only)."""
    if grad_grid is not None and not path.differentiable_grid:
        raise bad("adjoint", "grad_grid", "a buffer", "None for this path (it does not "
                  "sample the grid)")

    def body(i, Cacc, T):
        active = path.alive(i, T)
        smp = path.sample(i, active)
        k, f, slope, ctx, q, kappa = _material(m, path, table, knots, smp, active, material)
        stp = ea_step(m, kappa, smp.delta)
        Cacc = Cacc + contribute(q, T, stp)
        g_q, g_k = adjoint_terms(m, q, T, stp, dC, C_final - Cacc, dTT)
        g_q, g_k = material.pullback(m, ctx, g_q, g_k)
        g4 = m.Array4f(g_q.x, g_q.y, g_q.z, g_k)
        scatter_hat(m, grad_table, g4, k, f, active)
        if grad_grid is not None:
            path.scatter_grid(grad_grid, dr.dot(g4, slope), smp, active)
        T = dr.select(active, T * stp.att, T)
        return i + 1, Cacc, T

    dr.while_loop(state=(m.UInt32(0), m.Array3f(0.0), m.Float(1.0)),
                  cond=lambda i, c, T: path.alive(i, T), body=body, label="dvr_adjoint")


def tangent(m, path, table, knots: int, *, tangent_table=None, tangent_grid=None,
            material: Material = EA):
    """Forward mode: ``(dC: Array3f, dlogT_end: Float)``, the directional derivatives of C
    and of log T_end along tangents of the table (Float 4R) and/or the grid (either may
    be None)."""

    def body(i, T, dC, dlogT):
        active = path.alive(i, T)
        smp = path.sample(i, active)
        k, f, slope, ctx, q, kappa = _material(m, path, table, knots, smp, active, material)
        dval = m.Array4f(0.0)
        if tangent_table is not None:
            dval = gather_hat(m, tangent_table, k, f, active)
        if tangent_grid is not None:
            dval = dr.fma(slope, path.tangent_s(tangent_grid, smp, active), dval)
        dq, dk = material.effective(m, ctx, _rgb(m, dval), dval.w)
        stp = ea_step(m, kappa, smp.delta)
        dc, dlogT_next = tangent_terms(m, q, dq, dk, T, stp, dlogT)
        dC = dr.select(active, dC + dc, dC)
        dlogT = dr.select(active, dlogT_next, dlogT)
        T = dr.select(active, T * stp.att, T)
        return i + 1, T, dC, dlogT

    out = dr.while_loop(state=(m.UInt32(0), m.Float(1.0), m.Array3f(0.0), m.Float(0.0)),
                        cond=lambda i, T, *_: path.alive(i, T), body=body, label="dvr_forward")
    return out[2], out[3]


#: columns of the Jacobian per ray and knot (see [`jacobian`][dvr.march.passes.jacobian])
JACOBIAN_COLUMNS = 5


def jacobian(m, path, table, knots: int, background, final, jac, ray_index):
    """Every ray's derivatives with respect to every knot, from one replay (plain EA).

    With ``final = (C_final, T_end)``, writes ``jac[(r·R + k)·5 + 0] = ∂RGB_c/∂q_{k,c}``
    (the same for every channel c) and ``jac[… + 1 + c] = ∂out_c/∂κ_k`` for
    c = R, G, B, A, where r = ``ray_index`` (UInt32 per ray) and ``jac`` a zeroed Float of
    N·R·5. Per channel, the κ entry is the adjoint term of the step with δC = e_c and
    δT·T_end = −bg_c·T_end (RGB = C + bg·T_end), and ∂A/∂κ = δ·T_end.

    Each sample touches the two knots of its segment k: its five terms go to knot k with
    weight 1 − f and to k + 1 with f. They are summed in registers while the ray stays in
    one segment, and written out (``scatter_add``) only when it leaves it: a step into the
    next segment up (down) carries the shared knot's sums over and writes out the other
    knot's — five writes instead of ten per sample. Different rays write to different
    rows, so the writes need no atomics (``ReduceMode.NoConflicts``)."""
    C_final, T_end = final
    R = int(knots)
    tail = C_final + m.Array3f(*background) * T_end  # C_after + T_end·bg before the step
    n_col = JACOBIAN_COLUMNS

    def write(knot, sums, mask):
        base = (ray_index * R + knot) * n_col
        for j, v in enumerate(sums):
            dr.scatter_add(jac, v, base + j, mask, mode=dr.ReduceMode.NoConflicts)

    def body(i, Cacc, T, k_cur, *acc):
        active = path.alive(i, T)
        smp = path.sample(i, active)
        k, f, val, _ = tf_lookup(m, table, smp.s, R, active)
        q = _rgb(m, val)
        stp = ea_step(m, val.w, smp.delta)
        Cacc = Cacc + contribute(q, T, stp)
        g_k = q * (T * stp.dw) - stp.delta * (tail - Cacc)
        g5 = (T * stp.w, g_k.x, g_k.y, g_k.z, stp.delta * T_end)
        lo, hi = acc[:n_col], acc[n_col:]
        same, up, down = k == k_cur, k == k_cur + 1, k + 1 == k_cur
        started = active & (i > 0)
        write(k_cur, lo, started & ~same & ~down)  # knot k_cur is left behind
        write(k_cur + 1, hi, started & ~same & ~up)  # knot k_cur + 1 is left behind
        new_lo = [dr.select(same, a, dr.select(up, b, 0.0)) + g * (1.0 - f)
                  for a, b, g in zip(lo, hi, g5)]
        new_hi = [dr.select(same, b, dr.select(down, a, 0.0)) + g * f
                  for a, b, g in zip(lo, hi, g5)]
        acc = [dr.select(active, n, o) for n, o in zip(new_lo + new_hi, acc)]
        T = dr.select(active, T * stp.att, T)
        return (i + 1, Cacc, T, dr.select(active, k, k_cur), *acc)

    init = (m.UInt32(0), m.Array3f(0.0), m.Float(1.0), m.UInt32(0)) + tuple(
        m.Float(0.0) for _ in range(2 * n_col))
    out = dr.while_loop(state=init, cond=lambda i, c, T, *_: path.alive(i, T), body=body,
                        label="dvr_jacobian")
    hit = path.alive(m.UInt32(0), m.Float(1.0))
    write(out[3], out[4:4 + n_col], hit)
    write(out[3] + 1, out[4 + n_col:], hit)


def visibility(m, path, table, knots: int, bins: int, out):
    """Add every sample's ``T·w`` (world units: ``w = δ·φ(κδ)``, T the transmittance in
    front of the step) to ``out[bin(s)]`` (a zeroed Float of ``bins``, bin ``⌊s·bins⌋``).
    Occluded samples add almost nothing: they leave no trace in any image. Summed over the
    samples of a bin it is ``∂RGB/∂q`` of a constant emission on that bin."""
    nb = int(bins)

    def body(i, T):
        active = path.alive(i, T)
        smp = path.sample(i, active)
        _, _, val, _ = tf_lookup(m, table, smp.s, knots, active)
        stp = ea_step(m, val.w, smp.delta)
        b = dr.minimum(m.UInt32(dr.clip(smp.s, 0.0, 1.0) * float(nb)), nb - 1)
        dr.scatter_add(out, T * stp.w, b, active)
        return i + 1, dr.select(active, T * stp.att, T)

    dr.while_loop(state=(m.UInt32(0), m.Float(1.0)), cond=lambda i, T: path.alive(i, T),
                  body=body, label="dvr_visibility")


def sample_counts(m, path, knots: int, bins: int, counts, weight, Float64):
    """Count the samples of every ray without a transfer function (T = 1, early
    termination ignored): add 1 to ``counts[⌊s·bins⌋]`` (a zeroed UInt32 of ``bins``)
    and each sample's hat weights to ``weight`` (a zeroed ``Float64`` of ``knots``):
    ``1 − f`` to knot k and ``f`` to k + 1, with ``u = s·(R − 1)``, ``k = min(⌊u⌋, R − 2)``,
    ``f = u − k``. Integer counts and float64 weights stay exact beyond float32's 2²⁴."""
    nb, R = int(bins), int(knots)

    def cond(i):
        return path.boundary(i) < path.ray.t_far

    def body(i):
        active = cond(i)
        s = dr.clip(path.sample(i, active).s, 0.0, 1.0)
        dr.scatter_add(counts, m.UInt32(1), dr.minimum(m.UInt32(s * float(nb)), nb - 1), active)
        u = s * float(R - 1)
        k = dr.minimum(m.UInt32(u), R - 2)
        f = Float64(u - m.Float(k))
        dr.scatter_add(weight, 1.0 - f, k, active)
        dr.scatter_add(weight, f, k + 1, active)
        return (i + 1,)

    dr.while_loop(state=(m.UInt32(0),), cond=cond, body=body, label="dvr_sample_counts")
