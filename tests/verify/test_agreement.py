"""The Dr.Jit renderer against the independent JAX reference (``dvr.verify.gradcheck``).

Every case runs the whole table of ``dvr.verify.gradcheck.gradcheck``: images (float32, max
difference ≤ 5e-6 × max radiance), reverse gradients w.r.t. q, κ and voxels (mean
relative error ≤ 1e-4, max ≤ 1e-2 over entries ≥ 1e-3 of the largest, cosine ≥
0.99999), forward-mode JVPs vs ``jax.jvp`` (≤ 1e-4), and the reference's own float64
``jax.grad`` vs float64 central differences (≤ 1e-6; one-sided, ≤ 1e-5, where samples
sit exactly on TF knots). ``pytest -s`` prints the tables.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dvr
from dvr.verify.gradcheck import format_table, gradcheck

ROOT = Path(__file__).resolve().parents[2]


def _run(volume, tf, cams, fd_scheme="central", **settings):
    rows = gradcheck(volume, tf, cams, dvr.RenderSettings(**settings), fd_scheme=fd_scheme)
    print("\n" + format_table(rows))
    failed = [r.quantity for r in rows if not r.passed]
    assert not failed, f"checks failed: {failed}"


def _small():
    rng = np.random.default_rng(11)
    data = rng.random((7, 8, 9))
    v = dvr.Volume(data, spacing=(1.0, 0.8, 1.3), origin=(-2.0, 1.0, 0.5), value_range=(0.0, 1.0))
    R = 8
    tf = dvr.TransferFunction(rng.random((R, 3)), rng.random(R) * 0.6)
    return v, tf


def _edge_cases():
    v, tf = _small()
    c = v.center
    lo, hi = v.box_min, v.box_max
    yield "misses_and_grazing", v, tf, [
        # wide pinhole: corner rays miss; an orthographic view whose top rows graze the
        # y = hi face (view height chosen so the top pixel centres lie outside the box)
        dvr.Camera(tuple(c + [20, 4, 3]), tuple(c), width=12, height_px=10, fov=75),
        dvr.Camera(tuple(c + [0, 0, 30]), tuple(c), up=(0, 1, 0), width=10, height_px=10,
                   projection="orthographic", height=float(hi[1] - lo[1]) * 1.25),
    ], {}
    yield "camera_inside", v, tf, [dvr.Camera(tuple(c + 0.3), tuple(lo), width=10, height_px=8, fov=90)], {}
    tf_op = dvr.TransferFunction(tf.emission, tf.absorption * 40)
    yield "near_opaque", v, tf_op, [dvr.Camera(tuple(c + [20, 4, 3]), tuple(c), width=10, height_px=10, fov=40)], {}
    tf_thin = dvr.TransferFunction(tf.emission, tf.absorption * 1e-5)
    yield "kappa_to_zero", v, tf_thin, [dvr.Camera(tuple(c + [20, 4, 3]), tuple(c), width=10, height_px=10, fov=40)], {}
    # samples exactly on knots: see tests/march/test_adjoint.py for the geometry
    rng = np.random.default_rng(2)
    R = 6
    on = rng.integers(1, R - 1, size=(5, 4, 3)) / (R - 1)
    vo = dvr.Volume(on, spacing=(1, 1, 1), value_range=(0.0, 1.0))
    cam = dvr.Camera((1.5, 2.0, 8.0), (1.5, 2.0, 0.0), up=(0, 1, 0), width=3, height_px=4,
                     projection="orthographic", height=4.0)
    yield "samples_on_knots", vo, dvr.TransferFunction(rng.random((R, 3)), rng.random(R)), [cam], {"step": 1.0, "fd_scheme": "forward"}
    # a step that divides no ray segment, jitter (same offsets in both), early termination
    cams = [dvr.Camera(tuple(c + [20, 4, 3]), tuple(c), width=10, height_px=10, fov=40)]
    yield "step_not_dividing", v, tf, cams, {"step": 0.7321}
    yield "jitter_on", v, tf, cams, {"jitter_seed": 5}
    yield "early_termination", v, tf_op, cams, {"early_termination": 0.05}


EDGE = list(_edge_cases())


@pytest.mark.parametrize("name,volume,tf,cams,kw", EDGE, ids=[e[0] for e in EDGE])
def test_edge_cases(name, volume, tf, cams, kw):
    _run(volume, tf, cams, background=(0.1, 0.2, 0.3), **kw)


def _scene_cases():
    from dvr.io import load_scene

    for name in ("analytic", "ct_head", "ct_chest"):
        sc = load_scene(ROOT / "scenes" / f"{name}.toml")
        v = sc.volume
        pin = [c.with_size(24, 24) for c in sc.cameras[:2]]
        ortho = dvr.Camera(tuple(v.center + np.array([0.0, -2.0, 0.6]) * v.diagonal), tuple(v.center),
                           width=20, height_px=20, projection="orthographic", height=0.9 * v.diagonal)
        yield name, sc, pin + [ortho]


SCENES = [pytest.param(*s, marks=pytest.mark.long) if s[0] == "ct_chest" else s for s in _scene_cases()]


@pytest.mark.parametrize("name,scene,cams", SCENES, ids=["analytic", "ct_head", "ct_chest"])
def test_shipped_scenes_pinhole_and_orthographic(name, scene, cams):
    _run(scene.volume, scene.transfer, cams, step=scene.settings.step, background=(0.05, 0.1, 0.2))


def test_cli_exit_status(tmp_path, monkeypatch):
    import json

    import dvr.cli.gradcheck as gc
    from dvr.cli import main

    scene = str(ROOT / "scenes" / "analytic.toml")
    out = tmp_path / "rows.json"
    assert main(["gradcheck", scene, "--views", "1", "--width", "12", "--height", "12",
                 "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert {r["quantity"] for r in rows} >= {"image RGBA", "grad q", "grad kappa", "grad voxels"}
    assert all(r["passed"] for r in rows)
    # a failing row (as a renderer bug would produce) must give exit status 1
    real = gc.gradcheck

    def broken(*a, **k):
        rows = real(*a, **k)
        rows[0].passed = False
        return rows
    monkeypatch.setattr(gc, "gradcheck", broken)
    assert main(["gradcheck", scene, "--views", "1", "--width", "12", "--height", "12"]) == 1
