"""The scattering study of ``docs/scattering.md``: how far the emission–absorption image
is from Mitsuba's with scattering (run by ``docs/figures/make.py --only scattering``)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dvr.io import atomic_path, atomic_write_bytes, load_scene, write_png  # noqa: E402
from dvr.model import TransferFunction  # noqa: E402
from dvr.verify import mitsuba as dm  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def scattering_study(out_dir, *, width: int = 96, spp: int = 1024, kappa_per_s: float = 0.02,
                     albedos=(0.5, 0.9), seed: int = 0, progress: bool = True) -> dict:
    """How far the emission–absorption image is from Mitsuba's with scattering.

    The CT head of ``scenes/ct_head.toml`` (upright; its view 0, looking at the face, at
    ``width``² pixels), κ = σ_t = ``kappa_per_s``·s (linear, so both renderers see the same
    field), no emission, lit by a white constant environment (background 1). For each albedo
    a, Mitsuba's ``volpath`` renders single scattering (max_depth 2) and all orders
    (max_depth −1, Russian roulette from depth 5); they are compared with two EA images:
    dvr with κ = σ_t (what the model does: out-scattering folded into κ, in-scattering
    missing) and dvr with κ = σ_a = (1 − a)·σ_t (the other extreme: every scattered photon
    assumed to continue forward). An albedo-0 row is the Monte Carlo noise floor. Writes
    ``scattering_montage.png``, ``scattering_*.png`` and ``scattering.md`` (the table) into
    ``out_dir``; returns ``{"rows": [...], "table": markdown}``. Values are the mean of R,
    G, B (all grey here); "recovered" is Σ(Mitsuba − EA)/Σ(1 − EA), the share of the light
    that EA removes by extinction which scattering brings back."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vol, cam = _study_view(width)
    mi = dm.load_mitsuba()
    bg = (1.0, 1.0, 1.0)

    def ea_image(kappa):
        tf = TransferFunction(np.zeros((2, 3)), np.array([0.0, kappa]))
        return dm.dvr_pixel_average(vol, tf, cam, step=0.1, background=bg,
                                    supersample=4)[..., :3].mean(2)

    def mitsuba_image(albedo, max_depth):
        tf = TransferFunction(np.zeros((2, 3)), np.array([0.0, kappa_per_s]))
        sc = dm.mitsuba_scene(vol, tf, cam, spp=spp, background=bg, albedo=albedo,
                              max_depth=max_depth)
        t0 = time.perf_counter()
        img = np.array(mi.render(sc, spp=spp, seed=seed), dtype=np.float64).mean(2)
        return img, time.perf_counter() - t0

    ea = ea_image(kappa_per_s)
    lost = 1.0 - ea
    img0, t = mitsuba_image(0.0, 1)
    rows = [_row(0.0, "none (albedo 0)", img0, ea, ea, lost, t)]
    _log(progress, f"albedo 0: mean diff {rows[-1]['mean_diff']:+.4f} ({t:.1f} s)")
    panels = []
    for a in albedos:
        ea_a = ea_image((1 - a) * kappa_per_s)
        got = {}
        for md, name in ((2, "single"), (-1, "multiple")):
            img, t = mitsuba_image(a, md)
            got[name] = img
            rows.append(_row(a, name, img, ea, ea_a, lost, t))
            _log(progress, f"albedo {a} {name}: mean diff {rows[-1]['mean_diff']:+.4f} ({t:.1f} s)")
            tag = f"a{str(a).replace('.', '')}_{name}"
            write_png(out / f"scattering_{tag}.png", np.repeat(img[..., None], 3, 2), exposure=1.0)
        panels.append((a, ea_a, got))
    write_png(out / "scattering_ea.png", np.repeat(ea[..., None], 3, 2), exposure=1.0)

    # montage: one row per albedo
    cols = ["EA, κ = σ_t", "Mitsuba, single", "Mitsuba, multiple", "EA, κ = σ_a",
            "single − EA(σ_t)", "multiple − EA(σ_t)", "multiple − EA(σ_a)"]
    dmax = max(float(np.abs(g["multiple"] - ea).max()) for _, _, g in panels)
    fig, ax = plt.subplots(len(panels), len(cols),
                           figsize=(1.75 * len(cols) + 1.0, 1.9 * len(panels) + 0.3), squeeze=False,
                           layout="constrained")
    for r, (a, ea_a, g) in enumerate(panels):
        ims = [ea, g["single"], g["multiple"], ea_a]
        diffs = [g["single"] - ea, g["multiple"] - ea, g["multiple"] - ea_a]
        for j, im in enumerate(ims):
            ax[r, j].imshow(im, cmap="gray", vmin=0, vmax=1)
        for j, dimg in enumerate(diffs):
            h = ax[r, 4 + j].imshow(dimg, cmap="RdBu_r", vmin=-dmax, vmax=dmax)
        for j in range(len(cols)):
            ax[r, j].set_xticks([])
            ax[r, j].set_yticks([])
            ax[r, j].set_title(cols[j] if r == 0 else "", fontsize=8)
        ax[r, 0].set_ylabel(f"albedo {a}", fontsize=9)
    fig.colorbar(h, ax=ax.ravel().tolist(), shrink=0.8, label="ΔI (background = 1)")
    with atomic_path(out / "scattering_montage.png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)

    lines = ["| albedo | scattering | mean I | mean ΔI vs EA(σ_t) | max ΔI | RMSE vs EA(σ_t) | "
             "recovered | mean ΔI vs EA(σ_a) | RMSE vs EA(σ_a) | Mitsuba time |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['albedo']} | {r['paths']} | {r['mean']:.4f} | {r['mean_diff']:+.4f} | "
                     f"{r['max_diff']:+.4f} | {r['rmse']:.4f} | {100 * r['recovered']:.1f} % | "
                     f"{r['mean_diff_sigma_a']:+.4f} | {r['rmse_sigma_a']:.4f} | {r['time_s']:.1f} s |")
    text = (f"CT head (scenes/ct_head.toml, view 0), κ = σ_t = {kappa_per_s}·s per mm, white "
            f"constant environment, {cam.width}×{cam.height_px} px, {spp} spp (Mitsuba volpath, "
            f"llvm_ad_rgb); EA mean I = {ea.mean():.4f}, mean extinguished 1 − I = "
            f"{lost.mean():.4f}.\n\n" + "\n".join(lines) + "\n")
    atomic_write_bytes(out / "scattering.md", text.encode())
    return {"rows": rows, "table": text}


def _row(a, paths, img, ea, ea_a, lost, t):
    d = img - ea
    return {"albedo": a, "paths": paths, "mean": float(img.mean()), "mean_diff": float(d.mean()),
            "max_diff": float(d.flat[np.argmax(np.abs(d))]), "rmse": float(np.sqrt(np.mean(d ** 2))),
            "recovered": float(d.sum() / max(lost.sum(), 1e-12)),
            "mean_diff_sigma_a": float((img - ea_a).mean()),
            "rmse_sigma_a": float(np.sqrt(np.mean((img - ea_a) ** 2))), "time_s": float(t)}


def _study_view(width: int):
    """The upright CT head and view 0 of ``scenes/ct_head.toml`` at ``width``² pixels."""
    scene = load_scene(ROOT / "scenes" / "ct_head.toml")
    return scene.volume, scene.cameras[0].with_size(int(width), int(width))


def _log(progress, msg: str) -> None:
    if progress:
        print(f"[scattering] {msg}", file=sys.stderr, flush=True)
