"""The one render-settings value shared by scenes, renderers, fits and the JAX bridge.

``RenderSettings`` holds what a render needs besides the volume, the transfer function and
the cameras (``docs/theory.md`` §5):

=====================  ==============================================================  =========
field                  meaning (unit)                                                  default
=====================  ==============================================================  =========
``step``               step length Δ as a fraction of the smallest voxel spacing        0.5
``background``         RGB radiance behind the volume, ≥ 0                              (0, 0, 0)
``jitter_seed``        integer seed of the per-ray offsets ξ ∈ [0, 1); None: no jitter  None
``early_termination``  stop a ray once T < ε, ε in [0, 1); None: off                     None
``double``             march in float64 (finite-difference checks); float32 otherwise  False
``max_steps_per_ray``  refuse a render whose longest ray would take more steps         10⁶
``samples``            where the steps sit on a ray: ``"midpoints"`` (dvr: steps of Δ  midpoints
                       from the box entry, sampled at their midpoints) or ``"vtk"``
                       (VTK's GPU ray caster: samples at ``t_in + k·Δ``,
                       ``k = 1 … max(⌊L/Δ⌋, 1)``, each the midpoint of a step of Δ;
                       [`dvr.Rays.placed`][dvr.model.rays.Rays.placed])
=====================  ==============================================================  =========

A ray of length L takes about ``L/Δ + 1`` steps; [`RenderSettings.check_steps`][dvr.model.settings.RenderSettings.check_steps] turns a
step so small that a ray would take more than ``max_steps_per_ray`` steps (a render that
would look like a hang, and a step counter that would wrap) into an error with the numbers.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

from ..errors import bad

__all__ = ["RenderSettings", "MAX_STEPS_PER_RAY", "SAMPLES"]

#: the sample placements of ``RenderSettings.samples`` (module docstring)
SAMPLES = ("midpoints", "vtk")

#: default bound on the steps of one ray (override with ``max_steps_per_ray``)
MAX_STEPS_PER_RAY = 1_000_000


@dataclass(frozen=True)
class RenderSettings:
    """Render settings (module docstring); validated on construction, immutable.

    >>> RenderSettings(step=0.25).with_(background=(1, 1, 1)).background
    (1.0, 1.0, 1.0)
    """

    step: float = 0.5
    background: tuple = (0.0, 0.0, 0.0)
    jitter_seed: int | None = None
    early_termination: float | None = None
    double: bool = False
    max_steps_per_ray: int = MAX_STEPS_PER_RAY
    samples: str = "midpoints"

    def __post_init__(self):
        f = "RenderSettings"
        s = self.step
        if isinstance(s, bool) or not isinstance(s, numbers.Real) or not (math.isfinite(s) and s > 0):
            raise bad(f, "step", s, "a finite fraction > 0 of the smallest voxel spacing")
        try:
            bg = tuple(float(v) for v in self.background)
        except (TypeError, ValueError):
            raise bad(f, "background", self.background, "three finite RGB values >= 0") from None
        if len(bg) != 3 or not all(math.isfinite(v) and v >= 0 for v in bg):
            raise bad(f, "background", self.background, "three finite RGB values >= 0")
        seed = self.jitter_seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral)
                                 or seed < 0):
            raise bad(f, "jitter_seed", seed, "None (no jitter) or an integer seed >= 0")
        ert = self.early_termination
        if ert is not None and (isinstance(ert, bool) or not isinstance(ert, numbers.Real)
                                or not (0.0 <= ert < 1.0)):
            raise bad(f, "early_termination", ert,
                      "None (off) or a transmittance threshold in [0, 1)")
        if not isinstance(self.double, bool):
            raise bad(f, "double", self.double, "True (float64) or False (float32)")
        n = self.max_steps_per_ray
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not (1 <= n < 2 ** 31):
            raise bad(f, "max_steps_per_ray", n, "an integer in [1, 2**31)")
        if self.samples not in SAMPLES:
            raise bad(f, "samples", self.samples, f"one of {list(SAMPLES)} (dvr's step midpoints, or "
                                                  "VTK's GPU ray caster's sample positions)")
        if self.samples == "vtk" and seed is not None:
            raise bad(f, "jitter_seed", seed, "None with samples = 'vtk' (VTK's samples sit at fixed "
                                              "positions; jitter moves them)")
        object.__setattr__(self, "step", float(s))
        object.__setattr__(self, "background", bg)
        object.__setattr__(self, "jitter_seed", None if seed is None else int(seed))
        object.__setattr__(self, "early_termination", None if ert is None else float(ert))
        object.__setattr__(self, "max_steps_per_ray", int(n))

    def with_(self, **changes) -> "RenderSettings":
        """A copy with some fields changed (validated again)."""
        unknown = sorted(set(changes) - set(self.__dataclass_fields__))
        if unknown:
            raise bad("RenderSettings.with_", unknown[0], changes[unknown[0]],
                      "a field among " + ", ".join(self.__dataclass_fields__))
        return replace(self, **changes)

    @property
    def ert(self) -> float:
        """The early-termination threshold as a number (0 when off)."""
        return 0.0 if self.early_termination is None else self.early_termination

    def check_steps(self, longest_ray: float, step_length: float, where: str = "render") -> int:
        """Steps of a ray of length ``longest_ray`` (world units) at the world step
        ``step_length``; an error naming the numbers when they exceed ``max_steps_per_ray``."""
        if longest_ray <= 0:
            ratio = 0.0
        else:  # inf for a step of ~1e-308 or one that underflowed to 0
            ratio = longest_ray / step_length if step_length > 0 else math.inf
        if not ratio + 1 <= self.max_steps_per_ray:
            steps = f"{math.ceil(ratio) + 1:,}" if math.isfinite(ratio) else "more than 1e308"
            lowest = self.step * ratio / self.max_steps_per_ray if math.isfinite(ratio) else math.inf
            raise bad(where, "step", self.step,
                      f"a step that keeps every ray within max_steps_per_ray = "
                      f"{self.max_steps_per_ray:,} steps (the longest ray, {longest_ray:.4g} "
                      f"world units, would take {steps} steps of {step_length:.3g}; use a step "
                      + (f">= {lowest:.3g}" if math.isfinite(lowest) else "of about 0.5") + " or raise "
                      "max_steps_per_ray, --max-steps-per-ray of dvr render and dvr fit)")
        return math.ceil(ratio) + 1 if longest_ray > 0 else 0  # (finite here)

    def as_dict(self) -> dict:
        return {"step": self.step, "background": list(self.background),
                "jitter_seed": self.jitter_seed, "early_termination": self.early_termination,
                "double": self.double, "max_steps_per_ray": self.max_steps_per_ray,
                "samples": self.samples}
