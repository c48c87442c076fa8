"""Differentiable rendering: the marcher wrapped as a ``dr.CustomOp`` and the NumPy-level
``render()``.

``render_rays(grid, emission, absorption, rays, settings)`` returns RGBA per ray and is
differentiable (reverse and forward mode) with respect to the s grid (Float, nz·ny·nx),
the emission knots (Float 3R, index 3k + c) and the absorption knots (Float R). The
reverse pass replays each ray (``march(mode="backward")``), storing only the final
colour and transmittance of each ray, so its memory does not grow with the step count.
"""

from __future__ import annotations

import importlib
import os
from types import SimpleNamespace

import drjit as dr
import numpy as np

from .camera import Camera, intersect_box
from .errors import bad
from .march import MarchSettings, Ray, march
from .transfer import TransferFunction
from .volume import Volume

_BACKEND = {"name": None, "module": None}


def set_backend(name: str | None = None):
    """Choose the Dr.Jit backend: ``"llvm"`` (CPU) or ``"cuda"`` (GPU).

    The default comes from ``DVR_BACKEND`` (else ``"llvm"``). Returns the array module
    (``drjit.llvm.ad`` or ``drjit.cuda.ad``)."""
    name = name or os.environ.get("DVR_BACKEND", "llvm")
    if name not in ("llvm", "cuda"):
        raise bad("set_backend", "name", name, "'llvm' (CPU) or 'cuda' (GPU)")
    if name == "cuda" and not dr.has_backend(dr.JitBackend.CUDA):
        raise bad("set_backend", "name", name, "'llvm': no CUDA device is available here")
    if name == "llvm" and not dr.has_backend(dr.JitBackend.LLVM):
        raise RuntimeError(
            "set_backend(): Dr.Jit found no usable libLLVM (needs >= 16). Install libllvm19 "
            "(apt-get install libllvm19) and/or set DRJIT_LIBLLVM_PATH to libLLVM.so.")
    _BACKEND["name"] = name
    _BACKEND["module"] = importlib.import_module(f"drjit.{name}.ad")
    return _BACKEND["module"]


def backend():
    """The active Dr.Jit array module (``drjit.llvm.ad`` by default)."""
    return _BACKEND["module"] or set_backend()


def types(double: bool = False) -> SimpleNamespace:
    """Float, Array3f, Array4f, UInt32, Bool of the active backend, in float32 or float64."""
    key = (_BACKEND["name"] or os.environ.get("DVR_BACKEND", "llvm"), bool(double))
    if key not in _TYPES:
        _TYPES[key] = _make_types(backend(), double)
    return _TYPES[key]


_TYPES: dict = {}


def _make_types(m, double):
    if double:
        return SimpleNamespace(Float=m.Float64, Array3f=m.Array3f64, Array4f=m.Array4f64,
                               UInt32=m.UInt32, Bool=m.Bool)
    return SimpleNamespace(Float=m.Float, Array3f=m.Array3f, Array4f=m.Array4f,
                           UInt32=m.UInt32, Bool=m.Bool)


def jitter_offsets(seed: int, n: int) -> np.ndarray:
    """Reproducible jitter offsets ξ ∈ [0, 1), float32 ``(n,)`` (theory §5.3)."""
    return np.random.default_rng(int(seed)).random(int(n)).astype(np.float32)


class Rays:
    """A batch of rays with their box interval, in NumPy (host) and Dr.Jit form.

    ``origins``/``directions``: float ``(N, 3)``; ``t_start = max(t_near, 0)``,
    ``t_far`` from the slab method in float64; ``xi`` the jitter offsets (N,)."""

    def __init__(self, origins, directions, volume: Volume, xi=None):
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
            raise bad("Rays", "origins/directions", (o.shape, d.shape), "two (N, 3) arrays")
        tn, tf = intersect_box(o, d, volume.box_min, volume.box_max)
        ts = np.maximum(tn, 0.0)
        miss = ~(tf > ts)
        self.count = o.shape[0]
        self.origins, self.directions = o, d
        self.t_start = np.where(miss, 0.0, ts)
        self.t_far = np.where(miss, 0.0, tf)  # t_far <= t_start marks a miss
        if xi is None:
            xi = np.zeros(self.count, dtype=np.float32)
        xi = np.asarray(xi, dtype=np.float32)
        if xi.shape != (self.count,) or np.any((xi < 0) | (xi >= 1)):
            raise bad("Rays", "xi", xi, f"{self.count} jitter offsets in [0, 1)")
        self.xi = xi
        self._dr = None

    @staticmethod
    def from_cameras(cameras, volume: Volume, jitter_seed=None) -> "Rays":
        o, d = zip(*(c.rays() for c in cameras))
        o, d = np.concatenate(o), np.concatenate(d)
        xi = None if jitter_seed is None else jitter_offsets(jitter_seed, o.shape[0])
        return Rays(o, d, volume, xi)

    def drjit(self, m) -> Ray:
        """The rays as Dr.Jit arrays of the type set ``m`` (float32 or float64)."""
        if self._dr is None or self._dr[0] is not m:
            dt = np.float64 if m.Float.__name__.endswith("64") else np.float32
            # Rays restart at their entry point (computed in float64 here), so the marcher's
            # t runs over [0, L] and sample positions carry no rounding from the eye's
            # distance: t_start' = 0, t_far' = L (a miss keeps t_far' <= t_start').
            entry = self.origins + self.t_start[:, None] * self.directions
            ray = Ray(m.Array3f(*(entry.T.astype(dt))),
                      m.Array3f(*(self.directions.T.astype(dt))),
                      m.Float(np.zeros(self.count, dt)),
                      m.Float(np.where(self.t_far > self.t_start, self.t_far - self.t_start, -1.0).astype(dt)),
                      m.Float(self.xi.astype(dt)))
            self._dr = (m, ray)
        return self._dr[1]

    @property
    def segment_lengths(self) -> np.ndarray:
        return np.maximum(self.t_far - self.t_start, 0.0)


def make_settings(volume: Volume, knots: int, step: float = 0.5, background=(0.0, 0.0, 0.0),
                  early_termination: float | None = None, double: bool = False) -> MarchSettings:
    """Static march settings for ``volume``; ``step`` is a fraction of the smallest spacing."""
    bg = np.asarray(background, dtype=np.float64).ravel()
    if bg.shape != (3,) or not np.all(np.isfinite(bg)) or np.any(bg < 0):
        raise bad("make_settings", "background", background, "three finite RGB values >= 0")
    ert = 0.0 if early_termination is None else float(early_termination)
    if not (0.0 <= ert < 1.0):
        raise bad("make_settings", "early_termination", early_termination,
                  "None (off) or a transmittance threshold in [0, 1)")
    return MarchSettings(shape_xyz=volume.shape_xyz, spacing=volume.spacing, origin=volume.origin,
                         step=volume.step_length(step), knots=int(knots),
                         background=tuple(map(float, bg)), early_termination=ert,
                         double=bool(double))


def pack_table(m, emission, absorption):
    """Interleave q (Float 3R) and κ (Float R) into the marcher's table (Float 4R),
    differentiably: row k = (q_3k, q_3k+1, q_3k+2, κ_k)."""
    R = dr.width(absorption)
    j = dr.arange(m.UInt32, 4 * R)
    k, c = j // 4, j % 4
    is_k = c == 3
    return dr.select(is_k, dr.gather(m.Float, absorption, k, is_k),
                     dr.gather(m.Float, emission, 3 * k + dr.minimum(c, 2), ~is_k))


def compose_rgba(m, C, T, background):
    """The pixel of theory §5.6: ``RGB = C + T_end·background``, ``A = 1 − T_end``."""
    bg = background
    return m.Array4f(C.x + T * bg[0], C.y + T * bg[1], C.z + T * bg[2], 1.0 - T)


def split_grad_out(m, g, background):
    """``(δC, ∂L/∂T_end)`` from the gradient of RGBA: ``∂L/∂T_end = δC·bg − δA``."""
    dC = m.Array3f(g.x, g.y, g.z)
    return dC, dr.dot(dC, m.Array3f(*background)) - g.w


class RenderOp(dr.CustomOp):
    """Primal: march each ray; backward: replay it; forward: tangent march."""

    def eval(self, grid, table, ray, st, want_grid_grad):
        self.m = types(st.double)
        self.grid, self.table, self.ray, self.st = grid, table, ray, st
        self.want_grid_grad = want_grid_grad
        C, T = march(self.m, "primal", grid, table, ray, st)
        dr.eval(C, T)
        self.C, self.T = C, T
        return compose_rgba(self.m, C, T, st.background)

    def backward(self):
        m = self.m
        dC, dT = split_grad_out(m, self.grad_out(), self.st.background)
        grad_table = dr.zeros(m.Float, dr.width(self.table))
        grad_grid = dr.zeros(m.Float, dr.width(self.grid)) if self.want_grid_grad else None
        march(m, "backward", self.grid, self.table, self.ray, self.st,
              final=(self.C, self.T), grad_out=(dC, dT),
              grad_grid=grad_grid, grad_table=grad_table)
        self.set_grad_in("table", grad_table)
        if grad_grid is not None:
            self.set_grad_in("grid", grad_grid)

    def forward(self):
        m = self.m
        tg = self.grad_in("grid")
        tt = self.grad_in("table")
        tg = tg if dr.width(tg) == dr.width(self.grid) else None
        tt = tt if dr.width(tt) == dr.width(self.table) else None
        dC, dlogT = march(m, "forward", self.grid, self.table, self.ray, self.st,
                          tangent_grid=tg, tangent_table=tt)
        bg = m.Array3f(*self.st.background)
        dT = self.T * dlogT
        self.set_grad_out(m.Array4f(dC.x + dT * bg.x, dC.y + dT * bg.y, dC.z + dT * bg.z, -dT))

    def name(self):
        return "dvr_render"


def render_rays(grid, emission, absorption, rays: Rays, st: MarchSettings):
    """Differentiable RGBA (Array4f, one entry per ray) of the emission–absorption model.

    grid: Float (nz·ny·nx) s values; emission: Float 3R; absorption: Float R.
    Gradients flow to whichever of them has ``dr.enable_grad`` set."""
    m = types(st.double)
    table = pack_table(m, emission, absorption)
    return dr.custom(RenderOp, grid, table, rays.drjit(m), st, dr.grad_enabled(grid))


def render_rays_autodiff(grid, emission, absorption, rays: Rays, st: MarchSettings,
                         max_iterations: int):
    """The same image as :func:`render_rays`, differentiated by Dr.Jit's own AD through
    the symbolic loop (``max_iterations`` must bound every ray's step count, else the
    gradients are silently wrong). It stores the loop's trajectory: a test oracle for the
    replayed adjoint, not for production."""
    m = types(st.double)
    table = pack_table(m, emission, absorption)
    C, T = march(m, "primal", grid, table, rays.drjit(m), st, max_iterations=max_iterations)
    return compose_rgba(m, C, T, st.background)


def max_steps(rays: Rays, st: MarchSettings) -> int:
    """An upper bound on the step count of any ray (for ``max_iterations``)."""
    return int(np.ceil(rays.segment_lengths.max() / st.step)) + 2 if rays.count else 1


def split_views(flat, cameras) -> list:
    """Cut per-ray RGBA rows (N, 4), all views concatenated row-major, into one float32
    ``(H, W, 4)`` image per camera."""
    out, start = [], 0
    for c in cameras:
        out.append(np.ascontiguousarray(
            flat[start:start + c.pixels].reshape(c.height_px, c.width, 4), dtype=np.float32))
        start += c.pixels
    return out


def _as_cameras(cameras):
    if isinstance(cameras, Camera):
        return [cameras], True
    cams = list(cameras)
    if not cams or not all(isinstance(c, Camera) for c in cams):
        raise bad("render", "cameras", cameras, "a Camera or a non-empty list of Cameras")
    return cams, False


def render(volume: Volume, tf: TransferFunction, cameras, *, step: float = 0.5,
           background=(0.0, 0.0, 0.0), jitter_seed: int | None = None,
           early_termination: float | None = None):
    """Render one camera (→ float32 ``(H, W, 4)`` RGBA) or a list (→ list of them).

    RGB is radiance ``C + T_end·background``, A = 1 − T_end (``docs/theory.md``)."""
    if not isinstance(volume, Volume):
        raise bad("render", "volume", volume, "a dvr.Volume")
    if not isinstance(tf, TransferFunction):
        raise bad("render", "tf", tf, "a dvr.TransferFunction")
    cams, single = _as_cameras(cameras)
    m = types()
    rays = Rays.from_cameras(cams, volume, jitter_seed)
    st = make_settings(volume, tf.knots, step, background, early_termination)
    with dr.suspend_grad():
        out = render_rays(m.Float(volume.normalized().ravel()),
                          m.Float(tf.emission.ravel().astype(np.float32)),
                          m.Float(tf.absorption.astype(np.float32)), rays, st)
    img = np.stack([out.x.numpy(), out.y.numpy(), out.z.numpy(), out.w.numpy()], axis=1)
    images = split_views(img, cams)
    return images[0] if single else images
