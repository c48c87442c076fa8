"""ParaView files for tests and the tutorial's figures: a state file (``.pvsm``) made from
the fixture ``tests/io/data/volume_view.pvsm`` (a ParaView 5.11 state: one render view, one
volume representation) with the camera, view size, background, colour map, opacity
function and unit distance replaced; camera files through
:func:`dvr.io.write_paraview_camera`."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

FIXTURE = Path(__file__).resolve().parents[1] / "io" / "data" / "volume_view.pvsm"
#: ParaView's ColorSpace enumeration
SPACE_CODES = {"RGB": 0, "HSV": 1, "Lab": 2, "Diverging": 3, "Step": 5}


def _set(proxy, name, values):
    prop = next(p for p in proxy.iter("Property") if p.get("name") == name)
    for el in list(prop.findall("Element")):
        prop.remove(el)
    for i, v in enumerate(values):
        ET.SubElement(prop, "Element", index=str(i), value=repr(float(v)) if not isinstance(v, str) else v)
    prop.set("number_of_elements", str(len(values)))


def write_state(path, camera, *, rgb_points, opacity_points, color_space: str, unit_distance: float,
                background, volume_file) -> Path:
    """A ``.pvsm`` showing ``volume_file`` from ``camera`` (a :class:`dvr.Camera`, its size
    the ``ViewSize``) with the given colour map (flat ``[x, r, g, b, …]`` in raw values),
    opacity function (flat ``[x, α, midpoint, sharpness, …]``), ``ColorSpace`` name,
    ``ScalarOpacityUnitDistance`` and background; the sample distance is left automatic
    and the orientation axes hidden."""
    tree = ET.parse(FIXTURE)
    px = {p.get("id"): p for p in tree.getroot().iter("Proxy") if p.get("group")}
    view, lut, pwf, rep, src = px["4242"], px["6000"], px["7000"], px["5000"], px["3000"]
    _set(view, "CameraPosition", camera.eye)
    _set(view, "CameraFocalPoint", camera.target)
    _set(view, "CameraViewUp", camera.up)
    _set(view, "CenterOfRotation", camera.target)
    ortho = camera.projection == "orthographic"
    _set(view, "CameraParallelProjection", ["1" if ortho else "0"])
    _set(view, "CameraViewAngle", [camera.fov])
    _set(view, "CameraParallelScale", [0.5 * camera.height])
    _set(view, "ViewSize", [str(camera.width), str(camera.height_px)])
    _set(view, "Background", background)
    _set(view, "OrientationAxesVisibility", ["0"])
    _set(lut, "RGBPoints", rgb_points)
    _set(lut, "ColorSpace", [str(SPACE_CODES[color_space])])
    _set(pwf, "Points", opacity_points)
    _set(rep, "ScalarOpacityUnitDistance", [unit_distance])
    _set(src, "FileName", [str(volume_file)])
    tree.write(path)
    return Path(path)
