"""8- and 16-bit images as fit targets: screenshots of ParaView, 3D Slicer, VTK.

[`read_screenshot`][dvr.io.screenshots.read_screenshot] reads a PNG, JPEG or TIFF (through Pillow) into linear float
values in [0, 1]:

- integer codes v of an image with ``bits`` bits per channel become ``v / (2^bits − 1)``;
- ``encoding="linear"`` (the default) keeps that number: VTK, ParaView and 3D Slicer write
  the framebuffer as it is, with no gamma (VTK renders in the display's values and applies
  no transfer curve), so a screenshot's values are linear in dvr's sense;
  ``encoding="srgb"`` decodes them with the sRGB EOTF
  ``L = v/12.92`` (v ≤ 0.04045), ``L = ((v + 0.055)/1.055)^2.4`` (above), for images that
  were gamma-encoded;
- grey images are repeated to RGB, palette images are converted to RGB(A); 2-channel
  (grey + alpha), CMYK, floating-point and 32-bit integer images are refused; 16-bit
  colour PNG, which Pillow reads only as 8-bit, is read with VTK (the ``vtk`` extra;
  without it, refused); 16-bit colour TIFF is refused;
- an alpha channel that is 255 (or 65535) everywhere — a screenshot saved as RGBA — is
  no alpha (`Screenshot.alpha` None); any other alpha is PNG's straight
  (not premultiplied) alpha A.

`Screenshot.step` is the quantisation step in the linear units of
`Screenshot.rgb`: ``1/(2^bits − 1)`` for ``linear``; for ``srgb`` the root mean
square over the pixels and channels of the linear width of each pixel's code interval
(its rounding noise has variance step²/12 on average).

Images are ``(H, W, C)`` with row 0 at the top, as in [`dvr.io.images`][dvr.io.images].
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import bad

__all__ = ["Screenshot", "read_screenshot", "srgb_decode", "SCREENSHOT_SUFFIXES", "ENCODINGS"]

#: file suffixes [`read_screenshot`][dvr.io.screenshots.read_screenshot] reads (lower case)
SCREENSHOT_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
#: the encodings of integer images: linear values, or sRGB-encoded ones
ENCODINGS = ("linear", "srgb")

_F = "read_screenshot"


def srgb_decode(v) -> np.ndarray:
    """The sRGB EOTF (IEC 61966-2-1) of values ``v`` in [0, 1], any shape:
    ``v/12.92`` for v ≤ 0.04045, else ``((v + 0.055)/1.055)^2.4``; float64."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4)


@dataclass(frozen=True)
class Screenshot:
    """An integer image read as linear floats (module docstring).

    Attributes:
        rgb: ``(H, W, 3)`` float32 linear values in [0, 1].
        alpha: ``(H, W)`` float32 straight alpha in [0, 1], or None (no alpha channel, or
            one that is opaque everywhere).
        bits: bits per channel of the file (8 or 16).
        step: quantisation step in the units of ``rgb`` (see the module docstring).
        encoding: ``"linear"`` or ``"srgb"``.
        path: the file read.
    """

    rgb: np.ndarray
    alpha: np.ndarray | None
    bits: int
    step: float
    encoding: str
    path: Path

    def border_color(self) -> np.ndarray:
        """The median RGB ``(3,)`` of the image's outermost rows and columns: the
        background colour of a screenshot whose volume does not touch its border."""
        a = self.rgb
        edge = np.concatenate([a[0], a[-1], a[:, 0], a[:, -1]], axis=0)
        return np.median(edge, axis=0).astype(np.float64)


def _refuse(path, what: str, param: str, func: str):
    return bad(func, param, str(path), f"an 8-bit RGB, RGBA or grey (or 16-bit grey) PNG, JPEG or "
                                       f"TIFF image ({what})")


def _codes(im, rawmodes, path, param, func):
    """``(codes (H, W, C) integer array, bits)`` of a loaded Pillow image whose tiles had
    the raw modes ``rawmodes`` before loading (how the file stores its samples)."""
    mode = im.mode
    if mode in ("RGB", "RGBA") and any(";16" in r for r in rawmodes):
        return _codes16_vtk(np.asarray(im, dtype=np.uint8), path, param, func), 16
    if mode == "P":
        im = im.convert("RGBA" if "transparency" in im.info else "RGB")
        mode = im.mode
    elif mode == "PA":
        raise _refuse(path, "this is a 2-channel palette + alpha image", param, func)
    elif mode == "1":
        im, mode = im.convert("L"), "L"
    elif mode in ("RGBX", "YCbCr"):
        im, mode = im.convert("RGB"), "RGB"
    if mode in ("L", "RGB", "RGBA"):
        a = np.asarray(im, dtype=np.uint8)
        return (a[..., None] if a.ndim == 2 else a), 8
    if mode in ("I;16", "I;16L", "I;16B", "I;16N"):
        return np.asarray(im).astype(np.uint16)[..., None], 16
    why = {"LA": "this is a 2-channel grey + alpha image", "La": "this is a 2-channel grey + alpha image",
           "CMYK": "CMYK is not read: convert it to RGB", "F": "this is a floating-point image: use OpenEXR",
           "I": "this is a 32-bit integer image"}.get(mode, f"Pillow mode {mode!r} is not read")
    raise _refuse(path, why, param, func)


def _codes16_vtk(high, path, param, func) -> np.ndarray:
    """A 16-bit colour PNG read with VTK's ``vtkPNGReader`` (Pillow keeps only the high
    bytes ``high``); the result is checked against ``high``, row order included. 16-bit
    colour TIFF is refused (``vtkTIFFReader`` does not read it back as written)."""
    if path.suffix.lower() != ".png":
        raise _refuse(path, "this is a 16-bit colour TIFF, which is not read: save it as a 16-bit "
                            "PNG, 8-bit, 16-bit grey or OpenEXR", param, func)
    try:
        import vtk
        from vtk.util.numpy_support import vtk_to_numpy
    except ImportError:
        raise _refuse(path, "this is a 16-bit colour image: Pillow reads it only as 8-bit and "
                            "reading all 16 bits needs VTK (pip install -e .[vtk]); or save it as "
                            "8-bit, 16-bit grey or OpenEXR", param, func) from None
    r = vtk.vtkPNGReader()
    r.SetFileName(str(path))
    r.Update()
    img = r.GetOutput()
    sc = img.GetPointData().GetScalars() if img is not None else None
    w, h, _ = img.GetDimensions() if img is not None else (0, 0, 0)
    a = None if sc is None else vtk_to_numpy(sc)
    if a is None or a.dtype != np.uint16 or a.size != high.size:
        raise _refuse(path, "a 16-bit colour image that VTK could not read", param, func)
    a = np.ascontiguousarray(a.reshape(h, w, -1)[::-1])  # VTK's row 0 is the bottom
    if np.array_equal(a >> 8, high):
        return a
    raise _refuse(path, "a 16-bit colour image whose VTK and Pillow readings disagree", param, func)


def read_screenshot(path, encoding: str = "linear", *, func: str = _F,
                    param: str = "path") -> Screenshot:
    """Read an 8/16-bit PNG, JPEG or TIFF as a [`Screenshot`][dvr.io.screenshots.Screenshot] (module docstring).

    ``encoding``: ``"linear"`` (values as stored, VTK/ParaView/Slicer) or ``"srgb"``.
    ``func``/``param`` name the caller in error messages. A missing file is
    ``FileNotFoundError``; an unreadable one or an unsupported kind of image is
    ``ValueError`` naming the file."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if encoding not in ENCODINGS:
        raise bad(func, "encoding", encoding, f"one of {list(ENCODINGS)}")
    if not p.is_file():
        raise bad(func, param, str(path), "an existing image file", FileNotFoundError)
    try:
        with Image.open(p) as im:
            rawmodes = [str(t.args[0] if isinstance(t.args, tuple) else t.args) for t in (im.tile or [])]
            im.load()
            codes, bits = _codes(im, rawmodes, p, param, func)
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise bad(func, param, str(path), f"a readable PNG, JPEG or TIFF image ({type(e).__name__}: "
                                          f"{' '.join(str(e).split())[:80]})") from None
    full = float(2 ** bits - 1)
    v = codes.astype(np.float64) / full
    alpha = None
    if v.shape[2] == 4:
        if not np.all(codes[..., 3] == int(full)):
            alpha = v[..., 3].astype(np.float32)
        v = v[..., :3]
    elif v.shape[2] == 1:
        v = np.repeat(v, 3, axis=2)
    if encoding == "linear":
        rgb, step = v, 1.0 / full
    else:
        rgb = srgb_decode(v)
        h = 0.5 / full
        widths = srgb_decode(np.minimum(v + h, 1.0)) - srgb_decode(np.maximum(v - h, 0.0))
        step = float(np.sqrt(np.mean(widths ** 2)))
    return Screenshot(rgb.astype(np.float32), alpha, bits, float(step), encoding, p)
