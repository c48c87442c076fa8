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

The ``preintegrated`` render mode ([`render_preintegrated_rays`][dvr.modes.preintegration.render_preintegrated_rays]) samples s at the
marcher's step *boundaries* ``b_i`` (``docs/theory.md`` §5.3, the same steps as the EA
marcher; EA samples their midpoints) and composites front to back
``C ← C + T·C_i``, ``T ← T·e^{−τ_i}`` with ``(C_i, τ_i)`` read from the table by bilinear
interpolation in ``(s_f, s_b)``. The first step (shortened by jitter) and the last step
(shortened to end at the exit) have length ≠ Δ; they are integrated directly with the same
sub-step rule, so the table is only ever read for full steps.

Derivatives. The table is a differentiable function of the TF knots (C is linear in q,
smooth in κ; τ is linear in κ): [`PreintTableOp`][dvr.modes.preintegration.PreintTableOp] computes it and its replayed adjoint
(the EA adjoint of ``docs/theory.md`` §6 along each table segment), and
[`PreintRenderOp`][dvr.modes.preintegration.PreintRenderOp] gives ∂L/∂table (bilinear weights) plus ∂L/∂knots of the two
directly integrated steps. Dr.Jit's AD chains the two, so ``dr.backward`` of an image loss
reaches ``emission``/``absorption``. Reverse mode only; the s grid is not differentiated.

Example (one knot segment, constant κ = 1, q = 1, Δ = 1): every entry has τ = 1 and
C = 1 − e^{−1} = 0.632 (the exact integral of a constant segment).
"""

from __future__ import annotations

import time

import drjit as dr
import numpy as np

from ..analytic import blob_volume, ortho_view, sharp_transfer
from ..errors import bad
from ..march import (MarchSettings, Ray, Segments, VolumeRays, adjoint, device_floats, device_grid,
                     device_rays, pack_table, primal, rgba_numpy, sample_s, tangent, types)
from ..model import Rays, TransferFunction, Volume
from ..render import (cameras_list, compose_rgba, render, resolve_settings, split_grad_out,
                      split_views)

#: default number of midpoint sub-steps per segment
SAMPLES = 64


def default_resolution(knots: int) -> int:
    """Table nodes per axis: 4 per knot interval plus one (a TF knot falls on every 4th
    node), kept within [65, 513]."""
    return int(min(513, max(65, 4 * (int(knots) - 1) + 1)))


# ---------------------------------------------------------------------------------------
# one linear-s segment, integrated with `n_sub` midpoint sub-steps (the EA passes)
# ---------------------------------------------------------------------------------------
def segment_primal(m, table, s_f, s_b, length, n_sub: int, knots: int, active):
    """``(C: Array3f, τ: Float)`` of EA along segments of length ``length`` with s linear
    from ``s_f`` to ``s_b`` (τ = Σ κ_j δ summed, not −log T). The sub-step rule is the
    marcher's (theory §5.4) with δ = length/n_sub."""
    C, _, tau = primal(m, Segments(m, s_f, s_b, length, n_sub, active), table, knots,
                       with_tau=True)
    return C, tau


def segment_adjoint(m, table, s_f, s_b, length, n_sub: int, knots: int, active, C_seg,
                    gC, gtau, grad_table):
    """Scatter-add ∂L/∂table (Float 4R) for ``gC = ∂L/∂C``, ``gtau = ∂L/∂τ`` and the
    primal colour ``C_seg`` of the segments (``(∂L/∂T)·T = −∂L/∂τ``)."""
    adjoint(m, Segments(m, s_f, s_b, length, n_sub, active), table, knots, C_seg, gC, -gtau,
            grad_table)


def segment_tangent(m, table, s_f, s_b, length, n_sub: int, knots: int, active, tangent_table):
    """``(dC: Array3f, dτ: Float)`` along a tangent of the table (Float 4R)."""
    dC, dlogT = tangent(m, Segments(m, s_f, s_b, length, n_sub, active), table, knots,
                        tangent_table=tangent_table)
    return dC, -dlogT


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
        C, tau = segment_primal(m, table, self.s_f, self.s_b, self.L, n_sub, knots, True)
        dr.eval(C, tau)
        self.C = C
        out = dr.zeros(m.Float, 4 * n * n)
        dr.scatter(out, m.Array4f(C.x, C.y, C.z, tau), idx)
        return out

    def backward(self):
        m = self.m
        g = dr.gather(m.Array4f, self.grad_out(), dr.arange(m.UInt32, self.n * self.n))
        grad_table = dr.zeros(m.Float, dr.width(self.table))
        segment_adjoint(m, self.table, self.s_f, self.s_b, self.L, self.n_sub, self.knots, True,
                        self.C, m.Array3f(g.x, g.y, g.z), g.w, grad_table)
        self.set_grad_in("table", grad_table)

    def forward(self):
        m = self.m
        dC, dtau = segment_tangent(m, self.table, self.s_f, self.s_b, self.L, self.n_sub,
                                   self.knots, True, self.grad_in("table"))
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


def _point(ray, t):
    return dr.fma(ray.d, t, ray.o)


def march_preintegrated(m, mode, grid, pre, n, table, ray: Ray, st, n_sub, *,
                        final=None, grad_out=None, grad_pre=None, grad_table=None):
    """Front-to-back pass over segments between step boundaries.

    mode "primal": ``(C: Array3f, T_end: Float)``. mode "backward": replay with
    ``final = (C, T_end)``, ``grad_out = (δC, δT_end)``; scatter-adds into ``grad_pre``
    (bilinear weights of each full step) and ``grad_table`` (first and last step)."""
    R = st.knots
    path = VolumeRays(m, grid, ray, st)
    hit = ray.t_far > ray.t_start
    D = st.step
    b0 = ray.t_start
    b1 = path.boundary(m.UInt32(1))
    s0 = sample_s(m, grid, _point(ray, b0), st, hit)
    s1 = sample_s(m, grid, _point(ray, b1), st, hit)
    more = hit & (b1 < ray.t_far)
    backward = mode == "backward"
    if backward:
        C_final, T_end = final
        dC, dT = grad_out
        dTT = dT * T_end

    # step 0 (length (1 − ξ)Δ, or the whole ray)
    C0, tau0 = segment_primal(m, table, s0, s1, b1 - b0, n_sub, R, hit)
    T = dr.select(hit, dr.exp(-tau0), 1.0)
    C = dr.select(hit, C0, m.Array3f(0.0))
    if backward:
        segment_adjoint(m, table, s0, s1, b1 - b0, n_sub, R, hit, C0, dC,
                        -(dr.dot(dC, C_final - C0) + dTT), grad_table)

    # full steps i = 1, 2, …: [b_i, b_{i+1}] with b_{i+1} < t_far
    def full(i):
        return dr.fma(m.Float(i) + 1.0 - ray.xi, D, ray.t_start) < ray.t_far

    i = m.UInt32(1)

    def body(i, s_prev, C, T, a):
        s_next = sample_s(m, grid, _point(ray, path.boundary(i + 1)), st, a)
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
    b_last = path.boundary(i)
    s_end = sample_s(m, grid, _point(ray, ray.t_far), st, more)
    CL, tauL = segment_primal(m, table, s_prev, s_end, ray.t_far - b_last, n_sub, R, more)
    if backward:
        Cn = C + T * CL
        segment_adjoint(m, table, s_prev, s_end, ray.t_far - b_last, n_sub, R, more, CL, dC * T,
                        -(dr.dot(dC, C_final - Cn) + dTT), grad_table)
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


def render_preintegrated_rays(volume: Volume, emission, absorption, rays: Rays, settings=None,
                              *, resolution: int | None = None, samples: int = SAMPLES):
    """Differentiable (reverse mode, w.r.t. ``emission`` Float 3R and ``absorption``
    Float R) RGBA per ray (Array4f) of the pre-integrated EA model; the volume's s grid is
    not differentiated. The table is built for the world step ``Δ`` of ``settings``."""
    s = resolve_settings("render_preintegrated_rays", settings)
    m = types(s.double)
    q, k = device_floats(m, emission), device_floats(m, absorption)
    R = dr.width(k)
    st = MarchSettings.of(volume, R, s)
    table = pack_table(m, q, k)
    n = default_resolution(R) if resolution is None else int(resolution)
    pre = preintegration_table_dr(table, R, st.step, resolution=n, samples=samples,
                                  double=st.double)
    return dr.custom(PreintRenderOp, pre, table, device_grid(volume, m), n,
                     device_rays(rays, m), st, int(samples))


def render_preintegrated(volume: Volume, tf: TransferFunction, cameras, settings=None, *,
                         resolution: int | None = None, samples: int = SAMPLES,
                         **overrides) -> list:
    """Images (list of float32 ``(H, W, 4)``) of the pre-integrated EA model."""
    cams, _ = cameras_list("render_preintegrated", cameras)
    s = resolve_settings("render_preintegrated", settings, **overrides)
    rays = Rays.for_settings(cams, volume, s)
    with dr.suspend_grad():
        out = render_preintegrated_rays(volume, tf.emission, tf.absorption, rays, s,
                                        resolution=resolution, samples=samples)
    return split_views(rgba_numpy(out), cams)


# ---------------------------------------------------------------------------------------
# the figure data: error against steps, plain vs pre-integrated
# ---------------------------------------------------------------------------------------
def error_curve(volume: Volume | None = None, tf: TransferFunction | None = None, camera=None, *,
                steps=(4, 2, 1, 0.5, 0.25, 0.125), reference_step: float = 1 / 64,
                resolution: int | None = None, samples: int = SAMPLES) -> dict:
    """RMSE (RGB) against EA at ``reference_step`` of plain EA and of the pre-integrated
    mode for each step fraction in ``steps``. Defaults: the 24³ blob, [`sharp_transfer`][dvr.analytic.sharp_transfer]
    and a 32² orthographic view. Returns ``{"step", "steps_per_ray" (box edge / Δ),
    "plain", "preintegrated", "seconds_plain", "seconds_preintegrated"}`` (lists)."""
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
        out["plain"].append(_rmse(a, ref))
        out["preintegrated"].append(_rmse(b, ref))
        out["seconds_plain"].append(t1 - t0)
        out["seconds_preintegrated"].append(t2 - t1)
    return out


def _rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a)[..., :3] - np.asarray(b)[..., :3]) ** 2)))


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
