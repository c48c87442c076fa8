"""``dvr crosscheck SCENE --out DIR``: a scene rendered by dvr and by a peer renderer,
compared. ``--renderer mitsuba`` (default): Mitsuba 3 Monte Carlo, compared statistically
([`dvr.verify.crosscheck.crosscheck`][dvr.verify.crosscheck.crosscheck]); ``--renderer vtk``: VTK's GPU or CPU ray
caster at matched conventions, compared by PSNR per view
([`dvr.verify.vtk_crosscheck.crosscheck_vtk`][dvr.verify.vtk_crosscheck.crosscheck_vtk]). Writes ``DIR/report.html`` (the
comparison on one page) among its files and prints its path; exit status 0 when the
check passes, 1 when it fails, 2 for bad options."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import bad
from ..io import load_scene
from .args import positive

_F = "dvr crosscheck"
RENDERERS = ("mitsuba", "vtk")
VTK_MAPPERS = ("gpu", "cpu")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (TOML)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--renderer", default="mitsuba",
                        help="the peer renderer: mitsuba (Monte Carlo, statistical check) or "
                             "vtk (VTK's ray caster at matched conventions, PSNR per view)")
    parser.add_argument("--vtk-mapper", default=None,
                        help="vtk only: gpu (vtkOpenGLGPUVolumeRayCastMapper, default) or cpu "
                             "(vtkFixedPointVolumeRayCastMapper)")
    parser.add_argument("--min-psnr", type=float, default=50.0,
                        help="vtk only: the PSNR (dB) every view must reach")
    parser.add_argument("--spp", type=int, default=1024, help="Mitsuba samples per pixel")
    parser.add_argument("--mode", choices=("transmittance", "emission"), default=None,
                        help="Mitsuba only: transmittance (stock volpath, backlit; the "
                             "default) or emission (dvr_emission)")
    parser.add_argument("--integrator", choices=("volpath", "prbvolpath"), default=None,
                        help="stock integrator for transmittance mode (default volpath)")
    parser.add_argument("--tf", choices=("affine", "scene"), default=None,
                        help="emission mode: the scene TF's affine fit (default; exact) or "
                             "the TF itself")
    parser.add_argument("--camera", type=int, default=None,
                        help="scene camera index (default: 0 for mitsuba, every view for vtk)")
    parser.add_argument("--width", type=int, default=None,
                        help="image width (default: the camera's; height keeps the aspect)")
    parser.add_argument("--batches", type=int, default=16, help="independent Mitsuba batches")
    parser.add_argument("--step", type=float, default=None,
                        help="dvr step, fraction of the smallest spacing (default: 0.1 for "
                             "mitsuba; for vtk the scene's [render] step, also VTK's sample "
                             "distance)")
    parser.add_argument("--supersample", type=int, default=16, help="dvr sub-pixels per axis")
    parser.add_argument("--upsample", type=int, default=1, help="Mitsuba grid refinement")
    parser.add_argument("--seed", type=int, default=0, help="Mitsuba seed")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def _check(args) -> None:
    if args.renderer not in RENDERERS:
        raise bad(_F, "--renderer", args.renderer, "mitsuba or vtk")
    if args.renderer == "vtk":
        if args.vtk_mapper is not None and args.vtk_mapper not in VTK_MAPPERS:
            raise bad(_F, "--vtk-mapper", args.vtk_mapper, "gpu or cpu")
        for flag in ("mode", "integrator", "tf"):
            if getattr(args, flag) is not None:
                raise bad(_F, "--" + flag, getattr(args, flag),
                          "no --" + flag + " with --renderer vtk (a Mitsuba option)")
    elif args.vtk_mapper is not None:
        raise bad(_F, "--vtk-mapper", args.vtk_mapper, "no --vtk-mapper with --renderer mitsuba "
                                                       "(add --renderer vtk)")
    for flag in ("spp", "batches", "supersample", "upsample"):
        positive(_F, "--" + flag, getattr(args, flag), int)
    positive(_F, "--width", args.width, int)
    positive(_F, "--step", args.step)
    if args.camera is not None and args.camera < 0:
        raise bad(_F, "--camera", args.camera, "a camera index >= 0")


#: the options added after the Mitsuba-only command (a namespace built without them runs
#: the Mitsuba check as before)
_LATER = {"renderer": "mitsuba", "vtk_mapper": None, "min_psnr": 50.0}


def run(args) -> int:
    args = argparse.Namespace(**{**_LATER, **vars(args)})
    _check(args)
    scene = load_scene(args.scene)
    if args.renderer == "vtk":
        from ..verify.vtk_crosscheck import crosscheck_vtk

        m = crosscheck_vtk(scene, args.out, mapper=args.vtk_mapper or "gpu",
                           cameras=None if args.camera is None else [args.camera],
                           width=args.width, step=args.step, min_psnr=args.min_psnr,
                           progress=not args.quiet)
    else:
        from ..verify.crosscheck import crosscheck

        m = crosscheck(scene, args.spp, args.out, mode=args.mode or "transmittance",
                       integrator=args.integrator, camera=args.camera or 0, width=args.width,
                       batches=args.batches, step=0.1 if args.step is None else args.step,
                       supersample=args.supersample, upsample=args.upsample, tf=args.tf,
                       seed=args.seed, progress=not args.quiet)
    print(Path(args.out) / "report.html")
    return 0 if m["passed"] else 1
