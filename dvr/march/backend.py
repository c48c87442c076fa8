"""The Dr.Jit backend and the device copies of the model's arrays.

``set_backend("llvm" | "cuda")`` picks ``drjit.llvm.ad`` (CPU) or ``drjit.cuda.ad`` (GPU);
the default comes from ``DVR_BACKEND`` (else ``"llvm"``). [`types`][dvr.march.backend.types] gives the array
types of the active backend in float32 or float64. [`device_grid`][dvr.march.backend.device_grid] and
[`device_rays`][dvr.march.backend.device_rays] upload a volume's s grid and a batch of rays once per type set and
keep the copies in the model objects' ``cache``; [`rgba_numpy`][dvr.march.backend.rgba_numpy] reads RGBA back;
[`CompileClock`][dvr.march.backend.CompileClock] measures the time Dr.Jit spends compiling kernels.
"""

from __future__ import annotations

import importlib
import os
from types import SimpleNamespace

import drjit as dr  # (dvr/__init__.py has pointed Dr.Jit at a usable libLLVM by now)
import numpy as np

from ..errors import bad

__all__ = ["set_backend", "backend", "types", "Ray", "device_rays", "device_grid",
           "device_floats", "rgba_numpy", "CompileClock", "LanePermutation", "lane_order",
           "LLVM_WORK_UNIT", "LANE_CHUNK", "lanes_for"]

_BACKEND = {"name": None, "module": None}
_TYPES: dict = {}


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
    """Float, Array3f, Array4f, UInt32, Bool of the active backend, float32 or float64."""
    m = backend()
    key = (_BACKEND["name"], bool(double))
    if key not in _TYPES:
        if double:
            _TYPES[key] = SimpleNamespace(Float=m.Float64, Array3f=m.Array3f64,
                                          Array4f=m.Array4f64, UInt32=m.UInt32, Bool=m.Bool,
                                          double=True, name=key[0])
        else:
            _TYPES[key] = SimpleNamespace(Float=m.Float, Array3f=m.Array3f, Array4f=m.Array4f,
                                          UInt32=m.UInt32, Bool=m.Bool, double=False,
                                          name=key[0])
    return _TYPES[key]


def _dtype(m):
    return np.float64 if m.double else np.float32


class Ray:
    """Per-ray inputs of the marcher (Dr.Jit arrays of one type set): origin ``o`` and
    direction ``d`` (Array3f), ``t_start``, ``t_far`` and the jitter offset ``xi``
    (Float)."""

    def __init__(self, o, d, t_start, t_far, xi):
        self.o, self.d, self.t_start, self.t_far, self.xi = o, d, t_start, t_far, xi


def device_rays(rays, m, order: np.ndarray | None = None) -> Ray:
    """The [`dvr.model.Rays`][dvr.model.rays.Rays] as a [`Ray`][dvr.march.backend.Ray] of type set ``m`` (cached), in ray
    order or, with ``order``, lane j holding ray ``order[j]`` ([`lanes_for`][dvr.march.backend.lanes_for]; one
    permuted copy is cached per rays and type set).

    Rays restart at their entry point (computed in float64 here), so the marcher's t runs
    over [0, L] and sample positions carry no rounding from the eye's distance:
    ``t_start' = 0``, ``t_far' = L`` (a miss gets ``t_far' = −1 <= t_start'``)."""
    key = ("rays", m.name, m.double, order is not None)
    if key not in rays.cache:
        dt = _dtype(m)
        sel = slice(None) if order is None else order
        entry = rays.entry_points[sel]
        length = np.where(rays.t_far > rays.t_start, rays.t_far - rays.t_start, -1.0)[sel]
        rays.cache[key] = Ray(m.Array3f(*(entry.T.astype(dt))),
                              m.Array3f(*(rays.directions[sel].T.astype(dt))),
                              m.Float(np.zeros(rays.count, dt)), m.Float(length.astype(dt)),
                              m.Float(rays.xi[sel].astype(dt)))
    return rays.cache[key]


#: lanes per work unit of Dr.Jit's LLVM thread pool (drjit-core's DRJIT_POOL_BLOCK_SIZE)
LLVM_WORK_UNIT = 16384
#: rays kept together when [`lane_order`][dvr.march.backend.lane_order] deals them out (an image row at 256²)
LANE_CHUNK = 256


def lane_order(n: int, m) -> np.ndarray | None:
    """A lane order that balances the LLVM thread pool, or None (keep the rays' order).

    Dr.Jit's LLVM backend cuts a launch of ``n`` lanes into work units of
    `LLVM_WORK_UNIT` consecutive lanes, one unit per task. Rays in image order make
    those units horizontal bands of very different cost (sky above, the volume in the
    middle), so on a few threads one band finishes last. Dealing chunks of
    `LANE_CHUNK` consecutive rays out to the units in turn (unit u gets chunks
    u, u + U, u + 2U, … of U units) gives every unit a sample of the whole image while
    neighbouring lanes still march neighbouring rays (a random order is about twice as
    slow: incoherent gathers). Returns ``order`` (int64, length n): lane j marches ray
    ``order[j]``; None on CUDA, on one thread, or when ``n`` fits in one unit."""
    if m.name != "llvm" or n <= LLVM_WORK_UNIT or dr.thread_count() < 2:
        return None
    units = -(-n // LLVM_WORK_UNIT)
    chunk = np.arange(-(-n // LANE_CHUNK))
    starts = chunk[np.argsort(chunk % units, kind="stable")] * LANE_CHUNK  # unit by unit
    order = (starts[:, None] + np.arange(LANE_CHUNK)).ravel()
    return order[order < n]


class LanePermutation:
    """The way back from a permuted lane order ([`lane_order`][dvr.march.backend.lane_order]): `to_rays` puts
    per-lane results (Float, Array3f or Array4f) back in ray order, `to_lanes`
    brings per-ray inputs (e.g. ∂L/∂RGBA) into lane order."""

    def __init__(self, m, order: np.ndarray):
        self.m, self.host_order = m, order
        inverse = np.empty_like(order)
        inverse[order] = np.arange(order.size)
        self.order, self.inverse = m.UInt32(order.astype(np.uint32)), m.UInt32(inverse.astype(np.uint32))

    def _gather(self, x, idx):
        if isinstance(x, self.m.Float):
            return dr.gather(self.m.Float, x, idx)
        return type(x)(*(dr.gather(self.m.Float, c, idx) for c in x))

    def to_rays(self, x):
        return self._gather(x, self.inverse)

    def to_lanes(self, x):
        return self._gather(x, self.order)


def lanes_for(rays, m) -> tuple[Ray, LanePermutation | None]:
    """``(Ray in lane order, LanePermutation or None)`` for [`dvr.model.Rays`][dvr.model.rays.Rays]: the
    rays uploaded in [`lane_order`][dvr.march.backend.lane_order] (cached with the rays, per type set and per
    whether the pool has several threads), or in ray order with None."""
    key = ("lanes", m.name, m.double, dr.thread_count() >= 2)
    if key not in rays.cache:
        order = lane_order(rays.count, m)
        rays.cache[key] = None if order is None else LanePermutation(m, order)
    perm = rays.cache[key]
    return device_rays(rays, m, None if perm is None else perm.host_order), perm


def device_grid(volume, m):
    """The volume's s grid (``Volume.normalized``, flat, index ``(z·ny + y)·nx + x``) as a
    Float of type set ``m`` (cached in ``volume.cache``; not differentiable)."""
    key = ("grid", m.name, m.double)
    if key not in volume.cache:
        volume.cache[key] = m.Float(volume.normalized().ravel().astype(_dtype(m)))
    return volume.cache[key]


def device_floats(m, values):
    """A NumPy array (any shape) as a flat Float of type set ``m``; Dr.Jit arrays pass."""
    if isinstance(values, np.ndarray) or isinstance(values, (list, tuple)):
        return m.Float(np.asarray(values, dtype=_dtype(m)).ravel())
    return values


def rgba_numpy(out) -> np.ndarray:
    """RGBA per ray (an Array4f) as a NumPy array ``(N, 4)``."""
    return np.stack([out.x.numpy(), out.y.numpy(), out.z.numpy(), out.w.numpy()], axis=1)


class CompileClock:
    """Seconds Dr.Jit spends compiling kernels, for timings that report compilation apart.

    Inside ``with CompileClock() as clock:`` Dr.Jit records every kernel launch
    (``JitFlag.KernelHistory``); `take` returns the backend (LLVM or CUDA) compile
    time, in seconds, of the launches since the last call that missed Dr.Jit's in-memory
    kernel cache (a kernel loaded from the disk cache ``~/.drjit`` counts its loading
    time). Tracing and execution are not compilation and are not counted."""

    def __enter__(self) -> "CompileClock":
        self._prev = dr.flag(dr.JitFlag.KernelHistory)
        dr.kernel_history()  # drop what an earlier user left
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        return self

    def take(self) -> float:
        return sum(float(k.get("backend_time", 0.0)) for k in dr.kernel_history()
                   if not k.get("cache_hit", 0)) / 1000.0

    def __exit__(self, *exc) -> None:
        dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, self._prev)
