"""``dvr crosscheck``: a scene rendered by dvr and by Mitsuba 3, compared statistically.

Two modes (``--mode``):

- ``transmittance`` (default): Mitsuba's stock ``volpath`` (or ``prbvolpath``) with albedo
  0, lit from behind by a white constant environment, renders the transmittance T. The
  extinction grid holds the scene's κ(s) **per voxel** (optionally ``--upsample``× finer),
  and dvr renders *the same field*: the volume of per-voxel κ values with s = κ/κ_max and
  the linear transfer function κ(s) = κ_max·s, so that dvr's κ at any point is the
  trilinear interpolation of the per-voxel κ — exactly what Mitsuba's ``gridvolume``
  computes. This is "the scene's κ made linear" without changing the images much: the
  only difference from the scene's own model (κ of the interpolated s) is the order of
  interpolation and transfer function, reported as ``interpolation_effect`` (max |ΔT|).
- ``emission``: the ``dvr_emission`` integrator (``dvr.mitsuba``) with the scene's
  background. Mitsuba interpolates κ(s) and q(s) per voxel, dvr applies the transfer
  function to the interpolated s; the two agree exactly for an affine transfer function,
  so by default (``--tf affine``) the scene's TF is replaced by its best affine fit
  (least squares over the voxels' s values, endpoints clipped to ≥ 0). ``--tf scene``
  keeps the scene's TF (the check then also sees the interpolation-order difference,
  which ``--upsample 2`` or ``4`` reduces but does not remove).

Both renderers see the pixel the same way: Mitsuba's box filter averages each pixel, and
dvr renders ``--supersample``² sub-pixel centres per pixel and averages them, with a fine
step (``--step``, default 0.1) so that quadrature error is far below the Monte Carlo noise.
Mitsuba renders ``--batches`` independent batches (seeds) of spp/batches samples; their
spread gives each pixel's standard error, and `dvr.mitsuba.compare_mc` checks the
mean bias (within 3 standard errors) and the per-pixel z-scores (mean ≈ 0, std ≈ 1, max
|z| below the Bonferroni bound).

Outputs in ``--out`` (each written atomically): ``dvr.exr`` (RGBA), ``mitsuba.exr`` (RGB
mean), ``mitsuba_se.exr`` (per-channel standard error), ``error.png`` (signed difference
Mitsuba − dvr, channel mean; blue < 0 < red, scaled to ±max|Δ|, with its colour bar),
``zscore.png`` (per-pixel z, ±4, grey where left out, with its colour bar),
``metrics.json`` and ``report.html`` — one self-contained page (images embedded) with the
two renderings, the standard-error, error and z-score maps with their colour scales and
the statistics and checks of ``metrics.json``. Exit status 0 when the check passes, 1
when it fails.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import bad
from ..io import atomic_write_bytes, auto_exposure, tonemap, write_exr
from ..io import html as H
from ..model import TransferFunction, Volume
from . import mitsuba as dm


def _log(progress, msg: str) -> None:
    if progress:
        print(f"[crosscheck] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------
# the model both renderers see
# ---------------------------------------------------------------------------------------
def affine_fit(volume: Volume, tf: TransferFunction) -> TransferFunction:
    """The affine transfer function closest to ``tf`` over the volume's voxels.

    Per channel of q and for κ, ``f(s) ≈ f_0·(1 − s) + f_1·s`` by least squares over the
    voxels' s values; an endpoint that comes out negative is set to 0 and the other refitted
    (an affine function with endpoints ≥ 0 is ≥ 0 on [0, 1]). Returns a 2-knot TF."""
    s = volume.normalized().ravel().astype(np.float64)
    A = np.stack([1 - s, s], axis=1)

    def fit(y):
        c, *_ = np.linalg.lstsq(A, y, rcond=None)
        if c[0] < 0:
            c = np.array([0.0, max(0.0, float(s @ y) / max(float(s @ s), 1e-300))])
        elif c[1] < 0:
            a = 1 - s
            c = np.array([max(0.0, float(a @ y) / max(float(a @ a), 1e-300)), 0.0])
        return c

    k = fit(tf.absorption_at(s))
    qs = tf.emission_at(s)
    q = np.stack([fit(qs[:, c]) for c in range(3)], axis=1)
    return TransferFunction(q, k)


def baked_kappa_model(volume: Volume, tf: TransferFunction, upsample: int = 1):
    """(volume, tf) for dvr whose κ field equals the trilinear interpolation of the
    per-voxel κ(s) grid that Mitsuba sees (emission 0). Returns ``(Volume, TF, κ_max)``."""

    kap = dm.kappa_grid(volume, tf, upsample)
    kmax = float(kap.max())
    top = kmax if kmax > 0 else 1.0
    sp = tuple(v / int(upsample) for v in volume.spacing)
    vol = Volume(kap, sp, volume.origin, (0.0, top), name=f"{volume.name}-kappa")
    return vol, TransferFunction(np.zeros((2, 3)), np.array([0.0, top])), kmax


# ---------------------------------------------------------------------------------------
# images
# ---------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig, dpi: int = 100) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def map_figure(values, title: str, label: str, *, vmax=None, cmap: str = "RdBu_r",
               symmetric: bool = True):
    """A matplotlib figure of one (H, W) map with its title and a labelled colour bar.

    ``symmetric``: the scale is ±``vmax`` (default max |value|), a diverging colour map
    centred on 0; otherwise 0..``vmax``. NaN pixels (left out of a statistic) are grey."""
    plt = _plt()
    v = np.asarray(values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    top = float(vmax) if vmax is not None else (float(np.abs(finite).max()) if finite.size else 1.0)
    top = top if np.isfinite(top) and top > 0 else 1.0
    cm = plt.get_cmap(cmap).with_extremes(bad="0.6")
    h, w = v.shape
    fig, ax = plt.subplots(figsize=(3.6 * max(w / h, 0.6) + 1.1, 3.6))
    im = ax.imshow(np.ma.masked_invalid(v), cmap=cm, vmin=-top if symmetric else 0.0, vmax=top,
                   interpolation="nearest")
    ax.set_title(title, fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03, format="%.2g")
    cb.set_label(label, fontsize=9)
    cb.ax.tick_params(labelsize=8)
    return fig


def image_figure(rgb, title: str, exposure: float):
    """A matplotlib figure of one RGB image (tone-mapped at ``exposure``) with its title."""
    plt = _plt()
    t = tonemap(np.asarray(rgb, dtype=np.float64)[..., :3], exposure)
    h, w = t.shape[:2]
    fig, ax = plt.subplots(figsize=(3.6 * max(w / h, 0.6), 3.6))
    ax.imshow(t, interpolation="nearest")
    ax.set_title(title, fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])
    return fig


def _report_html(metrics: dict, pictures: dict) -> str:
    """The crosscheck page: ``pictures`` maps a caption to PNG bytes."""
    m = metrics
    verdict = ('<p class="pass">PASSED</p>' if m.get("passed") else '<p class="fail">FAILED</p>')
    checks = m.get("checks") or {}
    what = {"bias": "mean bias within 3 standard errors (or below the relative floor)",
            "z_mean": "mean per-pixel z ≈ 0 (within 4/√N)",
            "z_std": "std of per-pixel z ≈ 1 (within 0.1 + 4/√(2N))",
            "z_max": "max |z| below the Bonferroni bound"}
    ck = H.table([(k, "pass" if v else "FAIL", what.get(k, "")) for k, v in checks.items()],
                 ("check", "result", "meaning"))
    stats = [(k, H.fmt(m[k])) for k in (
        "mean_bias", "bias_se", "bias_in_se", "bias_z", "mean_bias_rgb", "mean_reference", "rmse",
        "median_se", "z_mean", "z_std", "z_max_abs", "z_max_allowed", "z_pixels", "pixels",
        "excluded_max_abs_diff", "interpolation_effect", "kappa_max") if k in m]
    setup = [(k, H.fmt(m[k])) for k in (
        "mode", "integrator", "tf", "spp", "batches", "width", "height", "camera", "dvr_step",
        "supersample", "upsample", "background", "seed", "time_dvr_s", "time_mitsuba_s",
        "time_mitsuba_load_s") if k in m]
    figs = "".join(H.figure(png, cap) for cap, png in pictures.items())
    body = (H.section("Verdict", verdict + ck)
            + H.section("Images and maps", figs)
            + H.section("Statistics", H.table(stats, ("statistic", "value"))
                        + '<p class="note">Differences are Mitsuba mean − dvr (channel mean); z = '
                          'difference / standard error of the Mitsuba mean over the batches, grey '
                          'where a pixel is left out (no spread, or too few distinct batches).</p>')
            + H.section("Set-up", H.table(setup, ("setting", "value")))
            + H.section("metrics.json", "<details><summary>all of it</summary><pre>"
                        + H.esc(json.dumps(m, indent=1)) + "</pre></details>"))
    title = f"dvr crosscheck — {m.get('mode', '')}"
    sub = (f"{m.get('integrator', '')}, {m.get('spp', '?')} spp in {m.get('batches', '?')} batches, "
           f"{m.get('width', '?')}×{m.get('height', '?')} px")
    return H.page(title, body, subtitle=sub)


def _render_dvr(volume, tf, camera, *, step, background, supersample):
    return dm.dvr_pixel_average(volume, tf, camera, step=step, background=background,
                                supersample=supersample)


# ---------------------------------------------------------------------------------------
# the check
# ---------------------------------------------------------------------------------------
def crosscheck(scene, spp: int, out_dir, *, mode: str = "transmittance",
               integrator: str | None = None, camera: int = 0, width: int | None = None,
               batches: int = 16, step: float = 0.1, supersample: int = 16, upsample: int = 1,
               tf: str | None = None, seed: int = 0, progress: bool = True) -> dict:
    """Render ``scene`` (``.volume``, ``.transfer``, ``.cameras``, ``.settings``) with
    dvr and Mitsuba and compare (module docstring). Returns the metrics dict, also written
    to ``out_dir/metrics.json``; ``metrics["passed"]`` is the verdict.

    Args:
        spp: Mitsuba samples per pixel in all (``batches`` batches of spp/batches).
        mode: ``"transmittance"`` or ``"emission"``.
        integrator: ``"volpath"`` (default) or ``"prbvolpath"`` for transmittance; emission
            always uses ``"dvr_emission"``.
        camera: index of the scene camera; ``width``: render at this width (height scaled
            to keep the aspect; default the camera's size).
        step: dvr step (fraction of the smallest spacing); supersample: dvr sub-pixels per
            axis; upsample: Mitsuba grid refinement (`dvr.mitsuba.resample_s`).
        tf: emission mode only: ``"affine"`` (default) or ``"scene"``.
        seed: Mitsuba seed base.
    """

    f = "crosscheck"
    if mode not in ("transmittance", "emission"):
        raise bad(f, "mode", mode, "'transmittance' or 'emission'")
    if mode == "transmittance":
        integrator = integrator or "volpath"
        if integrator not in ("volpath", "prbvolpath"):
            raise bad(f, "integrator", integrator, "'volpath' or 'prbvolpath' in transmittance mode")
        if tf not in (None, "scene"):
            raise bad(f, "tf", tf, "no --tf in transmittance mode (the scene's κ is baked per voxel)")
    else:
        if integrator not in (None, "dvr_emission"):
            raise bad(f, "integrator", integrator, "'dvr_emission' (the only emission integrator)")
        integrator = "dvr_emission"
        tf = tf or "affine"
        if tf not in ("affine", "scene"):
            raise bad(f, "tf", tf, "'affine' or 'scene'")
    if scene.transfer is None:
        raise bad(f, "scene.transfer", None, "a scene with a [transfer] table")
    cams = list(scene.cameras)
    if not (0 <= int(camera) < len(cams)):
        raise bad(f, "camera", camera, f"a camera index in [0, {len(cams) - 1}]")
    if int(spp) < int(batches) or int(batches) < 2:
        raise bad(f, "spp", spp, f"at least batches = {batches} (>= 2) samples per pixel")
    cam = cams[int(camera)]
    if width is not None:
        w = int(width)
        if w < 1:
            raise bad(f, "width", width, "a width in pixels >= 1")
        cam = cam.with_size(w, max(1, round(w * cam.height_px / cam.width)))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vol, stf = scene.volume, scene.transfer
    _log(progress, f"{mode}: {cam.width}x{cam.height_px} px, {spp} spp in {batches} batches, "
                   f"integrator {integrator}, dvr step {step} ss {supersample}")

    extra = {}
    if mode == "transmittance":
        background = (1.0, 1.0, 1.0)
        mvol, mtf, kmax = baked_kappa_model(vol, stf, upsample)
        dvr_vol, dvr_tf = mvol, mtf
        mi_vol, mi_tf, mi_up = mvol, mtf, 1  # the baked grid already carries the upsampling
        extra["kappa_max"] = kmax
    else:
        background = scene.settings.background
        use_tf = affine_fit(vol, stf) if tf == "affine" else stf
        dvr_vol, dvr_tf = vol, use_tf
        mi_vol, mi_tf, mi_up = vol, use_tf, upsample
        extra["tf"] = tf
        if tf == "affine":
            extra["affine_tf"] = use_tf.to_dict()

    t0 = time.perf_counter()
    ref = _render_dvr(dvr_vol, dvr_tf, cam, step=step, background=background,
                      supersample=supersample)
    t_dvr = time.perf_counter() - t0
    _log(progress, f"dvr: {t_dvr:.2f} s")

    if mode == "transmittance":
        # how far the baked field is from the scene's own model (κ of interpolated s)
        own = _render_dvr(vol, TransferFunction(np.zeros_like(stf.emission), stf.absorption), cam,
                          step=step, background=background, supersample=min(4, supersample))
        extra["interpolation_effect"] = float(np.abs(own[..., 3] - ref[..., 3]).max())

    t0 = time.perf_counter()
    msc = dm.mitsuba_scene(mi_vol, mi_tf, cam, spp=max(1, int(spp) // int(batches)),
                           background=background, upsample=mi_up, integrator=integrator)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    mean, se, bt = dm.render_batches(
        msc, int(spp), int(batches), seed=seed,
        progress=(lambda b, B: _log(progress, f"mitsuba batch {b}/{B}")) if progress else None)
    t_mi = time.perf_counter() - t0
    _log(progress, f"mitsuba: {t_mi:.2f} s (+{t_load:.2f} s scene load)")

    st = dm.compare_mc(bt, ref[..., :3])
    zmap, dmap = st.pop("z_map"), st.pop("diff_map")
    metrics = {
        "mode": mode, "integrator": integrator, "spp": int(spp), "batches": int(batches),
        "width": cam.width, "height": cam.height_px, "camera": int(camera),
        "dvr_step": float(step), "supersample": int(supersample), "upsample": int(upsample),
        "background": list(background), "seed": int(seed),
        "time_dvr_s": t_dvr, "time_mitsuba_s": t_mi, "time_mitsuba_load_s": t_load,
        **extra, **st,
    }
    write_exr(out / "dvr.exr", ref.astype(np.float32))
    write_exr(out / "mitsuba.exr", mean.astype(np.float32))
    write_exr(out / "mitsuba_se.exr", se.astype(np.float32))
    dm_ = dmap.mean(axis=2)
    err_png = _png(map_figure(dm_, "error: Mitsuba mean − dvr", "signed difference (channel mean)"))
    z_png = _png(map_figure(zmap, "z-score per pixel", "z = difference / standard error", vmax=4.0))
    atomic_write_bytes(out / "error.png", err_png)
    atomic_write_bytes(out / "zscore.png", z_png)
    atomic_write_bytes(out / "metrics.json", (json.dumps(metrics, indent=2) + "\n").encode())
    e = auto_exposure(ref[..., :3])
    pictures = {
        "dvr (pixel average of the sub-pixel renders)": _png(image_figure(ref, "dvr", e)),
        f"Mitsuba 3 mean of {batches} batches (dvr's exposure)": _png(image_figure(mean, "Mitsuba mean", e)),
        "standard error of the Mitsuba mean (channel mean)":
            _png(map_figure(se.mean(axis=2), "standard error", "standard error (channel mean)",
                            cmap="viridis", symmetric=False)),
        "signed error, Mitsuba − dvr, scaled to ±max|Δ|": err_png,
        "z-score map, ±4 (grey: left out)": z_png,
    }
    H.write_page(out / "report.html", _report_html(metrics, pictures))
    _log(progress, dm.format_stats(mode, st))
    _log(progress, f"{'PASSED' if metrics['passed'] else 'FAILED'}; wrote {out}")
    return metrics
