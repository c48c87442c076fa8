"""Pre-integrated transfer functions (Engel, Kraus & Ertl 2001).

A ray step of length Δ between samples ``s_f`` (front) and ``s_b`` (back) is treated as a
segment along which s is *linear*; its colour and optical depth under the
emission–absorption model (``docs/theory.md`` §1, §5) depend only on ``(s_f, s_b, Δ)``:

    C(s_f, s_b) = ∫_0^Δ q(s(t)) e^{−∫_0^t κ(s(t')) dt'} dt,   τ(s_f, s_b) = ∫_0^Δ κ(s(t)) dt,
    s(t) = s_f + (s_b − s_f)·t/Δ,   opacity α = 1 − e^{−τ}.

The table holds these for ``s_f, s_b`` on ``n`` uniform nodes ``a/(n − 1)``; it is computed
by **numerical integration of the EA model along the segment** (``samples`` midpoint
sub-steps of length Δ/samples, each composited exactly as a constant step:
``C += T·q_j·w(κ_j, Δ/samples)``, ``T ·= e^{−κ_j Δ/samples}``), not by the approximate
formula that ignores self-attenuation inside the segment. Sharp transfer functions then
cost no extra ray steps: the table integrates across every TF feature that s sweeps within
a step.

The ``preintegrated`` render mode (:func:`render_preintegrated_rays`) samples s at the
marcher's step *boundaries* ``b_i`` (``docs/theory.md`` §5.3, the same steps as the EA
marcher; EA samples their midpoints) and composites front to back
``C ← C + T·C_i``, ``T ← T·e^{−τ_i}`` with ``(C_i, τ_i)`` read from the table by bilinear
interpolation in ``(s_f, s_b)``. The first step (shortened by jitter) and the last step
(shortened to end at the exit) have length ≠ Δ; they are integrated directly with the same
sub-step rule, so the table is only ever read for full steps.

Derivatives. The table is a differentiable function of the TF knots (C is linear in q,
smooth in κ; τ is linear in κ): :class:`PreintTableOp` computes it and its replayed adjoint
(the EA adjoint of ``docs/theory.md`` §6 along each table segment), and
:class:`PreintRenderOp` gives ∂L/∂table (bilinear weights) plus ∂L/∂knots of the two
directly integrated steps. Dr.Jit's AD chains the two, so ``dr.backward`` of an image loss
reaches ``emission``/``absorption``. Reverse mode only; the s grid is not differentiated.

Example (one knot segment, constant κ = 1, q = 1, Δ = 1): every entry has τ = 1 and
C = 1 − e^{−1} = 0.632 (the exact integral of a constant segment).
"""

from __future__ import annotations

from types import SimpleNamespace

import drjit as dr
import numpy as np

from .errors import bad
from .march import Ray, phi_series, tf_lookup
from .render import (Rays, compose_rgba, make_settings, pack_table, render, split_grad_out,
                     split_views, types)
from .shading import sample
from .transfer import TransferFunction
from .volume import Volume

#: default number of midpoint sub-steps per segment
SAMPLES = 64


def default_resolution(knots: int) -> int:
    """Table nodes per axis: 4 per knot interval plus one (a TF knot falls on every 4th
    node), kept within [65, 513]."""
    return int(min(513, max(65, 4 * (int(knots) - 1) + 1)))


# ---------------------------------------------------------------------------------------
# one linear-s segment, integrated with `n_sub` midpoint sub-steps
# ---------------------------------------------------------------------------------------
def segment_march(m, mode, table, s_f, s_b, length, n_sub: int, knots: int, active, *,
                  final=None, grad_out=None, grad_table=None, tangent_table=None):
    """EA along segments of length ``length`` with s linear from ``s_f`` to ``s_b``.

    mode "primal": returns ``(C: Array3f, tau: Float)``.
    mode "backward": ``final = C`` (the primal colour), ``grad_out = (gC: Array3f,
        gτ: Float)``; scatter-adds ∂L/∂table into ``grad_table`` (Float 4R).
    mode "forward": ``tangent_table`` (Float 4R) → ``(dC: Array3f, dτ: Float)``.
    The sub-step rule is the marcher's (theory §5.4) with δ = length/n_sub.
    """
    kn = SimpleNamespace(knots=int(knots))
    d = length * (1.0 / n_sub)
    ds = (s_b - s_f) * (1.0 / n_sub)
    j = m.UInt32(0)
    act = m.Bool(active)

    def lookup(j, a):
        s = dr.fma(m.Float(j) + 0.5, ds, s_f)
        return tf_lookup(m, table, s, kn, a)

    if mode == "primal":
        def body(j, C, T, tau, a):
            _, _, val, _ = lookup(j, a)
            x = val.w * d
            phi, _ = phi_series(m, x)
            C = dr.select(a, dr.fma(m.Array3f(val.x, val.y, val.z), T * d * phi, C), C)
            T = dr.select(a, T * dr.exp(-x), T)
            tau = dr.select(a, tau + x, tau)  # τ = Σ κ_j d, summed (no log of T)
            j = j + 1
            return j, C, T, tau, a & (j < n_sub)

        _, C, _, tau, _ = dr.while_loop(
            state=(j, m.Array3f(0.0), m.Float(1.0), m.Float(0.0), act),
            cond=lambda *s: s[-1], body=body, label="dvr_preint_seg")
        return C, tau

    if mode == "backward":
        gC, gtau = grad_out
        C_seg = final

        def body(j, Cacc, T, a):
            k, f, val, _ = lookup(j, a)
            q = m.Array3f(val.x, val.y, val.z)
            x = val.w * d
            phi, dphi = phi_series(m, x)
            w = d * phi
            dw = d * d * dphi
            Cacc = Cacc + q * (T * w)
            C_after = C_seg - Cacc
            g_q = gC * (T * w)
            g_k = dr.dot(gC, q) * (T * dw) - d * dr.dot(gC, C_after) + d * gtau
            g4 = m.Array4f(g_q.x, g_q.y, g_q.z, g_k)
            dr.scatter_add(grad_table, g4 * (1.0 - f), k, a)
            dr.scatter_add(grad_table, g4 * f, k + 1, a)
            T = dr.select(a, T * dr.exp(-x), T)
            j = j + 1
            return j, Cacc, T, a & (j < n_sub)

        dr.while_loop(state=(j, m.Array3f(0.0), m.Float(1.0), act),
                      cond=lambda j, c, T, a: a, body=body, label="dvr_preint_seg_adj")
        return None

    if mode == "forward":
        def body(j, C, T, dC, dlogT, a):
            k, f, val, _ = lookup(j, a)
            lo = dr.gather(m.Array4f, tangent_table, k, a)
            hi = dr.gather(m.Array4f, tangent_table, k + 1, a)
            dval = dr.fma(f, hi - lo, lo)
            q = m.Array3f(val.x, val.y, val.z)
            dq = m.Array3f(dval.x, dval.y, dval.z)
            x = val.w * d
            phi, dphi = phi_series(m, x)
            w = d * phi
            dw = d * d * dphi
            dC = dr.select(a, dC + T * (q * (dlogT * w + dw * dval.w) + dq * w), dC)
            C = dr.select(a, dr.fma(q, T * w, C), C)
            dlogT = dr.select(a, dlogT - d * dval.w, dlogT)
            T = dr.select(a, T * dr.exp(-x), T)
            j = j + 1
            return j, C, T, dC, dlogT, a & (j < n_sub)

        out = dr.while_loop(state=(j, m.Array3f(0.0), m.Float(1.0), m.Array3f(0.0),
                                   m.Float(0.0), act),
                            cond=lambda *s: s[-1], body=body, label="dvr_preint_seg_fwd")
        return out[3], -out[4]

    raise ValueError(f"segment_march(): parameter 'mode' got {mode!r}; "
                     "valid: 'primal', 'backward', 'forward'")


# ---------------------------------------------------------------------------------------
# the table as a differentiable function of the knots
# ---------------------------------------------------------------------------------------
class PreintTableOp(dr.CustomOp):
    """Primal: the (n·n·4) table ``(C_r, C_g, C_b, τ)`` at ``(s_f = a/(n−1), s_b = b/(n−1))``,
    flat index ``(a·n + b)·4 + c``; backward/forward: the segment adjoint/tangent."""

    def eval(self, table, n, delta, n_sub, knots, double):
        self.m = m = types(double)
        self.table, self.n, self.delta, self.n_sub, self.knots = table, n, delta, n_sub, knots
        idx = dr.arange(m.UInt32, n * n)
        self.s_f = m.Float(idx // n) * (1.0 / (n - 1))
        self.s_b = m.Float(idx % n) * (1.0 / (n - 1))
        self.L = dr.full(m.Float, delta, n * n)
        C, tau = segment_march(m, "primal", table, self.s_f, self.s_b, self.L, n_sub, knots,
                               m.Bool(True))
        dr.eval(C, tau)
        self.C = C
        out = dr.zeros(m.Float, 4 * n * n)
        dr.scatter(out, m.Array4f(C.x, C.y, C.z, tau), idx)
        return out

    def backward(self):
        m = self.m
        g = dr.gather(m.Array4f, self.grad_out(), dr.arange(m.UInt32, self.n * self.n))
        grad_table = dr.zeros(m.Float, dr.width(self.table))
        segment_march(m, "backward", self.table, self.s_f, self.s_b, self.L, self.n_sub,
                      self.knots, m.Bool(True), final=self.C,
                      grad_out=(m.Array3f(g.x, g.y, g.z), g.w), grad_table=grad_table)
        self.set_grad_in("table", grad_table)

    def forward(self):
        m = self.m
        dC, dtau = segment_march(m, "forward", self.table, self.s_f, self.s_b, self.L,
                                 self.n_sub, self.knots, m.Bool(True),
                                 tangent_table=self.grad_in("table"))
        out = dr.zeros(m.Float, 4 * self.n * self.n)
        dr.scatter(out, m.Array4f(dC.x, dC.y, dC.z, dtau), dr.arange(m.UInt32, self.n * self.n))
        self.set_grad_out(out)

    def name(self):
        return "dvr_preint_table"


def preintegration_table_dr(table, knots: int, delta: float, *, resolution: int | None = None,
                            samples: int = SAMPLES, double: bool = False):
    """Differentiable table (Float, n·n·4) from the packed TF ``table`` (Float 4R)."""
    n = default_resolution(knots) if resolution is None else int(resolution)
    if n < 2:
        raise bad("preintegration_table", "resolution", resolution, "an integer >= 2 (or None)")
    if int(samples) < 1:
        raise bad("preintegration_table", "samples", samples, "an integer >= 1")
    if not (np.isfinite(delta) and delta > 0):
        raise bad("preintegration_table", "delta", delta, "a segment length > 0 (world units)")
    return dr.custom(PreintTableOp, table, n, float(delta), int(samples), int(knots), bool(double))


def preintegrate(tf: TransferFunction, delta: float, *, resolution: int | None = None,
                 samples: int = SAMPLES) -> np.ndarray:
    """The pre-integration table of ``tf`` for segments of length ``delta`` (world units):
    float64 ``(n, n, 4)``, entry ``[a, b]`` for ``s_f = a/(n−1)``, ``s_b = b/(n−1)`` holds
    the segment's colour ``(C_r, C_g, C_b)`` (radiance, opacity-weighted) and opacity
    ``α = 1 − e^{−τ}``. Computed in float64."""
    if not isinstance(tf, TransferFunction):
        raise bad("preintegrate", "tf", tf, "a dvr.TransferFunction")
    m = types(True)
    with dr.suspend_grad():
        t = pack_table(m, m.Float(tf.emission.ravel()), m.Float(tf.absorption))
        flat = preintegration_table_dr(t, tf.knots, delta, resolution=resolution,
                                       samples=samples, double=True).numpy()
    n = int(round(np.sqrt(flat.size // 4)))
    tab = flat.reshape(n, n, 4).copy()
    tab[..., 3] = -np.expm1(-tab[..., 3])
    return tab


# ---------------------------------------------------------------------------------------
# the render mode
# ---------------------------------------------------------------------------------------
def _bilinear(m, n, s_f, s_b):
    uf = dr.clip(s_f, 0.0, 1.0) * float(n - 1)
    ub = dr.clip(s_b, 0.0, 1.0) * float(n - 1)
    a0 = dr.minimum(m.UInt32(dr.floor(uf)), n - 2)
    b0 = dr.minimum(m.UInt32(dr.floor(ub)), n - 2)
    fa = uf - m.Float(a0)
    fb = ub - m.Float(b0)
    base = a0 * n + b0
    return (base, base + 1, base + n, base + n + 1), \
        ((1.0 - fa) * (1.0 - fb), (1.0 - fa) * fb, fa * (1.0 - fb), fa * fb)


def _table_lookup(m, pre, n, s_f, s_b, active):
    idx, wts = _bilinear(m, n, s_f, s_b)
    v = m.Array4f(0.0)
    for i, w in zip(idx, wts):
        v = dr.fma(dr.gather(m.Array4f, pre, i, active), w, v)
    return v, idx, wts


def _boundary(m, ray: Ray, i, delta):
    """``b_i = min(t_start + (i − ξ)Δ, t_far)`` (b_0 = t_start), theory §5.3."""
    return dr.minimum(dr.fma(m.Float(i) - ray.xi, delta, ray.t_start), ray.t_far)


def _point(ray, t):
    return dr.fma(ray.d, t, ray.o)


def march_preintegrated(m, mode, grid, pre, n, table, ray: Ray, st, n_sub, *,
                        final=None, grad_out=None, grad_pre=None, grad_table=None):
    """Front-to-back pass over segments between step boundaries.

    mode "primal": ``(C: Array3f, T_end: Float)``. mode "backward": replay with
    ``final = (C, T_end)``, ``grad_out = (δC, δT_end)``; scatter-adds into ``grad_pre``
    (bilinear weights of each full step) and ``grad_table`` (first and last step)."""
    R = st.knots
    hit = ray.t_far > ray.t_start
    D = st.step
    b0 = ray.t_start
    b1 = dr.minimum(dr.fma(1.0 - ray.xi, D, ray.t_start), ray.t_far)
    s0 = sample(m, grid, _point(ray, b0), st, hit)
    s1 = sample(m, grid, _point(ray, b1), st, hit)
    more = hit & (b1 < ray.t_far)
    backward = mode == "backward"
    if backward:
        C_final, T_end = final
        dC, dT = grad_out
        dTT = dT * T_end

    # step 0 (length (1 − ξ)Δ, or the whole ray)
    C0, tau0 = segment_march(m, "primal", table, s0, s1, b1 - b0, n_sub, R, hit)
    T = dr.select(hit, dr.exp(-tau0), 1.0)
    C = dr.select(hit, C0, m.Array3f(0.0))
    if backward:
        segment_march(m, "backward", table, s0, s1, b1 - b0, n_sub, R, hit, final=C0,
                      grad_out=(dC, -(dr.dot(dC, C_final - C0) + dTT)), grad_table=grad_table)

    # full steps i = 1, 2, …: [b_i, b_{i+1}] with b_{i+1} < t_far
    def full(i):
        return dr.fma(m.Float(i) + 1.0 - ray.xi, D, ray.t_start) < ray.t_far

    i = m.UInt32(1)

    def body(i, s_prev, C, T, a):
        b_next = _boundary(m, ray, i + 1, D)
        s_next = sample(m, grid, _point(ray, b_next), st, a)
        v, idx, wts = _table_lookup(m, pre, n, s_prev, s_next, a)
        Cs = m.Array3f(v.x, v.y, v.z)
        if backward:
            Cn = C + T * Cs
            g_C = dC * T
            g_tau = -(dr.dot(dC, C_final - Cn) + dTT)
            g4 = m.Array4f(g_C.x, g_C.y, g_C.z, g_tau)
            for ci, wi in zip(idx, wts):
                dr.scatter_add(grad_pre, g4 * wi, ci, a)
        C = dr.select(a, dr.fma(Cs, T, C), C)
        T = dr.select(a, T * dr.exp(-v.w), T)
        s_prev = dr.select(a, s_next, s_prev)
        i = dr.select(a, i + 1, i)
        return i, s_prev, C, T, a & full(i)

    i, s_prev, C, T, _ = dr.while_loop(
        state=(i, s1, C, T, more & full(i)), cond=lambda *s: s[-1], body=body,
        label="dvr_preint_march_adj" if backward else "dvr_preint_march")

    # the last step [b_i, t_far], shorter than Δ
    b_last = _boundary(m, ray, i, D)
    s_end = sample(m, grid, _point(ray, ray.t_far), st, more)
    CL, tauL = segment_march(m, "primal", table, s_prev, s_end, ray.t_far - b_last, n_sub, R,
                             more)
    if backward:
        Cn = C + T * CL
        segment_march(m, "backward", table, s_prev, s_end, ray.t_far - b_last, n_sub, R, more,
                      final=CL, grad_out=(dC * T, -(dr.dot(dC, C_final - Cn) + dTT)),
                      grad_table=grad_table)
        return None
    C = dr.select(more, dr.fma(CL, T, C), C)
    T = dr.select(more, T * dr.exp(-tauL), T)
    return C, T


class PreintRenderOp(dr.CustomOp):
    """RGBA per ray of the pre-integrated EA model; reverse mode via replay."""

    def eval(self, pre, table, grid, n, ray, st, n_sub):
        self.m = m = types(st.double)
        self.pre, self.table, self.grid, self.n = pre, table, grid, n
        self.ray, self.st, self.n_sub = ray, st, n_sub
        C, T = march_preintegrated(m, "primal", grid, pre, n, table, ray, st, n_sub)
        dr.eval(C, T)
        self.C, self.T = C, T
        return compose_rgba(m, C, T, st.background)

    def backward(self):
        m = self.m
        dC, dT = split_grad_out(m, self.grad_out(), self.st.background)
        grad_pre = dr.zeros(m.Float, dr.width(self.pre))
        grad_table = dr.zeros(m.Float, dr.width(self.table))
        march_preintegrated(m, "backward", self.grid, self.pre, self.n, self.table, self.ray,
                            self.st, self.n_sub, final=(self.C, self.T), grad_out=(dC, dT),
                            grad_pre=grad_pre, grad_table=grad_table)
        self.set_grad_in("pre", grad_pre)
        self.set_grad_in("table", grad_table)

    def forward(self):
        raise NotImplementedError(
            "PreintRenderOp doesn't support forward-mode differentiation: use reverse mode "
            "(dr.backward) for the pre-integrated renderer")

    def name(self):
        return "dvr_preint_render"


def render_preintegrated_rays(grid, emission, absorption, rays: Rays, st, *,
                              resolution: int | None = None, samples: int = SAMPLES):
    """Differentiable (reverse mode, w.r.t. ``emission`` Float 3R and ``absorption``
    Float R) RGBA per ray (Array4f) of the pre-integrated EA model; ``grid`` is the s grid
    (not differentiated). ``st`` from :func:`dvr.make_settings`; the table is built for
    ``Δ = st.step``."""
    m = types(st.double)
    R = st.knots
    table = pack_table(m, emission, absorption)
    n = default_resolution(R) if resolution is None else int(resolution)
    pre = preintegration_table_dr(table, R, st.step, resolution=n, samples=samples,
                                  double=st.double)
    return dr.custom(PreintRenderOp, pre, table, dr.detach(grid), n, rays.drjit(m), st,
                     int(samples))


def render_preintegrated(volume: Volume, tf: TransferFunction, cameras, *, step: float = 0.5,
                         background=(0.0, 0.0, 0.0), jitter_seed: int | None = None,
                         resolution: int | None = None, samples: int = SAMPLES) -> list:
    """Images (list of float32 ``(H, W, 4)``) of the pre-integrated EA model."""
    cams = list(cameras)
    m = types()
    rays = Rays.from_cameras(cams, volume, jitter_seed)
    st = make_settings(volume, tf.knots, step, background)
    with dr.suspend_grad():
        out = render_preintegrated_rays(m.Float(volume.normalized().ravel()),
                                        m.Float(tf.emission.ravel().astype(np.float32)),
                                        m.Float(tf.absorption.astype(np.float32)), rays, st,
                                        resolution=resolution, samples=samples)
    return split_views(np.stack([out.x.numpy(), out.y.numpy(), out.z.numpy(), out.w.numpy()], 1), cams)


# ---------------------------------------------------------------------------------------
# the figure data: error against steps, plain vs pre-integrated
# ---------------------------------------------------------------------------------------
def error_curve(volume: Volume | None = None, tf: TransferFunction | None = None, camera=None, *,
                steps=(4, 2, 1, 0.5, 0.25, 0.125), reference_step: float = 1 / 64,
                resolution: int | None = None, samples: int = SAMPLES) -> dict:
    """RMSE (RGB) against EA at ``reference_step`` of plain EA and of the pre-integrated
    mode for each step fraction in ``steps``. Defaults: the 24³ blob, :func:`sharp_transfer`
    and a 32² orthographic view. Returns ``{"step", "steps_per_ray" (box edge / Δ),
    "plain", "preintegrated", "seconds_plain", "seconds_preintegrated"}`` (lists)."""
    import time

    from .modes import blob_volume, ortho_view, rmse, sharp_transfer

    volume = blob_volume() if volume is None else volume
    tf = sharp_transfer() if tf is None else tf
    camera = ortho_view(volume) if camera is None else camera
    ref = render(volume, tf, [camera], step=reference_step)[0]
    out = {"step": [], "steps_per_ray": [], "plain": [], "preintegrated": [],
           "seconds_plain": [], "seconds_preintegrated": []}
    edge = float(np.max(volume.box_max - volume.box_min))
    for s in steps:
        t0 = time.perf_counter()
        a = render(volume, tf, [camera], step=s)[0]
        t1 = time.perf_counter()
        b = render_preintegrated(volume, tf, [camera], step=s, resolution=resolution,
                                 samples=samples)[0]
        t2 = time.perf_counter()
        out["step"].append(float(s))
        out["steps_per_ray"].append(edge / volume.step_length(s))
        out["plain"].append(rmse(a, ref))
        out["preintegrated"].append(rmse(b, ref))
        out["seconds_plain"].append(t1 - t0)
        out["seconds_preintegrated"].append(t2 - t1)
    return out


def steps_for_error(curve: dict, key: str, target: float) -> float:
    """Fewest steps per ray in ``curve`` whose error (``key``: "plain" or
    "preintegrated") is ≤ ``target`` (log-linear interpolation between the measured
    points; inf if none reaches it)."""
    n = np.asarray(curve["steps_per_ray"], dtype=np.float64)
    e = np.asarray(curve[key], dtype=np.float64)
    order = np.argsort(n)
    n, e = n[order], e[order]
    ok = np.nonzero(e <= target)[0]
    if ok.size == 0:
        return float("inf")
    j = ok[0]
    if j == 0:
        return float(n[0])
    # between (n[j-1], e[j-1] > target) and (n[j], e[j] <= target), in log-log
    t = (np.log(e[j - 1]) - np.log(target)) / (np.log(e[j - 1]) - np.log(e[j]))
    return float(np.exp(np.log(n[j - 1]) + t * (np.log(n[j]) - np.log(n[j - 1]))))
