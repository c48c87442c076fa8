"""The fit loop: [`fit`][fit] runs a solver on a [`fit.problem.FitProblem`][fit.problem.FitProblem].

Solvers (``fit.runners``): ``"lm"`` — optimistix ``LevenbergMarquardt`` on the Dr.Jit
renderer (Jacobian path ``jacobian=``: ``"compressed"`` normal equations, default;
``"full"`` residuals; ``"bridge"`` JVPs, see [`fit.model`][fit.model]); ``"gn"`` — Gauss–Newton,
same residuals; ``"bfgs"`` — optimistix BFGS with gradients from the replayed adjoint;
``"adam"`` — the DiffDVR first-order baseline (Adam, lr 0.8, β = (0.9, 0.999), 200
iterations, DiffDVR's colour parametrisation, L1 + ``adam_smooth`` × colour smoothness,
random normal start from the seed); ``"adam_tuned"`` — Adam with the tuned learning
rate and loss on the problem's parametrisation (``fit.runners``); ``"lm_jax"`` — the same
LM on the same compressed normal equations, rendered by the pure-JAX reference. All give the same iterates
(LM/GN, all Jacobian paths) up to float32 round-off.

Every iteration: loss, held-out PSNR (when the problem has held-out views), a checkpoint
(``fit.checkpoint``), the progress bar and an optional ``callback(info)``. Stopping: the
solver's rtol/atol test, ``max_steps`` (total iterations), ``time_budget`` (solver
seconds of this call, as the trace counts them), stalling (no 0.1 % progress in
``patience`` iterations), ``ftol``, Ctrl-C (first: finish the iteration and stop; second:
stop at once) or a ``KeyboardInterrupt`` raised by the callback — in every case the best iterate is kept.

**Rounds: λ from the evidence, the robust scale from the residuals.** With
``problem.smoothness = "auto"`` the fit runs in rounds: a solve at the current λ until it
converges or stalls, then λ moves to the evidence's fixed point at the solution
([`fit.evidence.evidence`][fit.evidence.evidence]) and the solver restarts there, until λ changes by less
than 25 % (at most `MAX_ROUNDS` rounds; the first λ is [`fit.evidence.initial_lambda`][fit.evidence.initial_lambda] from the flat start, a continuation, and the evidence at the start for
``init="scene"``). A robust loss with unknown noise takes its scale ``c = k·σ̂`` from the
residuals' median absolute deviation (σ̂ = 1.4826·MAD) at the start and again at the end
of each round. Losses of different rounds are different functions: the best iterate
is the best of the last round. At the end, [`fit.evidence.posterior`][fit.evidence.posterior] gives every
knot's one-sigma value (``FitResult.uncertainty``) with the noise given or estimated.

**Workers.** ``workers=N`` (a local Ray cluster, started and stopped here) or
``ray_address=ADDR`` (an existing cluster) shard the training views over Ray actors
([`fit.distributed`][fit.distributed]): the solver stays here, each actor renders its views and sends
back their per-block normal equations (LM/GN) or images and VJPs (BFGS/Adam), summed here
in a fixed block order, so LM/GN take the same steps as in one process. The checkpoint is
written here, and a run can be resumed with or without workers.

Time: ``solve_seconds`` counts everything a solver does after the shared set-up of the
problem — the LM gain calibration and the evidence's Jacobian replays, every iteration's
renders, replays and line searches, the final posterior — except compilation,
reported as ``compile_seconds`` (JAX's and Dr.Jit's; CPU seconds keep Dr.Jit's, which it
reports as wall-clock time), and the held-out evaluation and checkpoint writing of
the trace.
"""

from __future__ import annotations

import hashlib
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dvr.errors import bad
from dvr.march import CompileClock
from dvr.model import TransferFunction

from .blas import blas_threads
from .checkpoint import CHECKPOINT_NAME, check_checkpoint, load_checkpoint, save_checkpoint
from .evidence import evidence, initial_lambda, posterior
from dvr.interrupts import is_interrupt, sigint_to_flag
from .metrics import psnr
from .model import LM_TAU, DrjitModel, LocalBlocks, SeriesRenderer
from .problem import FitProblem
from .robust import EFFICIENCY_95, RobustLoss
from .sandwich import fine_step_images, peer_images, score_meat
from .runners import ADAM_SMOOTH, ADAM_TUNED, DEFAULTS, SOLVERS, AdamRunner, make_runner, solver_params

__all__ = ["fit", "FitResult", "fingerprint", "MAX_ROUNDS"]

_COUNT_KEYS = ("forward", "adjoint", "jvp", "jacobian", "calibration_jacobian")
#: most solve rounds of an automatic λ / robust scale
MAX_ROUNDS = 6
#: a round ends the rounds when λ moved by less than this factor and the robust scale by
#: less than 10 %
LAM_SETTLED = 1.25


@dataclass
class FitResult:
    """Outcome of [`fit`][fit].

    ``z_best``: pre-activations (R, 4) of the best iterate (lowest loss L);
    ``tf``: its transfer function; ``history``: one dict per iteration (``iteration``,
    ``seconds`` — cumulative solver time, see the module docstring —, ``loss``,
    ``heldout_psnr``); ``status``: ``converged``, ``stalled``, ``max_steps``,
    ``time_budget`` or ``interrupted``."""

    solver: str
    problem: FitProblem
    z_best: np.ndarray
    tf: TransferFunction
    best_loss: float
    best_iteration: int
    iterations: int
    accepted_steps: int | None
    status: str
    history: list
    renderer_calls: dict
    solve_seconds: float
    solve_cpu_seconds: float
    wall_seconds: float
    compile_seconds: float
    seed: int
    init: str
    resumed_from: int | None = None
    options: dict = field(default_factory=dict)
    message: str = ""
    #: one-sigma values per knot (``fit.evidence.posterior``), or None
    uncertainty: dict | None = None
    #: the rounds: λ, robust scale, iterations, and the final noise estimate
    evidence: dict | None = None
    #: held-out PSNR (dB) of the best iterate, when the problem has held-out views
    heldout_psnr: float | None = None


def fingerprint(problem: FitProblem, solver: str, init: str, seed: int, jacobian: str) -> str:
    """A hash of everything that makes a fit the same problem: the volume (values, value
    range, spacing, origin), every camera (eye, target, up, projection, fov or height,
    size), the targets, weights and free knots, the settings, and the solver's options."""
    h = hashlib.sha1()
    v = problem.volume
    h.update(np.ascontiguousarray(v.data).tobytes())
    h.update(repr((v.data.shape, v.value_range, v.spacing, v.origin)).encode())
    h.update(problem.targets.tobytes())
    h.update(problem.free.tobytes())
    cams = [(c.eye, c.target, c.up, c.projection, c.fov, c.height, c.width, c.height_px)
            for c in problem.cameras]
    h.update(repr((solver, init, int(seed), jacobian, problem.knots, problem.smoothness,
                   problem.loss, sorted(problem.settings.as_dict().items()), cams)).encode())
    for extra in (problem.weights, problem.noise):
        h.update(b"-" if extra is None else np.ascontiguousarray(extra, np.float64).tobytes())
    if getattr(problem, "quantisation", None) is not None:  # (float targets hash as they did)
        h.update(repr(("quantisation", problem.quantisation)).encode())
    if problem.is_series:  # (a single volume hashes as it always did)
        for w in problem.volumes[1:]:
            h.update(np.ascontiguousarray(w.data).tobytes())
        h.update(repr((problem.view_volumes, problem.heldout_volumes)).encode())
    return h.hexdigest()


def heldout_fingerprint(problem: FitProblem) -> str:
    """A hash of the held-out views (cameras and target images): a checkpoint records it
    (meta ``heldout_fingerprint``), and a resumed fit refuses other held-out targets.
    Kept apart from [`fingerprint`][fit.driver.fingerprint], so checkpoints written before it still resume."""
    h = hashlib.sha1()
    h.update(repr([(c.eye, c.target, c.up, c.projection, c.fov, c.height, c.width, c.height_px)
                   for c in problem.heldout]).encode())
    if problem.heldout_targets is not None:
        h.update(np.ascontiguousarray(problem.heldout_targets, np.float32).tobytes())
    return h.hexdigest()


def loss_trend(history: list, n: int = 5) -> str:
    """The loss's mean relative change per iteration over the last ``n`` iterations of
    ``history`` (dicts with ``loss``), e.g. ``"-12%/it"``; ``"-"`` before two finite
    positive losses. The progress bar shows it instead of an ETA where the stopping
    iteration is not known in advance."""
    ls = [h["loss"] for h in history[-(n + 1):]
          if h.get("loss") is not None and np.isfinite(h["loss"]) and h["loss"] > 0]
    if len(ls) < 2:
        return "-"
    rate = (ls[-1] / ls[0]) ** (1.0 / (len(ls) - 1)) - 1.0
    return f"{100 * rate:+.2g}%/it"


def _validate(problem, solver, max_steps, rtol, atol, time_budget, init):
    if solver not in SOLVERS:
        raise bad("fit", "solver", solver, f"one of {list(SOLVERS)}")
    if not isinstance(problem, FitProblem):
        raise bad("fit", "problem", problem, "a fit.FitProblem")
    d = DEFAULTS[solver]
    max_steps = d["max_steps"] if max_steps is None else max_steps
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise bad("fit", "max_steps", max_steps, "an integer >= 1")
    out = [int(max_steps)]
    for name, v, dv in (("rtol", rtol, d["rtol"]), ("atol", atol, d["atol"])):
        v = dv if v is None else v
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            raise bad("fit", name, v, "a finite tolerance >= 0")
        out.append(float(v))
    if time_budget is not None and (isinstance(time_budget, bool) or not isinstance(
            time_budget, (int, float, np.integer, np.floating))
            or not (np.isfinite(time_budget) and time_budget > 0)):
        raise bad("fit", "time_budget", time_budget, "seconds > 0 (a number) or None")
    if init not in ("flat", "scene"):
        raise bad("fit", "init", init, "'flat' or 'scene'")
    if solver == "lm_jax" and problem.is_series:
        raise bad("fit", "solver", solver, "a Dr.Jit solver (lm, gn, bfgs, adam) for a volume "
                                           "series: lm_jax renders a single volume")
    return out


def fit(problem: FitProblem, solver: str = "lm", *, workers: int | None = None,
        ray_address: str | None = None, **options) -> FitResult:
    """Fit the problem's transfer function (keyword options: `_fit`). NumPy's
    OpenBLAS runs single-threaded meanwhile (``fit.blas``): beside Dr.Jit's and XLA's
    thread pools on two cores, its threads made a 257² Cholesky take 170 ms instead of 1.
    Dr.Jit's kernel compilation is timed meanwhile (``dvr.march.CompileClock``) and
    reported with JAX's in ``compile_seconds``, apart from the solver's time.

    ``workers``: shard the training views over this many Ray actors (a local cluster is
    started, unless Ray is running in this process already or ``ray_address`` names a
    cluster to join; the one started here is stopped at the end); see the module
    docstring and [`fit.distributed`][fit.distributed]. Needs the ``ray`` extra."""
    with blas_threads(1), CompileClock() as clock:
        if workers is None and ray_address is None:
            return _fit(problem, solver, clock, **options)
        if solver not in SOLVERS:
            raise bad("fit", "solver", solver, f"one of {list(SOLVERS)}")
        if solver == "lm_jax":
            raise bad("fit", "solver", solver, "a Dr.Jit solver (lm, gn, bfgs, adam, adam_tuned) "
                                               "with workers: lm_jax renders with JAX in this process")
        if options.get("evaluator") is not None:
            raise bad("fit", "evaluator", options["evaluator"], "None with workers or ray_address "
                                                               "(they make their own)")
        options.pop("evaluator", None)
        from .distributed import sharded_evaluator  # Ray is optional: imported only here

        with sharded_evaluator(problem, workers, ray_address) as ev:
            return _fit(problem, solver, clock, evaluator=ev, **options)


def _fit(problem: FitProblem, solver: str, clock: CompileClock, *, init: str = "flat", seed: int = 0,
        max_steps: int | None = None, time_budget: float | None = None,
        rtol: float | None = None, atol: float | None = None, run_dir=None,
        resume: bool = False, checkpoint: bool = True, callback=None, progress: bool = True,
        jacobian: str = "compressed", linear_solver=None, trace_heldout: bool = True,
        patience: int | None = None, stall_rtol: float = 1e-3, ftol: float = 1e-12,
        adam_smooth: float = ADAM_SMOOTH, adam_lr: float | None = None,
        adam_loss: str | None = None, heldout_every: int = 1,
        lm_tau: float | None = None, evaluator=None) -> FitResult:
    """Fit the problem's transfer function (see the module docstring).

    Args:
        problem: the [`FitProblem`][fit.problem.FitProblem].
        solver: one of ``lm``, ``gn``, ``bfgs``, ``adam``, ``adam_tuned``, ``lm_jax``.
        init: ``"flat"`` (q = q_scale, κ = κ_scale everywhere) or ``"scene"`` (the
            problem's ``init_tf``). The DiffDVR Adam (``adam``) ignores it: its start is
            random normal pre-activations drawn from ``seed``.
        seed: seeds every random choice (Adam's start); the same seed gives the same run
            (up to Dr.Jit's float32 scatter order in the adjoint, which is not
            deterministic).
        max_steps: total iterations (default per solver: ``fit.runners.DEFAULTS``).
        time_budget: stop after this many solver seconds of this call (the trace's clock:
            compilation and the held-out renders not counted; None: no limit).
        rtol, atol: optimistix stopping tolerances (Cauchy test on y and the residuals).
        run_dir: where ``checkpoint.npz`` goes (None: no checkpoints).
        resume: continue from ``run_dir/checkpoint.npz`` (exact solver state); refused
            for a checkpoint of another problem ([`fingerprint`][fit.driver.fingerprint]).
        callback: ``callback(info: dict)`` after every iteration; raising
            KeyboardInterrupt there stops the fit like Ctrl-C.
        jacobian: ``"compressed"``, ``"full"`` or ``"bridge"`` (LM/GN).
        linear_solver: a lineax solver for LM/GN (default ``Normal(Cholesky())``).
        trace_heldout: render the held-out views after every iteration (for the trace);
            ``heldout_every``: only after every n-th one (large views are slow to render).
            ``FitResult.heldout_psnr`` is always the best iterate's.
        patience, stall_rtol: LM/GN/BFGS/lm_jax also stop ("stalled") when the best loss
            has not dropped by the fraction ``stall_rtol`` (default 0.1 %) within
            ``patience`` iterations (default 10; BFGS 200, its progress comes in bursts):
            at float32 round-off optimistix keeps taking or rejecting tiny steps and its
            own Cauchy test rarely fires.
        ftol: they stop ("converged") once the loss L (½·mean squared residual) is below
            this: 1e-12 is an RMS residual of 1.4e-6 of the peak radiance, ~117 dB, beyond
            which exact synthetic targets only lose float32 digits.
        adam_smooth, adam_lr, adam_loss: the DiffDVR Adam's prior weight and the Adams'
            learning rate and loss (``l1``/``l2``, tuned Adam only); defaults in
            ``fit.runners``.
        lm_tau: LM's initial damping relative to the mean curvature
            ([`fit.model.lm_gain`][fit.model.lm_gain], default ``fit.model.LM_TAU``).
        evaluator: what renders the training rays (None: this process; a
            ``fit.distributed.RayBlocks``: Ray workers), shared by every model of the fit
            and by the renderer of BFGS and the Adams.
    """
    t_wall = time.perf_counter()
    max_steps, rtol, atol = _validate(problem, solver, max_steps, rtol, atol, time_budget, init)
    ck_path = None if run_dir is None else Path(run_dir) / CHECKPOINT_NAME
    if resume and ck_path is None:
        raise bad("fit", "resume", resume, "False, or True together with run_dir")
    fp = fingerprint(problem, solver, init, seed,
                     jacobian + (f"/{adam_smooth}/{adam_lr}/{adam_loss}" if "adam" in solver
                                 else ""))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2 ** 63:
        raise bad("fit", "seed", seed, "an integer from 0 to 2**63 - 1 (--seed)")
    if adam_lr is not None and (isinstance(adam_lr, bool) or not isinstance(adam_lr, (int, float))
                                or not (np.isfinite(adam_lr) and adam_lr > 0)):
        raise bad("fit", "adam_lr", adam_lr, "a learning rate > 0 or None (the default)")
    hfp = heldout_fingerprint(problem)
    if patience is None:
        patience = 200 if solver == "bfgs" else 10
    if isinstance(heldout_every, bool) or not isinstance(heldout_every, (int, np.integer)) \
            or heldout_every < 1:
        raise bad("fit", "heldout_every", heldout_every, "an integer >= 1")
    if lm_tau is not None and not (np.isfinite(lm_tau) and lm_tau > 0):
        raise bad("fit", "lm_tau", lm_tau, "a damping > 0 or None (the default)")

    # -- start point (in the pre-activations of the solver's parametrisation) --------
    par = solver_params(problem, solver)
    if solver == "adam":
        z0 = np.random.default_rng(int(seed)).standard_normal((problem.knots, 4))
    else:
        z0 = problem.start_z(init)
    z_fixed = z0.copy()
    y0 = par.y_of(z0)

    meta0, arrays0 = None, None
    if resume:
        meta0, arrays0 = load_checkpoint(ck_path)
        if meta0.get("fingerprint") != fp:
            raise bad("fit", "resume", str(ck_path),
                      "a checkpoint of the same problem, solver, init and seed (this one was "
                      f"written by solver {meta0.get('solver')!r}, init {meta0.get('init')!r}, "
                      f"seed {meta0.get('seed')!r} or for another volume, other views, "
                      "targets, knots or settings)")
        ho_fp = meta0.get("heldout_fingerprint")
        if ho_fp is not None and ho_fp != hfp:
            raise bad("fit", "resume", str(ck_path),
                      "a checkpoint of the same held-out views (these held-out targets or "
                      "cameras differ from the ones the checkpoint's run was validated on; "
                      "use --overwrite to start again)")
        check_checkpoint(ck_path, meta0, arrays0, y0.size, z_fixed.shape)
        z_fixed = np.asarray(arrays0["z_fixed"], dtype=np.float64)
        y0 = np.asarray(arrays0["y"], dtype=np.float64)

    first_order = "adam" in solver
    t_setup, c_setup = time.perf_counter(), time.process_time()
    evaluators: dict = {}
    shared = evaluator  # a given one (Ray workers): also the renderer of the Adams

    def evaluator():
        """The one block evaluator every compressed model of this fit shares (built on
        first use): the given one, LM-JAX's JAX reference, else Dr.Jit."""
        if "ev" not in evaluators:
            if shared is not None:
                evaluators["ev"] = shared
            elif solver == "lm_jax":
                from .reference_blocks import ReferenceBlocks

                evaluators["ev"] = ReferenceBlocks(problem)
            else:
                evaluators["ev"] = LocalBlocks(problem)
        return evaluators["ev"]

    def _model(lam_, robust_) -> DrjitModel:
        return DrjitModel(problem, z_fixed, "compressed", lam=lam_, robust=robust_,
                          evaluator=evaluator())

    kind = None if problem.loss == "l2" else problem.loss
    rounds = not first_order and (problem.auto_smoothness or (kind and problem.noise_sigma is None))
    extra_models: list = []  # models that only served the evidence or the robust scale
    if meta0 is not None:
        rnd, lam, scale = int(meta0.get("round", 0)), float(meta0["lam"]), meta0.get("robust_scale")
        round_log = list(meta0.get("rounds", []))
    else:
        rnd, round_log = 0, []
        scale = None
        if kind and problem.noise_sigma:
            scale = EFFICIENCY_95[kind] * problem.noise_sigma
        elif kind and not first_order:  # from the residuals at the start: wide, but
            extra_models.append(_model(0.0, None))  # outliers far beyond it
            scale = _mad_scale(kind, problem, extra_models[-1], y0)
        lam = 0.0 if first_order else problem.smoothness
        if not first_order and problem.auto_smoothness:
            extra_models.append(_model(0.0, None))
            blocks0 = extra_models[-1].blocks_at(y0)
            lam = initial_lambda(problem, blocks0)
            if init == "scene":  # a start that may be right already: its own evidence
                lam = evidence(problem, blocks0, problem.params.theta(z0), lam,
                               problem.noise_sigma).lam

    def robust_of(c):
        return None if (kind is None or c is None) else RobustLoss(kind, float(c))

    def build(y, gain, previous=None):
        return make_runner(problem, solver, z_fixed, y, rtol=rtol, atol=atol, jacobian=jacobian,
                           linear_solver=linear_solver, gain=gain, adam_smooth=adam_smooth,
                           adam_lr=adam_lr, adam_loss=adam_loss, lm_tau=lm_tau, lam=lam,
                           robust=robust_of(scale),
                           evaluator=None if (first_order and shared is None) else evaluator(),
                           blocks_from=previous)

    runner = build(y0, None if meta0 is None else meta0.get("gain"),
                   extra_models[-1] if extra_models else None)
    # LM gain calibration, the first λ: counted below; compilation apart
    # (Dr.Jit reports its compilation in wall-clock time: CPU seconds keep it)
    jax_compile = getattr(evaluators.get("ev"), "compile_s", 0.0)
    compile_s = clock.take() + jax_compile
    setup_s = time.perf_counter() - t_setup - compile_s
    setup_cpu = time.process_time() - c_setup - jax_compile
    ho_rend = (SeriesRenderer(problem.volumes, problem.heldout, problem.heldout_volumes,
                              problem.knots, problem.settings)
               if (problem.heldout and trace_heldout) else None)

    history: list = []
    it0 = 0
    best = {"loss": float("inf"), "y": np.asarray(y0, np.float64), "it": 0}
    solve_s, solve_cpu = setup_s, setup_cpu
    calls0: dict = {}
    resumed_from = None
    if meta0 is not None:
        it0 = resumed_from = int(meta0["iteration"])
        history = list(meta0.get("history", []))
        best = {"loss": float(meta0["best_loss"]), "y": np.asarray(arrays0["y_best"], np.float64),
                "it": int(meta0["best_iteration"])}
        solve_s += float(meta0.get("solve_seconds", 0.0))
        solve_cpu += float(meta0.get("solve_cpu_seconds", 0.0))
        calls0 = dict(meta0.get("renderer_calls", {}))
        n_state = int(meta0.get("n_state", 0))
        st = [arrays0[f"state_{i:03d}"] for i in range(n_state)]
        if n_state and runner.restore_state(st):
            model = runner.objective.model
            if model is not None:
                model.mark_evaluated(runner.current_y())  # the restored state linearises there
        else:
            warnings.warn("fit: the checkpoint's solver state does not fit this solver; "
                          "continuing from its current iterate with a fresh solver state")

    def calls():
        c = runner.counts.as_dict()  # lm_jax: passes of the JAX reference
        out = {k: int(calls0.get(k, 0)) + int(c.get(k, 0)) for k in _COUNT_KEYS}
        cal = runner.objective.calibration
        side = [m.counts for m in extra_models] + ([cal] if cal is not None else [])
        # Dr.Jit passes that only set the LM gain, the evidence's λ or the robust scale
        out["calibration_jacobian"] += sum(c.jacobian for c in side)
        out["forward"] += sum(c.forward for c in side)
        if not out["calibration_jacobian"]:
            out.pop("calibration_jacobian")
        return out

    def side_model():
        """A compressed model at the current λ and robust loss whose cached blocks the
        evidence and the posterior can use (the LM's own, when it is one)."""
        m = runner.objective.model
        if m is not None and m.mode == "compressed" and m.lam == lam and m.robust == robust_of(scale):
            return m
        m = _model(lam, robust_of(scale))
        m.share_blocks(runner.objective.model)
        extra_models.append(m)
        return m

    def next_round(y):
        """``(λ, scale)`` of the next round, or None when they have settled."""
        m = side_model()
        new_scale = scale
        if kind is not None and problem.noise_sigma is None:
            new_scale = _mad_scale(kind, problem, m, y)
        new_lam = lam
        if problem.auto_smoothness:
            theta = par.theta(par.z_of_y(y, z_fixed))
            new_lam = evidence(problem, m.blocks_at(y), theta, lam, problem.noise_sigma).lam
        lam_moved = abs(np.log(max(new_lam, 1e-300) / max(lam, 1e-300))) > np.log(LAM_SETTLED)
        scale_moved = new_scale is not None and (scale is None or abs(new_scale / scale - 1) > 0.1)
        return (new_lam, new_scale) if (lam_moved or scale_moved) else None

    last_psnr = {"y": None, "v": None}

    def heldout_psnr(y):
        if ho_rend is None:
            return None
        if last_psnr["y"] is not None and np.array_equal(last_psnr["y"], y):
            return last_psnr["v"]
        q, k = par.qk(par.z_of_y(y, z_fixed))
        img = ho_rend.render(q, k).reshape(problem.heldout_targets.shape)
        v = psnr(img, problem.heldout_targets)
        last_psnr.update(y=y.copy(), v=v)
        return v

    def save(it, status):
        if ck_path is None or not checkpoint:
            return
        st = runner.state_arrays()
        if sum(a.nbytes for a in st) > 256 * 2 ** 20:
            st = []  # too big (lm_jax's linearisation): resume from the iterate, fresh state
        meta = {"solver": solver, "init": init, "seed": int(seed), "iteration": it,
                "best_loss": best["loss"], "best_iteration": best["it"], "history": history,
                "solve_seconds": solve_s, "solve_cpu_seconds": solve_cpu,
                "renderer_calls": calls(), "fingerprint": fp, "n_state": len(st),
                "heldout_fingerprint": hfp,
                "status": status, "jacobian": jacobian, "gain": runner.gain,
                "knots": problem.knots, "round": rnd, "lam": lam, "robust_scale": scale,
                "rounds": round_log}
        arrays = {"y": runner.current_y(), "y_best": best["y"], "z_fixed": z_fixed}
        arrays.update({f"state_{i:03d}": a for i, a in enumerate(st)})
        save_checkpoint(ck_path, meta, arrays)

    flag = {"stop": False, "abort": False}
    stall = {"ref": best["loss"], "it": it0}
    status, message = "max_steps", ""
    it = it_round = it0
    bar = None
    if progress:
        from tqdm import tqdm
        # a total (and so an ETA) only where the run will take every one of max_steps:
        # a solver that stops on its tolerances or a time budget usually stops earlier
        known = not runner.stops_on_tolerance and time_budget is None
        bar = tqdm(total=max_steps if known else None, initial=min(it0, max_steps),
                   desc=f"fit {solver}", unit="it", dynamic_ncols=True, file=sys.stderr)
    s_call = solve_s  # the budget counts this call's solver seconds
    fresh = True  # the runner's first step compiles it
    try:
        with sigint_to_flag(flag):
            while it < max_steps:
                t0, c0 = time.perf_counter(), time.process_time()
                stp = runner.step()
                dt, dc = time.perf_counter() - t0, time.process_time() - c0
                if fresh:
                    dt -= runner.compile_s  # report compilation separately
                    dc -= runner.compile_cpu
                    compile_s += runner.compile_s
                    fresh = False
                dj = clock.take()  # Dr.Jit kernels compiled in this iteration
                dt, compile_s = dt - dj, compile_s + dj
                solve_s += dt
                solve_cpu += dc
                it += 1
                loss_y, y_now = stp.loss, stp.y
                if np.isfinite(loss_y) and loss_y < best["loss"]:
                    best = {"loss": float(loss_y), "y": y_now.copy(), "it": it}
                hp = heldout_psnr(y_now) if (trace_heldout and it % heldout_every == 0) else None
                rec = {"iteration": it, "seconds": solve_s, "cpu_seconds": solve_cpu,
                       "loss": loss_y, "heldout_psnr": hp, "round": rnd, "lam": lam}
                history.append(rec)
                if bar is not None:
                    bar.update(1)
                    post = {"loss": f"{loss_y:.4g}", "trend": loss_trend(history)}
                    if hp is not None:
                        post["heldout_psnr"] = f"{hp:.2f}"
                    bar.set_postfix(post)
                if runner.stops_on_tolerance:
                    if stp.done:
                        status, message = "converged", stp.message
                    if ftol and np.isfinite(loss_y) and loss_y < ftol:
                        status, message = "converged", f"loss below ftol = {ftol:g}"
                if np.isfinite(loss_y) and loss_y < stall["ref"] * (1 - stall_rtol):
                    stall.update(ref=loss_y, it=it)
                elif runner.stops_on_tolerance and patience and it - stall["it"] >= patience:
                    status = "stalled"
                if status in ("converged", "stalled") and rounds and rnd + 1 < MAX_ROUNDS:
                    t0, c0 = time.perf_counter(), time.process_time()
                    nxt = next_round(best["y"])
                    if nxt is not None:  # restart the solver at the new λ / robust scale
                        round_log.append({"round": rnd, "lam": lam, "robust_scale": scale,
                                          "iterations": it - it_round, "status": status,
                                          "best_loss": best["loss"]})
                        calls0 = calls()
                        extra_models.clear()
                        lam, scale = nxt
                        rnd, it_round = rnd + 1, it
                        runner = build(best["y"], runner.gain, side_model())
                        fresh = True
                        best = {"loss": float("inf"), "y": best["y"].copy(), "it": it}
                        stall = {"ref": float("inf"), "it": it}
                        status = "max_steps"
                    dj = clock.take()
                    compile_s += dj
                    solve_s += time.perf_counter() - t0 - dj
                    solve_cpu += time.process_time() - c0
                save(it, "running")
                if callback is not None:
                    callback(dict(rec, solver=solver, y=y_now, calls=calls()))
                if status in ("converged", "stalled"):
                    break
                if flag["stop"]:
                    status = "interrupted"
                    break
                if time_budget is not None and solve_s - s_call > time_budget:
                    status = "time_budget"
                    break
    except BaseException as e:  # noqa: BLE001 - Ctrl-C through Dr.Jit/JAX shows up wrapped
        if not (flag["abort"] or is_interrupt(e)):
            raise
        status = "interrupted"
    finally:
        if bar is not None:
            bar.close()
    if status != "interrupted" or it > it0:
        save(it, status)
    best_psnr = heldout_psnr(best["y"]) if ho_rend is not None else None  # not timed
    z_own = par.z_of_y(best["y"], z_fixed)
    tf_best = TransferFunction(*par.qk(z_own))
    # the result speaks the problem's parametrisation (DiffDVR's Adam moves another)
    z_best = z_own if par is problem.params else problem.params.z_of(tf_best.emission,
                                                                      tf_best.absorption)
    y_best = problem.params.y_of(z_best)
    t0, c0 = time.perf_counter(), time.process_time()
    if first_order:
        z_fixed = z_best
    unc, ev_info = _uncertainty(problem, side_model(), y_best, z_best, lam)
    dj = clock.take()
    compile_s += dj
    solve_s += time.perf_counter() - t0 - dj
    solve_cpu += time.process_time() - c0
    ev_info.update(rounds=round_log + [{"round": rnd, "lam": lam, "robust_scale": scale,
                                        "iterations": it - it_round, "status": status,
                                        "best_loss": best["loss"]}],
                   lam=lam, robust_scale=scale, smoothness=problem.smoothness, loss=problem.loss)
    return FitResult(
        solver=solver, problem=problem, z_best=z_best, tf=tf_best,
        best_loss=best["loss"], best_iteration=best["it"], iterations=it,
        accepted_steps=runner.accepted_steps(), status=status, history=history,
        renderer_calls=calls(), solve_seconds=solve_s, solve_cpu_seconds=solve_cpu,
        wall_seconds=time.perf_counter() - t_wall, compile_seconds=compile_s,
        seed=int(seed), init=("random_normal" if isinstance(runner, AdamRunner) else init),
        resumed_from=resumed_from,
        options={"max_steps": max_steps, "rtol": rtol, "atol": atol, "time_budget": time_budget,
                 "jacobian": jacobian if solver in ("lm", "gn") else None,
                 "residual_gain": runner.gain, "lm_tau": LM_TAU if lm_tau is None else lm_tau,
                 "patience": patience, "stall_rtol": stall_rtol, "ftol": ftol,
                 "setup_seconds": setup_s,
                 "adam_smooth": adam_smooth if solver == "adam" else None,
                 "adam_lr": (runner.lr if isinstance(runner, AdamRunner) else None),
                 "adam_loss": ("l1" if solver == "adam" else (adam_loss or ADAM_TUNED["loss"])
                               if solver == "adam_tuned" else None)},
        message=message, uncertainty=unc, evidence=ev_info, heldout_psnr=best_psnr)


def _mad_scale(kind, problem, model, y) -> float:
    """The robust loss's scale ``k·1.4826·MAD`` of the image residuals at ``y``."""
    r = model.raw_residuals(y)[problem.res_weight > 0]
    return EFFICIENCY_95[kind] * 1.4826 * max(float(np.median(np.abs(r))), 1e-12)


def _uncertainty(problem, model, y, z, lam):
    """The posterior one-sigma values at the best iterate (``fit.evidence.posterior``),
    with the noise given or estimated at the final λ, widened by the model error the
    residuals show (the tile-clustered sandwich) and by the step's or the target
    renderer's bias (``fit.sandwich``: one more Jacobian replay and one render at half the
    step, or one VTK render of the training views)."""
    blocks = model.blocks_at(y)
    theta = problem.params.theta(z)
    ev = evidence(problem, blocks, theta, lam, problem.noise_sigma, fix_lam=True)
    _, q, k = model.qk(y)
    meat, step_score = score_meat(problem, model.evaluator, q, k, model.robust,
                                  fine=fine_step_images(problem, q, k),
                                  peer=peer_images(problem, q, k))
    post = posterior(problem, blocks, theta, lam, ev.sigma, meat=meat, step_score=step_score)
    info = {"sigma": ev.sigma, "sigma_given": ev.sigma_given, "gamma": ev.gamma,
            "data_residuals": problem.n_data}
    return post, info
