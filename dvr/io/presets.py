"""Transfer functions from and to ParaView presets and CSV control points.

**Units.** ParaView (VTK) describes a volume's look by a colour c(x) ∈ [0, 1]³ and an
opacity α(x) that a slab of thickness u — the *scalar opacity unit distance*, a property of
the volume's representation, in world units — would have. This module maps them to the
emission–absorption model of ``docs/theory.md`` by

    κ(x) = −ln(1 − α(x)) / u              (so a slab of thickness u has opacity α exactly)
    q(x) = emission_scale · c(x) · κ(x)    (opacity-weighted colour per unit length)

With ``emission_scale = 1`` a thick slab of constant c and κ converges to radiance c (its
``C = c·(1 − e^{−κL})``) and a slab of thickness u has colour ``α·c`` — VTK's compositing
of one sample of opacity α and colour c. α = 1 is read as ``1 − 1e-6`` (κ = 13.8/u).

**Export** ([`to_paraview`][dvr.io.presets.to_paraview], [`export_colors`][dvr.io.presets.export_colors]) inverts it knot by knot:
``α_k = 1 − e^{−κ_k u}`` (every knot, exactly) and ``c_k = q_k/(emission_scale·κ_k)``
with ``emission_scale = 1`` — ParaView has no emission scale, so only scale 1 renders
there as dvr does. Only *visible* knots set a colour: those with ``α_k ≥ alpha_floor``
(default `ALPHA_FLOOR` = 1e-3 per unit distance) and, when a mask is given (a fit's
identifiability flags), flagged True. The colour of every other knot is interpolated
linearly in s from the visible ones (constant beyond the first and last), so an air knot
of κ = 2.5e-11 with a meaningless q/κ of 23 sets nothing. A visible colour above 1 cannot
be shown by ParaView: it is clipped to 1. Each thing the export cannot carry is returned
as a [`Loss`][dvr.io.presets.Loss] ([`export_colors`][dvr.io.presets.export_colors], [`write_paraview`][dvr.io.presets.write_paraview]): a clipped colour
(knot, q/κ and the clipped value), emission at an invisible or κ = 0 knot that re-import
would not give back (more than `LOST_RTOL` of the TF's largest emission; at κ = 0
there is no ParaView equivalent at all), and an opacity that saturates (α > ALPHA_MAX,
re-read as κ = 13.8/u). Everything else comes back from [`from_paraview`][dvr.io.presets.from_paraview] with the
same ``value_range`` and ``unit_distance`` to float precision. ``emission_scale`` other
than 1 (a number, or ``"auto"``: the smallest scale ≥ 1 that keeps every visible colour
≤ 1) is only for dvr-to-dvr round trips: it is recorded in the preset
(``"dvrEmissionScale"``, with ``"dvrUnitDistance"``), where [`from_paraview`][dvr.io.presets.from_paraview] finds
it again, and ParaView ignores both keys.

**In ParaView** the preset's x positions are raw data values (``value_range``, the
volume's ``Volume.value_range``). Apply it with *Choose Preset* (the colour map editor's
heart-folder button) ▸ *Import* ▸ select it, tick **Use preset range** ▸ *Apply*: without
that tick ParaView rescales the preset to the data range it computed, which differs
unless the scene's ``[volume] range`` is the data's min..max. Then set the
representation's **Scalar Opacity Unit Distance** (Properties panel, advanced, Volume
Rendering) to the ``unit_distance`` of the export: ParaView's own default is computed from
the data (its ``approximate_cell_length`` bounds domain: the bounding-box diagonal over
the cube root of the number of cells), not the voxel spacing ``dvr export`` uses.

**ParaView presets** (JSON, *File ▸ Save/Import Presets*): a list of objects with
``"Name"``, ``"ColorSpace"`` (``"RGB"``, ``"HSV"``, ``"Lab"``/``"CIELAB"``,
``"Diverging"``, ``"Step"``), ``"RGBPoints"`` = flat ``[x, r, g, b, x, r, g, b, …]`` and
optionally ``"Points"`` = flat ``[x, α, midpoint, sharpness, …]`` (the opacity function;
absent: ParaView's default ramp α = 0 → 1 over the range). The colour is evaluated as
``vtkColorTransferFunction`` does in its colour space (Diverging: Moreland's Msh
interpolation, "Cool to Warm" is grey 0.865 at the middle), the opacity as
``vtkPiecewiseFunction`` does (midpoint and sharpness), and both are baked to ``knots``
uniform knots. The preset's x range ``[x_0, x_last]`` of ``RGBPoints`` is mapped to s ∈ [0, 1]
(ParaView rescales a preset to the data range when it applies it); pass ``value_range``
to read x as raw data values instead, ``s = (x − lo)/(hi − lo)`` (``Volume.value_range``).

**CSV** control points (a header row, then one row per point, increasing position):
``s,r,g,b,kappa`` (colour and absorption), ``s,r,g,b,opacity`` (colour and ParaView-style
opacity per ``unit_distance``) or ``s,q_r,q_g,q_b,kappa`` (emission and absorption as
they are; the lossless form [`write_csv`][dvr.io.presets.write_csv] writes by default). A first column
``value`` instead of ``s`` holds raw data values and needs ``value_range``.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import bad
from ..model import TransferFunction, check_knots
from .files import atomic_write_bytes, read_text_file

__all__ = ["from_paraview", "to_paraview", "write_paraview", "export_colors", "Loss",
           "ExportColors", "ALPHA_FLOOR", "COLOUR_SIGMA_MAX", "known_colours", "read_csv", "write_csv", "opacity_to_kappa",
           "kappa_to_opacity", "eval_color", "eval_opacity", "bake_points"]

#: α = 1 is read as this (κ = −ln(1e-6)/u ≈ 13.8/u)
ALPHA_MAX = 1.0 - 1e-6


def opacity_to_kappa(alpha, unit_distance: float = 1.0) -> np.ndarray:
    """``κ = −ln(1 − α)/u`` (α clipped to [0, ALPHA_MAX])."""
    a = np.clip(np.asarray(alpha, dtype=np.float64), 0.0, ALPHA_MAX)
    return -np.log1p(-a) / float(unit_distance)


def kappa_to_opacity(kappa, unit_distance: float = 1.0) -> np.ndarray:
    """``α = 1 − e^{−κu}``."""
    return -np.expm1(-np.asarray(kappa, dtype=np.float64) * float(unit_distance))


# ---------------------------------------------------------------------------------------
# colour spaces (as vtkMath / vtkColorTransferFunction)
# ---------------------------------------------------------------------------------------
_XYZ_WHITE = np.array([0.9505, 1.000, 1.089])
_RGB2XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
_XYZ2RGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415],
                     [0.0557, -0.2040, 1.0570]])


def rgb_to_lab(rgb) -> np.ndarray:
    c = np.asarray(rgb, dtype=np.float64)
    lin = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
    t = (lin @ _RGB2XYZ.T) / _XYZ_WHITE
    f = np.where(t > 0.008856, np.cbrt(t), 7.787 * t + 16.0 / 116.0)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]),
                     200 * (f[..., 1] - f[..., 2])], axis=-1)


def lab_to_rgb(lab) -> np.ndarray:
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[..., 0] + 16) / 116
    f = np.stack([lab[..., 1] / 500 + fy, fy, fy - lab[..., 2] / 200], axis=-1)
    t = np.where(f ** 3 > 0.008856, f ** 3, (f - 16.0 / 116.0) / 7.787) * _XYZ_WHITE
    lin = t @ _XYZ2RGB.T
    c = np.where(lin > 0.0031308, 1.055 * np.abs(lin) ** (1 / 2.4) - 0.055, 12.92 * lin)
    return np.clip(c, 0.0, 1.0)


def _rgb_to_hsv(c):
    import colorsys

    return np.array(colorsys.rgb_to_hsv(*c))


def _hsv_to_rgb(c):
    import colorsys

    return np.array(colorsys.hsv_to_rgb(*c))


def _lab_to_msh(lab):
    M = np.linalg.norm(lab)
    s = np.arccos(lab[0] / M) if M > 0.001 else 0.0
    h = np.arctan2(lab[2], lab[1]) if s > 0.001 else 0.0
    return np.array([M, s, h])


def _msh_to_lab(msh):
    M, s, h = msh
    return np.array([M * np.cos(s), M * np.sin(s) * np.cos(h), M * np.sin(s) * np.sin(h)])


def _adjust_hue(msh, unsat_m):
    if msh[0] >= unsat_m - 0.1:
        return msh[2]
    spin = msh[1] * np.sqrt(unsat_m ** 2 - msh[0] ** 2) / (msh[0] * np.sin(msh[1]))
    return msh[2] + spin if msh[2] > -0.3 * np.pi else msh[2] - spin


def _angle_diff(a, b):
    d = abs(a - b) % (2 * np.pi)
    return 2 * np.pi - d if d > np.pi else d


def _diverging(t, c1, c2):
    m1, m2 = _lab_to_msh(rgb_to_lab(c1)), _lab_to_msh(rgb_to_lab(c2))
    if m1[1] > 0.05 and m2[1] > 0.05 and _angle_diff(m1[2], m2[2]) > 0.33 * np.pi:
        mid = max(88.0, m1[0], m2[0])
        if t < 0.5:
            m2, t = np.array([mid, 0.0, 0.0]), 2 * t
        else:
            m1, t = np.array([mid, 0.0, 0.0]), 2 * t - 1
    if m1[1] < 0.05 and m2[1] > 0.05:
        m1[2] = _adjust_hue(m2, m1[0])
    elif m2[1] < 0.05 and m1[1] > 0.05:
        m2[2] = _adjust_hue(m1, m2[0])
    return lab_to_rgb(_msh_to_lab((1 - t) * m1 + t * m2))


def _interp_color(space, t, c1, c2):
    if space == "rgb":
        return (1 - t) * c1 + t * c2
    if space == "step":
        return c1.copy()
    if space == "lab":
        return lab_to_rgb((1 - t) * rgb_to_lab(c1) + t * rgb_to_lab(c2))
    if space == "hsv":
        h1, h2 = _rgb_to_hsv(c1), _rgb_to_hsv(c2)
        if abs(h1[0] - h2[0]) > 0.5:  # VTK's HSVWrap: the short way round the hue circle
            if h1[0] < h2[0]:
                h1[0] += 1
            else:
                h2[0] += 1
        h = (1 - t) * h1 + t * h2
        h[0] %= 1.0
        return _hsv_to_rgb(h)
    return _diverging(t, c1, c2)


_SPACES = {"rgb": "rgb", "hsv": "hsv", "lab": "lab", "cielab": "lab", "diverging": "diverging",
           "step": "step"}


def eval_color(points, x, color_space: str = "RGB") -> np.ndarray:
    """Colour ``(len(x), 3)`` of RGBPoints rows ``(x_j, r, g, b)`` at ``x``, interpolated in
    ``color_space`` as vtkColorTransferFunction does (clamped beyond the ends)."""
    space = _SPACES.get(str(color_space).lower())
    if space is None:
        raise bad("eval_color", "color_space", color_space,
                  "'RGB', 'HSV', 'Lab', 'CIELAB', 'Diverging' or 'Step'")
    pts = np.asarray(points, dtype=np.float64)
    xs, cs = pts[:, 0], pts[:, 1:4]
    out = np.empty((np.size(x), 3))
    for n, xv in enumerate(np.atleast_1d(np.asarray(x, dtype=np.float64))):
        if xv <= xs[0]:
            out[n] = cs[0]
        elif xv >= xs[-1]:
            out[n] = cs[-1]
        else:
            j = int(np.searchsorted(xs, xv, side="right")) - 1
            t = (xv - xs[j]) / (xs[j + 1] - xs[j]) if xs[j + 1] > xs[j] else 0.0
            out[n] = _interp_color(space, t, cs[j], cs[j + 1])
    return out


def eval_opacity(points, x) -> np.ndarray:
    """vtkPiecewiseFunction value of rows ``(x_j, y_j, midpoint_j, sharpness_j)`` at ``x``
    (clamped beyond the ends): midpoint moves where the curve passes (y_j + y_j+1)/2,
    sharpness 0 is linear, 1 is a step, in between a Hermite curve."""
    pts = np.asarray(points, dtype=np.float64)
    xs, ys = pts[:, 0], pts[:, 1]
    out = np.empty(np.size(x))
    for n, xv in enumerate(np.atleast_1d(np.asarray(x, dtype=np.float64))):
        if xv <= xs[0]:
            out[n] = ys[0]
            continue
        if xv >= xs[-1]:
            out[n] = ys[-1]
            continue
        j = int(np.searchsorted(xs, xv, side="right")) - 1
        y1, y2, mid, sharp = ys[j], ys[j + 1], pts[j, 2], pts[j, 3]
        s = (xv - xs[j]) / (xs[j + 1] - xs[j]) if xs[j + 1] > xs[j] else 0.0
        s = 0.5 * s / mid if s < mid else 0.5 + 0.5 * (s - mid) / (1.0 - mid)
        if sharp > 0.99:
            out[n] = y1 if s < 0.5 else y2
        elif sharp < 0.01:
            out[n] = (1 - s) * y1 + s * y2
        else:
            if s < 0.5:
                s = 0.5 * (2 * s) ** (1 + 10 * sharp)
            elif s > 0.5:
                s = 1 - 0.5 * (2 * (1 - s)) ** (1 + 10 * sharp)
            ss, sss = s * s, s * s * s
            h1, h2, h3, h4 = 2 * sss - 3 * ss + 1, -2 * sss + 3 * ss, sss - 2 * ss + s, sss - ss
            slope = (1 - sharp) * (y2 - y1)
            v = h1 * y1 + h2 * y2 + h3 * slope + h4 * slope
            out[n] = min(max(v, min(y1, y2)), max(y1, y2))
    return out


# ---------------------------------------------------------------------------------------
# ParaView presets
# ---------------------------------------------------------------------------------------
def _rows(func, name, flat, width):
    try:
        if isinstance(flat, (str, bytes, dict)) or any(isinstance(v, (bool, str)) for v in flat):
            raise TypeError
        a = np.asarray(flat, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise bad(func, name, flat, f"a flat list of numbers, at least 2 {width}-tuples") from None
    if a.size < 2 * width or a.size % width or not np.all(np.isfinite(a)):
        raise bad(func, name, flat, f"a flat list of at least 2 finite {width}-tuples")
    r = a.reshape(-1, width)
    if np.any(np.diff(r[:, 0]) < 0):
        raise bad(func, name, flat, "points in increasing x order")
    return r


def _positive(func, name, v, what) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v > 0):
        raise bad(func, name, v, what)
    return float(v)


def _load_json(func, preset):
    if isinstance(preset, (str, Path)):
        p = Path(preset)
        if not p.is_file():
            raise bad(func, "preset", str(preset), "an existing JSON file", FileNotFoundError)
        try:
            return json.loads(p.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise bad(func, "preset", str(preset), f"a valid JSON text file ({e})") from None
    return preset


def from_paraview(preset, *, name: str | None = None, knots: int = 256, value_range=None,
                  unit_distance: float | None = None,
                  emission_scale: float | None = None) -> TransferFunction:
    """A [`TransferFunction`][dvr.model.transfer.TransferFunction] from a ParaView preset: a path to a ``.json`` file, its
    parsed list, or one preset dict. ``name`` picks a preset from a list (default: the
    first). ``unit_distance`` (world units; default the preset's ``dvrUnitDistance`` or 1)
    and ``emission_scale`` (default its ``dvrEmissionScale`` or 1): module docstring."""
    f = "from_paraview"
    doc = _load_json(f, preset)
    if isinstance(doc, list):
        if not doc:
            raise bad(f, "preset", doc, "a non-empty list of presets")
        if name is None:
            doc = doc[0]
        else:
            hits = [d for d in doc if isinstance(d, dict) and d.get("Name") == name]
            if not hits:
                names = [d.get("Name") for d in doc if isinstance(d, dict)]
                raise bad(f, "name", name, f"one of the presets' names {names}")
            doc = hits[0]
    if not isinstance(doc, dict) or "RGBPoints" not in doc:
        raise bad(f, "preset", doc, "a preset object with 'RGBPoints' (indexed presets "
                  "of categorical colours are not transfer functions)")
    knots = check_knots(f, "knots", knots)
    rgb = _rows(f, "RGBPoints", doc["RGBPoints"], 4)
    space = doc.get("ColorSpace", "RGB")
    if str(space).lower() not in _SPACES:
        raise bad(f, "ColorSpace", space, "'RGB', 'HSV', 'Lab', 'CIELAB', 'Diverging' or 'Step'")
    u = _positive(f, "dvrUnitDistance" if unit_distance is None else "unit_distance",
                  doc.get("dvrUnitDistance", 1.0) if unit_distance is None else unit_distance,
                  "a distance > 0 in world units")
    es = _positive(f, "dvrEmissionScale" if emission_scale is None else "emission_scale",
                   doc.get("dvrEmissionScale", 1.0) if emission_scale is None else emission_scale,
                   "a number > 0")
    if value_range is None and not rgb[-1, 0] > rgb[0, 0]:
        raise bad(f, "RGBPoints", doc["RGBPoints"], "points spanning a range of x (x_last > x_0)")
    if np.any(rgb[:, 1:] < 0) or (str(space).lower() == "rgb" and np.any(rgb[:, 1:] > 1)):
        raise bad(f, "RGBPoints", doc["RGBPoints"], "colours (r, g, b after each x) within [0, 1]")
    op = doc.get("Points")
    op = None if op is None else _rows(f, "Points", op, 4)
    if op is not None:
        for col, what in ((2, "midpoint"), (3, "sharpness")):
            out = (op[:, col] < 0) | (op[:, col] > 1)
            if np.any(out):
                raise bad(f, "Points", doc["Points"], f"(x, opacity, midpoint, sharpness) points "
                                                      f"with {what} within [0, 1] (found "
                                                      f"{op[np.argmax(out), col]:g})")
    return bake_points(rgb, op, color_space=space, knots=knots, value_range=value_range,
                       unit_distance=u, emission_scale=es, func=f)


def bake_points(rgb, opacity, *, color_space: str = "RGB", knots: int = 256, value_range=None,
                unit_distance: float = 1.0, emission_scale: float = 1.0,
                func: str = "bake_points") -> TransferFunction:
    """A [`TransferFunction`][dvr.model.transfer.TransferFunction] on ``knots`` uniform knots from colour rows ``rgb``
    (P, 4) = ``(x, r, g, b)`` and opacity rows ``opacity`` (P', 4) = ``(x, α, midpoint,
    sharpness)`` (P', 2 = ``(x, α)``: linear; None: the ramp α = s), x increasing: knot
    s_k is read at ``x_k = lo + s_k·(hi − lo)`` (``value_range``, default the x range of
    ``rgb``), colour in ``color_space``, then ``κ = −ln(1 − α)/u`` and
    ``q = emission_scale·c·κ`` (module docstring)."""
    knots = check_knots(func, "knots", knots)
    rgb = np.asarray(rgb, dtype=np.float64)
    if value_range is None:
        lo, hi = rgb[0, 0], rgb[-1, 0]
        if not hi > lo:
            raise bad(func, "rgb", rgb, "colour points spanning a range of x (x_last > x_0)")
    else:
        lo, hi = _value_range(func, value_range)
    s = np.linspace(0.0, 1.0, knots)
    x = lo + s * (hi - lo)
    color = eval_color(rgb, x, color_space)
    if opacity is None:
        alpha = s.copy()  # ParaView's default opacity ramp
    else:
        op = np.asarray(opacity, dtype=np.float64)
        if op.ndim == 2 and op.shape[1] == 2:
            op = np.column_stack([op, np.full(len(op), 0.5), np.zeros(len(op))])
        alpha = eval_opacity(op, x)
    if np.any(alpha < 0) or np.any(alpha > 1):
        raise bad(func, "opacity", opacity, "opacities within [0, 1]")
    kappa = opacity_to_kappa(alpha, unit_distance)
    return TransferFunction(emission_scale * color * kappa[:, None], kappa)


def _colors_of(tf: TransferFunction, scale: float) -> np.ndarray:
    """CSV colour columns: ``q/(scale·κ)`` where κ > 0, interpolated in s elsewhere (no
    clipping, no visibility floor: a CSV can hold any colour)."""
    k = tf.absorption
    pos = k > 0
    c = np.zeros_like(tf.emission)
    if not pos.any():
        return c
    c[pos] = tf.emission[pos] / (scale * k[pos][:, None])
    s = tf.positions
    for ch in range(3):
        c[~pos, ch] = np.interp(s[~pos], s[pos], c[pos, ch])
    return c


#: a knot whose opacity per unit distance α = 1 − e^{−κu} is below this sets no colour
ALPHA_FLOOR = 1e-3
#: emission lost at a knot is reported when above this fraction of the TF's largest q
LOST_RTOL = 1e-3


@dataclass(frozen=True)
class Loss:
    """One thing an export cannot carry (module docstring): ``kind`` is ``"clipped"`` (a
    visible colour q/κ > 1, ``amount`` its largest channel), ``"emission"`` (emission at
    an invisible or κ = 0 knot that re-import does not give back, ``amount`` the largest
    channel of |q − q_back| per world unit) or ``"opaque"`` (α > ALPHA_MAX, ``amount``
    κu); ``knot`` its index, ``s`` its position, ``text`` one line saying it."""

    knot: int
    s: float
    kind: str
    amount: float
    text: str

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class ExportColors:
    """What [`export_colors`][dvr.io.presets.export_colors] gives: ``color`` (R, 3) in [0, 1], ``alpha`` (R,) per
    ``unit_distance``, ``visible`` (R,) the knots that set a colour, ``emission_scale``
    used, ``losses`` (a list of [`Loss`][dvr.io.presets.Loss])."""

    color: np.ndarray
    alpha: np.ndarray
    visible: np.ndarray
    emission_scale: float
    losses: list


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in np.atleast_1d(v)) + ")"


#: a knot's colour c = q/κ is known when each channel's one-sigma σ_q/κ is at most this
#: (a quarter of the full colour scale; [`known_colours`][dvr.io.presets.known_colours])
COLOUR_SIGMA_MAX = 0.25


def known_colours(tf: TransferFunction, sigma_absorption, sigma_emission,
                  colour_sigma_max: float = COLOUR_SIGMA_MAX) -> np.ndarray:
    """``(R,)`` bool: the knots of a fitted ``tf`` whose opacity and colour the fit knows,
    given its one-sigma values ``sigma_absorption`` (R,) and ``sigma_emission`` (R, 3):
    κ identifiable (``σ_κ ≤ κ``, κ > 0) and every colour channel known to
    ``σ_q/κ ≤ colour_sigma_max``. The ``visible`` mask of [`export_colors`][dvr.io.presets.export_colors] for a fit.
    (A channel with q ≈ 0, the green and blue of a red knot, is never identifiable by the
    relative test ``σ_q ≤ q``, yet its colour 0 is known: a knot-wide relative test would
    leave every red, black-body or single-hue knot uncoloured.)"""
    f = "known_colours"
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    R = tf.knots
    sk = np.asarray(sigma_absorption, dtype=np.float64)
    sq = np.asarray(sigma_emission, dtype=np.float64)
    if sk.shape != (R,) or sq.shape != (R, 3):
        raise bad(f, "sigma_absorption/sigma_emission", (sk.shape, sq.shape),
                  f"shapes ({R},) and ({R}, 3), one per knot of tf")
    k = tf.absorption
    with np.errstate(divide="ignore", invalid="ignore"):
        colour_sigma = np.where(k > 0, sq.max(axis=1) / np.maximum(k, 1e-300), np.inf)
    return (sk <= k) & (k > 0) & (colour_sigma <= float(colour_sigma_max))


def export_colors(tf: TransferFunction, *, unit_distance: float = 1.0, emission_scale=1.0,
                  visible=None, alpha_floor: float = ALPHA_FLOOR, value_range=None,
                  func: str = "export_colors") -> ExportColors:
    """ParaView/Slicer colours and opacities of ``tf``'s knots, and what is lost.

    ``α_k = 1 − e^{−κ_k u}`` (u = ``unit_distance``, world units); knot k is visible when
    ``α_k ≥ alpha_floor`` and ``visible[k]`` (an (R,) boolean mask, e.g. a fit's
    identifiability flags; None: all); a visible knot's colour is
    ``min(q_k/(emission_scale·κ_k), 1)``, every other knot's is interpolated linearly in
    s from the visible ones (if none is visible, from the knots with κ > 0).
    ``emission_scale``: a number > 0 (1: what ParaView and Slicer render) or ``"auto"``
    (the smallest scale ≥ 1 that clips nothing). ``value_range`` (lo, hi) only adds raw
    values to the loss texts; ``func`` names the caller in error messages."""
    f = func
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    u = _positive(f, "unit_distance", unit_distance, "a distance > 0 in world units")
    if isinstance(alpha_floor, bool) or not isinstance(alpha_floor, (int, float)) or not (
            0 <= alpha_floor < 1):
        raise bad(f, "alpha_floor", alpha_floor, "an opacity in [0, 1)")
    R = tf.knots
    mask = np.ones(R, bool)
    if visible is not None:
        mask = np.asarray(visible)
        if mask.shape != (R,) or mask.dtype != bool:
            raise bad(f, "visible", visible, f"None or {R} booleans (one per knot)")
    k, q, s = tf.absorption, tf.emission, tf.positions
    alpha = kappa_to_opacity(k, u)
    vis = mask & (alpha >= alpha_floor) & (k > 0)
    setters = vis if vis.any() else (k > 0)
    raw = np.zeros_like(q)
    raw[setters] = q[setters] / k[setters][:, None]
    if isinstance(emission_scale, str) and emission_scale == "auto":
        es = max(1.0, float(raw[vis].max()) if vis.any() else 1.0)
    else:
        es = _positive(f, "emission_scale", emission_scale, "'auto' or a number > 0")
    raw /= es
    c = np.zeros_like(q)
    if setters.any():
        c[setters] = np.clip(raw[setters], 0.0, 1.0)
        for ch in range(3):
            c[~setters, ch] = np.interp(s[~setters], s[setters], c[setters, ch])

    def where(j):
        at = f"knot {j} (s = {s[j]:.4g}"
        if value_range is not None:
            lo, hi = map(float, value_range)
            at += f", value {lo + s[j] * (hi - lo):.6g}"
        return at + ")"

    losses = []
    for j in np.nonzero(setters & (raw.max(axis=1, initial=0.0) > 1.0 + 1e-12))[0]:
        losses.append(Loss(int(j), float(s[j]), "clipped", float(raw[j].max()),
                           f"{where(j)}: colour q/κ = {_fmt(raw[j])} > 1, clipped to "
                           f"{_fmt(c[j])} (ParaView and Slicer show colours in [0, 1] only)"))
    back = es * c * k[:, None]  # what re-import gives at each knot
    tol = LOST_RTOL * float(q.max(initial=0.0))
    for j in np.nonzero(~setters)[0]:
        d = float(np.abs(q[j] - back[j]).max())
        if d > tol and d > 0:
            why = ("emission at κ = 0 has no ParaView/Slicer equivalent" if k[j] == 0 else
                   f"the knot is not visible (α = {alpha[j]:.3g} per unit distance"
                   + (", not identifiable" if not mask[j] else "") + f"): its colour is "
                   f"interpolated, {_fmt(c[j])}")
            losses.append(Loss(int(j), float(s[j]), "emission", d,
                               f"{where(j)}: emission q = {_fmt(q[j])} per world unit is lost "
                               f"(re-import gives {_fmt(back[j])}): {why}"))
    for j in np.nonzero(alpha > ALPHA_MAX)[0]:
        losses.append(Loss(int(j), float(s[j]), "opaque", float(k[j] * u),
                           f"{where(j)}: κu = {k[j] * u:.4g} saturates the opacity (α = 1); "
                           f"re-import gives κ = {-np.log1p(-ALPHA_MAX) / u:.4g} per world unit"))
    losses.sort(key=lambda e: e.knot)
    return ExportColors(c, np.minimum(alpha, 1.0), vis, es, losses)


def to_paraview(tf: TransferFunction, *, name: str = "dvr", value_range=(0.0, 1.0),
                unit_distance: float = 1.0, emission_scale=1.0, visible=None,
                alpha_floor: float = ALPHA_FLOOR) -> dict:
    """A ParaView preset dict (RGB colour space, one RGB and one opacity point per knot at
    the raw values ``x_k = lo + s_k·(hi − lo)`` of ``value_range``); colours and
    opacities per ``unit_distance`` by [`export_colors`][dvr.io.presets.export_colors] (module docstring: what is
    lost, what to click in ParaView). [`write_paraview`][dvr.io.presets.write_paraview] also returns the losses."""
    return _paraview_doc(tf, name, value_range, unit_distance, emission_scale, visible,
                         alpha_floor)[0]


def _value_range(func, value_range) -> np.ndarray:
    try:
        vr = np.asarray(value_range, dtype=np.float64)
    except (TypeError, ValueError):
        vr = None
    if vr is None or vr.shape != (2,) or not np.all(np.isfinite(vr)) or not vr[1] > vr[0]:
        raise bad(func, "value_range", value_range, "(lo, hi) raw data values with hi > lo")
    return vr


def _paraview_doc(tf, name, value_range, unit_distance, emission_scale, visible, alpha_floor,
                  f="to_paraview"):
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    vr = _value_range(f, value_range)
    ex = export_colors(tf, unit_distance=unit_distance, emission_scale=emission_scale,
                       visible=visible, alpha_floor=alpha_floor, value_range=vr, func=f)
    x = vr[0] + tf.positions * (vr[1] - vr[0])
    rgb_points = np.column_stack([x, ex.color]).ravel()
    op_points = np.column_stack([x, ex.alpha, np.full_like(x, 0.5), np.zeros_like(x)]).ravel()
    doc = {"Name": str(name), "ColorSpace": "RGB",
           "RGBPoints": [float(v) for v in rgb_points],
           "Points": [float(v) for v in op_points],
           "dvrUnitDistance": float(unit_distance), "dvrEmissionScale": float(ex.emission_scale)}
    return doc, ex.losses


def write_paraview(path, tf: TransferFunction, *, name: str = "dvr", value_range=(0.0, 1.0),
                   unit_distance: float = 1.0, emission_scale=1.0, visible=None,
                   alpha_floor: float = ALPHA_FLOOR) -> list:
    """Write ``[to_paraview(tf, …)]`` as a JSON preset file (ParaView: Choose Preset ▸
    Import), atomically; returns the list of [`Loss`][dvr.io.presets.Loss] (what the preset cannot carry)."""
    doc, losses = _paraview_doc(tf, name, value_range, unit_distance, emission_scale, visible,
                                alpha_floor, "write_paraview")
    atomic_write_bytes(path, json.dumps([doc], indent=1).encode())
    return losses


# ---------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------
_LAYOUTS = {("r", "g", "b", "kappa"): "color_kappa", ("r", "g", "b", "opacity"): "color_opacity",
            ("q_r", "q_g", "q_b", "kappa"): "emission"}


def read_csv(path, *, knots: int = 64, value_range=None, unit_distance: float = 1.0,
             emission_scale: float = 1.0) -> TransferFunction:
    """A [`TransferFunction`][dvr.model.transfer.TransferFunction] from CSV control points (module docstring), baked to
    ``knots`` uniform knots: emission rows by [`TransferFunction.from_control_points`][dvr.model.transfer.TransferFunction.from_control_points];
    colour rows by interpolating the colour and κ (or α, as ParaView does) linearly to the
    knots and then setting ``q = emission_scale·c·κ`` there."""
    f = "read_csv"
    _, text = read_text_file(f, path, "CSV file")
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if len(rows) < 3:
        raise bad(f, "path", str(path), "a header row and at least 2 control points")
    head = tuple(c.strip().lower() for c in rows[0])
    layout = _LAYOUTS.get(head[1:]) if len(head) == 5 and head[0] in ("s", "value") else None
    if layout is None:
        valid = "; ".join(",".join(("s",) + k) for k in _LAYOUTS)
        raise bad(f, "header", ",".join(rows[0]), f"one of: {valid} (or 'value' for 's')")
    try:
        a = np.array([[float(c) for c in r] for r in rows[1:]], dtype=np.float64)
    except ValueError:
        raise bad(f, "path", str(path), "numbers in every row below the header") from None
    if a.ndim != 2 or a.shape[1] != 5 or not np.all(np.isfinite(a)):
        raise bad(f, "path", str(path), "5 finite numbers per row")
    for col in range(1, 5):  # colours, emission, κ and opacity are never negative
        if np.any(a[:, col] < 0):
            raise bad(f, head[col], a[:, col], f"values >= 0 in column {head[col]!r} of "
                                               f"{str(path)!r} (row {int(np.argmin(a[:, col])) + 2})")
    s = a[:, 0]
    if head[0] == "value":
        if value_range is None:
            raise bad(f, "value_range", None, "(lo, hi): the CSV has raw 'value' positions")
        lo, hi = map(float, value_range)
        if not hi > lo:
            raise bad(f, "value_range", value_range, "(lo, hi) with hi > lo")
        s = np.clip((s - lo) / (hi - lo), 0.0, 1.0)
    if layout == "emission":
        return TransferFunction.from_control_points(s, a[:, 1:4], a[:, 4], knots=knots)
    if layout == "color_opacity" and (np.any(a[:, 4] < 0) or np.any(a[:, 4] > 1)):
        raise bad(f, "opacity", a[:, 4], "opacities within [0, 1]")
    if np.any(np.diff(s) <= 0) or s.min() < 0 or s.max() > 1:
        raise bad(f, "s", s, "strictly increasing positions within [0, 1]")
    knots = check_knots(f, "knots", knots)
    # colour and κ (or α) are interpolated separately, as ParaView interpolates colour and
    # opacity; then q = scale·c·κ at each knot
    sk = np.linspace(0.0, 1.0, knots)
    c = np.stack([np.interp(sk, s, a[:, 1 + ch]) for ch in range(3)], axis=1)
    v = np.interp(sk, s, a[:, 4])
    k = v if layout == "color_kappa" else opacity_to_kappa(v, unit_distance)
    return TransferFunction(emission_scale * c * k[:, None], k)


def write_csv(path, tf: TransferFunction, *, columns: str = "emission",
              unit_distance: float = 1.0, emission_scale: float = 1.0) -> None:
    """Write one row per knot: ``columns="emission"`` → ``s,q_r,q_g,q_b,kappa`` (lossless);
    ``"opacity"`` → ``s,r,g,b,opacity`` (ParaView-style, as [`to_paraview`][dvr.io.presets.to_paraview]);
    ``"kappa"`` → ``s,r,g,b,kappa``. The colour columns are ``q/(emission_scale·κ)``;
    a CSV does not record the scale, so read it back with the same ``emission_scale``."""
    f = "write_csv"
    if columns not in ("emission", "opacity", "kappa"):
        raise bad(f, "columns", columns, "'emission', 'opacity' or 'kappa'")
    s = tf.positions
    if columns == "emission":
        head, body = "s,q_r,q_g,q_b,kappa", np.column_stack([s, tf.emission, tf.absorption])
    else:
        if not (np.isfinite(emission_scale) and emission_scale > 0):
            raise bad(f, "emission_scale", emission_scale, "a number > 0")
        c = _colors_of(tf, float(emission_scale))
        if columns == "opacity":
            head = "s,r,g,b,opacity"
            body = np.column_stack([s, c, kappa_to_opacity(tf.absorption, unit_distance)])
        else:
            head, body = "s,r,g,b,kappa", np.column_stack([s, c, tf.absorption])
    text = head + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in body) + "\n"
    atomic_write_bytes(path, text.encode())
