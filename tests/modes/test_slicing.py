"""Checks of the object-order renderers ``dvr.modes.slicing`` (2D and 3D texture slicing) and
``dvr.modes.splatting`` against the EA ray caster.

Method: an analytic smooth scene (a Gaussian blob, 24³ voxels, zero emission at s = 0)
at orthographic views. At an axis-aligned view both slicers sample exactly the ray
caster's points (same opacity correction, same over operator): equal to float32
round-off. At oblique views the error against EA at step 1/16 must fall as the slices
get finer; splatting reconstructs a Gaussian-blurred, pre-classified field, so its error
is measured against a fine-grid EA image of the same analytic blob and must fall as the
grid (and with it the footprints) gets finer. The 2D slicer's documented artifact — the
stack switching axis at 45° — shows as a jump between 44.5° and 45.5° that the ray caster
does not have. Run ``pytest -s`` to see the figures.
"""

import time

import numpy as np
import pytest

import dvr
from dvr.analytic import blob_transfer, blob_volume, ortho_view
from dvr.modes import render_mode
from dvr.modes.slicing import render_slices_2d, stack_axis


def rmse(a, b) -> float:
    """RMS difference of the RGB channels of two images."""
    return float(np.sqrt(np.mean((np.asarray(a)[..., :3] - np.asarray(b)[..., :3]) ** 2)))


@pytest.fixture(scope="module")
def blob():
    return blob_volume(24), blob_transfer()


def test_axis_aligned_views_reproduce_the_ray_caster(blob):
    vol, tf = blob
    cam = ortho_view(vol, azimuth=-90, elevation=0, size=16)  # looking along +y
    assert stack_axis(cam) == 1
    ea = render_mode("ea", vol, tf, cam, step=1.0)[0]
    s2 = render_mode("slice2d", vol, tf, cam, step=1.0)[0]
    s3 = render_mode("slice3d", vol, tf, cam, step=1.0)[0]
    e2, e3 = np.abs(s2 - ea).max(), np.abs(s3 - ea).max()
    print(f"axis-aligned view, step 1: |slice2d − EA| {e2:.1e}, |slice3d − EA| {e3:.1e}")
    assert e2 < 1e-5 and e3 < 1e-5


@pytest.mark.parametrize("azimuth", [-70.0, -20.0])
def test_slicing_converges_to_the_ray_caster(blob, azimuth):
    vol, tf = blob
    cam = ortho_view(vol, azimuth=azimuth, elevation=10, size=32)
    ref = render_mode("ea", vol, tf, cam, step=1 / 16)[0]
    steps = (1.0, 0.5, 0.25, 0.125)
    for mode in ("slice2d", "slice3d"):
        errs, secs = [], []
        for s in steps:
            t = time.perf_counter()
            errs.append(rmse(render_mode(mode, vol, tf, cam, step=s)[0], ref))
            secs.append(time.perf_counter() - t)
        print(f"{mode} azimuth {azimuth}: step {steps} RMSE "
              f"{['%.2e' % e for e in errs]} seconds {['%.3f' % t for t in secs]}")
        assert all(errs[i + 1] < errs[i] for i in range(len(errs) - 1))
        assert errs[-1] < 0.1 * errs[0]
    ea = [rmse(render_mode("ea", vol, tf, cam, step=s)[0], ref) for s in steps]
    print(f"  (ray caster at the same steps: {['%.2e' % e for e in ea]})")


def test_2d_slicing_jumps_at_45_degrees(blob):
    """Between azimuth 44.95° and 45.05° the stack switches from the x to the y axis: the
    sample positions jump, so the 2D-sliced image changes much more than the ray-cast one
    (whose change is the 0.1° rotation itself); and the error grows towards 45°, where the
    samples along a ray are √2 slice spacings apart."""
    vol, tf = blob
    a, b = (ortho_view(vol, azimuth=az, elevation=0, size=32) for az in (44.95, 45.05))
    assert stack_axis(a) != stack_axis(b)
    d_slice = rmse(render_mode("slice2d", vol, tf, a, step=1.0)[0],
                   render_mode("slice2d", vol, tf, b, step=1.0)[0])
    d_ea = rmse(render_mode("ea", vol, tf, a, step=0.25)[0],
                render_mode("ea", vol, tf, b, step=0.25)[0])
    ref = render_mode("ea", vol, tf, a, step=1 / 16)[0]
    e45 = rmse(render_mode("slice2d", vol, tf, a, step=1.0)[0], ref)
    e0 = rmse(render_mode("slice2d", vol, tf, ortho_view(vol, azimuth=5, elevation=0, size=32),
                          step=1.0)[0],
              render_mode("ea", vol, tf, ortho_view(vol, azimuth=5, elevation=0, size=32),
                          step=1 / 16)[0])
    print(f"44.95° → 45.05°: slice2d images differ by {d_slice:.2e}, EA by {d_ea:.2e}; "
          f"slice2d error at 44.95° {e45:.2e}, at 5° {e0:.2e}")
    assert d_slice > 3 * d_ea
    assert e45 > 1.3 * e0


def test_forced_axis_and_errors(blob):
    vol, tf = blob
    cam = ortho_view(vol, azimuth=-30, elevation=0, size=8)
    a = render_slices_2d(vol, tf, cam, axis="y")
    b = render_slices_2d(vol, tf, cam, axis=1)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="parameter 'axis'"):
        render_slices_2d(vol, tf, cam, axis="w")
    with pytest.raises(ValueError, match="parameter 'sigma'"):
        render_mode("splat", vol, tf, cam, sigma=0.1)


def test_splatting_converges_as_the_grid_is_refined():
    tf = blob_transfer()
    fine = blob_volume(96)
    cam = ortho_view(fine, azimuth=-70, elevation=10, size=32)
    ref = render_mode("ea", fine, tf, cam, step=0.25)[0]
    errs, ea_errs, secs = [], [], []
    for n in (12, 24, 48):
        vol = blob_volume(n)
        t = time.perf_counter()
        errs.append(rmse(render_mode("splat", vol, tf, cam)[0], ref))
        secs.append(time.perf_counter() - t)
        ea_errs.append(rmse(render_mode("ea", vol, tf, cam, step=0.25)[0], ref))
    print(f"splatting, grids 12³/24³/48³ vs EA on 96³: RMSE {['%.2e' % e for e in errs]} "
          f"seconds {['%.2f' % t for t in secs]}; EA on the same grids "
          f"{['%.2e' % e for e in ea_errs]}")
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.2 * errs[0]


def test_splat_kernels_are_a_partition_of_unity():
    """A constant volume (κ, q constant) seen along an axis: away from the box's edges the
    summed footprints reproduce the slab exactly, α = 1 − e^{−κL}."""
    vol = dvr.Volume(np.ones((10, 10, 10), np.float32), value_range=(0.0, 2.0))
    tf = dvr.TransferFunction.constant((0.1, 0.1, 0.1), 0.05)
    cam = dvr.Camera((5.0, -20.0, 5.0), (5.0, 5.0, 5.0), width=10, height_px=10,
                     projection="orthographic", height=10.0)
    img = render_mode("splat", vol, tf, cam)[0]
    expect = 1 - np.exp(-0.05 * 10)
    err = np.abs(img[3:7, 3:7, 3] - expect).max()
    print(f"constant volume: splat α {img[5, 5, 3]:.6f} vs 1 − e^(−κL) = {expect:.6f} "
          f"(max error {err:.1e} on the central pixels)")
    assert err < 2e-3
