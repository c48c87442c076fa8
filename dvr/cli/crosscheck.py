"""``dvr crosscheck SCENE --out DIR``: a scene rendered by dvr and by Mitsuba 3, compared
statistically (:func:`dvr.verify.crosscheck.crosscheck`); writes ``DIR/report.html`` (the
comparison on one page) among its files and prints its path; exit status 0 when the check
passes, 1 when it fails."""

from __future__ import annotations

import argparse

from ..io import load_scene
from .args import positive

_F = "dvr crosscheck"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (TOML)")
    parser.add_argument("--spp", type=int, default=1024, help="Mitsuba samples per pixel")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--mode", choices=("transmittance", "emission"), default="transmittance",
                        help="transmittance (stock volpath, backlit) or emission (dvr_emission)")
    parser.add_argument("--integrator", choices=("volpath", "prbvolpath"), default=None,
                        help="stock integrator for transmittance mode (default volpath)")
    parser.add_argument("--tf", choices=("affine", "scene"), default=None,
                        help="emission mode: the scene TF's affine fit (default; exact) or "
                             "the TF itself")
    parser.add_argument("--camera", type=int, default=0, help="scene camera index")
    parser.add_argument("--width", type=int, default=None,
                        help="image width (default: the camera's; height keeps the aspect)")
    parser.add_argument("--batches", type=int, default=16, help="independent Mitsuba batches")
    parser.add_argument("--step", type=float, default=0.1,
                        help="dvr step, fraction of the smallest spacing")
    parser.add_argument("--supersample", type=int, default=16, help="dvr sub-pixels per axis")
    parser.add_argument("--upsample", type=int, default=1, help="Mitsuba grid refinement")
    parser.add_argument("--seed", type=int, default=0, help="Mitsuba seed")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def run(args) -> int:
    from ..verify.crosscheck import crosscheck

    for flag in ("spp", "batches", "supersample", "upsample"):
        positive(_F, "--" + flag, getattr(args, flag), int)
    positive(_F, "--width", args.width, int)
    positive(_F, "--step", args.step)
    scene = load_scene(args.scene)
    m = crosscheck(scene, args.spp, args.out, mode=args.mode, integrator=args.integrator,
                   camera=args.camera, width=args.width, batches=args.batches, step=args.step,
                   supersample=args.supersample, upsample=args.upsample, tf=args.tf,
                   seed=args.seed, progress=not args.quiet)
    from pathlib import Path

    print(Path(args.out) / "report.html")
    return 0 if m["passed"] else 1
