"""The run folder of a fit: fitted TF, metrics and plots.

``write_report(run_dir, result)`` writes

- ``transfer.toml`` — the fitted transfer function as a ``[transfer]`` table
  (``TransferFunction.save``; every knot, the fixed unobserved ones included);
- ``metrics.json`` — see :func:`evaluate` (solver, iterations, renderer calls, times,
  loss, PSNR/SSIM on training and held-out views, TF errors);
- ``fit_tf.png`` — recovered (and true) q per channel and κ over s, with the histogram
  of sampled s values behind them and the unobserved ranges shaded;
- ``fit_loss.png`` — loss and held-out PSNR per iteration;
- ``views/train_NNN.png``, ``views/heldout_NNN.png`` — strips of target | fitted |
  10 × |difference| (RGB, one exposure per view: that of the target);
- ``fitted/view_NNN.exr`` (and ``targets/view_NNN.exr`` for synthetic targets) — the
  HDR images, so a synthetic run's targets can be refitted with ``--targets``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dvr.io import atomic_write_bytes, auto_exposure, save_transfer, tonemap, write_exr, write_png

from .metrics import psnr, ssim

__all__ = ["evaluate", "write_report", "plot_tf", "plot_loss", "view_strip"]

TF_NOTE = ("relative L2 error of the fitted q (R, G, B together) and κ against the true TF, "
           "evaluated at the centres of 1024 bins over s and weighted by the visible path "
           "length of each bin: Σ over the training rays' samples of T·w (path length times "
           "the transmittance in front of the sample, under the true TF); s values that no "
           "ray samples, or only behind opaque material, leave no trace in any image and "
           "cannot be recovered. worst_knot: the largest error at a knot the images see, "
           "relative to the weighted RMS of the truth")


UNCERTAINTY_NOTE = ("one-sigma values of every knot from the Gauss-Newton posterior "
                    "(H/σ² + α LᵀL)⁻¹ at the fit (fit.evidence.posterior), σ the noise given "
                    "or estimated from the residuals; a knot whose sigma exceeds its value "
                    "is not identifiable")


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


def evaluate(result) -> dict:
    """Metrics of a :class:`fit.driver.FitResult` (renders the best TF once per view set).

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
        "tf_error": None,
        "unobserved_knots": np.nonzero(~p.observed)[0].tolist(),
        "seed": result.seed, "init": result.init, "resumed_from": result.resumed_from,
        "options": result.options, "problem": p.summary(),
        "histogram_64": np.add.reduceat(p.hist_counts, np.arange(0, p.hist_counts.size,
                                                                 p.hist_counts.size // 64)).astype(int).tolist(),
    }
    unc = getattr(result, "uncertainty", None)
    if unc is not None:
        out["uncertainty"] = uncertainty_table(unc)
        out["uncertainty"].update(method=UNCERTAINTY_NOTE, sigma=_finite(unc["sigma"]),
                                  lam=_finite(unc["lam"]))
    if getattr(result, "evidence", None):
        out["evidence"] = json_safe(result.evidence)
    if p.true_tf is not None:
        e = p.tf_error(tf, None if unc is None else unc["identifiable"])
        out["tf_error"] = {"kappa": _finite(e["kappa"]), "q": _finite(e["q"]),
                           "worst_knot": json_safe(e["worst_knot"]), "note": TF_NOTE}
    out["trace"] = [[_finite(h["seconds"]), _finite(h.get("heldout_psnr"))] for h in result.history]
    return out


# ---------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_tf(path, problem, tf, true_tf=None, title: str = "") -> None:
    """q per channel and κ over s, fitted (solid) and true (dashed), with the sampled-s
    histogram (log scale, grey) behind them and unobserved knots' ranges shaded."""
    plt = _plt()
    s = np.linspace(0, 1, 1001)
    c = 0.5 * (problem.hist_edges[:-1] + problem.hist_edges[1:])
    h = problem.hist_counts
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    colours = ("tab:red", "tab:green", "tab:blue")
    for ax, which in zip(axes, ("q", "kappa")):
        hx = ax.twinx()
        hx.fill_between(c, np.maximum(h, 0.5), 0.5, step="mid", color="0.85", lw=0)
        hx.set_yscale("log")
        hx.set_ylabel("samples per bin (training rays)", color="0.5")
        ax.set_zorder(hx.get_zorder() + 1)
        ax.patch.set_visible(False)
        R = problem.knots
        for k in np.nonzero(~problem.free)[0]:
            ax.axvspan(max(0, (k - 1) / (R - 1)), min(1, (k + 1) / (R - 1)), color="orange",
                       alpha=0.08, lw=0)
        if which == "q":
            for ch in range(3):
                ax.plot(s, tf.emission_at(s)[:, ch], color=colours[ch], lw=1.6, label=f"fit q_{'RGB'[ch]}")
                if true_tf is not None:
                    ax.plot(s, true_tf.emission_at(s)[:, ch], color=colours[ch], lw=1, ls="--",
                            label=f"true q_{'RGB'[ch]}")
            ax.set_ylabel("emission q (radiance / world unit)")
        else:
            ax.plot(s, tf.absorption_at(s), color="k", lw=1.6, label="fit κ")
            if true_tf is not None:
                ax.plot(s, true_tf.absorption_at(s), color="k", lw=1, ls="--", label="true κ")
            ax.set_ylabel("absorption κ (1 / world unit)")
        ax.set_xlabel("s")
        ax.set_xlim(0, 1)
        ax.legend(fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save_fig(fig, path)


def plot_loss(path, history, title: str = "") -> None:
    plt = _plt()
    it = [h["iteration"] for h in history]
    loss = [h["loss"] for h in history]
    hp = [h.get("heldout_psnr") for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(it, np.maximum(np.asarray(loss, dtype=float), 1e-300), "k-", lw=1.4, label="loss")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss")
    if any(v is not None for v in hp):
        bx = ax.twinx()
        bx.plot(it, [np.nan if v is None else v for v in hp], "-", color="tab:blue", lw=1.2)
        bx.set_ylabel("held-out PSNR (dB)", color="tab:blue")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    _save_fig(fig, path)


def _save_fig(fig, path):
    import io

    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def view_strip(target, fitted, diff_gain: float = 10.0) -> np.ndarray:
    """uint8 (H, 3W + 2·gap, 3): target | fitted | diff_gain·|fitted − target| (RGB), all
    tone-mapped with the target's auto exposure."""
    t = np.asarray(target, dtype=np.float64)[..., :3]
    f = np.asarray(fitted, dtype=np.float64)[..., :3]
    e = auto_exposure(t)
    parts = [tonemap(t, e), tonemap(f, e), tonemap(np.abs(f - t) * diff_gain, e)]
    gap = np.full((t.shape[0], 2, 3), 255, np.uint8)
    return np.concatenate([parts[0], gap, parts[1], gap, parts[2]], axis=1)


# ---------------------------------------------------------------------------------------
# the run folder
# ---------------------------------------------------------------------------------------
def write_report(run_dir, result, *, images: bool = True, extra: dict | None = None) -> dict:
    """Write the run folder (module docstring); returns the metrics dict."""
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    m = evaluate(result)
    if extra:
        m.update(extra)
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
    plot_tf(d / "fit_tf.png", p, result.tf, p.true_tf, title)
    if result.history:
        plot_loss(d / "fit_loss.png", result.history, title)
    if images:
        for kind, tg, im in (("train", p.targets, result.images["train"]),
                             ("heldout", p.heldout_targets, result.images["heldout"])):
            if im is None or tg is None:
                continue
            for i in range(len(im)):
                write_png(d / "views" / f"{kind}_{i:03d}.png", view_strip(tg[i], im[i]))
        for i, im in enumerate(result.images["train"]):
            write_exr(d / "fitted" / f"view_{i:03d}.exr", im)
        if p.true_tf is not None:
            for i, tg in enumerate(p.targets):
                write_exr(d / "targets" / f"view_{i:03d}.exr", tg)
    return m
