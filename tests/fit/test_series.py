"""A volume series fitted with one transfer function: the analytic series
(``dvr.analytic.blob_series``), series scenes (``paths``, ``glob``, ``blob_series``; views
per volume), and the fit problem whose views each see their own volume (residuals,
histograms, held-out views, the fit itself recovering the TF)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dvr.analytic import analytic_field, blob_series
from dvr.io import load_scene, save_scene, scene_from_dict
from dvr.render import render
from fit import cli as fit_cli
from fit.driver import fit
from fit.model import DrjitModel
from fit.problem import FitProblem

from conftest import R, SCENE

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


def series_doc(steps: int = 3, count: int = 2) -> dict:
    """The tiny scene of ``conftest.py`` as a series: ``steps`` blob_series volumes of
    20³, ``count`` orbit views of 20² of each."""
    return {"volume": {"analytic": "blob_series", "steps": steps, "shape": [20, 20, 20],
                       "range": [0.0, 1.0]},
            "transfer": SCENE["transfer"],
            "render": {"width": 20, "height": 20, "step": 0.5},
            "views": {"kind": "orbit", "count": count, "distance": 1.3, "elevation": 20.0}}


def series_scene(**kw):
    return scene_from_dict(series_doc(**kw))


# -- the analytic series -------------------------------------------------------------------
def test_blob_series_moves_and_grows():
    f = blob_series(3, (24, 24, 24))
    assert len(f) == 3 and all(a.shape == (24, 24, 24) and a.dtype == np.float32 for a in f)
    dense = [int((a > 0.5).sum()) for a in f]
    assert dense[0] < dense[1] < dense[2]  # the dense blobs swell
    assert all(0 <= a.min() and a.max() < 0.85 for a in f)
    # at t = 0 it is gaussian_blobs of the rows' start; at t = 1 the blob has moved by v
    # and its sigma has grown by 1 + g
    row = [0.1, -0.2, 0.0, 0.5, 0.25, 0.0, 0.2, 1.0, 0.8]
    a0, a1 = blob_series(2, (16, 12, 10), [row])
    assert np.array_equal(a0, analytic_field("gaussian_blobs", (16, 12, 10), blobs=[[0.1, -0.2, 0.0, 0.2, 0.8]]))
    assert np.allclose(a1, analytic_field("gaussian_blobs", (16, 12, 10), blobs=[[0.6, 0.05, 0.0, 0.4, 0.8]]),
                       atol=1e-7)
    assert len(blob_series(1, (8, 8, 8))) == 1
    for bad_kw in ({"steps": 0}, {"steps": 2.5}, {"blobs": [[0, 0, 0, 1]]},
                   {"blobs": [[0, 0, 0, 0, 0, 0, -0.1, 0, 1]]}):
        with pytest.raises(ValueError, match="blob_series"):
            blob_series(**{"steps": 2, **bad_kw})


# -- series scenes ---------------------------------------------------------------------------
def test_series_scene_views_belong_to_volumes():
    sc = series_scene()
    assert sc.is_series and len(sc.volumes) == 3 and sc.volume is sc.volumes[0]
    assert sc.camera_volumes == [0, 0, 1, 1, 2, 2]
    assert sc.cameras[0] == sc.cameras[2] == sc.cameras[4]  # the same orbit of every step
    assert len({v.value_range for v in sc.volumes}) == 1
    doc = series_doc()
    doc["views"]["volumes"] = [2]
    doc["camera"] = [{"eye": [40.0, 0.0, 10.0], "volume": 1}]
    sc2 = scene_from_dict(doc)
    assert sc2.camera_volumes == [1, 2, 2]
    imgs = sc.render()
    # a view renders in its own volume: view 2 is view 0's camera in volume 1
    assert not np.allclose(imgs[0], imgs[2])
    assert np.array_equal(imgs[2], render(sc.volumes[1], sc.transfer, sc.cameras[2], sc.settings))
    assert np.array_equal(sc.render_view(4), imgs[4])
    assert np.array_equal(sc.render(cameras=sc.cameras[:1], volumes=[2])[0], imgs[4])


def test_series_scene_errors():
    cases = [
        ({"camera": [{"eye": [40.0, 0.0, 0.0], "volume": 3}]}, r"\[\[camera\]\]\[0\]\.volume"),
        ({"views": dict(series_doc()["views"], volumes=[5])}, r"\[views\]\.volumes\[0\]"),
        ({"views": dict(series_doc()["views"], volumes="some")}, r"\[views\]\.volumes"),
        ({"volume": {"analytic": "gaussian_blobs", "steps": 3}}, r"\[volume\]\.steps"),
        ({"volume": {"analytic": "blob_series", "blobs": [[0, 0, 0, 0.1, 1]]}}, r"\[volume\]\.blobs"),
        ({"volume": {"analytic": "blob_series", "steps": 0}}, r"\[volume\]\.steps"),
    ]
    for patch, pattern in cases:
        doc = dict(series_doc(), **patch)
        with pytest.raises(ValueError, match=pattern):
            scene_from_dict(doc)


def test_series_from_files(tmp_path):
    fields = blob_series(3, (12, 10, 8))
    for j, a in enumerate(fields):
        np.save(tmp_path / f"v_{j:02d}.npy", a)
    base = {"transfer": SCENE["transfer"], "render": {"width": 8, "height": 8},
            "views": {"count": 1}}
    sc = scene_from_dict(dict(base, volume={"glob": "v_*.npy", "range": [0.0, 1.0]}), tmp_path)
    assert len(sc.volumes) == 3 and sc.camera_volumes == [0, 1, 2]
    for v, a in zip(sc.volumes, fields):
        assert np.array_equal(v.data, a) and v.value_range == (0.0, 1.0)
    sc = scene_from_dict(dict(base, volume={"paths": ["v_02.npy", "v_00.npy"], "range": [0, 1]}),
                         tmp_path)
    assert np.array_equal(sc.volumes[0].data, fields[2])
    # a series needs one value range, files that exist, and one box
    with pytest.raises(ValueError, match=r"\[volume\]\.range"):
        scene_from_dict(dict(base, volume={"glob": "v_*.npy"}), tmp_path)
    with pytest.raises(FileNotFoundError, match=r"\[volume\]\.glob"):
        scene_from_dict(dict(base, volume={"glob": "w_*.npy", "range": [0, 1]}), tmp_path)
    with pytest.raises(FileNotFoundError, match=r"\[volume\]\.paths\[1\]"):
        scene_from_dict(dict(base, volume={"paths": ["v_00.npy", "nope.npy"], "range": [0, 1]}), tmp_path)
    np.save(tmp_path / "v_99.npy", blob_series(1, (12, 10, 9))[0])
    with pytest.raises(ValueError, match="share one box"):
        scene_from_dict(dict(base, volume={"glob": "v_*.npy", "range": [0, 1]}), tmp_path)
    # written back (a glob as its files) and read again: the same series and views
    sc = scene_from_dict(dict(base, volume={"paths": ["v_00.npy", "v_01.npy"], "range": [0, 1]},
                              camera=[{"eye": [30.0, 5.0, 4.0], "volume": 1}]), tmp_path)
    save_scene(sc, tmp_path / "out" / "again.toml")
    back = load_scene(tmp_path / "out" / "again.toml")
    assert back.camera_volumes == sc.camera_volumes == [1, 0, 1]
    assert all(np.array_equal(a.data, b.data) for a, b in zip(back.volumes, sc.volumes))


def test_shipped_series_scene():
    sc = load_scene(ROOT / "scenes" / "series.toml")
    assert len(sc.volumes) == 4 and len(sc.cameras) == 16
    assert sc.camera_volumes == [v for v in range(4) for _ in range(4)]
    assert sc.transfer is not None


# -- the fit problem -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def series_problem():
    return FitProblem.from_scene(series_scene(), knots=R, heldout=2, smoothness=0.0)


def test_series_problem_views_see_their_volumes(series_problem):
    p = series_problem
    sc = series_scene()
    assert p.is_series and p.view_volumes == [0, 0, 1, 1, 2, 2] and p.heldout_volumes == [0, 1]
    assert np.array_equal(p.targets, np.stack(sc.render()))
    # residuals at the truth vanish only when every view is rendered in its own volume
    y = p.params.y_of(p.tf_to_z(p.true_tf))
    r = DrjitModel(p, p.tf_to_z(p.true_tf)).raw_residuals(y)
    wrong = FitProblem(p.volume, p.cameras, p.targets, knots=R, smoothness=0.0)
    r_wrong = DrjitModel(wrong, wrong.tf_to_z(p.true_tf)).raw_residuals(wrong.params.y_of(wrong.tf_to_z(p.true_tf)))
    assert np.abs(r).max() < 1e-4 < 1e-2 < np.abs(r_wrong).max()
    # the histograms: every view's rays sampled in its own volume
    per_volume = [FitProblem(p.volumes[v], [c for c, w in zip(p.cameras, p.view_volumes) if w == v],
                             p.targets[[i for i, w in enumerate(p.view_volumes) if w == v]],
                             knots=R, smoothness=0.0) for v in range(3)]
    assert np.allclose(p.knot_weight, sum(q.knot_weight for q in per_volume))
    assert np.allclose(p.hist_counts, sum(q.hist_counts for q in per_volume))
    vis = p.visibility()[0]
    assert np.allclose(vis, sum(q.visibility(p.true_tf)[0] for q in per_volume), rtol=1e-5, atol=1e-6)
    assert not np.allclose(p.knot_weight, wrong.knot_weight)
    # held-out views render in their volumes
    ho = p.render_views(p.true_tf, p.heldout)
    assert np.array_equal(ho[1], render(p.volumes[1], p.true_tf, p.heldout[1], p.settings))


def test_series_problem_checks_its_volumes(series_problem):
    p = series_problem
    other = blob_series(1, (21, 20, 20))[0]
    from dvr.model import Volume

    with pytest.raises(ValueError, match="volumes"):
        FitProblem(p.volume, p.cameras, p.targets, volumes=[p.volume, Volume(other, value_range=(0, 1))],
                   view_volumes=[0, 1, 0, 1, 0, 1])
    with pytest.raises(ValueError, match="view_volumes"):
        FitProblem(p.volume, p.cameras, p.targets, volumes=p.volumes)
    with pytest.raises(ValueError, match="view_volumes"):
        FitProblem(p.volume, p.cameras, p.targets, volumes=p.volumes, view_volumes=[0, 1, 2])
    with pytest.raises(ValueError, match="lm_jax"):
        fit(p, "lm_jax", max_steps=1, progress=False)


def test_one_tf_fitted_to_a_series(tmp_path, cli_args):
    """LM without a prior recovers the TF from the series' views, and the run folder
    reports the held-out views of their own volumes (``dvr fit`` on a series scene)."""
    import tomli_w

    doc = series_doc()
    sp = tmp_path / "series.toml"
    sp.write_bytes(tomli_w.dumps(doc).encode())
    rc = fit_cli.run(cli_args(sp, tmp_path / "run", smoothness=0, heldout=2, no_images=True))
    assert rc == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["problem"]["volumes"] == 3 and m["problem"]["views"] == 6
    assert m["tf_error"]["kappa"] < 1e-3 and m["tf_error"]["q"] < 1e-3, m["tf_error"]
    assert m["heldout"]["psnr"] > 70
    assert max(h for _, h in m["trace"]) > 70  # the driver's held-out trace: own volumes too
