"""Target images of a fit, and the views fits use beyond a scene's own.

- :func:`load_targets` reads ``view_000.exr, view_001.exr, …`` (one RGBA EXR per camera,
  in camera order) and checks everything before any rendering work: the file count,
  missing files, unreadable files, the image size, 4 channels and finite values;
- :func:`check_images` validates an array stack the same way;
- :func:`heldout_cameras` (an orbit at another elevation) and :func:`fibonacci_views`
  (the DiffDVR training layout) make views around a scene's cameras.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from dvr.errors import bad
from dvr.model import Camera, fibonacci_sphere, orbit

__all__ = ["load_targets", "target_files", "check_images", "heldout_cameras",
           "fibonacci_views", "peak_radiance", "PEAK_PERCENTILE"]

#: the percentile of the pixels' brightest channel that defines the peak radiance
PEAK_PERCENTILE = 99.5


def peak_radiance(images) -> float:
    """The peak radiance of target images ``(..., H, W, 3|4)``: the
    :data:`PEAK_PERCENTILE`-th percentile of every pixel's largest RGB value — the unit of
    the fit's residuals and of noise levels. A percentile, not the maximum, so that a few
    hot pixels (up to 0.5 % of them) do not set it; 1 for a black image."""
    a = np.asarray(images, dtype=np.float64)[..., :3].max(axis=-1).ravel()
    p = float(np.percentile(a, PEAK_PERCENTILE)) if a.size else 0.0
    return p if p > 0 else 1.0

_VIEW_RE = re.compile(r"^view_(\d+)\.exr$")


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


#: the largest |RGB| of a target: beyond it the float32 loss's sum of squares overflows
MAX_TARGET = 1e15
#: the alpha a target may have: coverage in [0, 1], with room for added noise
ALPHA_RANGE = (-0.5, 1.5)


def check_images(func: str, param: str, images, n_views: int, height: int, width: int,
                  names=None) -> np.ndarray:
    """Validate a stack of RGBA targets: count, size, channels, finite values, RGB within
    ±:data:`MAX_TARGET` and alpha within :data:`ALPHA_RANGE`."""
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
        for lo, hi, ch, what in ((-MAX_TARGET, MAX_TARGET, slice(0, 3), "radiance (RGB) within "
                                  f"±{MAX_TARGET:g}, whose squares the loss can sum"),
                                 (ALPHA_RANGE[0], ALPHA_RANGE[1], slice(3, 4), "alpha (coverage, "
                                  f"0 to 1, noise aside) within [{ALPHA_RANGE[0]:g}, {ALPHA_RANGE[1]:g}]")):
            out_px = (a[..., ch] < lo) | (a[..., ch] > hi)
            if out_px.any():
                r, c = np.argwhere(out_px.any(axis=2))[0]
                raise bad(func, where, a, f"{what} (found {a[r, c, ch].tolist()} at row {r}, column {c})")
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
    return check_images("load_targets", "directory", imgs, len(cameras), height, width,
                         names=[p.name for p in files])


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
