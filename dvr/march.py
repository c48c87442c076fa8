"""The emission–absorption marcher: one loop body for the primal, the replayed adjoint
and the forward (tangent) pass.

Implements ``docs/theory.md`` sections 2–6 with Dr.Jit arrays of a backend module ``m``
(``drjit.llvm.ad`` on the CPU, ``drjit.cuda.ad`` on a GPU). Per step i of length δ_i with
sample s_i (trilinear), κ_i = κ(s_i), q_i = q(s_i):

    C ← C + T · q_i · w_i,   w_i = (1 − e^{−κ_i δ_i})/κ_i,   T ← T · e^{−κ_i δ_i}

The reverse pass replays the ray front to back and keeps only running sums, so its memory
does not depend on the number of steps (path replay, Vicini et al. 2021).

Shapes: ``grid`` is a flat Float of nz·ny·nx s values (index ``(z·ny + y)·nx + x``);
``table`` is a flat Float of 4R values, row k = (q_r, q_g, q_b, κ) at knot k; rays are
Array3f origins/directions with Float ``t_start``, ``t_far``, ``xi`` (one per ray).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr

#: below this optical thickness of a step, φ and φ' use their Taylor series
SERIES_X = 0.5
#: φ(x) = Σ (−x)^n/(n+1)!, n = 0..8, and φ'(x) = Σ (−1)^n n x^(n−1)/(n+1)!, n = 1..8
PHI_COEFFS = (1.0, -1 / 2, 1 / 6, -1 / 24, 1 / 120, -1 / 720, 1 / 5040, -1 / 40320, 1 / 362880)
DPHI_COEFFS = (-1 / 2, 1 / 3, -1 / 8, 1 / 30, -1 / 144, 1 / 840, -1 / 5760, 1 / 45360)


@dataclass(frozen=True)
class MarchSettings:
    """Static parameters of a march (they select a compiled kernel).

    shape_xyz: voxels per axis (nx, ny, nz); spacing, origin: world units, x, y, z;
    step: world step Δ; knots: R; background: RGB radiance behind the volume;
    early_termination: stop when T < ε (0 disables); double: march in float64 (for
    finite-difference checks; float32 otherwise)."""

    shape_xyz: tuple
    spacing: tuple
    origin: tuple
    step: float
    knots: int
    background: tuple = (0.0, 0.0, 0.0)
    early_termination: float = 0.0
    double: bool = False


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


def trilinear_setup(m, p, st: MarchSettings):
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
    s = m.Float(0.0)
    for i, w in zip(idx, wts):
        s = dr.fma(w, dr.gather(m.Float, grid, i, active), s)
    return s


def tf_lookup(m, table, s, st: MarchSettings, active):
    """Knot segment ``k``, fraction ``f``, values (q, κ) and slopes ∂/∂s at s."""
    R = st.knots
    u = dr.clip(s, 0.0, 1.0) * float(R - 1)
    k = dr.minimum(m.UInt32(dr.floor(u)), R - 2)
    f = u - m.Float(k)
    lo = dr.gather(m.Array4f, table, k, active)
    hi = dr.gather(m.Array4f, table, k + 1, active)
    val = dr.fma(f, hi - lo, lo)
    slope = (hi - lo) * float(R - 1)
    return k, f, val, slope


class Ray:
    """Per-ray inputs of the marcher (Dr.Jit arrays of one backend)."""

    def __init__(self, o, d, t_start, t_far, xi):
        self.o, self.d, self.t_start, self.t_far, self.xi = o, d, t_start, t_far, xi


def step_geometry(m, ray: Ray, i, st: MarchSettings):
    """Boundaries ``b_i, b_{i+1}`` (theory §5.3), step length and sample point."""
    fi = m.Float(i)
    b0 = dr.select(i == 0, ray.t_start,
                   dr.minimum(dr.fma(fi - ray.xi, st.step, ray.t_start), ray.t_far))
    b1 = dr.minimum(dr.fma(fi + 1.0 - ray.xi, st.step, ray.t_start), ray.t_far)
    t = 0.5 * (b0 + b1)
    return b1, b1 - b0, dr.fma(ray.d, t, ray.o)


def alive(m, ray: Ray, i, T, st: MarchSettings):
    """Whether step ``i`` is taken: ``b_i < t_far`` (theory §5.3; for i = 0 this is the hit
    test ``t_start < t_far``) and, with early termination, ``T ≥ ε``."""
    b_i = dr.select(i == 0, ray.t_start,
                    dr.minimum(dr.fma(m.Float(i) - ray.xi, st.step, ray.t_start), ray.t_far))
    ok = b_i < ray.t_far
    if st.early_termination > 0:
        ok &= T >= st.early_termination
    return ok


def march(m, mode: str, grid, table, ray: Ray, st: MarchSettings, *,
          final=None, grad_out=None, grad_grid=None, grad_table=None,
          tangent_grid=None, tangent_table=None, max_iterations=None):
    """Run one front-to-back pass over every ray.

    mode "primal": returns ``(C: Array3f, T_end: Float)``.
    mode "backward": replays with ``final = (C_final, T_end)`` and
        ``grad_out = (δC: Array3f, δT_end: Float)``; scatter-adds ∂L/∂table into
        ``grad_table`` (Float 4R) and, when given, ∂L/∂grid into ``grad_grid``.
    mode "jacobian": replays with ``final`` and writes every ray's derivatives with
        respect to every knot into ``grad_table`` (Float N·R·5, see the body) with
        ``grad_out`` the ray index (UInt32).
    mode "forward": with tangents of grid/table (either may be None), returns
        ``(dC: Array3f, dlogT_end: Float)``, the directional derivative of C and of
        log T_end.
    ``max_iterations`` (primal only) lets Dr.Jit's own AD differentiate the loop, as the
    independent oracle of the replay (see ``render.render_rays_autodiff``).
    The loop is a symbolic ``dr.while_loop``; the TF table and grid are captured from
    this scope, not loop state (see NOTES: loop-state tables break AD bookkeeping).
    """
    i = m.UInt32(0)
    T = m.Float(1.0)
    C = m.Array3f(0.0)

    if mode == "primal":
        def body(i, C, T):
            active = alive(m, ray, i, T, st)
            _, delta, p = step_geometry(m, ray, i, st)
            idx, wts = trilinear_setup(m, p, st)
            s = gather_trilinear(m, grid, idx, wts, active)
            _, _, val, _ = tf_lookup(m, table, s, st, active)
            kappa = val.w
            phi, _ = phi_series(m, kappa * delta)
            C = dr.select(active, dr.fma(m.Array3f(val.x, val.y, val.z), T * delta * phi, C), C)
            T = dr.select(active, T * dr.exp(-kappa * delta), T)
            return i + 1, C, T

        i, C, T = dr.while_loop(
            state=(i, C, T), cond=lambda i, C, T: alive(m, ray, i, T, st), body=body,
            label="dvr_primal", max_iterations=max_iterations)
        return C, T

    if mode == "backward":
        C_final, T_end = final
        dC, dT = grad_out
        dTT = dT * T_end  # ∂L/∂T_end · T_end, the same for every step
        Cacc = m.Array3f(0.0)

        def body(i, Cacc, T):
            active = alive(m, ray, i, T, st)
            _, delta, p = step_geometry(m, ray, i, st)
            idx, wts = trilinear_setup(m, p, st)
            s = gather_trilinear(m, grid, idx, wts, active)
            k, f, val, slope = tf_lookup(m, table, s, st, active)
            q = m.Array3f(val.x, val.y, val.z)
            kappa = val.w
            x = kappa * delta
            phi, dphi = phi_series(m, x)
            w = delta * phi
            dw = delta * delta * dphi  # ∂w/∂κ
            contrib = q * (T * w)
            Cacc = Cacc + contrib
            C_after = C_final - Cacc
            g_q = dC * (T * w)  # ∂L/∂q_i per channel
            g_k = dr.dot(dC, q) * (T * dw) - delta * (dr.dot(dC, C_after) + dTT)
            g4 = m.Array4f(g_q.x, g_q.y, g_q.z, g_k)
            dr.scatter_add(grad_table, g4 * (1.0 - f), k, active)
            dr.scatter_add(grad_table, g4 * f, k + 1, active)
            if grad_grid is not None:
                g_s = dr.dot(g4, slope)
                for ci, wi in zip(idx, wts):
                    dr.scatter_add(grad_grid, g_s * wi, ci, active)
            T = dr.select(active, T * dr.exp(-x), T)
            return i + 1, Cacc, T

        dr.while_loop(state=(i, Cacc, T), cond=lambda i, c, T: alive(m, ray, i, T, st),
                      body=body, label="dvr_adjoint")
        return None

    if mode == "forward":
        dCt = m.Array3f(0.0)
        dlogT = m.Float(0.0)

        def body(i, C, T, dCt, dlogT):
            active = alive(m, ray, i, T, st)
            _, delta, p = step_geometry(m, ray, i, st)
            idx, wts = trilinear_setup(m, p, st)
            s = gather_trilinear(m, grid, idx, wts, active)
            k, f, val, slope = tf_lookup(m, table, s, st, active)
            dval = m.Array4f(0.0)
            if tangent_table is not None:
                lo = dr.gather(m.Array4f, tangent_table, k, active)
                hi = dr.gather(m.Array4f, tangent_table, k + 1, active)
                dval = dr.fma(f, hi - lo, lo)
            if tangent_grid is not None:
                ds = gather_trilinear(m, tangent_grid, idx, wts, active)
                dval = dr.fma(slope, ds, dval)
            q = m.Array3f(val.x, val.y, val.z)
            dq = m.Array3f(dval.x, dval.y, dval.z)
            kappa, dkappa = val.w, dval.w
            x = kappa * delta
            phi, dphi = phi_series(m, x)
            w = delta * phi
            dw = delta * delta * dphi
            dc = T * (q * (dlogT * w + dw * dkappa) + dq * w)
            dCt = dr.select(active, dCt + dc, dCt)
            C = dr.select(active, dr.fma(q, T * w, C), C)
            dlogT = dr.select(active, dlogT - delta * dkappa, dlogT)
            T = dr.select(active, T * dr.exp(-x), T)
            return i + 1, C, T, dCt, dlogT

        out = dr.while_loop(state=(i, C, T, dCt, dlogT),
                            cond=lambda i, C, T, *_: alive(m, ray, i, T, st), body=body,
                            label="dvr_forward")
        return out[3], out[4]

    if mode == "jacobian":
        # Per ray r and knot k: jac[(r·R + k)·5 + 0] = ∂RGB_c/∂q_{k,c} (the same for every
        # channel c), jac[... + 1 + c] = ∂out_c/∂κ_k for c = R, G, B, A.
        C_final, T_end = final
        jac, ray_index = grad_table, grad_out
        R = st.knots
        bg = m.Array3f(*st.background)
        tail = C_final + bg * T_end  # C_after + T_end·bg, before subtracting C through i
        Cacc = m.Array3f(0.0)

        def body(i, Cacc, T):
            active = alive(m, ray, i, T, st)
            _, delta, p = step_geometry(m, ray, i, st)
            idx, wts = trilinear_setup(m, p, st)
            s = gather_trilinear(m, grid, idx, wts, active)
            k, f, val, _ = tf_lookup(m, table, s, st, active)
            q = m.Array3f(val.x, val.y, val.z)
            x = val.w * delta
            phi, dphi = phi_series(m, x)
            w = delta * phi
            Cacc = Cacc + q * (T * w)
            g_k = q * (T * delta * delta * dphi) - delta * (tail - Cacc)
            g5 = [T * w, g_k.x, g_k.y, g_k.z, delta * T_end]
            base0 = (ray_index * R + k) * 5
            for j, gj in enumerate(g5):
                dr.scatter_add(jac, gj * (1.0 - f), base0 + j, active)
                dr.scatter_add(jac, gj * f, base0 + 5 + j, active)
            T = dr.select(active, T * dr.exp(-x), T)
            return i + 1, Cacc, T

        dr.while_loop(state=(i, Cacc, T), cond=lambda i, c, T: alive(m, ray, i, T, st),
                      body=body, label="dvr_jacobian")
        return None

    raise ValueError(f"march(): parameter 'mode' got {mode!r}; valid: 'primal', 'backward', "
                     "'forward', 'jacobian'")
