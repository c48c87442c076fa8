"""Target images of a fit, and the views fits use beyond a scene's own.

- [`read_targets`][fit.targets.read_targets] reads the target views of a directory (``view_000.exr,
  view_001.exr, …``, or ``view_NNN.png``/``.jpg``/``.jpeg``/``.tif``/``.tiff``: one
  format per directory, one file per camera in camera order) or a list of files (a
  scene's ``[[camera]] image``) into [`Targets`][fit.targets.Targets], checking everything before any
  rendering work: the file count, missing and unreadable files, the image size, the
  channels and finite values; [`load_targets`][fit.targets.load_targets] is its image stack;
- integer images (8/16 bit, [`dvr.io.screenshots.read_screenshot`][dvr.io.screenshots.read_screenshot]) are linear values
  in [0, 1] (``encoding="linear"``, the default: VTK/ParaView/Slicer write the framebuffer
  without gamma) or sRGB-decoded ones (``"srgb"``); without alpha (RGB, grey, or RGBA
  opaque everywhere) the alpha channel of the target is 0 and never used: its residual
  weight is 0 and the RGB residual alone is fitted against the scene's background
  (dvr's pixel is already ``C + T·background``). A screenshot whose border colour differs
  from that background warns, naming both colours;
- [`mask_weights`][fit.targets.mask_weights] turns ``--mask`` images and ``--mask-rect`` rectangles into
  per-pixel weights (0 = ignored: overlays such as orientation axes and colour legends);
- [`check_images`][fit.targets.check_images] validates an array stack;
- [`heldout_cameras`][fit.targets.heldout_cameras] (an orbit at another elevation) and [`fibonacci_views`][fit.targets.fibonacci_views]
  (the DiffDVR training layout) make views around a scene's cameras.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dvr.errors import bad
from dvr.model import Camera, fibonacci_sphere, orbit

__all__ = ["Targets", "read_targets", "load_targets", "target_files", "check_images",
           "mask_weights", "parse_mask_rect", "heldout_cameras", "fibonacci_views",
           "peak_radiance", "PEAK_PERCENTILE", "TARGET_FORMATS", "BACKGROUND_TOLERANCE"]

#: the percentile of the pixels' brightest channel that defines the peak radiance
PEAK_PERCENTILE = 99.5

#: target file formats by suffix (lower case): one format per target directory
TARGET_FORMATS = {".exr": "exr", ".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg",
                  ".tif": "tiff", ".tiff": "tiff"}

#: a screenshot's border colour further than this from the scene's background (in any
#: channel, linear units of full scale 1) warns: the user may have forgotten ``background``
BACKGROUND_TOLERANCE = 0.02


def peak_radiance(images) -> float:
    """The peak radiance of target images ``(..., H, W, 3|4)``: the
    `PEAK_PERCENTILE`-th percentile of every pixel's largest RGB value — the unit of
    the fit's residuals and of noise levels. A percentile, not the maximum, so that a few
    hot pixels (up to 0.5 % of them) do not set it; 1 for a black image."""
    a = np.asarray(images, dtype=np.float64)[..., :3].max(axis=-1).ravel()
    p = float(np.percentile(a, PEAK_PERCENTILE)) if a.size else 0.0
    return p if p > 0 else 1.0


_VIEW_RE = re.compile(r"^view_(\d+)(\.[A-Za-z]+)$")


def _suffix_list() -> str:
    return "/".join(s.lstrip(".") for s in TARGET_FORMATS)


def target_files(directory, n_views: int) -> list[Path]:
    """The target files ``view_000.<ext> … view_{n−1}.<ext>`` of ``directory``, checked:
    the directory exists, holds exactly ``n_views`` files named ``view_NNN.<ext>`` of one
    format (`TARGET_FORMATS`; ``.jpg`` and ``.jpeg`` are one; beside EXR files other
    formats are previews and ignored, as ``dvr render`` writes them) and each of them exists
    (else ``FileNotFoundError``/``ValueError`` naming what is wrong)."""
    f = "load_targets"
    d = Path(directory)
    if not d.is_dir():
        raise bad(f, "directory", str(directory), f"an existing directory of view_NNN.{{{_suffix_list()}}} "
                                                  "files", FileNotFoundError)
    found = {}
    for p in d.iterdir():
        m = _VIEW_RE.match(p.name)
        if m and m.group(2).lower() in TARGET_FORMATS:
            found.setdefault(int(m.group(1)), []).append(p)
    if not found:
        raise bad(f, "directory", str(directory), f"a directory of target views view_000.<ext> … "
                                                  f"(ext one of {_suffix_list()}); it holds none",
                  FileNotFoundError)
    formats = sorted({TARGET_FORMATS[p.suffix.lower()] for ps in found.values() for p in ps})
    if len(formats) > 1 and "exr" in formats:
        # a `dvr render` folder: view_NNN.exr is the float data, view_NNN.png its preview
        found = {i: [p for p in ps if TARGET_FORMATS[p.suffix.lower()] == "exr"] for i, ps in found.items()}
        found = {i: ps for i, ps in found.items() if ps}
        formats = ["exr"]
    if len(formats) > 1:
        examples = sorted(p.name for ps in found.values() for p in ps)[:6]
        raise bad(f, "directory", str(directory), f"target views of one format (found {', '.join(formats)}: "
                                                  f"{examples})")
    want = list(range(n_views))
    missing = [i for i in want if i not in found]
    ext = next(iter(found.values()))[0].suffix
    if missing:
        names = [f"view_{i:03d}{ext}" for i in missing]
        raise bad(f, "directory", str(directory),
                  f"the {n_views} files view_000{ext} … view_{n_views - 1:03d}{ext} (one per camera, "
                  f"in camera order); missing: {names[:5]}{' …' if len(names) > 5 else ''}",
                  FileNotFoundError)
    extra = sorted(p.name for i, ps in found.items() for p in ps if i not in want)
    extra += sorted(p.name for i, ps in found.items() if i in want and len(ps) > 1 for p in ps)
    if extra:
        raise bad(f, "directory", str(directory),
                  f"exactly {n_views} target views (one per camera), found {sum(map(len, found.values()))} "
                  f"view_NNN files; unexpected: {extra[:5]}")
    return [found[i][0] for i in want]


#: the largest |RGB| of a target: beyond it the float32 loss's sum of squares overflows
MAX_TARGET = 1e15
#: the alpha a target may have: coverage in [0, 1], with room for added noise
ALPHA_RANGE = (-0.5, 1.5)


def check_images(func: str, param: str, images, n_views: int, height: int, width: int,
                  names=None) -> np.ndarray:
    """Validate a stack of RGBA targets: count, size, channels, finite values, RGB within
    ±`MAX_TARGET` and alpha within `ALPHA_RANGE`."""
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


@dataclass
class Targets:
    """Target views read from files ([`read_targets`][fit.targets.read_targets]).

    Attributes:
        images: ``(V, H, W, 4)`` float32: RGB (linear radiance) and alpha; the alpha of a
            view without alpha is 0 and unused.
        has_alpha: ``(V,)`` bool: whether view i carries alpha (EXR, or an image with a
            non-opaque alpha channel).
        step: the quantisation step of integer images in the units of ``images`` (the
            largest over the views: 1/255 for 8-bit linear), None for float images.
        encoding: ``"linear"`` or ``"srgb"``.
        files: the files read, in view order.
    """

    images: np.ndarray
    has_alpha: np.ndarray
    step: float | None
    encoding: str
    files: list

    def weights(self) -> np.ndarray | None:
        """Residual weights ``(V, H, W, 4)``: 1, and 0 on the alpha channel of the views
        without alpha; None when every view has alpha."""
        if self.has_alpha.all():
            return None
        w = np.ones(self.images.shape, np.float32)
        w[~self.has_alpha, ..., 3] = 0.0
        return w


def _color(c) -> str:
    return "[" + ", ".join(f"{float(x):.3f}" for x in c) + "]"


def read_targets(source, n_views: int, width: int, height: int, *, encoding: str | None = None,
                 background=None, func: str = "load_targets", param: str = "directory") -> Targets:
    """Read and validate target views: ``source`` a directory ([`target_files`][fit.targets.target_files]) or a
    list of ``n_views`` files (one per camera, in camera order; one format).

    EXR files are RGBA radiance (``encoding`` None or ``"linear"``); PNG/JPEG/TIFF are
    integer images decoded by [`dvr.io.screenshots.read_screenshot`][dvr.io.screenshots.read_screenshot] with
    ``encoding`` (default ``"linear"``). An image without alpha gets alpha 0 (unused,
    [`Targets.weights`][fit.targets.Targets.weights]); one with straight alpha A becomes ``RGB·A + (1 − A)·bg`` and
    A (the PNG composited over the scene's ``background`` bg, dvr's pixel). Without alpha
    a border colour ([`border_color`][dvr.io.screenshots.Screenshot.border_color]) further than
    `BACKGROUND_TOLERANCE` from ``background`` (when given) warns, naming both.
    Every error names the file and ``param``."""
    from dvr.io.screenshots import ENCODINGS, read_screenshot

    if encoding is not None and encoding not in ENCODINGS:
        raise bad(func, "encoding", encoding, f"None or one of {list(ENCODINGS)}")
    if isinstance(source, (str, Path)):
        files = target_files(source, n_views)
        names = [p.name for p in files]
        where = [f"{param} ({n})" for n in names]
    else:
        files = [Path(x) for x in source]
        if len(files) != n_views:
            raise bad(func, param, f"{len(files)} files", f"{n_views} images, one per camera")
        names = [str(p) for p in files]
        where = [f"{param}[{i}]" for i in range(n_views)]
        fmts = sorted({TARGET_FORMATS.get(p.suffix.lower(), p.suffix) for p in files})
        for p, w in zip(files, where):
            if p.suffix.lower() not in TARGET_FORMATS:
                raise bad(func, w, str(p), f"an image file ending in one of {list(TARGET_FORMATS)}")
            if not p.is_file():
                raise bad(func, w, str(p), "an existing image file", FileNotFoundError)
        if len(fmts) > 1:
            raise bad(func, param, [p.name for p in files][:6], f"target views of one format (found "
                                                                f"{', '.join(fmts)})")
    if not files:
        raise bad(func, param, str(source), "at least one target view")
    if files[0].suffix.lower() == ".exr":
        from dvr.io import read_exr

        if encoding not in (None, "linear"):
            raise bad(func, "encoding", encoding, "'linear' for OpenEXR targets (they hold linear "
                                                  "floats; 'srgb' is for 8/16-bit images)")
        imgs = []
        for p, w in zip(files, where):
            try:
                imgs.append(read_exr(p))
            except ValueError as e:
                raise ValueError(f"{func}(): parameter '{w}': {e}") from None
        out = check_images(func, param, imgs, n_views, height, width, names=names)
        return Targets(out, np.ones(n_views, bool), None, "linear", files)
    enc = encoding or "linear"
    bg = None if background is None else np.asarray(background, np.float64)
    out = np.zeros((n_views, height, width, 4), np.float32)
    has_alpha = np.zeros(n_views, bool)
    step = 0.0
    off = []  # views whose border is not the background
    for i, (p, w) in enumerate(zip(files, where)):
        s = read_screenshot(p, enc, func=func, param=w)
        if s.rgb.shape[:2] != (height, width):
            raise bad(func, w, str(p), f"an image of the scene's size {width}×{height} (width × height, "
                                       f"[render] width and height); this one is "
                                       f"{s.rgb.shape[1]}×{s.rgb.shape[0]}")
        step = max(step, s.step)
        if s.alpha is None:
            out[i, ..., :3] = s.rgb
            if bg is not None:
                edge = s.border_color()
                if np.max(np.abs(edge - bg)) > BACKGROUND_TOLERANCE:
                    off.append((w, edge))
        else:
            a = s.alpha[..., None]
            b = np.zeros(3) if bg is None else bg
            out[i, ..., :3] = s.rgb * a + (1 - a) * b
            out[i, ..., 3] = s.alpha
            has_alpha[i] = True
    if off:
        w, edge = off[0]
        more = f" (and {len(off) - 1} more of the {n_views} views)" if len(off) > 1 else ""
        warnings.warn(f"{func}(): parameter '{w}'{more}: the image's border colour {_color(edge)} "
                      f"differs from the scene's [render] background {_color(bg)} (fitted against "
                      "it): set background to the screenshot's background colour", stacklevel=2)
    return Targets(out, has_alpha, float(step), enc, files)


def load_targets(directory, cameras, width: int, height: int, **kw) -> np.ndarray:
    """The image stack ``(V, H, W, 4)`` float32 of [`read_targets`][fit.targets.read_targets] for ``cameras``
    (``kw``: ``encoding``, ``background``)."""
    return read_targets(directory, len(cameras), width, height, **kw).images


_RECT_RE = re.compile(r"^\s*(\*|\d+)\s*:\s*(\d+)\s*,\s*(\d+)\s*,\s*(\d+)\s*,\s*(\d+)\s*$")


def parse_mask_rect(text: str, func: str = "mask_weights", param: str = "--mask-rect"):
    """``"view:x0,y0,x1,y1"`` → ``(view, x0, y0, x1, y1)``: ``view`` an index or None for
    ``*`` (every view); pixel columns x0 ≤ x < x1 and rows y0 ≤ y < y1, row 0 at the top
    (as image viewers count)."""
    m = _RECT_RE.match(str(text))
    if not m:
        raise bad(func, param, text, "'VIEW:x0,y0,x1,y1' with VIEW a view index or '*' and integer "
                                     "pixel bounds (columns x0 <= x < x1, rows y0 <= y < y1, row 0 at "
                                     "the top), e.g. '*:0,0,40,30'")
    v = None if m.group(1) == "*" else int(m.group(1))
    x0, y0, x1, y1 = (int(m.group(k)) for k in range(2, 6))
    return v, x0, y0, x1, y1


def _read_mask(p: Path, width, height, func, param) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not p.is_file():
        raise bad(func, param, str(p), "an existing mask image (non-zero = use the pixel)",
                  FileNotFoundError)
    try:
        with Image.open(p) as im:
            im.load()
            a = np.asarray(im.convert("RGBA") if im.mode == "P" else im)
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise bad(func, param, str(p), f"a readable mask image ({type(e).__name__})") from None
    if a.ndim == 3:
        a = a.reshape(a.shape[0], a.shape[1], -1).max(axis=2) if a.dtype.kind != "f" else a.max(axis=2)
    if a.shape != (height, width):
        raise bad(func, param, str(p), f"a mask of the scene's size {width}×{height} (width × height); "
                                       f"this one is {a.shape[1]}×{a.shape[0]}")
    return (a != 0).astype(np.float32)


def mask_weights(n_views: int, width: int, height: int, mask=None, rects=(),
                 func: str = "mask_weights") -> np.ndarray | None:
    """Pixel weights ``(V, H, W)`` float32 (1 = fitted, 0 = ignored), or None when there
    is neither a mask nor a rectangle.

    ``mask``: one image file for every view, or a directory of ``mask_000.png …`` (one
    per view); a pixel is used where the mask is non-zero (in any channel). ``rects``:
    ``"view:x0,y0,x1,y1"`` strings ([`parse_mask_rect`][fit.targets.parse_mask_rect]) whose pixels are ignored;
    they must lie inside the image and name an existing view."""
    if mask is None and not rects:
        return None
    w = np.ones((n_views, height, width), np.float32)
    if mask is not None:
        m = Path(mask)
        if m.is_dir():
            files = [m / f"mask_{i:03d}.png" for i in range(n_views)]
            missing = [p.name for p in files if not p.is_file()]
            if missing:
                raise bad(func, "--mask", str(mask), f"a directory with mask_000.png … mask_{n_views - 1:03d}"
                                                     f".png (one per view); missing: {missing[:5]}",
                          FileNotFoundError)
            for i, p in enumerate(files):
                w[i] *= _read_mask(p, width, height, func, "--mask")
        else:
            w *= _read_mask(m, width, height, func, "--mask")[None]
    for text in rects:
        v, x0, y0, x1, y1 = parse_mask_rect(text, func)
        if v is not None and not v < n_views:
            raise bad(func, "--mask-rect", text, f"a view index in [0, {n_views}) or '*'")
        if not (x0 < x1 <= width and y0 < y1 <= height):
            raise bad(func, "--mask-rect", text, f"a rectangle inside the {width}×{height} image: "
                                                 f"0 <= x0 < x1 <= {width}, 0 <= y0 < y1 <= {height}")
        w[slice(None) if v is None else v, y0:y1, x0:x1] = 0.0
    return w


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
