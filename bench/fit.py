"""Transfer-function fitting solvers compared on the CT head, printed as JSON.

Problem: ``scenes/ct_head.toml`` (real CT head, skin-and-bone TF as ground truth), 8
training views of 128² on a Fibonacci sphere (the DiffDVR protocol) at the scene's
camera distance, R = 64 knots, 4 held-out views (an orbit at 45° elevation), every
solver from its documented start (flat for lm/gn/bfgs/lm_jax; Adam: random normal
pre-activations, seed 0). One entry per solver:

- ``renderer_calls`` (forward / jvp / jacobian / adjoint passes), ``seconds`` (solver
  time, JIT compilation and the per-iteration held-out evaluation excluded),
  ``cpu_seconds``, ``compile_seconds``, ``iterations``, ``status``;
- ``heldout_psnr`` (at the best iterate, the one whose TF is scored; ``last_heldout_psnr``
  at the end), ``tf_error_kappa``, ``tf_error_q`` (histogram-weighted relative L2,
  ``fit.metrics.tf_error``);
- ``trace``: ``[seconds, heldout_psnr]`` after every iteration.

Summary ratios: ``lm_speedup_vs_adam`` = Adam's 200-iteration time / LM's time to reach
Adam's final held-out PSNR (target ≥ 10); ``lm_speedup_vs_lm_jax`` = LM-JAX's time to
its best PSNR / LM-Dr.Jit's time to the same PSNR (target ≥ 10; LM-JAX is capped at
``--lm-jax-budget`` seconds, default 900). The same ratios from CPU time are included
(the machines are shared; CPU time is less disturbed by other processes).

Usage: ``python bench/fit.py [--quick] [--solvers lm,adam,...] [--out FILE]``
(``--quick``: 64² images, R = 32, LM-JAX capped at 120 s).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from dvr.io import load_scene  # noqa: E402
from fit.driver import fit
from fit.metrics import tf_error  # noqa: E402
from fit.problem import FitProblem  # noqa: E402
from fit.runners import SOLVERS  # noqa: E402


def _first_time(trace, level, key=0):
    """Time (trace column ``key``) of the first entry whose PSNR ≥ level, or None."""
    for row in trace:
        if row[-1] is not None and row[-1] >= level:
            return row[key]
    return None


def run_solver(problem, solver, args, **kw):
    if solver == "lm_jax":
        kw["time_budget"] = args.lm_jax_budget
    if solver == "adam":
        kw["max_steps"] = 200
    if args.max_steps and solver not in ("adam",):
        kw["max_steps"] = args.max_steps
    t0 = time.perf_counter()
    res = fit(problem, solver, seed=0, progress=not args.no_progress, **kw)
    if solver == "adam":
        kw_note = {"adam_smooth": res.options["adam_smooth"]}
    else:
        kw_note = {}
    wall = time.perf_counter() - t0
    e = tf_error(res.tf, problem.true_tf, problem.hist_counts, problem.hist_edges)
    trace = [[round(h["seconds"], 4), h["heldout_psnr"]] for h in res.history]
    ctrace = [[round(h["cpu_seconds"], 4), h["heldout_psnr"]] for h in res.history]
    ps = [h["heldout_psnr"] for h in res.history if h["heldout_psnr"] is not None]
    return {
        "renderer_calls": res.renderer_calls, "seconds": round(res.solve_seconds, 3),
        "cpu_seconds": round(res.solve_cpu_seconds, 3),
        "compile_seconds": round(res.compile_seconds, 3), "wall_seconds": round(wall, 3),
        "iterations": res.iterations, "status": res.status,
        # at the best iterate (the one whose TF is scored and written); last: at the end
        "heldout_psnr": res.history[res.best_iteration - 1]["heldout_psnr"] if res.history else None,
        "last_heldout_psnr": res.history[-1]["heldout_psnr"] if res.history else None,
        "best_iteration": res.best_iteration,
        "best_heldout_psnr": max(ps) if ps else None,
        "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
        "final_loss": res.best_loss, **kw_note, "trace": trace, "cpu_trace": ctrace,
    }


def summary(out):
    s = {}
    if "lm" in out and "adam" in out:
        a = out["adam"]
        level = a["heldout_psnr"]
        t = _first_time(out["lm"]["trace"], level)
        tc = _first_time(out["lm"]["cpu_trace"], level)
        s["adam_final_heldout_psnr"] = level
        s["adam_seconds"] = a["seconds"]
        s["lm_seconds_to_adam_psnr"] = t
        s["lm_speedup_vs_adam"] = (a["seconds"] / t) if t else None
        s["lm_speedup_vs_adam_cpu"] = (a["cpu_seconds"] / tc) if tc else None
        s["lm_iterations_to_adam_psnr"] = next(
            (i + 1 for i, r in enumerate(out["lm"]["trace"]) if r[1] is not None and r[1] >= level), None)
    if "lm" in out and "lm_jax" in out:
        j = out["lm_jax"]
        level = j["best_heldout_psnr"]
        tj = _first_time(j["trace"], level)
        tjc = _first_time(j["cpu_trace"], level)
        t = _first_time(out["lm"]["trace"], level)
        tc = _first_time(out["lm"]["cpu_trace"], level)
        s["lm_jax_best_heldout_psnr"] = level
        s["lm_jax_seconds_to_it"] = tj
        s["lm_jax_iterations"] = j["iterations"]
        s["lm_seconds_to_it"] = t
        s["lm_speedup_vs_lm_jax"] = (tj / t) if (t and tj) else None
        s["lm_speedup_vs_lm_jax_cpu"] = (tjc / tc) if (tc and tjc) else None
        # per-iteration time: the same algorithm, so iterates match step for step
        n = min(j["iterations"], out["lm"]["iterations"])
        if n:
            s["lm_jax_seconds_per_iteration"] = j["trace"][n - 1][0] / n
            s["lm_seconds_per_iteration"] = out["lm"]["trace"][n - 1][0] / n
    if "lm" in out:
        s["lm_meets_targets"] = bool((out["lm"]["heldout_psnr"] or 0) >= 50
                                     and out["lm"]["tf_error_kappa"] <= 0.01
                                     and out["lm"]["tf_error_q"] <= 0.01)
    return s


def illposed(args):
    """Ill-posedness study on the CT head (128², R = 64, scene orbit views, flat start):

    1. LM with 1, 2, 4 and 8 of the scene's orbit views (the same 4 held-out views);
    2. the q–κ trade-off in opaque regions: scaling q and κ together by f on the bone
       range (s ≥ 0.45), against scaling only one of them, measured as the PSNR of the
       training images against the true ones;
    3. the singular values of the (compressed) Jacobian at the solution, and the knots
       that the weakest direction moves."""
    from dvr.model import TransferFunction
    from fit.model import DrjitModel

    sc = load_scene(ROOT / "scenes" / "ct_head.toml")
    res = {"views": {}, "tradeoff": {}, "spectrum": {}}
    base = FitProblem.from_scene(sc, knots=64, heldout=4)
    for V in (1, 2, 4, 8):
        p = FitProblem(sc.volume, base.cameras[:V], base.targets[:V], knots=64,
                       settings=sc.settings, heldout=base.heldout,
                       heldout_targets=base.heldout_targets, true_tf=sc.transfer)
        r = fit(p, "lm", progress=not args.no_progress, max_steps=args.max_steps or 150)
        e = tf_error(r.tf, p.true_tf, p.hist_counts, p.hist_edges)
        # the TF error on the knots every view set sees (the 8-view histogram)
        e8 = tf_error(r.tf, p.true_tf, base.hist_counts, base.hist_edges)
        train = p.render_views(r.tf, p.cameras)
        from fit.metrics import psnr
        z = r.z_best
        m = DrjitModel(p, z)
        _, Jc = m.compressed(p.params.y_of(z).astype(np.float32))
        sv = np.linalg.svd(np.asarray(Jc, np.float64), compute_uv=False)
        res["views"][str(V)] = {
            "iterations": r.iterations, "status": r.status, "seconds": round(r.solve_seconds, 2),
            "train_psnr": psnr(train, p.targets),
            "heldout_psnr": r.history[r.best_iteration - 1]["heldout_psnr"],
            "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
            "tf_error_kappa_8view_weights": e8["kappa"], "tf_error_q_8view_weights": e8["q"],
            "unobserved_knots": np.nonzero(~p.free)[0].tolist(),
            "jacobian_condition": float(sv[0] / max(sv[-1], 1e-300)),
        }
        print(f"[illposed] {V} views: {res['views'][str(V)]}", file=sys.stderr, flush=True)
        if V == 8:
            _, s_, Vt = np.linalg.svd(np.asarray(Jc, np.float64))
            w = Vt[-1].reshape(-1, 4)
            F = np.nonzero(p.free)[0]
            top = np.argsort(-np.abs(w).max(1))[:4]
            res["spectrum"] = {
                "singular_values_rel": (s_ / s_[0])[[0, len(s_) // 4, len(s_) // 2, -4, -3, -2, -1]].tolist(),
                "weakest_direction_knots": [int(F[i]) for i in top],
                "weakest_direction_components": [[float(v) for v in w[i]] for i in top],
                "note": "components per knot: (q_R, q_G, q_B, kappa) in pre-activation units"}
    # q–κ trade-off in the opaque range
    tf = sc.transfer
    s_k = tf.positions
    bone = s_k >= 0.45
    ref = base.targets
    for label, fq, fk in (("q and kappa x2", 2.0, 2.0), ("q and kappa x0.5", 0.5, 0.5),
                          ("kappa x2 only", 1.0, 2.0), ("q x2 only", 2.0, 1.0)):
        q = tf.emission.copy()
        k = tf.absorption.copy()
        q[bone] *= fq
        k[bone] *= fk
        img = base.render_views(TransferFunction(q, k), base.cameras)
        from fit.metrics import psnr
        res["tradeoff"][label] = {"train_psnr_vs_true": psnr(img, ref),
                                  "alpha_psnr_vs_true": psnr(np.repeat(img[..., 3:], 3, -1),
                                                             np.repeat(ref[..., 3:], 3, -1), peak=1.0)}
    return res


def jacobian_paths(args):
    """Seconds per LM iteration on the CT head (128², 8 orbit views, R = 64, flat start)
    for each Jacobian path and linear solver (6 iterations each, the first excluded:
    it includes page faults of the first large allocations)."""
    import lineax as lx

    sc = load_scene(ROOT / "scenes" / "ct_head.toml")
    p = FitProblem.from_scene(sc, knots=64, heldout=0)
    out = {}
    for jac, name, ls in (("compressed", "Normal(Cholesky)", None),
                          ("compressed", "QR", lx.QR()),
                          ("full", "Normal(Cholesky)", None),
                          ("bridge", "Normal(Cholesky)", None),
                          ("full", "QR", lx.QR())):
        r = fit(p, "lm", max_steps=6, jacobian=jac, linear_solver=ls, progress=False,
                trace_heldout=False, checkpoint=False)
        t = [h["seconds"] for h in r.history]
        per = (t[-1] - t[0]) / (len(t) - 1)
        out[f"{jac} + {name}"] = {"seconds_per_iteration": round(per, 3),
                                  "first_iteration_s": round(t[0], 3),
                                  "renderer_calls_6_iterations": r.renderer_calls,
                                  "loss_after_6": r.history[-1]["loss"]}
        print(f"[paths] {jac} + {name}: {per:.2f} s/it", file=sys.stderr, flush=True)
    return out


def plot(json_path, png_path):
    """Held-out PSNR against solver time for every solver of a bench JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = json.loads(Path(json_path).read_text())
    fig, ax = plt.subplots(figsize=(7.5, 4))
    entries = list(d["solvers"].items()) + [(k + " (extra)", v) for k, v in d.get("extra", {}).items()]
    for name, r in entries:
        tr = [(t, p_) for t, p_ in r["trace"] if p_ is not None]
        if tr:
            t, p_ = zip(*tr)
            ax.plot(np.maximum(t, 1e-2), p_, lw=1.3, label=name,
                    ls="--" if "extra" in name else "-")
    ax.set_xscale("log")
    ax.set_xlabel("solver time (s, log; compilation and evaluation excluded)")
    ax.set_ylim(bottom=0)
    ax.set_ylabel("held-out PSNR (dB)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    c = d["config"]
    ax.set_title(f"CT head, {c['views']} views of {c['image'][0]}², R = {c['knots']}: bench/fit.py",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64² images, R = 32, LM-JAX capped at 120 s")
    ap.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated subset")
    ap.add_argument("--views", choices=("fibonacci", "scene"), default="fibonacci")
    ap.add_argument("--lm-jax-budget", type=float, default=None, help="seconds (default 900, quick 120)")
    ap.add_argument("--max-steps", type=int, default=None, help="cap for lm/gn/bfgs/lm_jax")
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--no-extra", action="store_true",
                    help="skip the extra Adam run without the smoothness prior")
    ap.add_argument("--illposed", action="store_true",
                    help="run the ill-posedness study instead (views 1/2/4/8, q–κ trade-off)")
    ap.add_argument("--jacobian-paths", action="store_true",
                    help="time one LM iteration per Jacobian path / linear solver instead")
    ap.add_argument("--plot", nargs=2, metavar=("JSON", "PNG"),
                    help="plot held-out PSNR against time from a bench JSON, then exit")
    args = ap.parse_args()
    if args.plot:
        plot(*args.plot)
        return
    if args.jacobian_paths:
        print(json.dumps(jacobian_paths(args), indent=1))
        return
    if args.illposed:
        text = json.dumps(illposed(args), indent=1)
        if args.out:
            Path(args.out).write_text(text + "\n")
        print(text)
        return
    if args.lm_jax_budget is None:
        args.lm_jax_budget = 120.0 if args.quick else 900.0
    size, knots = (64, 32) if args.quick else (128, 64)
    sc = load_scene(ROOT / "scenes" / "ct_head.toml")
    sc.cameras = [c.with_size(size, size) for c in sc.cameras]
    sc.width = sc.height = size
    if knots != sc.transfer.knots:  # keep the ground truth representable by the fit
        sc.transfer = sc.transfer.resampled(knots)
    t0 = time.perf_counter()
    problem = FitProblem.from_scene(sc, knots=knots, heldout=4, views=args.views, n_views=8)
    setup = time.perf_counter() - t0
    out = {}
    for s in [x.strip() for x in args.solvers.split(",") if x.strip()]:
        if s not in SOLVERS:
            ap.error(f"unknown solver {s!r}; valid: {', '.join(SOLVERS)}")
        print(f"[bench] {s} ...", file=sys.stderr, flush=True)
        out[s] = run_solver(problem, s, args)
        print(f"[bench] {s}: {out[s]['iterations']} it, {out[s]['seconds']:.1f} s, held-out "
              f"{out[s]['heldout_psnr']:.2f} dB, TF error κ {out[s]['tf_error_kappa']:.3g} "
              f"q {out[s]['tf_error_q']:.3g}", file=sys.stderr, flush=True)
    extra = {}
    if "adam" in out and not args.no_extra:
        print("[bench] adam without the smoothness prior (sensitivity check) ...", file=sys.stderr, flush=True)
        extra["adam_no_prior"] = run_solver(problem, "adam", args, adam_smooth=0.0)
        e = extra["adam_no_prior"]
        lv = e["heldout_psnr"]
        t = _first_time(out["lm"]["trace"], lv) if "lm" in out else None
        e["lm_seconds_to_its_psnr"] = t
        e["lm_speedup"] = (e["seconds"] / t) if t else None
    result = {
        "config": {"scene": "scenes/ct_head.toml", "views": f"8 {args.views}", "image": [size, size],
                   "knots": knots, "heldout_views": 4, "unknowns": problem.n_params,
                   "fitted_pixels": int(problem.hit.sum()), "unobserved_knots":
                   np.nonzero(~problem.free)[0].tolist(), "setup_seconds": round(setup, 2),
                   "lm_jax_budget_s": args.lm_jax_budget, "quick": args.quick,
                   "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                               "load_average_at_end": None}},
        "solvers": out,
        "summary": summary(out),
        "extra": extra,
    }
    try:
        result["config"]["machine"]["load_average_at_end"] = list(os.getloadavg())
    except OSError:
        pass
    text = json.dumps(result, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
