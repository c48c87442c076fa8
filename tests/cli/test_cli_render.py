"""``dvr render``: EXR + PNG per view, all or nothing, one exposure, modes, bad input.

Through ``dvr.cli.main`` (what the ``dvr`` command runs): bad input is a message and exit
status 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dvr
from dvr import io
from dvr.cli import main
from dvr.cli import render as cmd_render
from dvr.io import save_transfer, scene_from_dict
from scene_docs import make_analytic_doc


def _dvr_render(argv):
    return main(["render", *map(str, argv)])


def _small_scene(tmp_path, **over):
    import tomli_w

    p = tmp_path / "scene.toml"
    p.write_text(tomli_w.dumps(make_analytic_doc(**over)))
    return p


def test_dvr_render_writes_exr_and_png(tmp_path, capsys):
    from PIL import Image

    scene = _small_scene(tmp_path)
    out = tmp_path / "out"
    assert _dvr_render([scene, "--out", out, "--views", 2, "--width", 24, "--height", 16]) == 0
    printed = capsys.readouterr().out.split()
    names = ["view_000.exr", "view_000.png", "view_001.exr", "view_001.png"]
    assert sorted(p.name for p in out.iterdir()) == names
    assert [Path(p).name for p in printed] == names
    doc = make_analytic_doc(render={"width": 24, "height": 16}, views={"kind": "orbit", "count": 2})
    expected = scene_from_dict(doc).render()
    for i in range(2):
        exr = io.read_exr(out / f"view_{i:03d}.exr")
        assert exr.shape == (16, 24, 4) and exr.dtype == np.float32
        np.testing.assert_array_equal(exr, expected[i])
        png = np.asarray(Image.open(out / f"view_{i:03d}.png"))
        assert png.shape == (16, 24, 3) and png.dtype == np.uint8 and png.max() > 0
    # one shared exposure: the PNGs equal the tone map of each view at the joint exposure
    e = io.auto_exposure(np.concatenate([im[..., :3].reshape(-1, 1, 3) for im in expected]))
    for i in range(2):
        png = np.asarray(Image.open(out / f"view_{i:03d}.png"))
        np.testing.assert_array_equal(png, io.tonemap(expected[i][..., :3], e))


def test_dvr_render_transfer_file_and_step(tmp_path):
    scene = _small_scene(tmp_path)
    tf = dvr.TransferFunction.constant([0.2, 0.4, 0.8], 0.05, knots=4)
    save_transfer(tmp_path / "tf.toml", tf)
    out = tmp_path / "o"
    assert _dvr_render([scene, "--out", out, "--transfer", tmp_path / "tf.toml", "--step", 0.8]) == 0
    sc = scene_from_dict(make_analytic_doc(render={"width": 12, "height": 10, "step": 0.8}))
    expected = sc.render(tf)
    assert len(list(out.glob("*.exr"))) == 3
    np.testing.assert_array_equal(io.read_exr(out / "view_002.exr"), expected[2])


def test_dvr_render_bad_transfer_writes_nothing(tmp_path, capsys):
    scene = _small_scene(tmp_path)
    (tmp_path / "bad_tf.toml").write_text("[transfer]\nabsorption = [0.0, -1.0]\n"
                                         "emission = [[0, 0, 0], [1, 1, 1]]\n")
    out = tmp_path / "out"
    assert _dvr_render([scene, "--out", out, "--transfer", tmp_path / "bad_tf.toml"]) == 2
    err = capsys.readouterr().err
    assert "TransferFunction()" in err and "'absorption'" in err
    assert not out.exists()
    # an existing output folder is left as it was
    out.mkdir()
    (out / "view_000.exr").write_bytes(b"old")
    assert _dvr_render([scene, "--out", out, "--transfer", tmp_path / "missing.toml"]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["view_000.exr"]
    assert (out / "view_000.exr").read_bytes() == b"old"


def test_dvr_render_failure_while_writing_leaves_no_partial_files(tmp_path, monkeypatch):
    scene = _small_scene(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    (out / "view_000.exr").write_bytes(b"old")
    calls = {"n": 0}
    real = cmd_render.write_png

    def flaky(path, image, exposure=None):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("disk full (simulated)")
        real(path, image, exposure)

    monkeypatch.setattr(cmd_render, "write_png", flaky)
    with pytest.raises(RuntimeError, match="simulated"):
        _dvr_render([scene, "--out", out, "--overwrite"])
    # the old render is untouched; no new views, no staging folder
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt", "view_000.exr"]
    assert (out / "view_000.exr").read_bytes() == b"old"


def test_dvr_render_bad_arguments(tmp_path, capsys):
    scene = _small_scene(tmp_path)
    assert _dvr_render([scene, "--out", tmp_path / "o", "--width", 0]) == 2
    assert "'--width'" in capsys.readouterr().err
    assert _dvr_render([scene, "--out", tmp_path / "o", "--iso", 0.5]) == 2
    assert "'--iso'" in capsys.readouterr().err
    assert _dvr_render([tmp_path / "none.toml", "--out", tmp_path / "o"]) == 2
    assert "load_scene()" in capsys.readouterr().err
    noviews = _small_scene(tmp_path, views=None, camera=[{"eye": [30, 4, 3]}])
    assert _dvr_render([noviews, "--out", tmp_path / "o", "--views", 2]) == 2
    assert "'--views'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_dvr_render_mode_hook_calls_dvr_modes(tmp_path, monkeypatch):
    seen = []

    def render_mode(mode, volume, tf, cameras, *, step, background, iso=None, **options):
        seen.append((mode, len(cameras), iso, step, tf.knots, options))
        return [np.full((c.height_px, c.width, 4), 0.5, np.float32) for c in cameras]

    monkeypatch.setattr(cmd_render, "render_mode", render_mode)
    scene = _small_scene(tmp_path)
    out = tmp_path / "out"
    assert _dvr_render([scene, "--out", out, "--mode", "iso", "--iso", 0.3]) == 0
    assert seen == [("iso", 1, 0.3, 0.5, 3, {})] * 3  # one call per view
    np.testing.assert_array_equal(io.read_exr(out / "view_001.exr"), np.full((10, 12, 4), 0.5, np.float32))
    seen.clear()
    jit = _small_scene(tmp_path, render={"width": 12, "height": 10, "jitter_seed": 5})
    assert _dvr_render([jit, "--out", tmp_path / "out2", "--mode", "iso"]) == 0
    assert seen == [("iso", 3, None, 0.5, 3, {"jitter_seed": 5})]  # one call for all views
    with pytest.raises(SystemExit) as e:  # argparse: not one of the listed modes
        _dvr_render([scene, "--out", tmp_path / "out3", "--mode", "nope"])
    assert e.value.code == 2
    assert not (tmp_path / "out3").exists()


def test_dvr_render_real_mode_mip(tmp_path):
    scene = _small_scene(tmp_path)
    out = tmp_path / "out"
    assert _dvr_render([scene, "--out", out, "--mode", "mip", "--views", 1]) == 0
    img = io.read_exr(out / "view_000.exr")
    assert img.shape == (10, 12, 4) and np.all(np.isfinite(img))


def test_dvr_render_refuses_a_used_folder_and_overwrite_leaves_no_stale_views(tmp_path, capsys):
    """A second render into the same folder is refused; with --overwrite it replaces every
    view_NNN file, so fewer new views never sit beside old ones (a later --targets would
    mix two renders), and other files stay."""
    scene = _small_scene(tmp_path)
    out = tmp_path / "out"
    assert _dvr_render([scene, "--out", out]) == 0
    (out / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert len(before) == 7
    capsys.readouterr()
    assert _dvr_render([scene, "--out", out, "--views", 1, "--step", 0.8]) == 2
    err = capsys.readouterr().err
    assert "'--out'" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _dvr_render([scene, "--out", out, "--views", 1, "--step", 0.8, "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "view_000.exr", "view_000.png"]
    assert (out / "view_000.exr").read_bytes() != before["view_000.exr"]
    assert _dvr_render([scene, "--out", tmp_path / "afile.txt"]) == 0  # a new folder is fine
