"""``dvr mitsuba-scene SCENE --out DIR``: the scene as Mitsuba 3 XML scenes and ``.vol``
grids (:func:`dvr.verify.mitsuba.write_mitsuba_scene`); prints each file written."""

from __future__ import annotations

import argparse

from ..io import load_scene
from .args import nonnegative, positive, writable_dir

_F = "dvr mitsuba-scene"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (TOML)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--spp", type=int, default=256, help="samples per pixel in the XML")
    parser.add_argument("--albedo", type=float, default=0.0, help="medium albedo")
    parser.add_argument("--upsample", type=int, default=1,
                        help="resample s this many times finer per axis before κ(s), q(s)")


def run(args) -> int:
    from ..verify.mitsuba import write_mitsuba_scene

    positive(_F, "--spp", args.spp, int)
    positive(_F, "--upsample", args.upsample, int)
    nonnegative(_F, "--albedo", args.albedo)
    writable_dir(_F, "--out", args.out)
    scene = load_scene(args.scene)
    for p in write_mitsuba_scene(scene, args.out, spp=args.spp, albedo=args.albedo,
                                 upsample=args.upsample):
        print(p)
    return 0
