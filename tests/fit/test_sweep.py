"""``dvr sweep`` (``fit.sweep``): the grid is parsed and every setting checked as a
``dvr fit`` command line before any work; the fits run as Ray tasks on a local cluster
that the command starts and stops (or one after another in-process without
``--workers``), one run folder each, with ``summary.csv`` and ``summary.png``; a rerun of
the same sweep keeps the finished runs, another sweep into the same folder is refused."""

from __future__ import annotations

import csv
import json

import pytest
import ray

from dvr.cli import main as dvr_main
from fit.sweep import combinations, parse_grid, plan, run_name


def test_grid_parsing_and_checks(scene_file, tmp_path):
    g = parse_grid(["knots=16,32,64", "smoothness=auto,1e-3", "max_steps=5"])
    assert g == {"knots": ["16", "32", "64"], "smoothness": ["auto", "1e-3"], "max-steps": ["5"]}
    combos = combinations(g)
    assert len(combos) == 6 and combos[1] == {"knots": "16", "smoothness": "1e-3", "max-steps": "5"}
    assert run_name(combos[0]) == "knots=16,smoothness=auto,max-steps=5"
    for items, match in ((["colour=red"], "KEY=V1"), (["knots"], "KEY=V1"), (["knots=1,,2"], "non-empty"),
                         (["knots=8,8"], "distinct"), (["knots=8", "knots=9"], "twice"), ([], "at least one"),
                         (["out=a,b"], "KEY=V1"), (["workers=1,2"], "KEY=V1")):
        with pytest.raises(ValueError, match=match):
            parse_grid(items)
    # every setting is a valid dvr fit command line, checked before any fit runs
    with pytest.raises(ValueError, match="solver"):
        plan(scene_file, ["solver=lm,newton"], tmp_path / "s")
    with pytest.raises(ValueError, match="knots"):
        plan(scene_file, ["knots=8,many"], tmp_path / "s")
    with pytest.raises(ValueError, match="grid key"):
        plan(scene_file, ["knots=6,8"], tmp_path / "s", ["--knots", "4"])
    with pytest.raises(ValueError, match="--resume"):
        plan(scene_file, ["knots=6,8"], tmp_path / "s", ["--resume"])
    with pytest.raises(FileNotFoundError):
        plan(tmp_path / "none.toml", ["knots=6,8"], tmp_path / "s")
    assert not (tmp_path / "s").exists()


def _rows(d):
    with open(d / "summary.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_on_ray_tasks(scene_file, tmp_path, capsys):
    was_running = ray.is_initialized()
    d = tmp_path / "sweep"
    fit_opts = ["--fit", "--max-steps", "4", "--no-images", "--heldout", "2"]
    argv = ["sweep", str(scene_file), "--grid", "knots=6,8", "--out", str(d)]
    assert dvr_main(argv + ["--workers", "2"] + fit_opts) == 0
    assert ray.is_initialized() == was_running  # the local cluster it started is gone
    out = capsys.readouterr().out.split()
    assert out[-1] == str(d / "summary.csv") and out[-2] == str(d / "summary.png")
    rows = _rows(d)
    assert [r["knots"] for r in rows] == ["6", "8"] and [r["run"] for r in rows] == ["knots=6", "knots=8"]
    for r in rows:
        run = d / r["run"]
        m = json.loads((run / "metrics.json").read_text())
        assert m["problem"]["knots"] == int(r["knots"]) and m["iterations"] == 4
        assert r["status"] == "max_steps" and r["iterations"] == "4"
        assert float(r["heldout_psnr"]) == pytest.approx(m["heldout"]["psnr"])
        assert float(r["tf_error_kappa"]) == pytest.approx(m["tf_error"]["kappa"])
        assert (run / "transfer.toml").is_file() and (run / "report.html").is_file()
        assert m["argv"][:2] == ["dvr", "fit"] and "--knots" in m["argv"]  # the command to repeat it
    png = (d / "summary.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert json.loads((d / "sweep.json").read_text())["grid"] == {"knots": ["6", "8"]}
    # the same sweep again (here in-process): nothing is refitted or overwritten
    stamp = {r["run"]: (d / r["run"] / "metrics.json").stat().st_mtime_ns for r in rows}
    assert dvr_main(argv + fit_opts) == 0
    assert {r["run"]: (d / r["run"] / "metrics.json").stat().st_mtime_ns for r in rows} == stamp
    assert "kept" in capsys.readouterr().err
    # another sweep into the same folder is refused (exit 2), before any work
    assert dvr_main(["sweep", str(scene_file), "--grid", "knots=5", "--out", str(d)]) == 2
    assert "another one" in capsys.readouterr().err and not (d / "knots=5").exists()


def test_sweep_in_process_without_workers(scene_file, tmp_path, capsys):
    d = tmp_path / "seq"
    rc = dvr_main(["sweep", str(scene_file), "--grid", "smoothness=0,auto", "--out", str(d),
                   "--fit", "--knots", "6", "--max-steps", "3", "--no-images", "--heldout", "1"])
    assert rc == 0
    assert "one after another in this process" in capsys.readouterr().err
    rows = _rows(d)
    assert [r["run"] for r in rows] == ["smoothness=0", "smoothness=auto"]
    assert all(r["status"] == "max_steps" and float(r["heldout_psnr"]) > 0 for r in rows)
    lam = [json.loads((d / r["run"] / "metrics.json").read_text())["evidence"]["lam"] for r in rows]
    assert lam[0] == 0 and lam[1] > 0  # the grid's value reached each fit
