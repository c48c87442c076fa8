"""``dvr scene-from-paraview STATE.pvsm --volume FILE --out SCENE.toml``: a dvr scene with
the cameras, image size, background and transfer function of a ParaView state
([`dvr.io.paraview_state.scene_doc_from_paraview`][dvr.io.paraview_state.scene_doc_from_paraview]), ``--camera FILE.pvcc`` adding
the cameras of ParaView camera files. The scene is checked (it must load) and written
atomically; prints its path, and warns when the view shows the orientation axes (an
overlay to mask in ``dvr fit``)."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

from ..errors import bad
from .args import writable_file

_F = "dvr scene-from-paraview"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("state", help="ParaView state file (.pvsm): its render views' cameras and ViewSize, "
                    "Background, and the volume representation's lookup table, opacity function "
                    "and ScalarOpacityUnitDistance")
    a("--volume", required=True, metavar="FILE",
      help="the volume the state shows (.nrrd/.nhdr/.npy/.vol); written relative to the scene")
    a("--out", required=True, metavar="SCENE", help="the scene file to write (.toml)")
    a("--camera", action="append", default=[], metavar="FILE",
      help="repeatable: a ParaView camera file (.pvcc) whose camera is added after the state's "
           "views (default: none)")
    a("--knots", type=int, default=64, metavar="R", help="knots of the scene's transfer function")
    a("--overwrite", action="store_true", help="replace an existing SCENE file")


def run(args) -> int:
    from ..io import save_scene, scene_from_dict
    from ..io.paraview_state import read_paraview_camera, read_paraview_state, scene_doc_from_paraview

    if isinstance(args.knots, bool) or not isinstance(args.knots, int) or args.knots < 2:
        raise bad(_F, "--knots", args.knots, "an integer R >= 2")
    out = writable_file(_F, "--out", args.out)
    if out.suffix.lower() != ".toml":
        raise bad(_F, "--out", args.out, "a scene file name ending in .toml")
    if out.exists() and not args.overwrite:
        raise bad(_F, "--out", args.out, "a new file (this one exists: --overwrite replaces it)")
    state = read_paraview_state(args.state)
    cams = [read_paraview_camera(c) for c in args.camera]
    doc = scene_doc_from_paraview(state, args.volume, out, cams, knots=args.knots, func=_F)
    scene_from_dict(doc, out.absolute().parent)  # the scene must load before it is written
    save_scene(doc, out)
    if state.orientation_axes:
        warnings.warn(f"{Path(args.state).name} shows the orientation axes "
                      "(OrientationAxesVisibility = 1): leave them out of the fit with "
                      "dvr fit --mask-rect VIEW:x0,y0,x1,y1 (or hide them before the screenshots)",
                      stacklevel=2)
    print(Path(out))
    return 0
