"""``dvr export RUN --paraview FILE.json [--slicer FILE.vp] [--csv FILE.csv]``: a fitted
transfer function for ParaView and 3D Slicer.

Reads ``RUN/transfer.toml`` (the fitted knots) and ``RUN/metrics.json`` (the fit's
one-sigma values per knot, ``uncertainty``, and the scene it ran on, ``cli_options.scene``),
and writes, atomically:

- ``--paraview FILE.json`` — a ParaView preset ([`dvr.io.presets.write_paraview`][dvr.io.presets.write_paraview]):
  colours at emission scale 1 only from the visible knots whose colour the fit knows
  ([`dvr.io.presets.known_colours`][dvr.io.presets.known_colours]), opacities per
  ``--unit-distance``, x positions the raw data values of ``--value-range``;
- ``--slicer FILE.vp`` — a 3D Slicer volume property ([`dvr.io.slicer.write_vp`][dvr.io.slicer.write_vp]),
  opacities per 1 world unit (Slicer's fixed unit distance);
- ``--csv FILE.csv`` — the knots as they are, ``s,q_r,q_g,q_b,kappa`` (lossless,
  [`dvr.io.presets.write_csv`][dvr.io.presets.write_csv]).

``--value-range`` defaults to the scene volume's value range (its ``[volume] range``,
else the data's min..max) and ``--unit-distance`` to its smallest voxel spacing; the scene
is read only for what is not given (its path as the fit was given it: run from the same
folder, or pass both options). Prints one line per file written (with what to set in
ParaView or Slicer) and then one line per thing the files cannot carry (``lost: …``:
clipped colours, emission at invisible or κ = 0 knots, saturated opacities). An existing
output file is refused unless ``--overwrite``; nothing is written unless every output can
be.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..errors import bad
from .args import writable_file

_F = "dvr export"
_SUFFIX = {"--paraview": ".json", "--slicer": ".vp", "--csv": ".csv"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("run", metavar="RUN", help="a dvr fit run folder (with transfer.toml and metrics.json)")
    a("--paraview", metavar="FILE.json", help="write a ParaView preset here (default: none)")
    a("--slicer", metavar="FILE.vp", help="write a 3D Slicer volume property here (default: none)")
    a("--csv", metavar="FILE.csv", help="write the knots as CSV, s,q_r,q_g,q_b,kappa (default: none)")
    a("--unit-distance", type=float, metavar="U",
      help="ParaView's scalar opacity unit distance, world units > 0 (default: the scene "
           "volume's smallest voxel spacing)")
    a("--value-range", type=float, nargs=2, metavar=("LO", "HI"),
      help="raw data values at s = 0 and s = 1 (default: the scene volume's value range)")
    a("--name", default="dvr fit", help="the preset's name in ParaView")
    a("--overwrite", action="store_true", help="replace output files that exist")


def _run_files(run) -> tuple[Path, dict]:
    """RUN's ``transfer.toml`` path and parsed ``metrics.json``; errors for a folder that is
    not a fit run folder."""
    d = Path(run)
    if not d.is_dir():
        raise bad(_F, "RUN", str(run), "an existing dvr fit run folder", FileNotFoundError)
    missing = [n for n in ("transfer.toml", "metrics.json") if not (d / n).is_file()]
    if missing:
        raise bad(_F, "RUN", str(run), f"a dvr fit run folder (this one has no "
                                       f"{' and no '.join(missing)})", FileNotFoundError)
    try:
        m = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise bad(_F, "RUN", str(run), f"a run folder whose metrics.json is valid JSON ({e})") from None
    if not isinstance(m, dict):
        raise bad(_F, "RUN", str(run), "a run folder whose metrics.json is a JSON object")
    return d / "transfer.toml", m


def _identifiable(m: dict, tf):
    """The (R,) flags of the knots whose colour and opacity the fit knows
    ([`dvr.io.presets.known_colours`][dvr.io.presets.known_colours] of the run's one-sigma values), or None when the
    run has no error bars; a metrics.json with flags and no sigmas uses its flags."""
    import numpy as np

    from ..io.presets import known_colours

    R = tf.knots
    unc = m.get("uncertainty") or {}
    flags = unc.get("identifiable")
    if flags is None:
        return None
    a = np.asarray(flags)
    if a.shape != (R,) or a.dtype != bool:
        raise bad(_F, "RUN", "metrics.json uncertainty.identifiable",
                  f"{R} booleans, one per knot of transfer.toml")
    try:
        return known_colours(tf, unc["absorption"], unc["emission"])
    except (KeyError, TypeError, ValueError):
        return a


def _scene_volume(run: Path, m: dict, need: str):
    """The first volume of the run's scene (for ``need``: the options not given)."""
    from ..io import load_scene

    scene = (m.get("cli_options") or {}).get("scene") or m.get("scene")
    if not scene:
        raise bad(_F, need, None, f"a value: {run}/metrics.json names no scene to take it from")
    if not Path(scene).is_file():
        raise bad(_F, need, None, f"a value: the run's scene {scene!r} (metrics.json) is not "
                                  f"found from here; run where the fit ran, or give "
                                  f"--value-range LO HI and --unit-distance U", FileNotFoundError)
    return load_scene(scene).volume


def run(args) -> int:
    import numpy as np

    from ..io import load_transfer, write_csv, write_paraview, write_vp
    from ..io.slicer import SLICER_UNIT_DISTANCE

    outs = {flag: getattr(args, flag[2:]) for flag in _SUFFIX}
    outs = {k: v for k, v in outs.items() if v is not None}
    if not outs:
        raise bad(_F, "--paraview", None, "at least one output: --paraview FILE.json, "
                                          "--slicer FILE.vp or --csv FILE.csv")
    u = args.unit_distance
    if u is not None and not (math.isfinite(u) and u > 0):
        raise bad(_F, "--unit-distance", u, "a distance > 0 in world units")
    vr = args.value_range
    if vr is not None and not (all(map(math.isfinite, vr)) and vr[1] > vr[0]):
        raise bad(_F, "--value-range", vr, "LO HI, finite raw data values with HI > LO")
    seen = {}
    for flag, path in outs.items():
        p = Path(path)
        if p.suffix.lower() != _SUFFIX[flag]:
            raise bad(_F, flag, path, f"a file name ending in {_SUFFIX[flag]}")
        key = p.resolve()
        if key in seen:
            raise bad(_F, flag, path, f"a file other than {seen[key]}'s")
        seen[key] = flag
        writable_file(_F, flag, p)
        if p.exists() and not args.overwrite:
            raise bad(_F, flag, path, "a file that does not exist yet (or --overwrite)",
                      FileExistsError)
    toml, m = _run_files(args.run)
    tf = load_transfer(toml)
    ident = _identifiable(m, tf)
    if vr is None or u is None:
        vol = _scene_volume(Path(args.run), m, "--value-range" if vr is None else "--unit-distance")
        vr = tuple(vol.value_range) if vr is None else vr
        u = float(np.min(vol.spacing)) if u is None else u
    vr = (float(vr[0]), float(vr[1]))
    lost = {}
    if "--paraview" in outs:
        lost["ParaView"] = write_paraview(outs["--paraview"], tf, name=args.name, value_range=vr,
                                          unit_distance=u, visible=ident)
        print(f"{outs['--paraview']}: ParaView preset, {tf.knots} points over values "
              f"[{vr[0]:.6g}, {vr[1]:.6g}]; in ParaView: Choose Preset > Import, tick 'Use "
              f"preset range', Apply; set Scalar Opacity Unit Distance to {u:.6g}")
    if "--slicer" in outs:
        lost["Slicer"] = write_vp(outs["--slicer"], tf, name=args.name, value_range=vr,
                                  unit_distance=SLICER_UNIT_DISTANCE, visible=ident)
        print(f"{outs['--slicer']}: 3D Slicer volume property, {tf.knots} points over values "
              f"[{vr[0]:.6g}, {vr[1]:.6g}], opacity per {SLICER_UNIT_DISTANCE:g} world unit; in "
              f"Slicer: Add Data, then pick it as the Volume Rendering property (keep Shift at 0)")
    if "--csv" in outs:
        write_csv(outs["--csv"], tf)
        print(f"{outs['--csv']}: CSV s,q_r,q_g,q_b,kappa, {tf.knots} knots (lossless; s = "
              f"(value - {vr[0]:.6g})/{vr[1] - vr[0]:.6g})")
    if ident is not None and not ident.all():
        print(f"not identifiable (set no colour): knots {np.nonzero(~ident)[0].tolist()}")
    seen = {}  # the same loss in both files is printed once
    for where, losses in lost.items():
        for loss in losses:
            seen.setdefault(loss.text, []).append(where)
    for text, where in seen.items():
        print(f"lost ({', '.join(where)}): {text}")
    return 0
