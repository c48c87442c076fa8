"""OpenEXR and PNG images, and tone mapping.

Images are arrays ``(H, W, C)``, row 0 at the top, channels R, G, B(, A); HDR images are
float32 in linear radiance units (whatever the renderer produced, no tone mapping). Every
writer is atomic ([`dvr.io.files`][dvr.io.files]).
"""

from __future__ import annotations

import numpy as np

from ..errors import bad
from .files import atomic_path, existing_file

__all__ = ["write_exr", "read_exr", "read_exr_channels", "tonemap",
           "auto_exposure", "srgb_encode", "write_png"]


# ---------------------------------------------------------------------------------------
# OpenEXR
# ---------------------------------------------------------------------------------------
def _image_array(func: str, param: str, image, channels=(3, 4), allow_gray=False,
                 dtype=np.float32) -> np.ndarray:
    """Check an image's rank, channel count, size and finiteness; return it as ``dtype``."""
    try:
        a = np.asarray(image)
    except (TypeError, ValueError):
        raise bad(func, param, image, "a numeric array (H, W, C)") from None
    if a.dtype.kind not in "biuf":
        raise bad(func, param, a, "a real numeric array (H, W, C)")
    ranks = "(H, W), " if allow_gray else ""
    if not (a.ndim == 3 or (allow_gray and a.ndim == 2)):
        raise bad(func, param, a, f"an array of shape {ranks}(H, W, {' or '.join(map(str, channels))})")
    if a.ndim == 3 and a.shape[2] not in channels:
        raise bad(func, param, a, f"{' or '.join(map(str, channels))} channels in the last axis")
    if a.size == 0:
        raise bad(func, param, a, "a non-empty image (H, W >= 1)")
    with np.errstate(over="ignore", invalid="ignore"):
        out = a.astype(dtype)
    if out.dtype.kind == "f" and not np.all(np.isfinite(out)):
        n = int(out.size - np.count_nonzero(np.isfinite(out)))
        raise bad(func, param, a, f"finite values representable as {np.dtype(dtype).name} "
                                  f"(found {n} NaN/inf)")
    return out


def write_exr(path, rgba) -> None:
    """Write an HDR image as a single-part scanline OpenEXR file (ZIP compression).

    Args:
        path: target file (conventionally ``.exr``); written atomically, parents created.
        rgba: float array ``(H, W, 4)`` (channels R, G, B, A) or ``(H, W, 3)`` (R, G, B), in
            linear units; stored as 32-bit float channels named ``R``, ``G``, ``B``(, ``A``),
            bit-exact for float32 input. Every value must be finite (NaN and ±inf are
            rejected, as are float64 values that overflow float32).
    """
    import OpenEXR

    f = "write_exr"
    a = _image_array(f, "rgba", rgba)
    names = "RGBA"[: a.shape[2]]
    channels = {n: np.ascontiguousarray(a[:, :, i]) for i, n in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        OpenEXR.File(header, channels).write(tmp)


def _open_exr(func: str, path):
    import OpenEXR

    p = existing_file(func, path)
    try:
        exr = OpenEXR.File(str(p), separate_channels=True)
        channels = exr.channels()
    except (RuntimeError, ValueError, TypeError, OSError) as e:  # what OpenEXR raises on bad files
        raise bad(func, "path", str(path), f"a readable OpenEXR file (OpenEXR said: {e})") from e
    return {name: ch.pixels for name, ch in channels.items()}


def read_exr_channels(path) -> dict:
    """Read the first part of an OpenEXR file as ``{channel name: array (H, W)}``.

    Arrays keep the stored pixel type (float32 for FLOAT, float16 for HALF, uint32 for
    UINT). A missing file raises ``FileNotFoundError``, a corrupt or non-EXR file
    ``ValueError``.
    """
    return _open_exr("read_exr_channels", path)


def _rgba_names(func: str, path, names) -> list[str]:
    """The channel names of an EXR file that hold R, G, B (and A), in that order, chosen by
    name, never by position: ``R``, ``G``, ``B``, ``A`` in either case, bare or with one
    layer prefix (``beauty.R``). The bare layer is taken where it has R, G and B; else the
    one prefixed layer that has them. Other channels (a depth ``Z``, other layers' AOVs)
    are not read. No layer with R, G and B, several such layers, or a letter given twice
    in a layer (``r`` and ``R``) is a ``ValueError`` naming the channels found."""
    layers: dict[str, dict[str, list[str]]] = {}
    for n in names:
        layer, _, base = n.rpartition(".")
        if base.upper() in ("R", "G", "B", "A") and "." not in layer:
            layers.setdefault(layer, {}).setdefault(base.upper(), []).append(n)
    found = ", ".join(sorted(names)[:12]) + (", …" if len(names) > 12 else "")
    rgb = [ly for ly, ch in layers.items() if all(c in ch for c in "RGB")]
    if "" in rgb:
        rgb = [""]
    if len(rgb) != 1:
        why = ("no layer with channels R, G and B" if not rgb else
               f"several layers with R, G and B ({', '.join(sorted(rgb))}); keep one")
        raise bad(func, "path", str(path), f"an OpenEXR image with channels R, G, B(, A) by name "
                                           f"(case-insensitive, or as LAYER.R …): {why}; the "
                                           f"channels found are {found}")
    ch = layers[rgb[0]]
    twice = [v for c, v in ch.items() if len(v) > 1]
    if twice:
        raise bad(func, "path", str(path), f"one channel per colour (found {' and '.join(twice[0])}); "
                                           f"the channels found are {found}")
    return [ch[c][0] for c in "RGBA" if c in ch]


def read_exr(path) -> np.ndarray:
    """Read an OpenEXR file (first part) as a float32 image ``(H, W, 4)`` (R, G, B, A) or
    ``(H, W, 3)`` (R, G, B, when it has no alpha).

    Channels are taken by name (`_rgba_names`: ``R``/``r``, …, or ``layer.R``;
    a depth ``Z`` or other layers are not read), never by their sorted order. A missing
    file raises ``FileNotFoundError``; a corrupt or non-EXR file, one without R, G, B by
    name (naming the channels it has), or channels of different resolutions ``ValueError``
    ([`read_exr_channels`][dvr.io.images.read_exr_channels] reads every channel).
    """
    f = "read_exr"
    chans = _open_exr(f, path)
    order = _rgba_names(f, path, list(chans))
    shapes = {chans[n].shape for n in order}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise bad(f, "path", str(path), "channels that are all 2-D and of one resolution "
                                        f"(found shapes {sorted(shapes)}); use read_exr_channels")
    return np.stack([np.asarray(chans[n], dtype=np.float32) for n in order], axis=-1)


# ---------------------------------------------------------------------------------------
# tone mapping and PNG
# ---------------------------------------------------------------------------------------
def srgb_encode(linear) -> np.ndarray:
    """IEC 61966-2-1 sRGB transfer curve on values in [0, 1] (clipped first), float64:
    ``12.92·c`` for ``c <= 0.0031308``, else ``1.055·c^(1/2.4) − 0.055``."""
    c = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def _rgb_part(a: np.ndarray) -> np.ndarray:
    return a if a.ndim == 2 else a[..., :3]


def auto_exposure(rgb) -> float:
    """Exposure that maps the 99.5th percentile of ``max(R, G, B)`` per pixel to 1.

    ``rgb``: float array ``(H, W, 3)``, ``(H, W, 4)`` (alpha ignored) or ``(H, W)`` (gray),
    finite. Returns ``1 / p99.5``, or 1.0 when that percentile is <= 0 (a black image).
    """
    a = _image_array("auto_exposure", "rgb", rgb, allow_gray=True, dtype=np.float64)
    m = _rgb_part(a)
    m = m if m.ndim == 2 else m.max(axis=-1)
    p = float(np.percentile(m, 99.5))
    return 1.0 / p if p > 0 and np.isfinite(1.0 / p) else 1.0


def tonemap(rgba, exposure: float = 1.0) -> np.ndarray:
    """Linear HDR image to 8-bit sRGB.

    ``rgba``: float array ``(H, W, 3)``, ``(H, W, 4)`` or ``(H, W)`` (gray), finite.
    Colour: ``round(255 · srgb(clip(c · exposure, 0, 1)))`` with the IEC 61966-2-1 curve
    ([`srgb_encode`][dvr.io.images.srgb_encode]), so 0 → 0, 1 → 255, 0.5 → 188. Alpha (channel 3) is not exposed
    or gamma-encoded: ``round(255 · clip(a, 0, 1))``. RGB values are written as given (no
    un-premultiplication). ``exposure``: finite, > 0. Returns uint8 of the input's shape.
    """
    f = "tonemap"
    a = _image_array(f, "rgba", rgba, allow_gray=True, dtype=np.float64)
    try:
        e = float(exposure)
    except (TypeError, ValueError):
        raise bad(f, "exposure", exposure, "a finite number > 0") from None
    if not (np.isfinite(e) and e > 0):
        raise bad(f, "exposure", exposure, "a finite number > 0")
    out = np.empty(a.shape, dtype=np.uint8)
    enc = srgb_encode(_rgb_part(a) * e)
    if a.ndim == 2:
        out[...] = np.rint(enc * 255.0)
    else:
        out[..., :3] = np.rint(enc * 255.0)
        if a.shape[2] == 4:
            out[..., 3] = np.rint(np.clip(a[..., 3], 0.0, 1.0) * 255.0)
    return out


def write_png(path, image, exposure: float | None = None) -> None:
    """Write an 8-bit PNG (via Pillow), atomically.

    ``image``: uint8 ``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)``, written as is (gray, RGB,
    RGBA); or a float array of those shapes, tone-mapped with [`tonemap`][dvr.io.images.tonemap] at
    ``exposure`` (``None``: [`auto_exposure`][dvr.io.images.auto_exposure]). ``exposure`` must be ``None`` for uint8.
    """
    from PIL import Image

    f = "write_png"
    if isinstance(image, np.ndarray) and image.dtype == np.uint8:
        if exposure is not None:
            raise bad(f, "exposure", exposure, "None for a uint8 image (it is written as is)")
        px = _image_array(f, "image", image, allow_gray=True, dtype=np.uint8)
    else:
        try:
            fa = np.asarray(image)
        except (TypeError, ValueError):
            raise bad(f, "image", image, "a uint8 or float array (H, W[, 3 or 4])") from None
        if fa.dtype.kind != "f":
            raise bad(f, "image", fa, "a uint8 array (written as is) or a float array (tone-mapped)")
        fa = _image_array(f, "image", fa, allow_gray=True, dtype=np.float64)
        px = tonemap(fa, auto_exposure(fa) if exposure is None else exposure)
    img = Image.fromarray(np.ascontiguousarray(px))
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
