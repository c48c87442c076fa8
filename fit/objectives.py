"""What each solver minimises, as JAX functions of the free pre-activations ``y``.

- [`least_squares`][fit.objectives.least_squares] — the residual vector for LM/GN on Dr.Jit: the compressed normal
  equations (the prior inside; rendered by Dr.Jit or, for LM-JAX, by the JAX reference:
  the model's evaluator) or the full residuals ([`fit.model.DrjitModel`][fit.model.DrjitModel]), or
  the plain JVP bridge (``dvr.jax.jax_render_jvp``); for the last two the prior residuals
  ``√(λM)·L·θ`` of [`fit.params`][fit.params] are appended;
- [`l2_loss`][fit.objectives.l2_loss] — the problem's loss L as one scalar (BFGS), gradients from the replayed
  adjoint (``dvr.jax.jax_render_vjp``);
- [`adam_loss`][fit.objectives.adam_loss] — a first-order loss: DiffDVR's (mean |image residual| + ``smooth``
  × mean squared first difference of the colours in [0, 1]) or the plain L1 / L2 image
  loss of the tuned Adam.

The Dr.Jit ones take an ``evaluator``: what renders the training rays — None (this process,
[`fit.model.LocalBlocks`][fit.model.LocalBlocks] and [`fit.model.SeriesRenderer`][fit.model.SeriesRenderer]) or a distributed one
(``fit.distributed.RayBlocks``: the views sharded over Ray workers).

Each takes the prior weight ``lam`` (λ of the loss) and an optional robust loss
(`fit.robust.RobustLoss`, the image residuals ``r`` become ``ψ(r)``) and returns an
[`Objective`][fit.objectives.Objective]: ``fn(y, args) -> (value, None)`` in optimistix's convention, how to turn
the value into the problem's loss (``loss = raw·loss_scale + loss_offset``), and the
renderer-pass counts it accumulates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from dvr.errors import bad
from dvr.jax import CallCounts, jax_render_jvp, jax_render_vjp

from .model import DrjitModel, SeriesRenderer

__all__ = ["Objective", "least_squares", "l2_loss", "adam_loss",
           "JACOBIANS"]

#: the Jacobian paths of LM/GN on Dr.Jit
JACOBIANS = ("compressed", "full", "bridge")


@dataclass
class Objective:
    """A solver's function and its bookkeeping (module docstring). ``size``: the length
    of the residual vector (least squares) or None (a scalar loss)."""

    fn: object
    size: int | None
    counts: CallCounts = field(default_factory=CallCounts)
    model: DrjitModel | None = None
    loss_scale: float = 1.0
    loss_offset: float = 0.0
    gain: float = 1.0
    #: renderer passes spent only on calibrating the LM gain (their own model's counts)
    calibration: CallCounts | None = None

    @property
    def struct(self):
        shape = () if self.size is None else (self.size,)
        return jax.ShapeDtypeStruct(shape, jnp.float32)


def _qk(problem, z_fixed, lam: float = 0.0):
    """``qk(y) -> (q, κ)`` and ``prior(y) -> √(λM)·L·θ(y)`` in JAX."""
    par = problem.params
    zf = jnp.asarray(z_fixed, jnp.float32)
    a = float(np.sqrt(max(lam, 0.0) * problem.n_residuals))

    def qk(y):
        return par.qk(par.z_of_y(y, zf, jnp), jnp)

    def prior(y):
        return a * problem.prior.residual(par.theta(par.z_of_y(y, zf, jnp), jnp), jnp)

    return qk, prior


def _image_residual(f, qk, problem, robust):
    tgt, w = jnp.asarray(problem.res_target), jnp.asarray(problem.res_weight)

    def image_res(y):
        q, k = qk(y)
        r = ((f(q, k) - tgt) * w).ravel()
        return r if robust is None else robust.transform(r, jnp)[0]

    return image_res


def _hit_renderer(problem, evaluator=None):
    """The hit rays of every training view as one renderer (``DrjitRenderer``'s interface)."""
    return SeriesRenderer.hits(problem) if evaluator is None else evaluator.renderer()


def _with_prior(problem, z_fixed, image_res, n_image: int, gain: float, lam: float):
    _, prior = _qk(problem, z_fixed, lam)
    n_prior = problem.prior.rank if lam > 0 else 0

    def fn(y, args):
        r = image_res(y)
        if n_prior:
            r = jnp.concatenate([r, prior(y)])
        return gain * r, None

    return fn, n_image + n_prior


def least_squares(problem, z_fixed, jacobian: str = "compressed", gain: float = 1.0,
                  model: DrjitModel | None = None, *, lam: float = 0.0,
                  robust=None, evaluator=None) -> Objective:
    """LM/GN residuals on Dr.Jit (module docstring); ``model`` reuses a
    [`DrjitModel`][fit.model.DrjitModel] of the same mode, prior, robust loss and evaluator (its cached
    first Jacobian included)."""
    if jacobian not in JACOBIANS:
        raise bad("fit", "jacobian", jacobian, "'compressed' (default), 'full' or 'bridge'")
    if jacobian == "bridge":
        rend = _hit_renderer(problem, evaluator)
        qk, _ = _qk(problem, z_fixed)
        image_res = _image_residual(jax_render_jvp(rend), qk, problem, robust)
        fn, size = _with_prior(problem, z_fixed, image_res, problem.res_target.size, gain, lam)
        return _scaled(problem, Objective(fn, size, rend.counts, None, gain=gain), robust)
    if model is None or model.mode != jacobian or model.lam != lam or model.robust != robust \
            or (evaluator is not None and model.evaluator is not evaluator):
        model = DrjitModel(problem, z_fixed, jacobian, lam=lam, robust=robust, evaluator=evaluator)
    prior_lam = 0.0 if jacobian == "compressed" else lam  # compressed: the prior is in G
    fn, size = _with_prior(problem, z_fixed, model.jax_function(), model.out_size, gain, prior_lam)
    return _scaled(problem, Objective(fn, size, model.counts, model, gain=gain), robust)


def _scaled(problem, obj: Objective, robust=None) -> Objective:
    # optimistix reports ½Σr² of the gained residuals; L = that / (M g²) + the misses' part
    obj.loss_scale = 1.0 / (problem.n_residuals * obj.gain ** 2)
    obj.loss_offset = problem.miss_loss(robust)
    return obj


def l2_loss(problem, z_fixed, scale: float = 1.0, *, lam: float = 0.0, robust=None,
            evaluator=None) -> Objective:
    """``scale``·L (the problem's loss) through the replayed adjoint."""
    rend = _hit_renderer(problem, evaluator)
    qk, prior = _qk(problem, z_fixed, lam)
    image_res = _image_residual(jax_render_vjp(rend), qk, problem, robust)
    M, offset = problem.n_residuals, problem.miss_loss(robust)

    def loss(y, args):
        r = image_res(y)
        out = 0.5 * jnp.sum(r * r) / M + offset
        if lam > 0:
            pr = prior(y)
            out = out + 0.5 * jnp.sum(pr * pr) / M
        return scale * out, None

    return Objective(loss, None, rend.counts, None, loss_scale=1.0 / scale)


def adam_loss(problem, z_fixed, smooth: float = 0.0, params=None, loss: str = "l1", *,
              evaluator=None) -> Objective:
    """A first-order loss through the replayed adjoint: the mean image loss over the M
    residuals, ``l1`` (Σ|r|/M, DiffDVR's) or ``l2`` (½Σr²/M, the problem's L without a
    prior), plus ``smooth`` × the mean over knots and channels of (c_{k+1} − c_k)² with
    c the colours of a [`fit.params.ColourParametrisation`][fit.params.ColourParametrisation] (DiffDVR's prior, in
    its [0, 1] units) — or of q/q_scale for the problem's own parametrisation.
    ``params``: the parametrisation of ``y`` (default the problem's); ``evaluator``: as
    [`least_squares`][fit.objectives.least_squares]."""
    if loss not in ("l1", "l2"):
        raise bad("adam_loss", "loss", loss, "'l1' or 'l2'")
    par = problem.params if params is None else params
    rend = _hit_renderer(problem, evaluator)
    f = jax_render_vjp(rend)
    zf = jnp.asarray(z_fixed, jnp.float32)
    tgt, w = jnp.asarray(problem.res_target), jnp.asarray(problem.res_weight)
    M, q_scale = problem.n_residuals, problem.q_scale
    colour = getattr(par, "colour", None)

    def fn(y, args):
        z = par.z_of_y(y, zf, jnp)
        q, k = par.qk(z, jnp)
        r = (f(q, k) - tgt) * w
        out = jnp.sum(jnp.abs(r)) / M if loss == "l1" else 0.5 * jnp.sum(r * r) / M
        if smooth:
            c = colour(z, jnp) if colour is not None else q / q_scale
            out = out + smooth * jnp.mean(jnp.diff(c, axis=0) ** 2)
        return out, None

    # L2 without a prior is the problem's loss L less the constant of the missed rays
    offset = problem.miss_loss(None) if (loss == "l2" and not smooth) else 0.0
    return Objective(fn, None, rend.counts, None, loss_offset=offset)
