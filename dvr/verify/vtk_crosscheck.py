"""``dvr crosscheck --renderer vtk``: a scene's views rendered by VTK and by dvr at matched
conventions ([`dvr.verify.vtk`][dvr.verify.vtk]), compared view by view.

For each view, VTK renders the scene's volume and transfer function with sample distance
``d = step·min(spacing)`` (``step`` default the scene's ``[render] step``) and dvr
renders the same view with [`dvr.verify.vtk.render_matched`][dvr.verify.vtk.render_matched] (the ``"points"`` box,
steps of Δ = d centred on VTK's samples, early termination at 1/255). The check passes
when every view's PSNR (RGB, peak = dvr's image maximum) reaches ``min_psnr`` dB.

Outputs in ``out_dir`` (each written atomically): ``dvr_<i>.exr`` and ``vtk_<i>.exr``
(RGBA) per view ``i``, ``metrics.json`` (per-view PSNR, largest and mean absolute
difference, the set-up, the verdict) and ``report.html`` — one self-contained page with
both renderings of every view, the signed difference maps (VTK − dvr, channel mean, with
their colour bars) and the numbers.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import bad
from ..io import atomic_write_bytes, auto_exposure, write_exr
from ..io import html as H
from .crosscheck import _png, image_figure, map_figure
from .vtk import MAPPERS, psnr, render_matched, render_vtk

__all__ = ["crosscheck_vtk"]


def _log(progress, msg: str) -> None:
    if progress:
        print(f"[crosscheck vtk] {msg}", file=sys.stderr, flush=True)


def _views(scene, cameras, width) -> list:
    """``[(index, camera), ...]`` of the views to compare, resized to ``width``."""
    f = "crosscheck_vtk"
    n = len(scene.cameras)
    idx = list(range(n)) if cameras is None else [int(i) for i in cameras]
    if not idx or not all(0 <= i < n for i in idx):
        raise bad(f, "cameras", cameras, f"camera indices in [0, {n - 1}]")
    if width is not None and (isinstance(width, bool) or not isinstance(width, int) or width < 1):
        raise bad(f, "width", width, "a width in pixels >= 1")
    out = []
    for i in idx:
        c = scene.cameras[i]
        if width is not None:
            c = c.with_size(width, max(1, round(width * c.height_px / c.width)))
        out.append((i, c))
    return out


def _render_pairs(scene, views, step, mapper, progress) -> tuple:
    """VTK's and dvr's images of ``views``, volume by volume; ``(vtk, dvr, times)``."""
    bg = scene.settings.background
    vtk_img, dvr_img, times = {}, {}, {"vtk_s": 0.0, "dvr_s": 0.0}
    for v in sorted({scene.camera_volumes[i] for i, _ in views}):
        vol = scene.volumes[v]
        mine = [(i, c) for i, c in views if scene.camera_volumes[i] == v]
        cams = [c for _, c in mine]
        d = step * min(vol.spacing)
        t0 = time.perf_counter()
        a = render_vtk(vol, scene.transfer, cams, sample_distance=d, background=bg, mapper=mapper)
        t1 = time.perf_counter()
        b = render_matched(vol, scene.transfer, cams, sample_distance=d, background=bg)
        times["vtk_s"] += t1 - t0
        times["dvr_s"] += time.perf_counter() - t1
        for (i, _), x, y in zip(mine, a, b):
            vtk_img[i], dvr_img[i] = x, y
        _log(progress, f"volume {v}: {len(cams)} view(s), VTK {t1 - t0:.2f} s")
    return vtk_img, dvr_img, times


def _report_html(metrics: dict, pictures: list) -> str:
    m = metrics
    verdict = '<p class="pass">PASSED</p>' if m["passed"] else '<p class="fail">FAILED</p>'
    rows = [(v["camera"], H.fmt(v["psnr_db"]), H.fmt(v["max_abs_diff"]), H.fmt(v["mean_abs_diff"]),
             "pass" if v["psnr_db"] >= m["min_psnr_db"] else "FAIL") for v in m["views"]]
    views = H.table(rows, ("camera", "PSNR (dB)", "max |Δ|", "mean |Δ|", "result"))
    setup = [(k, H.fmt(m[k]) if not isinstance(m[k], str) else H.esc(m[k])) for k in (
        "renderer", "mapper", "step", "sample_distance", "unit_distance", "box", "background",
        "width", "height", "min_psnr_db", "time_vtk_s", "time_dvr_s")]
    figs = "".join(H.figure(png, cap) for cap, png in pictures)
    body = (H.section("Verdict", verdict + f"<p>every view's PSNR ≥ {H.fmt(m['min_psnr_db'])} dB "
                                            "(RGB, peak = dvr's image maximum)</p>" + views)
            + H.section("Images and difference maps", figs)
            + H.section("Set-up", H.table(setup, ("setting", "value"))
                        + '<p class="note">dvr renders the "points" box with steps of the '
                          'sample distance centred on VTK\'s samples (docs/vtk.md); VTK\'s '
                          'values are its 8-bit framebuffer\'s.</p>')
            + H.section("metrics.json", "<details><summary>all of it</summary><pre>"
                        + H.esc(json.dumps(m, indent=1)) + "</pre></details>"))
    return H.page("dvr crosscheck — VTK", body,
                  subtitle=f"VTK {m['mapper']} mapper, {len(m['views'])} view(s), "
                           f"{m['width']}×{m['height']} px")


def crosscheck_vtk(scene, out_dir, *, mapper: str = "gpu", cameras=None, width: int | None = None,
                   step: float | None = None, min_psnr: float = 50.0, progress: bool = True) -> dict:
    """Compare VTK's and dvr's images of ``scene``'s views (module docstring); returns the
    metrics dict (also ``out_dir/metrics.json``), ``metrics["passed"]`` the verdict.

    Args:
        mapper: ``"gpu"`` or ``"cpu"`` ([`dvr.verify.vtk.render_vtk`][dvr.verify.vtk.render_vtk]).
        cameras: indices of the scene's views (default all); ``width``: render at this
            width (the height keeps each view's aspect).
        step: sample distance as a fraction of the smallest voxel spacing (default the
            scene's ``[render] step``).
        min_psnr: the PSNR in dB every view must reach."""
    f = "crosscheck_vtk"
    if mapper not in MAPPERS:
        raise bad(f, "mapper", mapper, "'gpu' or 'cpu'")
    if scene.transfer is None:
        raise bad(f, "scene.transfer", None, "a scene with a [transfer] table")
    step = scene.settings.step if step is None else step
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise bad(f, "step", step, "a fraction > 0 of the smallest voxel spacing")
    if not (isinstance(min_psnr, (int, float)) and math.isfinite(min_psnr)):
        raise bad(f, "min_psnr", min_psnr, "a finite PSNR in dB")
    views = _views(scene, cameras, width)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vtk_img, dvr_img, times = _render_pairs(scene, views, float(step), mapper, progress)
    per_view, pictures = [], []
    e = auto_exposure(dvr_img[views[0][0]])
    for i, _ in views:
        a, b = vtk_img[i], dvr_img[i]
        diff = (a - b)[..., :3]
        per_view.append({"camera": i, "psnr_db": psnr(a, b), "max_abs_diff": float(np.abs(a - b).max()),
                         "mean_abs_diff": float(np.abs(a - b).mean())})
        write_exr(out / f"dvr_{i}.exr", b)
        write_exr(out / f"vtk_{i}.exr", a)
        pictures += [(f"view {i}: dvr", _png(image_figure(b, f"dvr, view {i}", e))),
                     (f"view {i}: VTK (dvr's exposure)", _png(image_figure(a, f"VTK, view {i}", e))),
                     (f"view {i}: signed difference VTK − dvr, scaled to ±max|Δ|",
                      _png(map_figure(diff.mean(axis=2), f"VTK − dvr, view {i} "
                                      f"({per_view[-1]['psnr_db']:.1f} dB)", "signed difference "
                                      "(channel mean)")))]
    vol = scene.volume
    metrics = {
        "renderer": "vtk", "mapper": mapper, "step": float(step),
        "sample_distance": float(step) * min(vol.spacing), "unit_distance": min(vol.spacing),
        "box": "points", "background": list(scene.settings.background),
        "width": views[0][1].width, "height": views[0][1].height_px, "min_psnr_db": float(min_psnr),
        "time_vtk_s": times["vtk_s"], "time_dvr_s": times["dvr_s"], "views": per_view,
        "psnr_min_db": min(v["psnr_db"] for v in per_view),
        "passed": all(v["psnr_db"] >= min_psnr for v in per_view),
    }
    atomic_write_bytes(out / "metrics.json", (json.dumps(metrics, indent=2) + "\n").encode())
    H.write_page(out / "report.html", _report_html(metrics, pictures))
    _log(progress, f"PSNR {metrics['psnr_min_db']:.1f} dB at worst over {len(views)} view(s): "
                   f"{'PASSED' if metrics['passed'] else 'FAILED'}; wrote {out}")
    return metrics
