"""Analytic checks of ``dvr.render`` (the Dr.Jit marcher, float32) against the closed forms
of ``docs/theory.md``, plus camera conventions and error messages.

Closed forms for a constant medium (κ, q constant along a ray segment of length L, with
background b): T = e^{−κL}, RGB = q·(1 − e^{−κL})/κ + T·b (q·L + b when κ = 0),
A = 1 − T. Each step integrates its constant segment exactly (theory §5.4), so these hold
for any step length, any step count that does not divide L, and any jitter.
"""

from __future__ import annotations

import numpy as np
import pytest

import dvr
from dvr.model import intersect_box, sample_trilinear_np

# A slab: 4 × 5 × 5 voxels (x, y, z) of spacing (0.5, 0.7, 1.3): the box is
# [0, 2] × [0, 3.5] × [0, 6.5].
SPACING = (0.5, 0.7, 1.3)
SHAPE_ZYX = (5, 5, 4)
BOX_MAX = np.array([4 * 0.5, 5 * 0.7, 5 * 1.3])
Q = np.array([0.5, 1.0, 2.0])
KAPPA = 0.3


def _const_volume(shape=SHAPE_ZYX, spacing=SPACING):
    # A constant volume maps every voxel to s = 0; the constant TF makes s irrelevant.
    return dvr.Volume(np.zeros(shape, dtype=np.float32), spacing=spacing, value_range=(0.0, 1.0))


def _ortho_down_z(width=4, height=4, view=1.0, gap=0.75):
    """Orthographic camera above the +z face looking down −z (up = +y), centred on the box.

    Its rays start at z = 6.5 + gap with direction (0, 0, −1) and their x, y offsets lie
    within ±view/2 of the box centre (1, 1.75), inside the face, so every ray enters the box
    through the top face z = 6.5 at t_near = gap and leaves through the bottom face z = 0 at
    t_far = gap + 6.5: the path length inside the box is L = nz·sz = 5 · 1.3 = 6.5."""
    c = BOX_MAX / 2
    return dvr.Camera((c[0], c[1], BOX_MAX[2] + gap), (c[0], c[1], 0.0), (0.0, 1.0, 0.0),
                      width=width, height_px=height, projection="orthographic", height=view)


L_SLAB = 5 * 1.3


def test_constant_kappa_slab_transmittance():
    img = dvr.render(_const_volume(), dvr.TransferFunction.constant(0.0, KAPPA), _ortho_down_z())
    T = 1.0 - img[..., 3].astype(np.float64)
    np.testing.assert_allclose(T, np.exp(-KAPPA * L_SLAB), rtol=0, atol=1e-6)
    assert np.all(img[..., :3] == 0.0)


def test_constant_q_kappa_slab_emission():
    img = dvr.render(_const_volume(), dvr.TransferFunction.constant(Q, KAPPA), _ortho_down_z())
    expected = Q * (1 - np.exp(-KAPPA * L_SLAB)) / KAPPA
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(expected, img[..., :3].shape), rtol=1e-5)


def test_zero_kappa_gives_qL():
    img = dvr.render(_const_volume(), dvr.TransferFunction.constant(Q, 0.0), _ortho_down_z())
    assert np.all(img[..., 3] == 0.0)  # T = Π e^{−0·δ} = 1 exactly
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(Q * L_SLAB, img[..., :3].shape), rtol=1e-5)


def _skin_bone_tf(R=8):
    s = np.linspace(0, 1, R)
    k = np.where(s > 0.1, 0.2 + 2 * s, 0.0)
    q = np.outer(k, [1.0, 0.8, 0.6])
    return dvr.TransferFunction(q, k)


def _wide_camera(volume, width=12, height=10, fov=40.0, eye_offset=(1.5, -2.0, 1.0)):
    c = volume.center
    eye = c + np.asarray(eye_offset) * volume.diagonal
    return dvr.Camera(tuple(eye), tuple(c), (0.0, 0.0, 1.0), width=width, height_px=height, fov=fov)


def test_empty_volume_gives_background_exactly():
    bg = (0.2, 0.4, 0.6)
    vol = dvr.Volume(np.zeros(SHAPE_ZYX, np.float32), spacing=SPACING, value_range=(0.0, 1.0))
    tf = _skin_bone_tf()  # zero κ and q at s = 0
    img = dvr.render(vol, tf, _wide_camera(vol, fov=30.0), background=bg)
    assert np.all(img[..., :3] == np.asarray(bg, dtype=np.float32))
    assert np.all(img[..., 3] == 0.0)


def test_missing_rays_give_background_exactly():
    bg = (0.25, 0.5, 0.75)
    rng = np.random.default_rng(1)
    vol = dvr.Volume(rng.random(SHAPE_ZYX), spacing=SPACING, value_range=(0.0, 1.0))
    cam = _wide_camera(vol, width=16, height=12, fov=30.0, eye_offset=(0.9, -1.2, 0.6))
    img = dvr.render(vol, _skin_bone_tf(), cam, background=bg)
    o, d = cam.rays()
    tn, tf = intersect_box(o, d, vol.box_min, vol.box_max)
    miss = ~(tf > np.maximum(tn, 0.0))
    miss = miss.reshape(cam.height_px, cam.width)
    assert 10 < miss.sum() < miss.size - 10  # both kinds are present
    assert np.all(img[miss][:, :3] == np.asarray(bg, dtype=np.float32))
    assert np.all(img[miss][:, 3] == 0.0)
    assert np.mean(img[~miss][:, 3] > 0.01) > 0.9


def test_camera_inside_box():
    vol = _const_volume()
    eye = (1.1, 2.3, 0.9)  # inside [0, 2] × [0, 3.5] × [0, 6.5]
    cam = dvr.Camera(eye, (0.3, 0.1, 5.0), (0.0, 0.0, 1.0), width=9, height_px=7, fov=100.0)
    img = dvr.render(vol, dvr.TransferFunction.constant(Q, KAPPA), cam)
    o, d = cam.rays()
    tn, tf = intersect_box(o, d, vol.box_min, vol.box_max)
    assert np.all(tn < 0) and np.all(tf > 0)
    # t_start = max(t_near, 0) = 0: the segment starts at the eye, L = t_far (distance to exit).
    L = tf.reshape(cam.height_px, cam.width)
    T = np.exp(-KAPPA * L)
    np.testing.assert_allclose(1.0 - img[..., 3].astype(np.float64), T, rtol=0, atol=1e-6)
    np.testing.assert_allclose(img[..., :3], Q * ((1 - T) / KAPPA)[..., None], rtol=1e-5)


@pytest.mark.parametrize("step", [0.37, 1.7])
def test_step_not_dividing_L_is_exact_for_constant_media(step):
    # Δ = step · 0.5: L/Δ = 35.1 or 7.6 steps, the last one shortened to end at the exit.
    assert abs(L_SLAB / (step * 0.5) - round(L_SLAB / (step * 0.5))) > 0.05
    img = dvr.render(_const_volume(), dvr.TransferFunction.constant(Q, KAPPA), _ortho_down_z(),
                     step=step)
    T = np.exp(-KAPPA * L_SLAB)
    np.testing.assert_allclose(1.0 - img[..., 3].astype(np.float64), T, rtol=0, atol=1e-6)
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(Q * (1 - T) / KAPPA, img[..., :3].shape),
                               rtol=1e-5)


def _smooth_volume(n=12, spacing=(1.0, 1.1, 0.9)):
    # A smooth field: a Gaussian blob off-centre plus a gentle ramp, s in [0, 1].
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n) for _ in range(3)), indexing="ij")
    v = np.exp(-((x - 0.2) ** 2 + (y + 0.1) ** 2 + (z - 0.15) ** 2) / 0.3) + 0.1 * (x + 1)
    return dvr.Volume(v, spacing=spacing, value_range=(0.0, float(v.max())))


def test_jitter_exact_for_constant_media_and_reproducible():
    tf = dvr.TransferFunction.constant(Q, KAPPA)
    img = dvr.render(_const_volume(), tf, _ortho_down_z(), jitter_seed=3)
    T = np.exp(-KAPPA * L_SLAB)
    np.testing.assert_allclose(1.0 - img[..., 3].astype(np.float64), T, rtol=0, atol=1e-6)
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(Q * (1 - T) / KAPPA, img[..., :3].shape),
                               rtol=1e-5)
    # On a non-constant scene jitter changes the image, reproducibly by seed.
    vol = _smooth_volume()
    tfs = dvr.TransferFunction(np.outer(np.linspace(0, 1, 4), [1.0, 0.5, 0.2]), np.linspace(0, 0.8, 4))
    cam = _wide_camera(vol, width=8, height=8, fov=30.0)
    a = dvr.render(vol, tfs, cam, step=0.9, jitter_seed=11)
    b = dvr.render(vol, tfs, cam, step=0.9, jitter_seed=11)
    c = dvr.render(vol, tfs, cam, step=0.9, jitter_seed=12)
    d = dvr.render(vol, tfs, cam, step=0.9)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, d)
    assert np.max(np.abs(a - d)) < 0.05  # jitter only moves the samples within a step


def test_early_termination_stops_and_bounds_the_change():
    eps, kappa, bg = 0.01, 2.0, (0.3, 0.3, 0.3)
    tf = dvr.TransferFunction.constant(Q, kappa)
    step = 0.5  # Δ = 0.25: each step multiplies T by e^{−0.5}
    full = dvr.render(_const_volume(), tf, _ortho_down_z(), step=step, background=bg)
    ert = dvr.render(_const_volume(), tf, _ortho_down_z(), step=step, background=bg,
                     early_termination=eps)
    T_full = 1.0 - full[..., 3].astype(np.float64)
    T_ert = 1.0 - ert[..., 3].astype(np.float64)
    assert np.all(T_full < 1e-5)  # e^{−13}
    # Stopped after the first step with T < ε: ε·e^{−κΔ} <= T_end < ε, alpha >= 1 − ε.
    assert np.all(ert[..., 3] >= 1 - eps)
    assert np.all(T_ert < eps) and np.all(T_ert >= eps * np.exp(-kappa * 0.25) * (1 - 1e-5))
    # The dropped rest: T_stop·(C_rest + T_rest·b) replaced by T_stop·b, so the change is at
    # most ε · max(q/κ, b) per channel.
    rest = np.maximum(Q / kappa, np.asarray(bg))
    assert np.all(np.abs(ert[..., :3] - full[..., :3]) <= eps * rest + 1e-6)
    assert np.max(np.abs(ert[..., :3] - full[..., :3])) > 1e-4  # it did change: it stopped


def test_step_halving_converges_with_order_two(capsys):
    # Midpoint rule on a smooth field (Gaussian blob, linear TF so that κ(s) and q(s) have
    # no kinks): the error against a very fine step falls like Δ².
    vol = _smooth_volume(n=16)
    tf = dvr.TransferFunction(np.array([[0.0, 0.0, 0.0], [2.0, 1.2, 0.6]]), np.array([0.0, 0.6]))
    cam = _wide_camera(vol, width=16, height=16, fov=25.0, eye_offset=(1.2, -1.5, 0.7))
    ref = dvr.render(vol, tf, cam, step=0.01).astype(np.float64)
    steps = [1.6, 0.8, 0.4, 0.2]
    errs = [np.sqrt(np.mean((dvr.render(vol, tf, cam, step=s) - ref) ** 2)) for s in steps]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    fit = np.polyfit(np.log(steps), np.log(errs), 1)[0]  # err ∝ Δ^fit
    with capsys.disabled():
        print(f"\n  step-halving RMS errors {['%.3g' % e for e in errs]}, orders "
              f"{['%.2f' % o for o in orders]}, fitted order {fit:.2f}")
    assert fit > 1.7
    assert np.all(orders > 1.5)


def test_trilinear_sampling_matches_numpy_line_integral():
    # κ = 0 and q(s) = (s, 2s, 3s) (linear, R = 2): RGB = (1, 2, 3)·∫ s(x(t)) dt over the
    # ray's segment, a line integral of the trilinear field, here by numpy quadrature with
    # sample_trilinear_np. Then κ(s) = k1·s, q = 0: 1 − A = exp(−k1 ∫ s dt).
    rng = np.random.default_rng(5)
    vol = dvr.Volume(rng.random((5, 6, 7)), spacing=(0.8, 1.1, 1.3), value_range=(0.0, 1.0))
    cam = _wide_camera(vol, width=5, height=4, fov=35.0, eye_offset=(0.9, 0.6, -0.8))
    o, d = cam.rays()
    tn, tf_ = intersect_box(o, d, vol.box_min, vol.box_max)
    ts = np.maximum(tn, 0.0)
    hit = tf_ > ts
    assert hit.sum() >= 10
    grid = vol.normalized().astype(np.float64)
    n = 20000
    u = (np.arange(n) + 0.5) / n
    integral = np.zeros(len(o))
    for i in np.nonzero(hit)[0]:
        t = ts[i] + u * (tf_[i] - ts[i])
        integral[i] = sample_trilinear_np(grid, vol, o[i] + t[:, None] * d[i]).mean() * (tf_[i] - ts[i])
    integral = integral.reshape(cam.height_px, cam.width)
    tf_q = dvr.TransferFunction(np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]), np.zeros(2))
    img = dvr.render(vol, tf_q, cam, step=0.01)
    np.testing.assert_allclose(img[..., :3], integral[..., None] * [1.0, 2.0, 3.0], rtol=2e-5, atol=1e-5)
    k1 = 0.4
    img = dvr.render(vol, dvr.TransferFunction(np.zeros((2, 3)), np.array([0.0, k1])), cam, step=0.01)
    np.testing.assert_allclose(1.0 - img[..., 3].astype(np.float64), np.exp(-k1 * integral),
                               rtol=0, atol=2e-5)


def test_camera_convention_blob_in_expected_quadrant():
    # A bright blob in the +x, +y, +z corner of an 8³ volume, seen by a camera on the +z
    # side looking down −z with up = +y:
    #   forward = (0, 0, −1); right = forward × up = (0,0,−1) × (0,1,0) = (1, 0, 0) = +x;
    #   up' = right × forward = (1,0,0) × (0,0,−1) = (0, 1, 0) = +y.
    # Pixel x = (2(c+½)/W − 1)·h·W/H grows with the column c along right = +x, and
    # y = (1 − 2(r+½)/H)·h shrinks with the row r (row 0 at the top) along up' = +y. So +x is
    # the right half of the image and +y the top half: the blob is in the top-right
    # quadrant, image[:H/2, W/2:]; +z (towards the camera) does not move it.
    data = np.zeros((8, 8, 8), np.float32)
    data[5:8, 5:8, 5:8] = 1.0  # [z, y, x]
    vol = dvr.Volume(data, value_range=(0.0, 1.0))
    tf = dvr.TransferFunction(np.array([[0.0] * 3, [1.0] * 3]), np.array([0.0, 1.0]))
    c = vol.center
    for cam in (dvr.Camera((c[0], c[1], 30.0), tuple(c), (0, 1, 0), width=16, height_px=16, fov=30.0),
                dvr.Camera((c[0], c[1], 30.0), tuple(c), (0, 1, 0), width=16, height_px=16,
                           projection="orthographic", height=10.0)):
        a = dvr.render(vol, tf, cam)[..., 3]
        quadrants = {"top-left": a[:8, :8].sum(), "top-right": a[:8, 8:].sum(),
                     "bottom-left": a[8:, :8].sum(), "bottom-right": a[8:, 8:].sum()}
        assert quadrants["top-right"] > 0.5
        assert max(v for k, v in quadrants.items() if k != "top-right") < 1e-3 * quadrants["top-right"] + 0.05


# -- error messages ----------------------------------------------------------------------
@pytest.mark.parametrize("make, func, param", [
    (lambda: dvr.Volume(np.zeros((4, 4))), "Volume", "data"),                       # wrong rank
    (lambda: dvr.Volume(np.full((2, 2, 2), np.nan)), "Volume", "data"),             # NaN voxels
    (lambda: dvr.Volume(np.zeros((2, 2, 2)), spacing=(1.0, 0.0, 1.0)), "Volume", "spacing"),
    (lambda: dvr.Volume(np.zeros((2, 2, 2)), spacing=(1.0, -2.0, 1.0)), "Volume", "spacing"),
    (lambda: dvr.TransferFunction(np.ones((3, 3)), np.array([0.1, -0.2, 0.3])),
     "TransferFunction", "absorption"),                                              # negative κ
    (lambda: dvr.TransferFunction(-np.ones((3, 3)), np.ones(3)), "TransferFunction", "emission"),
    (lambda: dvr.TransferFunction(np.ones((3, 3)), np.array([0.1, np.nan, 0.3])),
     "TransferFunction", "absorption"),                                              # NaN κ
    (lambda: dvr.TransferFunction(np.full((2, 3), np.nan), np.ones(2)), "TransferFunction", "emission"),
    (lambda: dvr.TransferFunction(np.ones((1, 3)), np.ones(1)), "TransferFunction", "absorption"),
    (lambda: dvr.Camera((0, 0, 5), (0, 0, 0), (0, 1, 0), width=0, height_px=8), "Camera", "width"),
    (lambda: dvr.Camera((0, 0, 5), (0, 0, 0), (0, 1, 0), width=8, height_px=0), "Camera", "height_px"),
])
def test_bad_inputs_raise_value_error_naming_function_and_parameter(make, func, param):
    with pytest.raises(ValueError) as e:
        make()
    msg = str(e.value)
    assert msg.startswith(f"{func}()") and f"'{param}'" in msg and "valid:" in msg, msg


def test_zero_size_image_in_render_raises():
    vol = _const_volume()
    with pytest.raises(ValueError, match=r"Camera\(\).*'width'"):
        dvr.render(vol, dvr.TransferFunction.constant(Q, KAPPA), _ortho_down_z().with_size(0, 4))
