"""The run folder of a fit: fitted TF, metrics and plots.

``write_report(run_dir, result)`` writes

- ``transfer.toml`` — the fitted transfer function as a ``[transfer]`` table
  (``TransferFunction.save``; every knot, the fixed unobserved ones included);
- ``metrics.json`` — see [`evaluate`][fit.report.evaluate] (solver, iterations, renderer calls, times,
  loss, PSNR/SSIM on training and held-out views, TF errors, the volume's raw
  ``value_range``; with an uncertainty estimate the knot classes of [`knot_classes`][fit.report.knot_classes]
  — ``unknown``, ``zero_absorption``, ``zero_emission``, ``zero_level`` — and, with a
  known truth, the bands' ``calibration``);
- ``fit_tf.png`` — recovered (and true) q per channel and κ over s, with the histogram
  of sampled s values behind them, the unobserved ranges shaded, the volume's raw values
  on the top axis and, when the result carries an ``uncertainty`` (one-sigma values per
  knot), ±1σ bands, a panel of σ per knot under each plot (log scale), the knots that are
  not identifiable (×) and those indistinguishable from 0 (○);
- ``fit_loss.png`` — loss and held-out PSNR against solver time (iterations on top);
- ``views/train_NNN.png``, ``views/heldout_NNN.png`` — one figure per view with titled
  panels: target | fit (one exposure: the target's) | signed error with a colour bar |
  log₁₀ |error| with a colour bar (errors relative to the view's peak radiance);
- ``fitted/view_NNN.exr`` (and ``targets/view_NNN.exr`` for synthetic targets) — the
  HDR images, so a synthetic run's targets can be refitted with ``--targets``;
- ``report.html`` — all of the above on one self-contained page
  ([`fit.html_report.write_html`][fit.html_report.write_html]; ``dvr report RUN`` rebuilds it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dvr.errors import bad
from dvr.io import atomic_write_bytes, auto_exposure, save_transfer, tonemap, write_exr

from .formats import fmt_psnr, fmt_ssim
from .metrics import psnr, ssim

__all__ = ["evaluate", "write_report", "plot_tf", "tf_figure", "plot_loss", "view_figure", "view_png",
           "view_errors", "per_view_metrics", "fmt_psnr", "fmt_ssim", "zero_levels", "knot_classes",
           "calibration"]

TF_NOTE = ("relative L2 error of the fitted q (R, G, B together) and κ against the true TF, "
           "evaluated at the centres of 1024 bins over s and weighted by the visible path "
           "length of each bin: Σ over the training rays' samples of T·w (path length times "
           "the transmittance in front of the sample, under the true TF); s values that no "
           "ray samples, or only behind opaque material, leave no trace in any image and "
           "cannot be recovered. worst_knot: the largest error at a knot the images see, "
           "relative to the weighted RMS of the truth")


UNCERTAINTY_NOTE = ("one-sigma values of every knot that include model error "
                    "(fit.sandwich.model_error_sigma): the tile-clustered sandwich spread "
                    "A⁻¹BA⁻¹ of the residuals (A = H/σ² + λ·M/σ²·LᵀL the Gauss-Newton "
                    "posterior precision, B the meat of the per-tile scores), the prior's "
                    "bias A⁻¹·λM/σ²·LᵀLθ̂, the step's Richardson bias (for VTK screenshots: "
                    "VTK's own render at the fit against dvr's) and the knots' "
                    "interpolation bias |Δ²θ̂|/12, added in quadrature; the Laplace "
                    "width sqrt(diag A⁻¹) where no ray samples a knot; σ the noise given or estimated from the residuals, λ the prior "
                    "weight, M the residual count; a knot value whose sigma exceeds it is "
                    "not identifiable, unless value and sigma are both below the zero level "
                    "(fit.report.zero_levels): then it is indistinguishable from 0")


def box_diagonal(volume) -> float:
    """The length of the rendered box's diagonal in world units: ``‖shape·spacing‖`` (the
    x, y, z extents of the ``(nz, ny, nx)`` cells; one spacing less per axis for
    ``box = "points"``) — no ray is longer inside the volume."""
    n = np.asarray(volume.data.shape[::-1], dtype=np.float64)
    if getattr(volume, "box", "cells") == "points":
        n = np.maximum(n - 1, 1)
    return float(np.linalg.norm(n * np.asarray(volume.spacing, dtype=np.float64)))


def zero_levels(noise: float, peak: float, diagonal: float) -> dict:
    """The absolute levels below which a knot value is *indistinguishable from 0*:
    ``{"kappa": σ/D (1 / world unit), "q": σ·peak/D (radiance / world unit)}``.

    ``noise`` σ: the targets' noise relative to the peak (the residual unit of the fit:
    given, or estimated from the residuals), ``peak``: the peak target radiance, ``D``:
    the box diagonal (world units, [`box_diagonal`][fit.report.box_diagonal]). Why: each knot's hat function is
    at most 1, so moving one knot value by ε moves κ(s) (or q(s)) by at most ε at any s.
    Along a ray (length ≤ D) the optical depth then moves by at most ε·D, hence the
    transmittance and alpha by at most ε·D (``|e^{−a} − e^{−b}| ≤ |a − b|``) and the
    radiance by at most C·ε·D ≤ peak·ε·D; a change of q by ε moves the radiance by at most
    ε·D. With ε at these levels no pixel changes by more than σ (RGB relative to the
    peak, alpha absolute): a κ or q value whose fit and one-sigma are both below its level
    cannot be told from 0 by the images, and is known to be about 0 — not "unknown"."""
    d = max(float(diagonal), 1e-300)
    return {"kappa": float(noise) / d, "q": float(noise) * float(peak) / d}


def knot_classes(theta, uncertainty, levels: dict) -> dict:
    """Classify every knot value of a fit with one-sigma values.

    ``theta`` ``(R, 4)``: the fitted knot values (q_R, q_G, q_B, κ per row), physical
    units; ``uncertainty``: the posterior dict (``emission`` (R, 3), ``absorption`` (R,)
    one-sigma values, ``fit.evidence.posterior``); ``levels``: [`zero_levels`][fit.report.zero_levels]. A
    value is *identifiable* when σ ≤ value (relative test), *zero* (indistinguishable
    from 0) when it is not but value and σ are both ≤ its level, *unknown* otherwise.
    Returns ``{"zero_absorption": (R,) bool, "zero_emission": (R, 3) bool, "unknown": (R,)
    bool (some value of the knot is unknown), "zero_level": levels}``."""
    th = np.asarray(theta, dtype=np.float64)
    sd = np.concatenate([np.asarray(uncertainty["emission"], np.float64),
                         np.asarray(uncertainty["absorption"], np.float64)[:, None]], 1)
    sd = np.where(np.isfinite(sd), sd, np.inf)
    lev = np.array([levels["q"]] * 3 + [levels["kappa"]])
    rel = sd <= th
    zero = ~rel & (np.abs(th) <= lev) & (sd <= lev)
    return {"zero_absorption": zero[:, 3], "zero_emission": zero[:, :3],
            "unknown": (~rel & ~zero).any(axis=1), "zero_level": dict(levels)}


def calibration(distances) -> dict | None:
    """How far the ±1σ bands can be trusted, against a known truth: ``distances`` are
    ``|θ − θ_true|/σ`` of the identifiable knot values (``fit.metrics.sigma_distances``).
    Returns ``{"within_1sigma", "within_2sigma"}`` (fractions; 0.683 and 0.954 for
    calibrated Gaussian errors) and ``"values"`` (how many), or None for no values."""
    d = np.asarray(distances, dtype=np.float64).ravel()
    if d.size == 0:
        return None
    return {"within_1sigma": float(np.mean(d <= 1)), "within_2sigma": float(np.mean(d <= 2)),
            "values": int(d.size),
            "note": "fraction of the identifiable knot values (q_R, q_G, q_B, κ) whose true "
                    "value lies within 1σ / 2σ of the fit; calibrated Gaussian error bars "
                    "give 0.683 / 0.954"}


def uncertainty_table(unc) -> dict:
    """The ``[uncertainty]`` table of ``transfer.toml``: ``absorption`` (R values),
    ``emission`` (R rows of 3), ``identifiable`` (R booleans) from a posterior dict
    (``fit.evidence.posterior``); infinite sigmas are written as 1e300."""
    def num(v):
        v = float(v)
        return v if np.isfinite(v) else 1e300
    return {"absorption": [num(v) for v in unc["absorption"]],
            "emission": [[num(c) for c in row] for row in unc["emission"]],
            "identifiable": [bool(b) for b in unc["identifiable"]]}


def json_safe(x):
    """``x`` with NumPy scalars and arrays turned into plain JSON values (NaN → None,
    ±inf → "inf"/"-inf")."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [json_safe(v) for v in (x.tolist() if isinstance(x, np.ndarray) else x)]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return _finite(x)
    return x


def _finite(x):
    if x is None:
        return None
    x = float(x)
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def _image_metrics(img, target):
    if img is None or len(img) == 0:
        return None
    return {"psnr": _finite(psnr(img, target)), "ssim": _finite(ssim(img, target)),
            "psnr_alpha": _finite(psnr(np.repeat(img[..., 3:4], 3, -1),
                                       np.repeat(target[..., 3:4], 3, -1), peak=1.0)),
            "views": int(len(img))}


def per_view_metrics(images, targets) -> list:
    """``[{"psnr", "ssim"}, ...]`` per view of a stack (V, H, W, 3|4), each with the peak
    of the whole view set (so the numbers compare with the set's PSNR)."""
    if images is None or targets is None or len(images) == 0:
        return []
    peak = float(np.asarray(targets, dtype=np.float64)[..., :3].max()) or 1.0
    return [{"psnr": _finite(psnr(im, tg, peak=peak)), "ssim": _finite(ssim(im, tg, peak=peak))}
            for im, tg in zip(images, targets)]


def evaluate(result) -> dict:
    """Metrics of a [`fit.driver.FitResult`][fit.driver.FitResult] (renders the best TF once per view set).

    Returns the metrics dict and keeps the rendered images in ``result.images``."""
    p = result.problem
    tf = result.tf
    train = p.render_views(tf, p.cameras)
    held = p.render_views(tf, p.heldout) if p.heldout else None
    result.images = {"train": train, "heldout": held}
    out = {
        "solver": result.solver, "status": result.status, "message": result.message,
        "iterations": result.iterations, "accepted_steps": result.accepted_steps,
        "best_iteration": result.best_iteration,
        "renderer_calls": dict(result.renderer_calls),
        "renderer_calls_note": ("passes of the training renderer over the fitted rays: "
                                "forward (primal renders), jvp (forward-mode passes), "
                                "jacobian (Jacobian replays), adjoint (replayed adjoints); "
                                "evaluation renders of the report are not counted"),
        "wall_time_s": _finite(result.wall_seconds), "solve_time_s": _finite(result.solve_seconds),
        "compile_time_s": _finite(result.compile_seconds),
        "final_loss": _finite(result.best_loss),
        "loss_definition": ("adam: mean L1 image residual + 0.4 x smoothness of the RGB "
                            "emission scaled to [0, 1]" if result.solver == "adam" else
                            "0.5 * mean squared residual (RGB / peak, alpha) over all pixels "
                            "+ smoothness prior"),
        "train": _image_metrics(train, p.targets),
        "heldout": _image_metrics(held, p.heldout_targets) if held is not None else None,
        "per_view": {"train": per_view_metrics(train, p.targets),
                     "heldout": per_view_metrics(held, p.heldout_targets)},
        "per_view_note": ("PSNR and SSIM of each view, with the peak of its view set (the "
                          "largest target RGB value over the set's views)"),
        "tf_error": None,
        "unobserved_knots": np.nonzero(~p.observed)[0].tolist(),
        "seed": result.seed, "init": result.init, "resumed_from": result.resumed_from,
        "options": result.options, "problem": p.summary(),
        "histogram_64": np.add.reduceat(p.hist_counts, np.arange(0, p.hist_counts.size,
                                                                 p.hist_counts.size // 64)).astype(int).tolist(),
    }
    vols = list(getattr(p, "volumes", None) or [p.volume])
    out["value_range"] = [float(min(v.value_range[0] for v in vols)),
                          float(max(v.value_range[1] for v in vols))]
    unc = getattr(result, "uncertainty", None)
    if unc is not None:
        out["uncertainty"] = uncertainty_table(unc)
        out["uncertainty"].update(method=UNCERTAINTY_NOTE, sigma=_finite(unc["sigma"]),
                                  lam=_finite(unc["lam"]))
        z = getattr(result, "z_best", None)
        if z is not None and unc.get("sigma") is not None:
            levels = zero_levels(unc["sigma"], p.peak, max(box_diagonal(v) for v in vols))
            kc = knot_classes(p.params.theta(z), unc, levels)
            out["uncertainty"].update(json_safe(kc))
        dist = p.sigma_distances(result) if z is not None else None
        out["calibration"] = calibration(dist) if dist is not None else None
    if getattr(result, "evidence", None):
        out["evidence"] = json_safe(result.evidence)
    if p.true_tf is not None:
        e = p.tf_error(tf, None if unc is None else unc["identifiable"])
        out["tf_error"] = {"kappa": _finite(e["kappa"]), "q": _finite(e["q"]),
                           "worst_knot": json_safe(e["worst_knot"]), "note": TF_NOTE}
    out["trace"] = [[_finite(h["seconds"]), _finite(h.get("heldout_psnr"))] for h in result.history]
    out["trace_loss"] = [_finite(h.get("loss")) for h in result.history]
    return out


# ---------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _check_uncertainty(func: str, unc, R: int):
    """``unc`` (the ``uncertainty`` dict or None) as NumPy arrays, shapes checked."""
    if unc is None:
        return None
    if not isinstance(unc, dict) or "absorption" not in unc or "emission" not in unc:
        raise bad(func, "uncertainty", unc, "None or a dict with 'absorption' (R,), 'emission' "
                                            "(R, 3) and optionally 'identifiable' (R,), 'method'")
    k = np.asarray([np.nan if v is None else v for v in np.ravel(unc["absorption"])], dtype=np.float64)
    q = np.asarray(unc["emission"], dtype=object)
    try:
        q = np.array([[np.nan if v is None else v for v in row] for row in q], dtype=np.float64)
    except TypeError:
        raise bad(func, "uncertainty['emission']", unc["emission"], f"({R}, 3) numbers") from None
    ident = unc.get("identifiable")
    ident = np.ones(R, bool) if ident is None else np.asarray(ident, dtype=bool).ravel()
    unknown = unc.get("unknown")
    unknown = ~ident if unknown is None else np.asarray(unknown, dtype=bool).ravel()
    zk = unc.get("zero_absorption")
    zk = np.zeros(R, bool) if zk is None else np.asarray(zk, dtype=bool).ravel()
    zq = unc.get("zero_emission")
    zq = np.zeros((R, 3), bool) if zq is None else np.asarray(zq, dtype=bool)
    if (k.shape != (R,) or q.shape != (R, 3) or ident.shape != (R,) or unknown.shape != (R,)
            or zk.shape != (R,) or zq.shape != (R, 3)):
        raise bad(func, "uncertainty", {"absorption": k.shape, "emission": q.shape,
                                        "identifiable": ident.shape},
                  f"absorption ({R},), emission ({R}, 3), identifiable ({R},) for R = {R} knots")
    return {"absorption": k, "emission": q, "identifiable": ident, "unknown": unknown,
            "zero_absorption": zk, "zero_emission": zq, "zero_level": unc.get("zero_level"),
            "method": unc.get("method")}


def plot_tf(path, problem, tf, true_tf=None, title: str = "", uncertainty=None) -> None:
    """Write [`tf_figure`][fit.report.tf_figure] as a PNG to ``path`` (atomically)."""
    _save_fig(tf_figure(problem, tf, true_tf, title, uncertainty), path)


def _value_axis(ax, problem):
    """A secondary x axis on top of ``ax`` in the volume's raw values: value = lo + s·(hi − lo)
    with ``(lo, hi)`` the ``value_range`` of the problem's volume(s)."""
    vols = list(getattr(problem, "volumes", None) or [problem.volume])
    lo = min(float(v.value_range[0]) for v in vols)
    hi = max(float(v.value_range[1]) for v in vols)
    top = ax.secondary_xaxis("top", functions=(lambda x: lo + x * (hi - lo),
                                               lambda v: (v - lo) / (hi - lo)))
    top.set_xlabel(f"raw data value ({lo:g} … {hi:g})", fontsize=8)
    top.tick_params(labelsize=7)
    return top


def tf_figure(problem, tf, true_tf=None, title: str = "", uncertainty=None):
    """q per channel and κ over s, fitted (solid) and true (dashed), with the sampled-s
    histogram (log scale, grey) behind them and unobserved knots' ranges shaded; the top
    axis of each panel reads the volume's raw data values (``value_range``).

    ``uncertainty`` (the ``metrics.json`` / ``FitResult.uncertainty`` dict: one-sigma
    values per knot, ``absorption`` (R,), ``emission`` (R, 3), ``identifiable`` (R,)
    bools, optionally ``unknown`` (R,), ``zero_absorption`` (R,), ``zero_emission``
    (R, 3) and ``zero_level`` from [`knot_classes`][fit.report.knot_classes], ``method``): the fitted curves
    get ±1σ bands (σ interpolated linearly between knots, like the TF; clipped at 0 and at
    the plot's range), and a small panel under each plot draws σ per knot on a log scale
    (the bands are often thinner than a line at plot scale), with the zero level
    as a dotted line. Knots with an unknown value (``unknown``, default: not
    ``identifiable``) are marked × on the axis, values indistinguishable from 0 ○; both
    are listed in the panel's legend. None: no bands, no σ panels. Returns the matplotlib
    figure (q, then κ; each with a twin axis for the histogram, and the σ panels when
    there is an uncertainty)."""
    plt = _plt()
    R = problem.knots
    unc = _check_uncertainty("plot_tf", uncertainty, R)
    s = np.linspace(0, 1, 1001)
    sk = np.linspace(0, 1, R)
    c = 0.5 * (problem.hist_edges[:-1] + problem.hist_edges[1:])
    h = problem.hist_counts
    if unc is None:
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
        sig_axes = (None, None)
    else:
        fig, grid = plt.subplots(2, 2, figsize=(12, 6.2), sharex="col",
                                 gridspec_kw={"height_ratios": [3, 1.25]})
        axes, sig_axes = grid[0], grid[1]
    colours = ("tab:red", "tab:green", "tab:blue")
    for ax, sx, which in zip(axes, sig_axes, ("q", "kappa")):
        hx = ax.twinx()
        hx.fill_between(c, np.maximum(h, 0.5), 0.5, step="mid", color="0.85", lw=0)
        hx.set_yscale("log")
        hx.set_ylabel("samples per bin (training rays)", color="0.5")
        ax.set_zorder(hx.get_zorder() + 1)
        ax.patch.set_visible(False)
        for k in np.nonzero(~getattr(problem, "observed", problem.free))[0]:
            ax.axvspan(max(0, (k - 1) / (R - 1)), min(1, (k + 1) / (R - 1)), color="orange",
                       alpha=0.08, lw=0)
        if which == "q":
            fit_curves = [(tf.emission_at(s)[:, ch], colours[ch], f"q_{'RGB'[ch]}",
                           None if unc is None else unc["emission"][:, ch]) for ch in range(3)]
            true_curves = ([(true_tf.emission_at(s)[:, ch], colours[ch], f"q_{'RGB'[ch]}")
                            for ch in range(3)] if true_tf is not None else [])
            ax.set_ylabel("emission q (radiance / world unit)")
        else:
            fit_curves = [(tf.absorption_at(s), "k", "κ", None if unc is None else unc["absorption"])]
            true_curves = [(true_tf.absorption_at(s), "k", "κ")] if true_tf is not None else []
            ax.set_ylabel("absorption κ (1 / world unit)")
        for y, col, name, _ in fit_curves:
            ax.plot(s, y, color=col, lw=1.6, label=f"fit {name}")
        for y, col, name in true_curves:
            ax.plot(s, y, color=col, lw=1, ls="--", label=f"true {name}")
        _value_axis(ax, problem)
        if unc is not None:
            lo, hi = ax.get_ylim()
            for y, col, name, sig in fit_curves:
                sg = np.interp(s, sk, np.where(np.isfinite(sig), sig, hi - lo))
                ax.fill_between(s, np.clip(y - sg, 0, None), np.minimum(y + sg, hi), color=col,
                                alpha=0.18, lw=0, label=f"±1σ {name}")
            ax.set_ylim(lo, hi)
            bad_k = np.nonzero(unc["unknown"])[0]
            if bad_k.size:
                ax.plot(sk[bad_k], np.full(bad_k.size, lo), "x", color="crimson", ms=7, mew=1.6,
                        clip_on=False, label="not identifiable: " + _knots(bad_k))
            zero = unc["zero_emission"].all(axis=1) if which == "q" else unc["zero_absorption"]
            zero_k = np.nonzero(zero & ~unc["unknown"])[0]
            if zero_k.size:
                ax.plot(sk[zero_k], np.full(zero_k.size, lo), "o", mfc="none", color="0.3", ms=6,
                        clip_on=False, label="indistinguishable from 0: " + _knots(zero_k))
            # σ per knot on its own log axis: visible whatever the band's width
            for _, col, name, sig in fit_curves:
                fin = np.isfinite(sig) & (sig > 0)
                sx.semilogy(sk[fin], sig[fin], ".-", color=col, lw=1, ms=4, label=f"σ {name}")
                if (~np.isfinite(sig)).any():
                    sx.plot(sk[~np.isfinite(sig)], np.full((~np.isfinite(sig)).sum(),
                            np.nanmax(np.where(fin, sig, np.nan)) if fin.any() else 1.0),
                            "^", color=col, ms=6, label=f"σ {name} unbounded")
            zl = unc.get("zero_level")
            if isinstance(zl, dict) and zl.get("q" if which == "q" else "kappa"):
                sx.axhline(float(zl["q" if which == "q" else "kappa"]), color="0.4", ls=":", lw=1,
                           label="zero level")
            sx.set_ylabel("one-sigma σ per knot", fontsize=8)
            sx.set_xlabel("s")
            sx.set_xlim(0, 1)
            sx.tick_params(labelsize=7)
            sx.legend(fontsize=6, loc="best", ncol=2)
        else:
            ax.set_xlabel("s")
        ax.set_xlim(0, 1)
        ax.legend(fontsize=7, loc="upper left", ncol=2 if unc is not None else 1)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _knots(ks) -> str:
    """``"knot 3"`` / ``"knots 1–3, 7"``."""
    return ("knot " if len(ks) == 1 else "knots ") + _ranges(ks)


def _ranges(ks) -> str:
    """``[1, 2, 3, 7]`` → ``"1–3, 7"``."""
    ks = [int(k) for k in ks]
    out, start = [], None
    for i, k in enumerate(ks):
        if start is None:
            start = k
        if i + 1 == len(ks) or ks[i + 1] != k + 1:
            out.append(str(start) if start == k else f"{start}–{k}")
            start = None
    return ", ".join(out)


def plot_loss(path, history, title: str = "") -> None:
    """Loss (log scale, black) and, when the run traced held-out views, their PSNR (dB,
    blue, right axis) against solver time (``seconds`` of each history entry: cumulative solver seconds, compilation
    excluded, see [`fit.driver`][fit.driver]), with the iteration count on the top axis."""
    plt = _plt()
    t = np.asarray([h["seconds"] for h in history], dtype=float)
    it = np.asarray([h["iteration"] for h in history], dtype=float)
    loss = np.asarray([h["loss"] for h in history], dtype=float)
    hp = [h.get("heldout_psnr") for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(t, np.maximum(loss, 1e-300), "k.-", lw=1.4, ms=3, label="loss")
    ax.set_xlabel("solver time (s)")
    ax.set_ylabel("loss")
    if t.size > 1 and np.all(np.diff(t) > 0):
        top = ax.secondary_xaxis("top", functions=(lambda x: np.interp(x, t, it),
                                                   lambda i: np.interp(i, it, t)))
        from matplotlib.ticker import MaxNLocator

        top.xaxis.set_major_locator(MaxNLocator(integer=True))
        top.set_xlabel("iteration", fontsize=8)
        top.tick_params(labelsize=8)
    if any(v is not None for v in hp):
        bx = ax.twinx()
        bx.plot(t, [np.nan if v is None else v for v in hp], ".-", color="tab:blue", lw=1.2, ms=3)
        bx.set_ylabel("held-out PSNR (dB)", color="tab:blue")
    if title:
        ax.set_title(title, fontsize=10, pad=22)
    fig.tight_layout()
    _save_fig(fig, path)


def _save_fig(fig, path=None, dpi: int = 110) -> bytes:
    """PNG bytes of ``fig`` (closed afterwards; 8-bit RGB on white, maximal compression:
    about 30 % smaller than matplotlib's RGBA), also written atomically to ``path``."""
    import io

    from PIL import Image

    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, facecolor="white")
    plt.close(fig)
    im = Image.open(io.BytesIO(buf.getvalue())).convert("RGB")
    buf = io.BytesIO()
    im.save(buf, format="PNG", optimize=True)
    data = buf.getvalue()
    if path is not None:
        atomic_write_bytes(path, data)
    return data


def view_errors(target, fitted):
    """``(signed, magnitude, peak)`` for one view: ``signed`` (H, W) = channel mean of
    (fitted − target) RGB over ``peak``, ``magnitude`` (H, W) = channel mean of
    |fitted − target| over ``peak``, ``peak`` the largest target RGB value (1 when the
    target is black) — errors relative to the brightest pixel, as PSNR measures them."""
    t = np.asarray(target, dtype=np.float64)[..., :3]
    f = np.asarray(fitted, dtype=np.float64)[..., :3]
    if t.shape != f.shape or t.ndim != 3:
        raise bad("view_errors", "fitted", f, f"an image of the target's shape {t.shape[:2]} (H, W, 3|4)")
    peak = float(t.max())
    peak = peak if peak > 0 else 1.0
    d = (f - t) / peak
    return d.mean(axis=2), np.abs(d).mean(axis=2), peak


def view_figure(target, fitted, title: str = ""):
    """A matplotlib figure of one view: four titled panels — target, fit (both tone-mapped
    with the target's auto exposure), signed error (fit − target)/peak (diverging
    colour map, symmetric about 0 at the 99.5th percentile of |error| so that a few
    outlier pixels do not wash out the rest — the colour bar then has arrows and names
    the maximum — colour bar) and log₁₀ |fit − target|/peak (colour bar
    over six decades below the largest error; exact pixels show at the bottom of the
    scale). ``title``: the figure's title (e.g. the view and its PSNR)."""
    plt = _plt()
    from matplotlib.colors import TwoSlopeNorm

    t = np.asarray(target, dtype=np.float64)
    f = np.asarray(fitted, dtype=np.float64)
    signed, mag, peak = view_errors(t, f)
    e = auto_exposure(t[..., :3])
    fig, axes = plt.subplots(1, 4, figsize=(12.4, 3.35),
                             gridspec_kw={"width_ratios": [1, 1, 1.22, 1.22]})
    axes[0].imshow(tonemap(t[..., :3], e))
    axes[0].set_title("target", fontsize=10)
    axes[1].imshow(tonemap(f[..., :3], e))
    axes[1].set_title("fit", fontsize=10)
    top_abs = float(np.abs(signed).max())
    # a robust scale: a few outlier pixels (silhouette edges) would leave the rest white
    vmax = float(np.percentile(np.abs(signed), 99.5))
    vmax = vmax if vmax > 0 else (top_abs if top_abs > 0 else 1e-12)
    clipped = top_abs > vmax
    im2 = axes[2].imshow(signed, cmap="RdBu_r", norm=TwoSlopeNorm(0.0, -vmax, vmax))
    axes[2].set_title("error: (fit − target) / peak", fontsize=10)
    cb = fig.colorbar(im2, ax=axes[2], fraction=0.046, pad=0.03, format="%.1e",
                      extend="both" if clipped else "neither")
    cb.set_label("signed error (channel mean)" + (f"\nscale: 99.5 %, max {top_abs:.1e}" if clipped else ""),
                 fontsize=8)
    cb.ax.tick_params(labelsize=7)
    top = float(np.log10(mag.max())) if mag.max() > 0 else -8.0
    hi = math.ceil(top)
    lo = hi - 6
    logm = np.log10(np.maximum(mag, 10.0 ** lo))
    im3 = axes[3].imshow(logm, cmap="magma", vmin=lo, vmax=hi)
    axes[3].set_title("log₁₀ |fit − target| / peak", fontsize=10)
    cb = fig.colorbar(im3, ax=axes[3], fraction=0.046, pad=0.03)
    cb.set_label("log₁₀ error (channel mean)", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle((title + "   " if title else "") + f"peak {peak:.3g}", fontsize=10)
    fig.tight_layout()
    return fig


def view_png(target, fitted, title: str = "", path=None, dpi: int = 80) -> bytes:
    """PNG bytes of [`view_figure`][fit.report.view_figure] (about 990 × 270 pixels at the default 80 dpi,
    whatever the view's resolution: matplotlib resamples it), also written to ``path``."""
    return _save_fig(view_figure(target, fitted, title), path, dpi=dpi)


# ---------------------------------------------------------------------------------------
# the run folder
# ---------------------------------------------------------------------------------------
def write_report(run_dir, result, *, images: bool = True, extra: dict | None = None) -> dict:
    """Write the run folder (module docstring), ``report.html`` last; returns the metrics
    dict (``metrics["report"]`` is the page's file name). ``extra``: more keys for
    ``metrics.json`` (``dvr fit`` adds ``scene``, ``targets``, ``argv`` — ``sys.argv`` —
    and ``cli_options`` — its parsed options —, which the report shows so that the run
    can be repeated)."""
    from .html_report import write_html

    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    m = evaluate(result)
    if extra:  # e.g. the parsed command-line options: anything JSON cannot hold as its text
        m.update(json.loads(json.dumps(extra, default=str)))
    m["report"] = "report.html"
    p = result.problem
    unc = getattr(result, "uncertainty", None)
    if unc is not None:
        save_transfer(d / "transfer.toml", result.tf, uncertainty=uncertainty_table(unc))
    else:
        save_transfer(d / "transfer.toml", result.tf)
    atomic_write_bytes(d / "metrics.json", (json.dumps(m, indent=1) + "\n").encode())
    title = f"{result.solver}: {result.iterations} iterations, status {result.status}"
    if m.get("tf_error"):
        title += f", TF error κ {m['tf_error']['kappa']:.2e}, q {m['tf_error']['q']:.2e}"
    if unc is not None:  # the posterior's σ (inf kept) with the knot classes of evaluate()
        unc = dict(unc, **{k: m["uncertainty"][k] for k in ("unknown", "zero_absorption",
                                                            "zero_emission", "zero_level")
                           if k in m["uncertainty"]})
    plot_tf(d / "fit_tf.png", p, result.tf, p.true_tf, title, uncertainty=unc)
    if result.history:
        plot_loss(d / "fit_loss.png", result.history, title)
    if images:
        for kind, tg, im in (("train", p.targets, result.images["train"]),
                             ("heldout", p.heldout_targets, result.images["heldout"])):
            if im is None or tg is None:
                continue
            pv = m["per_view"][kind]
            for i in range(len(im)):
                label = "training" if kind == "train" else "held-out"
                view_png(tg[i], im[i], f"{label} view {i}: PSNR {fmt_psnr(pv[i]['psnr'])}, "
                                       f"SSIM {fmt_ssim(pv[i]['ssim'])}",
                         d / "views" / f"{kind}_{i:03d}.png")
        for i, im in enumerate(result.images["train"]):
            write_exr(d / "fitted" / f"view_{i:03d}.exr", im)
        if p.true_tf is not None:
            for i, tg in enumerate(p.targets):
                write_exr(d / "targets" / f"view_{i:03d}.exr", tg)
    write_html(d)
    return m

