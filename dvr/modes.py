"""Every rendering mode of the lecture behind one call, :func:`render_mode`.

Image order (Dr.Jit; the same rays and the same step boundaries/sample points as the EA
marcher, ``docs/theory.md`` §5 and :func:`dvr.march.step_geometry`):

- ``ea``: the emission–absorption model (:func:`dvr.render`).
- ``mip`` / ``minip``: maximum / minimum of s over the sample points, written to R, G, B;
  A = 1 where the ray meets the box. ``average``: ``Σ s_i δ_i / Σ δ_i`` (the mean
  ``(1/L)∫ s dt`` with the midpoint rule). ``xray``: the attenuation-only image
  ``T = e^{−Σ κ_i δ_i}`` in R, G, B (a white back-light, whatever ``background`` is),
  A = 1 − T. Rays that miss the box are ``background`` with A = 0 (``xray``: T = 1).
- ``iso``: the first crossing of ``iso`` (an s value) on the trilinear field: the sample
  sequence ``s(b_0), s(t_0), s(t_1), …`` (the entry point, then the midpoints) is searched
  for the first sign change of ``s − iso``; the bracket is refined by ``bisection``
  (default 8) bisection steps and a final secant step, and the hit is shaded with
  headlight Blinn–Phong (:mod:`dvr.shading`) from the normalized central-difference
  gradient. Colour: ``color`` if given, else the TF emission at ``iso`` scaled to a
  largest channel of 1 (white where it is 0). A = 1 on a hit. ``iso=None`` means 0.5.
- ``ea_shaded``: EA with Blinn–Phong-shaded emission and optional gradient-magnitude
  modulation (:func:`dvr.shading.render_shaded_rays`); differentiable w.r.t. TF knots.
- ``preintegrated``: EA with a pre-integrated TF table
  (:mod:`dvr.preintegration`); differentiable w.r.t. TF knots.

Object order (NumPy; the same EA model, opacity ``1 − e^{−κ·ℓ}`` of a slab of path length
ℓ, back-to-front over operator): ``slice2d`` (object-aligned slices,
:mod:`dvr.slicing`), ``slice3d`` (view-aligned slices), ``splat`` (Westover's Gaussian
footprints in sheet order, :mod:`dvr.splatting`).

The maximum-intensity projection is also differentiable with respect to the s grid
(:func:`mip_rays`): almost everywhere the max is one sample, so its eight trilinear
corner weights carry the whole gradient.
"""

from __future__ import annotations

import numbers
import time
from pathlib import Path

import drjit as dr
import numpy as np

from .camera import Camera, orbit
from .errors import bad
from .march import Ray, step_geometry, tf_lookup
from .render import Rays, make_settings, pack_table, render, split_views, types
from .shading import Shading, blinn_phong, gradient, render_shaded_rays, sample
from .transfer import TransferFunction
from .volume import Volume

MODES = ("ea", "mip", "minip", "average", "xray", "iso", "ea_shaded", "preintegrated",
         "slice2d", "slice3d", "splat")

_SHADING_KEYS = ("ambient", "diffuse", "specular", "shininess")
#: options each mode accepts besides step/background/iso
OPTIONS = {
    "ea": ("jitter_seed", "early_termination"),
    "mip": ("jitter_seed",), "minip": ("jitter_seed",), "average": ("jitter_seed",),
    "xray": ("jitter_seed",),
    "iso": ("jitter_seed", "bisection", "color") + _SHADING_KEYS,
    "ea_shaded": ("jitter_seed", "gradient_opacity", "gradient_max") + _SHADING_KEYS,
    "preintegrated": ("jitter_seed", "resolution", "samples"),
    "slice2d": ("axis",), "slice3d": ("spacing",), "splat": ("sigma", "cutoff"),
}


def render_mode(mode: str, volume: Volume, tf: TransferFunction, cameras, *, step: float = 0.5,
                background=(0.0, 0.0, 0.0), iso: float | None = None, **options) -> list:
    """Render ``cameras`` (a Camera or a list) in ``mode`` → list of float32 ``(H, W, 4)``.

    ``step``: the marcher's step as a fraction of the smallest spacing (image order); the
    slice spacing along the stack axis as a fraction of that axis' spacing (``slice2d``);
    the plane spacing as a fraction of the smallest spacing (``slice3d``); unused by
    ``splat``. ``background``: RGB radiance behind the volume. ``iso``: the iso-value in s
    units (``iso`` mode; default 0.5). ``options``: per mode, see :data:`OPTIONS`."""
    f = "render_mode"
    if mode not in MODES:
        raise bad(f, "mode", mode, "one of " + ", ".join(repr(x) for x in MODES))
    if not isinstance(volume, Volume):
        raise bad(f, "volume", volume, "a dvr.Volume")
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    cams = _cameras(f, cameras)
    extra = sorted(set(options) - set(OPTIONS[mode]))
    if extra:
        raise bad(f, extra[0], options[extra[0]],
                  f"an option of mode {mode!r}: {', '.join(OPTIONS[mode]) or 'none'}")
    if iso is not None and mode != "iso":
        raise bad(f, "iso", iso, f"None for mode {mode!r} (only mode 'iso' uses it)")
    make_settings(volume, tf.knots, step, background)  # validates step and background
    opts = dict(options)
    if mode == "ea":
        return list(render(volume, tf, cams, step=step, background=background, **opts))
    if mode in ("mip", "minip", "average", "xray"):
        return _stats_images(mode, volume, tf, cams, step, background, opts.get("jitter_seed"))
    if mode == "iso":
        return render_iso(volume, tf, cams, iso=0.5 if iso is None else iso, step=step,
                          background=background, **opts)
    if mode == "ea_shaded":
        return render_shaded(volume, tf, cams, step=step, background=background, **opts)
    if mode == "preintegrated":
        from .preintegration import render_preintegrated

        return render_preintegrated(volume, tf, cams, step=step, background=background, **opts)
    if mode in ("slice2d", "slice3d"):
        from .slicing import render_slices_2d, render_slices_3d

        fn = render_slices_2d if mode == "slice2d" else render_slices_3d
        return [fn(volume, tf, c, step=step, background=background, **opts) for c in cams]
    from .splatting import render_splats

    return [render_splats(volume, tf, c, background=background, **opts) for c in cams]


def _cameras(func, cameras) -> list:
    if isinstance(cameras, Camera):
        return [cameras]
    try:
        cams = list(cameras)
    except TypeError:
        cams = None
    if not cams or not all(isinstance(c, Camera) for c in cams):
        raise bad(func, "cameras", cameras, "a Camera or a non-empty list of Cameras")
    return cams


def _setup(volume, tf, cams, step, background, jitter_seed, double=False):
    m = types(double)
    rays = Rays.from_cameras(cams, volume, jitter_seed)
    st = make_settings(volume, tf.knots, step, background, double=double)
    grid = m.Float(volume.normalized().ravel())
    table = pack_table(m, m.Float(tf.emission.ravel()), m.Float(tf.absorption))
    return m, rays, st, grid, table


# ---------------------------------------------------------------------------------------
# mip, minip, average, xray: one pass collecting the statistics of the samples
# ---------------------------------------------------------------------------------------
def march_stats(m, grid, table, ray: Ray, st, what=("max", "min", "mean", "tau")):
    """One pass over the EA marcher's samples collecting, per ray, the statistics named in
    ``what`` (the loop carries only those): ``"max"`` → ``(s_max, i_max)``, ``"min"`` →
    ``(s_min, i_min)`` (the step index of the first extreme sample), ``"mean"`` →
    ``(Σ s δ, Σ δ)``, ``"tau"`` → ``Σ κ δ``. Returns a dict of those."""
    hit = ray.t_far > ray.t_start
    init = {"max": (m.Float(-1.0), m.UInt32(0)), "min": (m.Float(2.0), m.UInt32(0)),
            "mean": (m.Float(0.0), m.Float(0.0)), "tau": (m.Float(0.0),)}
    keys = [k for k in ("max", "min", "mean", "tau") if k in what]
    flat = [v for k in keys for v in init[k]]

    def body(i, active, *vals):
        b1, delta, p = step_geometry(m, ray, i, st)
        s = sample(m, grid, p, st, active)
        vals, out = list(vals), []
        for k in keys:
            if k == "max" or k == "min":
                v, iv = vals.pop(0), vals.pop(0)
                better = active & ((s > v) if k == "max" else (s < v))
                out += [dr.select(better, s, v), dr.select(better, i, iv)]
            elif k == "mean":
                ss, ls = vals.pop(0), vals.pop(0)
                out += [dr.select(active, dr.fma(s, delta, ss), ss),
                        dr.select(active, ls + delta, ls)]
            else:
                _, _, val, _ = tf_lookup(m, table, s, st, active)
                tau = vals.pop(0)
                out.append(dr.select(active, dr.fma(val.w, delta, tau), tau))
        return (i + 1, active & (b1 < ray.t_far), *out)

    res = dr.while_loop(state=(m.UInt32(0), m.Bool(hit), *flat), cond=lambda i, a, *v: a,
                        body=body, label="dvr_stats")
    vals, out = list(res[2:]), {}
    for k in keys:
        out[k] = tuple(vals.pop(0) for _ in init[k])
    return out


def _stats_images(mode, volume, tf, cams, step, background, jitter_seed):
    m, rays, st, grid, table = _setup(volume, tf, cams, step, background, jitter_seed)
    key = {"mip": "max", "minip": "min", "average": "mean", "xray": "tau"}[mode]
    with dr.suspend_grad():
        res = march_stats(m, grid, table, rays.drjit(m), st, (key,))[key]
    hit = rays.t_far > rays.t_start
    if mode == "xray":
        T = np.where(hit, np.exp(-res[0].numpy().astype(np.float64)), 1.0)
        img = np.stack([T, T, T, 1.0 - T], axis=1)
    else:
        v = res[0].numpy() if mode != "average" else \
            res[0].numpy() / np.maximum(res[1].numpy(), 1e-30)
        bg = np.asarray(background, dtype=np.float64)
        rgb = np.where(hit[:, None], v[:, None], bg[None, :])
        img = np.concatenate([rgb, hit[:, None].astype(np.float64)], axis=1)
    return split_views(img, cams)


def mip_rays(grid, rays: Rays, st, kind: str = "max"):
    """Maximum (``kind="max"``) or minimum (``"min"``) of s over each ray's samples
    (Float per ray, 0 for a miss), differentiable w.r.t. ``grid`` by plain AD: the loop
    finds the step of the extreme sample (without AD), the value is then re-sampled at
    that step outside the loop, so ∂/∂grid is the sample's eight trilinear weights
    (exact wherever the extreme sample is unique; at ties the first one wins)."""
    if kind not in ("max", "min"):
        raise bad("mip_rays", "kind", kind, "'max' or 'min'")
    m = types(st.double)
    ray = rays.drjit(m)
    with dr.suspend_grad():
        i_ext = march_stats(m, dr.detach(grid), None, ray, st, (kind,))[kind][1]
    hit = ray.t_far > ray.t_start
    _, _, p = step_geometry(m, ray, i_ext, st)
    return dr.select(hit, sample(m, grid, p, st, hit), 0.0)


# ---------------------------------------------------------------------------------------
# iso-surface: first hit, bisection, Blinn–Phong
# ---------------------------------------------------------------------------------------
def iso_hits(m, grid, ray: Ray, st, iso: float, bisection: int = 8):
    """``(found: Bool, t_hit: Float)`` of the first crossing of ``iso`` (module docstring);
    ``t_hit`` is measured along ``ray`` from ``ray.o``."""
    hit = ray.t_far > ray.t_start
    s_in = sample(m, grid, dr.fma(ray.d, ray.t_start, ray.o), st, hit)
    inside0 = hit & (s_in >= iso)

    def body(i, t_prev, s_prev, found, t_a, t_b, s_a, s_b, active):
        b1, delta, p = step_geometry(m, ray, i, st)
        t = b1 - 0.5 * delta  # the sample's ray parameter (midpoint of the step)
        s = sample(m, grid, p, st, active)
        cross = active & ((s >= iso) != (s_prev >= iso))
        t_a, s_a = dr.select(cross, t_prev, t_a), dr.select(cross, s_prev, s_a)
        t_b, s_b = dr.select(cross, t, t_b), dr.select(cross, s, s_b)
        found = found | cross
        i = i + 1
        return (i, dr.select(active, t, t_prev), dr.select(active, s, s_prev), found,
                t_a, t_b, s_a, s_b, active & ~cross & (b1 < ray.t_far))

    out = dr.while_loop(
        state=(m.UInt32(0), m.Float(ray.t_start), s_in, m.Bool(inside0), m.Float(ray.t_start),
               m.Float(ray.t_start), s_in, s_in, hit & ~inside0),
        cond=lambda *s: s[-1], body=body, label="dvr_iso")
    _, _, _, found, t_a, t_b, s_a, s_b, _ = out
    refine = found & ~inside0
    up = s_b >= iso  # orientation of the crossing: s − iso changes sign from a to b
    for _ in range(int(bisection)):
        t_m = 0.5 * (t_a + t_b)
        s_m = sample(m, grid, dr.fma(ray.d, t_m, ray.o), st, refine)
        right = (s_m >= iso) == up  # the crossing lies in [t_a, t_m]
        t_b, s_b = dr.select(right, t_m, t_b), dr.select(right, s_m, s_b)
        t_a, s_a = dr.select(right, t_a, t_m), dr.select(right, s_a, s_m)
    ds = s_b - s_a
    frac = dr.select(dr.abs(ds) > 0, (iso - s_a) / dr.select(dr.abs(ds) > 0, ds, 1.0), 0.5)
    t_hit = dr.select(refine, dr.fma(dr.clip(frac, 0.0, 1.0), t_b - t_a, t_a), ray.t_start)
    return found, t_hit


def render_iso(volume: Volume, tf: TransferFunction, cameras, *, iso: float = 0.5,
               step: float = 0.5, background=(0.0, 0.0, 0.0), jitter_seed=None,
               bisection: int = 8, color=None, **shading) -> list:
    """Shaded first-hit iso-surface images (module docstring)."""
    f = "render_iso"
    if not (isinstance(iso, numbers.Real) and np.isfinite(iso) and 0 <= iso <= 1):
        raise bad(f, "iso", iso, "an iso-value s in [0, 1]")
    if not (isinstance(bisection, (int, np.integer)) and 0 <= bisection <= 64):
        raise bad(f, "bisection", bisection, "an integer number of bisection steps 0..64")
    sh = Shading(**shading)
    if color is None:
        q = tf.emission_at(np.array([iso]))[0]
        col = q / q.max() if q.max() > 0 else np.ones(3)
    else:
        col = np.asarray(color, dtype=np.float64)
        if col.shape != (3,) or not np.all(np.isfinite(col)) or np.any(col < 0):
            raise bad(f, "color", color, "None (TF emission at iso) or RGB values >= 0")
    cams = _cameras(f, cameras)
    m, rays, st, grid, _ = _setup(volume, tf, cams, step, background, jitter_seed)
    ray = rays.drjit(m)
    with dr.suspend_grad():
        found, t_hit = iso_hits(m, grid, ray, st, float(iso), bisection)
        p = dr.fma(ray.d, t_hit, ray.o)
        A, B = blinn_phong(m, gradient(m, grid, p, st, found), ray.d, sh)
        dr.eval(found, A, B)
    hit = found.numpy()
    A, B = A.numpy().astype(np.float64), B.numpy().astype(np.float64)
    rgb = col[None, :] * A[:, None] + B[:, None]
    bg = np.asarray(background, dtype=np.float64)
    rgb = np.where(hit[:, None], rgb, bg[None, :])
    return split_views(np.concatenate([rgb, hit[:, None].astype(np.float64)], axis=1), cams)


# ---------------------------------------------------------------------------------------
# shaded EA
# ---------------------------------------------------------------------------------------
def render_shaded(volume: Volume, tf: TransferFunction, cameras, *, step: float = 0.5,
                  background=(0.0, 0.0, 0.0), jitter_seed=None, **shading) -> list:
    """EA with Blinn–Phong-shaded emission (:mod:`dvr.shading`)."""
    cams = _cameras("render_shaded", cameras)
    sh = Shading(**shading)
    m, rays, st, grid, _ = _setup(volume, tf, cams, step, background, jitter_seed)
    g_max = sh.gradient_max
    if g_max is None:
        from .shading import max_gradient

        g_max = max_gradient(volume.normalized(), volume.spacing)
    with dr.suspend_grad():
        out = render_shaded_rays(grid, m.Float(tf.emission.ravel()), m.Float(tf.absorption),
                                 rays, st, sh, g_max)
    return split_views(np.stack([out.x.numpy(), out.y.numpy(), out.z.numpy(), out.w.numpy()], 1),
                  cams)


# ---------------------------------------------------------------------------------------
# analytic test scene
# ---------------------------------------------------------------------------------------
def blob_volume(n: int = 24, size: float = 24.0, sigma: float = 0.3,
                center=(0.15, 0.0, -0.1)) -> Volume:
    """A Gaussian blob ``v(u) = exp(−|u − c|²/(2σ²))`` on an n³ grid over a cube of edge
    ``size`` (world units), ``u ∈ (−1, 1)³`` the normalized voxel-centre coordinates; the
    value range is (0, 1) so s = v. (σ = 0.3 leaves s ≈ 0.02 at the face centres.)"""
    u = (np.arange(n) + 0.5) / n * 2 - 1
    Z, Y, X = np.meshgrid(u, u, u, indexing="ij")
    c = np.asarray(center, dtype=np.float64)
    d2 = (X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2
    return Volume(np.exp(-d2 / (2 * sigma ** 2)).astype(np.float32), spacing=(size / n,) * 3,
                  value_range=(0.0, 1.0), name=f"blob{n}")


def blob_transfer(knots: int = 17, kappa: float = 0.25) -> TransferFunction:
    """A smooth TF: κ = kappa·s, colour (0.3 + 0.7s, 0.6, 1 − s), q = colour·κ (zero at
    s = 0, so the empty box emits nothing)."""
    s = np.linspace(0.0, 1.0, knots)
    col = np.stack([0.3 + 0.7 * s, np.full_like(s, 0.6), 1 - s], axis=1)
    k = kappa * s
    return TransferFunction(col * k[:, None], k)


def sharp_transfer(knots: int = 64) -> TransferFunction:
    """A sharp TF: two one-knot-wide peaks of κ (1 at s = 32/63, 0.5 at s = 50/63 for
    64 knots), colour as :func:`blob_transfer`, q = colour·κ."""
    s = np.linspace(0.0, 1.0, knots)
    k = np.zeros(knots)
    k[round(32 / 63 * (knots - 1))] = 1.0
    k[round(50 / 63 * (knots - 1))] = 0.5
    col = np.stack([0.3 + 0.7 * s, np.full_like(s, 0.6), 1 - s], axis=1)
    return TransferFunction(col * k[:, None], k)


def ortho_view(volume: Volume, azimuth: float = -70.0, elevation: float = 10.0,
               size: int = 32, margin: float = 1.05) -> Camera:
    """An orthographic camera on the volume's centre from (azimuth, elevation) degrees,
    framing the box's bounding sphere (``margin`` × its diameter)."""
    a, e = np.radians(azimuth), np.radians(elevation)
    c = volume.center
    eye = c + 2 * volume.diagonal * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a),
                                              np.sin(e)])
    return Camera(tuple(eye), tuple(c), (0.0, 0.0, 1.0), width=size, height_px=size,
                  projection="orthographic", height=margin * volume.diagonal)


def rmse(a, b) -> float:
    """RMS difference of the RGB channels of two images."""
    return float(np.sqrt(np.mean((np.asarray(a)[..., :3] - np.asarray(b)[..., :3]) ** 2)))


# ---------------------------------------------------------------------------------------
# figures for docs/modes.md
# ---------------------------------------------------------------------------------------
#: modes whose RGB is EA radiance (shown at one shared exposure)
_EA_LIKE = ("ea", "ea_shaded", "preintegrated", "slice2d", "slice3d", "splat")
_ISO_CT = 0.33  # bone (s = v/4095: bone 1300–2600 ↔ s 0.32–0.63)


def ct_head(size: int = 128):
    """``(volume, tf, camera)`` of the shipped CT head: ``scenes/ct_head.toml`` (view 0,
    the face) when :mod:`dvr.scene` can load it, else ``/work/shared/data/ct_head.nrrd``
    stood upright with a skin-and-bone TF and a frontal pinhole view."""
    root = Path(__file__).resolve().parents[1]
    try:
        from .scene import load_scene

        sc = load_scene(root / "scenes" / "ct_head.toml")
        return sc.volume, sc.transfer, sc.cameras[0].with_size(size, size)
    except Exception:  # noqa: BLE001 (the scene module is optional here)
        path = root / "scenes" / "data" / "ct_head.nrrd"
        if not path.is_file():
            path = Path("/work/shared/data/ct_head.nrrd")
        v = Volume.load(path, spacing=(3.2, 3.2, 1.5), value_range=(0.0, 4095.0))
        vol = v.with_data(np.ascontiguousarray(v.data[::-1, :, ::-1]))
        pts = [0.0, 0.15, 0.2, 0.27, 0.31, 0.36, 0.55, 1.0]
        kap = np.array([0.0, 0.0, 0.008, 0.003, 0.0, 0.03, 0.1, 0.2])
        col = np.array([[1.0, 0.75, 0.55]] * 4 + [[0.8, 0.72, 0.6], [0.85, 0.8, 0.7]]
                       + [[1.0, 1.0, 0.96]] * 2)
        tf = TransferFunction.from_control_points(pts, col * kap[:, None], kap, knots=64)
        cam = orbit(1, vol.center, 2 * vol.diagonal, elevation=15.0, azimuth=-90.0, fov=24.0,
                    width=size, height_px=size)[0]
        return vol, tf, cam


def _timed(fn, repeat: int):
    """``(result, seconds)``: the best of ``repeat`` calls after one untimed call when
    ``repeat > 1`` (it compiles the Dr.Jit kernels), else one timed call."""
    if repeat > 1:
        fn()
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def run_all_modes(volume, tf, camera, *, iso: float, step: float = 0.5) -> tuple[dict, dict]:
    """Every mode on one view: ``({mode: image}, {mode: seconds})``; image-order modes
    are timed as the best of 3 calls after kernel compilation, object-order ones (NumPy)
    by one call."""
    imgs, secs = {}, {}
    for mode in MODES:
        kw = {"iso": iso} if mode == "iso" else {}
        if mode == "ea_shaded":
            kw["gradient_opacity"] = 0.5
        st = 1.0 if mode == "slice2d" else step
        imgs[mode], secs[mode] = _timed(
            lambda: render_mode(mode, volume, tf, camera, step=st, **kw)[0],
            1 if mode in ("slice2d", "slice3d", "splat") else 3)
    return imgs, secs


def _display(img, exposure):
    from .io import tonemap

    return tonemap(np.asarray(img, dtype=np.float64)[..., :3], exposure)


def _mode_grid(path, imgs, secs, title, ref=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import auto_exposure

    exp_ea = auto_exposure(imgs["ea"])
    n = len(MODES)
    rows = 2 if ref is None else 3
    fig, axes = plt.subplots(rows, 6, figsize=(13.5, 2.45 * rows + 0.4))
    for ax in axes.ravel():
        ax.axis("off")
    cells = list(axes[:2].ravel())
    for ax, mode in zip(cells, MODES):
        e = exp_ea if mode in _EA_LIKE else \
            1.0 / max(1.0, float(np.percentile(imgs[mode][..., :3], 99.5)))
        ax.imshow(_display(imgs[mode], e))
        ax.set_title(f"{mode}  {secs[mode] * 1e3:.0f} ms", fontsize=9)
    cells[n].text(0.0, 0.5, "exposure: EA-family modes\nshare the EA image's;\n"
                  "mip/minip/average/xray/iso\nas is (≤ 1)", fontsize=8, va="center")
    if ref is not None:
        vmax = 0.0
        shown = [m for m in _EA_LIKE if m != "ea_shaded"]  # shading changes the model
        errs = {m: np.abs(imgs[m][..., :3] - ref[..., :3]).mean(axis=-1) * exp_ea
                for m in shown}
        vmax = max(float(np.percentile(e, 99.5)) for e in errs.values()) or 1.0
        for ax, m in zip(axes[2], shown):
            im = ax.imshow(errs[m], cmap="magma", vmin=0, vmax=vmax)
            ax.set_title(f"|{m} − ref|  RMSE {rmse(imgs[m], ref) * exp_ea:.1e}", fontsize=8)
        fig.colorbar(im, ax=list(axes[2][:len(shown)]), fraction=0.015, pad=0.01)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def slice2d_angle_sweep(volume, tf, *, azimuths=None, size: int = 96, elevation: float = 0.0):
    """RMSE against EA (step 1/4) for orthographic views around the z axis of 2D slicing
    (one slice per voxel plane), 3D slicing and EA, the last two at the same nominal
    spacing as the 2D stack (the x/y voxel spacing); ``{azimuth, slice2d, slice3d, ea,
    seconds_slice2d, spacing}``."""
    if azimuths is None:
        azimuths = sorted(set(np.arange(0.0, 90.1, 3.0)) | {44.0, 44.9, 45.1, 46.0})
    h = float(max(volume.spacing[0], volume.spacing[1]))
    frac = h / min(volume.spacing)
    out = {"azimuth": [], "slice2d": [], "slice3d": [], "ea": [], "seconds_slice2d": [],
           "spacing": h}
    for az in azimuths:
        cam = ortho_view(volume, azimuth=float(az), elevation=elevation, size=size, margin=0.8)
        ref = render_mode("ea", volume, tf, cam, step=0.25)[0]
        t = time.perf_counter()
        s2 = render_mode("slice2d", volume, tf, cam, step=1.0)[0]
        out["seconds_slice2d"].append(time.perf_counter() - t)
        out["azimuth"].append(float(az))
        out["slice2d"].append(rmse(s2, ref))
        out["slice3d"].append(rmse(render_mode("slice3d", volume, tf, cam, step=frac)[0], ref))
        out["ea"].append(rmse(render_mode("ea", volume, tf, cam, step=frac)[0], ref))
    return out


def mode_figures(out_dir="docs/img", *, size: int = 128) -> dict:
    """Write the figures of ``docs/modes.md`` into ``out_dir`` and return their numbers
    (also written to ``modes_data.json``):

    - ``modes_ct_head.png``: every mode on the CT head (scene view 0), with timings.
    - ``modes_blob.png``: every mode on the 48³ Gaussian blob (orthographic) and the error
      maps of the EA-family modes against EA at step 1/16.
    - ``modes_slice2d_45.png``: 2D slicing of the CT head near 45°: error maps against EA
      and the error against the azimuth (with 3D slicing and EA at the same sampling).
    - ``modes_preintegration.png``: error against steps per ray, plain vs pre-integrated,
      on the sharp TF, and the images at 24 steps per ray.
    - ``modes_jitter.png``: a blob shell and the CT head at a coarse step without jitter
      (banding) and with jittered ray starts (noise), against a fine-step reference.
    """
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import auto_exposure
    from .preintegration import error_curve, render_preintegrated

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data: dict = {}

    # 1. every mode on the CT head
    vol, tf, cam = ct_head(size)
    imgs, secs = run_all_modes(vol, tf, cam, iso=_ISO_CT)
    data["ct_head"] = {"size": size, "iso": _ISO_CT, "seconds": secs,
                       "volume": list(vol.shape_xyz), "camera": cam.projection}
    _mode_grid(out / "modes_ct_head.png", imgs, secs,
               f"CT head 64×64×93, {size}² pinhole, step 0.5 (slice2d: 1 slice/voxel), "
               f"iso s = {_ISO_CT}, 2 CPU cores")

    # 2. every mode on the blob, with error maps
    blob, btf = blob_volume(48), blob_transfer()
    bcam = ortho_view(blob, size=size, margin=0.6)
    bimgs, bsecs = run_all_modes(blob, btf, bcam, iso=0.5)
    bref = render_mode("ea", blob, btf, bcam, step=1 / 16)[0]
    data["blob"] = {"size": size, "seconds": bsecs,
                    "rmse_vs_ea_step_1_16": {m: rmse(bimgs[m], bref) for m in _EA_LIKE}}
    _mode_grid(out / "modes_blob.png", bimgs, bsecs,
               f"Gaussian blob 48³, {size}² orthographic; bottom row: error against EA at "
               "step 1/16 (×exposure)", ref=bref)

    # 3. 2D slicing near 45°
    sweep = slice2d_angle_sweep(vol, tf)
    data["slice2d_sweep"] = sweep
    fig = plt.figure(figsize=(15, 5.6))
    gs = fig.add_gridspec(2, 7, width_ratios=[1, 1, 1, 1, 0.25, 1.4, 1.4])
    azs = (30.0, 44.0, 46.0, 60.0)
    exp_h = None
    for j, az in enumerate(azs):
        c = ortho_view(vol, azimuth=az, elevation=0.0, size=size, margin=0.8)
        ref = render_mode("ea", vol, tf, c, step=0.25)[0]
        t = time.perf_counter()
        s2 = render_mode("slice2d", vol, tf, c, step=1.0)[0]
        dt = time.perf_counter() - t
        exp_h = exp_h or auto_exposure(ref)
        ax = fig.add_subplot(gs[0, j])
        ax.imshow(_display(s2, exp_h))
        ax.set_title(f"slice2d {az:g}° ({dt * 1e3:.0f} ms)", fontsize=9)
        ax.axis("off")
        ax = fig.add_subplot(gs[1, j])
        ax.imshow(np.abs(s2[..., :3] - ref[..., :3]).mean(-1) * exp_h, cmap="magma", vmin=0,
                  vmax=0.15)
        ax.set_title(f"|error| RMSE {rmse(s2, ref) * exp_h:.2e}", fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(gs[:, 5:])
    hs = sweep["spacing"]
    for key, lab in (("slice2d", f"2D slicing (1 slice/voxel, {hs:g} mm apart)"),
                     ("slice3d", f"3D slicing ({hs:g} mm apart)"),
                     ("ea", f"ray caster (step {hs:g} mm)")):
        ax.plot(sweep["azimuth"], np.asarray(sweep[key]) * exp_h, ".-", label=lab)
    ax.axvline(45, color="0.6", lw=0.8)
    ax.set_xlabel("azimuth (degrees), elevation 0")
    ax.set_ylabel("RMSE vs EA at step 0.375 mm (×exposure)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.suptitle("2D texture slicing of the CT head: the stack switches axis at 45°", fontsize=10)
    fig.savefig(out / "modes_slice2d_45.png", dpi=90, bbox_inches="tight")
    plt.close(fig)

    # 4. pre-integration
    curve = error_curve()
    data["preintegration"] = curve
    from .preintegration import steps_for_error

    data["preintegration"]["steps_for_1e-3"] = {
        k: steps_for_error(curve, k, 1e-3) for k in ("plain", "preintegrated")}
    pvol, ptf = blob_volume(), sharp_transfer()
    pcam = ortho_view(pvol, size=size, margin=0.45)
    pref = render(pvol, ptf, [pcam], step=1 / 64)[0]
    p_plain = render(pvol, ptf, [pcam], step=1.0)[0]
    p_pre = render_preintegrated(pvol, ptf, [pcam], step=1.0)[0]
    e = auto_exposure(pref)
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.4))
    ax = axes[0]
    ax.loglog(curve["steps_per_ray"], curve["plain"], "o-", label="plain EA")
    ax.loglog(curve["steps_per_ray"], curve["preintegrated"], "s-", label="pre-integrated")
    ax.axhline(1e-3, color="0.6", lw=0.8)
    ax.set_xlabel("steps per ray (box edge / Δ)")
    ax.set_ylabel("RMSE vs EA step 1/64")
    ax.legend(fontsize=8)
    for ax, im, t in zip(axes[1:], (pref, p_plain, p_pre),
                         ("reference (1536 steps)", f"plain, 24 steps: {rmse(p_plain, pref):.1e}",
                          f"pre-integrated, 24 steps: {rmse(p_pre, pref):.1e}")):
        ax.imshow(_display(im, e))
        ax.set_title(t, fontsize=9)
        ax.axis("off")
    fig.suptitle("Sharp TF (two one-knot-wide κ peaks) on the 24³ blob", fontsize=10)
    fig.savefig(out / "modes_preintegration.png", dpi=90, bbox_inches="tight")
    plt.close(fig)

    # 5. jitter: banding vs noise, on a blob shell (clear rings) and on the CT head
    jblob = blob_volume(48)
    sk = np.linspace(0.0, 1.0, 64)
    kk = 0.6 * np.exp(-((sk - 0.5) / 0.06) ** 2)
    shell = TransferFunction(np.stack([0.3 + 0.7 * sk, np.full_like(sk, 0.6), 1 - sk], 1)
                             * kk[:, None], kk)
    jcam = Camera(tuple(jblob.center + np.array([0.0, -40.0, 25.0])), tuple(jblob.center),
                  width=size, height_px=size, fov=18.0)
    rows = (("blob 48³, shell TF", jblob, shell, jcam, 2.0, 0.1),
            ("CT head", vol, tf, cam, 4.0, 0.25))
    fig, axes = plt.subplots(2, 4, figsize=(13, 7.0))
    data["jitter"] = {}
    for (name, v, t_, c, coarse, fine), axrow in zip(rows, axes):
        jref = render(v, t_, [c], step=fine)[0]
        j0 = render(v, t_, [c], step=coarse)[0]
        j1 = render(v, t_, [c], step=coarse, jitter_seed=1)[0]
        j16 = np.mean([render(v, t_, [c], step=coarse, jitter_seed=sd)[0] for sd in range(16)], 0)
        e = auto_exposure(jref)
        world = v.step_length(coarse)
        data["jitter"][name] = {"step": coarse, "step_world": world, "reference_step": fine,
                                "rmse_plain": rmse(j0, jref), "rmse_jitter": rmse(j1, jref),
                                "rmse_jitter_mean16": rmse(j16, jref)}
        for ax, im, t in zip(axrow, (j0, j1, j16, jref),
                             (f"{name}: step {coarse:g} ({world:.3g}), no jitter\n"
                              f"banding, RMSE {rmse(j0, jref):.2e}",
                              f"jittered starts: noise\nRMSE {rmse(j1, jref):.2e}",
                              f"mean of 16 jittered\nRMSE {rmse(j16, jref):.2e}",
                              f"reference, step {fine:g}")):
            ax.imshow(_display(im, e))
            ax.set_title(t, fontsize=9)
            ax.axis("off")
    fig.savefig(out / "modes_jitter.png", dpi=90, bbox_inches="tight")
    plt.close(fig)

    (out / "modes_data.json").write_text(json.dumps(data, indent=1, default=float))
    return data
