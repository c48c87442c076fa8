"""Robust losses for outliers (hot pixels, specks), as residual transforms.

A robust loss replaces ½·r² per residual by ½·ρ(r) with

    Huber:   ρ(r) = r²                       for |r| ≤ c,   2c|r| − c²   beyond,
    Cauchy:  ρ(r) = c²·log(1 + r²/c²),

c = ``scale`` in residual units (set from the noise: ``c = k·σ`` with k = 1.345 for
Huber and 2.385 for Cauchy, the 95 %-efficiency constants). Least-squares solvers see the
*transformed* residual ``r̃ = sign(r)·√ρ(r)``, whose ½·r̃² is the robust loss exactly, with
the exact Jacobian ``∂r̃/∂θ = ψ'(r)·∂r/∂θ``:

    Huber:   ψ'(r) = 1 for |r| ≤ c, else c/|r̃|;
    Cauchy:  ψ'(r) = r / (r̃·(1 + r²/c²))   (→ 1 as r → 0).

So Gauss–Newton and Levenberg–Marquardt minimise the robust loss itself (no reweighting
loop), and the same `RobustLoss.transform` serves the NumPy normal equations and the
JAX residual functions (``xp`` = ``numpy`` or ``jax.numpy``).

Example: c = 1, r = 3: Huber ρ = 5, r̃ = √5 ≈ 2.24, ψ' = 1/√5; Cauchy ρ = log 10 ≈ 2.30.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvr.errors import bad

__all__ = ["LOSSES", "RobustLoss", "EFFICIENCY_95"]

#: the image losses of a fit
LOSSES = ("l2", "huber", "cauchy")
#: the 95 %-efficiency tuning constants k (c = k·σ)
EFFICIENCY_95 = {"huber": 1.345, "cauchy": 2.385}


@dataclass(frozen=True)
class RobustLoss:
    """A robust loss of ``kind`` ``"huber"`` or ``"cauchy"`` with scale ``scale`` > 0
    (residual units)."""

    kind: str
    scale: float

    def __post_init__(self):
        if self.kind not in ("huber", "cauchy"):
            raise bad("RobustLoss", "kind", self.kind, "'huber' or 'cauchy'")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise bad("RobustLoss", "scale", self.scale, "a finite residual scale > 0")

    @staticmethod
    def for_noise(kind: str, sigma: float) -> "RobustLoss":
        """The loss with the 95 %-efficiency scale for Gaussian noise of std ``sigma``."""
        return RobustLoss(kind, EFFICIENCY_95[kind] * float(sigma))

    def transform(self, r, xp=np):
        """``(r̃, ψ'(r))`` elementwise (module docstring)."""
        c = self.scale
        a = xp.abs(r)
        if self.kind == "huber":
            big = a > c
            rt_big = xp.sqrt(xp.maximum(2.0 * c * a - c * c, c * c))
            rt = xp.where(big, xp.sign(r) * rt_big, r)
            return rt, xp.where(big, c / rt_big, 1.0)
        u = (r / c) ** 2
        rt = xp.sign(r) * c * xp.sqrt(xp.log1p(u))
        tiny = a < 1e-6 * c
        safe = xp.where(tiny, 1.0, rt)
        d = xp.where(tiny, 1.0, r / (safe * (1.0 + u)))
        return rt, d

    def rho(self, r, xp=np):
        """ρ(r) (so that ½·Σρ is the loss)."""
        rt, _ = self.transform(r, xp)
        return rt * rt
