"""Cameras, background and transfer function from ParaView state (``.pvsm``) and camera
(``.pvcc``) files.

Both are XML written by ParaView's server manager: proxies
``<Proxy group="…" type="…" id="N">`` holding properties
``<Property name="CameraPosition" …><Element index="0" value="…"/>…</Property>``, a property
that refers to another proxy holding ``<Proxy value="N"/>``.

- [`read_paraview_state`][dvr.io.paraview_state.read_paraview_state] reads a ``.pvsm``: every render view (``group="views"``,
  ``type="RenderView"``) gives a [`ParaViewCamera`][dvr.io.paraview_state.ParaViewCamera] (``CameraPosition``,
  ``CameraFocalPoint``, ``CameraViewUp``, ``CameraViewAngle``, ``CameraParallelProjection``,
  ``CameraParallelScale``, ``ViewSize``); the first view's ``Background`` and its visible
  representation shown as ``Volume`` give the ``ScalarOpacityUnitDistance``, the sample
  distance where the state has one (``SampleDistance`` with ``AutoAdjustSampleDistances``
  off), the colour lookup table's ``RGBPoints`` and ``ColorSpace`` and the opacity
  function's ``Points`` and ``ScalarRangeInitialized``;
- [`read_paraview_camera`][dvr.io.paraview_state.read_paraview_camera] reads a ``.pvcc`` (``<PVCameraConfiguration>`` holding one
  ``RenderView`` proxy with the same ``Camera*`` properties); [`write_paraview_camera`][dvr.io.paraview_state.write_paraview_camera]
  writes a [`dvr.Camera`][dvr.model.camera.Camera] as one (ParaView: *Adjust Camera ▸ Load*), so a view dvr
  rendered can be reproduced in ParaView.

**Cameras.** ParaView's camera is VTK's: ``CameraViewAngle`` is the vertical field of view
in degrees (dvr's ``fov``), ``CameraParallelScale`` half the height of the view in world
units (dvr's orthographic ``height = 2·ParallelScale``), ``ViewSize`` = [width, height] in
pixels. [`ParaViewCamera.to_camera`][dvr.io.paraview_state.ParaViewCamera.to_camera] makes the [`dvr.Camera`][dvr.model.camera.Camera].

**Transfer function.** [`ParaViewState.preset`][dvr.io.paraview_state.ParaViewState.preset] is the state's lookup table and opacity
function as a ParaView preset (``RGBPoints``, ``Points``, ``ColorSpace``) with
``dvrUnitDistance`` = ``ScalarOpacityUnitDistance``, which
[`dvr.io.presets.from_paraview`][dvr.io.presets.from_paraview] bakes (κ = −ln(1 − α)/u, q = c·κ). The value range is
the lookup table's ``[x_0, x_last]`` of ``RGBPoints``; an opacity function whose
``ScalarRangeInitialized`` is 0 has not been fitted to the data yet and is rescaled from
its own range onto it, as ParaView does when it first shows the volume.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import bad
from ..model import Camera, TransferFunction

__all__ = ["ParaViewCamera", "ParaViewState", "read_paraview_state", "read_paraview_camera",
           "write_paraview_camera",
           "scene_doc_from_paraview", "DEFAULT_STEP",
           "COLOR_SPACES"]

#: ParaView's ``ColorSpace`` enumeration (vtkColorTransferFunction) → preset names
COLOR_SPACES = {0: "RGB", 1: "HSV", 2: "Lab", 3: "Diverging", 5: "Step"}
_SPACE_NAMES = {"rgb": "RGB", "hsv": "HSV", "lab": "Lab", "cielab": "Lab", "diverging": "Diverging",
                "step": "Step"}


@dataclass(frozen=True)
class ParaViewCamera:
    """A ParaView (VTK) camera; lengths in world units, angles in degrees.

    Attributes:
        position, focal_point, view_up: ``(3,)`` tuples.
        view_angle: vertical field of view (degrees).
        parallel_projection: orthographic when True.
        parallel_scale: half the view height (world units; orthographic).
        view_size: ``(width, height)`` in pixels, or None (a ``.pvcc`` has none).
    """

    position: tuple
    focal_point: tuple
    view_up: tuple
    view_angle: float = 30.0
    parallel_projection: bool = False
    parallel_scale: float = 1.0
    view_size: tuple | None = None

    def to_camera(self, width: int, height: int) -> Camera:
        """The [`dvr.Camera`][dvr.model.camera.Camera] of this view at ``width × height`` pixels: eye =
        position, target = focal point, up = view up, pinhole ``fov = view_angle`` or
        orthographic ``height = 2·parallel_scale``."""
        if self.parallel_projection:
            proj = {"projection": "orthographic", "height": 2.0 * float(self.parallel_scale)}
        else:
            proj = {"projection": "pinhole", "fov": float(self.view_angle)}
        return Camera(tuple(self.position), tuple(self.focal_point), tuple(self.view_up),
                      width=int(width), height_px=int(height), **proj)

    def scene_table(self) -> dict:
        """The ``[[camera]]`` table of a dvr scene for this view."""
        t = {"eye": [float(v) for v in self.position], "target": [float(v) for v in self.focal_point],
             "up": [float(v) for v in self.view_up]}
        if self.parallel_projection:
            t.update(projection="orthographic", height=2.0 * float(self.parallel_scale))
        else:
            t.update(projection="pinhole", fov=float(self.view_angle))
        return t


@dataclass(frozen=True)
class ParaViewState:
    """What a dvr scene needs from a ParaView state (module docstring).

    Attributes:
        cameras: one [`ParaViewCamera`][dvr.io.paraview_state.ParaViewCamera] per render view, in file order.
        background: ``(3,)`` RGB of the first view's ``Background`` in [0, 1].
        rgb_points: flat ``[x, r, g, b, …]`` of the lookup table (raw data values x).
        color_space: preset colour-space name (``"RGB"``, ``"HSV"``, ``"Lab"``,
            ``"Diverging"``, ``"Step"``).
        opacity_points: flat ``[x, α, midpoint, sharpness, …]`` of the opacity function
            (already rescaled onto the lookup table's range when its range was not
            initialised), or None (ParaView's default ramp).
        unit_distance: ``ScalarOpacityUnitDistance`` (world units).
        sample_distance: the representation's fixed sample distance (world units), or
            None when it has none or adjusts it automatically.
        path: the file read.
        orientation_axes: whether the first view shows the orientation axes
            (``OrientationAxesVisibility``, on by default): an overlay in its screenshots.
    """

    cameras: list
    background: tuple
    rgb_points: list
    color_space: str
    opacity_points: list | None
    unit_distance: float
    sample_distance: float | None
    path: Path
    orientation_axes: bool = False

    @property
    def value_range(self) -> tuple:
        """``(x_0, x_last)`` of the lookup table: the raw values mapped to s = 0 and 1."""
        return float(self.rgb_points[0]), float(self.rgb_points[-4])

    def preset(self) -> dict:
        """The lookup table and opacity function as a ParaView preset dict (for
        [`dvr.io.presets.from_paraview`][dvr.io.presets.from_paraview]), with ``dvrUnitDistance``."""
        p = {"Name": self.path.stem, "ColorSpace": self.color_space,
             "RGBPoints": list(self.rgb_points), "dvrUnitDistance": float(self.unit_distance)}
        if self.opacity_points is not None:
            p["Points"] = list(self.opacity_points)
        return p

    def transfer(self, knots: int = 64) -> TransferFunction:
        """The state's transfer function baked to ``knots`` uniform knots over the lookup
        table's range ([`dvr.io.presets.from_paraview`][dvr.io.presets.from_paraview])."""
        from .presets import from_paraview

        return from_paraview(self.preset(), knots=knots)


# ---------------------------------------------------------------------------------------
# XML
# ---------------------------------------------------------------------------------------
def _parse(func: str, path, root_tags) -> tuple[Path, ET.Element]:
    p = Path(path)
    if not p.is_file():
        raise bad(func, "path", str(path), "an existing ParaView file", FileNotFoundError)
    try:
        root = ET.parse(p).getroot()
    except (ET.ParseError, UnicodeDecodeError) as e:
        raise bad(func, "path", str(path), f"a ParaView XML file (not well-formed: {e})") from None
    if root.tag not in root_tags:
        raise bad(func, "path", str(path), f"a ParaView file whose root element is "
                                           f"{' or '.join(f'<{t}>' for t in root_tags)} (found <{root.tag}>)")
    return p, root


class _Proxy:
    """The properties of one ``<Proxy>`` element, with messages naming the file."""

    def __init__(self, func, path, el):
        self.func, self.path, self.el = func, path, el
        self.group, self.type, self.id = el.get("group"), el.get("type"), el.get("id")
        self.props = {pr.get("name"): pr for pr in el.findall("Property")}

    def where(self, name):
        return f"{self.path.name}: <Proxy group={self.group!r} type={self.type!r} id={self.id!r}> {name}"

    def has(self, name) -> bool:
        return name in self.props and self.props[name].find("Element") is not None

    def values(self, name, n=None, required=True):
        pr = self.props.get(name)
        if pr is None or pr.find("Element") is None:
            if required:
                raise bad(self.func, "path", str(self.path), f"a state whose {self.where('')}has the "
                                                             f"property {name!r}")
            return None
        els = sorted(pr.findall("Element"), key=lambda e: int(e.get("index", 0)))
        return [e.get("value") for e in els] if n is None or len(els) == n or n < 0 else self._count(name, n, els)

    def _count(self, name, n, els):
        raise bad(self.func, "path", str(self.path), f"{self.where(name)} with {n} elements "
                                                     f"(found {len(els)})")

    def floats(self, name, n=None, required=True):
        v = self.values(name, n, required)
        if v is None:
            return None
        try:
            a = [float(x) for x in v]
        except (TypeError, ValueError):
            raise bad(self.func, "path", str(self.path), f"numbers in {self.where(name)} (found {v[:8]})") from None
        if not all(np.isfinite(a)):
            raise bad(self.func, "path", str(self.path), f"finite numbers in {self.where(name)} (found {a[:8]})")
        return a

    def scalar(self, name, default=None):
        v = self.floats(name, 1, required=default is None)
        return default if v is None else v[0]

    def refs(self, name) -> list:
        pr = self.props.get(name)
        return [] if pr is None else [x.get("value") for x in pr.findall("Proxy") if x.get("value")]

    def enum_text(self, name):
        """The value of an enumeration property as its text (``<Domain>``'s ``<Entry>``)."""
        v = self.values(name, 1, required=False)
        if v is None:
            return None
        pr = self.props[name]
        for e in pr.iter("Entry"):
            if e.get("value") == v[0]:
                return e.get("text")
        return v[0]


def _camera(px: _Proxy, size=True) -> ParaViewCamera:
    pos, fp, up = (tuple(px.floats(n, 3)) for n in ("CameraPosition", "CameraFocalPoint", "CameraViewUp"))
    angle = px.scalar("CameraViewAngle", 30.0)
    par = bool(px.scalar("CameraParallelProjection", 0.0))
    scale = px.scalar("CameraParallelScale", 1.0)
    vs = None
    if size:
        s = px.floats("ViewSize", 2)
        if not all(v >= 1 and float(v).is_integer() for v in s):
            raise bad(px.func, "path", str(px.path), f"{px.where('ViewSize')} of two whole pixel counts >= 1 "
                                                     f"(found {s})")
        vs = (int(s[0]), int(s[1]))
    if not 0 < angle < 180:
        raise bad(px.func, "path", str(px.path), f"{px.where('CameraViewAngle')} in (0, 180) degrees "
                                                 f"(found {angle})")
    if par and not scale > 0:
        raise bad(px.func, "path", str(px.path), f"{px.where('CameraParallelScale')} > 0 (found {scale})")
    cam = ParaViewCamera(pos, fp, up, float(angle), par, float(scale), vs)
    try:
        cam.to_camera(*(vs or (2, 2)))
    except ValueError as e:
        raise bad(px.func, "path", str(px.path), f"a valid camera in {px.where('')}({e})") from None
    return cam


def read_paraview_camera(path) -> ParaViewCamera:
    """The camera of a ParaView camera file ``.pvcc`` (``<PVCameraConfiguration>`` with a
    ``<Proxy group="views" type="RenderView">``); ``view_size`` None."""
    f = "read_paraview_camera"
    p, root = _parse(f, path, ("PVCameraConfiguration",))
    views = [el for el in root.iter("Proxy") if el.get("group") == "views"]
    if len(views) != 1:
        raise bad(f, "path", str(path), f"a camera file with one <Proxy group=\"views\"> (found {len(views)})")
    return _camera(_Proxy(f, p, views[0]), size=False)


def write_paraview_camera(path, camera: Camera) -> None:
    """Write ``camera`` (a [`dvr.Camera`][dvr.model.camera.Camera]) as a ParaView camera file ``.pvcc``:
    ``CameraPosition`` = eye, ``CameraFocalPoint`` = target, ``CameraViewUp`` = up,
    ``CameraViewAngle`` = fov (pinhole) and ``CameraParallelProjection``/
    ``CameraParallelScale`` = height/2 (orthographic); written atomically.
    [`read_paraview_camera`][dvr.io.paraview_state.read_paraview_camera] reads it back to the same camera."""
    from .files import atomic_write_bytes

    f = "write_paraview_camera"
    if not isinstance(camera, Camera):
        raise bad(f, "camera", camera, "a dvr.Camera")
    ortho = camera.projection == "orthographic"
    props = [("CameraPosition", camera.eye), ("CameraFocalPoint", camera.target),
             ("CameraViewUp", camera.up), ("CenterOfRotation", camera.target),
             ("CameraViewAngle", [camera.fov if not ortho else 30.0]),
             ("CameraParallelScale", [0.5 * camera.height if ortho else 1.0]),
             ("CameraParallelProjection", [1 if ortho else 0])]
    lines = ['<?xml version="1.0"?>',
             '<PVCameraConfiguration description="ParaView camera configuration" version="1.0">',
             '  <Proxy group="views" type="RenderView" id="4242" servers="21">']
    for name, vals in props:
        vals = [float(v) for v in vals]
        lines.append(f'    <Property name="{name}" id="4242.{name}" number_of_elements="{len(vals)}">')
        for i, v in enumerate(vals):
            txt = str(int(v)) if name == "CameraParallelProjection" else repr(v)
            lines.append(f'      <Element index="{i}" value="{txt}"/>')
        lines.append("    </Property>")
    lines += ["  </Proxy>", "</PVCameraConfiguration>", ""]
    atomic_write_bytes(path, "\n".join(lines).encode())


def read_paraview_state(path) -> ParaViewState:
    """Read a ParaView state file ``.pvsm`` (module docstring). Every problem is a
    ``ValueError`` naming the file, the proxy and the property (``FileNotFoundError`` for a
    missing file)."""
    f = "read_paraview_state"
    p, root = _parse(f, path, ("ParaView", "ServerManagerState"))
    proxies = {el.get("id"): _Proxy(f, p, el) for el in root.iter("Proxy") if el.get("group")}
    views = [px for px in proxies.values() if px.group == "views" and px.type == "RenderView"]
    if not views:
        raise bad(f, "path", str(path), "a state with a render view (<Proxy group=\"views\" "
                                        "type=\"RenderView\">); found none")
    cams = [_camera(v) for v in views]
    v0 = views[0]
    bg = v0.floats("Background", 3, required=False) or [0.32, 0.34, 0.43]  # ParaView's default
    if v0.scalar("UseColorPaletteForBackground", 0.0):
        warnings.warn(f"{f}(): {p.name}: the view takes its background from the colour palette "
                      f"(UseColorPaletteForBackground = 1); using its Background property {bg}: "
                      "check [render] background against the screenshot", stacklevel=2)
    rep = _volume_representation(f, p, v0, proxies)
    u = rep.scalar("ScalarOpacityUnitDistance", 1.0)
    if not u > 0:
        raise bad(f, "path", str(path), f"{rep.where('ScalarOpacityUnitDistance')} > 0 (found {u})")
    sd = None
    if rep.has("SampleDistance") and not rep.scalar("AutoAdjustSampleDistances", 1.0):
        sd = rep.scalar("SampleDistance")
        if not sd > 0:
            raise bad(f, "path", str(path), f"{rep.where('SampleDistance')} > 0 (found {sd})")
    lut = _ref(f, p, rep, "LookupTable", proxies)
    rgb = lut.floats("RGBPoints")
    if len(rgb) < 8 or len(rgb) % 4 or not rgb[-4] > rgb[0]:
        raise bad(f, "path", str(path), f"{lut.where('RGBPoints')} of at least two points x, r, g, b "
                                        f"spanning a range of x (found {rgb[:12]})")
    space_text = lut.enum_text("ColorSpace") or "RGB"
    space = COLOR_SPACES.get(int(space_text)) if space_text.isdigit() else \
        _SPACE_NAMES.get(space_text.replace(" ", "").lower())
    if space is None:
        raise bad(f, "path", str(path), f"{lut.where('ColorSpace')} one of RGB, HSV, Lab, Diverging, "
                                        f"Step (found {space_text!r})")
    ofun_id = (rep.refs("ScalarOpacityFunction") or lut.refs("ScalarOpacityFunction") or [None])[0]
    opac = None
    if ofun_id is not None:
        if ofun_id not in proxies:
            raise bad(f, "path", str(path), f"the opacity function proxy id {ofun_id} that "
                                            f"{rep.where('ScalarOpacityFunction')} refers to (missing)")
        of = proxies[ofun_id]
        pts = of.floats("Points", required=False)
        if pts is not None:
            if len(pts) < 8 or len(pts) % 4:
                raise bad(f, "path", str(path), f"{of.where('Points')} of at least two points x, alpha, "
                                                f"midpoint, sharpness (found {pts[:12]})")
            if not of.scalar("ScalarRangeInitialized", 1.0):
                opac = _rescaled(pts, rgb[0], rgb[-4])
            else:
                opac = pts
    axes = bool(v0.scalar("OrientationAxesVisibility", 1.0))
    return ParaViewState(cams, tuple(float(x) for x in bg), rgb, space, opac, float(u),
                         None if sd is None else float(sd), p, axes)


def _rescaled(pts, lo, hi) -> list:
    """Opacity points ``[x, α, m, s, …]`` with x mapped linearly from their own range onto
    ``[lo, hi]`` (ParaView's rescale of an uninitialised function)."""
    a = np.asarray(pts, np.float64).reshape(-1, 4).copy()
    x0, x1 = a[0, 0], a[-1, 0]
    a[:, 0] = lo + (a[:, 0] - x0) * ((hi - lo) / (x1 - x0) if x1 > x0 else 0.0)
    return [float(v) for v in a.ravel()]


def _ref(f, p, px: _Proxy, name, proxies) -> _Proxy:
    ids = px.refs(name)
    if not ids or ids[0] not in proxies:
        raise bad(f, "path", str(p), f"{px.where(name)} referring to a proxy of the state "
                                     f"(found {ids or 'none'})")
    return proxies[ids[0]]


def _volume_representation(f, p, view: _Proxy, proxies) -> _Proxy:
    """The first visible representation of ``view`` shown as ``Volume``."""
    shown = []
    for rid in view.refs("Representations"):
        r = proxies.get(rid)
        if r is None:
            continue
        mode = (r.values("Representation", 1, required=False) or [""])[0]
        shown.append(f"{r.type} {rid}: {mode or '?'}")
        if mode == "Volume" and r.scalar("Visibility", 1.0):
            return r
    raise bad(f, "path", str(p), f"a render view showing a visible representation as 'Volume' "
                                 f"({view.where('Representations')}: {shown or 'none'})")


# ---------------------------------------------------------------------------------------
# a dvr scene
# ---------------------------------------------------------------------------------------
#: dvr's step (fraction of the smallest spacing) when the state fixes no sample distance:
#: VTK's GPU ray caster with AutoAdjustSampleDistances (ParaView's default) samples every
#: smallest world voxel spacing in a full-quality render
DEFAULT_STEP = 1.0


def scene_doc_from_paraview(state: ParaViewState, volume, scene_path, cameras=(),
                            knots: int = 64, func: str = "scene_doc_from_paraview") -> dict:
    """A dvr scene document for a ParaView state: the state's views (then ``cameras``,
    [`ParaViewCamera`][dvr.io.paraview_state.ParaViewCamera] from ``.pvcc`` files) as ``[[camera]]`` tables at the first
    view's ``ViewSize``; ``[volume] path`` = ``volume`` relative to the folder of
    ``scene_path``, ``range`` = the lookup table's range, ``box = "points"`` (VTK's
    convention: the box spans the outer voxel centres); ``[render] background`` = the
    view's ``Background``; ``step`` = the state's sample distance / the smallest voxel
    spacing when it fixes one (``AutoAdjustSampleDistances`` off), else
    `DEFAULT_STEP` = 1: VTK's GPU ray caster, adjusting its sample distance
    automatically as ParaView has it by default, samples every smallest world voxel
    spacing in a full-quality render (``vtkOpenGLGPUVolumeRayCastMapper``), and a dvr step
    δ equal to VTK's sample distance d composites the same sum (dvr's segment adds
    T·(q/κ)·(1 − e^{−κδ}), VTK's sample T·c·α_d with α_d = 1 − e^{−κd}), so the screenshots'
    own sampling is modelled; ``[transfer]`` = [`ParaViewState.transfer`][dvr.io.paraview_state.ParaViewState.transfer] at ``knots``
    knots (the fit's start, ``dvr fit --init scene``)."""
    import os

    from .volumes import load_volume

    vol_path = Path(volume)
    if not vol_path.is_file():
        raise bad(func, "volume", str(volume), "an existing volume file (.nrrd/.nhdr/.npy/.vol)",
                  FileNotFoundError)
    sizes = sorted({c.view_size for c in state.cameras})
    if len(sizes) != 1:
        raise bad(func, "state", str(state.path), f"render views of one ViewSize (found {sizes})")
    W, H = sizes[0]
    lo, hi = state.value_range
    vol = load_volume(vol_path, value_range=(lo, hi))
    step = DEFAULT_STEP
    if state.sample_distance is not None:
        step = float(state.sample_distance) / float(min(vol.spacing))
    tf = state.transfer(knots)
    rel = os.path.relpath(vol_path.resolve(), Path(scene_path).absolute().parent.resolve())
    return {
        "description": f"from the ParaView state {state.path.name} (dvr scene-from-paraview)",
        "volume": {"path": rel, "range": [float(lo), float(hi)], "box": "points"},
        "transfer": tf.to_dict(),
        "render": {"width": int(W), "height": int(H), "step": float(step), "samples": "vtk",
                   "background": [float(v) for v in state.background]},
        "camera": [c.scene_table() for c in list(state.cameras) + list(cameras)],
    }
