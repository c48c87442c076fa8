"""Image and transfer-function error measures of a fit.

- [`psnr`][fit.metrics.psnr] and [`ssim`][fit.metrics.ssim] compare rendered RGB images with targets. Both normalise
  by a *peak* radiance (default: the largest target RGB value of the image set), since the
  images are linear HDR radiance, not 8-bit values: PSNR = 10·log10(peak² / MSE) with the
  MSE over all pixels and the three colour channels of all views; SSIM is the mean over
  views and channels of Wang et al.'s index on ``image / peak`` (data range 1), Gaussian
  window 11×11 with σ = 1.5, ``K1 = 0.01``, ``K2 = 0.03``, statistics over the window
  positions that lie fully inside the image (the "valid" region, as in the reference
  MATLAB code).
- [`tf_error`][fit.metrics.tf_error] is the relative L2 error of q (all channels together) and of κ between
  a fitted and a true transfer function, weighted over s by what the training images see
  of each value: the path length the training rays sample there times the transmittance
  in front of the samples ([`fit.sampling.visible_histogram`][fit.sampling.visible_histogram], under the true TF).
  Values of s that no ray samples, or only behind opaque material, get (almost) weight 0:
  they leave no trace in any image and cannot be recovered. It also reports the worst
  identifiable knot — the largest error at a knot the images see — so that an average
  cannot hide one bad knot.
"""

from __future__ import annotations

import numpy as np

from dvr.errors import bad

__all__ = ["psnr", "ssim", "gaussian_window", "tf_error", "mse", "sigma_distances"]


def _as_stack(func: str, name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[-1] not in (3, 4):
        raise bad(func, name, a, "images (H, W, 3|4) or a stack (V, H, W, 3|4)")
    if not np.all(np.isfinite(a)):
        raise bad(func, name, a, "finite values")
    return a


def _pair(func, image, target):
    x = _as_stack(func, "image", image)
    y = _as_stack(func, "target", target)
    if x.shape[:3] != y.shape[:3]:
        raise bad(func, "image", x, f"the target's shape {y.shape[:3]} (views, H, W)")
    return x[..., :3], y[..., :3]


def _peak(y: np.ndarray, peak) -> float:
    if peak is None:
        p = float(y.max())
        return p if p > 0 else 1.0
    p = float(peak)
    if not (np.isfinite(p) and p > 0):
        raise bad("psnr/ssim", "peak", peak, "a finite radiance > 0 (or None: the target maximum)")
    return p


def mse(image, target) -> float:
    """Mean squared RGB difference over all pixels, channels and views."""
    x, y = _pair("mse", image, target)
    return float(np.mean((x - y) ** 2))


def psnr(image, target, peak: float | None = None) -> float:
    """PSNR in dB of RGB ``image`` against ``target`` (stacks ``(V, H, W, 3|4)`` or single
    images; alpha ignored): ``10·log10(peak² / MSE)``, ``peak`` default the target maximum.
    Identical images give ``inf``."""
    x, y = _pair("psnr", image, target)
    p = _peak(y, peak)
    m = float(np.mean((x - y) ** 2))
    return float("inf") if m == 0 else float(10 * np.log10(p * p / m))


def gaussian_window(size: int = 11, sigma: float = 1.5) -> np.ndarray:
    """Normalised 1-D Gaussian taps (the 2-D window is their outer product)."""
    x = np.arange(size) - (size - 1) / 2
    g = np.exp(-(x * x) / (2 * sigma * sigma))
    return g / g.sum()


def _filter_valid(img: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Separable 'valid' correlation of (..., H, W) with g ⊗ g."""
    n = g.size
    H, W = img.shape[-2:]
    rows = sum(g[i] * img[..., i:H - n + 1 + i, :] for i in range(n))
    return sum(g[i] * rows[..., :, i:W - n + 1 + i] for i in range(n))


def ssim(image, target, peak: float | None = None, size: int = 11, sigma: float = 1.5,
         k1: float = 0.01, k2: float = 0.03) -> float:
    """Mean SSIM over views and RGB channels of ``image`` against ``target``, both divided
    by ``peak`` (default the target maximum) so the data range is 1. Images smaller than
    the window use a window of their size."""
    x, y = _pair("ssim", image, target)
    p = _peak(y, peak)
    x = np.moveaxis(x / p, -1, 1)  # (V, 3, H, W)
    y = np.moveaxis(y / p, -1, 1)
    size = int(min(size, x.shape[-1], x.shape[-2]))
    g = gaussian_window(size, sigma)
    c1, c2 = (k1 * 1.0) ** 2, (k2 * 1.0) ** 2
    mx, my = _filter_valid(x, g), _filter_valid(y, g)
    sxx = _filter_valid(x * x, g) - mx * mx
    syy = _filter_valid(y * y, g) - my * my
    sxy = _filter_valid(x * y, g) - mx * my
    num = (2 * mx * my + c1) * (2 * sxy + c2)
    den = (mx * mx + my * my + c1) * (sxx + syy + c2)
    return float(np.mean(num / den))


#: what a knot must be seen with, relative to the most seen knot, to count in the worst knot
WORST_KNOT_MIN_WEIGHT = 1e-3


def tf_error(fitted, true, hist_counts, hist_edges, identifiable=None) -> dict:
    """Weighted relative L2 errors of a fitted transfer function, and its worst knot.

    ``fitted``, ``true``: [`dvr.TransferFunction`][dvr.model.transfer.TransferFunction] (any knot counts; both are read
    at the bin centres). ``hist_counts``/``hist_edges``: the weights h_b of bins of s —
    [`fit.sampling.visible_histogram`][fit.sampling.visible_histogram] (what the metric is meant for) or the plain
    sample histogram. Returns ``{"kappa": e_κ, "q": e_q, "worst_knot": {...}}`` with
    ``e_κ = sqrt(Σ_b h_b (κ_fit − κ_true)² / Σ_b h_b κ_true²)`` (b over bins at their
    centres) and ``e_q`` the same with the squared difference summed over R, G, B.
    ``worst_knot``: at the fitted TF's knots s_k whose weight ``Σ_b h_b·hat_k(s_b)`` is at
    least `WORST_KNOT_MIN_WEIGHT` of the largest (and, when ``identifiable`` — bool
    ``(R,)`` — is given, flagged identifiable), the largest ``|κ_fit − κ_true|(s_k)`` and
    ``‖q_fit − q_true‖(s_k)`` relative to the weighted RMS of the truth:
    ``{"kappa", "q", "kappa_knot", "q_knot", "knots_counted"}``.
    A true function that is 0 wherever rays sample gives ``inf`` for a nonzero fit."""
    h = np.asarray(hist_counts, dtype=np.float64)
    e = np.asarray(hist_edges, dtype=np.float64)
    if h.ndim != 1 or e.shape != (h.size + 1,):
        raise bad("tf_error", "hist_edges", e, f"{h.size + 1} bin edges for {h.size} counts")
    s = 0.5 * (e[:-1] + e[1:])
    out = {}
    dk = fitted.absorption_at(s) - true.absorption_at(s)
    dq = fitted.emission_at(s) - true.emission_at(s)
    rms = {}
    for name, diff, ref in (("kappa", dk ** 2, true.absorption_at(s) ** 2),
                            ("q", (dq ** 2).sum(-1), (true.emission_at(s) ** 2).sum(-1))):
        num, den = float(np.sum(h * diff)), float(np.sum(h * ref))
        out[name] = float(np.sqrt(num / den)) if den > 0 else (0.0 if num == 0 else float("inf"))
        rms[name] = float(np.sqrt(den / max(float(h.sum()), 1e-300)))
    # the worst knot the images see
    R = fitted.knots
    u = np.clip(s, 0, 1) * (R - 1)
    k = np.minimum(np.floor(u).astype(int), R - 2)
    f = u - k
    kw = np.bincount(k, h * (1 - f), R) + np.bincount(k + 1, h * f, R)
    seen = kw >= WORST_KNOT_MIN_WEIGHT * max(float(kw.max()), 1e-300)
    if identifiable is not None:
        seen &= np.asarray(identifiable, dtype=bool)
    sk = fitted.positions
    ek = np.abs(fitted.absorption - true.absorption_at(sk)) / max(rms["kappa"], 1e-300)
    eq = np.linalg.norm(fitted.emission - true.emission_at(sk), axis=1) / max(rms["q"], 1e-300)
    worst = {"knots_counted": int(seen.sum())}
    for name, err in (("kappa", ek), ("q", eq)):
        if seen.any():
            j = int(np.argmax(np.where(seen, err, -1.0)))
            worst[name], worst[f"{name}_knot"] = float(err[j]), j
        else:
            worst[name], worst[f"{name}_knot"] = None, None
    out["worst_knot"] = worst
    return out


def sigma_distances(theta, truth, uncertainty) -> np.ndarray:
    """``|θ − θ_true| / σ`` of every identifiable knot value (1-D, float64).

    ``theta``, ``truth``: ``(R, 4)`` knot values per row (q_r, q_g, q_b, κ) — the fit's and
    the true TF's on the fit's knots; ``uncertainty``: the fit's one-sigma values
    (``FitResult.uncertainty``: ``emission`` (R, 3), ``absorption`` (R,) and their
    ``*_identifiable`` masks). Calibrated error bars put about 68 % of these at ≤ 1,
    95 % at ≤ 2."""
    u = uncertainty
    sd = np.concatenate([np.asarray(u["emission"], np.float64),
                         np.asarray(u["absorption"], np.float64)[:, None]], 1)
    ok = np.concatenate([np.asarray(u["emission_identifiable"], bool),
                         np.asarray(u["absorption_identifiable"], bool)[:, None]], 1)
    theta, truth = np.asarray(theta, np.float64), np.asarray(truth, np.float64)
    if theta.shape != sd.shape or truth.shape != sd.shape:
        raise bad("sigma_distances", "theta/truth", (theta.shape, truth.shape), f"shape {sd.shape}")
    return np.abs(theta - truth)[ok] / sd[ok]
