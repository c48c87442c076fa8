"""``dvr fit SCENE --out RUN_DIR``: fit a transfer function to target images.

Without ``--targets`` the scene's ``[transfer]`` is the ground truth: the targets (the
scene's views) and held-out views (an extra orbit, ``--heldout K``, default 4) are
rendered from it, and the fit starts from ``--init flat`` (default) without seeing it; the
report then includes the TF error. With ``--targets DIR`` (``view_000.exr …``, one RGBA
EXR per scene camera, in camera order; or ``view_000.png``/``.jpg``/``.tif`` screenshots,
one format per folder), or without it in a scene whose ``[[camera]]`` tables name their
``image``, the scene's transfer function is only a possible starting point
(``--init scene``) and the last ``--heldout K`` (default 2) views are held out of the fit
for validation.

Screenshots (``fit.targets``): 8/16-bit values are read as linear (``--targets-encoding
linear``, the default: VTK, ParaView and 3D Slicer write the framebuffer without gamma)
or sRGB-decoded (``srgb``); without alpha only RGB is fitted, against the scene's
``[render] background``; the noise σ is at least the rounding noise (1/255)/√12 of 8-bit
values; ``--mask`` and ``--mask-rect`` leave out overlays (axes, colour legends, text).

Writes ``RUN_DIR/transfer.toml``, ``metrics.json``, ``fit_tf.png``, ``fit_loss.png``,
``views/*.png``, ``fitted/*.exr``, ``report.html`` (``fit.report``, ``fit.html_report``)
and ``checkpoint.npz`` after every iteration; ``--resume`` continues from it (and rewrites
the report). ``--workers N`` shards the training rays over N Ray worker actors on a local
cluster started and stopped by this command (``--ray-address ADDR`` joins an existing
cluster instead; ``fit.distributed``): the same result as one process, and the
checkpoint resumes with or without workers. Ray is the optional ``ray`` extra
(``pip install -e .[ray]``).

The run folder (``dvr.io.rundir``): a folder that holds anything is refused unless
``--resume`` (continue the run in it; the checkpoint must be of the same problem) or
``--overwrite`` (start again: the files a fit writes there are removed first, others
stay). The report is written into a temporary folder inside RUN_DIR and moved into place
at the end, ``metrics.json`` last, so a crash never leaves half a report; ``report.html``
is then rebuilt from the files in place (it names the run folder).

Ctrl-C (``dvr.interrupts``): before the first iteration it stops at once (nothing was
computed, nothing is written); during the fit the first stops after the current
iteration and a second one at once; either way the best result is written and the exit
status is 130. Ctrl-C while the result is written only makes the exit status 130. SIGTERM
and SIGHUP stop at once as a second Ctrl-C does, write the best result the same way and
exit with 143 and 129. ``--overwrite`` keeps the old run in place until the new one has
its result: the new checkpoints go to a staging folder, and the old run's files are
replaced only when the new report is published. The run folder is locked while the fit
writes it (``dvr.io.rundir.locked``): a second command on it exits 2 naming the pid. Prints
the run folder and then the report page ``RUN_DIR/report.html``: the last line of stdout
is the report's path.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from pathlib import Path

from dvr.errors import bad

from .robust import LOSSES
from .synthetic import RENDERERS, SyntheticTargets

_F = "dvr fit"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``dvr fit`` arguments to ``parser`` and return it. Help texts say the
    default in words where it is not a plain value (``dvr.cli`` appends plain ones)."""
    from .runners import DEFAULTS, SOLVERS

    a = parser.add_argument
    a("scene", help="scene file (.toml)")
    a("--out", required=True, metavar="RUN_DIR",
      help="run folder: new or empty (created), or the one to --resume or --overwrite")
    a("--targets", metavar="DIR",
      help="target views view_000.exr ... (RGBA float), or view_000.png/.jpg/.jpeg/.tif/.tiff "
           "(8/16-bit screenshots: RGB fitted against the scene's [render] background when they "
           "have no alpha), one format per folder (default: the scene's [[camera]] image files "
           "if it names them, else render them from the scene's transfer function, a synthetic study)")
    a("--targets-encoding", choices=("linear", "srgb"), default=None,
      help="how 8/16-bit target values v map to radiance: linear (v/255 or v/65535, as VTK, "
           "ParaView and 3D Slicer write them: no gamma) or srgb (the sRGB EOTF); default: linear "
           "(EXR is always linear)")
    a("--mask", metavar="FILE",
      help="pixels to fit: a PNG for every view, or a folder of mask_000.png ... (one per view); "
           "non-zero = use the pixel (default: every pixel)")
    a("--mask-rect", action="append", default=[], metavar="VIEW:X0,Y0,X1,Y1",
      help="repeatable: a pixel rectangle to ignore (columns X0 <= x < X1, rows Y0 <= y < Y1 from "
           "the top) in view VIEW (an index, or * for every view), e.g. an orientation-axes "
           "overlay: '*:0,0,40,40' (default: none)")
    a("--solver", choices=SOLVERS, default="lm",
      help="lm (Levenberg-Marquardt), gn (Gauss-Newton), bfgs, adam (DiffDVR "
           "baseline), adam_tuned (Adam with a tuned learning rate), lm_jax (LM on the "
           "pure-JAX renderer)")
    a("--init", choices=("flat", "scene"), default="flat",
      help="start: flat or the scene's [transfer] (adam: random normal from --seed)")
    a("--knots", type=int, default=64, metavar="R", help="TF knots to fit")
    a("--max-steps", type=int, metavar="N",
      help="iterations (default: " + ", ".join(f"{k} {v['max_steps']}" for k, v in DEFAULTS.items()) + ")")
    a("--time-budget", type=float, metavar="S",
      help="stop after S seconds of solver time (compilation and held-out renders not "
           "counted; default: no limit)")
    a("--seed", type=int, default=0, metavar="N", help="random seed")
    a("--resume", action="store_true",
      help="continue the run in RUN_DIR from its checkpoint.npz (of the same problem)")
    a("--overwrite", action="store_true",
      help="start again in a RUN_DIR that holds a run: the files a fit writes there are "
           "removed first (other files stay)")
    a("--smoothness", type=_smoothness, default="auto", metavar="LAMBDA",
      help="weight λ of the curvature prior on q and κ (dimensionless, see docs/fitting.md), "
           "or 'auto': chosen by the Gauss-Newton evidence; 0: no prior (unseen knots fixed)")
    a("--noise", type=float, metavar="SIGMA",
      help="the targets' per-pixel noise standard deviation relative to the peak radiance "
           "(default: estimated from the residuals); for 8/16-bit targets never below their "
           "rounding noise, step/sqrt(12) (step = 1/255 for 8 bits)")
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
      help="held-out views (default: synthetic: K = 4 extra orbit views; --targets: the "
           "last K = 2 target views)")
    a("--views", choices=("scene", "fibonacci"), default="scene",
      help="training views: the scene's or --n-views on a Fibonacci sphere (synthetic only)")
    a("--n-views", type=int, metavar="V",
      help="number of Fibonacci views, >= 1 (default: the scene's count)")
    a("--rtol", type=float,
      help="relative tolerance of the stopping test, >= 0 (default: " +
           ", ".join(f"{k} {v['rtol']:g}" for k, v in DEFAULTS.items()) + ")")
    a("--atol", type=float,
      help="absolute tolerance of the stopping test, >= 0 (default: " +
           ", ".join(f"{k} {v['atol']:g}" for k, v in DEFAULTS.items()) + ")")
    a("--jacobian", choices=("compressed", "full", "bridge"), default="compressed",
      help="LM/GN Jacobian path (see docs/fitting.md)")
    a("--max-steps-per-ray", type=int, metavar="N",
      help="refuse a step so small that a ray takes more than N steps (default: the "
           "scene's, 1000000)")
    a("--workers", type=int, metavar="N",
      help="shard the training rays over N Ray worker actors (a local Ray cluster, started "
           "and stopped here; needs the ray extra: pip install -e .[ray]); default: one process, no Ray")
    a("--ray-address", metavar="ADDR",
      help="join the Ray cluster at ADDR (e.g. HOST:6379) instead of starting one; without "
           "--workers, one worker per CPU (per GPU with DVR_BACKEND=cuda); default: no cluster joined")
    a("--no-progress", action="store_true", help="no progress bar")
    a("--no-images", action="store_true", help="skip the per-view PNG/EXR images")
    return parser


def _number(flag, v, *, kind=float, low=0.0, strict=False, what=None):
    """``v`` unless it is not a finite number above ``low`` (``strict``) or at least
    ``low``; None passes (an option not given)."""
    if v is None:
        return None
    ok = isinstance(v, (int, float)) and math.isfinite(v) and (v > low if strict else v >= low)
    if not ok:
        op = ">" if strict else ">="
        raise bad(_F, flag, v, what or (f"an integer {op} {low:g}" if kind is int
                                        else f"a finite number {op} {low:g}"))
    return v


def check_arguments(args) -> None:
    """Validate the numbers of parsed ``args`` (before anything is read or rendered)."""
    from dvr.model import check_knots

    from .problem import check_knots_memory

    check_knots(_F, "--knots", args.knots)
    check_knots_memory(_F, "--knots", args.knots)
    _number("--max-steps", args.max_steps, kind=int, low=1)
    _number("--seed", args.seed, kind=int, what="an integer >= 0 (NumPy's seeds are)")
    _number("--target-seed", args.target_seed, kind=int, what="an integer >= 0 (NumPy's seeds are)")
    _number("--time-budget", args.time_budget, strict=True, what="seconds > 0")
    from .problem import NOISE_RANGE

    lo, hi = NOISE_RANGE
    if args.noise is not None and not (math.isfinite(args.noise) and lo <= args.noise <= hi):
        raise bad(_F, "--noise", args.noise,
                  f"a standard deviation from {lo:g} to {hi:g} relative to the peak")
    _number("--target-noise", args.target_noise, what="a standard deviation >= 0")
    _number("--target-step", args.target_step, strict=True,
            what="a finite fraction > 0 of the smallest voxel spacing")
    _number("--heldout", args.heldout, kind=int)
    _number("--n-views", args.n_views, kind=int, low=1,
            what="an integer >= 1 (views on the Fibonacci sphere)")
    _number("--rtol", args.rtol, what="a finite tolerance >= 0")
    _number("--atol", args.atol, what="a finite tolerance >= 0")
    _number("--max-steps-per-ray", args.max_steps_per_ray, kind=int, low=1)
    if args.n_views is not None and args.views != "fibonacci":
        raise bad(_F, "--n-views", args.n_views, "only with --views fibonacci (the scene's "
                                                 "views are as many as its cameras)")


def build_problem(args):
    """The [`fit.problem.FitProblem`][fit.problem.FitProblem] of parsed arguments (validates every input,
    targets included, before any fitting work)."""
    from dvr.io import load_scene

    from .problem import FitProblem
    from .targets import mask_weights

    check_arguments(args)
    scene = load_scene(args.scene)
    if args.max_steps_per_ray is not None:
        scene.settings = scene.settings.with_(max_steps_per_ray=int(args.max_steps_per_ray))
    if args.targets is not None and args.views != "scene":
        raise bad(_F, "--views", args.views, "'scene' with --targets (the targets belong to the scene's cameras)")
    if args.init == "scene" and scene.transfer is None:
        raise bad(_F, "--init", "scene", "'flat' (the scene has no [transfer] table to start from)")
    images = bool(getattr(scene, "camera_images", None))
    real = args.targets is not None or images
    if not real and scene.transfer is None:
        raise bad(_F, "--targets", None, "a target folder (the scene has no [transfer] table "
                                         "to render synthetic targets from, and its cameras name "
                                         "no image)")
    if images and args.views != "scene":
        raise bad(_F, "--views", args.views, "'scene' (the scene's cameras name their target images)")
    n_cams = len(scene.cameras)
    if real and args.views == "scene" and not 0 <= (
            2 if args.heldout is None else args.heldout) < n_cams:
        raise bad(_F, "--heldout", "the default 2" if args.heldout is None else args.heldout,
                  f"an integer 0 <= K < {n_cams} (the last K target views are held out of the "
                  f"fit, and the scene has {n_cams} camera{'s' if n_cams != 1 else ''}; "
                  "--heldout 0 fits them all)")
    synthetic = None
    if not real:
        synthetic = SyntheticTargets(args.target_renderer, args.target_step, args.target_noise,
                                     args.target_seed)
        for flag, v in (("--targets-encoding", args.targets_encoding), ("--mask", args.mask),
                        ("--mask-rect", args.mask_rect or None)):
            if v is not None:
                raise bad(_F, flag, v, "only with target images (--targets, or [[camera]] image in "
                                       "the scene): synthetic targets are rendered, linear and whole")
    elif (args.target_renderer, args.target_step, args.target_noise) != ("dvr", None, 0.0):
        raise bad(_F, "--target-renderer", args.target_renderer,
                  "no --target-* options with --targets (they make synthetic targets)")
    weights = None
    if real:
        weights = mask_weights(len(scene.cameras), scene.width, scene.height, args.mask,
                               args.mask_rect, func=_F)
    return FitProblem.from_scene(scene, targets=args.targets, knots=args.knots,
                                 heldout=args.heldout, views=args.views, n_views=args.n_views,
                                 smoothness=args.smoothness, noise=args.noise, loss=args.loss,
                                 synthetic=synthetic, weights=weights,
                                 encoding=args.targets_encoding)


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


def _targets_inside(args, out: Path) -> bool:
    """``--targets`` is a folder of this run folder that ``--overwrite`` would clear."""
    if args.targets is None:
        return False
    t, o = Path(args.targets).resolve(), out.resolve()
    return t.parent == o and t.name in ("targets", "fitted")


def run(args, callback=None) -> int:
    """Run ``dvr fit`` for parsed ``args``: 0 when done, 130 (143, 129) when interrupted (module
    docstring). Bad input raises (``dvr.cli`` turns it into a message and exit 2)."""
    from .checkpoint import CHECKPOINT_NAME
    from .driver import fit
    from .html_report import write_html
    from dvr.interrupts import sigint_deferred, sigint_policy
    from .report import write_report
    from dvr.io.rundir import FIT_OWNED, FIT_REPORT, claim, locked, publish, staging

    check_arguments(args)
    workers, address = getattr(args, "workers", None), getattr(args, "ray_address", None)
    if workers is not None or address is not None:
        _check_workers(args, workers)
    with locked(_F, "--out", args.out):  # no second command writes this folder meanwhile
        out = claim(_F, "--out", args.out, FIT_OWNED, overwrite=args.overwrite,
                    resume=args.resume, resume_file=CHECKPOINT_NAME)
        if args.overwrite and _targets_inside(args, out):
            raise bad(_F, "--overwrite", True, f"a run folder other than the one --targets "
                                               f"{args.targets!r} lies in (it would be removed)")
        with sigint_policy() as sig, contextlib.ExitStack() as stack:
            problem = build_problem(args)
            if workers is not None:
                from .model import BLOCK_RAYS, ray_blocks

                n = len(ray_blocks(problem))
                if workers > n:
                    raise bad(_F, "--workers", workers, f"at most {n} (the ray blocks of the training "
                                                        f"views: each view's hit rays in blocks of at "
                                                        f"most {BLOCK_RAYS}; each worker renders one at least)")
            # --overwrite: the new run's checkpoints go to a staging folder, and the old run
            # stays in place until the new one has its result (published below, all at once)
            run_dir = stack.enter_context(staging(out, FIT_OWNED)) if args.overwrite else out
            result = fit(problem, args.solver, init=args.init, seed=args.seed,
                         max_steps=args.max_steps, time_budget=args.time_budget,
                         rtol=args.rtol, atol=args.atol, run_dir=run_dir, resume=args.resume,
                         callback=callback, progress=not args.no_progress,
                         jacobian=args.jacobian, workers=workers, ray_address=address)
            with sigint_deferred():  # nothing interrupts writing the result
                with staging(out, FIT_REPORT) as stage:
                    m = write_report(stage, result, images=not args.no_images,
                                     extra={"scene": str(args.scene), "targets": args.targets,
                                            "argv": list(sys.argv), "cli_options": vars(args)})
                    # the page names its run folder: it is rebuilt from the files in place
                    (stage / m["report"]).unlink(missing_ok=True)
                    if run_dir is not out and (run_dir / CHECKPOINT_NAME).is_file():
                        os.replace(run_dir / CHECKPOINT_NAME, stage / CHECKPOINT_NAME)
                    publish(stage, out, FIT_OWNED if run_dir is not out else FIT_REPORT,
                            last=("metrics.json",))
                write_html(out)
                line = (f"[fit] {result.solver}: {result.iterations} iterations ({result.status}), "
                        f"loss {result.best_loss:.4g}")
                if m.get("heldout"):
                    line += f", held-out PSNR {m['heldout']['psnr']:.2f} dB"
                if m.get("tf_error"):
                    line += f", TF error κ {m['tf_error']['kappa']:.3g} q {m['tf_error']['q']:.3g}"
                print(line, file=sys.stderr)
                print(out)  # the run folder, then the report page: the last line of stdout
                print(out / m["report"])
    late = sig is not None and sig.deferred > 0
    if result.status == "interrupted" or late:
        return 130 if sig is None else sig.status  # 143 after SIGTERM, 129 after SIGHUP
    return 0
