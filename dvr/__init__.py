"""dvr: differentiable direct volume rendering for transfer-function fitting.

The emission–absorption model of ``docs/theory.md``, rendered with Dr.Jit (CPU via
LLVM, GPU via CUDA) in primal, forward and replayed-reverse mode.

The names below are the public API. Those that need JAX or Mitsuba (the reference, the
bridge, the gradient check, the Mitsuba export) are imported on first use.
"""

from importlib import import_module

from . import _llvm  # noqa: F401  (must run before drjit is imported)
from .camera import Camera, fibonacci_sphere, intersect_box, orbit
from .composite import over, over_premultiplied
from .render import (Rays, backend, jitter_offsets, make_settings, render, render_rays,
                     render_rays_autodiff, set_backend)
from .scene import Scene, load_scene
from .transfer import TransferFunction
from .volume import Volume

_LAZY = {
    "render_mode": "dvr.modes", "MODES": "dvr.modes",
    "DrjitRenderer": "dvr.bridge", "jax_render_vjp": "dvr.bridge", "jax_render_jvp": "dvr.bridge",
    "gradcheck": "dvr.gradcheck",
    "reference": "dvr.reference",
    "read_exr": "dvr.io", "write_exr": "dvr.io", "write_png": "dvr.io",
    "preintegrate": "dvr.preintegration",
    "from_paraview": "dvr.presets", "to_paraview": "dvr.presets",
    "read_csv": "dvr.presets", "write_csv": "dvr.presets",
}


def __getattr__(name):
    if name in _LAZY:
        mod = import_module(_LAZY[name])
        return mod if name == "reference" else getattr(mod, name)
    raise AttributeError(f"module 'dvr' has no attribute {name!r}")


__all__ = [
    "Camera", "Rays", "Scene", "TransferFunction", "Volume", "backend", "fibonacci_sphere",
    "intersect_box", "jitter_offsets", "load_scene", "make_settings", "orbit", "over",
    "over_premultiplied", "render", "render_rays", "render_rays_autodiff", "set_backend",
    *sorted(_LAZY),
]
