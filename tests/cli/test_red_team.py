"""The red team's command-line cases of round 3 (issue 23): tracebacks, hangs and wrong
names. Each bad input exits 2 with one line naming the flag or key, the value and what
is valid (and, for a size, the knob that makes it smaller), before any long work.

Everything goes through ``dvr.cli.main`` (``scripts/red_team.py`` logs these calls).
"""

from __future__ import annotations

import time

import pytest
import tomli_w

from dvr.cli import main
from scene_docs import make_analytic_doc


def _scene(tmp_path, name="s.toml", **over):
    p = tmp_path / name
    p.write_bytes(tomli_w.dumps(make_analytic_doc(**over)).encode())
    return p


def _one_line_error(capsys, rc, cmd, *words):
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"dvr {cmd}: error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# -- tracebacks ---------------------------------------------------------------------------------
@pytest.mark.parametrize("how", ["--step", "[render] step", "--target-step"])
def test_a_step_below_1e_308_is_one_line_not_an_overflow(tmp_path, capsys, how):
    if how == "[render] step":
        sc = _scene(tmp_path, render={"width": 12, "height": 10, "step": 1e-309})
        argv = ["render", sc, "--out", tmp_path / "o"]
    else:
        sc = _scene(tmp_path)
        argv = (["render", sc, "--out", tmp_path / "o", "--step", "1e-320"] if how == "--step" else
                ["fit", sc, "--out", tmp_path / "o", "--knots", "4", "--target-step", "1e-320"])
    rc = main([str(a) for a in argv])
    _one_line_error(capsys, rc, argv[0], "parameter 'step'", "more than 1e308 steps")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("noise", ["1e-300", "1e200", "0", "nan"])
def test_noise_out_of_range_is_refused_before_the_fit(tmp_path, capsys, noise):
    rc = main(["fit", str(_scene(tmp_path)), "--out", str(tmp_path / "o"), "--knots", "4", "--noise", noise])
    _one_line_error(capsys, rc, "fit", "'--noise'", "from 1e-10 to 1e+10")


@pytest.mark.parametrize("flag", ["--seed", "--target-seed"])
def test_a_negative_seed_names_the_flag(tmp_path, capsys, flag):
    rc = main(["fit", str(_scene(tmp_path)), "--out", str(tmp_path / "o"), "--knots", "4",
               "--solver", "adam", flag, "-1"])
    _one_line_error(capsys, rc, "fit", f"'{flag}'", "integer >= 0")


# -- hangs: sizes checked before memory is allocated, with the right knob -----------------------
@pytest.mark.parametrize("case,words", [
    ("knots", ("'--knots'", "use fewer knots (--knots)")),
    ("knots_huge", ("'--knots'", "from 2 to 65,536")),
    ("views", ("'[views].count'", "use fewer views ([views].count)")),
    ("series", ("'steps'", "use fewer time steps ([volume] steps)")),
    ("shape", ("'shape'", "use a smaller shape ([volume] shape)")),
])
def test_huge_problems_are_refused_at_once_naming_the_knob(tmp_path, capsys, case, words):
    over = {"views": {"views": {"kind": "orbit", "count": 100_000_000}},
            "series": {"volume": {"analytic": "blob_series", "shape": [64, 64, 64], "steps": 10_000_000}},
            "shape": {"volume": {"analytic": "gaussian_blobs", "shape": [100_000, 100_000, 1000]}},
            }.get(case, {})
    sc = _scene(tmp_path, **over)
    if case.startswith("knots"):
        argv = ["fit", sc, "--out", tmp_path / "o", "--knots", 60_000 if case == "knots" else 100_000_000]
    else:
        argv = ["render", sc, "--out", tmp_path / "o"]
    t0 = time.monotonic()
    rc = main([str(a) for a in argv])
    assert time.monotonic() - t0 < 20
    msg = _one_line_error(capsys, rc, argv[0], *words)
    assert case.startswith("knots") or "views" in case or "fewer or smaller views" not in msg
    assert not (tmp_path / "o").exists()


# -- the wrong name in the message ---------------------------------------------------------------
@pytest.mark.parametrize("over,words", [
    ({"volume": {"analytic": "gaussian_blobs", "shape": [10, 8, 6], "origin": [1e308, 0, 0]}},
     ("parameter 'origin'", "within ±1e+15")),
    ({"volume": {"analytic": "gaussian_blobs", "shape": [10, 8, 6], "spacing": [1e307, 1, 1]}},
     ("parameter 'spacing'", "within ±1e+15")),
    ({"views": {"kind": "orbit", "count": 3, "distance_world": 1e308}},
     ("'[views].distance_world'", "at most 1e+15")),
    ({"views": {"kind": "orbit", "count": 3, "distance": 1e300}}, ("'[views].distance'",)),
    ({"views": None, "camera": [{"eye": [1e300, 0, 0], "target": [0, 0, 0]}]}, ("parameter 'eye'",)),
])
def test_huge_geometry_names_the_key_not_up_or_eye(tmp_path, capsys, over, words):
    rc = main(["render", str(_scene(tmp_path, **over)), "--out", str(tmp_path / "o")])
    msg = _one_line_error(capsys, rc, "render", *words)
    assert "'up'" not in msg and "warning" not in msg


def test_a_dangling_out_symlink_is_named(tmp_path, capsys):
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "gone")
    rc = main(["render", str(_scene(tmp_path)), "--out", str(link)])
    _one_line_error(capsys, rc, "render", "'--out'", "symbolic link", "does not exist")
    assert link.is_symlink() and not (tmp_path / "gone").exists()


@pytest.mark.parametrize("address", ["nonsense", "ray://", "http://host:1", "host:99999"])
def test_a_malformed_ray_address_is_named_at_once(tmp_path, capsys, address):
    pytest.importorskip("ray")
    t0 = time.monotonic()
    rc = main(["fit", str(_scene(tmp_path)), "--out", str(tmp_path / "o"), "--knots", "4",
               "--ray-address", address])
    assert time.monotonic() - t0 < 10
    _one_line_error(capsys, rc, "fit", "'--ray-address'", "'HOST:PORT'", "'ray://HOST:PORT'")


def test_a_ray_client_address_where_nothing_listens_fails_fast(tmp_path, capsys):
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    rc = main(["fit", str(_scene(tmp_path)), "--out", str(tmp_path / "o"), "--knots", "4",
               "--ray-address", f"ray://127.0.0.1:{port}"])
    assert time.monotonic() - t0 < 10
    _one_line_error(capsys, rc, "fit", "'--ray-address'", "nothing answers")
