"""The unknowns of a fit and the prior on them, written once for NumPy and JAX.

Unknowns: the knot values of q (R×3) and κ (R) on R uniform knots (``docs/theory.md``
§3), kept non-negative by a softplus and scaled by typical magnitudes:

    q_{k,c} = q_scale · softplus(z_{k,c}),   κ_k = κ_scale · softplus(z_{k,3})

``z`` is ``(R, 4)``; the solvers move ``y = z[free].ravel()`` (the free knots' rows), and
``z_fixed`` holds the rest. θ = (q, κ) flattened the same way (index 4k + c, c = 3 for κ)
is what the prior and the posterior speak of.

**The curvature prior** ([`CurvaturePrior`][fit.params.CurvaturePrior]) penalises the second derivative of each
of the four functions f ∈ {q_R, q_G, q_B, κ} of s, made dimensionless first:

    κ̃(s) = κ(s)·L̄,   q̃_c(s) = q_c(s)·L̄/peak,
    prior term of the loss  ½·λ·Σ_f ∫₀¹ (f̃''(s))² ds ≈ ½·λ·Σ_f Σ_{k=1}^{R−2} (Δ²f̃_k)²/h³

with L̄ the mean path length of the training rays in the box (world units), ``peak`` the
largest target radiance and h = 1/(R − 1) the knot spacing: κ̃ is an optical depth along a
typical ray and q̃ the share of the peak radiance that a path of emission q gives, so the
same λ means the same thing on every scene, whatever its units, and at every knot count.
Its null space is the linear functions: a linear ramp costs nothing, so knots that no ray
sees continue their neighbours' line. Every function here takes the array module ``xp``
(``numpy`` or ``jax.numpy``) so the NumPy and the JAX paths share one formula.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["softplus", "sigmoid", "softplus_inv", "logit", "Parametrisation",
           "ColourParametrisation", "CurvaturePrior"]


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


def logit(c, eps: float = 1e-4):
    """``z`` with ``sigmoid(z) = c``, c clipped to [eps, 1 − eps] (NumPy)."""
    c = np.clip(np.asarray(c, dtype=np.float64), eps, 1.0 - eps)
    return np.log(c) - np.log1p(-c)


@dataclass(frozen=True)
class Parametrisation:
    """The softplus map between pre-activations and knot values (module docstring).

    ``free``: bool ``(R,)``, the knots the solver moves; ``q_scale``, ``k_scale``: the
    scales (radiance per world unit, per world unit)."""

    knots: int
    q_scale: float
    k_scale: float
    free: np.ndarray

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

    def theta(self, z, xp=np):
        """θ = (q, κ) of pre-activations ``z``, ``(R, 4)`` (columns q_R, q_G, q_B, κ)."""
        q, k = self.qk(z, xp)
        return xp.concatenate([q, k[:, None]], axis=1)


@dataclass(frozen=True)
class ColourParametrisation(Parametrisation):
    """DiffDVR's parametrisation (Weiss & Westermann 2021): a colour in [0, 1] and an
    absorption per knot, the emission their product,

        c_{k,c} = sigmoid(z_{k,c}),   κ_k = κ_scale · softplus(z_{k,3}),
        q_{k,c} = colour_scale · c_{k,c} · κ_k

    (``colour_scale``: the radiance of colour 1, e.g. the targets' brightest value, so
    that an opaque region, whose radiance tends to q/κ, shows ``colour_scale·c``). Used by
    the DiffDVR Adam baseline only; [`colour`][fit.params.ColourParametrisation.colour] gives the units its prior acts on."""

    colour_scale: float = 1.0

    def colour(self, z, xp=np):
        """The colours ``c (R, 3)`` in [0, 1]."""
        return sigmoid(z[:, :3], xp)

    def qk(self, z, xp=np):
        k = self.k_scale * softplus(z[:, 3], xp)
        return self.colour_scale * self.colour(z, xp) * k[:, None], k

    def chain(self, z, xp=np):
        raise NotImplementedError("ColourParametrisation: q depends on two pre-activations "
                                  "(no elementwise chain rule); only first-order solvers use it")

    def z_of(self, q, k) -> np.ndarray:
        k = np.asarray(k, dtype=np.float64)
        z = np.empty((self.knots, 4))
        z[:, 3] = softplus_inv(k / self.k_scale)
        kk = self.k_scale * softplus(z[:, 3])
        z[:, :3] = logit(np.asarray(q) / (self.colour_scale * kk[:, None]))
        return z

    def flat_z(self) -> np.ndarray:
        z = np.zeros((self.knots, 4))  # colour ½, κ = κ_scale·ln 2
        z[:, 3] = float(softplus_inv(1.0))
        return z


@dataclass(frozen=True)
class CurvaturePrior:
    """The curvature prior of the module docstring on R knots; ``length`` is L̄ (world
    units) and ``peak`` the radiance that makes q dimensionless.

    >>> p = CurvaturePrior(5, length=2.0, peak=1.0)
    >>> p.matrix().shape          # 4 functions × (R − 2) interior knots, 4R unknowns
    (12, 20)
    """

    knots: int
    length: float
    peak: float

    @property
    def units(self) -> np.ndarray:
        """Per column of θ: what makes it dimensionless (L̄/peak for q, L̄ for κ)."""
        return np.array([self.length / self.peak] * 3 + [self.length])

    @property
    def rank(self) -> int:
        """Rank of the penalty: 4·(R − 2) (its null space is the linear functions)."""
        return 4 * max(self.knots - 2, 0)

    def matrix(self) -> np.ndarray:
        """L with ``Σ_f ∫(f̃'')² ds ≈ ‖L·θ‖²`` for θ flattened row-major (index 4k + c):
        ``L[4i + c, 4j + c] = D2[i, j]·u_c/h^{3/2}`` with D2 the (R−2)×R second
        difference and u the [`units`][fit.params.CurvaturePrior.units]."""
        R = self.knots
        h = 1.0 / (R - 1)
        L = np.zeros((self.rank, 4 * R))
        u = self.units / h ** 1.5
        for i in range(R - 2):
            for c in range(4):
                L[4 * i + c, 4 * i + c] = u[c]
                L[4 * i + c, 4 * (i + 1) + c] = -2.0 * u[c]
                L[4 * i + c, 4 * (i + 2) + c] = u[c]
        return L

    def residual(self, theta, xp=np):
        """``L·θ`` for θ ``(R, 4)``: the 4·(R − 2) second differences, dimensionless and
        scaled as [`matrix`][fit.params.CurvaturePrior.matrix] (``‖·‖²`` is the curvature integral)."""
        h = 1.0 / (self.knots - 1)
        d2 = theta[:-2] - 2.0 * theta[1:-1] + theta[2:]
        return (d2 * xp.asarray(self.units / h ** 1.5, dtype=theta.dtype)).ravel()

    def energy(self, theta) -> float:
        """``Σ_f ∫(f̃'')² ds`` of θ ``(R, 4)`` (NumPy)."""
        return float(np.sum(self.residual(np.asarray(theta, np.float64)) ** 2))
