"""``dvr mitsuba-scene SCENE --out DIR``: the scene as Mitsuba 3 XML scenes and ``.vol``
grids ([`dvr.verify.mitsuba.write_mitsuba_scene`][dvr.verify.mitsuba.write_mitsuba_scene]); prints each file written."""

from __future__ import annotations

import argparse

from ..io import load_scene
from ..errors import bad
from .args import nonnegative, positive, writable_dir

_F = "dvr mitsuba-scene"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (TOML)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--spp", type=int, default=256, help="samples per pixel in the XML")
    parser.add_argument("--albedo", type=float, default=0.0, help="medium albedo")
    parser.add_argument("--upsample", type=int, default=1,
                        help="resample s this many times finer per axis before κ(s), q(s)")
    parser.add_argument("--background", type=float, nargs="+", metavar="V", default=None,
                        help="RGB radiance of the environment behind the volume in both XML "
                             "files: one value (grey) or three (R G B), each >= 0 (default: "
                             "white 1 1 1 in transmittance.xml, so the medium's shadow shows; "
                             "the scene's background in emission.xml)")


def run(args) -> int:
    from ..verify.mitsuba import write_mitsuba_scene

    positive(_F, "--spp", args.spp, int)
    positive(_F, "--upsample", args.upsample, int)
    nonnegative(_F, "--albedo", args.albedo)
    writable_dir(_F, "--out", args.out)
    bg = args.background
    if bg is not None:
        if len(bg) not in (1, 3):
            raise bad(_F, "--background", bg, "one value (grey) or three values R G B")
        for v in bg:
            nonnegative(_F, "--background", v)
        bg = tuple(bg) * (3 if len(bg) == 1 else 1)
    scene = load_scene(args.scene)
    for p in write_mitsuba_scene(scene, args.out, spp=args.spp, albedo=args.albedo,
                                 upsample=args.upsample, background=bg):
        print(p)
    return 0
