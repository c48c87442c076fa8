"""Bad inputs of the Python API that the red team found (issue 23): each is refused with
one message naming the function and the parameter, instead of a wrong image, a NaN
image, a silently truncated value or a traceback from deep inside."""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

import dvr
from dvr.analytic import blob_transfer, blob_volume, ortho_view
from refusals import refused  # tests/refusals.py


@pytest.fixture(scope="module")
def setup():
    vol = blob_volume(8)
    return vol, blob_transfer(4), dvr.Rays.from_cameras([ortho_view(vol)], vol)


def test_render_rays_refuses_negative_nan_and_complex_knots(setup):
    vol, tf, rays = setup
    k, q = tf.absorption, tf.emission
    m = refused("render_rays(): parameter 'absorption'",
                 lambda: dvr.render_rays(vol, q, -k - 1.0, rays))
    assert "the smallest is -1" in m
    refused("render_rays(): parameter 'emission'", lambda: dvr.render_rays(vol, -q, k, rays))
    refused("parameter 'emission'", lambda: dvr.render_rays(vol, q * np.nan, k, rays))
    refused("parameter 'absorption'", lambda: dvr.render_rays(vol, q, k + np.inf, rays))
    m = refused("parameter 'emission'", lambda: dvr.render_rays(vol, q + 1j, k, rays))
    assert "complex" in m
    m = refused("TransferFunction(): parameter 'emission'", lambda: dvr.TransferFunction(q + 0j, k))
    assert "real" in m


def test_render_rays_refuses_a_nan_grid_and_takes_a_numpy_one(setup):
    vol, tf, rays = setup
    n = vol.data.size
    refused("parameter 'grid'", lambda: dvr.render_rays(vol, tf.emission, tf.absorption, rays,
                                                         grid=np.full(n, np.nan)))
    refused("parameter 'grid'", lambda: dvr.render_rays(
        vol, tf.emission, tf.absorption, rays, grid=dr.llvm.ad.Float(np.full(n, np.nan))))
    refused("parameter 'grid'", lambda: dvr.render_rays(vol, tf.emission, tf.absorption, rays,
                                                         grid="s"))
    # a NumPy grid is the volume's grid: the same image as the default
    a = dvr.march.rgba_numpy(dvr.render_rays(vol, tf.emission, tf.absorption, rays))
    b = dvr.march.rgba_numpy(dvr.render_rays(vol, tf.emission, tf.absorption, rays,
                                             grid=vol.normalized()))
    assert np.array_equal(a, b) and a[:, 3].max() > 0.05


def test_rays_from_cameras_refuses_what_is_not_a_camera_list(setup):
    vol, _, _ = setup
    m = refused("Rays.from_cameras(): parameter 'cameras'", lambda: dvr.Rays.from_cameras(np.zeros(3), vol))
    assert "entry 0 is a float64" in m
    refused("parameter 'cameras'", lambda: dvr.Rays.from_cameras([], vol))
    refused("parameter 'volume'", lambda: dvr.Rays.from_cameras([ortho_view(vol)], "vol"))


def test_fit_problem_from_a_path_names_the_scene_parameter():
    from fit.problem import FitProblem

    refused("FitProblem.from_scene(): parameter 'scene'", lambda: FitProblem.from_scene("x.toml"), TypeError)


def test_a_step_below_1e_308_is_refused_not_overflowing():
    s = dvr.RenderSettings(step=1e-300)
    for step_length in (1e-310, 0.0, 5e-324):
        m = refused("render(): parameter 'step'", lambda: s.check_steps(40.0, step_length))
        assert "more than 1e308" in m
    m = refused("parameter 'step'", lambda: dvr.RenderSettings(step=1e-3).check_steps(40.0, 1e-9))
    assert "40,000,000,001 steps" in m and "use a step >= 40 " in m
    assert dvr.RenderSettings(step=0.5).check_steps(10.0, 0.5) == 21
