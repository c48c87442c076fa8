"""Fixtures of the fitting tests: a tiny synthetic scene (24³ Gaussian-blob volume, 4 views
of 24², a skin-and-bone TF on R = 8 knots, 2 held-out views) that keeps every fit test
well under a minute."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from dvr.io import scene_from_dict
from fit import cli as fit_cli
from fit.problem import FitProblem

R = 8

SCENE = {
    "volume": {"analytic": "gaussian_blobs", "shape": [24, 24, 24], "range": [0.0, 1.0]},
    "transfer": {
        "points": [0.0, 0.1, 0.3, 0.45, 0.6, 1.0],
        "absorption": [0.0, 0.0, 0.08, 0.0, 0.4, 0.6],
        "emission": [[0, 0, 0], [0, 0, 0], [0.08, 0.06, 0.04], [0, 0, 0], [0.4, 0.38, 0.35],
                     [0.6, 0.6, 0.58]],
        "knots": R,
    },
    "render": {"width": 24, "height": 24, "step": 0.5},
    "views": {"kind": "orbit", "count": 4, "distance": 1.3, "elevation": 20.0},
}


def write_scene(tmp_path) -> Path:
    import tomli_w

    p = tmp_path / "tiny.toml"
    p.write_bytes(tomli_w.dumps(SCENE).encode())
    return p


@pytest.fixture(scope="session")
def scene():
    return scene_from_dict(SCENE)


@pytest.fixture(scope="session")
def problem(scene):
    return FitProblem.from_scene(scene, knots=R, heldout=2)


@pytest.fixture(scope="session")
def exact_problem(scene):
    return FitProblem.from_scene(scene, knots=R, heldout=2, smoothness=0.0)


@pytest.fixture
def scene_file(tmp_path) -> Path:
    """The tiny scene written as a TOML file."""
    return write_scene(tmp_path)


@pytest.fixture
def tf_err():
    """``tf_err(result, problem)``: the TF errors of a fit, weighted by the visible path
    length under the truth (``FitProblem.tf_error``)."""
    def err(res, problem):
        return problem.tf_error(res.tf)
    return err


@pytest.fixture
def cli_args():
    """``cli_args(scene_path, out, **flags)``: parsed ``dvr fit`` arguments (R knots, no
    progress bar); ``flag=True`` is a bare switch."""
    def args(scene_path, out, **kw):
        p = argparse.ArgumentParser()
        fit_cli.add_arguments(p)
        argv = [str(scene_path), "--out", str(out), "--knots", str(R), "--no-progress"]
        for k, v in kw.items():
            flag = "--" + k.replace("_", "-")
            argv += [flag] if v is True else [flag, str(v)]
        return p.parse_args(argv)
    return args
