"""``dvr gradcheck SCENE``: Dr.Jit images and gradients against the JAX reference and
float64 finite differences ([`dvr.verify.gradcheck.gradcheck`][dvr.verify.gradcheck.gradcheck]); prints the table and
exits with status 1 when a row fails."""

from __future__ import annotations

import json

from ..errors import bad
from ..io import atomic_write_bytes, load_scene, load_transfer
from ..verify.gradcheck import Tolerances, format_table, gradcheck
from .args import positive, transfer_argument, writable_file

_F = "dvr gradcheck"


def add_arguments(p):
    p.add_argument("scene", help="scene TOML file")
    transfer_argument(p)
    p.add_argument("--views", type=int, default=2, metavar="N",
                   help="how many of the scene's views to check")
    p.add_argument("--width", type=int, default=48, metavar="W", help="image width for the check")
    p.add_argument("--height", type=int, default=48, metavar="H", help="image height for the check")
    p.add_argument("--seed", type=int, default=0, help="seed of the loss weights and tangents")
    p.add_argument("--json", metavar="FILE", help="also write the rows to this JSON file (default: none)")
    p.add_argument("--image-tol", type=float, default=Tolerances.image, metavar="TOL",
                   help="max |Dr.Jit - JAX| / max radiance")
    p.add_argument("--cosine-min", type=float, default=Tolerances.cosine, metavar="C",
                   help="minimum gradient cosine similarity")


def run(args) -> int:
    positive(_F, "--width", args.width, int)
    positive(_F, "--height", args.height, int)
    positive(_F, "--image-tol", args.image_tol)
    if not (0 < args.cosine_min <= 1):
        raise bad(_F, "--cosine-min", args.cosine_min, "a cosine in (0, 1]")
    if args.json:
        writable_file(_F, "--json", args.json)  # before the work, not after it
    scene = load_scene(args.scene)
    tf = load_transfer(args.transfer, value_range=scene.volume.value_range) if args.transfer \
        else scene.transfer
    if tf is None:
        raise bad(_F, "--transfer", None, f"a transfer file: the scene {args.scene!r} has no "
                                          "[transfer] table")
    n = len(scene.cameras)
    if not (1 <= args.views <= n):
        raise bad(_F, "--views", args.views, f"a number of views in [1, {n}] (the scene has {n})")
    cams = [c.with_size(args.width, args.height) for c in scene.cameras[:args.views]]
    rows = gradcheck(scene.volume, tf, cams, scene.settings, seed=args.seed,
                     tol=Tolerances(image=args.image_tol, cosine=args.cosine_min),
                     progress=lambda m: print(f"[gradcheck] {m}", flush=True))
    print(format_table(rows))
    if args.json:
        atomic_write_bytes(args.json, json.dumps([r.as_dict() for r in rows], indent=2).encode())
    ok = all(r.passed for r in rows)
    print("gradcheck:", "all checks passed" if ok else "SOME CHECKS FAILED")
    return 0 if ok else 1
