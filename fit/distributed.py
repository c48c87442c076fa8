"""Data-parallel fitting on Ray: the training rays sharded, by ray block, over worker actors.

The loss, the Gauss–Newton matrix JᵀJ and the gradient Jᵀr are sums over rays, so a fit's
work splits by view. Each worker is a Ray actor — a process with its own Dr.Jit state —
that holds the problem (volume or volume series, cameras, targets, weights, settings:
[`problem_payload`][fit.distributed.problem_payload], sent once) and renders a contiguous range of the ray blocks —
each view's hit rays, cut into blocks of at most ``BLOCK_RAYS`` ([`shard_blocks`][fit.distributed.shard_blocks],
balanced by ray count: with views of up to 65 536 hit rays, runs of whole views); the driver
([`fit.driver`][fit.driver], with the optimistix solver) sums what comes back:

- **LM/GN** ([`RayBlocks`][fit.distributed.RayBlocks], the block evaluator of [`fit.model.DrjitModel`][fit.model.DrjitModel]):
  each actor returns the [`fit.model.NormalBlocks`][fit.model.NormalBlocks] of its ray blocks (each 7R² + 4R
  float64 numbers, R knots: 231 kB at R = 64); the shards' lists, concatenated in shard
  order, are the blocks of one process in its order ([`fit.model.ray_blocks`][fit.model.ray_blocks]: view
  by view), and the model sums them in that order. The sums, the steps and the iteration
  count are therefore those of a single-process fit, to the bit.
- **BFGS/Adam** ([`RayRenderer`][fit.distributed.RayRenderer], ``DrjitRenderer``'s interface for
  ``dvr.jax.jax_render_vjp``): each actor renders its rays (``n_i × 4`` float32 back); for
  the adjoint it gets its slice of the cotangent and returns its ``(∂q, ∂κ)`` (4R
  float32), which the driver sums. Dr.Jit's adjoint accumulates with float atomics, so
  these equal one process only up to float32 round-off.

**Faults.** The actors are created with ``max_restarts`` and ``max_task_retries``
(`MAX_RESTARTS`): when a worker process dies (killed, out of memory, a lost node),
Ray starts a new one — which fetches the payload again from a [`PayloadStore`][fit.distributed.PayloadStore] actor
and rebuilds its blocks — and runs the call it was executing again. Every call is a pure function of the knot
values, so a retried iteration gives the same numbers and the fit the same result. The
driver writes the checkpoint after every iteration (``fit.checkpoint``); ``--resume``
reads it with or without workers.

**Resources.** [`ray_session`][fit.distributed.ray_session] starts a local cluster (``include_dashboard=False``,
an object store of `OBJECT_STORE_MB` MB, the machine's CPUs) unless Ray is already
running in this process or an address is given. Each actor asks for ``num_cpus`` (the
local machine's CPUs divided among the workers; 1 on a joined cluster) and sets its Dr.Jit
thread pool to as many threads; with the CUDA backend (``DVR_BACKEND=cuda``) each asks
for one GPU.

**Traffic.** With ``RayBlocks.measure = True`` every call adds the pickled sizes of its
arguments and results to `RayBlocks.traffic` (bytes per method), what
``bench/scaling.py`` reports.

Ray is an optional dependency (``pip install -e .[ray]``); without it
[`import_ray`][fit.distributed.import_ray] says what to install.
"""

from __future__ import annotations

import copyreg
import hashlib
import io
import logging
import os
import pickle
import warnings
from contextlib import contextmanager

import numpy as np

from dvr.errors import bad
from dvr.jax import CallCounts
from dvr.model import Rays, Volume

from .model import BLOCK_RAYS, LocalBlocks, ray_blocks

__all__ = ["RayBlocks", "RayRenderer", "ShardWorker", "PayloadStore", "shard_blocks",
           "problem_payload", "ray_session", "sharded_evaluator", "import_ray", "probe_address",
           "RAY_INSTALL", "MAX_RESTARTS", "OBJECT_STORE_MB", "START_TIMEOUT"]

#: how to install the optional Ray dependency
RAY_INSTALL = "pip install -e .[ray]"
#: restarts of a dead worker actor, and retries of the call it was running
MAX_RESTARTS = 4
#: object store of a local cluster started here (MB)
OBJECT_STORE_MB = 500
#: seconds the workers may take to start (imports, Dr.Jit set-up) before the fit gives up
START_TIMEOUT = 300.0


def import_ray(func: str = "fit", param: str = "workers", value=None):
    """The ``ray`` module, or a ``ValueError`` naming ``func``/``param`` that says how to
    install it."""
    try:
        import ray
    except ImportError:
        raise bad(func, param, value, f"no workers (Ray is not installed here; for workers "
                                      f"install the ray extra: {RAY_INSTALL})") from None
    return ray


# -- what the workers get ----------------------------------------------------------------
def _rebuild(cls, state):
    obj = object.__new__(cls)
    obj.__dict__.update(state)
    obj.__dict__["cache"] = {}
    return obj


def _without_cache(obj):
    return _rebuild, (type(obj), {k: v for k, v in obj.__dict__.items() if k != "cache"})


def problem_payload(problem) -> bytes:
    """The problem pickled for the workers, without the device copies (Dr.Jit arrays)
    that volumes and rays keep in their ``cache``: each process makes its own."""
    buf = io.BytesIO()
    p = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    p.dispatch_table = copyreg.dispatch_table.copy()
    p.dispatch_table[Volume] = _without_cache
    p.dispatch_table[Rays] = _without_cache
    p.dump(problem)
    return buf.getvalue()


def shard_blocks(problem, workers: int, block_rays: int = BLOCK_RAYS) -> list[tuple[int, int]]:
    """``workers`` contiguous ranges ``(start, stop)`` of the problem's ray blocks
    ([`fit.model.ray_blocks`][fit.model.ray_blocks]: every training view's hit rays, cut into runs of at
    most ``block_rays``), balanced by their ray counts; every range has at least one
    block. With views of fewer than ``block_rays`` hit rays a block is a view, and the
    shards are runs of views."""
    sizes = np.array([b.size for b in ray_blocks(problem, block_rays)])
    n = sizes.size
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or not 1 <= workers <= n:
        raise bad("fit", "workers", workers,
                  f"an integer from 1 to {n} (the ray blocks of the training views: a view's hit "
                  f"rays, cut into blocks of at most {block_rays}; each worker needs one)")
    cum = np.cumsum(sizes)
    cuts = [0]
    for j in range(1, int(workers)):
        i = int(np.searchsorted(cum, j * cum[-1] / workers)) + 1  # the first block after the share
        cuts.append(min(max(i, cuts[-1] + 1), n - (workers - j)))
    cuts.append(n)
    return list(zip(cuts[:-1], cuts[1:]))


# -- the worker ------------------------------------------------------------------------
class ShardWorker:
    """A Ray actor (this class wrapped by ``ray.remote``): the problem's ray blocks
    ``blocks = (start, stop)`` ([`fit.model.LocalBlocks`][fit.model.LocalBlocks]) in this process's Dr.Jit.
    ``payload``:
    [`problem_payload`][fit.distributed.problem_payload] (or the name of a [`PayloadStore`][fit.distributed.PayloadStore] actor holding it);
    ``backend``: ``"llvm"`` or ``"cuda"``; ``threads``: Dr.Jit's
    thread pool (None: its default)."""

    def __init__(self, payload, blocks, block_rays: int, backend: str, threads=None):
        import dvr._llvm  # noqa: F401  (first: it points Dr.Jit at a usable libLLVM)

        import drjit as dr

        from dvr.march import set_backend

        set_backend(backend)
        if threads:
            dr.set_thread_count(int(threads))
        if isinstance(payload, str):  # a PayloadStore's name: fetched here, also after a restart
            import ray

            payload = ray.get(ray.get_actor(payload).get.remote())
        self.blocks = LocalBlocks(pickle.loads(payload), block_rays=block_rays, blocks=blocks)
        self._rend = None

    def _renderer(self):
        if self._rend is None:  # one for the actor's life: it keeps the graph for the vjp
            self._rend = self.blocks.renderer()
        return self._rend

    def ready(self) -> dict:
        """``{"pid", "rays", "blocks"}``: this worker's process id, hit rays and blocks."""
        return {"pid": os.getpid(), "rays": self.blocks.rays, "blocks": len(self.blocks.blocks)}

    def pid(self) -> int:
        return os.getpid()

    def normal_blocks(self, q, k, robust=None):
        return self.blocks.normal_blocks(q, k, robust)

    def images(self, q, k):
        return self.blocks.images(q, k)

    def jacobians(self, q, k):
        return self.blocks.jacobians(q, k)

    def render(self, q, k):
        return self._renderer().render(q, k)

    def render_for_vjp(self, q, k):
        return self._renderer().render_for_vjp(q, k)

    def vjp(self, q, k, ct):
        return self._renderer().vjp(q, k, ct)

    def jvp_batch(self, q, k, tq, tk):
        return self._renderer().jvp_batch(q, k, tq, tk)


class PayloadStore:
    """A Ray actor (this class wrapped by ``ray.remote``, no CPU) that keeps the problem's
    payload for the workers, which get its name and fetch the payload from it — again after
    a restart. (Passing the payload itself, or this actor's handle, to actors that Ray may
    restart puts it in the object store, and Ray logs a warning for each of them.)"""

    def __init__(self, payload: bytes):
        self.payload = payload

    def get(self) -> bytes:
        return self.payload


def _size(x) -> int:
    return len(pickle.dumps(x, protocol=pickle.HIGHEST_PROTOCOL))


class RayBlocks:
    """The block evaluator of [`fit.model.DrjitModel`][fit.model.DrjitModel] on Ray actors (module
    docstring): ``normal_blocks``, ``images`` and ``jacobians`` as
    [`fit.model.LocalBlocks`][fit.model.LocalBlocks] has them, over the same blocks in the same order, and
    [`renderer`][fit.distributed.RayBlocks.renderer] for BFGS/Adam.

    ``workers``: the number of actors ([`shard_blocks`][fit.distributed.shard_blocks]); ``cpus``: Ray CPUs per actor
    (also its Dr.Jit threads, at least 1); ``gpus``: Ray GPUs per actor (None: 1 with the
    CUDA backend, else 0). Ray must be initialised ([`ray_session`][fit.distributed.ray_session])."""

    def __init__(self, problem, workers: int, *, block_rays: int = BLOCK_RAYS, cpus: float = 1.0,
                 gpus: float | None = None):
        from dvr.march import types

        ray = import_ray("RayBlocks", "workers", workers)
        self.problem = problem
        self.shards = shard_blocks(problem, workers, block_rays)
        backend = types().name
        if gpus is None:
            gpus = 1 if backend == "cuda" else 0
        total = ray.cluster_resources()
        for what, each in (("CPU", cpus), ("GPU", gpus)):
            if each and workers * each > total.get(what, 0) + 1e-9:
                raise bad("fit", "workers", workers,
                          f"at most {int(total.get(what, 0) // each)}: each worker asks Ray for "
                          f"{each:g} {what}, and the cluster has {total.get(what, 0):g}")
        payload = problem_payload(problem)
        self.payload_bytes = len(payload)
        name = f"dvr-payload-{os.getpid()}-{id(self):x}-{os.urandom(4).hex()}"
        self.store = ray.remote(num_cpus=0)(PayloadStore).options(name=name).remote(payload)
        actor = ray.remote(num_cpus=cpus, num_gpus=gpus, max_restarts=MAX_RESTARTS,
                           max_task_retries=MAX_RESTARTS)(ShardWorker)
        threads = max(1, int(cpus))
        self.actors = [actor.remote(name, blocks, int(block_rays), backend, threads)
                       for blocks in self.shards]
        try:
            self.info = self._get([a.ready.remote() for a in self.actors], START_TIMEOUT)
        except ray.exceptions.GetTimeoutError:
            free = ray.available_resources()
            self.close()
            raise RuntimeError(
                f"fit.distributed: {workers} workers did not start within {START_TIMEOUT:g} s (each "
                f"asks for {cpus:g} CPU and {gpus:g} GPU; free now: {free.get('CPU', 0):g} CPU, "
                f"{free.get('GPU', 0):g} GPU — another job may hold them)") from None
        self.sizes = [i["rays"] for i in self.info]
        self.measure = False
        self.traffic: dict = {}

    def _get(self, refs, timeout=None):
        import ray

        try:
            return ray.get(refs, timeout=timeout)
        except ray.exceptions.RayActorError as e:
            raise RuntimeError(f"fit.distributed: a worker died {MAX_RESTARTS + 1} times or could "
                               f"not start ({e})") from e

    def call(self, method: str, *args, per_worker=None) -> list:
        """``method(*args)`` on every actor at once; ``per_worker``: a list of one extra
        argument per actor (a cotangent slice). Returns the results in shard order."""
        extra = per_worker if per_worker is not None else [None] * len(self.actors)
        refs = [getattr(a, method).remote(*args, *(() if x is None else (x,)))
                for a, x in zip(self.actors, extra)]
        out = self._get(refs)
        if self.measure:
            t = self.traffic.setdefault(method, {"calls": 0, "sent": 0, "received": 0})
            t["calls"] += 1
            t["sent"] += sum(_size(args + (() if x is None else (x,))) for x in extra)
            t["received"] += sum(_size(o) for o in out)
        return out

    def pids(self) -> list[int]:
        """The process ids of the workers now (a restarted worker has a new one)."""
        return self._get([a.pid.remote() for a in self.actors])

    def normal_blocks(self, q, k, robust=None) -> list:
        """Every shard's [`fit.model.NormalBlocks`][fit.model.NormalBlocks], in the global block order."""
        return [b for part in self.call("normal_blocks", q, k, robust) for b in part]

    def images(self, q, k) -> np.ndarray:
        """RGBA ``(n, 4)`` of every hit ray, in the global block order."""
        return np.concatenate(self.call("images", q, k))

    def jacobians(self, q, k) -> list:
        """Every block's ``(img, Jq, Jk)``, in the global block order."""
        return [b for part in self.call("jacobians", q, k) for b in part]

    def renderer(self) -> "RayRenderer":
        """The hit rays of every shard as one renderer (a new [`RayRenderer`][fit.distributed.RayRenderer], with
        its own pass counts, for each objective)."""
        return RayRenderer(self)

    def close(self) -> None:
        """Stop the actors (no restart)."""
        import ray

        for a in self.actors + [self.store]:
            ray.kill(a, no_restart=True)
        self.actors = []


class RayRenderer:
    """``DrjitRenderer``'s interface (``n``, ``counts``, ``render``, ``render_for_vjp``,
    ``vjp``, ``jvp_batch``) over the hit rays of every shard of a [`RayBlocks`][fit.distributed.RayBlocks], in
    the global order; ``counts`` counts passes over all rays, as one renderer would."""

    def __init__(self, blocks: RayBlocks):
        self.b = blocks
        self.n = int(sum(blocks.sizes))
        self.knots = blocks.problem.knots
        self.counts = CallCounts()
        self._edges = np.cumsum([0] + list(blocks.sizes))
        self._graph = None

    def render(self, emission, absorption) -> np.ndarray:
        self.counts.forward += 1
        return np.concatenate(self.b.call("render", emission, absorption))

    def render_for_vjp(self, emission, absorption) -> np.ndarray:
        key = hashlib.sha1(np.asarray(emission, np.float32).tobytes()
                           + np.asarray(absorption, np.float32).tobytes()).hexdigest()
        if key != self._graph:  # each worker keeps its graph for the vjp, as DrjitRenderer
            self.counts.forward += 1
            self._graph = key
        return np.concatenate(self.b.call("render_for_vjp", emission, absorption))

    def vjp(self, emission, absorption, cotangent) -> tuple[np.ndarray, np.ndarray]:
        ct = np.asarray(cotangent, np.float32).reshape(self.n, 4)
        parts = [ct[a:b] for a, b in zip(self._edges[:-1], self._edges[1:])]
        out = self.b.call("vjp", emission, absorption, per_worker=parts)
        self._graph = None
        self.counts.adjoint += 1
        dq = np.sum([o[0] for o in out], axis=0, dtype=np.float64)
        dk = np.sum([o[1] for o in out], axis=0, dtype=np.float64)
        return dq.astype(np.float32), dk.astype(np.float32)

    def jvp_batch(self, emission, absorption, t_emission, t_absorption) -> np.ndarray:
        B = np.asarray(t_absorption).reshape(-1, self.knots).shape[0]
        if B <= 2:
            self.counts.forward += B
            self.counts.jvp += B
        else:
            self.counts.forward += 1
            self.counts.jacobian += 1
        return np.concatenate(self.b.call("jvp_batch", emission, absorption, t_emission,
                                          t_absorption), axis=1)


# -- the cluster -----------------------------------------------------------------------
def probe_address(address, func: str = "fit", param: str = "ray_address", timeout: float = 5.0) -> None:
    """Fail fast on a cluster address where nothing listens (``ray.init`` would retry
    for minutes): a ``HOST:PORT`` must accept a TCP connection within ``timeout`` s
    (``ConnectionError`` naming ``func``/``param`` otherwise), a ``ray://HOST:PORT`` too (Ray
    Client would wait 30 s); ``auto`` is left to Ray, any other form is a ``ValueError``."""
    import socket

    valid = "a Ray cluster address: 'HOST:PORT' (the head's GCS port), 'ray://HOST:PORT' (Ray Client) or 'auto'"
    if not isinstance(address, str) or not address:
        raise bad(func, param, address, valid)
    if address == "auto":
        return  # Ray finds the cluster of this machine itself
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    if "://" in rest or "/" in rest or not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise bad(func, param, address, valid)
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout).close()
    except OSError as e:
        raise bad(func, param, address, f"the HOST:PORT of a running Ray cluster's head (nothing "
                                        f"answers there: {e})", ConnectionError) from None


@contextmanager
def ray_session(workers: int | None = None, address: str | None = None, *,
                object_store_mb: int = OBJECT_STORE_MB):
    """Ray for the duration of the block: the running one when Ray is initialised in this
    process already (left running), else a cluster at ``address`` (joined, then left) or
    a new local one with the machine's CPUs — at least ``workers`` — and no dashboard
    (stopped at the end). Yields the ``ray`` module."""
    ray = import_ray("fit", "workers" if address is None else "ray_address",
                     workers if address is None else address)
    if ray.is_initialized():
        yield ray
        return
    if address is not None:
        probe_address(address)
    with warnings.catch_warnings():
        # JAX warns about any fork; Ray's is subprocess's fork-exec of its own binaries
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        if address is not None:
            ray.init(address=address, logging_level=logging.WARNING)
        else:
            ray.init(num_cpus=max(os.cpu_count() or 1, int(workers or 1)), include_dashboard=False,
                     object_store_memory=int(object_store_mb) * 2 ** 20,
                     logging_level=logging.WARNING)
    try:
        yield ray
    finally:
        ray.shutdown()


@contextmanager
def sharded_evaluator(problem, workers: int | None = None, address: str | None = None, *,
                      block_rays: int = BLOCK_RAYS):
    """A [`RayBlocks`][fit.distributed.RayBlocks] of ``workers`` actors on the Ray of [`ray_session`][fit.distributed.ray_session] for the
    duration of the block (its actors stopped at the end). Without ``workers`` (an
    ``address`` given): one worker per GPU of the cluster with the CUDA backend, else per
    CPU, at most one per ray block. CPUs per actor: the local machine's divided among
    the workers (a local cluster), else 1."""
    n = len(ray_blocks(problem, block_rays))
    if workers is not None:
        shard_blocks(problem, workers, block_rays)  # checks the count before Ray starts
    with ray_session(workers, address) as ray:
        from dvr.march import types

        local = address is None
        if workers is None:
            res = ray.cluster_resources()
            workers = max(1, min(n, int(res.get("GPU", 0) if types().name == "cuda"
                                             else res.get("CPU", 1))))
        cpus = max(1.0, (os.cpu_count() or 1) / workers) if local else 1.0
        if local and workers > (os.cpu_count() or 1):
            cpus = (os.cpu_count() or 1) / workers  # more workers than cores: share them
        ev = RayBlocks(problem, int(workers), block_rays=block_rays, cpus=cpus)
        try:
            yield ev
        finally:
            ev.close()
