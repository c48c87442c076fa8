"""The fitting problem: sampled-value histogram, targets and arrays checked before any
work."""

from __future__ import annotations

import numpy as np
import pytest

from dvr.io import read_exr, write_exr
from fit import cli as fit_cli
from fit.problem import FitProblem
from fit.sampling import sample_histogram
from fit.targets import load_targets

R = 8


def test_histogram_counts_marcher_samples(problem):
    """Knot weights of the NumPy sample pass = Σ_rays ∂RGB/∂q_k / Δ at κ = 0 (T = 1, every
    sample counted with its hat weight and length δ ≈ Δ)."""
    from dvr.jax import DrjitRenderer

    r = DrjitRenderer(problem.volume, problem.cameras, R, problem.settings)
    _, Jq, _ = r.jacobian(np.full((R, 3), 1.0), np.zeros(R))
    path = Jq.sum(axis=0) / problem.step_length
    assert np.allclose(path, problem.knot_weight, rtol=0.03, atol=3.0)
    counts, edges, _ = sample_histogram(problem.volume, problem.rays, problem.step_length, bins=16)
    assert counts.sum() == problem.hist_counts.sum() and edges.shape == (17,)


def _targets(tmp_path, n=4, size=(24, 24), channels=4):
    d = tmp_path / "tg"
    d.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        write_exr(d / f"view_{i:03d}.exr", np.full(size + (channels,), 0.1, np.float32))
    return d


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if any rendering or sampling starts."""
    import fit.problem as fp

    def boom(*a, **k):
        raise AssertionError("work started before the targets were validated")

    monkeypatch.setattr(fp, "sample_histogram", boom)
    monkeypatch.setattr(fp, "render", boom)


def test_bad_targets_rejected_before_work(tmp_path, no_work, cli_args, scene_file):
    sp = scene_file
    out = tmp_path / "run"
    cases = []
    d = _targets(tmp_path, n=3)  # one view short
    cases.append((d, FileNotFoundError, "view_003.exr"))
    d = _targets(tmp_path / "b", n=5)  # one too many
    cases.append((d, ValueError, "exactly 4 target views"))
    d = _targets(tmp_path / "c", size=(20, 24))
    cases.append((d, ValueError, r"\(height, width\) = \(24, 24\)"))
    d = _targets(tmp_path / "d", channels=3)
    cases.append((d, ValueError, "RGBA"))
    d = _targets(tmp_path / "e")
    img = read_exr(d / "view_002.exr")
    img[5, 7, 1] = np.nan
    write_exr_nan = tmp_path / "e" / "tg" / "view_002.exr"
    _write_raw_exr(write_exr_nan, img)
    cases.append((d, ValueError, "NaN"))
    cases.append((tmp_path / "missing", FileNotFoundError, "existing directory"))
    for d, exc, msg in cases:
        with pytest.raises(exc, match=msg) as ei:
            fit_cli.run(cli_args(sp, out, targets=d))
        assert "load_targets()" in str(ei.value)
    assert not out.exists()


def _write_raw_exr(path, img):
    """write_exr refuses NaN; write one anyway with OpenEXR directly."""
    import OpenEXR

    ch = {c: np.ascontiguousarray(img[:, :, i]) for i, c in enumerate("RGBA")}
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 ch).write(str(path))


def test_bad_arrays_rejected(scene):
    good = np.zeros((4, 24, 24, 4), np.float32)
    with pytest.raises(ValueError, match="4 images"):
        FitProblem.from_scene(scene, targets=good[:3], knots=R)
    bad = good.copy()
    bad[1, 0, 0, 3] = np.inf
    with pytest.raises(ValueError, match="NaN/inf"):
        FitProblem.from_scene(scene, targets=bad, knots=R)
    with pytest.raises(ValueError, match="heldout"):
        FitProblem.from_scene(scene, targets=good, knots=R, heldout=4)
    tgt = load_targets  # noqa: F841 - public API is importable
