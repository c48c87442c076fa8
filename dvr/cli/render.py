"""``dvr render SCENE --out DIR``: render a scene's views to OpenEXR and PNG.

Writes ``DIR/view_000.exr``, ``view_001.exr``, … (RGBA float32, linear radiance; alpha is
``1 − T_end``) and ``DIR/view_000.png``, … previews (the RGB, which already includes the
scene's background, tone-mapped with one exposure shared by all views so that they can be
compared), and prints each path written.

Options:
    --transfer FILE   use the ``[transfer]`` table of another TOML file (a scene or a file
                      written by ``TransferFunction.save``) instead of the scene's.
    --width W, --height H, --step S
                      override ``[render]`` width/height (pixels) and step (fraction of the
                      smallest voxel spacing).
    --views N         with a ``[views]`` table: generate N views instead of its ``count``
                      (``[[camera]]`` views are kept); without one: render the first N
                      ``[[camera]]`` views.
    --exposure E      PNG exposure (default: automatic, the 99.5th percentile of all views'
                      brightest channel maps to 1).
    --mode MODE       ``ea`` (default): the emission–absorption renderer (the images of
                      ``Scene.render``). Another mode (``dvr.modes.MODES``) is rendered by
                      ``dvr.modes.render_mode(mode, volume, tf, cameras, step=…,
                      background=…, iso=…, jitter_seed=…, early_termination=…)`` (imported
                      only when asked for; the scene's jitter seed and early termination
                      only where the mode takes them), one view at a time (all views in one
                      call when the scene jitters, as the offsets are drawn for all views
                      together); ``--iso VALUE`` (an s value) goes to it as ``iso``.

The output folder (``dvr.io.rundir``): one that holds anything is refused unless
``--overwrite``, which replaces the ``view_NNN`` files there (all of them: none of an
earlier render with more views stays behind; other files stay). Nothing is written unless
every view rendered: the folder is checked, the scene, the transfer file and all views
are read and rendered first, the files are written into a temporary folder inside DIR and
only then moved into place (the old ``view_NNN`` files removed first, each move atomic),
so a failure leaves DIR as it was. A step so small that a ray would take more than
``--max-steps-per-ray`` steps (default 10⁶) and views too big for the memory available
are refused before anything is rendered.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

import numpy as np

from dvr.io.rundir import RENDER_OWNED, claim, locked, publish, staging

from ..errors import bad
from ..io import auto_exposure, load_transfer, read_scene_doc, scene_from_dict, write_exr, write_png
from ..model.rays import BYTES_PER_RAY
from ..modes import MODES, OPTIONS, render_mode
from .args import positive, transfer_argument

_F = "dvr render"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``dvr render`` arguments to ``parser`` (a subparser) and return it."""
    parser.add_argument("scene", help="scene file (.toml)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder for view_NNN.exr and view_NNN.png: new or empty "
                             "(created), or one to --overwrite")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the view_NNN files of an earlier render in DIR (all "
                             "of them; other files stay)")
    transfer_argument(parser)
    parser.add_argument("--width", type=int, metavar="W",
                        help="image width in pixels (default: the scene's [render] width)")
    parser.add_argument("--height", type=int, metavar="H",
                        help="image height in pixels (default: the scene's [render] height)")
    parser.add_argument("--step", type=float, metavar="S",
                        help="step as a fraction of the smallest voxel spacing (default: the "
                             "scene's [render] step)")
    parser.add_argument("--max-steps-per-ray", type=int, metavar="N",
                        help="refuse a step so small that a ray takes more than N steps "
                             "(default: 1000000)")
    parser.add_argument("--views", type=int, metavar="N",
                        help="number of generated views ([views] count), or the first N "
                             "cameras (default: all the scene's views)")
    parser.add_argument("--exposure", type=float, metavar="E",
                        help="PNG exposure (default: automatic, shared by all views)")
    parser.add_argument("--mode", default="ea", choices=MODES, metavar="MODE",
                        help="rendering mode, one of: " + ", ".join(MODES))
    parser.add_argument("--iso", type=float, metavar="VALUE",
                        help="iso value (s in [0, 1]) for modes that use one (default: the "
                             "mode's, 0.5 for iso)")
    return parser


def _build_scene(args):
    positive(_F, "--width", args.width, int)
    positive(_F, "--height", args.height, int)
    positive(_F, "--step", args.step)
    positive(_F, "--views", args.views, int)
    positive(_F, "--exposure", getattr(args, "exposure", None))
    positive(_F, "--max-steps-per-ray", getattr(args, "max_steps_per_ray", None), int)
    path = Path(args.scene)
    doc = read_scene_doc(path)
    if isinstance(doc.get("render", {}), dict):  # (a malformed one is reported below)
        rend = dict(doc.get("render", {}))
        for key in ("width", "height", "step"):
            if getattr(args, key) is not None:
                rend[key] = getattr(args, key)
        doc = dict(doc, render=rend)
    first_n = None
    if args.views is not None:
        if isinstance(doc.get("views"), dict):
            doc["views"] = dict(doc["views"], count=int(args.views))
        else:
            first_n = int(args.views)
    scene = scene_from_dict(doc, path.resolve().parent)
    scene.path = path
    if first_n is not None:
        if first_n > len(scene.cameras):
            raise bad(_F, "--views", first_n, f"at most {len(scene.cameras)} (the scene's "
                                              "[[camera]] views; it has no [views] table)")
        scene.cameras = scene.cameras[:first_n]
    if getattr(args, "max_steps_per_ray", None) is not None:
        scene.settings = scene.settings.with_(max_steps_per_ray=int(args.max_steps_per_ray))
    return scene


#: bytes kept per pixel until the files are written: the float32 RGBA image and its PNG
_KEPT_BYTES_PER_PIXEL = 16 + 3


def check_limits(scene, mode: str) -> None:
    """Before any rendering: the images of all views, kept until they are written, and
    the rays of the largest view must fit in the memory available
    (`dvr.model.check_ray_memory`); and no ray may take more than the settings'
    ``max_steps_per_ray`` steps (the EA renderer checks that itself; the other modes
    march the same rays, checked here)."""
    from ..model import Rays
    from ..model.rays import check_memory

    cams = list(scene.cameras)
    total = sum(c.pixels for c in cams)
    biggest = max(c.pixels for c in cams)
    w, h = cams[0].width, cams[0].height_px
    check_memory(total * _KEPT_BYTES_PER_PIXEL + biggest * BYTES_PER_RAY, _F, "--width/--height/--views",
                 f"{len(cams)} views of {w} x {h} pixels")
    if mode in ("ea", "splat"):  # ea: render() checks; splat has no steps
        return
    st = scene.settings
    longest = max(float(Rays.from_cameras([c], scene.volume).segment_lengths.max(initial=0.0))
                  for c in cams)
    st.check_steps(longest, scene.volume.step_length(st.step), _F)


def _render_all(scene, tf, mode: str, options: dict) -> list:
    from tqdm import tqdm

    def bar():
        return tqdm(scene.cameras, desc="dvr render", unit="view", disable=None, file=sys.stderr)

    images = []
    if mode == "ea":
        for i, _ in enumerate(bar()):  # the same images (and jitter) as Scene.render
            images.append(scene.render_view(i, tf))
        return images
    if mode not in OPTIONS:
        raise bad(_F, "--mode", mode, "one of " + ", ".join(repr(x) for x in OPTIONS))
    kw = dict(options)
    for key in ("jitter_seed", "early_termination"):
        if getattr(scene.settings, key) is not None and key in OPTIONS[mode]:
            kw[key] = getattr(scene.settings, key)

    def one(cams_):
        out = list(render_mode(mode, scene.volume, tf, cams_, step=scene.settings.step,
                               background=scene.settings.background, **kw))
        if len(out) != len(cams_):
            raise AssertionError(f"dvr.modes.render_mode({mode!r}) returned {len(out)} images "
                                 f"for {len(cams_)} views")
        for c, img in zip(cams_, out):
            if np.shape(img) != (c.height_px, c.width, 4):
                raise AssertionError(f"dvr.modes.render_mode({mode!r}) returned shape "
                                     f"{np.shape(img)}; expected {(c.height_px, c.width, 4)}")
        return [np.asarray(img, dtype=np.float32) for img in out]

    if "jitter_seed" in kw:  # jitter offsets are drawn for all views together: one call
        with bar() as b:
            images = one(list(scene.cameras))
            b.update(len(images))
        return images
    for cam in bar():
        images += one([cam])
    return images


def render_views(args) -> list:
    """Read the scene (with the overrides in ``args``) and render every view; nothing is
    written. Returns the list of ``(H, W, 4)`` float32 images."""
    scene = _build_scene(args)
    mode = args.mode or "ea"
    check_limits(scene, mode)
    options = {}
    if args.iso is not None:
        if mode == "ea":
            raise bad(_F, "--iso", args.iso, "only with a --mode that uses an iso value (not 'ea')")
        options["iso"] = float(args.iso)
    if args.transfer is not None:
        tf = load_transfer(args.transfer, value_range=scene.volume.value_range)
    else:
        tf = scene.transfer
    if tf is None:
        raise bad(_F, "--transfer", None, f"a transfer file: the scene {str(args.scene)!r} has no "
                                          "[transfer] table")
    return _render_all(scene, tf, mode, options)


def write_views(images, out_dir, exposure=None) -> list[Path]:
    """Write ``view_NNN.exr`` and ``view_NNN.png`` for ``images`` into ``out_dir``,
    all or nothing, replacing every ``view_NNN`` file there (see the module docstring).
    Returns the paths written, in order."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise bad(_F, "--out", str(out_dir), "a folder (this path is a file)")
    if not images:
        raise bad(_F, "images", images, "at least one image")
    if exposure is None:  # one exposure for all views: their pixels as one (N, 1, 3) image
        exposure = auto_exposure(np.concatenate(
            [np.asarray(im, dtype=np.float32)[..., :3].reshape(-1, 1, 3) for im in images]))
    created = not out.exists()
    try:
        with staging(out, RENDER_OWNED) as stage:
            for i, im in enumerate(images):
                write_exr(stage / f"view_{i:03d}.exr", np.asarray(im, dtype=np.float32))
                write_png(stage / f"view_{i:03d}.png", np.asarray(im, dtype=np.float32)[..., :3],
                          exposure=exposure)
            return publish(stage, out, RENDER_OWNED)
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # only if still empty
        raise


def run(args) -> int:
    """Run ``dvr render`` with parsed ``args``; returns 0 (bad input raises, and
    ``dvr.cli`` turns it into a message and exit status 2)."""
    with locked(_F, "--out", args.out):  # no second command writes this folder meanwhile
        claim(_F, "--out", args.out, RENDER_OWNED, overwrite=getattr(args, "overwrite", False))
        images = render_views(args)
        for p in write_views(images, args.out, getattr(args, "exposure", None)):
            print(p)
    return 0
