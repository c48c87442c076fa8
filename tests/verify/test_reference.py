"""Checks of the pure-JAX reference renderer ``dvr.verify.reference`` against closed forms,
finite differences and the NumPy helpers of ``dvr.camera``/``dvr.volume``/``dvr.transfer``.

float64 is enabled for each test of this module by an autouse fixture (every call passes
its dtype explicitly); other modules keep JAX's float32 default.
Run ``pytest -s tests/test_reference.py`` to see the achieved figures.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dvr.model import (  # noqa: E402  # noqa: E402
    Camera,
    TransferFunction,  # noqa: E402
    Volume,
    sample_trilinear_np,
)
from dvr.model import intersect_box as np_intersect_box
from dvr.verify import reference as ref  # noqa: E402


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


F64 = jnp.float64
F32 = jnp.float32

# An anisotropic, off-origin, non-cubic box so that x/y/z mix-ups show:
# shape (nz, ny, nx) = (4, 6, 8), spacing (0.5, 1.0, 2.0), origin (1, -2, 3):
#   x in [1, 1 + 8*0.5] = [1, 5]       (length 4)
#   y in [-2, -2 + 6*1.0] = [-2, 4]    (length 6)
#   z in [3, 3 + 4*2.0] = [3, 11]      (length 8)
SHAPE = (4, 6, 8)
SPACING = (0.5, 1.0, 2.0)
ORIGIN = (1.0, -2.0, 3.0)
BOX_MIN = np.array(ORIGIN)
BOX_MAX = BOX_MIN + np.array([8, 6, 4]) * np.array(SPACING)
CENTER = 0.5 * (BOX_MIN + BOX_MAX)  # (3, 1, 7)
LENGTHS = BOX_MAX - BOX_MIN  # (4, 6, 8)


def _const_tf(q, kappa, R=2):
    return np.tile(np.asarray(q, float), (R, 1)), np.full(R, float(kappa))


def _axis_rays(axis, n=5, sign=+1):
    """Parallel unit rays along +/- `axis` starting 3 units outside the box, spread over
    the interior of the other two axes (all hit the box through two opposite faces)."""
    rng = np.random.default_rng(axis)
    o = BOX_MIN + (0.1 + 0.8 * rng.random((n, 3))) * LENGTHS
    d = np.zeros((n, 3))
    d[:, axis] = sign
    o[:, axis] = (BOX_MIN[axis] - 3.0) if sign > 0 else (BOX_MAX[axis] + 3.0)
    return o, d


def _render(grid, q, k, o, d, step_length, dtype=F64, **kw):
    return np.asarray(ref.render_rays(grid, q, k, o, d, spacing=SPACING, origin=ORIGIN,
                                      step_length=step_length, dtype=dtype, **kw))


# ---------------------------------------------------------------------------------------
# closed forms for constant media
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_slab_transmittance_and_emission(axis):
    # Orthographic-style rays along one axis through two opposite faces: the path inside
    # is the box length along that axis, L = n_axis * sp_axis = (4, 6, 8)[axis].
    # Constant κ, q: T = exp(-κL), C = q(1 - exp(-κL))/κ; pixel = C + T·bg, A = 1 - T.
    L = LENGTHS[axis]
    kappa, q = 0.37, np.array([0.2, 0.5, 1.3])
    bg = np.array([0.1, 0.2, 0.3])
    grid = np.full(SHAPE, 0.4)
    qk, kk = _const_tf(q, kappa, R=3)
    for sign in (+1, -1):
        o, d = _axis_rays(axis, sign=sign)
        out = _render(grid, qk, kk, o, d, 0.25, background=bg)
        T = math.exp(-kappa * L)
        C = q * (1 - T) / kappa
        errT = np.max(np.abs((1 - out[:, 3]) - T)) / T
        errC = np.max(np.abs(out[:, :3] - (C + T * bg)) / (C + T * bg))
        print(f"axis {axis} sign {sign:+d}: L={L}, rel err T {errT:.2e}, RGB {errC:.2e}")
        assert errT < 1e-6 and errC < 1e-6


def test_constant_slab_zero_absorption_gives_qL():
    # κ = 0 everywhere: T = 1 and C = q·L exactly (w → δ), L = 6 along y.
    q = np.array([0.3, 0.0, 2.0])
    qk, kk = _const_tf(q, 0.0)
    o, d = _axis_rays(1)
    out = _render(np.full(SHAPE, 0.7), qk, kk, o, d, 0.4)
    err = np.max(np.abs(out[:, :3] - q * 6.0))
    print(f"kappa=0: max |C - qL| = {err:.2e}, alpha max {np.abs(out[:, 3]).max():.1e}")
    assert err < 1e-12 and np.all(out[:, 3] == 0)


def test_orthographic_camera_through_face():
    # Camera on the -x side looking +x: orthographic rays parallel to x, the view height
    # 2 (< box extent in y and z) so every ray enters the face x = 1 and exits x = 5 (L=4).
    # Non-square image; the Volume/TransferFunction/Camera path of render().
    vol = Volume(np.full(SHAPE, 3.0, np.float32), SPACING, ORIGIN, value_range=(3.0, 4.0))
    tf = TransferFunction.constant([0.5, 1.0, 0.25], 0.8)
    cam = Camera(eye=(-4.0, 1.0, 7.0), target=(3.0, 1.0, 7.0), up=(0, 0, 1), width=5, height_px=3,
                 projection="orthographic", height=2.0)
    img = ref.render(vol, tf, cam, step=0.3, dtype=F64)  # Δ = 0.15, 4/0.15 not an integer
    T = math.exp(-0.8 * 4.0)
    assert img.shape == (3, 5, 4) and img.dtype == np.float64
    err = max(np.abs(1 - img[..., 3] - T).max() / T,
              np.abs(img[..., :3] - np.array([0.5, 1.0, 0.25]) * (1 - T) / 0.8).max())
    print(f"orthographic through face: rel err {err:.2e}")
    assert err < 1e-6


def test_empty_volume_and_misses_give_background():
    bg = (0.25, 0.5, 0.75)
    qk, kk = _const_tf([0, 0, 0], 0.0)
    o, d = _axis_rays(2, n=4)
    out = _render(np.full(SHAPE, 0.5), qk, kk, o, d, 0.5, background=bg)
    assert np.array_equal(out[:, :3], np.tile(bg, (4, 1))) and np.all(out[:, 3] == 0)
    # Rays that miss a strongly absorbing, emitting box: passing beside it, pointing away
    # from it, and parallel to a face outside its slab (zero direction components).
    qk, kk = _const_tf([5, 5, 5], 10.0)
    o = np.array([[-10.0, 1.0, 7.0], [3.0, 1.0, 20.0], [3.0, 10.0, 7.0], [0.0, 1.0, 7.0],
                  [3.0, 1.0, 7.0]])
    d = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0],
                  [0.0, 0.0, 1.0]])
    out = _render(np.full(SHAPE, 0.5), qk, kk, o, d, 0.5, background=bg)
    print("miss rows:", out[:4].tolist(), "inside row alpha:", out[4, 3])
    assert np.array_equal(out[:4, :3], np.tile(bg, (4, 1))) and np.all(out[:4, 3] == 0)
    assert out[4, 3] > 0.99  # the last ray starts inside the box: not a miss
    # float32 too
    out32 = _render(np.full(SHAPE, 0.5), qk, kk, o, d, 0.5, background=bg, dtype=F32)
    assert out32.dtype == np.float32
    assert np.array_equal(out32[:4, :3], np.tile(np.float32(bg), (4, 1))) and np.all(out32[:4, 3] == 0)


def test_camera_inside_box():
    # Pinhole eye inside the box: t_start = 0 and L = distance from the eye to the exit
    # (the slab t_far of each ray, computed independently with NumPy).
    vol = Volume(np.full(SHAPE, 1.0, np.float32), SPACING, ORIGIN, value_range=(1.0, 2.0))
    kappa, q = 0.3, np.array([1.0, 0.5, 0.1])
    tf = TransferFunction.constant(q, kappa)
    cam = Camera(eye=(2.0, 0.5, 6.0), target=(4.0, 2.0, 9.0), up=(0, 0, 1), width=6, height_px=4,
                 projection="pinhole", fov=100.0)
    img = ref.render(vol, tf, cam, step=0.37, dtype=F64, background=(0.2, 0.2, 0.2))
    o, d = cam.rays()
    _, t_far = np_intersect_box(o, d, vol.box_min, vol.box_max)
    T = np.exp(-kappa * t_far).reshape(4, 6)
    C = q * (1 - T[..., None]) / kappa + T[..., None] * 0.2
    err = max(np.abs(1 - img[..., 3] - T).max() / T.min(), np.abs(img[..., :3] - C).max() / C.min())
    print(f"camera inside: L in [{t_far.min():.3f}, {t_far.max():.3f}], rel err {err:.2e}")
    assert err < 1e-6


def test_step_placement_and_jitter_constant_medium():
    # L = 8 along z; Δ = 0.3 does not divide 8 (26 full steps + one of 0.2), and jittered
    # first steps of (1 - ξ)Δ: for a constant medium all give the closed form exactly.
    kappa, q = 0.21, np.array([0.7, 0.1, 0.4])
    qk, kk = _const_tf(q, kappa)
    o, d = _axis_rays(2, n=16)
    T = math.exp(-kappa * 8.0)
    C = q * (1 - T) / kappa
    xi = np.random.default_rng(5).random(16).astype(np.float32)
    xi[0] = 0.0
    for step in (0.3, 0.5, 7.0, 9.5):  # 9.5 > L: a single shortened step
        plain = _render(np.full(SHAPE, 0.2), qk, kk, o, d, step)
        jit = _render(np.full(SHAPE, 0.2), qk, kk, o, d, step, jitter=xi)
        e1 = max(np.abs(1 - plain[:, 3] - T).max() / T, np.abs(plain[:, :3] - C).max() / C.min())
        e2 = np.abs(jit - plain).max()
        print(f"step {step}: closed-form rel err {e1:.2e}, jitter vs plain {e2:.2e}")
        assert e1 < 1e-6 and e2 < 1e-12


def test_linear_field_midpoint_exact_and_axis_order():
    # s varies along x only: s[z, y, i] = (i + 1)/(nx + 1); κ(s) = 2s (R = 2), q = 0.
    # Along x, trilinear s is linear in the interior and constant in the outer half voxels;
    # with Δ a divisor of the half-voxel breakpoints the midpoint rule is exact, so
    # τ = ∫κ dt in closed form. Along y at fixed x, s is constant: τ = κ(s(x))·6.
    nz, ny, nx = SHAPE
    s_vox = (np.arange(nx) + 1.0) / (nx + 1)
    grid = np.broadcast_to(s_vox[None, None, :], SHAPE).copy()
    qk = np.zeros((2, 3))
    kk = np.array([0.0, 2.0])
    sx = SPACING[0]
    # ∫ over x ∈ [1, 5]: half voxel at each end with the edge value, linear between centres.
    tau_x = 2 * (0.5 * sx * s_vox[0] + 0.5 * sx * s_vox[-1] + sx * (nx - 1) * 0.5 * (s_vox[0] + s_vox[-1]))
    o, d = _axis_rays(0, n=3)
    out = _render(grid, qk, kk, o, d, sx / 4)
    e1 = np.abs(-np.log(1 - out[:, 3]) - tau_x).max() / tau_x
    o, d = _axis_rays(1, n=6)
    out = _render(grid, qk, kk, o, d, 0.3)
    s_at = np.interp((o[:, 0] - ORIGIN[0]) / sx - 0.5, np.arange(nx), s_vox)
    tau_y = 2 * s_at * LENGTHS[1]
    e2 = np.abs(-np.log(1 - out[:, 3]) - tau_y).max() / tau_y.min()
    print(f"linear field: tau along x rel err {e1:.2e}, along y {e2:.2e}")
    assert e1 < 1e-10 and e2 < 1e-10


def test_sampling_and_tf_against_numpy_helpers():
    rng = np.random.default_rng(1)
    for shape in [SHAPE, (1, 5, 3)]:
        vol = Volume(rng.random(shape).astype(np.float32), SPACING, ORIGIN)
        g = vol.normalized().astype(np.float64)
        p = vol.box_min - 1 + (vol.box_max - vol.box_min + 2) * rng.random((200, 3))
        a = np.asarray(ref.sample_trilinear(jnp.asarray(g, F64), jnp.asarray(p, F64), ORIGIN, SPACING))
        err = np.abs(a - sample_trilinear_np(g, vol, p)).max()
        print(f"trilinear {shape}: max abs diff {err:.1e}")
        assert err < 1e-12
    tf = TransferFunction(rng.random((7, 3)), rng.random(7))
    s = np.concatenate([rng.random(100), np.linspace(0, 1, 7), [-0.5, 1.5]])
    q, k = ref.transfer_lookup(jnp.asarray(s, F64), jnp.asarray(tf.emission, F64), jnp.asarray(tf.absorption, F64))
    err = max(np.abs(np.asarray(k) - tf.absorption_at(s)).max(), np.abs(np.asarray(q) - tf.emission_at(s)).max())
    print(f"transfer lookup: max abs diff {err:.1e}")
    assert err < 1e-12


def test_phi_series_and_gradient_finite():
    x = jnp.asarray([0.0, 1e-8, 5e-4, 9.99e-4, 1e-3, 1.0, 50.0], F64)
    exact = np.where(np.asarray(x) > 0, -np.expm1(-np.asarray(x)) / np.where(np.asarray(x) > 0, np.asarray(x), 1), 1.0)
    err = np.abs(np.asarray(ref.phi(x)) - exact).max()
    dphi = np.asarray(jax.vmap(jax.grad(ref.phi))(x))
    print(f"phi: max abs err vs exact {err:.1e}; phi'(0) = {dphi[0]}")
    assert err < 1e-13 and np.all(np.isfinite(dphi)) and abs(dphi[0] + 0.5) < 1e-15


# ---------------------------------------------------------------------------------------
# derivatives
# ---------------------------------------------------------------------------------------
def _grad_problem():
    rng = np.random.default_rng(3)
    grid = 0.05 + 0.9 * rng.random(SHAPE)
    R = 5
    qk = 0.2 + rng.random((R, 3))
    kk = 0.1 + 0.6 * rng.random(R)
    cam = Camera(eye=(12.0, 9.0, 14.0), target=tuple(CENTER), up=(0, 0, 1), width=5, height_px=4,
                 projection="pinhole", fov=40.0)
    o, d = ref.camera_rays(cam, F64)
    wts = rng.standard_normal((20, 4))
    bg = jnp.asarray([0.3, 0.1, 0.2], F64)

    def loss(g, q, k):
        out = ref.render_rays(g, q, k, o, d, spacing=SPACING, origin=ORIGIN, step_length=0.35,
                              background=bg, dtype=F64)
        return jnp.sum(out * wts)

    return loss, jnp.asarray(grid, F64), jnp.asarray(qk, F64), jnp.asarray(kk, F64)


def test_grad_vs_central_differences_float64():
    loss, g, q, k = _grad_problem()
    gg, gq, gk = jax.grad(loss, argnums=(0, 1, 2))(g, q, k)
    f = jax.jit(loss)
    eps = np.finfo(np.float64).eps
    args = [g, q, k]
    grads = [gg, gq, gk]
    # voxels: the six with the largest |gradient| plus two random ones
    flat = np.abs(np.asarray(gg)).ravel()
    vox = list(np.argsort(flat)[-6:]) + [7, 100]
    checks = [(0, np.unravel_index(i, SHAPE)) for i in vox]
    checks += [(1, np.unravel_index(i, q.shape)) for i in range(q.size)]
    checks += [(2, (i,)) for i in range(k.shape[0])]
    scale_g = {a: float(np.abs(np.asarray(grads[a])).max()) for a in range(3)}
    L0 = abs(float(f(*args)))
    # Two step sizes: h = sqrt(eps)·scale (as usual; its rounding noise ~ |L|·eps/h is
    # ~1e-7 absolute here, so 1e-5 relative is the honest bound) and the optimal
    # h = eps^(1/3)·scale for central differences (truncation ~ h², rounding ~ eps/h).
    results = {}
    for name, hrel, tol in (("sqrt(eps)", math.sqrt(eps), 1e-5), ("eps^(1/3)", eps ** (1 / 3), 1e-6)):
        worst = {0: 0.0, 1: 0.0, 2: 0.0}
        for a, idx in checks:
            x0 = float(args[a][idx])
            h = hrel * max(abs(x0), 1.0)
            plus = list(args)
            minus = list(args)
            plus[a] = args[a].at[idx].add(h)
            minus[a] = args[a].at[idx].add(-h)
            fd = (float(f(*plus)) - float(f(*minus))) / (2 * h)
            ad = float(grads[a][idx])
            # relative to the component, floored at 1e-3 of the largest gradient of that kind
            rel = abs(ad - fd) / max(abs(fd), 1e-3 * scale_g[a])
            worst[a] = max(worst[a], rel)
        results[name] = (worst, tol)
        print("grad vs central differences (h = %s, |L| = %.3g), max rel err: voxels %.2e, "
              "emission %.2e, absorption %.2e (tol %.0e)" % (name, L0, worst[0], worst[1], worst[2], tol))
    for worst, tol in results.values():
        assert max(worst.values()) < tol


def test_jvp_matches_grad_dot():
    loss, g, q, k = _grad_problem()
    rng = np.random.default_rng(11)
    v = [jnp.asarray(rng.standard_normal(a.shape), F64) for a in (g, q, k)]
    _, dirder = jax.jvp(loss, (g, q, k), tuple(v))
    grads = jax.grad(loss, argnums=(0, 1, 2))(g, q, k)
    dot = sum(float(jnp.sum(gr * vv)) for gr, vv in zip(grads, v))
    rel = abs(float(dirder) - dot) / abs(dot)
    print(f"jvp {float(dirder):.12g} vs grad·v {dot:.12g}: rel {rel:.2e}")
    assert rel < 1e-12


def test_float32_gradient_close_to_float64():
    # Many steps in a dense medium: the float32 absorption gradient (through the stored
    # per-step transmittances) stays close to float64.
    rng = np.random.default_rng(4)
    grid = rng.random(SHAPE)
    qk = rng.random((4, 3))
    kk = 0.5 + rng.random(4)
    o, d = _axis_rays(2, n=8)

    def loss(k, dt):
        out = ref.render_rays(grid, qk, k, o, d, spacing=SPACING, origin=ORIGIN, step_length=0.02,
                              background=(0.5, 0.5, 0.5), dtype=dt)
        return jnp.sum(out[:, :3]) + jnp.sum(out[:, 3])

    g64 = np.asarray(jax.grad(loss)(jnp.asarray(kk, F64), F64))
    g32 = np.asarray(jax.grad(loss)(jnp.asarray(kk, F32), F32))
    rel = np.abs(g32 - g64).max() / np.abs(g64).max()
    print(f"float32 vs float64 absorption gradient (400 steps): max rel {rel:.2e}")
    assert g32.dtype == np.float32 and rel < 1e-4


def test_chunked_equals_unchunked_and_grad():
    loss_problem = _grad_problem()
    _, g, q, k = loss_problem
    rng = np.random.default_rng(8)
    o = CENTER + rng.standard_normal((37, 3)) * 2 + np.array([0, 0, 12.0])
    d = CENTER - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)

    def run(chunk, kk):
        return ref.render_rays(g, q, kk, o, d, spacing=SPACING, origin=ORIGIN, step_length=0.4,
                               dtype=F64, chunk_size=chunk)

    a, b = np.asarray(run(10**6, k)), np.asarray(run(8, k))
    ga = np.asarray(jax.grad(lambda kk: run(10**6, kk).sum())(k))
    gb = np.asarray(jax.grad(lambda kk: run(8, kk).sum())(k))
    err = max(np.abs(a - b).max(), np.abs(ga - gb).max())
    print(f"chunked (8 rays, padded) vs one chunk: {err:.1e}")
    assert err < 1e-13


# ---------------------------------------------------------------------------------------
# cameras
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("projection", ["pinhole", "orthographic"])
def test_camera_rays_match_camera_class(projection):
    cam = Camera(eye=(7.0, -3.0, 4.5), target=(0.5, 1.0, -0.2), up=(0.1, 0.2, 1.0), width=7, height_px=4,
                 projection=projection, fov=52.0, height=3.3)
    o_np, d_np = cam.rays()
    o64, d64 = (np.asarray(a) for a in ref.camera_rays(cam, F64))
    o32, d32 = (np.asarray(a) for a in ref.camera_rays(cam, F32))
    e64 = max(np.abs(o64 - o_np).max(), np.abs(d64 - d_np).max())
    scale = max(1.0, np.abs(o_np).max())
    e32 = max(np.abs(o32 - o_np).max() / scale, np.abs(d32 - d_np).max())
    print(f"{projection}: float64 max diff {e64:.1e}, float32 {e32:.1e}")
    assert o32.dtype == np.float32 and o64.shape == (28, 3)
    assert e64 < 1e-12 and e32 < 1e-6
    # row 0 is the top: the first ray points/sits higher along up' than the last
    up2 = cam.frame[2]
    assert (d64[0] @ up2 if projection == "pinhole" else o64[0] @ up2) > \
           (d64[-1] @ up2 if projection == "pinhole" else o64[-1] @ up2)


# ---------------------------------------------------------------------------------------
# early termination
# ---------------------------------------------------------------------------------------
def test_early_termination():
    # Constant medium along z (L = 8), κ = 1, Δ = 0.5: T after n steps is e^{-n/2}; with
    # ε = 0.05 the first step with T < ε is n = 6 (e^{-3} = 0.0498), so T_end = e^{-3}.
    qk, kk = _const_tf([1.0, 2.0, 0.5], 1.0)
    o, d = _axis_rays(2, n=4)
    bg = np.array([0.3, 0.6, 0.9])
    eps_t = 0.05
    full = _render(np.full(SHAPE, 0.5), qk, kk, o, d, 0.5, background=bg)
    et = _render(np.full(SHAPE, 0.5), qk, kk, o, d, 0.5, background=bg, early_termination=eps_t)
    e_stop = np.abs((1 - et[:, 3]) - math.exp(-3.0)).max()
    print(f"ET constant: T_end {1 - et[0, 3]:.6f} vs e^-3 {math.exp(-3):.6f} ({e_stop:.1e}); "
          f"|image diff| {np.abs(et - full).max():.3e} <= eps*(q/kappa+bg) = {eps_t * 2.9:.3e}")
    assert e_stop < 1e-12
    assert np.all(np.abs(et - full)[:, 3] <= eps_t)
    assert np.all(np.abs(et - full)[:, :3] <= eps_t * (np.array([1.0, 2.0, 0.5]) + bg))

    # Random medium, pinhole: dropped part ≤ T_stop·max(C_rest, bg) with
    # C_rest ≤ max q / min κ; rays whose full T_end ≥ ε are unchanged.
    rng = np.random.default_rng(9)
    grid = rng.random(SHAPE)
    qk = rng.random((6, 3))
    kk = 0.5 + rng.random(6)
    cam = Camera(eye=(12.0, 9.0, 14.0), target=tuple(CENTER), width=8, height_px=8, fov=45.0)
    o, d = ref.camera_rays(cam, F64)
    eps_t = 0.02
    full = _render(grid, qk, kk, o, d, 0.2, background=bg)
    et = _render(grid, qk, kk, o, d, 0.2, background=bg, early_termination=eps_t)
    diff = np.abs(et - full)
    bound = eps_t * max(qk.max() / kk.min(), bg.max())
    stopped = (1 - full[:, 3]) < eps_t
    print(f"ET random: {stopped.sum()} of {len(stopped)} rays stop; max diff rgb {diff[:, :3].max():.3e} "
          f"(bound {bound:.3e}), alpha {diff[:, 3].max():.3e} (bound {eps_t})")
    assert stopped.sum() > 0
    assert diff[:, 3].max() <= eps_t and diff[:, :3].max() <= bound
    assert np.all(diff[~stopped] == 0)
    assert np.all((1 - et[stopped, 3]) < eps_t)
    assert np.all((1 - et[stopped, 3]) >= (1 - full[stopped, 3]))


def test_render_float32_close_to_float64():
    rng = np.random.default_rng(2)
    vol = Volume(rng.random(SHAPE).astype(np.float32), SPACING, ORIGIN)
    tf = TransferFunction(rng.random((8, 3)), rng.random(8))
    cam = Camera(eye=(12.0, 9.0, 14.0), target=tuple(CENTER), width=6, height_px=6, fov=45.0)
    xi = np.random.default_rng(0).random(36).astype(np.float32)
    a = ref.render(vol, tf, cam, step=0.4, dtype=F32, jitter=xi)
    b = ref.render(vol, tf, cam, step=0.4, dtype=F64, jitter=xi)
    err = np.abs(a - b).max() / np.abs(b).max()
    print(f"float32 vs float64 image: max rel {err:.2e}")
    assert a.dtype == np.float32 and b.dtype == np.float64 and err < 1e-5
