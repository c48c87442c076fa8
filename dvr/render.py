"""Differentiable rendering: the marcher wrapped as a ``dr.CustomOp``, and ``render()``.

- [`render_rays`][dvr.render.render_rays] — RGBA per ray (a Dr.Jit ``Array4f``), differentiable in reverse
  and forward mode with respect to the emission knots (Float 3R, index 3k + c), the
  absorption knots (Float R) and, when given as a Float with gradients enabled, the s grid
  (nz·ny·nx). The reverse pass replays each ray (``dvr.march.passes.adjoint``) and stores
  only each ray's final colour and transmittance, so its memory does not grow with the
  step count.
- [`render`][dvr.render.render] — NumPy in, NumPy out: float32 ``(H, W, 4)`` images of cameras.

The pixel (``docs/theory.md`` §5.6) is ``RGB = C + T_end·background``, ``A = 1 − T_end``.
"""

from __future__ import annotations

import warnings

import drjit as dr
import numpy as np

from .errors import bad
from .march import (EA, MarchSettings, VolumeRays, adjoint, device_floats, device_grid, device_rays,
                    lanes_for, pack_table, primal, rgba_numpy, tangent, types)
from .model import Camera, Rays, RenderSettings, TransferFunction, Volume

__all__ = ["RenderOp", "render_rays", "render_rays_autodiff", "render", "compose_rgba",
           "split_grad_out", "split_views", "max_steps", "resolve_settings", "cameras_list"]


def compose_rgba(m, C, T, background):
    """The pixel of theory §5.6: ``RGB = C + T_end·background``, ``A = 1 − T_end``."""
    bg = background
    return m.Array4f(C.x + T * bg[0], C.y + T * bg[1], C.z + T * bg[2], 1.0 - T)


def split_grad_out(m, g, background):
    """``(δC, ∂L/∂T_end)`` from the gradient of RGBA: ``∂L/∂T_end = δC·bg − δA``."""
    dC = m.Array3f(g.x, g.y, g.z)
    return dC, dr.dot(dC, m.Array3f(*background)) - g.w


def tangent_rgba(m, dC, dlogT, T, background):
    """The tangent of the pixel from those of C and log T_end (``dT = T·dlogT``)."""
    dT = T * dlogT
    return m.Array4f(dC.x + dT * background[0], dC.y + dT * background[1],
                     dC.z + dT * background[2], -dT)


class RenderOp(dr.CustomOp):
    """Primal: march each ray; backward: replay it; forward: tangent march. ``material``
    (default plain EA) turns each sample's TF value into what it composites (shaded EA
    passes its own, ``dvr.modes.shading``). ``lanes``: a
    [`dvr.march.LanePermutation`][dvr.march.backend.LanePermutation] when ``ray`` is in a permuted lane order
    ([`dvr.march.lane_order`][dvr.march.backend.lane_order]): the image and its tangent are put back in ray order,
    ∂L/∂RGBA is brought into lane order for the replay."""

    def eval(self, grid, table, ray, st, want_grid_grad, material=EA, lanes=None):
        self.m = m = types(st.double)
        self.table, self.st, self.want_grid_grad = table, st, want_grid_grad
        self.material, self.lanes = material, lanes
        self.path = VolumeRays(m, grid, ray, st)
        C, T = primal(m, self.path, table, st.knots, material=material)
        dr.eval(C, T)
        self.C, self.T = C, T
        return self._to_rays(compose_rgba(m, C, T, st.background))

    def _to_rays(self, x):
        return x if self.lanes is None else self.lanes.to_rays(x)

    def backward(self):
        m, st = self.m, self.st
        grad_table = dr.zeros(m.Float, dr.width(self.table))
        grad_grid = dr.zeros(m.Float, dr.width(self.path.grid)) if self.want_grid_grad else None
        g = self.grad_out()
        dC, dT = split_grad_out(m, g if self.lanes is None else self.lanes.to_lanes(g), st.background)
        adjoint(m, self.path, self.table, st.knots, self.C, dC, dT * self.T, grad_table,
                grad_grid=grad_grid, material=self.material)
        self.set_grad_in("table", grad_table)
        if grad_grid is not None:
            self.set_grad_in("grid", grad_grid)

    def forward(self):
        m, st = self.m, self.st
        tg, tt = self.grad_in("grid"), self.grad_in("table")
        tg = tg if dr.width(tg) == dr.width(self.path.grid) else None
        tt = tt if dr.width(tt) == dr.width(self.table) else None
        dC, dlogT = tangent(m, self.path, self.table, st.knots, tangent_table=tt,
                            tangent_grid=tg, material=self.material)
        self.set_grad_out(self._to_rays(tangent_rgba(m, dC, dlogT, self.T, st.background)))

    def name(self):
        return "dvr_render"


def _host_values(func, name, x, nonneg=False):
    """A NumPy array or list ``x`` checked as real finite (and, ``nonneg``, >= 0) values
    (float64); anything else (a Dr.Jit array) passes as it is: its values are the
    caller's (a fit's, differentiable), and are not read back here."""
    if not isinstance(x, (np.ndarray, list, tuple)):
        return x
    a = np.asarray(x)
    if a.dtype.kind not in "fiub" or a.dtype.kind == "b":
        raise bad(func, name, x, "real numbers (not complex, not text, not bool)")
    a = a.astype(np.float64)
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise bad(func, name, x, "a non-empty array of finite values (it holds NaN or inf)"
                  if a.size else "a non-empty array")
    if nonneg and np.any(a < 0):
        raise bad(func, name, x, f"values >= 0 (per world unit; the smallest is {a.min():g})")
    return a


def _prepare(func, volume, emission, absorption, rays, settings, grid):
    if not isinstance(volume, Volume):
        raise bad(func, "volume", volume, "a dvr.Volume")
    if not isinstance(rays, Rays):
        raise bad(func, "rays", rays, "a dvr.Rays (e.g. Rays.from_cameras(cameras, volume))")
    s = resolve_settings(func, settings)
    m = types(s.double)
    q = device_floats(m, _host_values(func, "emission", emission, nonneg=True))
    k = device_floats(m, _host_values(func, "absorption", absorption, nonneg=True))
    for name, x in (("emission", q), ("absorption", k)):
        if not (dr.is_array_v(x) and dr.depth_v(x) == 1 and type(x).__name__.startswith("Float")):
            raise bad(func, name, x, f"a Dr.Jit {m.Float.__name__} of knots (or a NumPy array)")
    R = dr.width(k)
    if R < 2 or dr.width(q) != 3 * R:
        raise bad(func, "emission", f"{dr.width(q)} values",
                  f"3·R values for R = {R} absorption knots (R >= 2)")
    st = MarchSettings.of(volume, R, s)
    s.check_steps(float(rays.segment_lengths.max(initial=0.0)), st.step, func)
    if grid is None:
        g = device_grid(volume, m)
    elif isinstance(grid, (np.ndarray, list, tuple)):
        g = m.Float(_host_values(func, "grid", grid).ravel())
    elif dr.is_array_v(grid) and dr.depth_v(grid) == 1:
        g = grid
        if not dr.all(dr.isfinite(dr.detach(g)), axis=None):
            raise bad(func, "grid", f"{dr.width(g)} values", "finite s values (it holds NaN or inf)")
    else:
        raise bad(func, "grid", grid, f"a Dr.Jit {m.Float.__name__} of nz·ny·nx s values, a NumPy "
                                      "array, or None (the volume's)")
    if dr.width(g) != volume.data.size:
        raise bad(func, "grid", f"{dr.width(g)} values", f"{volume.data.size} voxel values (nz·ny·nx)")
    return m, st, g, pack_table(m, q, k)


def render_rays(volume: Volume, emission, absorption, rays: Rays,
                settings: RenderSettings | None = None, *, grid=None):
    """Differentiable RGBA per ray (``Array4f``) of the emission–absorption model.

    Args:
        volume: the volume (its geometry, and its s grid unless ``grid`` is given).
        emission: q knots, a Dr.Jit Float of 3R values (index 3k + c) or an array (R, 3).
        absorption: κ knots, a Float of R values or an array (R,).
        rays: the rays ([`dvr.Rays.from_cameras`][dvr.model.rays.Rays.from_cameras]).
        settings: [`dvr.RenderSettings`][dvr.model.settings.RenderSettings] (default: its defaults); ``double``
            selects float64 arrays (``dvr.march.types(True)``).
        grid: the s grid as a Float of nz·ny·nx values (index ``(z·ny + y)·nx + x``),
            e.g. with ``dr.enable_grad`` for voxel gradients; default the volume's.

    Gradients flow (``dr.backward``/``dr.forward``) to whichever of emission, absorption
    and grid have ``dr.enable_grad`` set."""
    m, st, g, table = _prepare("render_rays", volume, emission, absorption, rays, settings, grid)
    ray, lanes = lanes_for(rays, m)  # lanes that balance the LLVM thread pool
    return dr.custom(RenderOp, g, table, ray, st, dr.grad_enabled(g), EA, lanes)


def render_rays_autodiff(volume: Volume, emission, absorption, rays: Rays,
                         settings: RenderSettings | None = None, *, grid=None,
                         max_iterations: int | None = None):
    """The same image as [`render_rays`][dvr.render.render_rays], differentiated by Dr.Jit's own AD through
    the symbolic loop (``max_iterations``, default [`max_steps`][dvr.render.max_steps], must bound every
    ray's step count, else the gradients are silently wrong). It stores the loop's
    trajectory: a test oracle for the replayed adjoint, not for production."""
    m, st, g, table = _prepare("render_rays_autodiff", volume, emission, absorption, rays,
                               settings, grid)
    n = max_steps(rays, st) if max_iterations is None else int(max_iterations)
    C, T = primal(m, VolumeRays(m, g, device_rays(rays, m), st), table, st.knots, max_iterations=n)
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


def cameras_list(func: str, cameras) -> tuple[list, bool]:
    """``(list of Camera, single)`` from a Camera or a non-empty iterable of them."""
    if isinstance(cameras, Camera):
        return [cameras], True
    try:
        cams = list(cameras)
    except TypeError:
        cams = []
    if not cams or not all(isinstance(c, Camera) for c in cams):
        raise bad(func, "cameras", cameras, "a Camera or a non-empty list of Cameras")
    return cams, False


def resolve_settings(func: str, settings=None, **overrides) -> RenderSettings:
    """``settings`` (default [`RenderSettings`][dvr.model.settings.RenderSettings]) with keyword ``overrides`` applied."""
    if settings is None:
        settings = RenderSettings()
    elif not isinstance(settings, RenderSettings):
        raise bad(func, "settings", settings, "a dvr.RenderSettings or None")
    return settings.with_(**overrides) if overrides else settings


def warn_blind_cameras(rays: Rays, cameras) -> None:
    """Warn about cameras none of whose rays meet the volume box (their images are the
    background alone)."""
    start, blind = 0, []
    hit = rays.hit
    for i, c in enumerate(cameras):
        if not hit[start:start + c.pixels].any():
            blind.append(i)
        start += c.pixels
    if blind:
        warnings.warn(f"render: camera(s) {blind} see nothing of the volume box (every ray "
                      "misses it): their images are the background alone", stacklevel=3)


def render(volume: Volume, tf: TransferFunction, cameras, settings: RenderSettings | None = None,
           *, only=None, **overrides):
    """Render one camera (→ float32 ``(H, W, 4)`` RGBA) or a list (→ list of them).

    ``settings``: a [`dvr.RenderSettings`][dvr.model.settings.RenderSettings]; keyword ``overrides`` (``step=…``,
    ``background=…``, ``jitter_seed=…``, ``early_termination=…``) change fields of it.
    ``only``: indices of the cameras to render (a list of their images comes back; with
    jitter each keeps the offsets it has among all ``cameras``).
    RGB is radiance ``C + T_end·background``, A = 1 − T_end (``docs/theory.md``)."""
    if not isinstance(volume, Volume):
        raise bad("render", "volume", volume, "a dvr.Volume")
    if not isinstance(tf, TransferFunction):
        raise bad("render", "tf", tf, "a dvr.TransferFunction")
    cams, single = cameras_list("render", cameras)
    s = resolve_settings("render", settings, **overrides)
    if only is not None:
        only = [int(i) for i in only]
        if not all(-len(cams) <= i < len(cams) for i in only):
            raise bad("render", "only", only, f"camera indices in [0, {len(cams)})")
        only = [i % len(cams) for i in only]
        single = False
    rays = Rays.for_settings(cams, volume, s, only=only)
    cams = cams if only is None else [cams[i] for i in only]
    warn_blind_cameras(rays, cams)
    with dr.suspend_grad():
        out = render_rays(volume, tf.emission, tf.absorption, rays, s)
    images = split_views(rgba_numpy(out), cams)
    return images[0] if single else images
