"""Pure-JAX reference renderer: an independent implementation of ``docs/theory.md``.

This module re-implements, in ``jax.numpy`` only, everything the quadrature needs: ray
generation (section 4), slab intersection (5.1-5.2), step placement (5.3), trilinear
sampling of the s grid (2), the piecewise-linear transfer function (3), front-to-back
compositing with the exact per-step integral (5.4), early termination (5.5) and the pixel
formula (5.6). Derivatives (section 6) are *not* hand-coded here: they come from JAX
automatic differentiation (``jax.grad`` / ``jax.jvp``) of the forward quadrature, so they
are an independent check of the Dr.Jit path-replay adjoint.

Units: lengths (``spacing``, ``origin``, ``step_length``, camera positions, ``t``) are
world units; κ (``absorption``) is per world unit; q (``emission``) is radiance per world
unit; RGB output is radiance, alpha is dimensionless.

Memory: rays are processed in chunks (``lax.map`` over chunks, each chunk a ``vmap`` over
rays of a ``lax.scan`` over steps). The step body and the chunk body are wrapped in
``jax.checkpoint``, so reverse mode stores only the small per-step carry ``(C, T, alive)``
of one chunk at a time (plus the chunk inputs); the float32 gradient uses the stored
transmittances instead of dividing them back out, which keeps ∂/∂κ accurate.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

__all__ = [
    "camera_rays",
    "intersect_box",
    "sample_trilinear",
    "transfer_lookup",
    "phi",
    "render_rays",
    "render",
    "default_max_steps",
]

#: Below this κδ the series of φ is used (``docs/theory.md`` 5.4).
SERIES_THRESHOLD = 1e-3
#: Rays per chunk (bounds memory of reverse mode: chunk·max_steps·5 floats).
DEFAULT_CHUNK = 16384


def _check_dtype(dtype):
    dt = jnp.dtype(dtype)
    if not jnp.issubdtype(dt, jnp.floating):
        raise ValueError(f"dvr.reference: dtype got {dt}; valid: float32 or float64")
    if dt == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dvr.reference: dtype float64 needs jax.config.update('jax_enable_x64', True)")
    return dt


# ---------------------------------------------------------------------------------------
# Section 4: cameras and rays
# ---------------------------------------------------------------------------------------
def _normalize(v):
    return v / jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True))


def camera_rays(camera, dtype=jnp.float32):
    """Ray origins and unit directions of a `dvr.camera.Camera` (theory section 4).

    ``forward = normalize(target − eye)``, ``right = normalize(forward × up)``,
    ``up' = right × forward``. Pixel (column c, row r) of a W×H image, row 0 at the top:
    ``x = (2(c + ½)/W − 1)·h·W/H``, ``y = (1 − 2(r + ½)/H)·h`` with ``h = tan(fov/2)``
    (pinhole, ``fov`` in degrees, vertical) or ``h = height/2`` (orthographic, ``height``
    in world units).

    - pinhole: ``origin = eye``, ``direction = normalize(forward + x·right + y·up')``;
    - orthographic: ``origin = eye + x·right + y·up'``, ``direction = forward``.

    Returns:
        ``(origins, directions)``, each ``(H·W, 3)`` of ``dtype`` in world units (x, y, z),
        enumerated row-major (``index = r·W + c``).
    """
    dt = _check_dtype(dtype)
    eye = jnp.asarray(camera.eye, dt)
    target = jnp.asarray(camera.target, dt)
    up = jnp.asarray(camera.up, dt)
    fwd = _normalize(target - eye)
    right = _normalize(jnp.cross(fwd, up))
    upv = jnp.cross(right, fwd)
    W, H = int(camera.width), int(camera.height_px)
    if camera.projection == "pinhole":
        h = jnp.tan(jnp.asarray(camera.fov, dt) * (jnp.pi / 180) / 2)
    elif camera.projection == "orthographic":
        h = jnp.asarray(camera.height, dt) / 2
    else:
        raise ValueError(f"camera_rays(): projection got {camera.projection!r}; valid: 'pinhole' or 'orthographic'")
    c = jnp.arange(W, dtype=dt) + 0.5
    r = jnp.arange(H, dtype=dt) + 0.5
    x = (2 * c / W - 1) * h * (W / H)  # (W,)
    y = (1 - 2 * r / H) * h  # (H,)
    X = jnp.broadcast_to(x[None, :], (H, W)).reshape(-1, 1)
    Y = jnp.broadcast_to(y[:, None], (H, W)).reshape(-1, 1)
    if camera.projection == "pinhole":
        d = _normalize(fwd[None, :] + X * right[None, :] + Y * upv[None, :])
        o = jnp.broadcast_to(eye, d.shape)
    else:
        o = eye[None, :] + X * right[None, :] + Y * upv[None, :]
        d = jnp.broadcast_to(fwd, o.shape)
    return o.astype(dt), d.astype(dt)


# ---------------------------------------------------------------------------------------
# Section 5.1: slab intersection
# ---------------------------------------------------------------------------------------
def intersect_box(origins, directions, box_min, box_max):
    """Slab-method ray/box intersection: ``(t_near, t_far)`` per ray, shapes ``(N,)``.

    Per axis ``t0 = (lo − origin)/dir``, ``t1 = (hi − origin)/dir``;
    ``t_near = max_axes min(t0, t1)``, ``t_far = min_axes max(t0, t1)``. A zero direction
    component gives ``(−∞, +∞)`` when the origin lies in the closed slab
    ``lo ≤ origin ≤ hi`` and the empty interval ``(+∞, −∞)`` otherwise (no 0·∞ NaNs).
    ``t`` is in units of the direction's length (world units for unit directions).
    """
    o = jnp.asarray(origins)
    d = jnp.asarray(directions, o.dtype)
    lo = jnp.asarray(box_min, o.dtype)
    hi = jnp.asarray(box_max, o.dtype)
    zero = d == 0
    d_safe = jnp.where(zero, jnp.ones_like(d), d)
    t0 = (lo - o) / d_safe
    t1 = (hi - o) / d_safe
    tmin = jnp.minimum(t0, t1)
    tmax = jnp.maximum(t0, t1)
    inside = (o >= lo) & (o <= hi)
    inf = jnp.asarray(jnp.inf, o.dtype)
    tmin = jnp.where(zero, jnp.where(inside, -inf, inf), tmin)
    tmax = jnp.where(zero, jnp.where(inside, inf, -inf), tmax)
    return jnp.max(tmin, axis=-1), jnp.min(tmax, axis=-1)


# ---------------------------------------------------------------------------------------
# Section 2: trilinear sampling (clamp to edge)
# ---------------------------------------------------------------------------------------
def sample_trilinear(s_grid, points, origin, spacing):
    """Trilinear sample of ``s_grid`` (``(nz, ny, nx)``, indexed ``[z, y, x]``) at world
    ``points`` (``(..., 3)``, x, y, z order); returns ``points.shape[:-1]``.

    Per axis a with n voxels, origin o and spacing sp (world units):
    ``u = clamp((p − o)/sp − ½, 0, n − 1)``, ``i0 = min(floor(u), n − 2)`` (0 when n = 1),
    ``i1 = min(i0 + 1, n − 1)``, ``f = u − i0``; the value is the sum over the 8 corners of
    ``Π_axes (f or 1 − f) · s[k, j, i]``. Differentiable w.r.t. ``s_grid``.
    """
    g = jnp.asarray(s_grid)
    dt = g.dtype
    p = jnp.asarray(points, dt)
    nz, ny, nx = g.shape
    n = (nx, ny, nz)
    org = jnp.asarray(origin, dt)
    sp = jnp.asarray(spacing, dt)
    i0s, i1s, fs = [], [], []
    for a in range(3):
        u = jnp.clip((p[..., a] - org[a]) / sp[a] - 0.5, 0, n[a] - 1)
        i0f = jnp.minimum(jnp.floor(u), max(n[a] - 2, 0))
        i0 = i0f.astype(jnp.int32)
        i1 = jnp.minimum(i0 + 1, n[a] - 1)
        i0s.append(i0)
        i1s.append(i1)
        fs.append(u - i0f)
    flat = g.reshape(-1)
    out = jnp.zeros(p.shape[:-1], dt)
    for cz in (0, 1):
        iz = i1s[2] if cz else i0s[2]
        wz = fs[2] if cz else 1 - fs[2]
        for cy in (0, 1):
            iy = i1s[1] if cy else i0s[1]
            wy = fs[1] if cy else 1 - fs[1]
            for cx in (0, 1):
                ix = i1s[0] if cx else i0s[0]
                wx = fs[0] if cx else 1 - fs[0]
                val = flat.at[(iz * ny + iy) * nx + ix].get(mode="promise_in_bounds")
                out = out + (wz * wy * wx) * val
    return out


# ---------------------------------------------------------------------------------------
# Section 3: piecewise-linear transfer function
# ---------------------------------------------------------------------------------------
def transfer_lookup(s, emission, absorption):
    """``(q(s), κ(s))`` on R uniform knots ``s_k = k/(R − 1)``.

    ``s`` is clamped to [0, 1] with the derivative passed straight through (interpolated
    s leaves [0, 1] only by rounding);
    ``u = s(R − 1)``, ``k = min(floor(u), R − 2)``, ``f = u − k``,
    ``κ = (1 − f)κ_k + fκ_{k+1}`` and likewise each channel of q.

    Args:
        s: any shape.
        emission: ``(R, 3)``, radiance per world unit.
        absorption: ``(R,)``, per world unit.
    Returns:
        ``q`` of shape ``s.shape + (3,)`` and ``κ`` of shape ``s.shape``.
    """
    q_k = jnp.asarray(emission)
    k_k = jnp.asarray(absorption)
    R = k_k.shape[0]
    s = jnp.asarray(s)
    # Straight-through clamp (theory §6): s leaves [0, 1] only by rounding, since the grid
    # holds clamped values, so the derivative is the slope of the segment in use.
    s = s + lax.stop_gradient(jnp.clip(s, 0, 1) - s)
    u = s * (R - 1)
    kf = jnp.minimum(jnp.floor(u), R - 2)
    k = kf.astype(jnp.int32)
    f = u - kf
    kap = (1 - f) * k_k[k] + f * k_k[k + 1]
    q = (1 - f)[..., None] * q_k[k] + f[..., None] * q_k[k + 1]
    return q, kap


# ---------------------------------------------------------------------------------------
# Section 5.4: the per-step weight
# ---------------------------------------------------------------------------------------
def phi(x):
    """``φ(x) = (1 − e^{−x})/x``, computed as ``−expm1(−x)/x``; for ``|x| < 1e-3`` the
    series ``1 − x/2 + x²/6 − x³/24``. The exact branch sees a guarded argument (1 where
    the series is used) so neither branch nor its derivative produces NaN/inf at x = 0."""
    small = jnp.abs(x) < SERIES_THRESHOLD
    xs = jnp.where(small, jnp.ones_like(x), x)
    exact = -jnp.expm1(-xs) / xs
    series = 1 + x * (-0.5 + x * (1.0 / 6.0 - x * (1.0 / 24.0)))
    return jnp.where(small, series, exact)


# ---------------------------------------------------------------------------------------
# Section 5: marching
# ---------------------------------------------------------------------------------------
def default_max_steps(shape_zyx, spacing, step_length) -> int:
    """``ceil(diagonal/Δ) + 2`` with the box diagonal ``|n·sp|`` (world units); enough for
    any ray (a ray takes ``ceil(L/Δ + ξ) ≤ ceil(diagonal/Δ) + 1`` steps)."""
    nz, ny, nx = shape_zyx
    diag = math.sqrt((nx * spacing[0]) ** 2 + (ny * spacing[1]) ** 2 + (nz * spacing[2]) ** 2)
    return int(math.ceil(diag / float(step_length))) + 2


def _march_ray(p0, d, L, xi, grid, emission, absorption, origin, spacing, delta, eps,
               max_steps, use_et):
    """One ray in local coordinates ``t' = t − t_start``: boundaries ``b'_0 = 0``,
    ``b'_i = min((i − ξ)Δ, L)``, ``L = t_far − t_start``. Returns ``(C (3,), T_end)``."""
    dt = grid.dtype

    def body(carry, i):
        C, T, alive = carry
        fi = i.astype(dt)
        b0 = jnp.where(i == 0, jnp.zeros((), dt), jnp.minimum((fi - xi) * delta, L))
        b1 = jnp.minimum((fi + 1 - xi) * delta, L)
        active = alive & (b0 < L)
        dl = jnp.where(active, b1 - b0, jnp.zeros((), dt))
        tm = 0.5 * (b0 + b1)
        s = sample_trilinear(grid, p0 + tm * d, origin, spacing)
        q, kap = transfer_lookup(s, emission, absorption)
        w = dl * phi(kap * dl)
        C = C + (T * w) * q
        T = T * jnp.exp(-kap * dl)
        if use_et:
            alive = alive & jnp.logical_not(T < eps)
        return (C, T, alive), None

    init = (jnp.zeros((3,), dt), jnp.ones((), dt), jnp.asarray(True))
    (C, T, _), _ = lax.scan(jax.checkpoint(body), init, jnp.arange(max_steps, dtype=jnp.int32))
    return C, T


@partial(jax.jit, static_argnames=("max_steps", "chunk", "use_et", "points", "vtk"))
def _render_core(grid, emission, absorption, origins, directions, xi, origin, spacing,
                 delta, background, eps, *, max_steps, chunk, use_et, points, vtk):
    dt = grid.dtype
    nz, ny, nx = grid.shape
    inset = 0.5 if points else 0.0  # box "points": the outer voxel centres
    box_min = origin + inset * spacing
    box_max = origin + (jnp.asarray([nx, ny, nz], dt) - inset) * spacing
    t_near, t_far = intersect_box(origins, directions, box_min, box_max)
    t_start = jnp.maximum(t_near, 0)
    hit = t_far > t_start  # NaN-safe: a NaN comparison is a miss
    t_start = jnp.where(hit, t_start, jnp.zeros_like(t_start))
    L = jnp.where(hit, t_far - t_start, jnp.zeros_like(t_start))
    if vtk:  # VTK's samples t_in + kΔ, k = 1..max(⌊L/Δ⌋, 1), as the midpoints of steps of Δ
        n = jnp.maximum(jnp.floor(L / delta), 1.0)
        t_start = jnp.where(hit, t_start + 0.5 * delta, t_start)
        L = jnp.where(hit, n * delta, L)
    p0 = origins + t_start[:, None] * directions

    march = partial(_march_ray, grid=grid, emission=emission, absorption=absorption,
                    origin=origin, spacing=spacing, delta=delta, eps=eps,
                    max_steps=max_steps, use_et=use_et)
    batched = jax.vmap(march)
    N = origins.shape[0]
    if N <= chunk:
        C, T = batched(p0, directions, L, xi)
    else:
        nch = -(-N // chunk)
        pad = nch * chunk - N

        def split(a):
            a = jnp.pad(a, [(0, pad)] + [(0, 0)] * (a.ndim - 1), mode="edge")
            return a.reshape((nch, chunk) + a.shape[1:])

        C, T = lax.map(jax.checkpoint(lambda args: batched(*args)),
                       (split(p0), split(directions), split(L), split(xi)))
        C = C.reshape(-1, 3)[:N]
        T = T.reshape(-1)[:N]
    rgb = C + T[:, None] * background[None, :]
    return jnp.concatenate([rgb, (1 - T)[:, None]], axis=1)


def render_rays(s_grid, emission, absorption, origins, directions, *, spacing, origin,
                step_length, background=(0.0, 0.0, 0.0), jitter=None, early_termination=None,
                max_steps=None, dtype=None, chunk_size=DEFAULT_CHUNK, box="cells",
                samples="midpoints"):
    """Render rays through an s grid with the quadrature of ``docs/theory.md`` section 5.

    Per ray: slab intersection with the box ``[origin, origin + (nx, ny, nz)·spacing]``
    (``box = "cells"``) or ``[origin + ½·spacing, origin + (n − ½)·spacing]`` (``"points"``,
    the outer voxel centres); with ``samples = "vtk"`` the interval ``[t_in, t_out]`` of a
    hit ray becomes ``[t_in + Δ/2, t_in + (n + ½)Δ]``, ``n = max(⌊(t_out − t_in)/Δ⌋, 1)``
    (VTK's GPU ray caster's samples at the step midpoints, ``dvr.Rays.placed``);
    ``t_start = max(t_near, 0)``; a miss (``t_far ≤ t_start``) gives the background with
    alpha 0. Boundaries ``b_0 = t_start``, ``b_i = min(t_start + (i − ξ)Δ, t_far)``
    (i ≥ 1); step i spans ``[b_i, b_{i+1}]``, length ``δ_i``, sample at the midpoint; steps
    run while ``b_i < t_far``. Front to back from ``C = 0``, ``T = 1``:
    ``C ← C + T·q_i·w(κ_i, δ_i)``, ``T ← T·e^{−κ_i δ_i}``, ``w(κ, δ) = δ·φ(κδ)``. With
    ``early_termination = ε`` a ray stops after the first step with ``T < ε``. The pixel is
    ``RGB = C + T_end·background``, ``A = 1 − T_end``.

    Args:
        s_grid: normalized scalars s ∈ [0, 1], ``(nz, ny, nx)``, indexed ``[z, y, x]``.
        emission: q knots ``(R, 3)``, radiance per world unit.
        absorption: κ knots ``(R,)``, per world unit.
        origins, directions: ``(N, 3)`` world rays (x, y, z); directions should be unit
            vectors (t, Δ and κ are then all in world units).
        spacing, origin: ``(x, y, z)`` voxel size and box low corner, world units.
        step_length: the world step Δ (e.g. ``step · min(spacing)``).
        background: RGB radiance behind the volume.
        jitter: optional ``(N,)`` offsets ξ ∈ [0, 1) (first step ``(1 − ξ)Δ`` long).
        early_termination: optional threshold ε.
        max_steps: static number of scan iterations (default
            [`default_max_steps`][dvr.verify.reference.default_max_steps]); rays needing more are truncated there.
        dtype: computation dtype (default: the promoted floating dtype of s_grid,
            emission and absorption).
        chunk_size: rays per chunk (static; bounds reverse-mode memory).
        box: ``"cells"`` or ``"points"`` ([`dvr.Volume`][dvr.model.volume.Volume]'s box conventions).
        samples: ``"midpoints"`` or ``"vtk"`` ([`dvr.RenderSettings`][dvr.model.settings.RenderSettings]' placements).

    Returns:
        ``(N, 4)`` RGBA of ``dtype``. Differentiable (``jax.grad``, ``jax.jvp``) w.r.t.
        ``s_grid``, ``emission`` and ``absorption``.
    """
    if dtype is None:
        dt = jnp.result_type(jnp.asarray(s_grid), jnp.asarray(emission), jnp.asarray(absorption))
        if not jnp.issubdtype(dt, jnp.floating):
            dt = jnp.dtype(jnp.float32)
    else:
        dt = _check_dtype(dtype)
    grid = jnp.asarray(s_grid, dt)
    if grid.ndim != 3:
        raise ValueError(f"render_rays(): s_grid got shape {grid.shape}; valid: (nz, ny, nx)")
    q_k = jnp.asarray(emission, dt)
    k_k = jnp.asarray(absorption, dt)
    if k_k.ndim != 1 or k_k.shape[0] < 2 or q_k.shape != (k_k.shape[0], 3):
        raise ValueError(f"render_rays(): emission/absorption got shapes {q_k.shape}, {k_k.shape}; "
                         "valid: (R, 3) and (R,) with R >= 2")
    o = jnp.asarray(origins, dt)
    d = jnp.asarray(directions, dt)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ValueError(f"render_rays(): origins/directions got shapes {o.shape}, {d.shape}; valid: (N, 3)")
    N = o.shape[0]
    if jitter is None:
        xi = jnp.zeros((N,), dt)
    else:
        xi = jnp.asarray(jitter, dt)
        if xi.shape != (N,):
            raise ValueError(f"render_rays(): jitter got shape {xi.shape}; valid: ({N},)")
    if box not in ("cells", "points"):
        raise ValueError(f"render_rays(): box got {box!r}; valid: 'cells' or 'points'")
    if samples not in ("midpoints", "vtk"):
        raise ValueError(f"render_rays(): samples got {samples!r}; valid: 'midpoints' or 'vtk'")
    step_length = float(step_length)
    if not (math.isfinite(step_length) and step_length > 0):
        raise ValueError(f"render_rays(): step_length got {step_length}; valid: a world length > 0")
    sp = tuple(float(v) for v in spacing)
    if max_steps is None:
        max_steps = default_max_steps(grid.shape, sp, step_length)
    use_et = early_termination is not None
    eps = jnp.asarray(0.0 if early_termination is None else early_termination, dt)
    bg = jnp.broadcast_to(jnp.asarray(background, dt), (3,))
    return _render_core(grid, q_k, k_k, o, d, xi, jnp.asarray(origin, dt), jnp.asarray(sp, dt),
                        jnp.asarray(step_length, dt), bg, eps, max_steps=int(max_steps),
                        chunk=int(max(1, chunk_size)), use_et=use_et, points=box == "points",
                        vtk=samples == "vtk")


def render(volume, tf, camera, *, step=0.5, background=(0.0, 0.0, 0.0), jitter=None,
           early_termination=None, dtype=jnp.float32, max_steps=None,
           samples="midpoints") -> np.ndarray:
    """Render ``volume`` (`dvr.volume.Volume`) with ``tf``
    (`dvr.transfer.TransferFunction`) from ``camera`` (`dvr.camera.Camera`).

    Uses ``volume.normalized()`` as the s grid, ``volume.spacing``/``volume.origin``,
    ``Δ = volume.step_length(step) = step·min(spacing)`` (world units), ``tf.emission`` and
    ``tf.absorption``; rays from [`camera_rays`][dvr.verify.reference.camera_rays]; quadrature of [`render_rays`][dvr.verify.reference.render_rays].
    ``jitter`` is an optional ``(H·W,)`` array of offsets (e.g. ``dvr.jitter_offsets``).
    float64 needs ``jax_enable_x64``.

    Returns:
        NumPy ``(H, W, 4)`` RGBA of ``dtype``, ``image[r, c]`` with row 0 at the top.
    """
    dt = _check_dtype(dtype)
    o, d = camera_rays(camera, dt)
    out = render_rays(volume.normalized(), tf.emission, tf.absorption, o, d,
                      spacing=volume.spacing, origin=volume.origin,
                      step_length=volume.step_length(step), background=background,
                      jitter=jitter, early_termination=early_termination,
                      max_steps=max_steps, dtype=dt, box=volume.box, samples=samples)
    return np.asarray(out).reshape(camera.height_px, camera.width, 4)
