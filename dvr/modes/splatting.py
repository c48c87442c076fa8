"""Splatting (Westover 1990), the lecture's footprint-based object-order renderer (NumPy).

Each voxel i (centre x_i, value s_i) is *classified first* (κ_i = κ(s_i), q_i = q(s_i))
and then reconstructed with a Gaussian kernel of per-axis width ``σ_a = sigma·sp_a``:

    h_i(x) = 1/((2π)^{3/2} sigma³) · exp(−½ Σ_a (x_a − x_i,a)²/σ_a²)

normalized so that ``Σ_i h_i(x) ≈ 1`` on the lattice (a partition of unity to within
``2·e^{−2π²·sigma²}`` per axis, 1e-4 for sigma = 0.7), so a homogeneous region keeps its
κ and q. The fields ``κ(x) = Σ_i κ_i h_i(x)``, ``q(x) = Σ_i q_i h_i(x)`` are what splatting
renders. A voxel's *footprint* on a pixel is the kernel's integral along that pixel's ray
(exact for any ray, so perspective needs no special case):

    F_i = ∫ h_i(o + t·d) dt = 1/((2π)^{3/2} sigma³) · √(2π/a) · exp(−½(c − b²/a)),
    a = Σ d_a²/σ_a²,  b = Σ d_a y_a/σ_a²,  c = Σ y_a²/σ_a²,  y = o − x_i,

evaluated on the pixels within ``cutoff`` standard deviations of the projected centre
(the projected kernel is a 2D Gaussian whose Mahalanobis radius is ``√(c − b²/a)``; F is
divided by the kept mass ``1 − e^{−cutoff²/2}``, so each voxel deposits its whole κ_i).
Voxels are grouped into **sheets** (the voxel planes perpendicular to the axis most parallel
to the view, as in 2D slicing); within a sheet footprints add up, optical depth
``τ = Σ κ_i F_i`` and emission ``E = Σ q_i F_i``, and the sheet is composited back to
front as one constant segment of the EA model:

    α = 1 − e^{−τ},   C_sheet = E·(1 − e^{−τ})/τ,   C ← C_sheet + (1 − α)·C.

Differences from the ray caster (``docs/theory.md``): the kernel blurs by σ (a smoother,
slightly wider image; error O(sigma²·sp²) for smooth fields), classification happens per
voxel before reconstruction (pre-classification: exact only for a TF linear over each
voxel's neighbourhood), and a sheet is composited as a whole, so overlapping footprints of
*adjacent* sheets are ordered by sheet, not by depth ("sheet order").
"""

from __future__ import annotations

import numpy as np

from ..errors import bad
from ..model import Camera, TransferFunction, Volume
from .slicing import _check, _Compositor, stack_axis


def _project(camera: Camera, x: np.ndarray):
    """Continuous (column, row) of world points x (N, 3), depth along forward, and the
    world size of a pixel at that depth."""
    fwd, right, upv = camera.frame
    rel = x - np.asarray(camera.eye)
    z = rel @ fwd
    W, H = camera.width, camera.height_px
    if camera.projection == "pinhole":
        h = np.tan(np.radians(camera.fov) / 2)
        zs = np.maximum(z, 1e-9)
        xr, yr, px = (rel @ right) / zs, (rel @ upv) / zs, 2 * h * zs / H
    else:
        h = camera.height / 2
        xr, yr, px = rel @ right, rel @ upv, np.full(z.shape, 2 * h / H)
    col = (xr / (h * W / H) + 1) * W / 2 - 0.5
    row = (1 - yr / h) * H / 2 - 0.5
    return col, row, z, px


def render_splats(volume: Volume, tf: TransferFunction, camera: Camera, *,
                  background=(0.0, 0.0, 0.0), sigma: float = 0.7,
                  cutoff: float = 4.0) -> np.ndarray:
    """Splatting → float32 ``(H, W, 4)`` (module docstring). ``sigma``: kernel standard
    deviation in voxels (≥ 0.5 keeps the partition of unity within 1e-2); ``cutoff``:
    footprint radius in standard deviations."""
    f = "render_splats"
    bg = _check(f, volume, tf, camera, background)
    if not (np.isfinite(sigma) and 0.3 <= sigma <= 4):
        raise bad(f, "sigma", sigma, "a kernel width in voxels, 0.3 <= sigma <= 4")
    if not (np.isfinite(cutoff) and 1 <= cutoff <= 6):
        raise bad(f, "cutoff", cutoff, "a footprint radius in standard deviations, 1..6")
    s = volume.normalized().astype(np.float64)
    kap = tf.absorption_at(s)
    q = tf.emission_at(s)
    live = (kap > 0) | (q.max(axis=-1) > 0)
    sp = np.asarray(volume.spacing)
    sig = sigma * sp
    inv = 1.0 / sig ** 2
    # the footprint is cut where its 2D Mahalanobis radius exceeds `cutoff`; dividing by
    # the kept mass 1 − e^{−cutoff²/2} keeps every voxel's total contribution
    norm = 1.0 / ((2 * np.pi) ** 1.5 * sigma ** 3 * -np.expm1(-0.5 * cutoff ** 2))
    o, d = camera.rays()
    W, H = camera.width, camera.height_px
    P = W * H
    a_ax = stack_axis(camera)
    n_a = volume.shape_xyz[a_ax]
    order = range(n_a - 1, -1, -1) if camera.frame[0][a_ax] > 0 else range(n_a)
    comp = _Compositor(P)
    arr_axis = 2 - a_ax  # data is [z, y, x]
    lo = volume.cells_min
    for k in order:
        sl = [slice(None)] * 3
        sl[arr_axis] = k
        mask = live[tuple(sl)]
        if not mask.any():
            continue
        idx = np.argwhere(mask)  # (Nv, 2) indices of the two remaining array axes
        full = np.zeros((idx.shape[0], 3), dtype=np.int64)  # (z, y, x) indices
        rest = [ax for ax in range(3) if ax != arr_axis]
        full[:, rest[0]], full[:, rest[1]] = idx[:, 0], idx[:, 1]
        full[:, arr_axis] = k
        iz, iy, ix = full[:, 0], full[:, 1], full[:, 2]
        xc = lo + (np.stack([ix, iy, iz], axis=1) + 0.5) * sp
        kv, qv = kap[iz, iy, ix], q[iz, iy, ix]
        col, row, z, px = _project(camera, xc)
        front = z > 0
        if not front.any():
            continue
        xc, kv, qv = xc[front], kv[front], qv[front]
        col, row, px = col[front], row[front], px[front]
        R = int(np.ceil(cutoff * sig.max() / px.min() + 0.5))
        c0, r0 = np.rint(col).astype(np.int64), np.rint(row).astype(np.int64)
        tau = np.zeros(P)
        E = np.zeros((P, 3))
        for dr_ in range(-R, R + 1):
            pr = r0 + dr_
            for dc in range(-R, R + 1):
                pc = c0 + dc
                ok = (pr >= 0) & (pr < H) & (pc >= 0) & (pc < W)
                if not ok.any():
                    continue
                pix = pr[ok] * W + pc[ok]
                y = o[pix] - xc[ok]
                dd = d[pix]
                a = (dd * dd) @ inv
                b = (dd * y) @ inv
                c = (y * y) @ inv
                e = 0.5 * (c - b * b / a)
                use = e < 0.5 * cutoff ** 2
                if not use.any():
                    continue
                F = norm * np.sqrt(2 * np.pi / a[use]) * np.exp(-e[use])
                pu = pix[use]
                tau += np.bincount(pu, weights=kv[ok][use] * F, minlength=P)
                qF = qv[ok][use] * F[:, None]
                for ch in range(3):
                    E[:, ch] += np.bincount(pu, weights=qF[:, ch], minlength=P)
        pix = np.nonzero((tau > 0) | (E.max(axis=1) > 0))[0]
        if pix.size:
            # sheet as one constant segment: C = E·(1 − e^{−τ})/τ, α = 1 − e^{−τ}
            # (_Compositor takes q, κ, ℓ with C = q·w(κ, ℓ); ℓ = 1, κ = τ, q = E)
            comp.add(pix, E[pix], tau[pix], np.ones(pix.size))
    return comp.image(camera, bg)
