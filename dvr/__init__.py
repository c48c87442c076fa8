"""dvr: differentiable direct volume rendering for transfer-function fitting.

The emission–absorption model of ``docs/theory.md``, rendered with Dr.Jit (CPU via
LLVM, GPU via CUDA) in primal, forward and replayed-reverse mode.

Layers (each imports only the ones above it in this list):

- ``dvr.errors``, ``dvr.interrupts`` — the error messages and the Ctrl-C policy (used by
  every layer);
- ``dvr.model`` — Volume, TransferFunction, Camera, Rays, RenderSettings (NumPy);
- ``dvr.analytic`` — analytic test volumes and transfer functions;
- ``dvr.march`` — the EA step and the passes over it (Dr.Jit);
- ``dvr.render`` — the differentiable entry points (``render_rays``, ``render``);
- ``dvr.io``, ``dvr.jax``, ``dvr.modes``, ``dvr.verify`` — files and scenes, the
  renderer as a JAX function, the other rendering modes, the JAX reference / gradcheck /
  Mitsuba cross-check;
- ``fit`` (a package of its own), then ``dvr.cli``.

The names below are the public API; those that need JAX or Mitsuba are imported on
first use.
"""

from importlib import import_module

from . import _llvm  # noqa: F401  (must run before drjit is imported)
from .march import backend, set_backend
from .model import (Camera, Rays, RenderSettings, TransferFunction, Volume, fibonacci_sphere,
                    intersect_box, jitter_offsets, orbit, over, over_premultiplied)
from .render import render, render_rays, render_rays_autodiff

_LAZY = {
    "Scene": "dvr.io", "load_scene": "dvr.io", "save_scene": "dvr.io",
    "load_volume": "dvr.io", "load_transfer": "dvr.io", "save_transfer": "dvr.io",
    "read_exr": "dvr.io", "write_exr": "dvr.io", "write_png": "dvr.io",
    "from_paraview": "dvr.io", "to_paraview": "dvr.io", "read_csv": "dvr.io",
    "write_csv": "dvr.io",
    "render_mode": "dvr.modes", "MODES": "dvr.modes",
    "preintegrate": "dvr.modes.preintegration",
    "DrjitRenderer": "dvr.jax", "jax_render_vjp": "dvr.jax", "jax_render_jvp": "dvr.jax",
    "gradcheck": "dvr.verify.gradcheck",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dvr' has no attribute {name!r}")


__all__ = [
    "Camera", "Rays", "RenderSettings", "TransferFunction", "Volume", "backend",
    "fibonacci_sphere", "intersect_box", "jitter_offsets", "orbit", "over",
    "over_premultiplied", "render", "render_rays", "render_rays_autodiff", "set_backend",
    *sorted(_LAZY),
]


def __dir__():
    """The module's names, the lazy ones of ``__all__`` included (``dir(dvr)`` lists the
    whole public API before any of it is imported)."""
    return sorted(set(globals()) | set(__all__))
