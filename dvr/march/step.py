"""One emission–absorption step, written once (``docs/theory.md`` §3, §5.4 and §6).

A step of length δ whose material is q (RGB radiance per unit length) and κ (per unit
length), with transmittance T in front of it, does (primal)

    w = δ·φ(κδ),   φ(x) = (1 − e^{−x})/x,     C ← C + T·q·w,     T ← T·e^{−κδ}

(the exact integral of a constant step). Its adjoint terms, with δC = ∂L/∂C (RGB),
C_after the colour composited behind the step and δT·T_end = (∂L/∂T_end)·T_end, are

    ∂L/∂q = δC·T·w
    ∂L/∂κ = (δC·q)·T·∂w/∂κ − δ·(δC·C_after + δT·T_end),      ∂w/∂κ = δ²·φ′(κδ)

and its tangent terms along (dq, dκ), with dlogT the tangent of log T in front of it,

    dC += T·(q·(dlogT·w + ∂w/∂κ·dκ) + dq·w),     dlogT −= δ·dκ.

Every pass (``dvr.march.passes``) and every mode built on EA (shading, pre-integration)
composes these functions; the transfer function is read with [`tf_lookup`][dvr.march.step.tf_lookup] from the
packed table of [`pack_table`][dvr.march.step.pack_table] (row k = (q_k, κ_k)).

Example: κ = 1, δ = 1, q = (1, 1, 1), T = 1 gives w = 1 − e^{−1} ≈ 0.632, C += 0.632,
T → 0.368.
"""

from __future__ import annotations

from types import SimpleNamespace

import drjit as dr

__all__ = ["SERIES_X", "phi_series", "trilinear_setup", "gather_trilinear", "sample_s",
           "pack_table", "tf_lookup", "gather_hat", "scatter_hat", "ea_step", "contribute",
           "adjoint_terms", "tangent_terms"]

#: below this optical thickness of a step, φ and φ' use their Taylor series
SERIES_X = 0.5
#: φ(x) = Σ (−x)^n/(n+1)!, n = 0..8, and φ'(x) = Σ (−1)^n n x^(n−1)/(n+1)!, n = 1..8
PHI_COEFFS = (1.0, -1 / 2, 1 / 6, -1 / 24, 1 / 120, -1 / 720, 1 / 5040, -1 / 40320, 1 / 362880)
DPHI_COEFFS = (-1 / 2, 1 / 3, -1 / 8, 1 / 30, -1 / 144, 1 / 840, -1 / 5760, 1 / 45360)


def _horner(x, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = dr.fma(acc, x, c)
    return acc


def phi_series(m, x):
    """``φ(x) = (1 − e^{−x})/x`` and ``φ'(x)``, stable near 0 (series below SERIES_X)."""
    small = x < SERIES_X
    xs = dr.select(small, 1.0, x)
    e = dr.exp(-xs)
    phi_exact = (1.0 - e) / xs
    dphi_exact = (e * (xs + 1.0) - 1.0) / (xs * xs)
    return (dr.select(small, _horner(x, PHI_COEFFS), phi_exact),
            dr.select(small, _horner(x, DPHI_COEFFS), dphi_exact))


# ---------------------------------------------------------------------------------------
# the sample: trilinear s at a world point (theory §2)
# ---------------------------------------------------------------------------------------
def trilinear_setup(m, p, st):
    """Corner indices and weights of the trilinear sample at world points ``p``.

    Per axis ``u = clamp((p − o)/sp − ½, 0, n − 1)``, ``i0 = min(⌊u⌋, n − 2)``,
    ``i1 = min(i0 + 1, n − 1)``, ``f = u − i0``. Returns (8 indices, 8 weights) lists."""
    i0s, i1s, fs = [], [], []
    for a in range(3):
        n = st.shape_xyz[a]
        u = dr.clip((p[a] - st.origin[a]) * (1.0 / st.spacing[a]) - 0.5, 0.0, float(n - 1))
        i0 = dr.minimum(m.UInt32(dr.floor(u)), max(n - 2, 0))
        i1 = dr.minimum(i0 + 1, n - 1)
        i0s.append(i0)
        i1s.append(i1)
        fs.append(u - m.Float(i0))
    nx, ny = st.shape_xyz[0], st.shape_xyz[1]
    idx, wts = [], []
    for cz in (0, 1):
        iz = i1s[2] if cz else i0s[2]
        wz = fs[2] if cz else 1.0 - fs[2]
        for cy in (0, 1):
            iy = i1s[1] if cy else i0s[1]
            wy = fs[1] if cy else 1.0 - fs[1]
            row = (iz * ny + iy) * nx
            for cx in (0, 1):
                idx.append(row + (i1s[0] if cx else i0s[0]))
                wts.append(wz * wy * (fs[0] if cx else 1.0 - fs[0]))
    return idx, wts


def gather_trilinear(m, grid, idx, wts, active):
    """Σ corners ``w·grid[i]`` (``grid`` a flat Float)."""
    s = m.Float(0.0)
    for i, w in zip(idx, wts):
        s = dr.fma(w, dr.gather(m.Float, grid, i, active), s)
    return s


def sample_s(m, grid, p, st, active):
    """Trilinear s of the flat ``grid`` at world points ``p`` (Array3f)."""
    idx, wts = trilinear_setup(m, p, st)
    return gather_trilinear(m, grid, idx, wts, active)


# ---------------------------------------------------------------------------------------
# the transfer function (theory §3)
# ---------------------------------------------------------------------------------------
def pack_table(m, emission, absorption):
    """Interleave q (Float 3R, index 3k + c) and κ (Float R) into the marcher's table
    (Float 4R, row k = (q_3k, q_3k+1, q_3k+2, κ_k)), differentiably."""
    R = dr.width(absorption)
    j = dr.arange(m.UInt32, 4 * R)
    k, c = j // 4, j % 4
    is_k = c == 3
    return dr.select(is_k, dr.gather(m.Float, absorption, k, is_k),
                     dr.gather(m.Float, emission, 3 * k + dr.minimum(c, 2), ~is_k))


def tf_lookup(m, table, s, knots: int, active):
    """The TF at s: ``(k, f, val, slope)`` with the knot segment ``k = min(⌊u⌋, R − 2)``,
    ``u = clamp(s, 0, 1)·(R − 1)``, the fraction ``f = u − k``, ``val`` = (q, κ) (Array4f)
    and ``slope`` = ∂(q, κ)/∂s on that segment."""
    R = int(knots)
    u = dr.clip(s, 0.0, 1.0) * float(R - 1)
    k = dr.minimum(m.UInt32(dr.floor(u)), R - 2)
    f = u - m.Float(k)
    lo = dr.gather(m.Array4f, table, k, active)
    hi = dr.gather(m.Array4f, table, k + 1, active)
    return k, f, dr.fma(f, hi - lo, lo), (hi - lo) * float(R - 1)


def gather_hat(m, table, k, f, active):
    """A table (Float 4R, e.g. a tangent of the TF) read at segment ``k``, fraction ``f``."""
    lo = dr.gather(m.Array4f, table, k, active)
    hi = dr.gather(m.Array4f, table, k + 1, active)
    return dr.fma(f, hi - lo, lo)


def scatter_hat(m, target, g4, k, f, active):
    """The transpose of [`gather_hat`][dvr.march.step.gather_hat]: add ``g4·(1 − f)`` to row k and ``g4·f`` to
    row k + 1 of ``target`` (Float 4R)."""
    dr.scatter_add(target, g4 * (1.0 - f), k, active)
    dr.scatter_add(target, g4 * f, k + 1, active)


# ---------------------------------------------------------------------------------------
# the step (module docstring)
# ---------------------------------------------------------------------------------------
def ea_step(m, kappa, delta) -> SimpleNamespace:
    """The step's weights: ``w = δ·φ(κδ)``, ``dw = ∂w/∂κ = δ²·φ′(κδ)``, the attenuation
    ``att = e^{−κδ}`` and the optical depth ``x = κδ``, where ``φ(x) = (1 − e^{−x})/x``
    (→ 1 as x → 0, evaluated by ``phi_series``), κ is the absorption (per world unit)
    and δ the step length (world units); all Dr.Jit ``Float`` of one value per lane."""
    x = kappa * delta
    phi, dphi = phi_series(m, x)
    return SimpleNamespace(delta=delta, x=x, w=delta * phi, dw=delta * delta * dphi,
                           att=dr.exp(-x))


def contribute(q, T, stp):
    """The step's colour ``T·q·w`` (RGB)."""
    return q * (T * stp.w)


def adjoint_terms(m, q, T, stp, dC, C_after, dTT):
    """``(∂L/∂q (Array3f), ∂L/∂κ)`` of one step (module docstring)."""
    g_q = dC * (T * stp.w)
    g_k = dr.dot(dC, q) * (T * stp.dw) - stp.delta * (dr.dot(dC, C_after) + dTT)
    return g_q, g_k


def tangent_terms(m, q, dq, dkappa, T, stp, dlogT):
    """The step's colour tangent and the tangent of log T behind it (module docstring)."""
    dc = T * (q * (dlogT * stp.w + stp.dw * dkappa) + dq * stp.w)
    return dc, dlogT - stp.delta * dkappa
