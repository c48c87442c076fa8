"""Transfer-function fitting solvers compared with every second counted; ONE JSON line.

    .venv/bin/python bench/fit.py [--size quick|default|diffdvr] [--solvers lm,adam,...]
                                  [--out FILE] [--tune-adam | --illposed | --jacobian-paths
                                  | --tau-sweep | --lambda-sweep]

**The comparison** (``--size default``): ``scenes/ct_head.toml`` (real CT head; its
skin-and-bone TF on 64 knots is the hidden truth), 8 training views of 128² on a
Fibonacci sphere (DiffDVR's layout), R = 64 knots, 4 held-out views (an orbit at 45°)
rendered after every iteration for the trace (not timed). ``--size quick``: 64², R = 32.
Solvers (``fit.runners``), each after the same shared set-up (the problem: rays, targets,
histograms), in this order:

- ``lm``, ``gn``, ``bfgs`` — from the flat start, the default prior (λ by the evidence);
- ``adam`` — DiffDVR's protocol: its colour parametrisation (q = scale·sigmoid(z)·κ,
  κ = softplus), L1 + 0.4 × colour smoothness, lr 0.8, 200 iterations, random start;
- ``adam_tuned`` — the best Adam we found: learning rate and loss from ``--tune-adam`` on
  another scene (``--adam-tuning``, default ``docs/generated/bench/adam_tuning.json``), LM's
  parametrisation and flat start, run for ``--adam-budget-factor`` (default 3) × LM's
  seconds;
- ``lm_jax`` — the same LM on the same compressed normal equations, the blocks rendered
  by the pure-JAX reference (``fit.reference_blocks``), capped at ``--lm-jax-budget``.

Per solver: ``seconds`` — everything after the shared set-up (LM's gain calibration, the
evidence's Jacobians, every render, replay and line search, the final posterior),
JAX and Dr.Jit compilation excluded and reported as ``compile_seconds``;
``cpu_seconds``; ``trace`` ``[[seconds, held-out PSNR], ...]`` per iteration (solver time
at the end of the iteration); ``heldout_psnr`` of the best iterate (lowest loss, the TF
that is scored); ``tf_error_kappa`` / ``tf_error_q`` (``FitProblem.tf_error``: relative
L2 error weighted by the visible path length); ``renderer_calls`` and
``renderer_pass_seconds`` (one warm forward pass, Jacobian replay and adjoint on the
problem's rays, to price the counts).

``summary``: ``lm_speedup_vs_X`` = the time X took to first reach its best held-out PSNR
÷ the time LM took to reach the same PSNR (X = adam, adam_tuned, lm_jax; wall and CPU).

**DiffDVR's size** (``--size diffdvr``): ``scenes/bonsai.toml`` (256³, step 0.2 voxel),
8 Fibonacci views of 512², R = 64, LM only, coarse to fine by ray subsampling: random
pixel subsets of 1/16 and 1/4, then every pixel, each stage starting from the previous
stage's TF and allowed at most 20 %, 30 % and the rest of ``--diffdvr-budget``; the
stages' set-up (their problems) is counted in LM's time.

Other modes (each one JSON line): ``--tune-adam`` (learning rate × loss grid on
``scenes/tooth.toml``), ``--illposed`` (views, q–κ trade-off, Jacobian spectrum),
``--jacobian-paths`` (seconds per LM iteration per Jacobian path / linear solver and the
Jacobian replay's share), ``--tau-sweep`` (LM's initial damping), ``--lambda-sweep``
(fixed prior weights against the evidence).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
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
from fit.runners import ADAM_TUNED, SOLVERS  # noqa: E402

SIZES = {
    "quick": dict(scene="ct_head", image=64, knots=32, lm_jax_budget=120.0),
    "default": dict(scene="ct_head", image=128, knots=64, lm_jax_budget=900.0),
    "diffdvr": dict(scene="bonsai", image=512, knots=64, lm_jax_budget=None),
}
DIFFDVR_STAGES = (1 / 16, 1 / 4, 1.0)
#: the share of the time budget each stage may use at most (the last one: what is left)
DIFFDVR_SHARES = (0.2, 0.3, 1.0)
TUNE_LRS = (0.03, 0.1, 0.3, 1.0, 2.0, 4.0)


def log(msg):
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


#: the load average when the script started (``machine()`` reports it with the end's)
LOAD_AT_START = [round(x, 2) for x in os.getloadavg()]


def machine() -> dict:
    return {"cpus": os.cpu_count(), "python": platform.python_version(),
            "load_average": LOAD_AT_START}


def emit(result: dict, out: str | None):
    """Print the JSON object as ONE line (and write it to ``out``)."""
    result.setdefault("machine", {})["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    emit_json(result, out, "fit.py")


def make_problem(scene_name: str, image: int, knots: int, **kw) -> FitProblem:
    sc = load_scene(ROOT / "scenes" / f"{scene_name}.toml")
    sc.cameras = [c.with_size(image, image) for c in sc.cameras]
    sc.width = sc.height = image
    if knots != sc.transfer.knots:  # the truth on the fitted knots: representable
        sc.transfer = sc.transfer.resampled(knots)
    return FitProblem.from_scene(sc, knots=knots, heldout=4, views="fibonacci", n_views=8, **kw)


def first_time(trace, level, col=0):
    """Time (column ``col``) of the first trace row whose PSNR ≥ level, or None."""
    for row in trace:
        if row[-1] is not None and row[-1] >= level - 1e-9:
            return row[col]
    return None


def entry(problem, res, wall) -> dict:
    e = problem.tf_error(res.tf)
    trace = [[round(h["seconds"], 4), h["heldout_psnr"]] for h in res.history]
    ps = [p for _, p in trace if p is not None]
    n = max(res.iterations - (res.resumed_from or 0), 1)
    return {
        "seconds": round(res.solve_seconds, 3), "cpu_seconds": round(res.solve_cpu_seconds, 3),
        "compile_seconds": round(res.compile_seconds, 3), "wall_seconds": round(wall, 3),
        "setup_seconds": round(res.options["setup_seconds"], 3),
        "seconds_per_iteration": round(res.solve_seconds / n, 4),
        "iterations": res.iterations, "status": res.status,
        "heldout_psnr": res.heldout_psnr, "best_iteration": res.best_iteration,
        "best_heldout_psnr": max(ps) if ps else None,
        "last_heldout_psnr": trace[-1][1] if trace else None,
        "tf_error_kappa": e["kappa"], "tf_error_q": e["q"], "final_loss": res.best_loss,
        "renderer_calls": res.renderer_calls,
        "options": {k: res.options.get(k) for k in ("adam_lr", "adam_loss", "adam_smooth",
                                                    "lm_tau", "time_budget", "max_steps")},
        "lam": res.evidence.get("lam") if res.evidence else None,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "trace": trace,
        "cpu_trace": [[round(h["cpu_seconds"], 4), h["heldout_psnr"]] for h in res.history],
    }


def run_solver(problem, solver, progress, **kw) -> dict:
    log(f"{solver} {kw or ''}...")
    t0 = time.perf_counter()
    res = fit(problem, solver, seed=0, progress=progress, checkpoint=False, **kw)
    out = entry(problem, res, time.perf_counter() - t0)
    log(f"{solver}: {out['iterations']} it, {out['seconds']:.1f} s (+{out['compile_seconds']:.1f} s "
        f"compile), held-out {out['heldout_psnr']:.2f} dB, TF error κ {out['tf_error_kappa']:.3g} "
        f"q {out['tf_error_q']:.3g}")
    return out


def pass_seconds(problem, reps: int = 3) -> dict:
    """Warm seconds of one forward pass, one Jacobian (forward + replay, contracted to the
    normal-equation sums) and one forward + adjoint over the problem's hit rays."""
    from dvr.jax import DrjitRenderer
    from fit.model import LocalBlocks

    tf = problem.true_tf
    q, k = tf.emission.astype(np.float32), tf.absorption.astype(np.float32)
    lb = LocalBlocks(problem)
    r = DrjitRenderer(problem.volume, problem.cameras, problem.knots, problem.settings,
                      keep=problem.hit, rays=problem.rays)
    ct = np.ones((r.n, 4), np.float32)

    def adj():
        r.render_for_vjp(q, k)
        r.vjp(q, k, ct)

    out = {}
    for name, fn in (("forward", lambda: lb.images(q, k)),
                     ("jacobian", lambda: lb.normal_blocks(q, k)),
                     ("forward_and_adjoint", adj)):
        fn()
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        out[name] = round(min(ts), 4)
    f = out["forward"]
    out["in_forward_passes"] = {k_: round(v / f, 2) for k_, v in out.items() if k_ != "forward"}
    out["note"] = ("warm, best of 3, on the training rays that hit the box; 'jacobian' is what "
                   "LM pays per iterate: a primal render, the replay and the contraction to "
                   "the normal-equation sums (fit.model.NormalBlocks)")
    return out


def speedup(lm, other, col=0):
    """``(other's time to its best PSNR, LM's time to that PSNR, ratio)``."""
    level = other["best_heldout_psnr"]
    if level is None:
        return None, None, None
    t_o = first_time(other["trace" if col == 0 else "cpu_trace"], level)
    t_l = first_time(lm["trace" if col == 0 else "cpu_trace"], level)
    return t_o, t_l, (t_o / t_l if (t_o and t_l) else None)


def summary(out) -> dict:
    s = {}
    if "lm" not in out:
        return s
    lm = out["lm"]
    for name in ("adam", "adam_tuned", "lm_jax", "bfgs", "gn"):
        if name not in out:
            continue
        t_o, t_l, r = speedup(lm, out[name])
        _, _, rc = speedup(lm, out[name], col=1)
        s[f"{name}_best_heldout_psnr"] = out[name]["best_heldout_psnr"]
        s[f"{name}_seconds_to_its_best"] = t_o
        s[f"lm_seconds_to_{name}_best"] = t_l
        s[f"lm_speedup_vs_{name}"] = r
        s[f"lm_speedup_vs_{name}_cpu"] = rc
    if "lm_jax" in out:
        j = out["lm_jax"]
        s["lm_jax_seconds_per_iteration"] = j["seconds_per_iteration"]
        s["lm_seconds_per_iteration"] = lm["seconds_per_iteration"]
        s["lm_jax_iteration_ratio"] = j["seconds_per_iteration"] / lm["seconds_per_iteration"]
    s["lm_meets_targets"] = bool((lm["heldout_psnr"] or 0) >= 50 and lm["tf_error_kappa"] <= 0.01
                                 and lm["tf_error_q"] <= 0.01)
    s["lm_10x_sooner_than_adam_tuned"] = bool((s.get("lm_speedup_vs_adam_tuned") or 0) >= 10)
    return s


def read_tuning(path) -> dict:
    p = Path(path)
    if not p.is_file():
        log(f"{p} not found: the tuned Adam uses fit.runners.ADAM_TUNED {ADAM_TUNED}")
        return dict(ADAM_TUNED, source="fit.runners.ADAM_TUNED")
    best = json.loads(p.read_text())["best"]
    return {"lr": best["lr"], "loss": best["loss"], "source": str(p.relative_to(ROOT) if p.is_absolute() and ROOT in p.parents else p)}


def compare(args):
    cfg = SIZES[args.size]
    t0 = time.perf_counter()
    problem = make_problem(cfg["scene"], cfg["image"], cfg["knots"])
    setup = time.perf_counter() - t0
    tuning = read_tuning(args.adam_tuning)
    budget = args.lm_jax_budget or cfg["lm_jax_budget"]
    solvers = [x.strip() for x in args.solvers.split(",") if x.strip()]
    for s in solvers:
        if s not in SOLVERS:
            raise SystemExit(f"bench/fit.py: unknown solver {s!r}; valid: {', '.join(SOLVERS)}")
    out = {}
    costs = pass_seconds(problem)
    for s in solvers:
        kw = {}
        if s == "lm_jax":
            kw["time_budget"] = budget
        if s == "adam_tuned":
            base = out["lm"]["seconds"] if "lm" in out else 60.0
            kw.update(time_budget=args.adam_budget_factor * base, adam_lr=tuning["lr"],
                      adam_loss=tuning["loss"], max_steps=1_000_000)
        if args.max_steps and s in ("lm", "gn", "bfgs", "lm_jax"):
            kw["max_steps"] = args.max_steps
        out[s] = run_solver(problem, s, not args.no_progress, **kw)
    return {
        "mode": "compare",
        "config": {"size": args.size, "scene": f"scenes/{cfg['scene']}.toml", "views": "8 fibonacci",
                   "image": [cfg["image"], cfg["image"]], "knots": cfg["knots"], "heldout_views": 4,
                   "unknowns": problem.n_params, "fitted_rays": int(problem.hit.sum()),
                   "setup_seconds": round(setup, 2), "lm_jax_budget_s": budget,
                   "adam_tuned": dict(tuning, budget_factor_of_lm_seconds=args.adam_budget_factor),
                   "unobserved_knots": np.nonzero(~problem.observed)[0].tolist()},
        "machine": machine(),
        "renderer_pass_seconds": costs,
        "solvers": out,
        "summary": summary(out),
    }


def diffdvr(args):
    """LM at DiffDVR's size, coarse to fine by ray subsampling (module docstring)."""
    cfg = SIZES["diffdvr"]
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    full = make_problem(cfg["scene"], cfg["image"], cfg["knots"])
    shared = time.perf_counter() - t0
    log(f"problem: {int(full.hit.sum())} hit rays of {full.rays.count}, set-up {shared:.1f} s")
    V, H, W = full.targets.shape[:3]
    rng = np.random.default_rng(0)
    u = rng.random((V, H, W))
    stages, trace, cpu_trace = [], [], []
    total_s = total_cpu = compile_s = 0.0
    tf, calls = None, {}
    budget = args.diffdvr_budget
    for frac, share in zip(DIFFDVR_STAGES, DIFFDVR_SHARES):
        t0, c0 = time.perf_counter(), time.process_time()
        if frac < 1:
            p = FitProblem(full.volume, full.cameras, full.targets, knots=full.knots,
                           settings=full.settings, heldout=full.heldout,
                           heldout_targets=full.heldout_targets, true_tf=full.true_tf,
                           init_tf=tf, weights=(u < frac).astype(np.float32))
        else:
            p = FitProblem(full.volume, full.cameras, full.targets, knots=full.knots,
                           settings=full.settings, heldout=full.heldout,
                           heldout_targets=full.heldout_targets, true_tf=full.true_tf, init_tf=tf)
        stage_setup = (time.perf_counter() - t0) if frac < 1 or tf is not None else 0.0
        stage_cpu = (time.process_time() - c0) if stage_setup else 0.0
        left = min(budget - total_s, share * budget) - stage_setup
        log(f"stage {frac:.4g}: {int(p.hit.sum())} rays, {left:.0f} s left")
        t1 = time.perf_counter()
        res = fit(p, "lm", init="flat" if tf is None else "scene", progress=not args.no_progress,
                  checkpoint=False, heldout_every=args.heldout_every, time_budget=max(left, 1.0),
                  max_steps=args.max_steps or 150)
        wall = time.perf_counter() - t1
        base, cbase = total_s + stage_setup, total_cpu + stage_cpu
        trace += [[round(base + h["seconds"], 3), h["heldout_psnr"]] for h in res.history]
        cpu_trace += [[round(cbase + h["cpu_seconds"], 3), h["heldout_psnr"]] for h in res.history]
        trace.append([round(base + res.solve_seconds, 3), res.heldout_psnr])
        cpu_trace.append([round(cbase + res.solve_cpu_seconds, 3), res.heldout_psnr])
        total_s = base + res.solve_seconds
        total_cpu = cbase + res.solve_cpu_seconds
        compile_s += res.compile_seconds
        for k_, v in res.renderer_calls.items():
            calls[k_] = calls.get(k_, 0) + v
        tf = res.tf
        e = p.tf_error(tf)
        stages.append({"fraction": frac, "rays": int(p.hit.sum()), "setup_seconds": round(stage_setup, 2),
                       "seconds": round(res.solve_seconds, 2), "wall_seconds": round(wall, 2),
                       "iterations": res.iterations, "status": res.status,
                       "seconds_per_iteration": round(res.solve_seconds / max(res.iterations, 1), 3),
                       "heldout_psnr": res.heldout_psnr, "tf_error_kappa": e["kappa"],
                       "tf_error_q": e["q"], "lam": res.evidence.get("lam"),
                       "peak_rss_mb": round(peak_rss_mb(), 1)})
        log(f"stage {frac:.4g}: {stages[-1]}")
        if total_s >= budget:
            break
    e = full.tf_error(tf)
    lm = {"seconds": round(total_s, 2), "cpu_seconds": round(total_cpu, 2),
          "compile_seconds": round(compile_s, 2), "heldout_psnr": stages[-1]["heldout_psnr"],
          "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
          "iterations": sum(s_["iterations"] for s_ in stages), "renderer_calls": calls,
          "seconds_per_iteration_full_resolution": stages[-1]["seconds_per_iteration"],
          "peak_rss_mb": round(peak_rss_mb(), 1), "trace": trace, "cpu_trace": cpu_trace}
    return {
        "mode": "diffdvr",
        "config": {"size": "diffdvr", "scene": "scenes/bonsai.toml", "volume": list(full.volume.data.shape),
                   "step_voxels": full.settings.step, "views": "8 fibonacci", "image": [H, W],
                   "knots": full.knots, "heldout_views": 4, "fitted_rays": int(full.hit.sum()),
                   "stages": list(DIFFDVR_STAGES), "stage_budget_shares": list(DIFFDVR_SHARES),
                   "shared_setup_seconds": round(shared, 2),
                   "budget_seconds": budget, "heldout_every": args.heldout_every},
        "machine": machine(),
        "renderer_pass_seconds": pass_seconds(full, reps=1) if args.pass_costs else None,
        "stages": stages,
        "solvers": {"lm": lm},
        "summary": {"heldout_psnr": lm["heldout_psnr"], "reached_50_db": bool((lm["heldout_psnr"] or 0) >= 50),
                    "lm_seconds": lm["seconds"], "wall_seconds": round(time.perf_counter() - t_all, 1)},
    }


def tune_adam(args):
    """The tuned Adam's learning rate and loss, chosen on another scene (the tooth, the
    default size's layout), each configuration run for ``--tune-budget`` seconds."""
    cfg = SIZES["quick" if args.size == "quick" else "default"]
    problem = make_problem("tooth", cfg["image"], cfg["knots"])
    rows = []
    for loss in ("l1", "l2"):
        for lr in TUNE_LRS:
            r = run_solver(problem, "adam_tuned", not args.no_progress, adam_lr=lr, adam_loss=loss,
                           time_budget=args.tune_budget, max_steps=1_000_000)
            rows.append({"lr": lr, "loss": loss, "heldout_psnr": r["heldout_psnr"],
                         "best_heldout_psnr": r["best_heldout_psnr"], "iterations": r["iterations"],
                         "seconds": r["seconds"], "tf_error_kappa": r["tf_error_kappa"],
                         "tf_error_q": r["tf_error_q"]})
    best = max(rows, key=lambda x: x["best_heldout_psnr"] or -1)
    return {"mode": "tune_adam",
            "config": {"scene": "scenes/tooth.toml", "image": [cfg["image"]] * 2, "knots": cfg["knots"],
                       "views": "8 fibonacci", "budget_seconds": args.tune_budget,
                       "start": "flat", "parametrisation": "the problem's (softplus), as LM"},
            "machine": machine(), "grid": rows, "best": best}


def illposed(args):
    """Ill-posedness on the CT head (128², R = 64, the scene's orbit, LM from the flat
    start, λ = 0 so that only the images speak): views 1/2/4/8; the q–κ trade-off on the
    bone range; the compressed Jacobian's singular values at the solution."""
    from dvr.model import TransferFunction
    from fit.metrics import psnr
    from fit.model import DrjitModel

    sc = load_scene(ROOT / "scenes" / "ct_head.toml")
    res = {"views": {}, "tradeoff": {}, "spectrum": {}}
    base = FitProblem.from_scene(sc, knots=64, heldout=4, smoothness=0.0)
    for V in (1, 2, 4, 8):
        p = FitProblem(sc.volume, base.cameras[:V], base.targets[:V], knots=64,
                       settings=sc.settings, heldout=base.heldout, smoothness=0.0,
                       heldout_targets=base.heldout_targets, true_tf=sc.transfer)
        r = fit(p, "lm", progress=not args.no_progress, max_steps=args.max_steps or 150,
                checkpoint=False)
        e = p.tf_error(r.tf)
        train = p.render_views(r.tf, p.cameras)
        m = DrjitModel(p, r.z_best)
        _, Jc = m.compressed(p.params.y_of(r.z_best).astype(np.float32))
        sv = np.linalg.svd(np.asarray(Jc, np.float64), compute_uv=False)
        res["views"][str(V)] = {
            "iterations": r.iterations, "status": r.status, "seconds": round(r.solve_seconds, 2),
            "train_psnr": psnr(train, p.targets), "heldout_psnr": r.heldout_psnr,
            "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
            "unobserved_knots": np.nonzero(~p.observed)[0].tolist(),
            "jacobian_condition": float(sv[0] / max(sv[-1], 1e-300))}
        log(f"illposed {V} views: {res['views'][str(V)]}")
        if V == 8:
            _, s_, Vt = np.linalg.svd(np.asarray(Jc, np.float64))
            w = Vt[-1].reshape(-1, 4)
            F = p.params.free_index
            top = np.argsort(-np.abs(w).max(1))[:4]
            res["spectrum"] = {
                "singular_values_rel": (s_ / s_[0])[[0, len(s_) // 4, len(s_) // 2, -4, -3, -2, -1]].tolist(),
                "weakest_direction_knots": [int(F[i]) for i in top],
                "note": "compressed Jacobian at the 8-view solution, free knots only"}
    tf = sc.transfer
    bone = tf.positions >= 0.45
    for label, fq, fk in (("q and kappa x2", 2.0, 2.0), ("q and kappa x0.5", 0.5, 0.5),
                          ("kappa x2 only", 1.0, 2.0), ("q x2 only", 2.0, 1.0)):
        q, k = tf.emission.copy(), tf.absorption.copy()
        q[bone] *= fq
        k[bone] *= fk
        img = base.render_views(TransferFunction(q, k), base.cameras)
        ref = base.targets
        res["tradeoff"][label] = {
            "train_psnr_vs_true": psnr(img, ref),
            "alpha_psnr_vs_true": psnr(np.repeat(img[..., 3:], 3, -1), np.repeat(ref[..., 3:], 3, -1), peak=1.0)}
    return {"mode": "illposed", "config": {"scene": "scenes/ct_head.toml", "image": [128, 128],
                                           "knots": 64, "smoothness": 0.0},
            "machine": machine(), **res}


def jacobian_paths(args):
    """Seconds per LM iteration (6 iterations, the first excluded: page faults of the first
    large allocations) per Jacobian path and linear solver, on the default problem; and
    the share of an LM iteration spent in the Jacobian (forward + replay + contraction)."""
    import lineax as lx

    cfg = SIZES[args.size if args.size != "diffdvr" else "default"]
    p = make_problem(cfg["scene"], cfg["image"], cfg["knots"], smoothness=0.0)
    out = {}
    for jac, name, ls in (("compressed", "Normal(Cholesky)", None), ("compressed", "QR", lx.QR()),
                          ("full", "Normal(Cholesky)", None), ("bridge", "Normal(Cholesky)", None)):
        r = fit(p, "lm", max_steps=6, jacobian=jac, linear_solver=ls, progress=False,
                trace_heldout=False, checkpoint=False)
        t = [h["seconds"] for h in r.history]
        per = (t[-1] - t[0]) / (len(t) - 1)
        out[f"{jac} + {name}"] = {"seconds_per_iteration": round(per, 3),
                                  "renderer_calls": r.renderer_calls}
        log(f"paths {jac} + {name}: {per:.2f} s/it")
    costs = pass_seconds(p)
    per = out["compressed + Normal(Cholesky)"]["seconds_per_iteration"]
    return {"mode": "jacobian_paths", "config": {"size": args.size, "image": [cfg["image"]] * 2,
                                                 "knots": cfg["knots"], "smoothness": 0.0},
            "machine": machine(), "paths": out, "renderer_pass_seconds": costs,
            "jacobian_share_of_lm_iteration": costs["jacobian"] / per if per else None}


def tau_sweep(args):
    """Held-out PSNR after 10 LM iterations for LM's initial damping τ (``fit.model.lm_gain``)."""
    cfg = SIZES[args.size if args.size != "diffdvr" else "default"]
    p = make_problem(cfg["scene"], cfg["image"], cfg["knots"], smoothness=0.0)
    rows = []
    for tau in (1e-2, 1e-4, 1e-6, 1e-8, 1e-10):
        r = fit(p, "lm", max_steps=10, lm_tau=tau, progress=False, checkpoint=False, patience=100)
        rows.append({"tau": tau, "heldout_psnr_after_10": r.history[-1]["heldout_psnr"],
                     "accepted_steps": r.accepted_steps, "seconds": round(r.solve_seconds, 2)})
        log(f"tau {tau:g}: {rows[-1]}")
    return {"mode": "tau_sweep", "config": {"size": args.size, "image": [cfg["image"]] * 2,
                                            "knots": cfg["knots"], "smoothness": 0.0},
            "machine": machine(), "rows": rows}


def lambda_sweep(args):
    """LM with fixed prior weights λ against λ from the evidence (``"auto"``), on the
    default problem: TF error and held-out PSNR."""
    cfg = SIZES[args.size if args.size != "diffdvr" else "default"]
    rows = []
    for lam in (0.0, 1e-12, 1e-10, 1e-8, 1e-6, "auto"):
        p = make_problem(cfg["scene"], cfg["image"], cfg["knots"], smoothness=lam)
        r = fit(p, "lm", progress=False, checkpoint=False)
        e = p.tf_error(r.tf)
        rows.append({"smoothness": lam, "lam_used": r.evidence.get("lam"), "iterations": r.iterations,
                     "heldout_psnr": r.heldout_psnr, "tf_error_kappa": e["kappa"], "tf_error_q": e["q"],
                     "seconds": round(r.solve_seconds, 2)})
        log(f"lambda {lam}: {rows[-1]}")
    return {"mode": "lambda_sweep", "config": {"size": args.size, "image": [cfg["image"]] * 2,
                                               "knots": cfg["knots"]},
            "machine": machine(), "rows": rows}


def plot(json_path, png_path):
    """Held-out PSNR against solver time for every solver of a bench JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = json.loads(Path(json_path).read_text())
    fig, ax = plt.subplots(figsize=(7.5, 4))
    for name, r in d["solvers"].items():
        tr = [(t, p_) for t, p_ in r["trace"] if p_ is not None]
        if tr:
            t, p_ = zip(*tr)
            ax.plot(np.maximum(t, 1e-2), p_, lw=1.3, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("solver time (s, log; every second after the shared set-up, compilation excluded)")
    ax.set_ylim(bottom=0)
    ax.set_ylabel("held-out PSNR (dB)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    c = d["config"]
    ax.set_title(f"{c['scene']}, {c['views']} views of {c['image'][0]}², R = {c['knots']}: "
                 f"bench/fit.py --size {c['size']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=tuple(SIZES), default="default")
    ap.add_argument("--quick", action="store_const", const="quick", dest="size",
                    help="same as --size quick")
    ap.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated subset, run in this order")
    ap.add_argument("--lm-jax-budget", type=float, default=None, help="seconds (default: 900; quick 120)")
    ap.add_argument("--adam-tuning", default=str(ROOT / "docs" / "generated" / "bench" / "adam_tuning.json"),
                    help="the --tune-adam JSON whose best lr/loss the tuned Adam uses")
    ap.add_argument("--adam-budget-factor", type=float, default=3.0,
                    help="the tuned Adam runs for this many times LM's seconds (default 3)")
    ap.add_argument("--tune-budget", type=float, default=60.0, help="seconds per --tune-adam configuration")
    ap.add_argument("--diffdvr-budget", type=float, default=840.0,
                    help="LM's seconds at --size diffdvr, stages included (default 840)")
    ap.add_argument("--heldout-every", type=int, default=5, help="--size diffdvr: held-out renders every n iterations")
    ap.add_argument("--pass-costs", action="store_true", help="--size diffdvr: also time one pass of each kind")
    ap.add_argument("--max-steps", type=int, default=None, help="cap for lm/gn/bfgs/lm_jax")
    ap.add_argument("--out", help="also write the JSON line here")
    ap.add_argument("--no-progress", action="store_true")
    for m in ("tune-adam", "illposed", "jacobian-paths", "tau-sweep", "lambda-sweep"):
        ap.add_argument(f"--{m}", action="store_true", help=f"run the {m} study instead (module docstring)")
    ap.add_argument("--plot", nargs=2, metavar=("JSON", "PNG"), help="plot a comparison JSON, then exit")
    args = ap.parse_args()
    if args.plot:
        plot(*args.plot)
        return
    mode = next((fn for flag, fn in (("tune_adam", tune_adam), ("illposed", illposed),
                                     ("jacobian_paths", jacobian_paths), ("tau_sweep", tau_sweep),
                                     ("lambda_sweep", lambda_sweep)) if getattr(args, flag)), None)
    if mode is None:
        mode = diffdvr if args.size == "diffdvr" else compare
    emit(mode(args), args.out)


if __name__ == "__main__":
    main()
