"""Synthetic targets from a scene's own transfer function — including ones dvr did not render.

A fit checked only on targets that dvr rendered itself, with the same rays, step and knots,
proves little. [`SyntheticTargets`][fit.synthetic.SyntheticTargets] renders the views of a scene with

- ``renderer="dvr"``: the Dr.Jit renderer at the scene's settings (the inverse crime), or
- ``renderer="reference"``: the independent pure-JAX reference (``dvr.verify.reference``)
  in float64 at a finer step (default a fifth of the scene's), without jitter —

and adds Gaussian noise of standard deviation ``noise`` relative to the peak radiance
([`fit.targets.peak_radiance`][fit.targets.peak_radiance] of the clean images, the fit's unit):
``RGB += noise·peak·N(0, 1)``, ``A += noise·N(0, 1)`` (the fit's residual units, so a fit
told ``noise`` sees residuals of standard deviation ``noise`` where it is right), drawn from
``seed``. The truth's knot count is the scene's (``[transfer] knots``), which need not be
the fit's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvr.errors import bad
from dvr.render import render

from .targets import peak_radiance

__all__ = ["SyntheticTargets", "RENDERERS"]

RENDERERS = ("dvr", "reference")


@dataclass(frozen=True)
class SyntheticTargets:
    """How synthetic targets are made (module docstring). ``step``: the renderer's step as
    a fraction of the smallest voxel spacing (None: the scene's for ``dvr``, a fifth of it
    for ``reference``)."""

    renderer: str = "dvr"
    step: float | None = None
    noise: float = 0.0
    seed: int = 0

    def __post_init__(self):
        f = "SyntheticTargets"
        if self.renderer not in RENDERERS:
            raise bad(f, "renderer", self.renderer, "one of " + ", ".join(map(repr, RENDERERS)))
        if self.step is not None and not (np.isfinite(self.step) and self.step > 0):
            raise bad(f, "step", self.step, "None or a step > 0 (fraction of the smallest spacing)")
        if not (np.isfinite(self.noise) and self.noise >= 0):
            raise bad(f, "noise", self.noise, "a standard deviation >= 0 relative to the peak")

    def step_for(self, scene) -> float:
        if self.step is not None:
            return float(self.step)
        return scene.settings.step / (5.0 if self.renderer == "reference" else 1.0)

    def clean(self, scene, cameras, volumes=None) -> np.ndarray:
        """The noise-free images ``(V, H, W, 4)`` float32 of ``cameras``; ``volumes``: per
        camera, the index of the volume of a series it sees (default: the first volume)."""
        if scene.transfer is None:
            raise bad("SyntheticTargets", "scene.transfer", None,
                      "a scene with a [transfer] table (the truth of the targets)")
        cams = list(cameras)
        series = list(getattr(scene, "volumes", None) or [scene.volume])
        vidx = [0] * len(cams) if volumes is None else [int(i) for i in volumes]
        if len(vidx) != len(cams) or not all(0 <= i < len(series) for i in vidx):
            raise bad("SyntheticTargets", "volumes", volumes,
                      f"{len(cams)} volume indices in [0, {len(series)})")
        step = self.step_for(scene)
        if self.renderer == "dvr":
            st = scene.settings.with_(step=step)
            if len(set(vidx)) == 1:
                return np.stack(render(series[vidx[0]], scene.transfer, cams, st)).astype(np.float32)
            out: list = [None] * len(cams)
            for v in sorted(set(vidx)):  # each view keeps its jitter offsets among all
                idx = [i for i, w in enumerate(vidx) if w == v]
                for i, img in zip(idx, render(series[v], scene.transfer, cams, st, only=idx)):
                    out[i] = img
            return np.stack(out).astype(np.float32)
        import jax

        from dvr.verify import reference

        bg = scene.settings.background
        with jax.enable_x64(True):
            imgs = [reference.render(series[v], scene.transfer, c, step=step, background=bg,
                                     early_termination=scene.settings.early_termination,
                                     dtype=np.float64) for c, v in zip(cams, vidx)]
        return np.stack(imgs).astype(np.float32)

    def render(self, scene, cameras, volumes=None) -> np.ndarray:
        """The targets ``(V, H, W, 4)`` float32 of ``cameras``: [`clean`][fit.synthetic.SyntheticTargets.clean] plus noise
        (``volumes`` as there)."""
        img = self.clean(scene, cameras, volumes).astype(np.float64)
        if self.noise > 0:
            rng = np.random.default_rng(int(self.seed))
            peak = peak_radiance(img)
            img[..., :3] += self.noise * peak * rng.standard_normal(img[..., :3].shape)
            img[..., 3] += self.noise * rng.standard_normal(img[..., 3].shape)
        return img.astype(np.float32)

    def describe(self, scene) -> dict:
        return {"renderer": self.renderer, "step": self.step_for(scene), "noise": self.noise,
                "seed": int(self.seed), "true_knots": scene.transfer.knots if scene.transfer else None}


def mitsuba_targets(scene, cameras, *, spp: int = 256, batches: int = 16, seed: int = 0,
                    sigma_floor: float = 1e-4):
    """RGBA targets of ``cameras`` from Mitsuba 3 (the ``dvr_emission`` ratio-tracking
    integrator of ``dvr.verify.mitsuba``: Monte Carlo noise) with their error bars, traced
    along dvr's own pixel-centre rays (``render_point_rays``: no pixel filter to tell the
    two apart).

    Returns ``(images (V, H, W, 4), noise (V, H, W, 4))``: RGB the mean of ``batches``
    independent estimates of ``spp`` samples, alpha ``1 − T`` from a second, independent
    run (no emission, white background), and the standard error of each mean relative to
    the peak radiance (``fit.targets.peak_radiance``; alpha as it is), at least
    ``sigma_floor`` (pixels whose rays see nothing are exactly 0) — for
    ``FitProblem(..., noise=noise)``. Mitsuba applies the TF per voxel and interpolates,
    dvr interpolates s first: the two agree exactly for an affine TF
    (``docs/tutorial_crosscheck.md``), so use one for a like-for-like test."""
    from dvr.verify import mitsuba as dm

    if scene.transfer is None:
        raise bad("mitsuba_targets", "scene.transfer", None, "a scene with a [transfer] table")
    cams = list(cameras)
    o, d = (np.concatenate(x) for x in zip(*(c.rays() for c in cams)))
    kw = dict(spp=spp, batches=batches, background=scene.settings.background)
    rgb, se = dm.render_point_rays(scene.volume, scene.transfer, o, d, seed=2 * seed, **kw)
    a, se_a = dm.render_point_rays(scene.volume, scene.transfer, o, d, seed=2 * seed + 1,
                                   alpha=True, **kw)
    V, H, W = len(cams), cams[0].height_px, cams[0].width
    images = np.concatenate([rgb, a[:, :1]], 1).reshape(V, H, W, 4)
    peak = peak_radiance(images)
    noise = np.concatenate([se / peak, se_a[:, :1]], 1).reshape(V, H, W, 4)
    return images.astype(np.float32), np.maximum(noise, sigma_floor)
