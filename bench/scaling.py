"""Data-parallel LM on Ray against one process on the same cores, and the cost model of
``docs/scaling.md`` with its predictions for the DiffDVR-size problem.

Problem: ``scenes/ct_head.toml`` (real CT head, its skin-and-bone TF as the ground truth of
synthetic targets), the scene's 8 orbit views at ``--size``² (default 128², the main job),
R = 64 knots (P = 256 unknowns), λ from the evidence, no held-out views (nothing but the
fit runs). Measured, interleaved ``--repeats`` times (the machine is shared):

- ``lm_iteration``: seconds per LM iteration of ``fit.driver.fit`` in one process (Dr.Jit
  on all cores) and with ``--workers`` Ray actors on the same cores (each actor's Dr.Jit
  on cores/workers threads), from the iterations after the first (which compiles), split
  into the block evaluations (logged around the evaluator) and the driver's own step; the
  overhead ``workers/one_process − 1`` (target ≤ 0.15) and against the ideal split of the
  one-process parts;
- ``evaluator``: one evaluation of the normal equations at the flat start — in this process
  ``LocalBlocks.images`` (primal render), ``.jacobians`` (render + Jacobian replay) and
  ``.normal_blocks`` (+ the NumPy contraction), and ``RayBlocks.normal_blocks``;
- ``bytes_per_iteration``: the pickled sizes of what crosses between the driver and the
  workers (``RayBlocks.measure``) over one fit, per iteration; the payload sent once;
- ``rpc_round_trip_s``: a no-op call to every worker;
- ``cost_model``: the rates the model uses (seconds per sample of render + replay, per
  ray·R² of the contraction, of the driver's LM step and of summing one block) and
  ``model_check``: the model's prediction for this run's workers against the measurement;
- ``predictions``: seconds per iteration for DiffDVR's problem (256³, 8 × 512², 64 knots)
  on 1, 8 and 64 GPU workers under the stated ``assumptions`` (no GPU was measured here),
  and in one process on this machine's CPUs at the measured rates.

Usage: ``python bench/scaling.py [--size 128] [--iters 6] [--repeats 3] [--workers 2]
[--out FILE]``. The last line of stdout is the JSON object (also written to ``--out``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from emit import emit_json  # noqa: E402  (bench/emit.py: one JSON line, --out)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from dvr.io import read_scene_doc, scene_from_dict  # noqa: E402
from fit.blas import blas_threads  # noqa: E402
from fit.distributed import RayBlocks, ray_session  # noqa: E402
from fit.driver import fit  # noqa: E402
from fit.model import BLOCK_RAYS, LocalBlocks, NormalBlocks  # noqa: E402
from fit.problem import FitProblem  # noqa: E402

#: what the predictions assume (docs/scaling.md states each)
ASSUMPTIONS = {
    "volume_voxels": 256, "views": 8, "image": 512, "knots": 64,
    "step_voxels": 0.2, "step_note": "DiffDVR's step, as scenes/bonsai.toml (bench/fit.py --size diffdvr)",
    "gpu_samples_per_s": 1.0e9,
    "gpu_samples_per_s_note": ("ASSUMED, not measured (no GPU here): primal render + Jacobian "
                               "replay of one sample on one GPU; the model is linear in 1/rate"),
    "host_cores_per_gpu_worker": 8,
    "host_cores_note": "the contraction Σ(wJ)ᵀ(wJ) runs in NumPy on the worker's host cores "
                       "(perfect scaling over them assumed)",
    "pcie_bytes_per_s": 20e9, "network_bytes_per_s": 1.25e9,
    "network_note": "Jacobian rows copied device→host over PCIe; blocks to the driver over 10 Gb/s",
    "hit_fraction": None, "hit_fraction_note": "of the pixels, as measured on the CT head views",
    "mean_chord_voxels_note": "Cauchy: a convex body's mean chord is 4V/S = 2L/3 for a cube of edge L",
}


def _problem(size: int) -> FitProblem:
    path = ROOT / "scenes" / "ct_head.toml"
    doc = read_scene_doc(path)
    doc["render"] = dict(doc.get("render", {}), width=size, height=size)
    scene = scene_from_dict(doc, path.parent)
    scene.path = path
    return FitProblem.from_scene(scene, knots=64, heldout=0)


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _per_iteration(res) -> float:
    s = [h["seconds"] for h in res.history]
    return (s[-1] - s[0]) / max(len(s) - 1, 1)


class Timed:
    """An evaluator that logs the calls of another (``LocalBlocks`` or ``RayBlocks``):
    ``(start, seconds)`` of every ``normal_blocks``, LM's block evaluation."""

    def __init__(self, inner):
        self.inner, self.log = inner, []

    def normal_blocks(self, q, k, robust=None):
        t = time.perf_counter()
        out = self.inner.normal_blocks(q, k, robust)
        self.log.append((t, time.perf_counter() - t))
        return out

    def images(self, q, k):
        return self.inner.images(q, k)

    def jacobians(self, q, k):
        return self.inner.jacobians(q, k)

    def renderer(self):
        return self.inner.renderer()


def _timed_fit(problem, evaluator, kw) -> dict:
    """One LM fit with its block evaluations logged. Over iterations 2..N (the first
    compiles): seconds per iteration, of which in the evaluator, and the rest — the
    driver's own work (the optimistix step, assembling G, its Cholesky)."""
    t = Timed(evaluator)
    marks = {}

    def cb(info):
        marks[info["iteration"]] = time.perf_counter()

    res = fit(problem, "lm", evaluator=t, callback=cb, **kw)
    n = res.iterations
    it = _per_iteration(res)
    ev = sum(d for s, d in t.log if marks[1] <= s < marks[n]) / (n - 1)
    calls = sum(1 for s, _ in t.log if marks[1] <= s < marks[n]) / (n - 1)
    return {"iteration_s": it, "evaluator_s": ev, "driver_s": it - ev,
            "evaluator_calls_per_iteration": calls}


def _median(rows, key):
    return float(np.median([r[key] for r in rows]))


def predict(rates: dict, W: int, a: dict) -> dict:
    """Seconds per LM iteration of the DiffDVR-size problem on ``W`` GPU workers (the
    formula of docs/scaling.md): ``T = T_drv + m·(T_shard + T_comm)`` with m evaluations
    per iteration, ``T_shard = (S/G + N·R²·k_c/c + N·5R·4 B/B_pcie) / W`` and
    ``T_comm = t_rpc + n_b·(8(7R² + 4R) B/B_net + t_sum)``; n_b blocks, at least one per
    worker (each view's hit rays cut into equal blocks of at most 65 536)."""
    R = a["knots"]
    N = a["views"] * a["image"] ** 2 * a["hit_fraction"]            # hit rays
    chord = 2.0 * a["volume_voxels"] / 3.0                             # mean chord (voxels)
    S = N * chord / a["step_voxels"]                                    # samples
    per_view = N / a["views"]
    bpv = max(int(np.ceil(per_view / BLOCK_RAYS)), int(np.ceil(W / a["views"])))
    n_blocks = a["views"] * bpv                                         # ≥ one block per worker
    block_bytes = 8 * (7 * R * R + 4 * R)
    t_render = S / a["gpu_samples_per_s"] / W
    t_contract = N * R * R * rates["contract_s_per_ray_R2"] / a["host_cores_per_gpu_worker"] / W
    t_copy = 0.0 if a["pcie_bytes_per_s"] is None else N * 5 * R * 4 / a["pcie_bytes_per_s"] / W
    t_comm = rates["rpc_round_trip_s"] + n_blocks * (block_bytes / a["network_bytes_per_s"]
                                                     + rates["sum_block_s"])
    t_solve = rates["driver_lm_step_s"]
    m = rates["evaluator_calls_per_iteration"]
    total = t_solve + m * (t_render + t_contract + t_copy + t_comm)
    return {"seconds_per_iteration": total, "render_replay_s": t_render, "contraction_s": t_contract,
            "jacobian_copy_s": t_copy, "communication_s": t_comm, "driver_lm_step_s": t_solve,
            "evaluations_per_iteration": m, "hit_rays": N, "samples": S, "blocks": n_blocks,
            "block_rays": int(np.ceil(per_view / bpv)),
            "bytes_per_iteration": n_blocks * block_bytes}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128, help="image size (pixels per side)")
    ap.add_argument("--iters", type=int, default=8, help="LM iterations per timed fit")
    ap.add_argument("--repeats", type=int, default=3, help="timed fits per configuration")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    t_all = time.perf_counter()
    problem = _problem(args.size)
    R = problem.knots
    hit = int(problem.hit.sum())
    samples = float(problem.hist_counts.sum())
    q, k = problem.params.qk(problem.start_z("flat"))
    local = LocalBlocks(problem)  # one process: shared by every model of its fits
    cores = os.cpu_count() or 1
    out: dict = {"machine": {"cpus": cores, "platform": platform.platform(),
                             "python": platform.python_version()},
                 "problem": {"scene": "scenes/ct_head.toml", "views": len(problem.cameras),
                             "image": [args.size, args.size], "knots": R,
                             "unknowns": problem.n_params, "pixels": int(problem.rays.count),
                             "hit_rays": hit, "hit_fraction": hit / problem.rays.count,
                             "samples": samples, "samples_per_hit_ray": samples / hit,
                             "blocks": len(local.blocks), "block_rays": BLOCK_RAYS}}
    runs = {"one_process": [], "workers": []}
    ev_runs = {"local_images_s": [], "local_jacobians_s": [], "local_normal_blocks_s": [],
               "ray_normal_blocks_s": []}
    with ray_session(args.workers):
        cpus = max(1.0, cores / args.workers)
        ev = RayBlocks(problem, args.workers, cpus=cpus)
        try:
            with blas_threads(1):  # as in fit(): NumPy single-threaded beside Dr.Jit
                local.normal_blocks(q, k)  # compile the kernels, here and in the workers
                ev.normal_blocks(q, k)
                for _ in range(args.repeats):  # interleaved: the machine's load drifts
                    for key, fn in (("local_images_s", lambda: local.images(q, k)),
                                    ("local_jacobians_s", lambda: local.jacobians(q, k)),
                                    ("local_normal_blocks_s", lambda: local.normal_blocks(q, k)),
                                    ("ray_normal_blocks_s", lambda: ev.normal_blocks(q, k))):
                        ev_runs[key].append(_median_time(fn, 1))
                blocks = local.normal_blocks(q, k)

                def add():
                    t = NormalBlocks.zeros(R)
                    for b in blocks:
                        t = t + b
                    return t

                sum_block = _median_time(add, 5) / len(blocks)
            rpc = _median_time(lambda: ev.pids(), 5)
            kw = dict(max_steps=args.iters, progress=False, trace_heldout=False)
            fit(problem, "lm", **dict(kw, max_steps=2))  # warm JAX in this process
            for _ in range(args.repeats):
                runs["one_process"].append(_timed_fit(problem, local, kw))
                runs["workers"].append(_timed_fit(problem, ev, kw))
            ev.measure = True
            ev.traffic = {}
            r = fit(problem, "lm", evaluator=ev, **kw)
            ev.measure = False
            tr = ev.traffic.get("normal_blocks", {"calls": 0, "sent": 0, "received": 0})
            its = r.iterations
            payload = ev.payload_bytes
        finally:
            ev.close()
    evm = {k: float(np.median(v)) for k, v in ev_runs.items()}
    evm["runs"] = ev_runs
    one, two = _median(runs["one_process"], "iteration_s"), _median(runs["workers"], "iteration_s")
    out["evaluator"] = evm
    W = args.workers
    # the Ray cost: the workers' time against the one-process parts split ideally — the
    # driver's own step, the render + replay (the same cores either way) and the
    # contraction (one BLAS thread in one process, one per worker)
    drv = _median(runs["one_process"], "driver_s")
    ev1 = _median(runs["one_process"], "evaluator_s")
    f_contract = max(evm["local_normal_blocks_s"] - evm["local_jacobians_s"], 0.0) / evm["local_normal_blocks_s"]
    calls = _median(runs["one_process"], "evaluator_calls_per_iteration")
    ideal = drv + ev1 * (1 - f_contract) + ev1 * f_contract / W
    out["lm_iteration"] = {"one_process_s": one, f"workers_{W}_s": two,
                           "overhead": two / one - 1.0, "target_overhead": 0.15,
                           "one_process_driver_s": drv, "one_process_evaluator_s": ev1,
                           "workers_driver_s": _median(runs["workers"], "driver_s"),
                           "workers_evaluator_s": _median(runs["workers"], "evaluator_s"),
                           "evaluator_calls_per_iteration": calls,
                           "ideal_split_s": ideal, "overhead_vs_ideal_split": two / ideal - 1.0,
                           "runs": runs, "iterations_per_fit": args.iters,
                           "note": "medians over the fits (iterations 2..N; the first compiles), "
                                   "one-process and worker fits interleaved; ideal_split: the "
                                   "one-process driver step + render/replay + contraction/W"}
    out["bytes_per_iteration"] = {"sent": tr["sent"] / its, "received": tr["received"] / its,
                                  "total": (tr["sent"] + tr["received"]) / its,
                                  "normal_blocks_calls_per_iteration": tr["calls"] / its,
                                  "per_block_numbers": 7 * R * R + 4 * R,
                                  "payload_once": payload}
    out["rpc_round_trip_s"] = rpc
    # rates of the cost model, from the one-process fit's evaluations per call
    t_call = ev1 / max(calls, 1e-9)
    rates = {"sample_s_llvm": t_call * (1 - f_contract) / samples,
             "sample_s_llvm_threads": cores,
             "contract_s_per_ray_R2": t_call * f_contract / (hit * R * R),
             "contract_share_of_evaluation": f_contract,
             "driver_lm_step_s": drv, "evaluator_calls_per_iteration": calls,
             "sum_block_s": sum_block, "rpc_round_trip_s": rpc}
    out["cost_model"] = rates
    pred_here = (drv + calls * (t_call * (1 - f_contract) + t_call * f_contract / W)
                 + calls * (rpc + len(local.blocks) * sum_block))
    out["model_check"] = {"predicted_workers_s": pred_here, "measured_workers_s": two,
                          "note": "T = T_driver + calls·(T_render_replay + T_contract/W + t_rpc + "
                                  "n_blocks·t_sum), from the one-process measurements"}
    a = dict(ASSUMPTIONS, hit_fraction=hit / problem.rays.count)
    cpu = dict(a, gpu_samples_per_s=1.0 / rates["sample_s_llvm"], host_cores_per_gpu_worker=1,
               pcie_bytes_per_s=None)  # None: no device→host copy (strict JSON has no Infinity)
    out["predictions"] = {"assumptions": a,
                          "workers": {str(w): predict(rates, w, a) for w in (1, 8, 64)},
                          "this_machine_one_process": dict(
                              predict(rates, 1, cpu), note="the same problem in one process on this "
                              "machine's CPUs: the measured LLVM rate, one BLAS thread, no copy")}
    out["seconds"] = time.perf_counter() - t_all
    out["load_avg_start"], out["load_avg_end"] = list(load0), list(os.getloadavg())
    emit_json(out, args.out, "scaling.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
