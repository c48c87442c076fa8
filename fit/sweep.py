"""Sweeps: many independent fits of one scene over a grid of ``dvr fit`` options.

``dvr sweep SCENE --grid knots=16,32,64 smoothness=auto,1e-3 --out DIR [--workers N]
[--fit FIT OPTIONS ...]`` runs one ``dvr fit`` per combination of the grid's values (the
Cartesian product, in the order given), each into its own run folder
``DIR/knots=16,smoothness=auto/`` (the usual run folder: ``transfer.toml``,
``metrics.json``, ``report.html``, …; ``fit.cli``), and then writes

- ``DIR/summary.csv``: one row per setting — the grid's values, the run folder, status,
  iterations, final loss, training and held-out PSNR (dB), TF error of κ and q (relative,
  visibility-weighted: ``fit.metrics.tf_error``; empty without a ground truth), solver
  seconds and, for a fit that failed, its error;
- ``DIR/summary.png``: held-out PSNR and TF error per setting;
- ``DIR/sweep.json``: the sweep itself (scene, grid, the fit options), written first.

The grid keys are the ``dvr fit`` options that take a value ([`grid_keys`][fit.sweep.grid_keys]: ``knots``,
``smoothness``, ``solver``, ``noise``, ``loss``, ``views``, ``n-views``, ``heldout``,
``max-steps``, ``init``, ``seed``, ``targets``, ``target-noise``, …; ``max_steps`` works
too), each with a comma-separated list of values; everything after ``--fit`` (last on the
command line) goes to every fit (``--fit --max-steps 20 --no-images``).
Every combination is parsed as a ``dvr fit`` command line before any fit starts.

**Where the fits run.** With ``--workers N`` each fit is a Ray task (one process each,
at most N at a time, on a local Ray cluster started and stopped here, or on the cluster of
``--ray-address``), with the local machine's CPUs divided among them; a task whose process
dies is retried by Ray and resumes from its checkpoint. Without ``--workers`` the fits run
one after another in this process (Ray is not needed).

**Nothing is redone or overwritten.** Running the same sweep into the same ``DIR`` again
keeps every finished run (its ``metrics.json``), resumes the interrupted ones from their
checkpoint and runs the missing ones; a ``DIR`` that holds a different sweep is refused,
and so is the same sweep after its scene file or volumes changed (``sweep.json`` records
their hash, [`scene_fingerprint`][fit.sweep.scene_fingerprint]), so that ``summary.csv`` never mixes two problems.

**Ctrl-C** (or SIGTERM/SIGHUP) during a sequential sweep stops the current fit as
``dvr fit`` does (its best result written) and then the sweep: the summary is written with
the fits not run marked so, and the exit status is the fit's (130, 143 or 129). A fit
that crashes (a bug, not bad input) is an error row; the others still run.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import os
import sys
from pathlib import Path

from dvr.errors import bad

__all__ = ["parse_grid", "combinations", "run_name", "grid_keys", "plan", "run_sweep",
           "run_fit", "scene_fingerprint", "SUMMARY_COLUMNS", "SweepPlan", "INTERRUPTED"]

_F = "dvr sweep"
#: options of dvr fit that a sweep sets itself or that make no sense per fit
_NOT_GRID = ("--out", "--workers", "--ray-address", "--resume", "--overwrite")
#: the exit statuses of an interrupted fit (Ctrl-C, SIGTERM, SIGHUP: ``dvr.interrupts``)
INTERRUPTED = (130, 143, 129)
#: the summary's columns after the grid's own
SUMMARY_COLUMNS = ("run", "status", "iterations", "final_loss", "train_psnr", "heldout_psnr",
                   "tf_error_kappa", "tf_error_q", "solve_seconds", "error")


class _Strict(argparse.ArgumentParser):
    """An argument parser whose errors are ``ValueError`` (no exit)."""

    def error(self, message):
        raise ValueError(message)


def _fit_parser() -> argparse.ArgumentParser:
    from .cli import add_arguments

    # no abbreviations: "--ou" must not slip past the ban on --out
    return add_arguments(_Strict(prog="dvr fit", add_help=False, allow_abbrev=False))


def grid_keys() -> dict:
    """``{key: option}``: the ``dvr fit`` options a grid may vary (those taking a value,
    except ``--out``, ``--workers``, ``--ray-address``)."""
    out = {}
    for act in _fit_parser()._actions:
        opts = [o for o in act.option_strings if o.startswith("--")]
        # a value-taking option (argparse's store action; not the on/off switches)
        if opts and type(act).__name__ == "_StoreAction" and opts[0] not in _NOT_GRID:
            out[opts[0][2:]] = opts[0]
    return dict(sorted(out.items()))


def parse_grid(items) -> dict:
    """``{key: [values]}`` of ``--grid`` items ``KEY=V1,V2,...`` (keys with ``_`` or ``-``),
    in the order given; bad keys, empty or repeated values and repeated keys are
    ``ValueError``."""
    keys = grid_keys()
    items = list(items or [])
    if not items:
        raise bad(_F, "--grid", items, "at least one KEY=V1,V2,... (KEY one of " + ", ".join(keys) + ")")
    grid: dict = {}
    for it in items:
        key, sep, vals = str(it).partition("=")
        key = key.strip().replace("_", "-")
        if not sep or key not in keys:
            raise bad(_F, "--grid", it, "KEY=V1,V2,... with KEY one of " + ", ".join(keys))
        if key in grid:
            raise bad(_F, "--grid", it, f"each key once ({key} is given twice)")
        values = [v.strip() for v in vals.split(",")]
        if not values or any(not v for v in values) or len(set(values)) != len(values):
            raise bad(_F, "--grid", it, f"{key}=V1,V2,... with distinct, non-empty values")
        grid[key] = values
    return grid


def combinations(grid: dict) -> list[dict]:
    """Every combination of the grid's values (the first key varies slowest)."""
    keys = list(grid)
    return [dict(zip(keys, vals)) for vals in itertools.product(*(grid[k] for k in keys))]


def run_name(setting: dict) -> str:
    """The run folder's name of a setting: ``knots=16,smoothness=auto`` (path separators
    and spaces in values become ``_``)."""
    def clean(v):
        return "".join("_" if (c in "/\\ " or c == os.sep) else c for c in v)

    return ",".join(f"{k}={clean(v)}" for k, v in setting.items())


class SweepPlan:
    """A checked sweep: ``scene`` (absolute path), ``grid``, ``fit_args`` (the options of
    every fit), ``out`` and ``runs``: ``[(setting, run folder, dvr fit argv)]``."""

    def __init__(self, scene, grid, fit_args, out, runs):
        self.scene, self.grid, self.fit_args, self.out, self.runs = scene, grid, fit_args, out, runs
        self.interrupted = False  # set by run_sweep when Ctrl-C (or SIGTERM) stopped it

    scene_sha1: str | None = None

    def doc(self) -> dict:
        d = {"scene": self.scene, "grid": self.grid, "fit_args": self.fit_args}
        if self.scene_sha1 is not None:
            d["scene_sha1"] = self.scene_sha1
        return d


def scene_fingerprint(scene_path) -> str:
    """A hash of what a sweep's fits see of the scene: the scene file's bytes and the
    volumes it loads (their values, shape, spacing, origin), so that a sweep rerun after
    the scene or its data changed is told apart from the same sweep."""
    import hashlib

    import numpy as np

    from dvr.io import load_scene

    h = hashlib.sha1(Path(scene_path).read_bytes())
    sc = load_scene(scene_path)
    for v in list(getattr(sc, "volumes", None) or [sc.volume]):
        h.update(np.ascontiguousarray(v.data).tobytes())
        h.update(repr((v.data.shape, v.spacing, v.origin, v.value_range)).encode())
    return h.hexdigest()


def plan(scene, grid_items, out, fit_args=()) -> SweepPlan:
    """Check a sweep before any work: the scene exists, the grid ([`parse_grid`][fit.sweep.parse_grid]),
    the fit options (no grid key, no ``--out``/``--resume``/``--workers``), and every
    combination as a ``dvr fit`` command line; ``out`` is a folder that holds no other
    sweep."""
    sp = Path(scene)
    if not sp.is_file():
        raise bad(_F, "scene", str(scene), "an existing scene file (.toml)", FileNotFoundError)
    grid = parse_grid(grid_items)
    fit_args = [str(a) for a in fit_args]
    if fit_args[:1] == ["--"]:
        fit_args = fit_args[1:]
    opts = {a.split("=", 1)[0] for a in fit_args if a.startswith("--")}
    for o in sorted(opts):
        short = [n for n in _NOT_GRID if n.startswith(o) and n != o and len(o) > 2]
        if short:
            raise bad(_F, "fit options", o, f"dvr fit options written in full ({o} abbreviates "
                                            f"{short[0]}, which the sweep sets itself)")
        if o in _NOT_GRID:
            raise bad(_F, "fit options", o, "dvr fit options other than --out, --resume, "
                                            "--overwrite, --workers, --ray-address (the sweep "
                                            "sets those)")
        if o[2:] in grid:
            raise bad(_F, "fit options", o, f"an option the grid does not vary ({o[2:]} is a grid key)")
    d = Path(out)
    if d.exists() and not d.is_dir():
        raise bad(_F, "--out", str(out), "a folder (it is a file)")
    parser = _fit_parser()
    runs, names = [], set()
    for setting in combinations(grid):
        name = run_name(setting)
        if name in names:
            raise bad(_F, "--grid", grid, f"values that give distinct run folders ({name!r} twice)")
        names.add(name)
        argv = [str(sp.resolve()), "--out", str(d / name)] + fit_args
        for k, v in setting.items():
            argv += [f"--{k}", v]
        try:
            parser.parse_args(argv + ["--no-progress"])
        except ValueError as e:
            raise bad(_F, "--grid", name, f"settings that dvr fit accepts ({e})") from None
        runs.append((setting, d / name, argv))
    p = SweepPlan(str(sp.resolve()), grid, fit_args, d, runs)
    p.scene_sha1 = scene_fingerprint(sp)
    doc_path = d / "sweep.json"
    if doc_path.is_file():
        try:
            old = json.loads(doc_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise bad(_F, "--out", str(out), f"a sweep folder with a readable sweep.json ({e})") from None
        new = p.doc()
        if isinstance(old, dict) and "scene_sha1" not in old:  # written before scenes were hashed
            new.pop("scene_sha1")
        if isinstance(old, dict) and {k: v for k, v in old.items() if k != "scene_sha1"} == \
                {k: v for k, v in new.items() if k != "scene_sha1"} and old != new:
            raise bad(_F, "--out", str(out), "a new folder, or the folder of this same sweep of an "
                                             "unchanged scene (the scene file or its volumes changed "
                                             "since that sweep ran: its runs would sit beside runs "
                                             "of another problem in summary.csv)")
        if old != new:
            raise bad(_F, "--out", str(out), "a new folder, or the folder of this same sweep (it holds "
                                             f"another one: {doc_path})")
    return p


def _read_metrics(run_dir: Path):
    p = Path(run_dir) / "metrics.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _row(setting: dict, run_dir: Path, m, error: str = "") -> dict:
    row = dict(setting)
    row.update({c: "" for c in SUMMARY_COLUMNS})
    row["run"] = Path(run_dir).name
    if m is None:
        row.update(status="error", error=error or "no metrics.json")
        return row

    def get(*path):
        v = m
        for p in path:
            if not isinstance(v, dict) or v.get(p) is None:
                return ""
            v = v[p]
        return v

    row.update(status=get("status"), iterations=get("iterations"), final_loss=get("final_loss"),
               train_psnr=get("train", "psnr"), heldout_psnr=get("heldout", "psnr"),
               tf_error_kappa=get("tf_error", "kappa"), tf_error_q=get("tf_error", "q"),
               solve_seconds=get("solve_time_s"), error=error)
    return row


def run_fit(setting: dict, run_dir, argv: list, threads: int | None = None) -> dict:
    """One fit of a sweep (in this process: a Ray task or the sequential loop): reuse a
    finished run in ``run_dir``, resume an interrupted one from its checkpoint, start
    again one that left no checkpoint (``--overwrite``), else run ``dvr fit argv`` (``fit.cli.run``; its ``metrics.json`` records the ``dvr fit`` command).
    Returns the summary row; a fit that fails on bad input gives a row with its error."""
    from .checkpoint import CHECKPOINT_NAME
    from .cli import run

    d = Path(run_dir)
    m = _read_metrics(d)
    if m is not None and m.get("status") != "interrupted":
        return dict(_row(setting, d, m), reused=True)
    args_v = list(argv) + ["--no-progress"]
    if (d / CHECKPOINT_NAME).is_file():
        args_v.append("--resume")
    elif d.is_dir() and any(d.iterdir()):
        # a fit that stopped before its first checkpoint: nothing of it to keep (dvr fit
        # removes only the files it writes)
        args_v.append("--overwrite")
    if threads:
        import dvr._llvm  # noqa: F401  (before drjit: it points Dr.Jit at libLLVM)

        import drjit as dr

        dr.set_thread_count(int(threads))
    old_argv = sys.argv
    sys.argv = ["dvr", "fit"] + args_v  # what the run's report gives as its command
    try:
        args = _fit_parser().parse_args(args_v)
        rc = run(args)
    except (ValueError, OSError, MemoryError, KeyError, TypeError) as e:
        return dict(_row(setting, d, None, f"{type(e).__name__}: {e}"), reused=False, rc=2)
    finally:
        sys.argv = old_argv
    m = _read_metrics(d)
    return dict(_row(setting, d, m, "" if rc == 0 else f"dvr fit exited with status {rc}"),
                reused=False, rc=rc)


def _write_summary(p: SweepPlan, rows: list) -> tuple[Path, Path]:
    from dvr.io import atomic_path, atomic_write_bytes

    cols = list(p.grid) + list(SUMMARY_COLUMNS)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    csv_path = p.out / "summary.csv"
    atomic_write_bytes(csv_path, buf.getvalue().encode("utf-8"))
    png = p.out / "summary.png"
    fig = summary_figure(rows)
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return csv_path, png


def summary_figure(rows: list):
    """A matplotlib figure: held-out PSNR (dB) and TF error (κ, q; log scale) per
    setting (the run folder names)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return np.nan

    names = [r["run"] for r in rows]
    x = np.arange(len(rows))
    fig, (a, b) = plt.subplots(1, 2, figsize=(max(7.0, 1.0 + 0.9 * len(rows)), 4.2))
    a.bar(x, [num(r["heldout_psnr"]) for r in rows], color="#4c72b0")
    a.set_ylabel("held-out PSNR (dB)")
    a.set_title("held-out PSNR")
    ek = np.array([num(r["tf_error_kappa"]) for r in rows])
    eq = np.array([num(r["tf_error_q"]) for r in rows])
    b.plot(x, ek, "o", ms=8, label="κ", color="#dd8452")  # markers: a log axis has no bar base
    b.plot(x, eq, "s", ms=7, label="q", color="#55a868")
    b.set_xlim(-0.6, len(rows) - 0.4)
    if np.any(np.isfinite(ek) & (ek > 0)) or np.any(np.isfinite(eq) & (eq > 0)):
        b.set_yscale("log")
    b.set_ylabel("TF error (relative)")
    b.set_title("TF error (no ground truth: empty)" if not np.any(np.isfinite(ek)) else "TF error")
    b.legend()
    for ax in (a, b):
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def run_sweep(p: SweepPlan, workers: int | None = None, address: str | None = None,
              log=None) -> list:
    """Run the fits of a [`SweepPlan`][fit.sweep.SweepPlan] (module docstring) and write the summary;
    returns the rows. ``workers``/``address``: Ray tasks (at most ``workers`` at once;
    without ``workers`` on a cluster: one per CPU); neither: one after another here.
    ``log(text)`` gets one line per finished fit."""
    from dvr.io.rundir import locked

    with locked(_F, "--out", p.out):  # one sweep at a time in a folder (each fit locks its own)
        return _run_sweep(p, workers, address, log)


def _run_sweep(p: SweepPlan, workers, address, log) -> list:
    from dvr.io import atomic_write_bytes

    log = log or (lambda s: print(s, file=sys.stderr))
    p.out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(p.out / "sweep.json", json.dumps(p.doc(), indent=1).encode("utf-8"))
    n = len(p.runs)
    rows: list = [None] * n

    def done(i, row):
        rows[i] = row
        state = "kept" if row.get("reused") else row["status"]
        extra = f": {row['error']}" if row.get("error") else ""
        log(f"[sweep] {sum(r is not None for r in rows)}/{n} {row['run']}: {state}{extra}")

    if workers is None and address is None:
        for i, (setting, d, argv) in enumerate(p.runs):
            try:
                row = run_fit(setting, d, argv)
            except KeyboardInterrupt:  # Ctrl-C before the fit's first iteration
                row = dict(_row(setting, d, None, "interrupted"), reused=False, rc=130)
            except Exception as e:  # noqa: BLE001 - one crashed fit does not stop the others
                row = dict(_row(setting, d, None, f"{type(e).__name__}: {e}"), reused=False, rc=1)
            done(i, row)
            if row.get("rc") in INTERRUPTED:  # Ctrl-C, SIGTERM, SIGHUP: the sweep stops too
                p.interrupted = True
                for j in range(i + 1, n):
                    rows[j] = dict(_row(p.runs[j][0], p.runs[j][1], None, "not run (interrupted)"),
                                   reused=False)
                break
    else:
        from .distributed import import_ray, probe_address, ray_session

        import_ray(_F, "--workers" if workers is not None else "--ray-address",
                   workers if workers is not None else address)
        if address is not None:
            probe_address(address, _F, "--ray-address")
        if workers is not None and (isinstance(workers, bool) or workers < 1):
            raise bad(_F, "--workers", workers, "an integer N >= 1 (fits at a time)")
        with ray_session(workers, address) as ray:
            if workers is None:
                workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
            cpus = max(1.0, (os.cpu_count() or 1) / workers) if address is None else 1.0
            if address is None and workers > (os.cpu_count() or 1):
                cpus = (os.cpu_count() or 1) / workers
            task = ray.remote(num_cpus=cpus, max_retries=2)(run_fit)
            pending: dict = {}
            todo = list(enumerate(p.runs))
            while todo or pending:
                while todo and len(pending) < workers:
                    i, (setting, d, argv) = todo.pop(0)
                    pending[task.remote(setting, str(d), argv, max(1, int(cpus)))] = i
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    i = pending.pop(ref)
                    try:
                        row = ray.get(ref)
                    except (ray.exceptions.RayTaskError, ray.exceptions.WorkerCrashedError) as e:
                        # a fit that crashed (not bad input: that is a row already), or
                        # whose process died more often than Ray retries: keep the others
                        row = dict(_row(p.runs[i][0], p.runs[i][1], None,
                                        f"{type(e).__name__}: {str(e).splitlines()[0]}"), reused=False)
                    done(i, row)
    _write_summary(p, rows)
    return rows
