"""The figures of ``docs/modes.md``: every mode on the CT head and on a blob, 2D slicing
near 45°, pre-integration's error curve, jitter against banding (run by
``docs/figures/make.py --only modes``)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dvr import render  # noqa: E402
from dvr.analytic import blob_transfer, blob_volume, ortho_view, sharp_transfer  # noqa: E402
from dvr.io import auto_exposure, load_scene, tonemap  # noqa: E402
from dvr.model import Camera, TransferFunction  # noqa: E402
from dvr.modes import MODES, render_mode  # noqa: E402
from dvr.modes.preintegration import error_curve, render_preintegrated, steps_for_error  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def rmse(a, b) -> float:
    """RMS difference of the RGB channels of two images."""
    return float(np.sqrt(np.mean((np.asarray(a)[..., :3] - np.asarray(b)[..., :3]) ** 2)))


#: modes whose RGB is EA radiance (shown at one shared exposure)
_EA_LIKE = ("ea", "ea_shaded", "preintegrated", "slice2d", "slice3d", "splat")
_ISO_CT = 0.33  # bone (s = v/4095: bone 1300–2600 ↔ s 0.32–0.63)


def ct_head(size: int = 128):
    """``(volume, tf, camera)`` of ``scenes/ct_head.toml``: view 0 (the face) at size²."""
    sc = load_scene(ROOT / "scenes" / "ct_head.toml")
    return sc.volume, sc.transfer, sc.cameras[0].with_size(size, size)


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
    return tonemap(np.asarray(img, dtype=np.float64)[..., :3], exposure)


def _mode_grid(path, imgs, secs, title, ref=None):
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
