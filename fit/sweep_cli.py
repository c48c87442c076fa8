"""``dvr sweep SCENE --grid KEY=V1,V2,... [KEY=...] --out DIR [--workers N] [--fit ...]``:
independent fits of one scene over a grid of ``dvr fit`` options (``fit.sweep``).

One ``dvr fit`` per combination of the grid's values, each into its own run folder
``DIR/KEY=V,KEY=V/``, then ``DIR/summary.csv`` and ``DIR/summary.png`` (held-out PSNR and
TF error per setting). ``--workers N`` runs them as Ray tasks, N at a time, on a local Ray
cluster started and stopped here (``--ray-address ADDR``: on that cluster); without it
they run one after another in this process. Everything after ``--fit`` goes to every fit.
Prints the summary's paths, the CSV's last; exits 1 when a fit failed (its row says why),
130 (143, 129) when Ctrl-C (SIGTERM, SIGHUP) stopped it (the summary lists what ran).
``--grid`` may be given more than once: its items add up.
"""

from __future__ import annotations

import argparse

_F = "dvr sweep"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``dvr sweep`` arguments to ``parser`` and return it."""
    a = parser.add_argument
    a("scene", help="scene file (.toml)")
    a("--grid", nargs="+", action="extend", required=True, metavar="KEY=V1,V2",
      help="dvr fit options to vary, each KEY=comma-separated values (KEY: knots, smoothness, "
           "solver, noise, loss, views, n-views, heldout, max-steps, init, seed, targets, "
           "target-noise, ...); every combination is one fit (--grid may be repeated: its "
           "items add up)")
    a("--out", required=True, metavar="DIR", help="sweep folder: one run folder per setting, "
                                                 "summary.csv, summary.png")
    a("--workers", type=int, metavar="N",
      help="run the fits as Ray tasks, N at a time, on a local Ray cluster (needs the ray "
           "extra: pip install -e .[ray]); default: one after another in this process")
    a("--ray-address", metavar="ADDR", help="run the tasks on the Ray cluster at ADDR; default: a local cluster with --workers, "
                                           "else no Ray")
    a("--fit", nargs=argparse.REMAINDER, default=[], metavar="FIT_OPTION",
      help="last: the rest of the command line are dvr fit options for every fit "
           "(e.g. --fit --max-steps 20 --no-images)")
    return parser


def run(args) -> int:
    """Run ``dvr sweep`` for parsed ``args``; 0 when every fit ran, 1 when one failed."""
    import sys

    from fit.sweep import INTERRUPTED, plan, run_sweep

    from dvr.errors import bad

    if args.workers is not None and args.workers < 1:
        raise bad(_F, "--workers", args.workers, "an integer N >= 1 (fits at a time)")
    p = plan(args.scene, args.grid, args.out, args.fit)
    where = (f"as Ray tasks, {args.workers} at a time" if args.workers is not None else
             "as Ray tasks on the cluster" if args.ray_address else "one after another in this process")
    print(f"[sweep] {len(p.runs)} fits {where}", file=sys.stderr)
    rows = run_sweep(p, args.workers, args.ray_address)
    if p.interrupted:
        print(f"[sweep] interrupted: {sum(r.get('error') != 'not run (interrupted)' for r in rows)} "
              f"of {len(rows)} fits ran; the summary lists them", file=sys.stderr)
        print(p.out / "summary.png")
        print(p.out / "summary.csv")
        return next((r["rc"] for r in rows if r.get("rc") in INTERRUPTED), 130)
    failed = [r for r in rows if r["status"] == "error"]
    if failed:
        print(f"[sweep] {len(failed)} of {len(rows)} fits failed: "
              + "; ".join(f"{r['run']}: {r['error']}" for r in failed), file=sys.stderr)
    print(p.out / "summary.png")
    print(p.out / "summary.csv")
    return 1 if failed else 0
