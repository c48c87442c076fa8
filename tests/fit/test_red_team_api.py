"""The red team's cases of round 3 in ``dvr fit`` and ``dvr sweep`` (issue 23): nothing lost
(run folders locked, SIGTERM/SIGHUP write the result, ``--overwrite`` swaps only at the
end), nothing silently wrong, no traceback, the right flag named.

Everything goes through ``dvr.cli.main`` (the red-team log of ``scripts/red_team.py``
records these calls) on the tiny scene of ``conftest.py``, unless the case is about the
Python API.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import tomli_w

from conftest import SCENE
from dvr.cli import main
from dvr.io.rundir import LOCK_NAME, locked

R = 8


def _scene(tmp_path, name="scene.toml", **over):
    doc = dict(SCENE, **over)
    p = tmp_path / name
    p.write_bytes(tomli_w.dumps(doc).encode())
    return p


def _fit(scene, out, *flags):
    return main(["fit", str(scene), "--out", str(out), "--knots", str(R), "--no-progress",
                 *map(str, flags)])


def _snapshot(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _one_line(capsys, cmd, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert err, "nothing printed"
    last = err[-1]
    assert last.startswith(f"dvr {cmd}: error: "), last
    assert "Traceback" not in "\n".join(err)
    for w in words:
        assert w in last, (w, last)
    return last


# -- data lost ---------------------------------------------------------------------------------
@pytest.mark.parametrize("cmd", ["fit", "render"])
def test_a_folder_being_written_is_refused_naming_the_pid(tmp_path, capsys, cmd):
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    with locked("test", "--out", run):  # another process is writing the folder
        assert (run / LOCK_NAME).read_text().strip() == str(os.getpid())
        capsys.readouterr()
        argv = [cmd, str(sc), "--out", str(run)] + (["--knots", "4", "--max-steps", "1"] if cmd == "fit" else [])
        assert main(argv) == 2
        _one_line(capsys, cmd, "'--out'", str(run), f"process {os.getpid()}")
        assert sorted(p.name for p in run.iterdir()) == [LOCK_NAME]  # nothing written
    assert not run.exists()  # the lock's folder was made for it and is removed again


def test_the_lock_file_of_a_killed_run_does_not_block_the_folder(tmp_path):
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    (run / LOCK_NAME).write_text("999999\n")  # left by a process killed with SIGKILL
    assert main(["render", str(sc), "--out", str(run)]) == 0
    assert sorted(p.name for p in run.iterdir()) == sorted(
        [f"view_{i:03d}.{e}" for i in range(4) for e in ("exr", "png")])


def _cmd(*argv):
    return [sys.executable, "-c", "import sys; from dvr.cli import main; sys.exit(main())", *map(str, argv)]


def test_two_renders_started_together_into_one_folder_one_writes(tmp_path):
    sc = _scene(tmp_path)
    out = tmp_path / "out"
    ps = [subprocess.Popen(_cmd("render", sc, "--out", out), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True) for _ in range(2)]
    res = [(p.wait(timeout=120), p.stderr.read()) for p in ps]
    codes = sorted(rc for rc, _ in res)
    assert codes == [0, 2], res
    err = [e for rc, e in res if rc == 2][0].strip().splitlines()[-1]
    assert err.startswith("dvr render: error: ") and "'--out'" in err, err
    assert len(list(out.glob("view_*.exr"))) == 4


@pytest.mark.parametrize("sig,status", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_sigterm_and_sighup_mid_fit_write_the_whole_result(tmp_path, sig, status):
    sc = _scene(tmp_path)
    out = tmp_path / "run"
    p = subprocess.Popen(_cmd("fit", sc, "--out", out, "--knots", R, "--heldout", 1, "--solver", "bfgs",
                              "--max-steps", 100000, "--rtol", 0, "--atol", 0, "--time-budget", 60,
                              "--no-progress", "--no-images"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (out / "checkpoint.npz").exists() and p.poll() is None and time.monotonic() - t0 < 90:
        time.sleep(0.02)
    time.sleep(0.3)
    p.send_signal(sig)
    _, err = p.communicate(timeout=90)
    assert p.returncode == status, err[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["iterations"] >= 1
    for f in ("transfer.toml", "report.html", "fit_tf.png", "fit_loss.png", "checkpoint.npz"):
        assert (out / f).is_file(), f
    assert not [e.name for e in out.iterdir() if e.name.startswith(".")]  # no staging, no lock


def test_overwrite_keeps_the_old_run_until_the_new_one_has_its_result(tmp_path, monkeypatch, capsys):
    import fit.driver

    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 2) == 0
    before = _snapshot(run)
    real = fit.driver.fit
    seen = {}

    def crashing(problem, solver, **kw):
        real(problem, solver, **kw)  # the new fit ran and checkpointed ...
        seen["run_dir"] = kw["run_dir"]
        seen["ck"] = (kw["run_dir"] / "checkpoint.npz").is_file()
        raise OSError(28, "No space left on device", str(kw["run_dir"]))  # ... then a crash

    monkeypatch.setattr(fit.driver, "fit", crashing)
    capsys.readouterr()
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 3, "--overwrite") == 2
    assert seen["ck"] and seen["run_dir"] != run  # checkpoints went to a staging folder
    assert _snapshot(run) == before  # the old run, whole
    monkeypatch.setattr(fit.driver, "fit", real)
    assert _fit(sc, run, "--heldout", 0, "--max-steps", 3, "--no-images", "--overwrite") == 0
    after = _snapshot(run)
    assert set(after) == {"checkpoint.npz", "metrics.json", "transfer.toml", "fit_tf.png",
                          "fit_loss.png", "report.html"}, set(after)
    m = json.loads(after["metrics.json"])
    assert m["iterations"] == 3 and m["heldout"] is None
    from fit.checkpoint import load_checkpoint

    assert load_checkpoint(run / "checkpoint.npz")[0]["iteration"] == 3  # the new checkpoint


# -- silently wrong ----------------------------------------------------------------------------
def _targets(tmp_path, scene):
    tg = tmp_path / "targets"
    assert main(["render", str(scene), "--out", str(tg)]) == 0
    return tg


@pytest.mark.parametrize("value,channel,words", [
    (1e30, 0, "radiance (RGB) within ±1e+15"), (7.0, 3, "alpha (coverage, 0 to 1, noise aside)"),
])
def test_targets_out_of_range_are_refused_naming_the_file(tmp_path, capsys, value, channel, words):
    from dvr.io import read_exr, write_exr

    sc = _scene(tmp_path)
    tg = _targets(tmp_path, sc)
    img = read_exr(tg / "view_001.exr")
    img[2, 3, channel] = value
    write_exr(tg / "view_001.exr", img)
    capsys.readouterr()
    assert _fit(sc, tmp_path / "run", "--targets", tg, "--max-steps", 1) == 2
    _one_line(capsys, "fit", "view_001.exr", words, "row 2, column 3")
    assert not (tmp_path / "run").exists()


def test_resume_refuses_changed_heldout_targets(tmp_path, capsys):
    from dvr.io import read_exr, write_exr

    sc = _scene(tmp_path)
    tg = _targets(tmp_path, sc)
    run = tmp_path / "run"
    assert _fit(sc, run, "--targets", tg, "--heldout", 1, "--max-steps", 1) == 0
    before = _snapshot(run)
    img = read_exr(tg / "view_003.exr")  # the held-out view
    write_exr(tg / "view_003.exr", img * 1.5)
    capsys.readouterr()
    assert _fit(sc, run, "--targets", tg, "--heldout", 1, "--max-steps", 2, "--resume") == 2
    _one_line(capsys, "fit", "'resume'", "held-out targets")
    assert _snapshot(run) == before
    write_exr(tg / "view_003.exr", img)  # the same targets again: it resumes
    assert _fit(sc, run, "--targets", tg, "--heldout", 1, "--max-steps", 2, "--resume") == 0


# -- tracebacks: checkpoints that load but hold the wrong contents -----------------------------
def _rewrite_checkpoint(path, change):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    change(meta, arrays)
    if "meta" in arrays and not isinstance(arrays["meta"], np.ndarray):
        arrays["meta"] = np.array(arrays["meta"])
    elif "meta_obj" in arrays:
        arrays["meta"] = np.array(json.dumps(arrays.pop("meta_obj")))
    else:
        arrays["meta"] = np.array(json.dumps(meta))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


CHECKPOINT_CASES = {
    "meta a list": (lambda m, a: a.update(meta_obj=[1, 2]), "'meta' entry is a JSON object"),
    "meta not JSON": (lambda m, a: a.update(meta="{not json"), "'meta' entry is JSON"),
    "lam missing": (lambda m, a: m.pop("lam"), "its meta has no 'lam'"),
    "best_loss null": (lambda m, a: m.update(best_loss=None), "its meta 'best_loss' is None"),
    "history text": (lambda m, a: m.update(history="x"), "its meta 'history'"),
    "z_fixed missing": (lambda m, a: a.pop("z_fixed"), "no array 'z_fixed'"),
    "state missing": (lambda m, a: a.pop("state_000"), "no array 'state_000'"),
    "y too short": (lambda m, a: a.update(y=a["y"][:3]), "its 'y' is an array of shape (3,)"),
    "y NaN": (lambda m, a: a.update(y=a["y"] * np.nan), "its 'y' holds NaN"),
}


@pytest.mark.parametrize("case", sorted(CHECKPOINT_CASES))
def test_a_checkpoint_with_wrong_contents_is_one_line(tmp_path, capsys, case):
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 0, "--max-steps", 1, "--no-images", "--solver", "bfgs") == 0
    change, words = CHECKPOINT_CASES[case]
    _rewrite_checkpoint(run / "checkpoint.npz", change)
    capsys.readouterr()
    assert _fit(sc, run, "--heldout", 0, "--max-steps", 2, "--no-images", "--solver", "bfgs", "--resume") == 2
    _one_line(capsys, "fit", "checkpoint.npz", words)


# -- dvr sweep ------------------------------------------------------------------------------------
def _sweep(scene, out, *grid, fit=("--knots", "4", "--max-steps", "1", "--no-images", "--heldout", "0")):
    return main(["sweep", str(scene), *grid, "--out", str(out), "--fit", *fit])


def _summary(d):
    import csv

    with open(d / "summary.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_repeated_grid_adds_up(tmp_path):
    sc = _scene(tmp_path)
    d = tmp_path / "sw"
    assert _sweep(sc, d, "--grid", "seed=0,1", "--grid", "solver=lm") == 0
    assert [r["run"] for r in _summary(d)] == ["seed=0,solver=lm", "seed=1,solver=lm"]


def test_an_abbreviated_out_in_the_fit_options_is_refused(tmp_path, capsys):
    sc = _scene(tmp_path)
    capsys.readouterr()
    assert _sweep(sc, tmp_path / "sw", "--grid", "seed=0,1", fit=("--ou", str(tmp_path / "x"))) == 2
    _one_line(capsys, "sweep", "'fit options'", "--ou abbreviates --out")
    assert _sweep(sc, tmp_path / "sw", "--grid", "seed=0,1", fit=("--kno", "4")) == 2
    _one_line(capsys, "sweep", "'--grid'", "unrecognized arguments: --kno")
    assert not (tmp_path / "sw").exists() and not (tmp_path / "x").exists()


def test_a_sweep_rerun_after_the_scene_changed_is_refused(tmp_path, capsys):
    sc = _scene(tmp_path)
    d = tmp_path / "sw"
    assert _sweep(sc, d, "--grid", "seed=0") == 0
    assert _sweep(sc, d, "--grid", "seed=0") == 0  # the same sweep again: kept
    before = _snapshot(d)
    vol = dict(SCENE["volume"], flip=["z"])
    _scene(tmp_path, volume=vol)  # the same file name, another volume
    capsys.readouterr()
    assert _sweep(sc, d, "--grid", "seed=0") == 2
    _one_line(capsys, "sweep", "'--out'", "the scene file or its volumes changed")
    assert _snapshot(d) == before


def test_a_cell_with_a_broken_checkpoint_is_a_row_not_the_end(tmp_path, capsys):
    sc = _scene(tmp_path)
    d = tmp_path / "sw"
    (d / "seed=0").mkdir(parents=True)
    (d / "seed=0" / "checkpoint.npz").write_bytes(b"PK\x03\x04 not a zip")
    assert _sweep(sc, d, "--grid", "seed=0,1") == 1
    rows = _summary(d)
    assert [r["status"] for r in rows] == ["error", "max_steps"]
    assert "checkpoint" in rows[0]["error"] and "KeyError" not in rows[0]["error"]


def test_ctrl_c_stops_a_sequential_sweep(tmp_path, capsys, monkeypatch):
    import fit.sweep

    sc = _scene(tmp_path)
    d = tmp_path / "sw"
    real = fit.sweep.run_fit
    calls = []

    def pressed_in_the_second(setting, run_dir, argv, threads=None):
        calls.append(setting["seed"])
        if setting["seed"] == "1":  # as fit.cli.run returns after Ctrl-C: its result written
            row = real(setting, run_dir, argv, threads)
            return dict(row, rc=130)
        return real(setting, run_dir, argv, threads)

    monkeypatch.setattr(fit.sweep, "run_fit", pressed_in_the_second)
    assert _sweep(sc, d, "--grid", "seed=0,1,2") == 130
    assert calls == ["0", "1"]  # the third fit never started
    rows = _summary(d)
    assert [r["error"] for r in rows][2] == "not run (interrupted)"
    assert "interrupted" in capsys.readouterr().err


@pytest.mark.parametrize("key,value", [(("heldout", "psnr"), {}), (("unobserved_knots",), 3),
                                       (("heldout", "psnr_alpha"), [1, "a"])])
def test_dvr_report_on_a_metrics_json_of_wrong_types_is_one_line(tmp_path, capsys, key, value):
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 1, "--no-images") == 0
    m = json.loads((run / "metrics.json").read_text())
    v = m
    for k in key[:-1]:
        v = v[k]
    v[key[-1]] = value
    (run / "metrics.json").write_text(json.dumps(m))
    page = (run / "report.html").read_bytes()
    capsys.readouterr()
    assert main(["report", str(run)]) == 2
    _one_line(capsys, "report", "'RUN_DIR'", "metrics.json is as dvr fit writes it")
    assert (run / "report.html").read_bytes() == page  # the old page stays


def test_a_one_view_fit_with_the_default_heldout_names_the_flag(tmp_path, capsys):
    doc = {k: v for k, v in SCENE.items() if k != "views"}
    doc["camera"] = [{"eye": [55.0, 12.0, 20.0], "target": [12.0, 12.0, 12.0], "up": [0.0, 0.0, 1.0]}]
    sc = tmp_path / "one.toml"
    sc.write_bytes(tomli_w.dumps(doc).encode())
    tg = _targets(tmp_path, sc)
    capsys.readouterr()
    assert _fit(sc, tmp_path / "run", "--targets", tg, "--max-steps", 1) == 2
    _one_line(capsys, "fit", "'--heldout'", "the default 2", "--heldout 0 fits them all")
    assert _fit(sc, tmp_path / "run", "--targets", tg, "--max-steps", 1, "--heldout", 0) == 0


# -- the Python API ------------------------------------------------------------------------------
@pytest.mark.parametrize("kw,param", [({"time_budget": "10"}, "time_budget"), ({"seed": -1}, "seed"),
                                      ({"adam_lr": -1.0}, "adam_lr"), ({"adam_lr": float("nan")}, "adam_lr")])
def test_fit_refuses_bad_options_by_name(problem, kw, param):
    from fit import fit

    with pytest.raises(ValueError, match=rf"^fit\(\): parameter '{param}'"):
        fit(problem, "adam", max_steps=1, progress=False, **kw)


@pytest.mark.parametrize("noise", [1e-300, 1e200, float("nan"), "0.1", True])
def test_a_noise_that_would_under_or_overflow_is_refused_up_front(scene, noise):
    from fit.problem import FitProblem

    with pytest.raises(ValueError, match=r"parameter 'noise'.*from 1e-10 to 1e\+10"):
        FitProblem.from_scene(scene, knots=R, heldout=0, noise=noise)


def test_the_evidence_refuses_a_sigma_whose_square_is_not_finite():
    from fit.evidence import _beta

    assert _beta(0.5) == 4.0
    for s in (1e-300, 1e200, 0.0):
        with pytest.raises(ValueError, match=r"evidence\(\): parameter 'sigma'"):
            _beta(s)
