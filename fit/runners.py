"""Solvers driven one iteration at a time: an abstract runner and one subclass per family.

[`AbstractRunner`][fit.runners.AbstractRunner] is what the driver (``fit.driver``) sees: ``step()`` advances one
iteration and returns a [`Step`][fit.runners.Step] (the loss L of the problem and the iterate it was
measured at), ``state_arrays``/``restore_state`` move the solver's state to and from a
checkpoint. Families:

- [`OptxRunner`][fit.runners.OptxRunner] — an optimistix solver (``LevenbergMarquardt``, ``GaussNewton``,
  ``BFGS``) through its ``init``/``step``/``terminate``; least squares use the residual
  vector of an [`fit.objectives.Objective`][fit.objectives.Objective], BFGS a scalar loss;
- [`AdamRunner`][fit.runners.AdamRunner] — Adam (Kingma & Ba 2015) on a scalar loss; it has no convergence
  test of its own (``stops_on_tolerance`` is False). Two set-ups: ``adam``, DiffDVR's
  protocol (its colour parametrisation, [`solver_params`][fit.runners.solver_params]; L1 + 0.4 × colour
  smoothness; lr 0.8; 200 iterations; random start), and ``adam_tuned``, the best Adam we
  found (the problem's parametrisation and flat start like LM, the learning rate and loss
  of `ADAM_TUNED` chosen by ``bench/fit.py --tune-adam`` on another scene, 2000
  iterations unless a time budget ends it first).

[`make_runner`][fit.runners.make_runner] builds the runner of a named solver (`SOLVERS`). A new solver
family is a new subclass here and an entry in [`make_runner`][fit.runners.make_runner].
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from dvr.errors import bad

from . import objectives as obj
from .model import DrjitModel, lm_gain

__all__ = ["SOLVERS", "DEFAULTS", "AbstractRunner", "OptxRunner", "AdamRunner", "Step",
           "make_runner", "solver_params", "ADAM_LR", "ADAM_BETAS", "ADAM_EPS", "ADAM_SMOOTH",
           "ADAM_TUNED"]

SOLVERS = ("lm", "gn", "bfgs", "adam", "adam_tuned", "lm_jax")

#: per-solver defaults: max_steps, rtol, atol
DEFAULTS = {
    "lm": dict(max_steps=150, rtol=1e-5, atol=1e-7),
    "gn": dict(max_steps=150, rtol=1e-5, atol=1e-7),
    "bfgs": dict(max_steps=1000, rtol=1e-6, atol=1e-9),
    "adam": dict(max_steps=200, rtol=0.0, atol=0.0),
    "adam_tuned": dict(max_steps=2000, rtol=0.0, atol=0.0),
    "lm_jax": dict(max_steps=150, rtol=1e-5, atol=1e-7),
}
ADAM_LR = 0.8
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
ADAM_SMOOTH = 0.4  # weight of DiffDVR's colour smoothness prior (mean squared first difference)
#: the tuned Adam's learning rate and loss: the best of ``bench/fit.py --tune-adam`` on
#: the tooth (``docs/generated/bench/adam_tuning.json``; ``tests/docs/test_bench_tables.py``
#: checks that they agree)
ADAM_TUNED = {"lr": 1.0, "loss": "l1"}


@dataclass
class Step:
    """One iteration's outcome: ``done`` (the solver's own convergence test), its
    ``message``, and the problem's loss ``loss`` at the iterate ``y`` (float64)."""

    done: bool
    message: str
    loss: float
    y: np.ndarray


class AbstractRunner(ABC):
    """A solver family driven by ``fit.driver`` (module docstring)."""

    #: whether the driver's tolerance-based stops (convergence, stalling) apply
    stops_on_tolerance = True

    def __init__(self, objective: "obj.Objective"):
        self.objective = objective
        self.compile_s = self.compile_cpu = 0.0

    @property
    def gain(self) -> float | None:
        return self.objective.gain

    @property
    def counts(self):
        return self.objective.counts

    @abstractmethod
    def step(self) -> Step:
        """Advance one iteration."""

    @abstractmethod
    def current_y(self) -> np.ndarray:
        """The iterate the next [`step`][fit.runners.AbstractRunner.step] starts from (float64)."""

    @abstractmethod
    def state_arrays(self) -> list[np.ndarray]:
        """The solver state as arrays (for a checkpoint)."""

    @abstractmethod
    def restore_state(self, arrays: list[np.ndarray]) -> bool:
        """Load [`state_arrays`][fit.runners.AbstractRunner.state_arrays] output; False when it does not fit this solver."""

    def accepted_steps(self) -> int | None:
        return None

    def _timed_compile(self, fn):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        self.compile_s = time.perf_counter() - t
        self.compile_cpu = time.process_time() - c
        return out


class OptxRunner(AbstractRunner):
    """An optimistix solver driven through ``init``/``step``/``terminate``."""

    def __init__(self, solver, objective: "obj.Objective", y0, options: dict | None = None):
        super().__init__(objective)
        self.solver = solver
        self.options = dict(options or {})
        self.tags = frozenset()
        self.y = jnp.asarray(y0, jnp.float32)
        kw = dict(fn=objective.fn, args=None, options=self.options, tags=self.tags)
        self._step = eqx.filter_jit(eqx.Partial(solver.step, **kw))
        self._term = eqx.filter_jit(eqx.Partial(solver.terminate, **kw))
        self.state = solver.init(objective.fn, self.y, None, self.options, objective.struct,
                                 None, self.tags)
        self._compiled = None

    def step(self) -> Step:
        if self._compiled is None:
            self._compiled = self._timed_compile(
                lambda: self._step.lower(y=self.y, state=self.state).compile())
        self.y, self.state, _ = self._compiled(y=self.y, state=self.state)
        done, result = self._term(y=self.y, state=self.state)
        loss = self._raw() * self.objective.loss_scale + self.objective.loss_offset
        return Step(bool(done), str(result) if bool(done) else "", loss, self.current_y())

    def _raw(self) -> float:
        """½·Σ residual² (least squares) or the minimised value, at ``self.y``."""
        fi = self.state.f_info
        if hasattr(fi, "residual"):
            r = fi.residual
            return float(0.5 * jnp.sum(r * r))
        return float(fi.f)

    def current_y(self) -> np.ndarray:
        return np.asarray(self.y, dtype=np.float64)

    def accepted_steps(self):
        n = getattr(self.state, "num_accepted_steps", None)
        return None if n is None else int(n)

    def state_arrays(self) -> list[np.ndarray]:
        return [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(self.state, eqx.is_array))]

    def restore_state(self, arrays: list[np.ndarray]) -> bool:
        dyn, static = eqx.partition(self.state, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dyn)
        if len(leaves) != len(arrays) or any(
                np.shape(a) != np.shape(b) or np.asarray(a).dtype != np.asarray(b).dtype
                for a, b in zip(leaves, arrays)):
            return False
        new = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in arrays])
        self.state = eqx.combine(new, static)
        return True


class AdamRunner(AbstractRunner):
    """Adam on a scalar loss; state: the iterate, first/second moments, step count. The
    loss of a step is that of the iterate *before* its update (where the gradient was
    taken)."""

    stops_on_tolerance = False

    def __init__(self, objective: "obj.Objective", y0, lr=ADAM_LR, betas=ADAM_BETAS,
                 eps=ADAM_EPS):
        super().__init__(objective)
        self.vg = jax.jit(jax.value_and_grad(lambda y: objective.fn(y, None)[0]))
        self.y = np.asarray(y0, dtype=np.float64)
        self.m = np.zeros_like(self.y)
        self.v = np.zeros_like(self.y)
        self.t = 0
        self.lr, self.betas, self.eps = lr, betas, eps
        self._compiled = False

    def step(self) -> Step:
        if not self._compiled:
            self.vg = self._timed_compile(lambda: self.vg.lower(jnp.asarray(self.y, jnp.float32)).compile())
            self._compiled = True
        val, g = self.vg(jnp.asarray(self.y, jnp.float32))
        g = np.asarray(g, dtype=np.float64)
        y_before = self.y.copy()
        b1, b2 = self.betas
        self.t += 1
        self.m = b1 * self.m + (1 - b1) * g
        self.v = b2 * self.v + (1 - b2) * g * g
        mh = self.m / (1 - b1 ** self.t)
        vh = self.v / (1 - b2 ** self.t)
        self.y = self.y - self.lr * mh / (np.sqrt(vh) + self.eps)
        loss = float(val) * self.objective.loss_scale + self.objective.loss_offset
        return Step(False, "", loss, y_before)

    def current_y(self) -> np.ndarray:
        return self.y.copy()

    def state_arrays(self):
        return [self.m, self.v, np.asarray(self.t)]

    def restore_state(self, arrays) -> bool:
        if len(arrays) != 3 or np.shape(arrays[0]) != self.y.shape:
            return False
        self.m, self.v = np.asarray(arrays[0], np.float64), np.asarray(arrays[1], np.float64)
        self.t = int(arrays[2])
        return True


def solver_params(problem, solver: str):
    """The parametrisation a solver moves: the problem's ([`fit.params.Parametrisation`][fit.params.Parametrisation]), or for ``adam`` DiffDVR's [`fit.params.ColourParametrisation`][fit.params.ColourParametrisation]
    with colour 1 at the targets' brightest RGB value."""
    if solver != "adam":
        return problem.params
    from .params import ColourParametrisation

    par = problem.params
    scale = float(np.max(problem.targets[..., :3])) or 1.0
    return ColourParametrisation(par.knots, par.q_scale, par.k_scale, par.free, colour_scale=scale)


def make_runner(problem, solver: str, z_fixed, y0, *, rtol: float, atol: float,
                jacobian: str = "compressed", linear_solver=None, gain: float | None = None,
                adam_smooth: float = ADAM_SMOOTH, adam_lr: float | None = None,
                adam_loss: str | None = None, lm_tau: float | None = None,
                lam: float = 0.0, robust=None,
                evaluator=None, blocks_from: DrjitModel | None = None) -> AbstractRunner:
    """The runner of ``solver`` (`SOLVERS`) on ``problem`` from the iterate ``y0``,
    with the prior weight ``lam`` and the robust loss ``robust`` (None: least squares;
    both Adams have their own losses and ignore both).

    LM (and LM-JAX) scale the residuals by [`fit.model.lm_gain`][fit.model.lm_gain] (``gain``: the value
    a checkpoint recorded, else calibrated here from the first Jacobian, which LM then
    reuses, with the damping ``lm_tau``); the linear solver is ``lineax.Normal(lineax.Cholesky())`` (on the M×P systems
    ~10× faster than QR, whose XLA CPU implementation was also 2.4× slower on the tiny
    compressed system). ``evaluator``: what renders the ray blocks of the compressed
    models ([`fit.model.LocalBlocks`][fit.model.LocalBlocks] on Dr.Jit by default; LM-JAX's is a
    `fit.reference_blocks.ReferenceBlocks`; a ``fit.distributed.RayBlocks`` shards
    them over Ray workers, and then also renders for BFGS, Adam and the ``full``/``bridge``
    Jacobians); ``blocks_from``: a model whose cached
    normal-equation sums (same robust loss) the new one may reuse."""
    if solver not in SOLVERS:
        raise bad("fit", "solver", solver, f"one of {list(SOLVERS)}")
    if solver in ("lm", "gn", "lm_jax"):
        if solver == "lm_jax" and evaluator is None:
            from .reference_blocks import ReferenceBlocks

            evaluator = ReferenceBlocks(problem)
        compressed = jacobian == "compressed" or solver == "lm_jax"
        model = None
        if compressed or gain is None:
            model = DrjitModel(problem, z_fixed, "compressed", lam=lam, robust=robust,
                               evaluator=evaluator)
            model.share_blocks(blocks_from)
        cal = None
        if gain is None:
            if solver == "gn":
                gain = 1.0  # Gauss–Newton is invariant to the residual scale
            else:
                model.mark_evaluated(y0)
                gain = lm_gain(model, y0, lm_tau)
                cal = model
        objective = obj.least_squares(problem, z_fixed, "compressed" if compressed else jacobian,
                                      gain, model if compressed else None, lam=lam, robust=robust,
                                      evaluator=evaluator)
        if cal is not None and objective.model is not cal:
            objective.calibration = cal.counts  # replays that only set the gain
        ls = linear_solver if linear_solver is not None else lx.Normal(lx.Cholesky())
        cls = optx.GaussNewton if solver == "gn" else optx.LevenbergMarquardt
        return OptxRunner(cls(rtol=rtol, atol=atol, linear_solver=ls), objective, y0,
                          {"jac": "fwd"})
    if solver == "bfgs":
        # optimistix BFGS starts from an identity inverse Hessian, so the loss should have
        # O(1) curvature: minimise M·L (L itself gave 1e-4 steps)
        objective = obj.l2_loss(problem, z_fixed, scale=float(problem.n_residuals), lam=lam,
                                robust=robust, evaluator=evaluator)
        return OptxRunner(optx.BFGS(rtol=rtol, atol=atol), objective, y0)
    if solver == "adam":
        return AdamRunner(obj.adam_loss(problem, z_fixed, adam_smooth,
                                        solver_params(problem, solver), "l1",
                                        evaluator=evaluator), y0,
                          lr=ADAM_LR if adam_lr is None else adam_lr)
    return AdamRunner(obj.adam_loss(problem, z_fixed, 0.0, problem.params,
                                    adam_loss or ADAM_TUNED["loss"], evaluator=evaluator), y0,
                      lr=ADAM_TUNED["lr"] if adam_lr is None else adam_lr)
