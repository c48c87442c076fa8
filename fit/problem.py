"""The transfer-function fitting problem: recover emission q(s) and absorption κ(s).

Inputs: a scene's volume, cameras, image size and :class:`dvr.RenderSettings`, and target
images of the training views (RGBA radiance, ``docs/theory.md``), either read from EXR
files (:func:`fit.targets.load_targets`) or rendered from the scene's own transfer
function (a synthetic study: that function is then only the ground truth for the
TF-error metrics, never seen by the fit).

Unknowns: the knot values of q and κ through the softplus map of :mod:`fit.params`, with

    κ_scale = −ln(1 − ā)/L̄,   q_scale = κ_scale · c̄/ā

(ā the mean target alpha of the pixels whose rays hit the volume box, L̄ their mean path
length in the box: a homogeneous medium with κ_scale gives the targets' mean opacity;
c̄ the mean emitted RGB of those pixels: an opaque medium of colour c̄). The flat start is
q = q_scale and κ = κ_scale at every knot.

Residuals (all training views, pixels whose ray hits the volume box: the others do not
depend on the TF, they only add a constant to the loss): ``w·(RGB − RGB*)/peak`` and
``w·(A − A*)``, with ``peak`` the largest target RGB value and ``w`` optional per-pixel
(or per-pixel-and-channel) mask weights ≥ 0. The loss is

    L = ½·(1/M)·Σ residual² + ½·λ·(1/(R − 1))·Σ_k [Σ_c (Δq̂_k,c)² + (Δκ̂_k)²]

with M the number of image residuals (all pixels × 4 channels) and the prior of
:mod:`fit.params` (weight λ = ``smoothness``; default 1e-12, a tie-breaker: far too weak
to move knots that the images determine, it stops rarely sampled neighbouring knots from
trading values against each other and running into the softplus saturation; 0 turns it
off).

Knots that no training ray samples (their hat function has less than ``min_knot_weight``
samples of weight behind it, :func:`fit.sampling.sample_histogram`) cannot be recovered
and are kept fixed at their start value; :attr:`FitProblem.free` says which knots are
unknowns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dvr.errors import bad
from dvr.model import Camera, Rays, RenderSettings, TransferFunction, Volume, check_knots
from dvr.render import render

from .params import Parametrisation
from .sampling import HIST_BINS, sample_histogram
from .targets import check_images, fibonacci_views, heldout_cameras, load_targets

__all__ = ["FitProblem"]


@dataclass
class FitProblem:
    """A transfer-function fit (see the module docstring).

    Attributes:
        volume: the scalar volume.
        cameras: training views; ``targets[i]`` is the image of ``cameras[i]``.
        targets: ``(V, H, W, 4)`` float32 RGBA training targets.
        knots: R, the number of TF knots to fit.
        settings: the :class:`dvr.RenderSettings` of the renders (the scene's).
        heldout: held-out views (not fitted) and their targets ``(K, H, W, 4)``.
        true_tf: the ground truth when known (synthetic study), for TF-error metrics.
        init_tf: a starting TF (``init="scene"``); None for the flat start.
        smoothness: λ of the smoothness prior (0: off; default 1e-12).
        weights: optional mask weights ``(V, H, W)`` or ``(V, H, W, 4)``, ≥ 0.
        min_knot_weight: a knot with less sampled hat weight than this is fixed.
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
    smoothness: float = 1e-12
    weights: np.ndarray | None = None
    min_knot_weight: float = 1.0
    description: str = ""

    def __post_init__(self):
        f = "FitProblem"
        if not isinstance(self.volume, Volume):
            raise bad(f, "volume", self.volume, "a dvr.Volume")
        cams = list(self.cameras)
        if not cams or not all(isinstance(c, Camera) for c in cams):
            raise bad(f, "cameras", self.cameras, "a non-empty list of dvr.Camera")
        W, H = cams[0].width, cams[0].height_px
        if any((c.width, c.height_px) != (W, H) for c in cams + list(self.heldout)):
            raise bad(f, "cameras", [(c.width, c.height_px) for c in cams],
                      "views of one image size")
        self.cameras = cams
        self.width, self.height = int(W), int(H)
        self.knots = check_knots(f, "knots", self.knots)
        if not isinstance(self.settings, RenderSettings) or self.settings.double:
            raise bad(f, "settings", self.settings, "a dvr.RenderSettings with double=False")
        self.targets = check_images(f, "targets", self.targets, len(cams), H, W)
        self.heldout = list(self.heldout)
        if self.heldout:
            if self.heldout_targets is None:
                raise bad(f, "heldout_targets", None, f"{len(self.heldout)} images for the held-out views")
            self.heldout_targets = check_images(f, "heldout_targets", self.heldout_targets,
                                                 len(self.heldout), H, W)
        lam = float(self.smoothness)
        if not (np.isfinite(lam) and lam >= 0):
            raise bad(f, "smoothness", self.smoothness, "a finite weight λ >= 0")
        self.smoothness = lam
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

    # -- derived quantities -----------------------------------------------------------
    def _prepare(self):
        vol = self.volume
        self.rays = Rays.from_cameras(self.cameras, vol, self.settings.jitter_seed)
        self.hit = self.rays.hit
        if not self.hit.any():
            raise bad("FitProblem", "cameras", f"{len(self.cameras)} views",
                      "views whose rays hit the volume box (no training ray does)")
        self.step_length = vol.step_length(self.settings.step)
        self.settings.check_steps(float(self.rays.segment_lengths.max()), self.step_length,
                                  "FitProblem")
        tg = self.targets.reshape(-1, 4).astype(np.float64)
        bg = np.asarray(self.settings.background, dtype=np.float64)
        emitted = tg[:, :3] - (1 - tg[:, 3:4]) * bg  # C = RGB − T·bg
        self.peak = float(max(tg[:, :3].max(), 1e-12)) if tg[:, :3].max() > 0 else 1.0
        h = self.hit
        a_mean = float(np.clip(tg[h, 3].mean(), 1e-3, 0.99))
        L_mean = float(self.rays.segment_lengths[h].mean())
        self.k_scale = float(-np.log1p(-a_mean) / max(L_mean, 1e-12))
        c_mean = float(np.maximum(emitted[h].mean(), 0.0))
        self.q_scale = float(max(self.k_scale * c_mean / a_mean, 1e-6 * self.k_scale))
        counts, edges, kw = sample_histogram(vol, self.rays, self.step_length, HIST_BINS, self.knots)
        self.hist_counts, self.hist_edges, self.knot_weight = counts, edges, kw
        self.free = kw >= self.min_knot_weight
        if not self.free.any():
            raise bad("FitProblem", "cameras", f"{len(self.cameras)} views",
                      "views whose rays sample the volume")
        # residual weights per pixel-channel (hit rays only), including the 1/peak scale
        w = np.ones((self.rays.count, 4), dtype=np.float64)
        if self.weights is not None:
            w *= self.weights.reshape(-1, 4)
        w[:, :3] /= self.peak
        self.res_weight = w[h].astype(np.float32)
        self.res_target = self.targets.reshape(-1, 4)[h]
        self.n_residuals = int(self.rays.count * 4)  # M: every pixel and channel
        miss = ~h
        r_miss = (w[miss] * (np.concatenate([np.broadcast_to(bg, (miss.sum(), 3)),
                                             np.zeros((miss.sum(), 1))], 1) - tg[miss]))
        self.miss_sse = float(np.sum(r_miss ** 2))  # constant part of Σ residual²
        self.params = Parametrisation(self.knots, self.q_scale, self.k_scale, self.free,
                                      self.smoothness, self.n_residuals)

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
    def render_views(self, tf: TransferFunction, cameras) -> np.ndarray:
        if not cameras:
            return np.zeros((0, self.height, self.width, 4), np.float32)
        return np.stack(render(self.volume, tf, list(cameras), self.settings)).astype(np.float32)

    def loss_from_sse(self, sse_hit: float, prior_sse: float = 0.0) -> float:
        """L of the module docstring from Σ residual² over hit pixels and the prior's
        Σ (Δ)² (unweighted)."""
        R = self.knots
        return 0.5 * (sse_hit + self.miss_sse) / self.n_residuals + \
            0.5 * self.smoothness * prior_sse / (R - 1)

    def summary(self) -> dict:
        unobs = np.nonzero(~self.free)[0].tolist()
        return {"knots": self.knots, "views": len(self.cameras), "heldout_views": len(self.heldout),
                "image_size": [self.height, self.width], "pixels": int(self.rays.count),
                "hit_pixels": int(self.hit.sum()), "unknowns": self.n_params,
                "q_scale": self.q_scale, "kappa_scale": self.k_scale, "peak": self.peak,
                "smoothness": self.smoothness, "unobserved_knots": unobs,
                "settings": self.settings.as_dict()}

    # -- construction -----------------------------------------------------------------
    @staticmethod
    def from_scene(scene, *, targets=None, knots: int = 64, heldout: int | None = None,
                   views: str = "scene", n_views: int | None = None, smoothness: float = 1e-12,
                   weights=None, heldout_elevation: float | None = None) -> "FitProblem":
        """Build the problem of a :class:`dvr.scene.Scene`.

        ``targets``: None (synthetic: targets and held-out views rendered from the scene's
        TF, which becomes ``true_tf``), a directory of ``view_NNN.exr`` (one per training
        camera; the last ``heldout`` of them are held out, default 2) or an array
        ``(V, H, W, 4)``. ``views``: ``"scene"`` (the scene's cameras) or ``"fibonacci"``
        (``n_views`` views on a Fibonacci sphere at the scene cameras' distance; synthetic
        only). ``heldout`` (synthetic): extra orbit views (default 4) around the scene's
        cameras, see :func:`heldout_cameras`."""
        f = "FitProblem.from_scene"
        cams = list(scene.cameras)
        scene_cams = cams
        if views not in ("scene", "fibonacci"):
            raise bad(f, "views", views, "'scene' or 'fibonacci'")
        if views == "fibonacci":
            if targets is not None:
                raise bad(f, "views", views, "'scene' when targets are given (they belong to the scene's cameras)")
            cams = fibonacci_views(cams, len(cams) if n_views is None else n_views)
        elif n_views is not None and n_views != len(cams):
            raise bad(f, "n_views", n_views, f"None or the scene's view count {len(cams)} (views='scene')")
        W, H = int(scene.width), int(scene.height)
        common = dict(settings=scene.settings, smoothness=smoothness, knots=knots,
                      description=str(getattr(scene, "path", "") or ""))
        if targets is None:
            if scene.transfer is None:
                raise bad(f, "targets", None, "a directory of target images (the scene has no "
                                              "[transfer] table to render synthetic targets from)")
            K = 4 if heldout is None else int(heldout)
            if K < 0:
                raise bad(f, "heldout", heldout, "an integer >= 0")
            ho = heldout_cameras(scene_cams, K, heldout_elevation)
            imgs = scene.render(cameras=cams + ho)
            tg = np.stack(imgs[:len(cams)])
            ht = np.stack(imgs[len(cams):]) if ho else None
            return FitProblem(scene.volume, cams, tg, heldout=ho, heldout_targets=ht,
                              true_tf=scene.transfer, init_tf=scene.transfer, weights=weights,
                              **common)
        if isinstance(targets, (str, Path)):
            tg = load_targets(targets, cams, W, H)
        else:
            tg = check_images(f, "targets", targets, len(cams), H, W)
        K = 2 if heldout is None else int(heldout)
        if not (0 <= K < len(cams)):
            raise bad(f, "heldout", heldout, f"an integer 0 <= K < {len(cams)} (views held out of the fit)")
        n = len(cams) - K
        w = None if weights is None else np.asarray(weights)[:n]
        return FitProblem(scene.volume, cams[:n], tg[:n], heldout=cams[n:],
                          heldout_targets=tg[n:] if K else None, true_tf=None,
                          init_tf=scene.transfer, weights=w, **common)
