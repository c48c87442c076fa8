"""Fits sharded over Ray workers (``fit.distributed``) on a real local Ray cluster of two
worker actors: no mocks. The tiny scene of ``conftest.py`` (4 views, R = 8, λ from the
evidence) converges in ~60 LM iterations.

- LM on two workers equals one process: the same iteration count and the same transfer
  function (1e-6 relative; the per-block normal equations come back in the global block
  order and are summed in it, so in fact bit for bit) — through ``dvr fit --workers 2``,
  which starts and stops its own cluster, and through ``fit(..., evaluator=…)``;
- a worker killed (SIGKILL) during the fit is restarted by Ray, the call it was running
  is retried, and the fit ends exactly as the fault-free one;
- the driver's checkpoint resumes with or without workers, to the uninterrupted result;
- BFGS/Adam: the sharded images equal one process's, the summed VJPs agree to float32
  round-off, and short BFGS/Adam runs follow the same losses;
- a volume series on workers (each view in its own volume) equals one process;
- without Ray, ``--workers`` exits 2 and says what to install.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest
import ray

from dvr.cli import main as dvr_main
from dvr.io import load_transfer
from fit import cli as fit_cli
from fit.distributed import ray_session, shard_blocks, sharded_evaluator
from fit.driver import fit
from fit.model import NormalBlocks, SeriesRenderer
from fit.problem import FitProblem

from conftest import R


def _same_tf(a, b, rtol=1e-6):
    for x, y in ((a.absorption, b.absorption), (a.emission, b.emission)):
        scale = max(float(np.max(np.abs(y))), 1e-30)
        assert np.max(np.abs(x - y)) <= rtol * scale, np.max(np.abs(x - y)) / scale


@pytest.fixture(scope="module")
def single(problem):
    """The fault-free single-process LM fit (trace off: the held-out renders do not
    change the iterates)."""
    return fit(problem, "lm", progress=False, trace_heldout=False)


# -- dvr fit --workers 2: its own cluster, started and stopped ---------------------------
def test_cli_workers_equals_one_process(tmp_path, scene_file, cli_args, single):
    was_running = ray.is_initialized()
    rc = fit_cli.run(cli_args(scene_file, tmp_path / "two", no_images=True, heldout=2, workers=2))
    assert rc == 0
    assert ray.is_initialized() == was_running  # a cluster it started is stopped again
    m = json.loads((tmp_path / "two" / "metrics.json").read_text())
    assert m["iterations"] == single.iterations > 10 and m["status"] == single.status
    assert m["problem"] == single.problem.summary() | {"settings": m["problem"]["settings"]}
    _same_tf(load_transfer(tmp_path / "two" / "transfer.toml"), single.tf)
    assert m["cli_options"]["workers"] == 2


# -- no Ray, bad counts (before the module's cluster starts) ---------------------------
def test_workers_without_ray_says_what_to_install(monkeypatch, scene_file, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if not installed
    out = tmp_path / "run"
    rc = dvr_main(["fit", str(scene_file), "--out", str(out), "--workers", "2", "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--workers" in err and "pip install -e .[ray]" in err
    assert not out.exists()  # refused before any work


def test_a_cluster_address_where_nothing_answers_exits_2(scene_file, tmp_path, capsys):
    t = time.perf_counter()
    rc = dvr_main(["fit", str(scene_file), "--out", str(tmp_path / "run"), "--ray-address",
                   "127.0.0.1:1", "--no-progress"])
    assert rc == 2 and time.perf_counter() - t < 30  # not Ray's minutes of retries
    err = capsys.readouterr().err
    assert "--ray-address" in err and "nothing answers" in err and not (tmp_path / "run").exists()


def test_bad_worker_counts_exit_2(scene_file, tmp_path, capsys):
    for n, valid in (("0", ">= 1"), ("9", "at most 4")):
        rc = dvr_main(["fit", str(scene_file), "--out", str(tmp_path / n), "--workers", n,
                       "--knots", str(R), "--no-progress"])
        assert rc == 2
        err = capsys.readouterr().err
        assert "--workers" in err and valid in err, err


# -- one cluster for the rest of the module ----------------------------------------------
@pytest.fixture(scope="module")
def cluster():
    # 4 logical CPUs on this 2-core machine: the module's evaluator (2 workers of 1 CPU)
    # and the series test's own (2 more) at once
    with ray_session(4) as r:
        yield r


@pytest.fixture(scope="module")
def ev(cluster, problem):
    with sharded_evaluator(problem, 2) as e:
        yield e


def test_shards_are_separate_processes_with_the_same_blocks(problem, ev):
    assert ev.shards == shard_blocks(problem, 2) == [(0, 2), (2, 4)]  # a block per view here
    pids = ev.pids()
    assert len(set(pids)) == 2 and os.getpid() not in pids
    assert sum(ev.sizes) == int(problem.hit.sum())
    # the blocks of the two shards, in order, are the blocks of one process
    from fit.model import LocalBlocks

    z = problem.start_z("flat")
    q, k = problem.params.qk(z)
    local = LocalBlocks(problem).normal_blocks(q, k)
    ev.measure = True
    remote = ev.normal_blocks(q, k)
    ev.measure = False
    assert len(remote) == len(local) == 4
    for a, b in zip(local, remote):
        for f in ("Aqq", "Akk", "Aqk", "gq", "gk"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
        assert a.sse == b.sse
    # what came back: the 7R² + 4R float64 numbers of each block, plus pickling overhead
    t = ev.traffic["normal_blocks"]
    payload = 4 * (7 * R * R + 4 * R) * 8
    assert t["calls"] == 1 and payload <= t["received"] < payload * 1.5 + 4096
    assert 0 < t["sent"] < 4096  # the knot values (and no robust loss), twice
    assert isinstance(remote[0], NormalBlocks)


def test_sharded_lm_equals_one_process(problem, ev, single):
    res = fit(problem, "lm", progress=False, trace_heldout=False, evaluator=ev)
    assert res.iterations == single.iterations and res.status == single.status
    _same_tf(res.tf, single.tf)
    assert [h["loss"] for h in res.history] == [h["loss"] for h in single.history]
    assert res.renderer_calls == single.renderer_calls


def test_killed_worker_is_restarted_and_the_fit_ends_the_same(problem, ev, single):
    before = ev.pids()
    killed = {}

    def kill():
        killed["t"] = time.perf_counter()
        os.kill(before[1], signal.SIGKILL)

    timers = []

    def cb(info):
        if info["iteration"] == 3:  # shortly after: during the next iteration's replay
            timers.append(threading.Timer(0.05, kill))
            timers[-1].start()

    res = fit(problem, "lm", progress=False, trace_heldout=False, evaluator=ev, callback=cb)
    for t in timers:
        t.join()
    assert "t" in killed
    after = ev.pids()
    assert after[0] == before[0] and after[1] != before[1]  # Ray started a new worker
    assert res.iterations == single.iterations and res.status == single.status
    _same_tf(res.tf, single.tf)


@pytest.mark.parametrize("first,then", [("workers", "one process"), ("one process", "workers")])
def test_checkpoint_resumes_with_or_without_workers(problem, ev, single, tmp_path, first, then):
    e1 = ev if first == "workers" else None
    e2 = ev if then == "workers" else None
    part = fit(problem, "lm", max_steps=5, run_dir=tmp_path, progress=False, trace_heldout=False,
               evaluator=e1)
    assert part.iterations == 5 and (tmp_path / "checkpoint.npz").is_file()
    rest = fit(problem, "lm", run_dir=tmp_path, resume=True, progress=False, trace_heldout=False,
               evaluator=e2)
    assert rest.resumed_from == 5
    assert rest.iterations == single.iterations and rest.status == single.status
    _same_tf(rest.tf, single.tf)


def test_sharded_gradients_bfgs_and_adam(problem, ev):
    rend = ev.renderer()
    local = SeriesRenderer.hits(problem)
    assert rend.n == local.n
    z = problem.start_z("flat")
    q, k = (np.asarray(a, np.float32) for a in problem.params.qk(z))
    assert np.array_equal(rend.render(q, k), local.render(q, k))  # per ray: the same numbers
    ct = np.random.default_rng(0).standard_normal((local.n, 4)).astype(np.float32)
    rend.render_for_vjp(q, k)
    local.render_for_vjp(q, k)
    dq, dk = rend.vjp(q, k, ct)
    dq0, dk0 = local.vjp(q, k, ct)
    assert np.allclose(dq, dq0, rtol=1e-4, atol=1e-5 * np.abs(dq0).max())
    assert np.allclose(dk, dk0, rtol=1e-4, atol=1e-5 * np.abs(dk0).max())
    for solver in ("bfgs", "adam"):
        a = fit(problem, solver, max_steps=6, seed=1, progress=False, trace_heldout=False)
        b = fit(problem, solver, max_steps=6, seed=1, progress=False, trace_heldout=False,
                evaluator=ev)
        la, lb = (np.array([h["loss"] for h in r.history]) for r in (a, b))
        assert la.size == lb.size == 6
        assert np.allclose(la, lb, rtol=1e-4), (solver, la, lb)
        assert a.renderer_calls["adjoint"] == b.renderer_calls["adjoint"] > 0


def test_shards_cut_views_into_blocks(problem, cluster):
    """Views of more hit rays than ``block_rays`` are cut into blocks, and a shard may end
    inside a view: the blocks still come back in the global order."""
    from fit.distributed import RayBlocks
    from fit.model import LocalBlocks

    local = LocalBlocks(problem, block_rays=150)
    assert len(local.blocks) > 8  # several blocks per view
    shards = shard_blocks(problem, 3, 150)
    starts = np.cumsum([0] + [c.pixels for c in problem.cameras])
    first = np.cumsum([0] + [r.n for r, _, _ in local.blocks])[:-1]  # each block's first ray
    view = np.searchsorted(starts, local.index[first], side="right") - 1
    assert any(view[a] == view[a - 1] for a, _ in shards[1:])  # a shard starts inside a view
    e = RayBlocks(problem, 3, block_rays=150, cpus=0.5)
    try:
        assert e.shards == shards
        q, k = problem.params.qk(problem.start_z("flat"))
        for a, b in zip(local.normal_blocks(q, k), e.normal_blocks(q, k)):
            assert np.array_equal(a.Aqq, b.Aqq) and np.array_equal(a.gk, b.gk) and a.sse == b.sse
        assert np.array_equal(local.images(q, k), e.images(q, k))
    finally:
        e.close()


def test_series_on_workers_equals_one_process(cluster):
    from test_series import series_scene

    p = FitProblem.from_scene(series_scene(), knots=R, heldout=2)
    assert p.is_series
    a = fit(p, "lm", max_steps=8, progress=False, trace_heldout=False)
    with sharded_evaluator(p, 2) as e:
        # views of different volumes on different workers (a block per view here)
        assert e.shards == [(0, 3), (3, 6)] and p.view_volumes == [0, 0, 1, 1, 2, 2]
        b = fit(p, "lm", max_steps=8, progress=False, trace_heldout=False, evaluator=e)
    assert [h["loss"] for h in a.history] == [h["loss"] for h in b.history]
    _same_tf(b.tf, a.tf)
