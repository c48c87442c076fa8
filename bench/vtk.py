"""From VTK screenshots to a transfer function and back, on shipped volumes × ParaView presets.

For each volume (``--scenes``; default the CT head and the tooth, whose data reach the box
faces, the nucleon and the fuel) and each ParaView preset (``PRESETS``: three colour maps
in three colour spaces, each with its own opacity function of 3–5 points, midpoints and
sharpness included), the truth is the preset baked to 256 knots with the opacity per
unit distance u = the smallest voxel spacing (``dvr.io.from_paraview``: κ = −ln(1 − α)/u,
q = c·κ), the opacity window placed on the volume's data (``window``). VTK 9.7's GPU ray
caster renders it at a sample distance of ``--sample-distance`` voxels on ParaView's
blue-grey background, and ``dvr.verify.vtk.screenshot_vtk`` saves 8 training and 4 held-out
views of ``--size``² as 8-bit RGB PNG screenshots (what *Save Screenshot* writes). Then, as
``dvr scene-from-paraview`` + ``dvr fit --targets`` have it: the ``"points"`` box, dvr's
step = the sample distance with ``samples = "vtk"``, the PNGs read as targets against the
background, LM on 64 knots from the flat start, λ from the evidence, σ from the residuals
(floored at the 8-bit rounding noise), error bars with model error (``fit.sandwich``).
One row per (volume, preset):

- ``conventions_psnr``: dvr's render of the truth against VTK's held-out screenshots (dB),
  what the renderers disagree by before any fit;
- ``tf_error_kappa``/``tf_error_q``: relative L2 error weighted by the visible path length
  under the truth, identifiable knots (``FitProblem.tf_error``);
- ``heldout_psnr_dvr``: dvr's render of the fit on the held-out views against the
  screenshots (RGB, peak 1: the 8-bit full scale); ``heldout_psnr_vtk``: VTK's re-render of
  the exported ParaView preset (``dvr.io.write_paraview`` with colours from the knots the
  fit knows, ``dvr.io.known_colours``, as ``dvr export`` has it; read back as ParaView would: colour and opacity points interpolated linearly) on
  the same views;
- ``within_1sigma``/``within_2sigma``: share of the identifiable knot values (κ and the
  three q of each knot) whose truth lies within 1 and 2 posterior σ;
- ``fit_seconds`` (``FitResult.solve_seconds``: every second of the solve, the evidence and
  the error bars included), ``target_seconds`` (VTK's screenshots).

``--step-study`` adds the TF error against dvr's step on one case (the first volume and
preset, at ``--study-size``², default 128²): steps {2, 1, ½}·d with dvr's midpoint
placement, and the VTK placement at d. Bars: TF
error ≤ 3 %, held-out ≥ 40 dB for dvr and for VTK, 55–85 % within 1σ and 85–99 % within
2σ per row. Prints one JSON object on the last line of stdout; ``--out FILE`` also writes it.

    .venv/bin/python bench/vtk.py [--size 256] [--scenes ct_head,tooth] [--presets ...]
        [--sample-distance 0.5] [--step-study] [--out FILE]

Needs the ``vtk`` extra (``scripts/setup.sh`` installs it with Mesa for offscreen
rendering).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from emit import emit_json  # noqa: E402  (bench/emit.py: one JSON line, --out)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from dvr import RenderSettings, render  # noqa: E402
from dvr.io import from_paraview, known_colours, load_scene, write_paraview  # noqa: E402
from dvr.verify.vtk import psnr, render_vtk, screenshot_vtk  # noqa: E402
from fit.driver import fit  # noqa: E402
from fit.problem import FitProblem  # noqa: E402
from fit.targets import heldout_cameras  # noqa: E402

SCENES = ("ct_head", "tooth", "nucleon", "fuel")
#: ParaView's default background (blue-grey), what its screenshots show behind the volume
BACKGROUND = (0.32, 0.34, 0.43)
#: LM iterations (dvr fit --max-steps)
MAX_STEPS = int(os.environ.get("DVR_BENCH_VTK_STEPS", "150"))


def _opacity(kind: str, a: float, b: float, top: float) -> list:
    """Opacity points ``[x, α, midpoint, sharpness, …]`` on the window [a, b] of s."""
    m = 0.5 * (a + b)
    if kind == "ramp":  # zero below a, a linear ramp to the top at b
        pts = [(0.0, 0.0, 0.5, 0.0), (a, 0.0, 0.5, 0.0), (b, top, 0.5, 0.0), (1.0, top, 0.5, 0.0)]
    elif kind == "tent":  # a peak in the window's middle, its sides curved (sharpness 0.4)
        pts = [(0.0, 0.0, 0.5, 0.0), (a, 0.0, 0.5, 0.4), (m, top, 0.5, 0.4),
               (b, 0.3 * top, 0.5, 0.0), (1.0, 0.3 * top, 0.5, 0.0)]
    else:  # "steps": a shoulder then a plateau, midpoints moved (0.3, 0.7), sharpness 0.6
        pts = [(0.0, 0.0, 0.5, 0.0), (a, 0.0, 0.3, 0.6), (a + 0.35 * (b - a), 0.5 * top, 0.7, 0.6),
               (b, top, 0.5, 0.0), (1.0, top, 0.5, 0.0)]
    return [float(v) for p in pts for v in p]


#: three ParaView presets (colour points as ParaView ships them, on s ∈ [0, 1]) and the
#: shape of their own opacity function (``_opacity``)
PRESETS = {
    "Cool to Warm": {"ColorSpace": "Diverging", "opacity": "ramp",
                     "RGBPoints": [0.0, 0.23137, 0.29803, 0.75294, 0.5, 0.86499, 0.86499, 0.86499,
                                   1.0, 0.70588, 0.01568, 0.14901]},
    "Black-Body Radiation": {"ColorSpace": "RGB", "opacity": "tent",
                             "RGBPoints": [0.0, 0.0, 0.0, 0.0, 0.39, 0.90196, 0.0, 0.0,
                                           0.58, 0.90196, 0.90196, 0.0, 1.0, 1.0, 1.0, 1.0]},
    "Viridis (matplotlib)": {"ColorSpace": "Lab", "opacity": "steps",
                             "RGBPoints": [0.0, 0.267004, 0.004874, 0.329415, 0.25, 0.229739,
                                           0.322361, 0.545706, 0.5, 0.127568, 0.566949, 0.550556,
                                           0.75, 0.369214, 0.788888, 0.382914, 1.0, 0.993248,
                                           0.906157, 0.143936]},
}


def window(volume) -> tuple[float, float]:
    """The opacity window [a, b] of s: from the median to the 99.9th percentile of the
    voxels above 2 % of the range (below them: air and background)."""
    s = volume.normalized().ravel()
    s = s[s > 0.02]
    return float(np.quantile(s, 0.5)), float(np.quantile(s, 0.999))


def preset_doc(name: str, volume, top: float) -> dict:
    p = PRESETS[name]
    a, b = window(volume)
    return {"Name": name, "ColorSpace": p["ColorSpace"], "RGBPoints": p["RGBPoints"],
            "Points": _opacity(p["opacity"], a, b, top)}


def opacity_top(name: str, volume, u: float, cams, settings) -> float:
    """The preset's largest opacity per unit distance, set so that the views' mean
    opacity over the volume's pixels is about 0.6 (bisection in log α on one 48² view):
    neither transparent nor a wall."""
    cam = cams[0].with_size(48, 48)
    lo, hi = 1e-4, 0.9
    for _ in range(14):
        mid = float(np.sqrt(lo * hi))
        tf = from_paraview(preset_doc(name, volume, mid), knots=256, unit_distance=u)
        img = render(volume, tf, [cam], settings)[0]
        a = img[..., 3]
        hit = a > 1e-3
        mean = float(a[hit].mean()) if hit.any() else 0.0
        lo, hi = (mid, hi) if mean < 0.6 else (lo, mid)
    return float(np.sqrt(lo * hi))


def case(scene: str, preset: str, size: int, d_vox: float, work: Path, progress: bool,
         step_factor: float = 1.0, samples: str = "vtk") -> dict:
    sc = load_scene(ROOT / "scenes" / f"{scene}.toml")
    vol = sc.volume.with_box("points")
    u = float(min(vol.spacing))
    d = d_vox * u
    train = [c.with_size(size, size) for c in sc.cameras[:8]]
    held = [c.with_size(size, size) for c in heldout_cameras(train, 4)]
    st_match = RenderSettings(step=d_vox, background=BACKGROUND, samples="vtk")
    top = opacity_top(preset, vol, u, train, st_match)
    doc = preset_doc(preset, vol, top)
    truth = from_paraview(doc, knots=256, unit_distance=u)
    shots = work / f"{scene}-{preset.split()[0].lower()}"
    t0 = time.perf_counter()
    screenshot_vtk(vol, truth, train + held, shots, sample_distance=d, unit_distance=u,
                   background=BACKGROUND)
    t_targets = time.perf_counter() - t0
    sc.volume, sc.volumes, sc.transfer = vol, None, None
    sc.cameras, sc.camera_volumes, sc.camera_images = train + held, None, None
    sc.width = sc.height = size
    sc.settings = RenderSettings(step=d_vox * step_factor, background=BACKGROUND, samples=samples)
    p = FitProblem.from_scene(sc, targets=shots, knots=64, heldout=4)
    p.true_tf = truth
    res = fit(p, "lm", progress=progress, max_steps=MAX_STEPS)
    unc = res.uncertainty
    e = p.tf_error(res.tf, unc["identifiable"])
    z = p.sigma_distances(res)
    tg_ho = p.heldout_targets[..., :3]
    conv = psnr(np.stack(render(vol, truth, held, st_match))[..., :3], tg_ho, peak=1.0)
    dvr_ho = psnr(np.stack(render(vol, res.tf, held, sc.settings))[..., :3], tg_ho, peak=1.0)
    pv = work / f"{shots.name}.json"
    losses = write_paraview(pv, res.tf, value_range=(0.0, 1.0), unit_distance=u,
                            visible=known_colours(res.tf, unc["absorption"], unc["emission"]))
    back = from_paraview(pv, knots=1024, value_range=(0.0, 1.0), unit_distance=u)
    vtk_ho = psnr(np.stack(render_vtk(vol, back, held, sample_distance=d, unit_distance=u,
                                      background=BACKGROUND))[..., :3], tg_ho, peak=1.0)
    return {"scene": scene, "preset": preset, "volume": list(vol.shape_xyz),
            "window": list(window(vol)), "opacity_top": top, "sample_distance_voxels": d_vox,
            "step_voxels": d_vox * step_factor, "samples": samples,
            "conventions_psnr": conv, "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
            "worst_knot_kappa": e["worst_knot"]["kappa"], "worst_knot_q": e["worst_knot"]["q"],
            "heldout_psnr_dvr": dvr_ho, "heldout_psnr_vtk": vtk_ho,
            "export_losses": len(losses),
            "within_1sigma": float(np.mean(z <= 1)), "within_2sigma": float(np.mean(z <= 2)),
            "identifiable_values": int(z.size), "sigma": res.evidence["sigma"],
            "lam": res.evidence["lam"], "iterations": res.iterations, "status": res.status,
            "fit_seconds": res.solve_seconds, "compile_seconds": res.compile_seconds,
            "target_seconds": t_targets}


def meets(r: dict) -> bool:
    return (r["tf_error_kappa"] <= 0.03 and r["tf_error_q"] <= 0.03
            and r["heldout_psnr_dvr"] >= 40.0 and r["heldout_psnr_vtk"] >= 40.0
            and 0.55 <= r["within_1sigma"] <= 0.85 and 0.85 <= r["within_2sigma"] <= 0.99)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256, help="image size (pixels)")
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scene names")
    ap.add_argument("--presets", default=",".join(PRESETS), help="comma-separated preset names")
    ap.add_argument("--sample-distance", type=float, default=0.5,
                    help="VTK's sample distance in voxels (smallest spacing)")
    ap.add_argument("--step-study", action="store_true", help="add the step study rows")
    ap.add_argument("--study-size", type=int, default=128, help="image size of the step study")
    ap.add_argument("--progress", action="store_true", help="progress bars")
    ap.add_argument("--out", type=Path, help="also write the JSON here")
    a = ap.parse_args(argv)
    names = [n for n in a.scenes.split(",") if n]
    presets = [n for n in a.presets.split(",") if n]
    bad = [n for n in names if not (ROOT / "scenes" / f"{n}.toml").is_file()]
    badp = [n for n in presets if n not in PRESETS]
    if bad or badp:
        print(f"vtk.py: error: no scene {bad} / preset {badp}; valid: {', '.join(SCENES)} / "
              f"{', '.join(PRESETS)}", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rows, study = [], []
    with tempfile.TemporaryDirectory(prefix="dvr-bench-vtk-") as tmp:
        for n in names:
            for pr in presets:
                rows.append(case(n, pr, a.size, a.sample_distance, Path(tmp), a.progress))
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        if a.step_study:
            for factor, samples in ((2.0, "midpoints"), (1.0, "midpoints"), (0.5, "midpoints"),
                                    (1.0, "vtk")):
                study.append(case(names[0], presets[0], a.study_size, a.sample_distance, Path(tmp),
                                  a.progress, factor, samples))
                print(json.dumps(study[-1]), file=sys.stderr, flush=True)
    out = {"benchmark": "vtk", "size": a.size, "study_size": a.study_size, "max_steps": MAX_STEPS, "views": 8, "heldout_views": 4,
           "sample_distance_voxels": a.sample_distance, "background": list(BACKGROUND),
           "rows": rows, "step_study": study,
           "bars": {"tf_error": 0.03, "heldout_psnr": 40.0, "within_1sigma": [0.55, 0.85],
                    "within_2sigma": [0.85, 0.99]},
           "meets_bars": [f"{r['scene']}/{r['preset']}" for r in rows if meets(r)],
           "load_avg_1min_start": load0, "load_avg_1min_end": os.getloadavg()[0],
           "seconds": time.perf_counter() - t0, "cpu_count": os.cpu_count(),
           "machine": platform.machine()}
    emit_json(out, a.out, "vtk.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
