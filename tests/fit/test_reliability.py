"""Nothing lost, nothing silently wrong in ``dvr fit`` (issue 14): resume refuses another
scene, run folders are never mixed or half-written, a second Ctrl-C always ends with the
best result written, bad numbers are refused by flag, and the progress bar does not
promise an ETA it cannot know.

Everything goes through ``dvr.cli.main`` (what the ``dvr`` command runs) on the tiny scene
of ``conftest.py`` unless the test is about the Python API.
"""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest
import tomli_w

from conftest import SCENE
from dvr.cli import main

R = 8


def _camera_list():
    return [{"eye": e, "target": [12.0, 12.0, 12.0], "up": [0.0, 0.0, 1.0], "fov": 40.0}
            for e in ([55.0, 12.0, 20.0], [12.0, 55.0, 20.0], [-31.0, 12.0, 20.0],
                      [12.0, -31.0, 20.0])]


def _scene(tmp_path, name="scene.toml", **over):
    """The tiny scene with explicit cameras (so that eyes stay put while other camera
    fields change), written as ``name``; ``over`` replaces top-level tables."""
    doc = {k: v for k, v in SCENE.items() if k != "views"}
    doc["camera"] = _camera_list()
    doc.update(over)
    p = tmp_path / name
    p.write_bytes(tomli_w.dumps(doc).encode())
    return p


def _fit(scene, out, *flags):
    return main(["fit", str(scene), "--out", str(out), "--knots", str(R), "--no-progress",
                 *map(str, flags)])


def _targets(tmp_path, scene):
    tg = tmp_path / "targets"
    assert main(["render", str(scene), "--out", str(tg)]) == 0
    return tg


# -- item 1: resume refuses a checkpoint of another scene -----------------------------------
def test_resume_refuses_another_volume_or_camera_with_the_same_targets(tmp_path, capsys):
    base = _scene(tmp_path)
    tg = _targets(tmp_path, base)
    run = tmp_path / "run"
    assert _fit(base, run, "--targets", tg, "--heldout", 0, "--max-steps", 2) == 0
    vol = dict(SCENE["volume"])

    def cam_variant(drop=(), **change):
        c = _camera_list()
        c[0].update(change)
        for k in drop:
            del c[0][k]
        return {"camera": c}

    variants = {
        # another volume in the same box: other values, or another value range
        "volume data": {"volume": dict(vol, flip=["z"])},
        "volume range": {"volume": dict(vol, range=[0.0, 1.01])},
        "camera target": cam_variant(target=[11.0, 12.0, 12.0]),
        "camera up": cam_variant(up=[0.0, 0.1, 1.0]),
        "camera fov": cam_variant(fov=41.0),
        "camera projection": cam_variant(("fov",), projection="orthographic", height=30.0),
    }
    capsys.readouterr()
    for what, over in variants.items():
        other = _scene(tmp_path, f"other_{what.replace(' ', '_')}.toml", **over)
        rc = _fit(other, run, "--targets", tg, "--heldout", 0, "--max-steps", 4, "--resume")
        err = capsys.readouterr().err
        assert rc == 2 and "'resume'" in err, (what, rc, err)
    # the same scene resumes
    assert _fit(base, run, "--targets", tg, "--heldout", 0, "--max-steps", 3, "--resume") == 0
    assert json.loads((run / "metrics.json").read_text())["resumed_from"] == 2


# -- item 2: run folders -----------------------------------------------------------------------
def _snapshot(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_a_folder_with_a_run_is_refused_and_kept(tmp_path, capsys):
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 2) == 0
    before = _snapshot(run)
    assert {"metrics.json", "transfer.toml", "checkpoint.npz", "targets/view_000.exr"} <= set(before)
    capsys.readouterr()
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 3) == 2
    err = capsys.readouterr().err
    assert "'--out'" in err and "--resume" in err and "--overwrite" in err
    assert _snapshot(run) == before
    # a folder holding someone else's file is not taken either
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert _fit(sc, other, "--max-steps", 2) == 2
    assert "'--out'" in capsys.readouterr().err
    assert _snapshot(other) == {"notes.txt": b"mine"}
    # --resume and --overwrite together, or --resume without a checkpoint
    assert _fit(sc, run, "--max-steps", 3, "--resume", "--overwrite") == 2
    assert "'--overwrite'" in capsys.readouterr().err
    assert _fit(sc, other, "--max-steps", 3, "--resume") == 2
    assert "checkpoint.npz" in capsys.readouterr().err
    assert _snapshot(run) == before and _snapshot(other) == {"notes.txt": b"mine"}


def test_overwrite_removes_only_what_fit_wrote(tmp_path):
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 2) == 0
    (run / "notes.txt").write_text("mine")
    (run / "views" / "my_sketch.png").write_bytes(b"x")
    assert _fit(sc, run, "--heldout", 0, "--max-steps", 3, "--no-images", "--overwrite") == 0
    files = set(_snapshot(run))
    assert files == {"notes.txt", "views/my_sketch.png", "checkpoint.npz", "metrics.json",
                     "transfer.toml", "fit_tf.png", "fit_loss.png", "report.html"}, files
    m = json.loads((run / "metrics.json").read_text())
    assert m["iterations"] == 3 and m["resumed_from"] is None and m["heldout"] is None


def test_resume_replaces_the_whole_report(tmp_path):
    """A resumed run without images leaves none of the earlier run's images behind."""
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 2) == 0
    assert (run / "fitted" / "view_000.exr").is_file()
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 3, "--resume", "--no-images") == 0
    assert not (run / "fitted").exists() and not (run / "views").exists()
    assert not (run / "targets").exists()
    assert json.loads((run / "metrics.json").read_text())["resumed_from"] == 2
    assert not [p for p in run.iterdir() if p.name.startswith(".")]  # no staging left
    page = (run / "report.html").read_text(encoding="utf-8")
    assert str(run.resolve()) in page and ".dvr-fit-" not in page  # it names its folder


def test_overwrite_refuses_to_delete_the_targets_it_reads(tmp_path, capsys):
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 2) == 0
    before = _snapshot(run)
    capsys.readouterr()
    assert _fit(sc, run, "--targets", run / "targets", "--max-steps", 2, "--overwrite") == 2
    assert "'--overwrite'" in capsys.readouterr().err
    assert _snapshot(run) == before


def test_a_crash_while_writing_the_report_leaves_no_half_report(tmp_path, monkeypatch):
    import fit.report

    sc = _scene(tmp_path)
    run = tmp_path / "run"
    real = fit.report.write_report

    def crashing(run_dir, result, **kw):
        real(run_dir, result, **kw)  # everything written ...
        (run_dir / "views" / "train_000.png").unlink()
        raise OSError(28, "No space left on device", str(run_dir / "views" / "train_000.png"))

    monkeypatch.setattr(fit.report, "write_report", crashing)
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 2) == 2
    assert set(_snapshot(run)) == {"checkpoint.npz"}  # the fit is on disk, no half report
    assert not [p for p in run.iterdir() if p.is_dir()]
    monkeypatch.setattr(fit.report, "write_report", real)
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 3, "--resume") == 0
    before = _snapshot(run)
    # and a crash while replacing a report leaves the old one as it was
    monkeypatch.setattr(fit.report, "write_report", crashing)
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 4, "--resume") == 2
    after = _snapshot(run)
    assert {k: v for k, v in after.items() if k != "checkpoint.npz"} == \
        {k: v for k, v in before.items() if k != "checkpoint.npz"}


# -- item 3: the second Ctrl-C, wrapped by a library, still writes the best result ---------------
def _press_twice_then_wrap(monkeypatch, at_step: int):
    """Make the ``at_step``-th solver step receive two SIGINTs while it runs and then fail
    as a JAX callback does: a RuntimeError whose text and chain say nothing of a
    KeyboardInterrupt."""
    from fit import runners

    real = runners.OptxRunner.step
    calls = {"n": 0}

    def step(self):
        calls["n"] += 1
        if calls["n"] != at_step:
            return real(self)
        interrupted = False
        try:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        except KeyboardInterrupt:
            interrupted = True
        if interrupted:  # raised outside the except block: no __context__ either
            raise RuntimeError("INTERNAL: CpuCallback error: RuntimeError: drjit.while_loop(): "
                               "the loop body raised an exception")
        return real(self)

    monkeypatch.setattr(runners.OptxRunner, "step", step)


def test_second_ctrl_c_inside_a_callback_keeps_the_best(problem, tmp_path, monkeypatch):
    from fit.driver import fit

    _press_twice_then_wrap(monkeypatch, at_step=4)
    res = fit(problem, "lm", max_steps=50, run_dir=tmp_path, progress=False)
    assert res.status == "interrupted" and res.iterations == 3
    assert res.best_iteration <= 3 and np.isfinite(res.best_loss)


def test_second_ctrl_c_inside_a_callback_cli_writes_the_result(tmp_path, monkeypatch, capsys):
    from dvr.io import load_transfer

    _press_twice_then_wrap(monkeypatch, at_step=3)
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 50) == 130
    m = json.loads((run / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["iterations"] == 2
    assert load_transfer(run / "transfer.toml").knots == R
    assert (run / "fit_tf.png").is_file() and (run / "views" / "heldout_000.png").is_file()


def test_ctrl_c_while_the_report_is_written_does_not_cut_it(tmp_path, monkeypatch, capsys):
    import fit.report

    real = fit.report.write_report

    def pressed(run_dir, result, **kw):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGINT)
        return real(run_dir, result, **kw)

    monkeypatch.setattr(fit.report, "write_report", pressed)
    sc = _scene(tmp_path)
    run = tmp_path / "run"
    assert _fit(sc, run, "--heldout", 1, "--max-steps", 2) == 130  # done, but Ctrl-C was pressed
    m = json.loads((run / "metrics.json").read_text())
    assert m["iterations"] == 2
    for f in ("transfer.toml", "fit_tf.png", "fit_loss.png", "report.html", "views/train_003.png",
              "fitted/view_003.exr", "targets/view_003.exr"):
        assert (run / f).is_file(), f
    assert "writing the result first" in capsys.readouterr().err


# -- item 6: numbers that used to be coerced or reported late -------------------------------------
@pytest.mark.parametrize("flags,flag", [
    (["--views", "fibonacci", "--n-views", "0"], "--n-views"),
    (["--n-views", "3"], "--n-views"),
    (["--rtol", "nan"], "--rtol"), (["--rtol", "-1"], "--rtol"),
    (["--atol", "nan"], "--atol"), (["--atol=-1e-3"], "--atol"),
    (["--max-steps-per-ray", "0"], "--max-steps-per-ray"),
])
def test_bad_numbers_are_refused_by_flag_before_any_work(tmp_path, capsys, monkeypatch, flags, flag):
    from fit.problem import FitProblem

    def no_work(*a, **k):
        raise AssertionError("the problem was built before the flags were checked")

    monkeypatch.setattr(FitProblem, "from_scene", staticmethod(no_work))
    sc = _scene(tmp_path)
    assert _fit(sc, tmp_path / "run", *flags) == 2
    err = capsys.readouterr().err
    assert f"'{flag}'" in err and "valid:" in err, err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("name,value", [("rtol", float("nan")), ("rtol", -1.0),
                                        ("atol", float("nan")), ("atol", -0.5)])
def test_driver_refuses_bad_tolerances(problem, name, value):
    from fit.driver import fit

    with pytest.raises(ValueError, match=f"'{name}'"):
        fit(problem, "lm", progress=False, **{name: value})


# -- item 7: the progress bar ----------------------------------------------------------------
def test_progress_bar_has_no_false_total_when_the_fit_stops_on_tolerance(problem, capsys):
    from fit.driver import fit

    res = fit(problem, "lm", max_steps=150, progress=True)
    assert res.status in ("converged", "stalled") and res.iterations < 150
    err = capsys.readouterr().err
    assert "/150" not in err and "<" not in err.split("fit lm")[-1], err[-300:]
    assert "trend=" in err and "loss=" in err


def test_progress_bar_keeps_its_total_when_every_step_is_taken(problem, capsys):
    from fit.driver import fit

    fit(problem, "adam", max_steps=3, progress=True)
    assert "3/3" in capsys.readouterr().err
