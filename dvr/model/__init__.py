"""The model: what a render is made of, in NumPy only (no Dr.Jit, no JAX).

- [`Volume`][dvr.model.volume.Volume] — the scalar grid, its box and value range (``volume.py``);
- [`TransferFunction`][dvr.model.transfer.TransferFunction] — piecewise-linear emission q(s) and absorption κ(s)
  (``transfer.py``);
- [`Camera`][dvr.model.camera.Camera], [`orbit`][dvr.model.camera.orbit], [`fibonacci_sphere`][dvr.model.camera.fibonacci_sphere] — views and their rays
  (``camera.py``); [`Rays`][dvr.model.rays.Rays] — a batch of rays with their box interval (``rays.py``);
- [`RenderSettings`][dvr.model.settings.RenderSettings] — step, background, jitter, early termination, precision
  (``settings.py``);
- [`over`][dvr.model.composite.over], [`over_premultiplied`][dvr.model.composite.over_premultiplied] — the over operator (``composite.py``).
"""

from .camera import Camera, fibonacci_sphere, intersect_box, orbit
from .composite import over, over_premultiplied
from .rays import Rays, jitter_offsets
from .settings import MAX_STEPS_PER_RAY, RenderSettings
from .transfer import TransferFunction, check_knots
from .volume import Volume, sample_trilinear_np

__all__ = ["Camera", "MAX_STEPS_PER_RAY", "Rays", "RenderSettings", "TransferFunction",
           "Volume", "check_knots", "fibonacci_sphere", "intersect_box", "jitter_offsets",
           "orbit", "over", "over_premultiplied", "sample_trilinear_np"]
