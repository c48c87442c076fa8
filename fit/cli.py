"""``dvr fit SCENE --out RUN_DIR``: fit a transfer function to target images.

Without ``--targets`` the scene's ``[transfer]`` is the ground truth: the targets (the
scene's views) and held-out views (an extra orbit, ``--heldout K``, default 4) are
rendered from it, and the fit starts from ``--init flat`` (default) without seeing it; the
report then includes the TF error. With ``--targets DIR`` (``view_000.exr …``, one RGBA
EXR per scene camera, in camera order) the scene's transfer function is only a possible
starting point (``--init scene``) and the last ``--heldout K`` (default 2) views are held
out of the fit for validation.

Writes ``RUN_DIR/transfer.toml``, ``metrics.json``, ``fit_tf.png``, ``fit_loss.png``,
``views/*.png``, ``fitted/*.exr``, ``report.html`` (``fit.report``, ``fit.html_report``)
and ``checkpoint.npz`` after every iteration; ``--resume`` continues from it (and rewrites
the report). Ctrl-C stops after the current iteration (a second one at once), writes the
best result and exits with status 130. ``--workers N`` shards the training views over N
Ray worker actors on a local cluster started and stopped by this command (``--ray-address
ADDR`` joins an existing cluster instead; ``fit.distributed``): the same result as one
process, and the checkpoint resumes with or without workers. Ray is the optional ``ray``
extra (``pip install -e .[ray]``). Prints the run folder and then the report page
``RUN_DIR/report.html``: the last line of stdout is the report's path.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from dvr.errors import bad

from .robust import LOSSES
from .synthetic import RENDERERS, SyntheticTargets

_F = "dvr fit"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``dvr fit`` arguments to ``parser`` and return it."""
    from .runners import DEFAULTS, SOLVERS

    a = parser.add_argument
    a("scene", help="scene file (.toml)")
    a("--out", required=True, metavar="RUN_DIR", help="run folder (created)")
    a("--targets", metavar="DIR", help="target views view_000.exr ... (default: render them "
                                       "from the scene's transfer function, a synthetic study)")
    a("--solver", choices=SOLVERS, default="lm",
      help="lm (Levenberg-Marquardt, default), gn (Gauss-Newton), bfgs, adam (DiffDVR "
           "baseline), adam_tuned (Adam with a tuned learning rate), lm_jax (LM on the "
           "pure-JAX renderer)")
    a("--init", choices=("flat", "scene"), default="flat",
      help="start: flat (default) or the scene's [transfer] (adam: random normal from --seed)")
    a("--knots", type=int, default=64, metavar="R", help="TF knots to fit (default 64)")
    a("--max-steps", type=int, metavar="N",
      help="iterations (default: " + ", ".join(f"{k} {v['max_steps']}" for k, v in DEFAULTS.items()) + ")")
    a("--time-budget", type=float, metavar="S",
      help="stop after S seconds of solver time (compilation and held-out renders not counted)")
    a("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    a("--resume", action="store_true", help="continue from RUN_DIR/checkpoint.npz")
    a("--smoothness", type=_smoothness, default="auto", metavar="LAMBDA",
      help="weight λ of the curvature prior on q and κ (dimensionless, see docs/fitting.md), "
           "or 'auto': chosen by the Gauss-Newton evidence; 0: no prior (unseen knots fixed)")
    a("--noise", type=float, metavar="SIGMA",
      help="the targets' per-pixel noise standard deviation relative to the peak radiance "
           "(default: estimated from the residuals)")
    a("--loss", choices=LOSSES, default="l2",
      help="image loss: l2, or huber / cauchy for outliers such as hot pixels")
    a("--target-renderer", choices=RENDERERS, default="dvr",
      help="synthetic targets (no --targets): rendered by dvr at the scene's step, or by the "
           "independent JAX reference in float64 at a finer step")
    a("--target-step", type=float, metavar="S",
      help="synthetic targets: their step (fraction of the smallest voxel spacing; default the "
           "scene's for dvr, a fifth of it for the reference)")
    a("--target-noise", type=float, default=0.0, metavar="SIGMA",
      help="synthetic targets: Gaussian noise added, relative to the peak radiance")
    a("--target-seed", type=int, default=0, metavar="N", help="synthetic targets: noise seed")
    a("--heldout", type=int, metavar="K",
      help="held-out views (synthetic: K extra orbit views, default 4; --targets: the last "
           "K target views, default 2)")
    a("--views", choices=("scene", "fibonacci"), default="scene",
      help="training views: the scene's (default) or --n-views on a Fibonacci sphere (synthetic only)")
    a("--n-views", type=int, metavar="V", help="number of Fibonacci views (default: the scene's count)")
    a("--rtol", type=float, help="relative tolerance of the stopping test")
    a("--atol", type=float, help="absolute tolerance of the stopping test")
    a("--jacobian", choices=("compressed", "full", "bridge"), default="compressed",
      help="LM/GN Jacobian path (default compressed; see docs/fitting.md)")
    a("--workers", type=int, metavar="N",
      help="shard the training views over N Ray worker actors (a local Ray cluster, started "
           "and stopped here; needs the ray extra: pip install -e .[ray])")
    a("--ray-address", metavar="ADDR",
      help="join the Ray cluster at ADDR (e.g. HOST:6379) instead of starting one; without "
           "--workers, one worker per CPU (per GPU with DVR_BACKEND=cuda)")
    a("--no-progress", action="store_true", help="no progress bar")
    a("--no-images", action="store_true", help="skip the per-view PNG/EXR images")
    return parser


def build_problem(args):
    """The :class:`fit.problem.FitProblem` of parsed arguments (validates every input,
    targets included, before any fitting work)."""
    from dvr.io import load_scene

    from .problem import FitProblem

    if args.knots is None or args.knots < 2:
        raise bad(_F, "--knots", args.knots, "an integer R >= 2")
    if args.max_steps is not None and args.max_steps < 1:
        raise bad(_F, "--max-steps", args.max_steps, "an integer >= 1")
    if args.time_budget is not None and not args.time_budget > 0:
        raise bad(_F, "--time-budget", args.time_budget, "seconds > 0")
    if args.noise is not None and not (math.isfinite(args.noise) and args.noise > 0):
        raise bad(_F, "--noise", args.noise, "a standard deviation > 0 relative to the peak")
    if not (math.isfinite(args.target_noise) and args.target_noise >= 0):
        raise bad(_F, "--target-noise", args.target_noise, "a standard deviation >= 0")
    if args.heldout is not None and args.heldout < 0:
        raise bad(_F, "--heldout", args.heldout, "an integer >= 0")
    scene = load_scene(args.scene)
    if args.targets is not None and args.views != "scene":
        raise bad(_F, "--views", args.views, "'scene' with --targets (the targets belong to the scene's cameras)")
    if args.init == "scene" and scene.transfer is None:
        raise bad(_F, "--init", "scene", "'flat' (the scene has no [transfer] table to start from)")
    if args.targets is None and scene.transfer is None:
        raise bad(_F, "--targets", None, "a target folder (the scene has no [transfer] table "
                                         "to render synthetic targets from)")
    synthetic = None
    if args.targets is None:
        synthetic = SyntheticTargets(args.target_renderer, args.target_step, args.target_noise,
                                     args.target_seed)
    elif (args.target_renderer, args.target_step, args.target_noise) != ("dvr", None, 0.0):
        raise bad(_F, "--target-renderer", args.target_renderer,
                  "no --target-* options with --targets (they make synthetic targets)")
    return FitProblem.from_scene(scene, targets=args.targets, knots=args.knots,
                                 heldout=args.heldout, views=args.views, n_views=args.n_views,
                                 smoothness=args.smoothness, noise=args.noise, loss=args.loss,
                                 synthetic=synthetic)


def _check_workers(args, workers) -> None:
    """``--workers``/``--ray-address`` before any work: a count >= 1, a Dr.Jit solver,
    Ray installed."""
    from .distributed import import_ray, probe_address

    if workers is not None and workers < 1:
        raise bad(_F, "--workers", workers, "an integer N >= 1 (Ray worker actors)")
    if args.solver == "lm_jax":
        raise bad(_F, "--solver", args.solver, "a Dr.Jit solver (lm, gn, bfgs, adam) with --workers "
                                               "or --ray-address: lm_jax renders with JAX in one process")
    import_ray(_F, "--workers" if workers is not None else "--ray-address",
               workers if workers is not None else args.ray_address)
    if args.ray_address is not None:
        probe_address(args.ray_address, _F, "--ray-address")


def _smoothness(text: str):
    """``--smoothness``: 'auto' or a number >= 0 (argparse type)."""
    if text == "auto":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}; valid: 'auto' or a number >= 0") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"got {text!r}; valid: 'auto' or a number >= 0")
    return v


def run(args, callback=None) -> int:
    """Run ``dvr fit`` for parsed ``args``; 0 when done, 130 when interrupted."""
    from .driver import fit
    from .report import write_report

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise bad(_F, "--out", str(out), "a folder (it is a file)")
    workers, address = getattr(args, "workers", None), getattr(args, "ray_address", None)
    if workers is not None or address is not None:
        _check_workers(args, workers)
    problem = build_problem(args)
    if workers is not None:
        from .model import BLOCK_RAYS, ray_blocks

        n = len(ray_blocks(problem))
        if workers > n:
            raise bad(_F, "--workers", workers, f"at most {n} (the ray blocks of the training views: "
                                                f"each view's hit rays in blocks of at most {BLOCK_RAYS}; "
                                                "each worker renders at least one)")
    out.mkdir(parents=True, exist_ok=True)
    result = fit(problem, args.solver, init=args.init, seed=args.seed, max_steps=args.max_steps,
                 time_budget=args.time_budget, rtol=args.rtol, atol=args.atol, run_dir=out,
                 resume=args.resume, callback=callback, progress=not args.no_progress,
                 jacobian=args.jacobian, workers=workers, ray_address=address)
    m = write_report(out, result, images=not args.no_images,
                     extra={"scene": str(args.scene), "targets": args.targets,
                            "argv": list(sys.argv), "cli_options": vars(args)})
    line = (f"[fit] {result.solver}: {result.iterations} iterations ({result.status}), "
            f"loss {result.best_loss:.4g}")
    if m.get("heldout"):
        line += f", held-out PSNR {m['heldout']['psnr']:.2f} dB"
    if m.get("tf_error"):
        line += f", TF error κ {m['tf_error']['kappa']:.3g} q {m['tf_error']['q']:.3g}"
    print(line, file=sys.stderr)
    print(out)  # the run folder, then the report page: the last line of stdout
    print(out / m["report"])
    return 130 if result.status == "interrupted" else 0


def main(argv=None) -> int:
    """Stand-alone entry (``python -m fit.cli``), same behaviour as ``dvr fit``."""
    p = argparse.ArgumentParser(prog="dvr fit", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"dvr fit: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
