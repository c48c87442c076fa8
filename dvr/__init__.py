"""dvr: differentiable direct volume rendering for transfer-function fitting.

The emission–absorption model of ``docs/theory.md``, rendered with Dr.Jit (CPU via
LLVM, GPU via CUDA) in primal, forward and replayed-reverse mode.
"""

from . import _llvm  # noqa: F401  (must run before drjit is imported)
from .camera import Camera, fibonacci_sphere, intersect_box, orbit
from .composite import over, over_premultiplied
from .render import (Rays, backend, jitter_offsets, make_settings, render, render_rays,
                     set_backend)
from .transfer import TransferFunction
from .volume import Volume

__all__ = [
    "Camera", "Rays", "TransferFunction", "Volume", "backend", "fibonacci_sphere",
    "intersect_box", "jitter_offsets", "make_settings", "orbit", "over",
    "over_premultiplied", "render", "render_rays", "set_backend",
]
