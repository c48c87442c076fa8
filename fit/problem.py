"""The transfer-function fitting problem: recover emission q(s) and absorption κ(s).

Inputs: a scene's volume, cameras, image size and [`dvr.RenderSettings`][dvr.model.settings.RenderSettings], and target
images of the training views (RGBA radiance, ``docs/theory.md``), either read from EXR
files ([`fit.targets.load_targets`][fit.targets.load_targets]) or rendered from the scene's own transfer
function (a synthetic study: that function is then only the ground truth for the
TF-error metrics, never seen by the fit).

Unknowns: the knot values of q and κ through the softplus map of [`fit.params`][fit.params], with

    κ_scale = −ln(1 − ā)/L̄,   q_scale = κ_scale · c̄/ā

(ā the mean target alpha of the pixels whose rays hit the volume box, L̄ their mean path
length in the box: a homogeneous medium with κ_scale gives the targets' mean opacity;
c̄ the mean emitted RGB of those pixels: an opaque medium of colour c̄). The flat start is
q = q_scale and κ = κ_scale at every knot. Only pixels whose alpha residual has a weight
> 0 give ā; targets without alpha (RGB screenshots: alpha weight 0, ``fit.targets``) take
ā = mean(d)/max(d) clipped to [`RGB_START_OPACITY`, 0.95] instead, d =
max_c |RGB − background| per hit pixel (the largest change from the background counts as
opaque). The floor ā ≥ 0.5 starts such fits from a fairly opaque medium: without the alpha
residual nothing holds κ up, and from a nearly transparent start, fits of the tiny scene of
``tests/fit`` tried on dark, grey-blue and white backgrounds drove κ to 0 at most knots,
where from ā = 0.5 they reached the targets.

Residuals (all training views, pixels whose ray hits the volume box: the others do not
depend on the TF, they only add a constant to the loss): ``w·(RGB − RGB*)/peak`` and
``w·(A − A*)``, with ``peak`` the peak target radiance ([`fit.targets.peak_radiance`][fit.targets.peak_radiance]:
the 99.5th percentile of the pixels' brightest channel) and ``w`` optional per-pixel
(or per-pixel-and-channel) mask weights ≥ 0 (a pixel whose weights are all 0 is not
rendered: a mask, or a random subset of the pixels for a cheaper fit). The loss is

    L = ½·(1/M)·Σ ρ(residual) + ½·λ·Σ_f ∫₀¹ (f̃''(s))² ds

with M the number of image residuals (all pixels × 4 channels), ρ(r) = r² (``loss="l2"``)
or a robust loss (``"huber"``, ``"cauchy"``: `fit.robust`), and the curvature prior
of [`fit.params`][fit.params] on the dimensionless q̃ = q·L̄/peak and κ̃ = κ·L̄ (L̄ the mean path
length of the hit rays). ``smoothness`` is λ, or ``"auto"`` (the default): λ chosen by the
Gauss–Newton evidence (``fit.evidence``, ``docs/fitting.md``). With a prior every knot is an
unknown — knots that no ray sees follow their neighbours' straight line; with λ = 0 the
knots that no training ray samples (less than ``min_knot_weight`` samples of hat weight,
[`fit.sampling.sample_histogram`][fit.sampling.sample_histogram]) are kept fixed at their start value instead
(`FitProblem.free`).

``noise``: the per-pixel standard deviation σ of the targets relative to the peak (a
number, or an array ``(V, H, W)`` or ``(V, H, W, 4)`` for pixel-dependent noise such as
Monte Carlo error), in residual units; None (default) estimates it from the residuals.
Pixel-dependent noise whitens the residuals: their weights are multiplied by σ̄/σ_i (σ̄
the geometric mean), so ``noise_sigma`` is σ̄ either way.

``quantisation``: the step Δ of integer-encoded targets in their own units (1/255 for
8-bit linear screenshots, `fit.targets.Targets.step`), or None (float targets).
Rounding to a step of Δ is noise of standard deviation Δ/√12 at least, so σ has the floor
``noise_floor = Δ/(√12·peak)`` (residual units): a given ``noise`` is raised to it
(``noise_sigma = max(noise, noise_floor)``; per pixel for an array), and the evidence's
estimate of σ (``fit.evidence``) never goes below it.

**Volume series.** One TF fitted to several volumes (a simulation's time steps, a 4D
CT): ``volumes`` lists them (``volume`` is the first), ``view_volumes`` gives each training
view's index into it and ``heldout_volumes`` each held-out view's. The volumes share their
shape, spacing, origin and value range, so every view's rays and box are common and only
the s grid a ray samples differs; the residuals, the histograms of sampled values and the
visibility weights are those of every view in its own volume. [`FitProblem.from_scene`][fit.problem.FitProblem.from_scene] builds it from a series scene (``dvr.io.scene``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dvr.errors import bad
from dvr.model import Camera, Rays, RenderSettings, TransferFunction, Volume, check_knots
from dvr.render import render

from .params import CurvaturePrior, Parametrisation
from .robust import LOSSES
from .metrics import sigma_distances, tf_error
from .sampling import (HIST_BINS, sample_histogram, series_sample_histogram,
                       series_visible_histogram, visible_histogram)
from .synthetic import SyntheticTargets
from .targets import Targets, check_images, fibonacci_views, heldout_cameras, peak_radiance, read_targets

__all__ = ["FitProblem", "RGB_START_OPACITY"]

#: targets without alpha: the flat start's mean opacity ā is at least this
RGB_START_OPACITY = 0.5

#: the per-pixel noise σ a problem accepts, relative to the peak radiance: beyond it σ²
#: under- or overflows in float64 (the evidence's β = 1/σ²), and no image is that noisy
NOISE_RANGE = (1e-10, 1e10)

#: float64 matrices of 4R × 4R a fit holds at once (the prior's L and LᵀL, the normal
#: equations H, the evidence's A and its solve, the posterior's pseudo-inverse)
KNOT_MATRICES = 6


def check_knots_memory(func: str, param: str, knots: int) -> None:
    """Refuse, before anything is allocated, a knot count R whose 4R × 4R float64 matrices
    (`KNOT_MATRICES` of them) do not fit in the memory available now; the message
    says to use fewer knots."""
    from dvr.model.memory import check_memory

    n = 4 * int(knots)
    check_memory(KNOT_MATRICES * 8 * n * n, func, param, f"{int(knots):,} knots",
                 "use fewer knots (--knots)")


@dataclass
class FitProblem:
    """A transfer-function fit (see the module docstring).

    Attributes:
        volume: the scalar volume.
        cameras: training views; ``targets[i]`` is the image of ``cameras[i]``.
        targets: ``(V, H, W, 4)`` float32 RGBA training targets.
        knots: R, the number of TF knots to fit.
        settings: the [`dvr.RenderSettings`][dvr.model.settings.RenderSettings] of the renders (the scene's).
        heldout: held-out views (not fitted) and their targets ``(K, H, W, 4)``.
        true_tf: the ground truth when known (synthetic study), for TF-error metrics.
        init_tf: a starting TF (``init="scene"``); None for the flat start.
        smoothness: λ of the curvature prior, or ``"auto"`` (default; the evidence).
        noise: σ of the targets relative to the peak (number or per-pixel array), or
            None (estimated from the residuals).
        loss: ``"l2"`` (default), ``"huber"`` or ``"cauchy"``.
        weights: optional mask weights ``(V, H, W)`` or ``(V, H, W, 4)``, ≥ 0 (alpha
            weight 0: targets without alpha).
        quantisation: the step of integer-encoded targets (their units), or None.
        target_step: the step (fraction of the smallest spacing) and sample placement the
            targets were rendered with when they share the fit's quadrature (dvr's own
            renders at the fit's settings: the inverse crime), else None (real images,
            another renderer or another step). The error bars then leave out the step's
            bias (``fit.sandwich.fine_step_images``): the targets carry the same one.
        min_knot_weight: with λ = 0, a knot with less sampled hat weight than this is fixed.
        volumes: a volume series (``volumes[0]`` is ``volume``), or None: ``[volume]``.
        view_volumes: per training view, its index into ``volumes`` (None: all 0; required
            for a series).
        heldout_volumes: per held-out view, its index into ``volumes`` (as above).
    """

    volume: Volume
    cameras: list
    targets: np.ndarray
    knots: int = 64
    settings: RenderSettings = field(default_factory=RenderSettings)
    heldout: list = field(default_factory=list)
    heldout_targets: np.ndarray | None = None
    true_tf: TransferFunction | None = None
    init_tf: TransferFunction | None = None
    smoothness: float | str = "auto"
    noise: float | np.ndarray | None = None
    loss: str = "l2"
    weights: np.ndarray | None = None
    min_knot_weight: float = 1.0
    description: str = ""
    volumes: list | None = None
    view_volumes: list | None = None
    heldout_volumes: list | None = None
    quantisation: float | None = None
    target_step: float | None = None

    def __post_init__(self):
        f = "FitProblem"
        if not isinstance(self.volume, Volume):
            raise bad(f, "volume", self.volume, "a dvr.Volume")
        cams = list(self.cameras)
        if not cams or not all(isinstance(c, Camera) for c in cams):
            raise bad(f, "cameras", self.cameras, "a non-empty list of dvr.Camera")
        self._check_series(f, len(cams), len(list(self.heldout)))
        W, H = cams[0].width, cams[0].height_px
        if any((c.width, c.height_px) != (W, H) for c in cams + list(self.heldout)):
            raise bad(f, "cameras", [(c.width, c.height_px) for c in cams],
                      "views of one image size")
        self.cameras = cams
        self.width, self.height = int(W), int(H)
        self.knots = check_knots(f, "knots", self.knots)
        check_knots_memory(f, "knots", self.knots)
        if not isinstance(self.settings, RenderSettings) or self.settings.double:
            raise bad(f, "settings", self.settings, "a dvr.RenderSettings with double=False")
        self.targets = check_images(f, "targets", self.targets, len(cams), H, W)
        self.heldout = list(self.heldout)
        if self.heldout:
            if self.heldout_targets is None:
                raise bad(f, "heldout_targets", None, f"{len(self.heldout)} images for the held-out views")
            self.heldout_targets = check_images(f, "heldout_targets", self.heldout_targets,
                                                 len(self.heldout), H, W)
        lam = self.smoothness
        if lam != "auto":
            if isinstance(lam, bool) or not isinstance(lam, (int, float, np.floating)) \
                    or not (np.isfinite(lam) and lam >= 0):
                raise bad(f, "smoothness", lam, "'auto' (the evidence) or a finite weight λ >= 0")
            self.smoothness = float(lam)
        if self.loss not in LOSSES:
            raise bad(f, "loss", self.loss, "one of " + ", ".join(map(repr, LOSSES)))
        self.noise = self._check_noise(f, self.noise, len(cams), H, W)
        q = self.quantisation
        if q is not None:
            if isinstance(q, bool) or not isinstance(q, (int, float, np.floating)) \
                    or not (np.isfinite(q) and q > 0):
                raise bad(f, "quantisation", q, "None (float targets) or the step > 0 of integer "
                                                "targets in their units (1/255 for 8-bit)")
            self.quantisation = float(q)
        if self.weights is not None:
            w = np.asarray(self.weights, dtype=np.float32)
            if w.shape == (len(cams), H, W):
                w = np.repeat(w[..., None], 4, axis=3)
            if w.shape != (len(cams), H, W, 4) or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise bad(f, "weights", self.weights,
                          f"finite weights >= 0 of shape ({len(cams)}, {H}, {W}) or ({len(cams)}, {H}, {W}, 4)")
            self.weights = w
        for name in ("true_tf", "init_tf"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, TransferFunction):
                raise bad(f, name, v, "a dvr.TransferFunction or None")
        self._prepare()

    def _check_series(self, f, V, K):
        vols = [self.volume] if self.volumes is None else list(self.volumes)
        if not vols or not all(isinstance(v, Volume) for v in vols):
            raise bad(f, "volumes", self.volumes, "None or a non-empty list of dvr.Volume")
        if vols[0] is not self.volume:
            raise bad(f, "volume", self.volume, "volumes[0] (the first volume of the series)")
        v0 = vols[0]
        for i, v in enumerate(vols[1:], 1):
            for what, a, b in (("shape", v.data.shape, v0.data.shape), ("spacing", v.spacing, v0.spacing),
                               ("origin", v.origin, v0.origin), ("value_range", v.value_range, v0.value_range)):
                if a != b:
                    raise bad(f, "volumes", f"volume {i} with {what} {a}",
                              f"volumes sharing one box and value range ({what} {b} as volume 0)")
        self.volumes = vols
        for name, n in (("view_volumes", V), ("heldout_volumes", K)):
            idx = getattr(self, name)
            if idx is None:
                if len(vols) > 1 and n:
                    raise bad(f, name, None, f"{n} indices into volumes (a series of {len(vols)}: "
                                             "the volume each view sees)")
                idx = [0] * n
            idx = list(idx)
            if len(idx) != n or not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool)
                                        and 0 <= i < len(vols) for i in idx):
                raise bad(f, name, getattr(self, name), f"{n} indices in [0, {len(vols)})")
            setattr(self, name, [int(i) for i in idx])

    @property
    def is_series(self) -> bool:
        """Whether the views see more than one volume."""
        return len(self.volumes) > 1

    @staticmethod
    def _check_noise(f, noise, V, H, W):
        lo, hi = NOISE_RANGE
        if noise is None:
            return None
        if np.ndim(noise) == 0:
            try:
                ok = not isinstance(noise, (bool, str)) and lo <= float(noise) <= hi
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise bad(f, "noise", noise, f"None (estimated) or a standard deviation from {lo:g} "
                                            f"to {hi:g} relative to the peak radiance")
            return float(noise)
        try:
            a = np.asarray(noise, dtype=np.float64)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape == (V, H, W):
            a = np.repeat(a[..., None], 4, axis=3)
        if a.shape != (V, H, W, 4) or not np.all((a >= lo) & (a <= hi)):
            raise bad(f, "noise", noise, f"a number or an array of standard deviations from {lo:g} "
                                         f"to {hi:g} of shape ({V}, {H}, {W}) or ({V}, {H}, {W}, 4)")
        return a

    @property
    def auto_smoothness(self) -> bool:
        return self.smoothness == "auto"

    # -- derived quantities -----------------------------------------------------------
    def _prepare(self):
        vol = self.volume
        self.rays = Rays.for_settings(self.cameras, vol, self.settings)
        # rays whose pixel has weight 0 in every channel carry no residual: not rendered
        # (a pixel mask, or a random subset of the pixels for a cheaper fit)
        self.hit = self.rays.hit.copy()
        if self.weights is not None:
            self.hit &= np.any(self.weights.reshape(-1, 4) > 0, axis=1)
        if not self.hit.any():
            raise bad("FitProblem", "cameras", f"{len(self.cameras)} views",
                      "views whose rays hit the volume box (no training ray does)")
        self.step_length = vol.step_length(self.settings.step)
        self.settings.check_steps(float(self.rays.segment_lengths.max()), self.step_length,
                                  "FitProblem")
        tg = self.targets.reshape(-1, 4).astype(np.float64)
        bg = np.asarray(self.settings.background, dtype=np.float64)
        self.peak = peak_radiance(tg)
        h = self.hit
        wts = np.ones((self.rays.count, 4)) if self.weights is None else self.weights.reshape(-1, 4)
        h_a = h & (wts[:, 3] > 0)  # hit pixels whose alpha is known and fitted
        if h_a.any():
            a_mean = float(np.clip(tg[h_a, 3].mean(), 1e-3, 0.99))
            h_c = h_a
        else:  # no alpha: how far from the background, relative to the largest change
            d = np.abs(tg[:, :3] - bg).max(axis=1)
            h_c = h & (wts[:, :3].max(axis=1) > 0)
            a_mean = float(np.clip(d[h_c].mean() / max(float(d[h_c].max()), 1e-12), RGB_START_OPACITY, 0.95))
        L_mean = float(self.rays.segment_lengths[h].mean())
        self.k_scale = float(-np.log1p(-a_mean) / max(L_mean, 1e-12))
        alpha = tg[:, 3:4] if h_a.any() else a_mean
        emitted = tg[:, :3] - (1 - alpha) * bg  # C = RGB − T·bg
        c_mean = float(np.maximum(emitted[h_c].mean(), 0.0))
        self.q_scale = float(max(self.k_scale * c_mean / a_mean, 1e-6 * self.k_scale))
        #: per ray (all pixels of the training views, camera order): its volume's index
        self.ray_volume = np.repeat(np.asarray(self.view_volumes, np.int64),
                                    [c.pixels for c in self.cameras])
        if self.is_series:
            counts, edges, kw = series_sample_histogram(self.volumes, self.ray_volume, self.rays,
                                                        self.step_length, HIST_BINS, self.knots)
        else:
            counts, edges, kw = sample_histogram(vol, self.rays, self.step_length, HIST_BINS, self.knots)
        self.hist_counts, self.hist_edges, self.knot_weight = counts, edges, kw
        observed = kw >= self.min_knot_weight
        self.free = observed if self.smoothness == 0 else np.ones(self.knots, dtype=bool)
        self.observed = observed
        if not observed.any():
            raise bad("FitProblem", "cameras", f"{len(self.cameras)} views",
                      "views whose rays sample the volume")
        # residual weights per pixel-channel (hit rays only), including the 1/peak scale
        w = np.ones((self.rays.count, 4), dtype=np.float64)
        if self.weights is not None:
            w *= self.weights.reshape(-1, 4)
        w[:, :3] /= self.peak
        self.noise_sigma = None
        #: σ's floor from the quantisation of integer targets (residual units), or None
        self.noise_floor = (None if self.quantisation is None
                            else float(self.quantisation / (np.sqrt(12.0) * self.peak)))
        if isinstance(self.noise, np.ndarray):
            sig = self.noise.reshape(-1, 4)
            if self.noise_floor is not None:
                sig = np.maximum(sig, self.noise_floor)
            ref = float(np.exp(np.mean(np.log(sig[h]))))
            w *= ref / sig
            self.noise_sigma = ref
        elif self.noise is not None:
            self.noise_sigma = max(float(self.noise), self.noise_floor or 0.0)
        self.res_weight = w[h].astype(np.float32)
        self.n_data = int(np.count_nonzero(self.res_weight > 0))  # residuals that see θ
        self.res_target = self.targets.reshape(-1, 4)[h]
        self.n_residuals = int(self.rays.count * 4)  # M: every pixel and channel
        miss = ~h
        r_miss = (w[miss] * (np.concatenate([np.broadcast_to(bg, (miss.sum(), 3)),
                                             np.zeros((miss.sum(), 1))], 1) - tg[miss]))
        self.miss_res = r_miss.ravel()  # residuals of the rays that miss the box (constant)
        self.miss_sse = float(np.sum(r_miss ** 2))  # constant part of Σ residual²
        self.path_length = L_mean
        self.params = Parametrisation(self.knots, self.q_scale, self.k_scale, self.free)
        self.prior = CurvaturePrior(self.knots, L_mean, self.peak)

    # -- parameters (fit.params) --------------------------------------------------------
    @property
    def n_params(self) -> int:
        return self.params.n_params

    def tf_to_z(self, tf: TransferFunction) -> np.ndarray:
        t = tf.resampled(self.knots) if tf.knots != self.knots else tf
        return self.params.z_of(t.emission, t.absorption)

    def start_z(self, init: str = "flat") -> np.ndarray:
        if init == "flat":
            return self.params.flat_z()
        if init == "scene":
            if self.init_tf is None:
                raise bad("FitProblem.start_z", "init", init,
                          "'flat' ('scene' needs a starting TF: the scene has no [transfer])")
            return self.tf_to_z(self.init_tf)
        raise bad("FitProblem.start_z", "init", init, "'flat' or 'scene'")

    def z_to_tf(self, z) -> TransferFunction:
        q, k = self.params.qk(np.asarray(z, dtype=np.float64))
        return TransferFunction(q, k)

    # -- rendering (NumPy level, for evaluation) --------------------------------------
    def render_views(self, tf: TransferFunction, cameras, volumes=None) -> np.ndarray:
        """Images ``(V, H, W, 4)`` float32 of ``cameras`` under ``tf``; ``volumes``: each
        camera's index into `volumes` (default: the problem's own for
        ``self.cameras`` and ``self.heldout``; other cameras need it for a series)."""
        cams = list(cameras)
        if not cams:
            return np.zeros((0, self.height, self.width, 4), np.float32)
        if volumes is None:
            if cameras is self.cameras:
                volumes = self.view_volumes
            elif cameras is self.heldout:
                volumes = self.heldout_volumes
            elif self.is_series:
                raise bad("FitProblem.render_views", "volumes", None,
                          f"{len(cams)} indices into the series' {len(self.volumes)} volumes")
            else:
                volumes = [0] * len(cams)
        vidx = [int(i) for i in volumes]
        if len(vidx) != len(cams) or not all(0 <= i < len(self.volumes) for i in vidx):
            raise bad("FitProblem.render_views", "volumes", volumes,
                      f"{len(cams)} indices in [0, {len(self.volumes)})")
        if len(set(vidx)) == 1:
            return np.stack(render(self.volumes[vidx[0]], tf, cams, self.settings)).astype(np.float32)
        out: list = [None] * len(cams)
        for v in sorted(set(vidx)):  # each view keeps its jitter offsets among all
            idx = [i for i, w in enumerate(vidx) if w == v]
            for i, img in zip(idx, render(self.volumes[v], tf, cams, self.settings, only=idx)):
                out[i] = img
        return np.stack(out).astype(np.float32)

    def visibility(self, tf: TransferFunction | None = None):
        """``(weights, edges)`` of [`fit.sampling.visible_histogram`][fit.sampling.visible_histogram] over the training
        rays under ``tf`` (default the truth; cached for it)."""
        tf = self.true_tf if tf is None else tf
        if tf is None:
            raise bad("FitProblem.visibility", "tf", None, "a TransferFunction (the problem has no truth)")
        if tf is self.true_tf and getattr(self, "_true_vis", None) is not None:
            return self._true_vis
        if self.is_series:
            out = series_visible_histogram(self.volumes, self.ray_volume, tf, self.rays,
                                           self.settings, HIST_BINS)
        else:
            out = visible_histogram(self.volume, tf, self.rays, self.settings, HIST_BINS)
        if tf is self.true_tf:
            self._true_vis = out
        return out

    def tf_error(self, tf: TransferFunction, identifiable=None) -> dict | None:
        """[`fit.metrics.tf_error`][fit.metrics.tf_error] of ``tf`` against the truth, weighted by what the
        training images see under the truth (None without a truth)."""
        if self.true_tf is None:
            return None
        w, edges = self.visibility()
        return tf_error(tf, self.true_tf, w, edges, identifiable)

    def sigma_distances(self, res) -> np.ndarray | None:
        """[`fit.metrics.sigma_distances`][fit.metrics.sigma_distances] of a fit ``res`` (``FitResult``) against the
        truth on the fit's knots (None without a truth or without uncertainties)."""
        if self.true_tf is None or res.uncertainty is None:
            return None
        t = self.true_tf.resampled(self.knots)
        truth = np.concatenate([t.emission, t.absorption[:, None]], 1)
        return sigma_distances(self.params.theta(res.z_best), truth, res.uncertainty)

    def miss_loss(self, robust=None) -> float:
        """The constant part of the loss L from the rays that miss the box:
        ``½·Σ ρ(r_miss)/M`` (ρ = r² without a robust loss)."""
        r = self.miss_res
        sse = float(np.sum(r * r)) if robust is None else float(np.sum(robust.rho(r)))
        return 0.5 * sse / self.n_residuals

    def summary(self) -> dict:
        return {"knots": self.knots, "views": len(self.cameras), "heldout_views": len(self.heldout),
                "image_size": [self.height, self.width], "pixels": int(self.rays.count),
                "hit_pixels": int(self.hit.sum()), "unknowns": self.n_params,
                "q_scale": self.q_scale, "kappa_scale": self.k_scale, "peak": self.peak,
                "path_length": self.path_length, "smoothness": self.smoothness,
                "noise": self.noise_sigma, "noise_given": self.noise is not None,
                "noise_floor": self.noise_floor, "quantisation": self.quantisation,
                "loss": self.loss, "volumes": len(self.volumes),
                "unobserved_knots": np.nonzero(~self.observed)[0].tolist(),
                "fixed_knots": np.nonzero(~self.free)[0].tolist(),
                "settings": self.settings.as_dict()}

    # -- construction -----------------------------------------------------------------
    @staticmethod
    def from_scene(scene, *, targets=None, knots: int = 64, heldout: int | None = None,
                   views: str = "scene", n_views: int | None = None,
                   smoothness: float | str = "auto", noise=None, loss: str = "l2",
                   weights=None, heldout_elevation: float | None = None,
                   synthetic: "SyntheticTargets | None" = None,
                   encoding: str | None = None) -> "FitProblem":
        """Build the problem of a [`dvr.io.Scene`][dvr.io.scene.Scene].

        ``targets``: None (synthetic: targets and held-out views rendered from the scene's
        TF, which becomes ``true_tf``, by ``synthetic`` — [`fit.synthetic.SyntheticTargets`][fit.synthetic.SyntheticTargets]: which renderer, step and added noise; default dvr itself at the
        scene's settings; but a scene whose cameras name their ``image`` fits those), a
        directory of ``view_NNN.exr``/``.png``/… (one per camera; the last ``heldout`` of
        them are held out, default 2; [`fit.targets.read_targets`][fit.targets.read_targets] with ``encoding``
        and the scene's background), a [`fit.targets.Targets`][fit.targets.Targets] or an array
        ``(V, H, W, 4)``. Targets without alpha get alpha weight 0 (multiplied into
        ``weights``, the per-pixel weights of every camera), integer ones the
        ``quantisation`` of their step.
        ``views``: ``"scene"`` (the scene's cameras) or ``"fibonacci"`` (``n_views`` views
        on a Fibonacci sphere at the scene cameras' distance; synthetic only). ``heldout``
        (synthetic): extra orbit views (default 4) around the scene's cameras, see
        [`heldout_cameras`][fit.targets.heldout_cameras]. ``smoothness``, ``noise``, ``loss``: as the fields."""
        f = "FitProblem.from_scene"
        if not hasattr(scene, "cameras") or not hasattr(scene, "volume"):
            raise bad(f, "scene", scene, "a dvr.io.Scene (a scene file is read by "
                                         "dvr.io.load_scene(path) first)", TypeError)
        cams = list(scene.cameras)
        scene_cams = cams
        series = list(getattr(scene, "volumes", None) or [scene.volume])
        cam_vol = list(getattr(scene, "camera_volumes", None) or [0] * len(cams))[:len(cams)]
        if views not in ("scene", "fibonacci"):
            raise bad(f, "views", views, "'scene' or 'fibonacci'")
        if views == "fibonacci":
            if targets is not None:
                raise bad(f, "views", views, "'scene' when targets are given (they belong to the scene's cameras)")
            if len(series) == 1:
                cams = fibonacci_views(cams, len(cams) if n_views is None else n_views)
                cam_vol = [0] * len(cams)
            else:  # n_views per volume (default: as many as it has)
                new, new_vol = [], []
                for v in sorted(set(cam_vol)):
                    mine = [c for c, w in zip(cams, cam_vol) if w == v]
                    got = fibonacci_views(mine, len(mine) if n_views is None else n_views)
                    new += got
                    new_vol += [v] * len(got)
                cams, cam_vol = new, new_vol
        elif n_views is not None and n_views != len(cams):
            raise bad(f, "n_views", n_views, f"None or the scene's view count {len(cams)} (views='scene')")
        W, H = int(scene.width), int(scene.height)
        common = dict(settings=scene.settings, smoothness=smoothness, knots=knots, noise=noise,
                      loss=loss, description=str(getattr(scene, "path", "") or ""))
        if len(series) > 1:
            common["volumes"] = series
        images = list(getattr(scene, "camera_images", None) or [])
        if targets is None and images and views == "scene":
            targets = read_targets(images, len(cams), W, H, encoding=encoding,
                                   background=scene.settings.background, func=f,
                                   param="scene [[camera]].image")
        if targets is None:
            if scene.transfer is None:
                raise bad(f, "targets", None, "a directory of target images (the scene has no "
                                              "[transfer] table to render synthetic targets from)")
            K = 4 if heldout is None else int(heldout)
            if K < 0:
                raise bad(f, "heldout", heldout, "an integer >= 0")
            ho = heldout_cameras(scene_cams, K, heldout_elevation)
            # a series: the held-out views go round the volumes that have training views
            seen = sorted(set(cam_vol))
            ho_vol = [seen[j % len(seen)] for j in range(len(ho))]
            gen = synthetic or SyntheticTargets()
            imgs = gen.render(scene, cams + ho, None if len(series) == 1 else cam_vol + ho_vol)
            tg = imgs[:len(cams)]
            ht = imgs[len(cams):] if ho else None
            if len(series) > 1:
                common.update(view_volumes=cam_vol, heldout_volumes=ho_vol)
            same = gen.renderer == "dvr" and gen.step_for(scene) == scene.settings.step
            return FitProblem(scene.volume, cams, tg, heldout=ho, heldout_targets=ht,
                              true_tf=scene.transfer, init_tf=scene.transfer, weights=weights,
                              target_step=scene.settings.step if same else None, **common)
        if isinstance(targets, (str, Path)):
            targets = read_targets(targets, len(cams), W, H, encoding=encoding,
                                   background=scene.settings.background)
        quant = None
        if isinstance(targets, Targets):
            tg = check_images(f, "targets", targets.images, len(cams), H, W)
            quant = targets.step
            tw = targets.weights()
            if tw is not None:
                weights = tw if weights is None else _broadcast4(weights) * tw
        else:
            tg = check_images(f, "targets", targets, len(cams), H, W)
        K = 2 if heldout is None else int(heldout)
        if not (0 <= K < len(cams)):
            raise bad(f, "heldout", heldout, f"an integer 0 <= K < {len(cams)} (views held out of the fit)")
        n = len(cams) - K
        w = None if weights is None else np.asarray(weights)[:n]
        if len(series) > 1:
            common.update(view_volumes=cam_vol[:n], heldout_volumes=cam_vol[n:])
        return FitProblem(scene.volume, cams[:n], tg[:n], heldout=cams[n:],
                          heldout_targets=tg[n:] if K else None, true_tf=None,
                          init_tf=scene.transfer, weights=w, quantisation=quant, **common)


def _broadcast4(w) -> np.ndarray:
    """Weights ``(V, H, W)`` or ``(V, H, W, 4)`` as ``(V, H, W, 4)`` float32."""
    a = np.asarray(w, dtype=np.float32)
    return np.repeat(a[..., None], 4, axis=-1) if a.ndim == 3 else a
