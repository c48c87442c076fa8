"""Bad input at the command line is one line naming the flag or key, the value and what is
valid, with exit status 2, never a traceback and never a silently wrong answer (issue 14,
items 4–7), and the conventions users bring (ParaView/CSV transfer files, ``--version``,
``--help`` with every default) work.

Everything goes through ``dvr.cli.main`` (what the ``dvr`` command runs). The cases are
the issue's red-team list; each checks the exit status and the words of the message.
"""

from __future__ import annotations

import argparse
import json
import re
import time

import numpy as np
import pytest
import tomli_w

import dvr
from dvr import io
from dvr.cli import COMMANDS, main
from scene_docs import make_analytic_doc


@pytest.fixture
def files(tmp_path):
    """A small scene and the bad (and good) files of the red-team list, in ``tmp_path``."""
    def scene(name, **over):
        p = tmp_path / name
        p.write_bytes(tomli_w.dumps(make_analytic_doc(**over)).encode())
        return p

    scene("s.toml")
    scene("tiny_step.toml", render={"width": 12, "height": 10, "step": 1e-9})
    scene("huge.toml", render={"width": 200_000, "height": 200_000})
    scene("knots27.toml", transfer={"points": [0, 1], "absorption": [0, 1],
                                    "emission": [[0, 0, 0], [1, 1, 1]], "knots": 2.7})
    tf = "points = [0, 1]\nabsorption = [0, 1]\nemission = [[0, 0, 0], [1, 1, 1]]\n"
    (tmp_path / "tf_knots3.toml").write_text(f"[transfer]\n{tf}knots = [3]\n")
    (tmp_path / "tf_knots64s.toml").write_text(f'[transfer]\n{tf}knots = "64"\n')
    (tmp_path / "tf_knots27.toml").write_text(f"[transfer]\n{tf}knots = 2.7\n")
    (tmp_path / "tf_notable.toml").write_text("transfer = 3\n")
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)) * 4)
    preset = {"Name": "x", "ColorSpace": "RGB", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]}
    (tmp_path / "null_scale.json").write_text(json.dumps([dict(preset, dvrEmissionScale=None)]))
    (tmp_path / "preset.json").write_text(json.dumps(
        [dict(preset, Points=[0, 0, 0.5, 0, 1, 0.8, 0.5, 0])]))
    (tmp_path / "points.csv").write_text("s,r,g,b,kappa\n0,0,0,0,0\n0.5,1,0.5,0,0.4\n1,1,1,1,1\n")
    (tmp_path / "afile").write_text("x")
    np.save(tmp_path / "const.npy", np.full((6, 8, 10), 3.0, np.float32))
    scene("const.toml", volume={"path": "const.npy"})
    scene("blind.toml", views=None, camera=[{"eye": [100, 0, 0], "target": [200, 0, 0]}])
    return tmp_path


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return rc, err


def _one_line_error(rc, err, cmd):
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"dvr {cmd}: error: "), err
    assert "Traceback" not in err
    return lines[0]


# -- item 4: steps per ray ---------------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["render", "{d}/s.toml", "--out", "{d}/o", "--step", "1e-9"],
    ["render", "{d}/tiny_step.toml", "--out", "{d}/o"],
    ["render", "{d}/s.toml", "--out", "{d}/o", "--step", "1e-9", "--mode", "mip"],
    ["render", "{d}/s.toml", "--out", "{d}/o", "--step", "1e-9", "--mode", "iso"],
    ["fit", "{d}/tiny_step.toml", "--out", "{d}/o", "--knots", "3", "--no-progress"],
])
def test_a_tiny_step_is_refused_quickly_with_the_numbers(files, capsys, argv):
    t = time.perf_counter()
    rc, err = _run(capsys, *[a.format(d=files) for a in argv])
    line = _one_line_error(rc, err, argv[0])
    assert time.perf_counter() - t < 20
    assert "'step'" in line and "1e-09" in line and "max_steps_per_ray = 1,000,000" in line
    assert "--max-steps-per-ray" in line and re.search(r"would take [\d,]+ steps", line)
    assert not (files / "o").exists()


def test_max_steps_per_ray_can_be_raised_or_lowered(files, capsys):
    rc, err = _run(capsys, "render", files / "s.toml", "--out", files / "o", "--step", "0.01",
                   "--max-steps-per-ray", 100)
    assert "max_steps_per_ray = 100 steps" in _one_line_error(rc, err, "render")
    rc, _ = _run(capsys, "render", files / "s.toml", "--out", files / "o", "--step", "0.01",
                 "--max-steps-per-ray", 5000)
    assert rc == 0 and (files / "o" / "view_002.exr").is_file()


def test_render_settings_bound_the_steps_per_ray():
    s = dvr.RenderSettings(step=0.5)
    assert s.max_steps_per_ray == 1_000_000
    assert s.check_steps(10.0, 0.5) == 21
    with pytest.raises(ValueError, match=r"would take 10,000,001 steps"):
        s.check_steps(10.0, 1e-6, "render")
    assert dvr.RenderSettings(max_steps_per_ray=2 ** 31 - 1).check_steps(10.0, 1e-8) > 1e9
    with pytest.raises(ValueError, match="max_steps_per_ray"):
        dvr.RenderSettings(max_steps_per_ray=2 ** 31)  # the marcher's counter must not wrap


# -- item 5: tracebacks become one line ------------------------------------------------------------
@pytest.mark.parametrize("cmd,out,why", [
    (cmd, out, why) for cmd in ("fit", "mitsuba-scene", "render")
    for out, why in (("/sys/x", "'/sys' cannot be written"), ("{d}/afile/x", "is a file, so no folder"),
                     ("{d}/afile", "afile' is a file"))
    if (cmd, out) != ("render", "{d}/afile")])  # (that one was always refused)
def test_unwritable_out_is_refused_before_any_work(files, capsys, cmd, out, why):
    rc, err = _run(capsys, cmd, files / "s.toml", "--out", out.format(d=files))
    line = _one_line_error(rc, err, cmd)
    assert "'--out'" in line and why in line, line


@pytest.mark.parametrize("cmd", ["render", "fit"])
def test_huge_images_are_refused_before_allocating(files, capsys, cmd):
    rc, err = _run(capsys, cmd, files / "huge.toml", "--out", files / "o", "--knots", 3) \
        if cmd == "fit" else _run(capsys, cmd, files / "huge.toml", "--out", files / "o")
    line = _one_line_error(rc, err, cmd)
    assert "fits in memory" in line and "GiB" in line
    assert "200000 x 200000" in line if cmd == "render" else "280,000,000,000 rays" in line


@pytest.mark.parametrize("name,words", [
    ("tf_knots3.toml", ["'[transfer].knots'", "[3]", "an integer number of knots"]),
    ("tf_knots27.toml", ["'[transfer].knots'", "2.7", "an integer number of knots"]),
    ("tf_knots64s.toml", ["'[transfer].knots'", "'64'", "an integer number of knots"]),
    ("tf_notable.toml", ["tf_notable.toml", "[transfer] *table*", "int"]),
    ("binary.toml", ["binary.toml", "UTF-8 text file", "binary"]),
    ("null_scale.json", ["'dvrEmissionScale'", "None", "a number > 0"]),
])
def test_bad_transfer_files_name_the_key(files, capsys, name, words):
    for cmd in ("render", "gradcheck"):
        argv = [cmd, files / "s.toml", "--transfer", files / name]
        argv += ["--out", files / "o"] if cmd == "render" else []
        line = _one_line_error(*_run(capsys, *argv), cmd)
        assert all(w in line for w in words), line


def test_bad_scene_files_name_the_key(files, capsys):
    line = _one_line_error(*_run(capsys, "render", files / "binary.toml", "--out", files / "o"), "render")
    assert "load_scene()" in line and "binary" in line
    line = _one_line_error(*_run(capsys, "render", files / "knots27.toml", "--out", files / "o"), "render")
    assert "'[transfer].knots'" in line and "2.7" in line


def test_oserror_and_memoryerror_become_one_line(files, capsys, monkeypatch):
    from dvr.cli import render as cmd_render

    for exc, words in ((MemoryError(), ["out of memory (the arrays of this run do not fit)"]),
                       (OSError(28, "No space left on device", "/x/view_000.exr"),
                        ["/x/view_000.exr: No space left on device"]),
                       (PermissionError(13, "Permission denied"), ["Permission denied"])):
        def boom(args, exc=exc):
            raise exc
        monkeypatch.setattr(cmd_render, "render_views", boom)
        line = _one_line_error(*_run(capsys, "render", files / "s.toml", "--out", files / "o"),
                               "render")
        assert all(w in line for w in words), line


def test_gradcheck_json_that_cannot_be_written_is_refused_before_the_work(files, capsys, monkeypatch):
    from dvr.cli import gradcheck as cmd

    def no_work(*a, **k):
        raise AssertionError("the check ran before --json was checked")

    monkeypatch.setattr(cmd, "gradcheck", no_work)
    for path, why in (("/sys/x.json", "cannot be written"), (f"{files}/afile/x.json", "afile' is a file"),
                      (str(files), "this path is a folder")):
        line = _one_line_error(*_run(capsys, "gradcheck", files / "s.toml", "--json", path), "gradcheck")
        assert "'--json'" in line and why in line, line


def test_warnings_are_one_line_naming_the_command(files):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", "import sys; from dvr.cli import main; sys.exit(main())",
                        "render", str(files / "const.toml"), "--out", str(files / "o")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "dvr render: warning: Volume('const'): the data is constant (3 everywhere)" in r.stderr
    assert "UserWarning" not in r.stderr and ".py:" not in r.stderr, r.stderr


# -- item 6: silent coercions ----------------------------------------------------------------
def test_gradcheck_views_out_of_range_is_refused(files, capsys):
    line = _one_line_error(*_run(capsys, "gradcheck", files / "s.toml", "--views", 9), "gradcheck")
    assert "'--views'" in line and "[1, 3]" in line


def test_constant_volume_without_range_warns(files, capsys):
    with pytest.warns(UserWarning, match=r"constant \(3 everywhere\).*value_range"):
        assert main(["render", str(files / "const.toml"), "--out", str(files / "o")]) == 0


def test_camera_that_sees_nothing_warns(files, capsys):
    with pytest.warns(UserWarning, match=r"camera\(s\) \[0\] see nothing"):
        assert main(["render", str(files / "blind.toml"), "--out", str(files / "o")]) == 0


# -- item 7: conventions users bring --------------------------------------------------------------
def test_transfer_accepts_paraview_json_and_csv(files, capsys):
    scene = io.load_scene(files / "s.toml")
    for name, tf in (("preset.json", io.load_transfer(files / "preset.json", value_range=scene.volume.value_range)),
                     ("points.csv", io.load_transfer(files / "points.csv", value_range=scene.volume.value_range))):
        out = files / name.replace(".", "_")
        assert main(["render", str(files / "s.toml"), "--out", str(out), "--transfer",
                     str(files / name)]) == 0
        want = scene.render(tf)
        for i in range(3):
            np.testing.assert_array_equal(io.read_exr(out / f"view_{i:03d}.exr"), want[i])
        assert np.abs(want[0]).max() > 0


def test_version(capsys):
    assert main(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    assert re.fullmatch(r"dvr \S+", out) and out == f"dvr {dvr.cli.version()}"


def _help(name):
    import importlib

    from dvr.cli.args import HelpFormatter

    p = argparse.ArgumentParser(prog=f"dvr {name}", formatter_class=HelpFormatter)
    importlib.import_module(COMMANDS[name][0]).add_arguments(p)
    return p, " ".join(p.format_help().split())


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_help_shows_every_default(name, capsys):
    p, text = _help(name)
    assert "(default: None)" not in text and not re.search(r"default[^()]*\(default", text)
    for a in p._actions:
        if not a.option_strings or a.required or a.dest == "help" or a.default is False:
            continue
        h = " ".join((a.help or "").split())
        if a.default is None:
            assert "default" in h, f"{name} {a.option_strings[0]}: say what happens without it"
        else:
            assert f"(default: {a.default})" in text or "default" in h, (name, a.option_strings)
    with pytest.raises(SystemExit) as e:  # and main prints it
        main([name, "--help"])
    assert e.value.code == 0 and "(default:" in capsys.readouterr().out


def test_help_lists_the_valid_modes_and_solvers():
    from dvr.modes import MODES
    from fit.runners import SOLVERS

    _, text = _help("render")
    assert all(m in text for m in MODES) and "(default: ea)" in text
    _, text = _help("fit")
    assert all(s in text for s in SOLVERS) and "(default: lm)" in text

