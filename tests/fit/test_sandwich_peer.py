"""The target renderer's bias in the error bars (``fit.sandwich.peer_images``).

Method: a small fit of VTK screenshots (the fuel, 4 views of 32², ``samples = "vtk"``, the
``"points"`` box) — the partner images are VTK's screenshots of the training views at the
fit's knots, in the residuals' ray order (checked pixel by pixel against
``render_vtk(screenshot=True)``);
they exist only when the fit models VTK (not with dvr's midpoint samples, not in the cells
box, not without VTK); and the error bars grow by the bias they imply (the posterior's
``step_bias`` part is > 0 and each σ is at least the sandwich spread).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("vtk")

from dvr import RenderSettings, TransferFunction  # noqa: E402
from dvr.io import load_scene  # noqa: E402
from dvr.verify.vtk import render_vtk, screenshot_vtk  # noqa: E402
from fit.driver import fit  # noqa: E402
from fit.problem import FitProblem  # noqa: E402
from fit.sandwich import peer_images  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BG = (0.32, 0.34, 0.43)


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    sc = load_scene(ROOT / "scenes" / "fuel.toml")
    vol = sc.volume.with_box("points")
    cams = [c.with_size(32, 32) for c in sc.cameras[:5]]
    shots = tmp_path_factory.mktemp("shots")
    screenshot_vtk(vol, sc.transfer, cams, shots, sample_distance=0.5, background=BG)
    sc.volume, sc.volumes, sc.cameras, sc.camera_volumes, sc.camera_images = vol, None, cams, None, None
    sc.width = sc.height = 32
    sc.settings = RenderSettings(step=0.5, background=BG, samples="vtk")
    p = FitProblem.from_scene(sc, targets=shots, knots=12, heldout=1)
    return p


def test_partner_images_are_vtk_renders_of_the_training_rays(problem):
    rng = np.random.default_rng(0)
    q, k = rng.random((12, 3)) * 0.3, rng.random(12) * 0.4
    got = peer_images(problem, q, k)
    assert got.shape == (int(problem.hit.sum()), 4)
    full = np.concatenate([im.reshape(-1, 4) for im in render_vtk(
        problem.volume, TransferFunction(q, k), problem.cameras, sample_distance=0.5, background=BG,
        screenshot=True)])
    np.testing.assert_array_equal(got, full[np.nonzero(problem.hit)[0]])
    assert np.isnan(got[:, 3]).all()  # a screenshot has no alpha


def test_only_when_the_fit_models_vtk(problem, monkeypatch):
    import dataclasses

    import dvr.verify.vtk as V
    from dvr.io import VTKMissing

    q, k = np.full((12, 3), 0.1), np.full(12, 0.2)
    mid = dataclasses.replace(problem, settings=problem.settings.with_(samples="midpoints"))
    assert peer_images(mid, q, k) is None
    c = problem.volume.with_box("cells")
    cells = dataclasses.replace(problem, volume=c, volumes=[c])
    assert peer_images(cells, q, k) is None

    def missing(*a, **kw):
        raise VTKMissing("render_vtk(): VTK is not installed")

    monkeypatch.setattr(V, "render_vtk", missing)
    assert peer_images(problem, q, k) is None


def test_error_bars_include_the_renderer_bias(problem):
    res = fit(problem, "lm", progress=False, max_steps=40)
    u = res.uncertainty
    assert u["method"] == "model_error"
    assert np.any(u["step_bias_absorption"] > 0) and np.any(u["step_bias_emission"] > 0)
    ok = np.isfinite(u["absorption"])
    assert np.all(u["absorption"][ok] >= u["spread_absorption"][ok] * (1 - 1e-12))
