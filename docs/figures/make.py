"""Regenerate every picture and every generated table of the documentation.

    .venv/bin/python docs/figures/make.py                      # everything (~10 min on 2 cores)
    .venv/bin/python docs/figures/make.py --only gallery,fit   # some parts
    .venv/bin/python docs/figures/make.py --skip modes,scattering
    .venv/bin/python docs/figures/make.py --only bench    # tables from docs/generated/bench/*.json

Parts (``--only``/``--skip`` take comma-separated names, in this order):

=============  ==========================================================================
part           writes (images into ``--img-dir``, default ``docs/img``; tables into
               ``docs/generated``)
=============  ==========================================================================
gallery        ``gallery_ct_head.png``, ``gallery_ct_chest.png``, ``gallery_analytic.png``
               (four views of each shipped scene, its own transfer function) and
               ``gallery_tf.png`` (each scene's κ(s) and colour q/κ over its voxel
               histogram)
over           ``gallery_over.png``: the over operator with the lecture's numbers, front
               to back and back to front
steps          ``gallery_steps.png`` + ``generated/gallery_steps.md``: the CT head at
               step 4 … 0.25 voxel against step 1/16 (error maps, RMSE, time)
preint         ``gallery_preintegration.png`` + ``generated/gallery_preint.md``: plain
               vs pre-integrated EA on the CT head at coarse steps
fit            ``gallery_fit_tf.png``, ``gallery_fit_loss.png``,
               ``gallery_fit_train.png``, ``gallery_fit_heldout.png`` +
               ``generated/gallery_fit.md``: an LM fit on ``scenes/analytic.toml``
               through ``fit``'s Python API (the plots of ``fit.report``)
mitsuba        ``gallery_mitsuba.png`` + ``generated/gallery_mitsuba.md``: ``dvr
               crosscheck`` of the CT head (transmittance and emission) with Mitsuba 3:
               both images, the signed difference and the per-pixel z-scores
bench          ``bench_speed.png``, ``bench_fit.png``, ``bench_diffdvr.png`` +
               ``generated/bench_*.md``: the tables of ``docs/benchmarks.md`` and
               ``docs/fitting.md`` from the JSON that ``bench/all.sh`` wrote into
               ``docs/generated/bench/`` (or ``--bench-json DIR``); it runs nothing
modes          ``modes_*.png`` and ``modes_data.json`` of ``docs/modes.md``:
               ``docs/figures/modes.py`` (about a minute)
scattering     ``scattering_montage.png`` of ``docs/scattering.md``:
               ``docs/figures/scattering.py`` (about 30 s)
=============  ==========================================================================

Every image is an 8-bit PNG kept small (renders at 96–256 pixels, figures at 80–100
dpi); the script prints the size of each file it writes. Timings in the generated tables
are wall-clock seconds on this machine, so they depend on its load (the bench JSON
records the load average).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

SCENES = ROOT / "scenes"
PARTS = ("gallery", "over", "steps", "preint", "fit", "mitsuba", "bench", "modes", "scattering")


# ---------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------
class Context:
    def __init__(self, img_dir: Path, gen_dir: Path, quick: bool, bench_json: Path | None):
        self.img, self.gen, self.quick, self.bench_json = img_dir, gen_dir, quick, bench_json
        self.written: list[Path] = []

    def note(self, path: Path) -> None:
        path = Path(path)
        self.written.append(path)
        log(f"  wrote {_rel(path)} ({path.stat().st_size / 1024:.0f} KB)")


def log(msg: str) -> None:
    try:
        from tqdm import tqdm

        tqdm.write(f"[figures] {msg}", file=sys.stderr)
    except ImportError:  # pragma: no cover
        print(f"[figures] {msg}", file=sys.stderr, flush=True)


def _rel(p: Path) -> str:
    try:
        return str(Path(p).resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(ctx: Context, fig, name: str, dpi: int = 90) -> None:
    plt = _plt()
    path = ctx.img / name
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    _shrink_png(path)
    ctx.note(path)


def _shrink_png(path: Path) -> None:
    """Re-encode a matplotlib PNG as 8-bit RGB with maximal zlib compression."""
    from PIL import Image

    im = Image.open(path)
    if im.mode == "RGBA":
        bg = Image.new("RGB", im.size, (255, 255, 255))
        bg.paste(im, mask=im.split()[3])
        im = bg
    im.convert("RGB").save(path, format="PNG", optimize=True)


def _write_text(ctx: Context, name: str, text: str) -> None:
    path = ctx.gen / name
    path.write_text(text)
    ctx.note(path)


def _display(img, exposure):
    """uint8 sRGB of an RGBA/RGB float image at ``exposure`` (dvr.io.tonemap)."""
    from dvr.io import tonemap

    return tonemap(np.asarray(img, dtype=np.float64)[..., :3], exposure)


def _strip(images, exposure, gap: int = 4) -> np.ndarray:
    """Images side by side (same height), white gaps, one shared exposure."""
    tiles = [_display(im, exposure) for im in images]
    h = tiles[0].shape[0]
    white = np.full((h, gap, 3), 255, np.uint8)
    parts = []
    for i, t in enumerate(tiles):
        parts += ([white] if i else []) + [t]
    return np.concatenate(parts, axis=1)


def _rmse(a, b) -> float:
    a, b = np.asarray(a, np.float64)[..., :3], np.asarray(b, np.float64)[..., :3]
    return float(np.sqrt(np.mean((a - b) ** 2)))


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


from benchmarks import fmt as _fmt  # noqa: E402  (one number and table format for every generated table)
from benchmarks import table as _table  # noqa: E402


GENERATED_NOTE = ("<!-- generated by docs/figures/make.py ({part}); do not edit, rerun "
                  "`.venv/bin/python docs/figures/make.py --only {part}` -->\n")


# ---------------------------------------------------------------------------------------
# gallery: the shipped scenes with their own transfer functions
# ---------------------------------------------------------------------------------------
def part_gallery(ctx: Context) -> None:
    from dvr.io import auto_exposure, load_scene, write_png

    plt = _plt()
    sizes = {"ct_head": 192, "ct_chest": 256, "analytic": 128}
    if ctx.quick:
        sizes = {k: 96 for k in sizes}
    loaded = {}
    for name, size in sizes.items():
        sc = load_scene(SCENES / f"{name}.toml")
        cams = [sc.cameras[i].with_size(size, size) for i in (0, 2, 4, 6)]
        imgs, dt = _timed(lambda: sc.render(cameras=cams))
        e = auto_exposure(np.concatenate([im[..., :3] for im in imgs], axis=1))
        path = ctx.img / f"gallery_{name}.png"
        write_png(path, _strip(imgs, e))
        ctx.note(path)
        log(f"  {name}: 4 views of {size}² in {dt:.2f} s")
        loaded[name] = sc

    # transfer functions over the voxel histograms
    fig = plt.figure(figsize=(14, 3.9))
    gs = fig.add_gridspec(2, 3, height_ratios=[1, 0.09], hspace=0.42, wspace=0.5)
    titles = {"ct_head": "CT head (κ, q per mm)", "ct_chest": "CT chest (κ, q per mm)",
              "analytic": "analytic blobs (κ, q per voxel)"}
    for j, (name, sc) in enumerate(loaded.items()):
        ax = fig.add_subplot(gs[0, j])
        tf, vol = sc.transfer, sc.volume
        counts, edges = np.histogram(vol.normalized().ravel(), bins=128, range=(0, 1))
        hx = ax.twinx()
        hx.fill_between(0.5 * (edges[:-1] + edges[1:]), np.maximum(counts, 0.5), 0.5,
                        step="mid", color="0.85", lw=0)
        hx.set_yscale("log")
        hx.set_ylabel("voxels per bin", color="0.5", fontsize=8)
        ax.set_zorder(hx.get_zorder() + 1)
        ax.patch.set_visible(False)
        s = np.linspace(0, 1, 512)
        k, q = tf.absorption_at(s), tf.emission_at(s)
        ax.plot(s, k, "k-", lw=1.4, label="κ(s)")
        for c, colour in enumerate(("tab:red", "tab:green", "tab:blue")):
            ax.plot(s, q[:, c], "--", color=colour, lw=0.9, label=f"q_{'RGB'[c]}(s)")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, None)
        ax.set_ylabel("per world unit", fontsize=8)
        ax.set_title(titles[name], fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
        ax.tick_params(labelsize=7, labelbottom=False)
        # what a slab ten voxels thick shows over black: colour q/κ, opacity 1 − e^{−κ·L}
        L = 10 * min(vol.spacing)
        alpha = 1 - np.exp(-k * L)
        col = np.where(k[:, None] > 0, q / np.maximum(k, 1e-300)[:, None], 0) * alpha[:, None]
        bx = fig.add_subplot(gs[1, j])
        bx.imshow(np.clip(col, 0, 1)[None], aspect="auto", extent=(0, 1, 0, 1))
        bx.set_yticks([])
        bx.tick_params(labelsize=7)
        bx.set_xlabel(f"s (normalized value); strip: a slab {L:.3g} {'mm' if name != 'analytic' else 'voxels'}"
                      " thick over black", fontsize=8)
    fig.suptitle("The scenes' skin-and-bone transfer functions over the histogram of the "
                 "voxels' s (grey, log scale)", fontsize=9)
    _save(ctx, fig, "gallery_tf.png", dpi=80)


# ---------------------------------------------------------------------------------------
# over: the lecture's worked example
# ---------------------------------------------------------------------------------------
def part_over(ctx: Context) -> None:
    from matplotlib.patches import Rectangle

    from dvr.model import over, over_premultiplied

    plt = _plt()
    red, green, cyan = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 1.0, 1.0])
    gr, a_gr = over(green, 0.4, red, 0.9)                                 # (0.54, 0.4, 0), 0.94
    cgr, a_cgr = over_premultiplied(0.4 * cyan, 0.4, gr, a_gr)             # (0.324, 0.64, 0.4)
    grc, a_grc = over_premultiplied(gr, a_gr, 0.4 * cyan, 0.4)             # cyan behind
    # front to back with (C, T) and back to front with C' (the lecture's two loops)
    layers = [(cyan, 0.4), (green, 0.4), (red, 0.9)]                      # front first
    C, T, f2b = np.zeros(3), 1.0, []
    for c, a in layers:
        C, T = C + T * a * c, T * (1 - a)
        f2b.append((C.copy(), 1 - T))
    Cb, Ab, b2f = np.zeros(3), 0.0, []
    for c, a in reversed(layers):
        Cb, Ab = a * c + (1 - a) * Cb, a + (1 - a) * Ab
        b2f.append((Cb.copy(), Ab))
    assert np.allclose(f2b[-1][0], cgr) and np.allclose(b2f[-1][0], cgr)

    def swatch(ax, x, y, C, a, label):
        """An opacity-weighted colour C with alpha a, seen over a checkerboard B:
        displayed = C + (1 − a)·B."""
        for i in range(6):
            for j in range(6):
                g = 0.75 if (i + j) % 2 else 1.0
                ax.add_patch(Rectangle((x + i / 6, y + j / 6), 1 / 6, 1 / 6, lw=0,
                                       color=np.clip(C + (1 - a) * g, 0, 1)))
        ax.add_patch(Rectangle((x, y), 1, 1, fill=False, lw=0.8, color="0.3"))
        ax.text(x + 0.5, y - 0.12, label, ha="center", va="top", fontsize=8)

    fig, ax = plt.subplots(figsize=(12, 3.0))
    ax.set_xlim(-0.5, 12.0)
    ax.set_ylim(-1.0, 1.3)
    ax.set_aspect("equal")
    ax.axis("off")
    f = lambda v: "(" + ", ".join(f"{x:.3g}" for x in v) + ")"  # noqa: E731
    swatch(ax, 0, 0, 0.9 * red, 0.9, "red\nc = (1, 0, 0)\na = 0.9")
    swatch(ax, 1.5, 0, 0.4 * green, 0.4, "green\nc = (0, 1, 0)\na = 0.4")
    swatch(ax, 3.0, 0, 0.4 * cyan, 0.4, "cyan\nc = (0, 1, 1)\na = 0.4")
    ax.text(2.0, 1.2, "layers (each alone)", ha="center", fontsize=9)
    swatch(ax, 5.0, 0, gr, a_gr, f"green over red\nC = {f(gr)}\na = {a_gr:.3g}")
    swatch(ax, 7.6, 0, cgr, a_cgr, f"cyan over (green over red)\nC = {f(cgr)}\na = {a_cgr:.3g}")
    swatch(ax, 10.2, 0, grc, a_grc, f"(green over red) over cyan\nC = {f(grc)}\na = {a_grc:.3g}")
    ax.text(7.9, 1.2, "composites (opacity-weighted C, shown over a checkerboard)",
            ha="center", fontsize=9)
    fig.suptitle("The over operator (Porter & Duff 1984) on the lecture's layers: order "
                 "matters; front-to-back and back-to-front loops give the same C", fontsize=9)
    _save(ctx, fig, "gallery_over.png", dpi=90)
    log(f"  front-to-back: {[(f(c), round(a, 4)) for c, a in f2b]}")
    log(f"  back-to-front: {[(f(c), round(a, 4)) for c, a in b2f]}")


# ---------------------------------------------------------------------------------------
# steps: sample rate on the CT head
# ---------------------------------------------------------------------------------------
def part_steps(ctx: Context) -> None:
    from dvr import render
    from dvr.io import auto_exposure, load_scene

    plt = _plt()
    size = 96 if ctx.quick else 160
    sc = load_scene(SCENES / "ct_head.toml")
    cam = sc.cameras[0].with_size(size, size)
    vol, tf = sc.volume, sc.transfer
    ref_step = 1 / 16
    ref = render(vol, tf, cam, step=ref_step)
    render(vol, tf, cam, step=4.0)  # compile once so the timings below are the march
    steps = (4.0, 2.0, 1.0, 0.5, 0.25)
    e = auto_exposure(ref)
    o, d = cam.rays()
    from dvr.model import intersect_box

    tn, tfar = intersect_box(o, d, vol.box_min, vol.box_max)
    L = np.maximum(tfar - np.maximum(tn, 0), 0)
    mid = (size // 2) * size + size // 2
    rows = []
    fig, axes = plt.subplots(2, len(steps) + 1, figsize=(2.2 * (len(steps) + 1), 4.9))
    for j, st in enumerate(steps):
        img, dt = _timed(lambda: render(vol, tf, cam, step=st))
        world = vol.step_length(st)
        r = _rmse(img, ref)
        rows.append((st, world, int(np.ceil(L[mid] / world)), r, r * e, dt))
        axes[0, j].imshow(_display(img, e))
        axes[0, j].set_title(f"step {st:g} ({world:.3g} mm)\n{dt * 1e3:.0f} ms", fontsize=8)
        err = np.abs(img[..., :3] - ref[..., :3]).mean(-1) * e
        axes[1, j].imshow(err, cmap="magma", norm=_lognorm())
        axes[1, j].set_title(f"|error| (log), RMSE {r * e:.1e}", fontsize=8)
    axes[0, -1].imshow(_display(ref, e))
    axes[0, -1].set_title(f"reference: step {ref_step:g}\n({vol.step_length(ref_step):.3g} mm)",
                          fontsize=8)
    ax = axes[1, -1]
    ax.loglog([r[1] for r in rows], [r[4] for r in rows], "o-", color="k")
    w = np.array([rows[-1][1], rows[0][1]])
    ax.loglog(w, rows[-1][4] * (w / w[0]) ** 2, ":", color="0.5", label="∝ Δ²")
    ax.loglog(w, rows[-1][4] * (w / w[0]), "--", color="0.7", label="∝ Δ")
    ax.set_xticks([r[1] for r in rows], [f"{r[1]:g}" for r in rows])
    ax.minorticks_off()
    ax.set_xlabel("Δ (mm)", fontsize=8)
    ax.set_ylabel("RMSE (×exposure)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    for a in axes.ravel()[:-1]:
        a.axis("off")
    fig.suptitle(f"CT head, view 0, {size}²: the step Δ = step × 1.5 mm; every step's opacity "
                 "is 1 − exp(−κδ), so the images converge as Δ shrinks (|error| ×exposure, log "
                 "scale 1e-4 … 0.3)", fontsize=9)
    fig.tight_layout()
    _save(ctx, fig, "gallery_steps.png", dpi=85)
    order = np.polyfit(np.log([r[1] for r in rows]), np.log([r[3] for r in rows]), 1)[0]
    text = GENERATED_NOTE.format(part="steps") + _table(
        ("step (fraction of 1.5 mm)", "Δ (mm)", "samples on the central ray", "RGB RMSE",
         "RMSE × exposure", "render time (s)"),
        [(f"{r[0]:g}", f"{r[1]:.3g}", r[2], _fmt(r[3]), _fmt(r[4]), f"{r[5]:.3f}") for r in rows])
    text += (f"\nReference: step {ref_step:g} ({vol.step_length(ref_step):.4g} mm), image "
             f"{size}×{size}, exposure {e:.3g}. Fitted order of the RMSE in Δ: "
             f"**{order:.2f}**. Times: one call with compiled kernels, 2 CPU cores.\n")
    _write_text(ctx, "gallery_steps.md", text)


# ---------------------------------------------------------------------------------------
# preint: pre-integrated transfer functions on the CT head
# ---------------------------------------------------------------------------------------
def sharp_head_transfer():
    """A sharp TF for the CT head (64 knots): two one-knot-wide κ peaks, skin at knot 13
    (s = 0.206, κ 0.05 per mm) and the bone surface at knot 23 (s = 0.365, κ 0.3 per mm),
    emission q = colour·κ."""
    from dvr.model import TransferFunction

    k = np.zeros(64)
    q = np.zeros((64, 3))
    for knot, kappa, colour in ((13, 0.05, (1.0, 0.75, 0.55)), (23, 0.3, (1.0, 1.0, 0.96))):
        k[knot] = kappa
        q[knot] = kappa * np.asarray(colour)
    return TransferFunction(q, k)


def part_preint(ctx: Context) -> None:
    from dvr import render
    from dvr.io import auto_exposure, load_scene
    from dvr.modes.preintegration import render_preintegrated

    plt = _plt()
    size = 96 if ctx.quick else 160
    sc = load_scene(SCENES / "ct_head.toml")
    cam = sc.cameras[0].with_size(size, size)
    vol = sc.volume
    tfs = (("scene TF (smooth)", sc.transfer), ("sharp TF (two one-knot peaks)",
                                               sharp_head_transfer()))
    show_step = 2.0
    rows = []
    fig, axes = plt.subplots(2, 5, figsize=(12, 5.9), layout="constrained")
    for r, (tname, tf) in enumerate(tfs):
        ref = render(vol, tf, cam, step=1 / 16)
        e = auto_exposure(ref)
        render_preintegrated(vol, tf, [cam], step=4.0)  # compile once
        for st in (4.0, 2.0, 1.0, 0.5):
            plain, tp = _timed(lambda: render(vol, tf, cam, step=st))
            pre, tq = _timed(lambda: render_preintegrated(vol, tf, [cam], step=st)[0])
            rows.append((tname, st, vol.step_length(st), _rmse(plain, ref), _rmse(pre, ref), tp, tq))
            if st != show_step:
                continue
            axes[r, 0].imshow(_display(ref, e))
            axes[r, 0].set_title(f"{tname}\nreference: EA, step 1/16", fontsize=8)
            for j, (im, name) in enumerate(((plain, "plain EA"), (pre, "pre-integrated"))):
                axes[r, 1 + 2 * j].imshow(_display(im, e))
                axes[r, 1 + 2 * j].set_title(f"{name}, step {st:g} ({vol.step_length(st):.3g} mm)"
                                             f"\nRMSE {_rmse(im, ref):.1e}", fontsize=8)
                err = np.abs(im[..., :3] - ref[..., :3]).mean(-1) * e
                axes[r, 2 + 2 * j].imshow(err, cmap="magma", norm=_lognorm())
                axes[r, 2 + 2 * j].set_title("|error| ×exposure (log, 1e-4 … 0.3)", fontsize=8)
    for a in axes.ravel():
        a.axis("off")
    fig.suptitle("Pre-integration (Engel, Kraus & Ertl 2001) on the CT head: a step samples s "
                 "at both ends and reads the EA integral of the segment from a table", fontsize=9)
    _save(ctx, fig, "gallery_preintegration.png", dpi=80)
    text = GENERATED_NOTE.format(part="preint") + _table(
        ("transfer function", "step", "Δ (mm)", "RMSE plain EA", "RMSE pre-integrated",
         "plain (s)", "pre-integrated (s)"),
        [(r[0], f"{r[1]:g}", f"{r[2]:.3g}", _fmt(r[3]), _fmt(r[4]), f"{r[5]:.3f}", f"{r[6]:.3f}")
         for r in rows])
    text += (f"\nRGB RMSE against EA at step 1/16 (0.094 mm) with the same TF, view 0 at "
             f"{size}×{size}. The pre-integrated time includes building the table for this Δ.\n")
    _write_text(ctx, "gallery_preint.md", text)


def _lognorm(lo: float = 1e-4, hi: float = 0.3):
    from matplotlib.colors import LogNorm

    return LogNorm(vmin=lo, vmax=hi, clip=True)


# ---------------------------------------------------------------------------------------
# fit: a small LM fit through fit's Python API
# ---------------------------------------------------------------------------------------
def part_fit(ctx: Context) -> None:
    from dvr.io import load_scene
    from fit.driver import fit
    from fit.problem import FitProblem
    from fit.report import fmt_psnr, fmt_ssim, write_report

    knots, steps = (16, 15) if ctx.quick else (64, 60)
    sc = load_scene(SCENES / "analytic.toml")
    problem = FitProblem.from_scene(sc, knots=knots)
    log(f"  fitting {knots} knots (LM, flat start, at most {steps} iterations) to "
        f"{len(problem.cameras)} views of scenes/analytic.toml")
    result = fit(problem, "lm", init="flat", max_steps=steps, progress=True)
    with tempfile.TemporaryDirectory() as tmp:
        m = write_report(tmp, result, images=True)
        for src, dst in (("fit_tf.png", "gallery_fit_tf.png"),
                         ("fit_loss.png", "gallery_fit_loss.png"),
                         ("views/train_000.png", "gallery_fit_train.png"),
                         ("views/heldout_000.png", "gallery_fit_heldout.png")):
            shutil.copyfile(Path(tmp) / src, ctx.img / dst)
            _shrink_png(ctx.img / dst)
            ctx.note(ctx.img / dst)
    tfe = m.get("tf_error") or {}
    rows = [
        ("scene", "`scenes/analytic.toml` (32³ blobs, 8 orbit views of 128², 4 held out)"),
        ("unknowns", f"{m['problem']['unknowns']} ({knots} knots × (q RGB + κ); the unobserved "
                     f"knots {m['unobserved_knots']} are set by the prior)"),
        ("solver", f"{m['solver']}, flat start, {m['iterations']} iterations ({m['status']})"),
        ("renderer calls", ", ".join(f"{k} {v}" for k, v in m["renderer_calls"].items())),
        ("final loss", _fmt(m["final_loss"])),
        ("training PSNR / SSIM", f"{fmt_psnr(m['train']['psnr'])} / {fmt_ssim(m['train']['ssim'])}"),
        ("held-out PSNR / SSIM", f"{fmt_psnr(m['heldout']['psnr'])} / {fmt_ssim(m['heldout']['ssim'])}"),
        ("TF error κ / q (relative L2, sample-weighted)",
         f"{_fmt(tfe.get('kappa'))} / {_fmt(tfe.get('q'))}"),
        ("solve time", f"{m['solve_time_s']:.1f} s (wall {m['wall_time_s']:.1f} s)"),
    ]
    text = GENERATED_NOTE.format(part="fit") + _table(("", "value"), rows)
    _write_text(ctx, "gallery_fit.md", text)


# ---------------------------------------------------------------------------------------
# mitsuba: dvr crosscheck on the CT head
# ---------------------------------------------------------------------------------------
def part_mitsuba(ctx: Context) -> None:
    from PIL import Image

    from dvr.io import load_scene, read_exr
    from dvr.verify.crosscheck import crosscheck

    plt = _plt()
    width, spp = (48, 512) if ctx.quick else (96, 1024)
    sc = load_scene(SCENES / "ct_head.toml")
    rows, images = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("transmittance", "emission"):
            log(f"  crosscheck {mode}: {width}² px, {spp} spp")
            out = Path(tmp) / mode
            m = crosscheck(sc, spp, out, mode=mode, width=width, progress=False)
            d = read_exr(out / "dvr.exr")[..., :3]
            mi = read_exr(out / "mitsuba.exr")[..., :3]
            se = read_exr(out / "mitsuba_se.exr")[..., :3]
            err_png = np.asarray(Image.open(out / "error.png").convert("RGB"))
            z_png = np.asarray(Image.open(out / "zscore.png").convert("RGB"))
            images.append((mode, d, mi, se, m, err_png, z_png))
            rows.append(m)
    fig, axes = plt.subplots(2, 4, figsize=(11, 5.8))
    for r, (mode, d, mi, se, m, err_png, z_png) in enumerate(images):
        e = 1.0 if mode == "transmittance" else 1.0 / max(np.percentile(d.max(-1), 99.5), 1e-12)
        axes[r, 0].imshow(_display(d, e))
        axes[r, 0].set_title(f"dvr ({mode})\nstep 0.1, 16² sub-pixels", fontsize=8)
        axes[r, 1].imshow(_display(mi, e))
        axes[r, 1].set_title(f"Mitsuba 3, {m['spp']} spp\n{m['integrator']}", fontsize=8)
        # the crosscheck's own maps, each with its colour bar: error.png (±max|Δ|) and
        # zscore.png (±4, grey: left out)
        axes[r, 2].imshow(err_png, interpolation="nearest")
        axes[r, 2].set_title(f"Mitsuba − dvr (mean of RGB)\nRMSE {m['rmse']:.2e}, "
                             f"bias {m['mean_bias']:+.1e}", fontsize=8)
        axes[r, 3].imshow(z_png, interpolation="nearest")
        axes[r, 3].set_title(f"z-scores of {m['z_pixels']} tested pixels\nmean "
                             f"{m['z_mean']:+.2f}, std {m['z_std']:.2f}, max |z| "
                             f"{m['z_max_abs']:.1f} ({'pass' if m['passed'] else 'FAIL'})",
                             fontsize=8)
    for a in axes.ravel():
        a.axis("off")
    fig.suptitle("dvr crosscheck scenes/ct_head.toml: the same field rendered by dvr "
                 "(deterministic) and by Mitsuba 3 (Monte Carlo); grey z: pixels the "
                 "statistical test leaves out (no or rare Monte Carlo events)", fontsize=9)
    fig.tight_layout()
    _save(ctx, fig, "gallery_mitsuba.png", dpi=80)
    text = GENERATED_NOTE.format(part="mitsuba") + _table(
        ("mode", "pixels", "spp", "mean of dvr", "mean bias (Mitsuba − dvr)", "bias / SE",
         "RMSE", "z mean", "z std", "max abs z (allowed)", "verdict", "dvr (s)", "Mitsuba (s)"),
        [(m["mode"], f"{m['width']}×{m['height']}", m["spp"], _fmt(m["mean_reference"], 4),
          f"{m['mean_bias']:+.2e}", f"{m['bias_in_se']:+.2f}", _fmt(m["rmse"]),
          f"{m['z_mean']:+.3f}", f"{m['z_std']:.3f}",
          f"{m['z_max_abs']:.2f} ({m['z_max_allowed']:.2f})",
          "pass" if m["passed"] else "FAIL", f"{m['time_dvr_s']:.1f}",
          f"{m['time_mitsuba_s']:.1f}") for m in rows])
    _write_text(ctx, "gallery_mitsuba.md", text)


# ---------------------------------------------------------------------------------------
# bench: the benchmark scripts' JSON (bench/all.sh) as tables and figures
# ---------------------------------------------------------------------------------------
BENCH_DIR = ROOT / "docs" / "generated" / "bench"


def _bench_json(ctx: Context) -> dict:
    """Every ``NAME.json`` of the bench folder (``--bench-json DIR``, default
    ``docs/generated/bench``), parsed; this part never runs a benchmark itself."""
    d = ctx.bench_json or BENCH_DIR
    out = {}
    for p in sorted(Path(d).glob("*.json")):
        out[p.stem] = json.loads(p.read_text().strip().splitlines()[-1])
        log(f"  read {_rel(p)}")
    return out


def bench_speed_figure(r: dict):
    """``bench_speed.png`` from ``bench/render.py``'s JSON ``r``: primal samples per second
    (left) and seconds per forward and per backward pass (right), Dr.Jit against the JAX
    reference where it was measured. Both axes are logarithmic, so every bar starts at the
    axis and stands on its own (grouped, never stacked: a stacked bar on a log axis shows
    its top part shrunk by the log of the bottom one); each bar is labelled with its value."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    ax = axes[0]
    names, vals = ["Dr.Jit"], [r["samples_per_s"]]
    if r.get("jax_samples_per_s"):
        names.append("JAX reference")
        vals.append(r["jax_samples_per_s"])
    ax.barh(names, vals, color=["tab:blue", "tab:orange"][:len(vals)])
    ax.set_xscale("log")
    ax.set_xlabel("primal samples per second (log)")
    for i, v in enumerate(vals):
        ax.text(v, i, f" {v:.2g}", va="center", fontsize=8)
    ax.set_xlim(min(vals) / 3, max(vals) * 8)
    ax = axes[1]
    labels = ["Dr.Jit"] + (["JAX"] if r.get("jax_forward_s") else [])
    fw = [r["forward_s"]] + ([r["jax_forward_s"]] if r.get("jax_forward_s") else [])
    bw = [r["backward_s"]] + ([r["jax_backward_s"]] if r.get("jax_backward_s") else [])
    y = np.arange(len(labels))
    h = 0.38
    for off, vals_, colour, name in ((-h / 2, fw, "0.6", "forward (primal + loss, gradients on)"),
                                     (h / 2, bw, "tab:red", "backward (replayed adjoint)")):
        ax.barh(y + off, vals_, height=h, color=colour, label=name)
        for yi, v in zip(y + off, vals_):
            ax.text(v, yi, f" {v:.2g} s", va="center", fontsize=7)
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xscale("log")
    allv = fw + bw
    ax.set_xlim(min(allv) / 3, max(allv) * 10)
    ax.set_xlabel("seconds per pass (log)")
    ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"CT head, {r['image'][0]}², {r['samples']:,} samples, {r['threads']} "
                 "CPU threads (bench/render.py --quick)", fontsize=9)
    fig.tight_layout()
    return fig


def part_bench(ctx: Context) -> None:
    import benchmarks as bench_tables

    data = _bench_json(ctx)
    for name, text in bench_tables.tables(data).items():
        _write_text(ctx, f"{name}.md", text)
    if "render" in data:
        _save(ctx, bench_speed_figure(data["render"]), "bench_speed.png", dpi=85)
    plt = _plt()
    if "fit" in data:
        c = data["fit"]["config"]
        fig = bench_tables.trace_figure(plt, data["fit"], f"{c['scene']}, {c['views']} views of "
                                        f"{c['image'][0]}², R = {c['knots']}: bench/fit.py")
        _save(ctx, fig, "bench_fit.png", dpi=85)
    if "fit_diffdvr" in data:
        c = data["fit_diffdvr"]["config"]
        fig = bench_tables.trace_figure(plt, data["fit_diffdvr"], f"{c['scene']}, {c['views']} views "
                                        f"of {c['image'][0]}², R = {c['knots']}, ray subsampling "
                                        "1/16 → 1/4 → all: bench/fit.py --size diffdvr")
        _save(ctx, fig, "bench_diffdvr.png", dpi=85)


# ---------------------------------------------------------------------------------------
# figures of pages owned elsewhere: modes and scattering
# ---------------------------------------------------------------------------------------
def part_modes(ctx: Context) -> None:
    from modes import mode_figures

    mode_figures(ctx.img, size=64 if ctx.quick else 128)
    for p in sorted(ctx.img.glob("modes_*")):
        ctx.note(p)


def part_scattering(ctx: Context) -> None:
    from scattering import scattering_study

    with tempfile.TemporaryDirectory() as tmp:
        kw = dict(width=32, spp=64) if ctx.quick else {}
        scattering_study(tmp, progress=True, **kw)
        shutil.copyfile(Path(tmp) / "scattering_montage.png", ctx.img / "scattering_montage.png")
    ctx.note(ctx.img / "scattering_montage.png")


FUNCS = {"gallery": part_gallery, "over": part_over, "steps": part_steps,
         "preint": part_preint, "fit": part_fit, "mitsuba": part_mitsuba,
         "bench": part_bench, "modes": part_modes, "scattering": part_scattering}


def _names(arg: str | None, what: str) -> list[str]:
    if arg is None:
        return []
    names = [n.strip() for n in arg.split(",") if n.strip()]
    bad = [n for n in names if n not in FUNCS]
    if bad:
        raise SystemExit(f"figures.py: error: unknown part(s) in {what}: {', '.join(bad)} "
                         f"(valid: {', '.join(PARTS)})")
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="parts: " + ", ".join(PARTS))
    ap.add_argument("--only", metavar="PARTS", help="comma-separated parts to run (default: all)")
    ap.add_argument("--skip", metavar="PARTS", help="comma-separated parts to leave out")
    ap.add_argument("--img-dir", type=Path, default=ROOT / "docs" / "img",
                    help="where the images go (default docs/img)")
    ap.add_argument("--gen-dir", type=Path, default=ROOT / "docs" / "generated",
                    help="where the generated tables go (default docs/generated)")
    ap.add_argument("--bench-json", type=Path, metavar="DIR",
                    help="read render.json, bridge.json, fit.json from DIR instead of running "
                         "the benchmarks")
    ap.add_argument("--quick", action="store_true",
                    help="smaller images, fewer samples and iterations (for trying the script)")
    a = ap.parse_args(argv)
    only = _names(a.only, "--only") or list(PARTS)
    skip = set(_names(a.skip, "--skip"))
    parts = [p for p in PARTS if p in only and p not in skip]
    a.img_dir.mkdir(parents=True, exist_ok=True)
    a.gen_dir.mkdir(parents=True, exist_ok=True)
    ctx = Context(a.img_dir, a.gen_dir, a.quick, a.bench_json)
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    bar = tqdm(parts, desc="figures", unit="part", file=sys.stderr) if tqdm else parts
    t0 = time.perf_counter()
    timings = {}
    for name in bar:
        if tqdm:
            bar.set_postfix_str(name)
        log(f"{name} …")
        t = time.perf_counter()
        FUNCS[name](ctx)
        timings[name] = time.perf_counter() - t
        log(f"{name} done in {timings[name]:.0f} s")
    big = [p for p in ctx.written if p.suffix == ".png" and p.stat().st_size > 300 * 1024]
    log(f"{len(ctx.written)} files in {time.perf_counter() - t0:.0f} s ("
        + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + ")")
    if big:
        log("larger than 300 KB: " + ", ".join(_rel(p) for p in big))
    return 0


if __name__ == "__main__":
    sys.exit(main())
