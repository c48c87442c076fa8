"""3D Slicer volume properties: ``.vp`` files and ``presets.xml`` presets, read and written.

**The ``.vp`` format** (Slicer's ``vtkMRMLVolumePropertyStorageNode``): nine text lines,

1. interpolation type (0 nearest, 1 linear), 2. shade flag (0/1), 3. diffuse, 4. ambient,
5. specular, 6. specular power — (Slicer's reader and writer take diffuse *before*
   ambient),
7. the scalar opacity function ``N x_0 α_0 x_1 α_1 …``,
8. the gradient opacity function ``N g_0 γ_0 g_1 γ_1 …``,
9. the colour transfer function ``N x_0 r_0 g_0 b_0 …``,

each function written as the count N of the numbers that follow, then the numbers
(``vtkMRMLVolumePropertyNode::DataToString``); the points are linear in between (midpoint
0.5, sharpness 0) and clamped beyond the ends, the colours interpolated in RGB (Slicer
stores no colour space). A ``presets.xml`` (Slicer's
``Modules/Loadable/VolumeRendering/Resources/presets.xml``) holds the same strings as
attributes of ``<VolumeProperty name=… scalarOpacity=… gradientOpacity=… colorTransfer=…>``.
``dvr/io/data/slicer_presets.xml`` ships CT-AAA, CT-Bone and MR-Default copied unchanged
from Slicer's file; [`read_slicer_preset`][dvr.io.slicer.read_slicer_preset] reads a name from it, a ``.vp`` or a preset
of any such XML file.

**Units.** x is the raw data value (Slicer does not rescale a preset to the data range;
its *Shift* slider moves all points). The opacity α is per unit distance u as in
ParaView (``κ = −ln(1 − α)/u``, [`dvr.io.presets`][dvr.io.presets]); Slicer leaves the
``vtkVolumeProperty``'s ScalarOpacityUnitDistance at VTK's default 1 world unit (1 mm)
and a ``.vp`` does not store it, so u = `SLICER_UNIT_DISTANCE` = 1 here. Gradient
opacity γ(g) (g the gradient magnitude, data units per mm) multiplies the opacity in
Slicer; dvr's 1D transfer function does not use it: it is read and returned alongside
([`SlicerProperty.gradient`][dvr.io.slicer.SlicerProperty.gradient]), and a written ``.vp`` has the constant γ = 1
(``4 0 1 255 1``, as Slicer's presets). Written ``.vp`` files have shade 0 (dvr's
emission–absorption has no lighting) and VTK's default material (diffuse 0.7, ambient 0,
specular 0.2, power 10, unused without shading); numbers are written with Python's
``repr`` (every float64 exactly; Slicer reads them with ``atof``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import bad
from ..model import TransferFunction
from .files import atomic_write_bytes, read_text_file
from .presets import ALPHA_FLOOR, bake_points, export_colors

__all__ = ["SlicerProperty", "SLICER_UNIT_DISTANCE", "SLICER_PRESETS", "read_vp", "parse_vp",
           "read_slicer_preset", "slicer_preset_names", "to_slicer", "write_vp"]

#: Slicer's ScalarOpacityUnitDistance: VTK's default, 1 world unit (mm); a .vp has none
SLICER_UNIT_DISTANCE = 1.0
#: the presets shipped with dvr (CT-AAA, CT-Bone, MR-Default, from Slicer's presets.xml)
SLICER_PRESETS = Path(__file__).with_name("data") / "slicer_presets.xml"
#: a constant gradient opacity γ = 1 (what a written .vp carries)
GRADIENT_ONE = np.array([[0.0, 1.0], [255.0, 1.0]])


@dataclass(frozen=True)
class SlicerProperty:
    """One Slicer volume property: ``scalar_opacity`` (N, 2) rows ``(x, α)``,
    ``gradient_opacity`` (M, 2) rows ``(g, γ)``, ``color`` (K, 4) rows ``(x, r, g, b)``
    (x raw data values, increasing), the lighting numbers and a ``name``."""

    scalar_opacity: np.ndarray
    gradient_opacity: np.ndarray
    color: np.ndarray
    interpolation: int = 1
    shade: int = 0
    diffuse: float = 0.7
    ambient: float = 0.0
    specular: float = 0.2
    specular_power: float = 10.0
    name: str = ""

    @property
    def gradient(self) -> tuple[np.ndarray, np.ndarray]:
        """The gradient opacity γ(g) as ``(g, γ)`` arrays (piecewise linear, clamped)."""
        return self.gradient_opacity[:, 0].copy(), self.gradient_opacity[:, 1].copy()

    def transfer_function(self, *, knots: int = 256, value_range=None,
                          unit_distance: float = SLICER_UNIT_DISTANCE) -> TransferFunction:
        """The emission–absorption TF on ``knots`` knots: knot s_k is read at the raw value
        ``lo + s_k·(hi − lo)`` of ``value_range`` (default the colour points' x range),
        ``κ = −ln(1 − α)/u``, ``q = c·κ`` ([`dvr.io.presets.bake_points`][dvr.io.presets.bake_points]); the
        gradient opacity is not part of it ([`gradient`][dvr.io.slicer.SlicerProperty.gradient])."""
        return bake_points(self.color, self.scalar_opacity, color_space="RGB", knots=knots,
                           value_range=value_range, unit_distance=unit_distance,
                           func="SlicerProperty.transfer_function")

    def to_vp(self) -> str:
        """The ``.vp`` text (module docstring), nine lines."""
        def fn(rows):
            flat = np.asarray(rows, dtype=np.float64).ravel()
            return " ".join([str(flat.size)] + [repr(float(v)) for v in flat])

        lines = [str(int(self.interpolation)), str(int(self.shade)), repr(float(self.diffuse)),
                 repr(float(self.ambient)), repr(float(self.specular)),
                 repr(float(self.specular_power)), fn(self.scalar_opacity),
                 fn(self.gradient_opacity), fn(self.color)]
        return "\n".join(lines) + "\n"


def _function(func: str, where: str, text: str, width: int) -> np.ndarray:
    """``N v_1 … v_N`` as an (N/width, width) array with increasing first column."""
    tok = str(text).split()
    try:
        n = int(tok[0]) if tok else -1
        vals = np.array([float(t) for t in tok[1:]], dtype=np.float64)
    except ValueError:
        raise bad(func, where, text, f"'N' then N numbers ({width} per point)") from None
    if n != vals.size or n < width or n % width or not np.all(np.isfinite(vals)):
        raise bad(func, where, text, f"'N' then N finite numbers, N a multiple of {width} "
                                     f"(here N = {tok[0] if tok else 'missing'} and "
                                     f"{vals.size} numbers follow)")
    rows = vals.reshape(-1, width)
    if np.any(np.diff(rows[:, 0]) < 0):
        raise bad(func, where, text, "points in increasing x order")
    return rows


def _check_rows(func, prop: SlicerProperty) -> SlicerProperty:
    a = prop.scalar_opacity[:, 1]
    if np.any(a < 0) or np.any(a > 1):
        raise bad(func, "scalarOpacity", prop.scalar_opacity, "opacities within [0, 1]")
    if np.any(prop.color[:, 1:] < 0) or np.any(prop.color[:, 1:] > 1):
        raise bad(func, "colorTransfer", prop.color, "colours within [0, 1]")
    return prop


def parse_vp(text: str, *, name: str = "", func: str = "parse_vp") -> SlicerProperty:
    """A [`SlicerProperty`][dvr.io.slicer.SlicerProperty] from the text of a ``.vp`` file (module docstring)."""
    lines = str(text).splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if len(lines) != 9:
        raise bad(func, "text", f"{len(lines)} lines", "the 9 lines of a Slicer .vp file "
                  "(interpolation, shade, diffuse, ambient, specular, specular power, "
                  "scalar opacity, gradient opacity, colour transfer)")
    heads = ("interpolation", "shade", "diffuse", "ambient", "specular", "specular power")
    nums = []
    for i, (key, line) in enumerate(zip(heads, lines[:6])):
        try:
            v = int(line) if i < 2 else float(line)
        except ValueError:
            raise bad(func, f"line {i + 1} ({key})", line,
                      "an integer" if i < 2 else "a number") from None
        if i >= 2 and not np.isfinite(v):
            raise bad(func, f"line {i + 1} ({key})", line, "a finite number")
        nums.append(v)
    prop = SlicerProperty(_function(func, "line 7 (scalar opacity)", lines[6], 2),
                          _function(func, "line 8 (gradient opacity)", lines[7], 2),
                          _function(func, "line 9 (colour transfer)", lines[8], 4),
                          *nums, name=name)
    return _check_rows(func, prop)


def read_vp(path) -> SlicerProperty:
    """Read a Slicer ``.vp`` file (module docstring); its name is the file's stem."""
    p, text = read_text_file("read_vp", path, ".vp file")
    return parse_vp(text, name=p.stem, func="read_vp")


def _xml_presets(func: str, path: Path) -> list:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise bad(func, "name_or_file", str(path), f"a valid XML file ({e})") from None
    return [e for e in root.iter("VolumeProperty")]


def _from_xml(func: str, el) -> SlicerProperty:
    a = el.attrib
    name = a.get("name", "")
    missing = [k for k in ("scalarOpacity", "gradientOpacity", "colorTransfer") if k not in a]
    if missing:
        raise bad(func, f"VolumeProperty {name!r}", sorted(a), f"attributes {missing} too")

    def num(key, default, kind=float):
        try:
            v = kind(a.get(key, default))
        except ValueError:
            raise bad(func, f"{name}.{key}", a.get(key), f"{'an integer' if kind is int else 'a number'}") from None
        return v

    prop = SlicerProperty(_function(func, f"{name}.scalarOpacity", a["scalarOpacity"], 2),
                          _function(func, f"{name}.gradientOpacity", a["gradientOpacity"], 2),
                          _function(func, f"{name}.colorTransfer", a["colorTransfer"], 4),
                          num("interpolation", 1, int), num("shade", 0, int),
                          num("diffuse", 0.7), num("ambient", 0.0), num("specular", 0.2),
                          num("specularPower", 10.0), name=name)
    return _check_rows(func, prop)


def slicer_preset_names(presets=None) -> list[str]:
    """The preset names of a ``presets.xml``-like file (default the shipped one)."""
    p = SLICER_PRESETS if presets is None else Path(presets)
    return [e.attrib.get("name", "") for e in _xml_presets("slicer_preset_names", p)]


def read_slicer_preset(name_or_file, *, name: str | None = None) -> SlicerProperty:
    """A Slicer volume property: ``name_or_file`` is a ``.vp`` file, a ``presets.xml``-like
    file (``name`` picks a preset, default the first) or the name of a preset shipped in
    `SLICER_PRESETS` (``"CT-AAA"``, ``"CT-Bone"``, ``"MR-Default"``).
    ``.transfer_function(value_range=…)`` of the result is the dvr TF, ``.gradient`` its
    gradient opacity."""
    f = "read_slicer_preset"
    p = Path(str(name_or_file))
    if p.suffix.lower() == ".vp":
        return read_vp(p)
    if p.suffix.lower() == ".xml":
        if not p.is_file():
            raise bad(f, "name_or_file", str(name_or_file), "an existing presets XML file",
                      FileNotFoundError)
        els = _xml_presets(f, p)
    else:
        els = _xml_presets(f, SLICER_PRESETS)
        if name is not None:
            raise bad(f, "name", name, "None when name_or_file is a preset name")
        name = str(name_or_file)
    if not els:
        raise bad(f, "name_or_file", str(name_or_file), "a file with <VolumeProperty> presets")
    names = [e.attrib.get("name", "") for e in els]
    if name is None:
        return _from_xml(f, els[0])
    if name not in names:
        valid = f"one of the presets {names}"
        if p.suffix.lower() != ".xml":
            valid += ", a .vp file or a presets .xml file"
        raise bad(f, "name" if p.suffix.lower() == ".xml" else "name_or_file", name, valid)
    return _from_xml(f, els[names.index(name)])


def to_slicer(tf: TransferFunction, *, value_range=(0.0, 1.0), name: str = "dvr",
              unit_distance: float = SLICER_UNIT_DISTANCE, emission_scale=1.0, visible=None,
              alpha_floor: float = ALPHA_FLOOR) -> tuple[SlicerProperty, list]:
    """The [`SlicerProperty`][dvr.io.slicer.SlicerProperty] of ``tf`` (one opacity and one colour point per knot, at
    the raw values ``lo + s_k·(hi − lo)`` of ``value_range``; colours and opacities per
    ``unit_distance`` by [`dvr.io.presets.export_colors`][dvr.io.presets.export_colors], constant gradient opacity
    1, shade 0) and the list of [`dvr.io.presets.Loss`][dvr.io.presets.Loss] (what it cannot carry)."""
    f = "to_slicer"
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    try:
        vr = np.asarray(value_range, dtype=np.float64)
    except (TypeError, ValueError):
        vr = None
    if vr is None or vr.shape != (2,) or not np.all(np.isfinite(vr)) or not vr[1] > vr[0]:
        raise bad(f, "value_range", value_range, "(lo, hi) raw data values with hi > lo")
    ex = export_colors(tf, unit_distance=unit_distance, emission_scale=emission_scale,
                       visible=visible, alpha_floor=alpha_floor, value_range=vr, func=f)
    x = vr[0] + tf.positions * (vr[1] - vr[0])
    prop = SlicerProperty(np.column_stack([x, ex.alpha]), GRADIENT_ONE.copy(),
                          np.column_stack([x, ex.color]), name=str(name))
    return prop, ex.losses


def write_vp(path, tf, **kw) -> list:
    """Write a ``.vp`` file atomically: ``tf`` a [`SlicerProperty`][dvr.io.slicer.SlicerProperty] (written as it is,
    no options) or a [`TransferFunction`][dvr.model.transfer.TransferFunction] (converted by [`to_slicer`][dvr.io.slicer.to_slicer] with the
    options ``kw``). Returns the list of [`dvr.io.presets.Loss`][dvr.io.presets.Loss] (empty for a
    property)."""
    if isinstance(tf, SlicerProperty):
        if kw:
            raise bad("write_vp", sorted(kw)[0], kw[sorted(kw)[0]],
                      "no options when writing a SlicerProperty as it is")
        prop, losses = tf, []
    else:
        prop, losses = to_slicer(tf, **kw)
    atomic_write_bytes(path, prop.to_vp().encode())
    return losses
