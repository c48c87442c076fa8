"""λ from the data, and error bars on every knot: the Gauss–Newton evidence and posterior.

Linearised at the current knot values θ (4R numbers, index 4k + c; ``fit.params``), the
fit is a linear-Gaussian problem (MacKay 1992, *Bayesian interpolation*):

    data:   r(θ) ~ N(0, σ² I)  over the N residuals that see θ,   β = 1/σ²
    prior:  p(θ) ∝ exp(−½·α·‖L·θ‖²)  (the curvature prior, rank m = 4(R − 2))
    H = JᵀJ (the Gauss–Newton matrix of the residuals, ``NormalBlocks.theta_system``)
    A = β·H + α·LᵀL  (the posterior precision)

The evidence p(images | α, β) is largest where

    γ = 4R − α·tr(A⁻¹LᵀL)        (well-determined parameters)
    α = (m − α·tr(A⁻¹LᵀL)) / ‖L·θ‖²
    β = (N − γ) / Σ r²           (when σ is not given; else β = 1/σ² stays)
    β ≤ 1/σ_q²                   (σ_q = ``problem.noise_floor``, the quantisation noise of
                                  integer targets, ``fit.problem``: σ is never below it)

[`evidence`][fit.evidence.evidence] iterates these to their fixed point at fixed θ; the fit (``fit.driver``)
alternates it with a refit at the new λ. The loss's λ is ``α/(β·M)`` (the loss divides the
data term by the residual count M, ``fit.problem``). [`posterior`][fit.evidence.posterior] gives the one-sigma
values ``sqrt(diag A⁻¹)`` per knot and quantity — the Laplace approximation of the posterior
of θ — and flags the knots whose sigma exceeds their value as *not identifiable* (the
images cannot tell them from zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvr.errors import bad

__all__ = ["Evidence", "evidence", "posterior", "initial_lambda", "LAM_RANGE"]

#: λ is kept within this range (a linear truth has ‖Lθ‖ → 0 and would send α to infinity)
LAM_RANGE = (1e-14, 1e6)


@dataclass
class Evidence:
    """The evidence's fixed point: ``lam`` (the loss's λ), ``alpha``, ``beta`` = 1/σ²,
    ``sigma`` (noise in residual units), ``gamma`` (well-determined parameters of 4R),
    ``sigma_given`` (β was fixed), ``iterations``."""

    lam: float
    alpha: float
    beta: float
    sigma: float
    gamma: float
    sigma_given: bool
    iterations: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _beta(sigma) -> float:
    """β = 1/σ², refused where it is not a finite positive float64 (σ beyond ~1e±150)."""
    with np.errstate(over="ignore", divide="ignore", under="ignore"):
        b = float(1.0 / np.float64(sigma) ** 2) if sigma is not None and sigma > 0 else np.inf
    if not (np.isfinite(b) and b > 0):
        raise bad("evidence", "sigma", sigma, "a noise standard deviation whose square is a "
                                              "finite positive number (about 1e-150 to 1e150)")
    return b


def _trace_term(H, LtL, alpha, beta):
    A = beta * H + alpha * LtL
    scale = float(np.max(np.abs(np.diag(A)))) or 1.0
    A = A + 1e-12 * scale * np.eye(A.shape[0])
    return float(np.trace(np.linalg.solve(A, LtL)))


def evidence(problem, blocks, theta, lam: float, sigma: float | None = None,
             iters: int = 100, rtol: float = 1e-6, fix_lam: bool = False) -> Evidence:
    """The (α, β) fixed point of the module docstring at knot values ``theta`` ``(R, 4)``
    with the data term of ``blocks`` ([`fit.model.NormalBlocks`][fit.model.NormalBlocks] at θ), starting from
    the loss's ``lam``; ``sigma`` fixes β = 1/σ² (residual units); ``fix_lam`` keeps λ
    (only β moves: the noise estimate of a fit with a given λ). An estimated σ is kept at
    or above ``problem.noise_floor`` when the problem has one (8-bit targets: the rounding
    noise Δ/√12 relative to the peak)."""
    H, _, S = blocks.theta_system()
    L = problem.prior.matrix()
    LtL = L.T @ L
    m, P, N, M = problem.prior.rank, H.shape[0], problem.n_data, problem.n_residuals
    EW = float(np.sum((L @ np.asarray(theta, np.float64).ravel()) ** 2))
    S = max(float(S), 1e-300)
    floor = getattr(problem, "noise_floor", None)
    b_max = np.inf if (sigma is not None or not floor) else 1.0 / floor ** 2
    beta = _beta(sigma) if sigma is not None else min(max(N - P, 1) / S, b_max)
    alpha = (float(lam) if fix_lam else max(float(lam), LAM_RANGE[0])) * M * beta
    it = 0
    for it in range(1, iters + 1):
        tr = _trace_term(H, LtL, alpha, beta)
        gamma = P - alpha * tr
        b_new = beta if sigma is not None else min(max(N - gamma, 1.0) / S, b_max)
        if fix_lam:
            a_new = float(lam) * M * b_new
        else:
            a_new = max(m - alpha * tr, 1e-12) / max(EW, 1e-300)
            lo, hi = LAM_RANGE[0] * M * b_new, LAM_RANGE[1] * M * b_new
            a_new = float(np.clip(a_new, lo, hi))
        done = abs(a_new - alpha) <= rtol * alpha and abs(b_new - beta) <= rtol * beta
        alpha, beta = a_new, b_new
        if done:
            break
    tr = _trace_term(H, LtL, alpha, beta)
    return Evidence(lam=float(lam) if fix_lam else alpha / (beta * M), alpha=alpha, beta=beta, sigma=float(beta ** -0.5),
                    gamma=float(P - alpha * tr), sigma_given=sigma is not None, iterations=it)


def initial_lambda(problem, blocks, ratio: float = 0.1) -> float:
    """A starting λ for the evidence iteration: the prior's curvature ``ratio`` times the
    data's, in trace (``λ·M·tr LᵀL = ratio·tr H``). The default 0.1 starts from a strongly
    smoothed fit, a continuation: with a weak prior from the flat start, knots that few
    rays see (the densest values of the engine CT, s ≈ 0.95) were pushed into the
    softplus' flat tail within the first iterations and stayed there (κ error 10 % where
    this start gives 0.4 %, ``docs/fitting.md``)."""
    H, _, _ = blocks.theta_system()
    L = problem.prior.matrix()
    t = float(np.sum(L * L))
    return float(np.clip(ratio * np.trace(H) / max(t * problem.n_residuals, 1e-300), *LAM_RANGE))


def posterior(problem, blocks, theta, lam: float, sigma: float, meat=None, step_score=None) -> dict:
    """The one-sigma values of every knot at ``theta`` ``(R, 4)``: ``sqrt(diag A⁻¹)`` with
    ``A = H/σ² + α·LᵀL``, α = λ·M/σ² (module docstring) — or, given the tile-clustered
    ``meat`` (4R × 4R) and the step's score (4R) of [`fit.sandwich.score_meat`][fit.sandwich.score_meat], the
    error bars that include model error ([`fit.sandwich.model_error_sigma`][fit.sandwich.model_error_sigma]: the
    sandwich spread and the prior's, the step's and the knots' bias), with the Laplace values and the
    parts kept (``"laplace_*"``, ``"spread_*"``, ``"prior_bias_*"``, ``"step_bias_*"``, ``"knot_bias_*"``,
    * = ``absorption`` (R,) / ``emission`` (R, 3)). Returns ``{"absorption": (R,),
    "emission": (R, 3), "identifiable": (R,) bool (every quantity of the knot has
    sigma ≤ value), "absorption_identifiable", "emission_identifiable" (per quantity),
    "sigma": σ, "lam": λ, "method"}``; a knot that neither the images nor the prior
    constrain has infinite sigma."""
    from .sandwich import model_error_sigma

    H, _, _ = blocks.theta_system()
    beta = _beta(sigma)
    L = problem.prior.matrix()
    LtL = L.T @ L
    alpha = lam * problem.n_residuals * beta if lam > 0 else 0.0
    A = beta * H + alpha * LtL
    R = problem.knots
    dead = np.diag(A).reshape(R, 4) <= 0  # no data and no prior on it
    th = np.asarray(theta, np.float64).reshape(R, 4)
    parts = {}
    if meat is None:
        sd = np.sqrt(np.maximum(np.diag(np.linalg.pinv(A, hermitian=True)), 0.0)).reshape(R, 4)
    else:
        sd, parts = model_error_sigma(H, meat, LtL, alpha, beta, th, step_score,
                                      getattr(problem, "observed", None))
        sd = sd.reshape(R, 4)
    sd[dead] = np.inf
    ok = sd <= th
    out = {"absorption": sd[:, 3], "emission": sd[:, :3], "identifiable": ok.all(axis=1),
           "absorption_identifiable": ok[:, 3], "emission_identifiable": ok[:, :3],
           "sigma": float(sigma), "lam": float(lam),
           "method": "laplace" if meat is None else "model_error"}
    for name, v in parts.items():
        v = v.reshape(R, 4)
        out[f"{name}_absorption"], out[f"{name}_emission"] = v[:, 3], v[:, :3]
    return out
