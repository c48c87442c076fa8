"""Transfer-function recovery on targets dvr did not render, on every shipped volume.

For each scene (``--scenes``, default all shipped ones): targets from the independent JAX
reference in float64 at a fifth of the scene's step, from the scene's true TF (24 knots
for the sparse volumes, 64 for the CT head, chest and phantom), with Gaussian noise of
``--noise`` (default 0.5 %) relative to the peak radiance; 8 training views of ``--size``²
(default 128²) and 4 held-out views; ``dvr fit``'s defaults (LM, 64 knots, λ from the
evidence, noise estimated). One row per scene:

- ``tf_error_kappa``, ``tf_error_q``: relative L2 error weighted by the visible path length
  under the truth (``FitProblem.tf_error``); ``worst_knot_kappa``/``_q``: the largest error
  at an identifiable knot the images see, relative to the weighted RMS of the truth;
- ``heldout_psnr`` (dB, at the best iterate), ``sigma`` (the estimated noise) and
  ``lam`` (the evidence's λ), ``coverage_1sigma`` (share of identifiable knot values within
  one posterior sigma of the truth), ``iterations``, ``fit_seconds`` (solve time as
  ``fit.driver`` counts it), ``target_seconds`` (rendering the targets);

plus one ``inverse_crime`` row: the CT head with targets rendered by dvr itself at the
fit's step and no noise (what the first round measured); ``hot_pixels``: the nucleon's
foreign targets with 0.2 % of the pixels set to 20× the peak, fitted with least squares
and with the Cauchy loss; ``mitsuba``: targets that Mitsuba 3 rendered (Monte Carlo,
``fit.synthetic.mitsuba_targets``: the analytic phantom with an affine TF, 4 views of 32²,
1024 samples per pixel in 16 batches, every pixel's noise from their spread) and the share
of identifiable knot values within 1, 2 and 3 sigma of the truth. Prints one JSON object on the last
line of stdout; ``--out FILE`` also writes it.

    .venv/bin/python bench/foreign.py [--size 128] [--scenes tooth,engine] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

from emit import emit_json  # noqa: E402  (bench/emit.py: one JSON line, --out)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from dvr.io import load_scene  # noqa: E402
from fit.driver import fit  # noqa: E402
from fit.problem import FitProblem  # noqa: E402
from fit.synthetic import SyntheticTargets  # noqa: E402

SCENES = ("tooth", "engine", "fuel", "nucleon", "hydrogen_orbital", "ct_head", "ct_chest",
          "analytic")


def run(name: str, size: int, views: int, synthetic: SyntheticTargets, progress: bool) -> dict:
    sc = load_scene(ROOT / "scenes" / f"{name}.toml")
    sc.cameras = [c.with_size(size, size) for c in sc.cameras[:views]]
    sc.width = sc.height = size
    t0 = time.perf_counter()
    p = FitProblem.from_scene(sc, knots=64, heldout=4, synthetic=synthetic)
    t_targets = time.perf_counter() - t0
    res = fit(p, "lm", progress=progress)
    e = p.tf_error(res.tf, res.uncertainty["identifiable"])
    z = p.sigma_distances(res)
    within, n = int(np.sum(z <= 1)), int(z.size)
    return {"scene": name, "volume": list(sc.volume.shape_xyz), "true_knots": sc.transfer.knots,
            "targets": synthetic.describe(sc), "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
            "worst_knot_kappa": e["worst_knot"]["kappa"], "worst_knot_q": e["worst_knot"]["q"],
            "knots_counted": e["worst_knot"]["knots_counted"],
            "heldout_psnr": res.heldout_psnr,
            "sigma": res.evidence["sigma"], "lam": res.evidence["lam"],
            "rounds": len(res.evidence["rounds"]), "coverage_1sigma": within / max(n, 1),
            "identifiable_values": n, "iterations": res.iterations, "status": res.status,
            "fit_seconds": res.solve_seconds, "compile_seconds": res.compile_seconds,
            "target_seconds": t_targets}


def hot_pixels(size: int, views: int, synthetic: SyntheticTargets, progress: bool) -> dict:
    """The nucleon with hot pixels, least squares against the Cauchy loss (docstring)."""
    sc = load_scene(ROOT / "scenes" / "nucleon.toml")
    sc.cameras = [c.with_size(size, size) for c in sc.cameras[:views]]
    sc.width = sc.height = size
    p = FitProblem.from_scene(sc, knots=64, heldout=4, synthetic=synthetic)
    tg = p.targets.copy()
    hot = np.random.default_rng(5).random(tg.shape[:3]) < 0.002
    tg[hot, :3] = 20 * p.peak
    out = {"scene": "nucleon", "hot_fraction": float(hot.mean()), "hot_value": "20 x peak"}
    for loss in ("l2", "cauchy"):
        q = FitProblem(p.volume, p.cameras, tg, knots=64, settings=p.settings, heldout=p.heldout,
                       heldout_targets=p.heldout_targets, true_tf=p.true_tf, loss=loss)
        r = fit(q, "lm", progress=progress)
        e = q.tf_error(r.tf)
        out[loss] = {"tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
                     "heldout_psnr": r.heldout_psnr, "iterations": r.iterations,
                     "fit_seconds": r.solve_seconds}
    return out


def mitsuba(progress: bool) -> dict:
    """Mitsuba's Monte Carlo targets of the phantom, recovered within their error bars."""
    from dvr.io import scene_from_dict
    from fit.synthetic import mitsuba_targets

    doc = {"volume": {"analytic": "gaussian_blobs", "shape": [24, 24, 24], "range": [0.0, 1.0]},
           "transfer": {"points": [0.0, 1.0], "absorption": [0.0, 0.3],
                        "emission": [[0.0, 0.0, 0.0], [0.2, 0.15, 0.1]], "knots": 64},
           "render": {"width": 32, "height": 32, "step": 0.5},
           "views": {"kind": "orbit", "count": 4, "distance": 1.6, "elevation": 25.0}}
    sc = scene_from_dict(doc)
    t0 = time.perf_counter()
    images, noise = mitsuba_targets(sc, sc.cameras, spp=1024, batches=16, seed=0)
    t_targets = time.perf_counter() - t0
    p = FitProblem(sc.volume, sc.cameras, images, knots=64, settings=sc.settings,
                   true_tf=sc.transfer, noise=noise)
    res = fit(p, "lm", progress=progress)
    e = p.tf_error(res.tf)
    z = p.sigma_distances(res)
    return {"scene": "analytic phantom, affine TF", "views": 4, "size": 32, "spp": 1024,
            "batches": 16, "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
            "identifiable_values": int(z.size), "within_1sigma": float(np.mean(z <= 1)),
            "within_2sigma": float(np.mean(z <= 2)), "within_3sigma": float(np.mean(z <= 3)),
            "lam": res.evidence["lam"], "iterations": res.iterations,
            "fit_seconds": res.solve_seconds, "target_seconds": t_targets}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128, help="image size (pixels)")
    ap.add_argument("--views", type=int, default=8, help="training views")
    ap.add_argument("--noise", type=float, default=0.005, help="noise relative to the peak")
    ap.add_argument("--seed", type=int, default=1, help="noise seed")
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scene names")
    ap.add_argument("--no-crime", action="store_true", help="skip the inverse-crime row")
    ap.add_argument("--no-hot", action="store_true", help="skip the hot-pixel rows")
    ap.add_argument("--no-mitsuba", action="store_true", help="skip the Mitsuba row")
    ap.add_argument("--progress", action="store_true", help="progress bars")
    ap.add_argument("--out", type=Path, help="also write the JSON here")
    a = ap.parse_args(argv)
    names = [n for n in a.scenes.split(",") if n]
    bad = [n for n in names if not (ROOT / "scenes" / f"{n}.toml").is_file()]
    if bad:
        print(f"foreign.py: error: no scene {bad}; valid: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rows = []
    for n in names:
        rows.append(run(n, a.size, a.views, SyntheticTargets("reference", noise=a.noise,
                                                              seed=a.seed), a.progress))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    crime = None if a.no_crime else run("ct_head", a.size, a.views, SyntheticTargets(), a.progress)
    hot = None if a.no_hot else hot_pixels(a.size, a.views, SyntheticTargets(
        "reference", noise=a.noise, seed=a.seed), a.progress)
    mi = None if a.no_mitsuba else mitsuba(a.progress)
    out = {"benchmark": "foreign", "size": a.size, "views": a.views, "heldout_views": 4,
           "noise": a.noise, "seed": a.seed, "rows": rows, "inverse_crime": crime,
           "hot_pixels": hot, "mitsuba": mi,
           "bars": {"tf_error": 0.03, "heldout_psnr": 40.0},
           "meets_bars": [r["scene"] for r in rows if r["tf_error_kappa"] <= 0.03
                          and r["tf_error_q"] <= 0.03 and r["heldout_psnr"] >= 40.0],
           "load_avg_1min_start": load0, "load_avg_1min_end": os.getloadavg()[0],
           "seconds": time.perf_counter() - t0, "cpu_count": os.cpu_count(),
           "machine": platform.machine()}
    emit_json(out, a.out, "foreign.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
