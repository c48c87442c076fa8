"""The unknowns of a fit and the prior on them, written once for NumPy and JAX.

Unknowns: the knot values of q (R×3) and κ (R) on R uniform knots (``docs/theory.md``
§3), kept non-negative by a softplus and scaled by typical magnitudes:

    q_{k,c} = q_scale · softplus(z_{k,c}),   κ_k = κ_scale · softplus(z_{k,3})

``z`` is ``(R, 4)``; the solvers move ``y = z[free].ravel()`` (the free knots' rows), and
``z_fixed`` holds the rest. Every function here takes the array module ``xp`` (``numpy``
or ``jax.numpy``) so the NumPy and the JAX paths share one formula.

The prior (weight λ ≥ 0) is the residual vector

    p(z) = sqrt(λ·M/(R − 1)) · (Δq̂, Δκ̂),   q̂ = q/q_scale = softplus(z[:, :3]), κ̂ likewise

(first differences Δ over the knots, all channels), so that ``½‖p‖²/M`` is the prior term
of the loss ``L = ½·(1/M)·Σ residual² + ½·λ·(1/(R − 1))·Σ (Δq̂)² + (Δκ̂)²`` with M the
number of image residuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["softplus", "sigmoid", "softplus_inv", "Parametrisation"]


def softplus(z, xp=np):
    """``log(1 + e^z)``, stable for any z."""
    return xp.logaddexp(0.0, z)


def sigmoid(z, xp=np):
    """``1/(1 + e^{−z})`` = d softplus/dz, stable for any z."""
    return 0.5 * (1.0 + xp.tanh(0.5 * z))


def softplus_inv(v, floor: float = 1e-4):
    """``z`` with ``softplus(z) = max(v, floor)`` (NumPy; a zero value maps to
    softplus⁻¹(floor) ≈ −9.2, so its gradient is small but not zero)."""
    v = np.maximum(np.asarray(v, dtype=np.float64), floor)
    return np.where(v > 30.0, v, np.log(np.expm1(np.minimum(v, 30.0))))


@dataclass(frozen=True)
class Parametrisation:
    """The softplus map between pre-activations and knot values (module docstring).

    ``free``: bool ``(R,)``, the knots the solver moves; ``q_scale``, ``k_scale``: the
    scales (radiance per world unit, per world unit); ``smoothness``: λ of the prior;
    ``n_residuals``: M, the image residual count the prior is normalised by."""

    knots: int
    q_scale: float
    k_scale: float
    free: np.ndarray
    smoothness: float = 0.0
    n_residuals: int = 1

    @property
    def n_params(self) -> int:
        return 4 * int(np.count_nonzero(self.free))

    @property
    def free_index(self) -> np.ndarray:
        return np.nonzero(self.free)[0]

    # -- z ↔ (q, κ) ---------------------------------------------------------------------
    def qk(self, z, xp=np):
        """``(q (R, 3), κ (R,))`` of pre-activations ``z (R, 4)``."""
        return self.q_scale * softplus(z[:, :3], xp), self.k_scale * softplus(z[:, 3], xp)

    def chain(self, z, xp=np):
        """``(∂q/∂z (R, 3), ∂κ/∂z (R,))``, elementwise."""
        return self.q_scale * sigmoid(z[:, :3], xp), self.k_scale * sigmoid(z[:, 3], xp)

    def z_of(self, q, k) -> np.ndarray:
        """Pre-activations ``(R, 4)`` of knot values (NumPy)."""
        z = np.empty((self.knots, 4))
        z[:, :3] = softplus_inv(np.asarray(q) / self.q_scale)
        z[:, 3] = softplus_inv(np.asarray(k) / self.k_scale)
        return z

    def flat_z(self) -> np.ndarray:
        """The flat start: q = q_scale and κ = κ_scale at every knot."""
        return np.full((self.knots, 4), float(softplus_inv(1.0)))

    # -- y ↔ z --------------------------------------------------------------------------
    def y_of(self, z) -> np.ndarray:
        return np.asarray(z, dtype=np.float64)[self.free].ravel()

    def z_of_y(self, y, z_fixed, xp=np):
        """``z_fixed`` with the free rows replaced by ``y``."""
        if xp is np:
            z = np.array(z_fixed, dtype=np.float64, copy=True)
            z[self.free] = np.asarray(y, dtype=np.float64).reshape(-1, 4)
            return z
        return xp.asarray(z_fixed, dtype=y.dtype).at[self.free_index].set(y.reshape(-1, 4))

    # -- the prior ------------------------------------------------------------------------
    def prior_residual(self, z, xp=np):
        """``p(z)`` of the module docstring: ``4(R − 1)`` values (empty when λ = 0)."""
        if self.smoothness <= 0:
            return xp.zeros((0,), dtype=z.dtype)
        d = xp.concatenate([xp.diff(softplus(z[:, :3], xp), axis=0).ravel(),
                            xp.diff(softplus(z[:, 3], xp))])
        return math.sqrt(self.smoothness * self.n_residuals / (self.knots - 1)) * d

    def prior_sse(self, z) -> float:
        """``Σ (Δq̂)² + (Δκ̂)²`` (NumPy, without λ)."""
        q, k = softplus(np.asarray(z, np.float64)[:, :3]), softplus(np.asarray(z, np.float64)[:, 3])
        return float(np.sum(np.diff(q, axis=0) ** 2) + np.sum(np.diff(k) ** 2))
