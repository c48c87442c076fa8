"""The transfer-function fitting problem: recover emission q(s) and absorption κ(s).

Inputs: a scene's volume, cameras, image size, step and background, and target images of
the training views (RGBA radiance, ``docs/theory.md``), either read from EXR files
``view_000.exr, view_001.exr, …`` in camera order or rendered from the scene's own
transfer function (a synthetic study: that function is then only the ground truth for the
TF-error metrics, never seen by the fit).

Unknowns: the knot values of q (R×3) and κ (R) on R uniform knots (theory §3), kept
non-negative by a softplus reparametrisation and scaled by typical magnitudes:

    q_{k,c} = q_scale · softplus(z_{k,c}),   κ_k = κ_scale · softplus(z_{k,3})

``κ_scale = −ln(1 − ā)/L̄`` (ā the mean target alpha of the pixels whose rays hit the
volume box, L̄ their mean path length in the box: a homogeneous medium with κ_scale
gives the targets' mean opacity) and ``q_scale = κ_scale · c̄/ā`` (c̄ the mean emitted RGB
of those pixels: an opaque medium of colour c̄). The flat start is ``z = softplus⁻¹(1)``,
i.e. q = q_scale and κ = κ_scale at every knot.

Residuals (all training views, pixels whose ray hits the volume box: the others do not
depend on the TF, they only add a constant to the loss): ``w·(RGB − RGB*)/peak`` and
``w·(A − A*)``, with ``peak`` the largest target RGB value and ``w`` optional per-pixel
(or per-pixel-and-channel) mask weights ≥ 0. The loss is

    L = ½·(1/M)·Σ residual² + ½·λ·(1/(R − 1))·Σ_k [Σ_c (Δq̂_k,c)² + (Δκ̂_k)²]

with M the number of image residuals (all pixels × 4 channels), Δ first differences over
the knots and q̂ = q/q_scale, κ̂ = κ/κ_scale (the optional smoothness prior, weight λ;
default :data:`DEFAULT_SMOOTHNESS` = 1e-12, a tie-breaker: far too weak to move knots
that the images determine, it stops rarely sampled neighbouring knots from trading
values against each other and running into the softplus saturation, see
docs/fitting.md; 0 turns it off).

Knots that no training ray samples (their hat function has less than ``min_knot_weight``
samples of weight behind it) cannot be recovered and are kept fixed at their start value;
:attr:`FitProblem.free` says which knots are unknowns.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dvr.camera import Camera, fibonacci_sphere, orbit
from dvr.errors import bad
from dvr.render import Rays, render
from dvr.transfer import TransferFunction
from dvr.volume import Volume, sample_trilinear_np

__all__ = ["FitProblem", "load_targets", "target_files", "sample_histogram", "softplus",
           "softplus_inv", "heldout_cameras", "fibonacci_views", "HIST_BINS",
           "DEFAULT_SMOOTHNESS"]

#: bins of the sampled-value histogram over s ∈ [0, 1]
HIST_BINS = 1024
#: default weight λ of the smoothness prior
DEFAULT_SMOOTHNESS = 1e-12
_VIEW_RE = re.compile(r"^view_(\d+)\.exr$")


# ---------------------------------------------------------------------------------------
# softplus (NumPy, float64)
# ---------------------------------------------------------------------------------------
def softplus(z):
    z = np.asarray(z, dtype=np.float64)
    return np.logaddexp(0.0, z)


def sigmoid(z):
    z = np.asarray(z, dtype=np.float64)
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def softplus_inv(v, floor: float = 1e-4):
    """``z`` with ``softplus(z) = max(v, floor)`` (a zero value maps to softplus⁻¹(floor),
    about −9.2, so its gradient is small but not zero)."""
    v = np.maximum(np.asarray(v, dtype=np.float64), floor)
    return np.where(v > 30.0, v, np.log(np.expm1(np.minimum(v, 30.0))))


# ---------------------------------------------------------------------------------------
# targets
# ---------------------------------------------------------------------------------------
def target_files(directory, n_views: int) -> list[Path]:
    """The target file names ``view_000.exr … view_{n−1}.exr`` of ``directory``, checked:
    the directory exists, holds exactly ``n_views`` files named ``view_NNN.exr`` and each
    of them exists (else ``FileNotFoundError``/``ValueError`` naming what is wrong)."""
    f = "load_targets"
    d = Path(directory)
    if not d.is_dir():
        raise bad(f, "directory", str(directory), "an existing directory of view_NNN.exr files",
                  FileNotFoundError)
    found = sorted(p.name for p in d.iterdir() if _VIEW_RE.match(p.name))
    want = [f"view_{i:03d}.exr" for i in range(n_views)]
    missing = [w for w in want if not (d / w).is_file()]
    if missing:
        raise bad(f, "directory", str(directory),
                  f"the {n_views} files {want[0]} … {want[-1]} (one per camera, in camera order); "
                  f"missing: {missing[:5]}{' …' if len(missing) > 5 else ''}", FileNotFoundError)
    extra = [n for n in found if n not in want]
    if extra:
        raise bad(f, "directory", str(directory),
                  f"exactly {n_views} target views (one per camera), found {len(found)} "
                  f"view_NNN.exr files; unexpected: {extra[:5]}")
    return [d / w for w in want]


def _check_images(func: str, param: str, images, n_views: int, height: int, width: int,
                  names=None) -> np.ndarray:
    """Validate a stack of RGBA targets: count, size, channels, finite values."""
    imgs = list(images)
    if len(imgs) != n_views:
        raise bad(func, param, f"{len(imgs)} images", f"{n_views} images, one per camera in camera order")
    out = np.empty((n_views, height, width, 4), dtype=np.float32)
    for i, im in enumerate(imgs):
        where = f"{param}[{i}]" if names is None else f"{param} ({names[i]})"
        a = np.asarray(im)
        if a.dtype.kind not in "fiu":
            raise bad(func, where, a, "a float image (H, W, 4)")
        if a.ndim != 3 or a.shape[2] != 4:
            raise bad(func, where, a, f"an RGBA image of shape ({height}, {width}, 4) "
                                      "(RGB radiance and alpha; an RGB-only image has no alpha)")
        if a.shape[:2] != (height, width):
            raise bad(func, where, a, f"the scene's image size (height, width) = ({height}, {width}), "
                                      f"got ({a.shape[0]}, {a.shape[1]})")
        a = a.astype(np.float32)
        bad_px = ~np.isfinite(a)
        if bad_px.any():
            n = int(bad_px.any(axis=2).sum())
            r, c = np.argwhere(bad_px.any(axis=2))[0]
            raise bad(func, where, a, f"finite pixel values (found {n} pixels with NaN/inf, "
                                      f"first at row {r}, column {c})")
        out[i] = a
    return out


def load_targets(directory, cameras, width: int, height: int) -> np.ndarray:
    """Read and validate the target views of ``directory``: ``(V, H, W, 4)`` float32.

    Everything is checked before any rendering work: the file count (one per camera),
    missing files (``FileNotFoundError``), unreadable files, image size, 4 channels
    (RGB + A) and finite values (``ValueError`` naming the file)."""
    from dvr.io import read_exr

    files = target_files(directory, len(cameras))
    imgs = [read_exr(p) for p in files]
    return _check_images("load_targets", "directory", imgs, len(cameras), height, width,
                         names=[p.name for p in files])


# ---------------------------------------------------------------------------------------
# views
# ---------------------------------------------------------------------------------------
def _view_frame(cameras):
    c0 = cameras[0]
    tgt = np.asarray(c0.target)
    d = float(np.mean([np.linalg.norm(np.asarray(c.eye) - np.asarray(c.target)) for c in cameras]))
    e = np.asarray(c0.eye) - tgt
    az = float(np.degrees(np.arctan2(e[1], e[0])))
    el = float(np.degrees(np.arcsin(np.clip(e[2] / max(np.linalg.norm(e), 1e-300), -1, 1))))
    kw = dict(width=c0.width, height_px=c0.height_px, projection=c0.projection, fov=c0.fov,
              height=c0.height)
    return tgt, d, az, el, kw


def heldout_cameras(cameras, count: int, elevation: float | None = None) -> list[Camera]:
    """``count`` extra views for validation: an orbit around the training views' target
    at their mean distance, same projection and size, at another elevation (default 45°,
    or −30° when the first training view is above 30°), azimuths offset by half a step
    from the first training view's."""
    if count <= 0:
        return []
    tgt, d, az, el, kw = _view_frame(cameras)
    if elevation is None:
        elevation = 45.0 if el <= 30.0 else -30.0
    return orbit(int(count), tuple(tgt), d, elevation=float(elevation),
                 azimuth=az + 180.0 / count + 11.25, **kw)


def fibonacci_views(cameras, count: int) -> list[Camera]:
    """``count`` views on a Fibonacci sphere around the target of ``cameras`` at their mean
    distance, same projection and size (the DiffDVR training-view layout)."""
    tgt, d, _, _, kw = _view_frame(cameras)
    return fibonacci_sphere(int(count), tuple(tgt), d, **kw)


# ---------------------------------------------------------------------------------------
# sampled values
# ---------------------------------------------------------------------------------------
def sample_histogram(volume: Volume, rays: Rays, step_length: float, bins: int = HIST_BINS,
                     knots: int | None = None, chunk: int = 4096):
    """Histogram of the s values at every sample point the marcher visits (theory §5.3:
    boundaries ``b_0 = t_start``, ``b_i = min(t_start + (i − ξ)Δ, t_far)``, samples at the
    midpoints), over the rays that hit the box. Early termination is ignored (every
    sample up to the exit is counted).

    Returns ``(counts (bins,), edges (bins + 1,), knot_weight (knots,) or None)`` where
    ``knot_weight[k]`` is the sum over samples of knot k's hat-function weight (1 − f or f):
    how much the images can tell about knot k."""
    grid = volume.normalized()
    D = float(step_length)
    hit = np.nonzero(rays.t_far > rays.t_start)[0]
    counts = np.zeros(bins, dtype=np.float64)
    kw = np.zeros(knots, dtype=np.float64) if knots else None
    edges = np.linspace(0.0, 1.0, bins + 1)
    for a in range(0, hit.size, chunk):
        idx = hit[a:a + chunk]
        ts, tf = rays.t_start[idx], rays.t_far[idx]
        xi = rays.xi[idx].astype(np.float64)
        L = tf - ts
        n = np.maximum(np.ceil(L / D + xi).astype(np.int64), 1)
        i = np.arange(int(n.max()))[None, :]
        b0 = np.where(i == 0, 0.0, np.minimum((i - xi[:, None]) * D, L[:, None]))
        b1 = np.minimum((i + 1 - xi[:, None]) * D, L[:, None])
        valid = (i < n[:, None]) & (b0 < L[:, None])
        tm = ts[:, None] + 0.5 * (b0 + b1)
        r, j = np.nonzero(valid)
        p = rays.origins[idx][r] + tm[r, j][:, None] * rays.directions[idx][r]
        s = np.clip(sample_trilinear_np(grid, volume, p), 0.0, 1.0)
        counts += np.histogram(s, bins=bins, range=(0.0, 1.0))[0]
        if kw is not None:
            u = s * (knots - 1)
            k = np.minimum(np.floor(u).astype(np.int64), knots - 2)
            f = u - k
            kw += np.bincount(k, weights=1 - f, minlength=knots)
            kw += np.bincount(k + 1, weights=f, minlength=knots)
    return counts, edges, kw


# ---------------------------------------------------------------------------------------
# the problem
# ---------------------------------------------------------------------------------------
@dataclass
class FitProblem:
    """A transfer-function fit (see the module docstring).

    Attributes:
        volume: the scalar volume.
        cameras: training views; ``targets[i]`` is the image of ``cameras[i]``.
        targets: ``(V, H, W, 4)`` float32 RGBA training targets.
        knots: R, the number of TF knots to fit.
        step, background, jitter_seed, early_termination: render settings (the scene's).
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
    step: float = 0.5
    background: tuple = (0.0, 0.0, 0.0)
    jitter_seed: int | None = None
    early_termination: float | None = None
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
        if not (isinstance(self.knots, (int, np.integer)) and self.knots >= 2):
            raise bad(f, "knots", self.knots, "an integer R >= 2")
        self.knots = int(self.knots)
        self.targets = _check_images(f, "targets", self.targets, len(cams), H, W)
        self.heldout = list(self.heldout)
        if self.heldout:
            if self.heldout_targets is None:
                raise bad(f, "heldout_targets", None, f"{len(self.heldout)} images for the held-out views")
            self.heldout_targets = _check_images(f, "heldout_targets", self.heldout_targets,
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
        self.rays = Rays.from_cameras(self.cameras, vol, self.jitter_seed)
        self.hit = self.rays.t_far > self.rays.t_start
        if not self.hit.any():
            raise bad("FitProblem", "cameras", f"{len(self.cameras)} views",
                      "views whose rays hit the volume box (no training ray does)")
        self.step_length = vol.step_length(self.step)
        tg = self.targets.reshape(-1, 4).astype(np.float64)
        bg = np.asarray(self.background, dtype=np.float64)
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

    # -- parameters -------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return 4 * int(self.free.sum())

    def flat_z(self) -> np.ndarray:
        """Pre-activations of the flat start (R, 4): q = q_scale, κ = κ_scale."""
        return np.full((self.knots, 4), float(softplus_inv(1.0)))

    def tf_to_z(self, tf: TransferFunction) -> np.ndarray:
        t = tf.resampled(self.knots) if tf.knots != self.knots else tf
        z = np.empty((self.knots, 4))
        z[:, :3] = softplus_inv(t.emission / self.q_scale)
        z[:, 3] = softplus_inv(t.absorption / self.k_scale)
        return z

    def start_z(self, init: str = "flat") -> np.ndarray:
        if init == "flat":
            return self.flat_z()
        if init == "scene":
            if self.init_tf is None:
                raise bad("FitProblem.start_z", "init", init,
                          "'flat' ('scene' needs a starting TF: the scene has no [transfer])")
            return self.tf_to_z(self.init_tf)
        raise bad("FitProblem.start_z", "init", init, "'flat' or 'scene'")

    def z_to_y(self, z) -> np.ndarray:
        return np.asarray(z, dtype=np.float64)[self.free].ravel()

    def y_to_z(self, y, z_fixed) -> np.ndarray:
        z = np.array(z_fixed, dtype=np.float64, copy=True)
        z[self.free] = np.asarray(y, dtype=np.float64).reshape(-1, 4)
        return z

    def z_to_qk(self, z) -> tuple[np.ndarray, np.ndarray]:
        z = np.asarray(z, dtype=np.float64)
        return self.q_scale * softplus(z[:, :3]), self.k_scale * softplus(z[:, 3])

    def z_to_tf(self, z) -> TransferFunction:
        q, k = self.z_to_qk(z)
        return TransferFunction(q, k)

    # -- rendering (NumPy level, for evaluation) --------------------------------------
    def render_views(self, tf: TransferFunction, cameras) -> np.ndarray:
        if not cameras:
            return np.zeros((0, self.height, self.width, 4), np.float32)
        imgs = render(self.volume, tf, list(cameras), step=self.step, background=self.background,
                      jitter_seed=self.jitter_seed, early_termination=self.early_termination)
        return np.stack(imgs).astype(np.float32)

    def loss_from_sse(self, sse_hit: float, prior_sse: float = 0.0) -> float:
        """L of the module docstring from Σ residual² over hit pixels and the prior's
        Σ (Δ)² (unweighted)."""
        R = self.knots
        return 0.5 * (sse_hit + self.miss_sse) / self.n_residuals + \
            0.5 * self.smoothness * prior_sse / (R - 1)

    def prior_sse(self, z) -> float:
        q, k = self.z_to_qk(z)
        return float(np.sum(np.diff(q / self.q_scale, axis=0) ** 2) +
                     np.sum(np.diff(k / self.k_scale) ** 2))

    def summary(self) -> dict:
        unobs = np.nonzero(~self.free)[0].tolist()
        return {"knots": self.knots, "views": len(self.cameras), "heldout_views": len(self.heldout),
                "image_size": [self.height, self.width], "pixels": int(self.rays.count),
                "hit_pixels": int(self.hit.sum()), "unknowns": self.n_params,
                "q_scale": self.q_scale, "kappa_scale": self.k_scale, "peak": self.peak,
                "smoothness": self.smoothness, "unobserved_knots": unobs,
                "step": self.step, "background": list(self.background)}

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
            cams = fibonacci_views(cams, n_views or len(cams))
        elif n_views is not None and n_views != len(cams):
            raise bad(f, "n_views", n_views, f"None or the scene's view count {len(cams)} (views='scene')")
        W, H = int(scene.width), int(scene.height)
        common = dict(step=scene.step, background=tuple(scene.background),
                      jitter_seed=scene.jitter_seed, early_termination=scene.early_termination,
                      smoothness=smoothness, knots=knots,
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
            tg = _check_images(f, "targets", targets, len(cams), H, W)
        K = 2 if heldout is None else int(heldout)
        if not (0 <= K < len(cams)):
            raise bad(f, "heldout", heldout, f"an integer 0 <= K < {len(cams)} (views held out of the fit)")
        n = len(cams) - K
        w = None if weights is None else np.asarray(weights)[:n]
        return FitProblem(scene.volume, cams[:n], tg[:n], heldout=cams[n:],
                          heldout_targets=tg[n:] if K else None, true_tf=None,
                          init_tf=scene.transfer, weights=w, **common)
