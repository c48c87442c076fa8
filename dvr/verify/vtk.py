"""VTK as dvr's peer renderer: a dvr scene rendered by VTK at matched conventions
(``docs/vtk.md`` has the whole mapping).

- [`vtk_image_data`][dvr.verify.vtk.vtk_image_data] — the volume as ``vtkImageData``: points at the voxel centres
  (VTK ``Origin = origin + ½·spacing``), x fastest;
- [`vtk_volume_property`][dvr.verify.vtk.vtk_volume_property] — dvr's (q, κ) transfer function as VTK's colour c(s) and
  opacity α(s) per unit distance u: ``α = 1 − e^{−κu}``, ``c = q/κ``;
- [`screenshot_vtk`][dvr.verify.vtk.screenshot_vtk] — what ParaView's *Save Screenshot* writes: 8-bit RGB PNGs on an
  opaque background;
- [`render_vtk`][dvr.verify.vtk.render_vtk] — RGBA images from VTK's GPU ray caster
  (``vtkOpenGLGPUVolumeRayCastMapper``) or its CPU one
  (``vtkFixedPointVolumeRayCastMapper``), rows top-down, ``RGB = C + (1 − A)·background``
  as dvr's pixels;
- [`matched_settings`][dvr.verify.vtk.matched_settings], [`vtk_rays`][dvr.verify.vtk.vtk_rays], [`render_matched`][dvr.verify.vtk.render_matched] — what dvr renders
  to match: the ``"points"`` box, step Δ = the sample distance d, and rays whose steps
  sit where VTK's GPU samples sit.

Where the GPU mapper samples (``vtkVolumeShaderComposer.h``, VTK 9.7, no jitter): the ray
starts at the box entry ``t_in`` (the rasterised front face), steps ``g_rayJitter =
g_dirStep`` once before the first sample, so its samples are ``t_k = t_in + k·d``,
k = 1, 2, … while ``t_k`` is inside the box, each composited with the opacity
``α_d = 1 − (1 − α)^{d/u} = 1 − e^{−κd}`` (VTK's opacity correction) and colour
``c·α_d``, front to back, stopping once ``A > 1 − 1/255``. dvr's step i has its sample
at the midpoint of ``[b_i, b_{i+1}]``; [`vtk_rays`][dvr.verify.vtk.vtk_rays] moves each ray's interval to
``[t_in + d/2, t_in + (n + ½)·d]`` with ``n = ⌊(t_out − t_in)/d⌋``, so that dvr's n steps
of length Δ = d are centred exactly on VTK's n samples, and ``C += T·q·δ·φ(κδ) =
T·c·(1 − e^{−κd})`` is VTK's sum. What is left: VTK's tables (its colour and opacity
functions are sampled into textures), the texture unit's trilinear weights, float32 and
the 8-bit framebuffer (steps of 1/255, which caps the PSNR near 59 dB).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..errors import bad, finite_array
from ..io.vtkfiles import import_vtk
from ..model import Camera, Rays, RenderSettings, TransferFunction, Volume
from ..render import cameras_list, render

__all__ = ["vtk_image_data", "vtk_volume_property", "render_vtk", "screenshot_vtk", "matched_settings",
           "vtk_rays", "render_matched", "psnr", "MAPPERS", "TF_SAMPLES"]

#: the VTK mappers render_vtk drives
MAPPERS = ("gpu", "cpu")
#: default number of samples of the transfer function handed to VTK
TF_SAMPLES = 2048
#: VTK's GPU early ray termination: a ray stops once its opacity exceeds 1 − 1/255
VTK_OPACITY_THRESHOLD = 1.0 - 1.0 / 255.0


def vtk_image_data(volume: Volume, values: str = "s"):
    """The volume as a ``vtkImageData``: dimensions ``(nx, ny, nz)``, spacing, Origin =
    ``cells_min + ½·spacing`` (VTK's points are the voxel centres), one float32 point
    array ``"s"`` in x-fastest order (the C-order ravel of ``[z, y, x]``).

    ``values``: ``"s"`` (the s grid in [0, 1], what the transfer function reads: pass
    ``value_range=(0, 1)`` to [`vtk_volume_property`][dvr.verify.vtk.vtk_volume_property]) or ``"raw"`` (the raw values:
    pass the volume's ``value_range``; VTK then maps without dvr's per-voxel clamp)."""
    f = "vtk_image_data"
    if not isinstance(volume, Volume):
        raise bad(f, "volume", volume, "a dvr.Volume")
    if values not in ("s", "raw"):
        raise bad(f, "values", values, "'s' (the s grid) or 'raw' (the raw values)")
    import_vtk(f)
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonDataModel import vtkImageData

    grid = volume.normalized() if values == "s" else volume.data
    img = vtkImageData()
    img.SetDimensions(*volume.shape_xyz)
    img.SetSpacing(*volume.spacing)
    img.SetOrigin(*(volume.cells_min + 0.5 * np.asarray(volume.spacing)))
    arr = numpy_support.numpy_to_vtk(np.ascontiguousarray(grid, dtype=np.float32).ravel(),
                                     deep=True)
    arr.SetName("s" if values == "s" else "values")
    img.GetPointData().SetScalars(arr)
    return img


def _colour_opacity(tf: TransferFunction, unit_distance: float, samples: int):
    """``(s, c, α)`` at ``samples`` uniform s: ``α = 1 − e^{−κu}``, ``c = q/κ`` where κ > 0
    and linearly interpolated from the nearest such samples where κ = 0 (VTK cannot hold
    emission without absorption: its colour is only ever weighted by α)."""
    s = np.linspace(0.0, 1.0, samples)
    kap, q = tf.absorption_at(s), tf.emission_at(s)
    alpha = -np.expm1(-kap * unit_distance)
    pos = kap > 0
    c = np.zeros_like(q)
    if pos.any():
        c[pos] = q[pos] / kap[pos, None]
        for ch in range(3):
            c[~pos, ch] = np.interp(s[~pos], s[pos], c[pos, ch])
    lost = float(q[~pos].max(initial=0.0))
    if lost > 0:
        warnings.warn(f"vtk_volume_property: the transfer function emits (q up to {lost:.3g}) "
                      "where it does not absorb (κ = 0); VTK's colour is weighted by opacity, "
                      "so that emission is lost in VTK's render", stacklevel=3)
    if c.max(initial=0.0) > 1.0:
        warnings.warn(f"vtk_volume_property: the colour q/κ reaches {c.max():.3g}; VTK clamps "
                      "colours to [0, 1], so its render is darker where q > κ", stacklevel=3)
    return s, c, alpha


def vtk_volume_property(tf: TransferFunction, unit_distance: float, value_range=(0.0, 1.0),
                        samples: int = TF_SAMPLES):
    """dvr's transfer function as a ``vtkVolumeProperty`` (linear interpolation, shading
    off, opacity unit distance ``u`` = ``unit_distance`` world units).

    dvr's TF is piecewise linear in (q, κ) on its knots; VTK's in (c, α) between the
    points of a ``vtkColorTransferFunction`` and a ``vtkPiecewiseFunction``. Both get
    ``samples`` points at s_j = j/(samples − 1), placed at scalar ``lo + s_j·(hi − lo)``
    of ``value_range``, with ``α_j = 1 − e^{−κ(s_j)·u}`` and ``c_j = q(s_j)/κ(s_j)`` (where
    κ = 0, c is interpolated from the neighbours: emission without absorption cannot be
    represented in VTK, and a warning says so; VTK also clamps c to [0, 1], so q > κ
    cannot be represented either, with a warning). VTK's per-sample opacity for sample
    distance d is then ``1 − (1 − α)^{d/u} = 1 − e^{−κd}``, dvr's step opacity."""
    f = "vtk_volume_property"
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    if not (isinstance(unit_distance, (int, float)) and math.isfinite(unit_distance)
            and unit_distance > 0):
        raise bad(f, "unit_distance", unit_distance, "a length > 0 in world units")
    vr = finite_array(f, "value_range", value_range, ndim=1)
    if vr.shape != (2,) or not vr[1] > vr[0]:
        raise bad(f, "value_range", value_range, "(lo, hi) with hi > lo")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
        raise bad(f, "samples", samples, "an integer >= 2")
    import_vtk(f)
    from vtkmodules.vtkCommonDataModel import vtkPiecewiseFunction
    from vtkmodules.vtkRenderingCore import vtkColorTransferFunction, vtkVolumeProperty

    s, c, alpha = _colour_opacity(tf, float(unit_distance), samples)
    x = vr[0] + s * (vr[1] - vr[0])
    ctf, otf = vtkColorTransferFunction(), vtkPiecewiseFunction()
    ctf.SetColorSpaceToRGB()
    for xj, cj, aj in zip(x, c, alpha):
        ctf.AddRGBPoint(float(xj), *(float(v) for v in cj))
        otf.AddPoint(float(xj), float(aj))
    prop = vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetScalarOpacityUnitDistance(float(unit_distance))
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOff()
    return prop


# ---------------------------------------------------------------------------------------
# rendering with VTK
# ---------------------------------------------------------------------------------------
def _mapper(kind: str, image, sample_distance: float):
    """A composite-blend VTK volume mapper with a fixed sample distance (world units)."""
    if kind == "gpu":
        from vtkmodules.vtkRenderingVolumeOpenGL2 import vtkOpenGLGPUVolumeRayCastMapper

        m = vtkOpenGLGPUVolumeRayCastMapper()
        m.SetUseJittering(0)
    else:
        from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper

        m = vtkFixedPointVolumeRayCastMapper()
        m.SetLockSampleDistanceToInputSpacing(0)
        m.SetInteractiveSampleDistance(sample_distance)
        for name in ("SetImageSampleDistance", "SetMinimumImageSampleDistance",
                     "SetMaximumImageSampleDistance"):
            getattr(m, name)(1.0)
    m.SetInputData(image)
    m.SetBlendModeToComposite()
    m.SetAutoAdjustSampleDistances(0)
    m.SetSampleDistance(sample_distance)
    return m


def _window(actor):
    """An offscreen window with an RGBA framebuffer, no multisampling, a transparent black
    background and one renderer holding ``actor``. VTK's X-server probe warning (EGL is
    used offscreen) is silenced while the window is made."""
    from vtkmodules.vtkCommonCore import vtkLogger
    from vtkmodules.vtkRenderingCore import vtkRenderer, vtkRenderWindow

    ren = vtkRenderer()
    ren.SetBackground(0.0, 0.0, 0.0)
    ren.SetBackgroundAlpha(0.0)
    ren.AddVolume(actor)
    old = vtkLogger.GetCurrentVerbosityCutoff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    try:
        win = vtkRenderWindow()
        win.SetOffScreenRendering(1)
    finally:
        vtkLogger.SetStderrVerbosity(old)
    win.SetAlphaBitPlanes(1)
    win.SetMultiSamples(0)
    win.AddRenderer(ren)
    return win, ren


def _set_camera(ren, cam: Camera) -> None:
    """VTK's camera for a dvr one: position = eye, focal point = target, view up = up;
    pinhole: view angle = fov (vertical degrees); orthographic: parallel projection with
    parallel scale = height/2 (half the vertical extent)."""
    vc = ren.GetActiveCamera()
    vc.SetPosition(*cam.eye)
    vc.SetFocalPoint(*cam.target)
    vc.SetViewUp(*cam.up)
    if cam.projection == "pinhole":
        vc.ParallelProjectionOff()
        vc.SetViewAngle(cam.fov)
    else:
        vc.ParallelProjectionOn()
        vc.SetParallelScale(0.5 * cam.height)
    ren.ResetCameraClippingRange()


def _read_rgba(win, width: int, height: int) -> np.ndarray:
    """The framebuffer as float32 ``(H, W, 4)``, row 0 at the top (OpenGL's rows run
    bottom-up); its values are the 8-bit framebuffer's, in steps of 1/255."""
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonCore import vtkFloatArray

    fa = vtkFloatArray()
    win.GetRGBAPixelData(0, 0, width - 1, height - 1, 0, fa)
    a = numpy_support.vtk_to_numpy(fa).reshape(height, width, 4)
    return np.ascontiguousarray(a[::-1], dtype=np.float32)


def _check_render_args(f, volume, tf, sample_distance, unit_distance, background, mapper):
    if not isinstance(volume, Volume):
        raise bad(f, "volume", volume, "a dvr.Volume")
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    for name, v in (("sample_distance", sample_distance), ("unit_distance", unit_distance)):
        if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                  and math.isfinite(v) and v > 0):
            raise bad(f, name, v, "a length > 0 in world units")
    if mapper not in MAPPERS:
        raise bad(f, "mapper", mapper, "'gpu' (vtkOpenGLGPUVolumeRayCastMapper) or 'cpu' "
                                       "(vtkFixedPointVolumeRayCastMapper)")
    return RenderSettings(background=background).background


def render_vtk(volume: Volume, tf: TransferFunction, cameras, *, sample_distance: float,
               unit_distance: float | None = None, background=(0.0, 0.0, 0.0),
               mapper: str = "gpu", width: int | None = None, height: int | None = None,
               samples: int = TF_SAMPLES, screenshot: bool = False) -> list:
    """Render ``cameras`` with VTK: a list of float32 ``(H, W, 4)`` RGBA images, row 0 at
    the top, one per camera (one offscreen render window serves them all).
    ``screenshot=True``: VTK composites over the opaque ``background`` itself, in its 8-bit
    framebuffer, as a ParaView screenshot is made ([`screenshot_vtk`][dvr.verify.vtk.screenshot_vtk]): RGB is that
    framebuffer (background within [0, 1]), alpha is NaN (a screenshot has none).

    VTK sees [`vtk_image_data`][dvr.verify.vtk.vtk_image_data] (the s grid; its box is the outer voxel centres, the
    ``"points"`` box) and [`vtk_volume_property`][dvr.verify.vtk.vtk_volume_property] with unit distance ``u`` =
    ``unit_distance`` (default the smallest voxel spacing), ray samples every
    ``sample_distance`` d world units (auto-adjustment off). Its framebuffer (cleared to
    transparent black) holds premultiplied colour C and opacity A = 1 − T; the pixel is
    returned as dvr's, ``RGB = C + (1 − A)·background``, ``A`` (the background is
    composited here in float, so radiances > 1 behind the volume are kept; C itself is
    clipped to [0, 1] by the 8-bit framebuffer).

    ``mapper``: ``"gpu"`` (the GPU ray caster; offscreen through EGL, e.g. Mesa llvmpipe)
    or ``"cpu"`` (``vtkFixedPointVolumeRayCastMapper``: 15-bit fixed point, its own
    sample placement). ``width``/``height``: image size (default each camera's)."""
    f = "render_vtk"
    bg = np.asarray(_check_render_args(f, volume, tf, sample_distance, unit_distance,
                                       background, mapper))
    cams, _ = cameras_list(f, cameras)
    for name, v in (("width", width), ("height", height)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise bad(f, name, v, "an integer number of pixels >= 1")
    import_vtk(f)
    from vtkmodules.vtkRenderingCore import vtkVolume

    u = float(unit_distance) if unit_distance is not None else min(volume.spacing)
    actor = vtkVolume()
    actor.SetMapper(_mapper(mapper, vtk_image_data(volume), float(sample_distance)))
    actor.SetProperty(vtk_volume_property(tf, u, (0.0, 1.0), samples))
    win, ren = _window(actor)
    if screenshot:
        if np.any(bg > 1.0):
            raise bad(f, "background", background, "an RGB colour within [0, 1] with screenshot=True")
        ren.SetBackground(*map(float, bg))
        ren.SetBackgroundAlpha(1.0)
    out = []
    try:
        for cam in cams:
            w, h = width or cam.width, height or cam.height_px
            win.SetSize(w, h)
            _set_camera(ren, cam)
            win.Render()
            rgba = _read_rgba(win, w, h)
            if screenshot:
                rgba[..., 3] = np.nan
            else:
                rgba[..., :3] += (1.0 - rgba[..., 3:]) * bg.astype(np.float32)
            out.append(rgba)
    finally:
        win.Finalize()
    return out


def screenshot_vtk(volume: Volume, tf: TransferFunction, cameras, out_dir, *,
                   sample_distance: float, unit_distance: float | None = None,
                   background=(0.32, 0.34, 0.43), mapper: str = "gpu",
                   samples: int = TF_SAMPLES) -> list:
    """Save what a ParaView user's *File ▸ Save Screenshot* saves: VTK renders each camera
    on an opaque ``background`` (RGB in [0, 1]; default ParaView's blue-grey) into its
    8-bit framebuffer ([`render_vtk`][dvr.verify.vtk.render_vtk] with ``screenshot=True``), written as it is (no
    gamma) as an 8-bit RGB PNG ``out_dir/view_NNN.png``. Same volume, TF and sampling as
    [`render_vtk`][dvr.verify.vtk.render_vtk]. Returns the paths written (the folder is created; existing files
    are replaced, each written under a temporary name and renamed)."""
    from pathlib import Path

    from PIL import Image

    from ..io.files import atomic_path

    f = "screenshot_vtk"
    bg = np.asarray(_check_render_args(f, volume, tf, sample_distance, unit_distance,
                                       background, mapper))
    if np.any(bg > 1.0):
        raise bad(f, "background", background, "an RGB colour within [0, 1] (a screenshot's)")
    imgs = render_vtk(volume, tf, cameras, sample_distance=sample_distance,
                      unit_distance=unit_distance, background=background, mapper=mapper,
                      samples=samples, screenshot=True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, img in enumerate(imgs):
        path = out / f"view_{i:03d}.png"
        px = np.rint(np.clip(img[..., :3], 0.0, 1.0) * 255.0).astype(np.uint8)
        with atomic_path(path) as tmp:
            Image.fromarray(px, "RGB").save(tmp, format="PNG")
        paths.append(path)
    return paths


# ---------------------------------------------------------------------------------------
# dvr at VTK's conventions
# ---------------------------------------------------------------------------------------
def matched_settings(volume: Volume, sample_distance: float, *, background=(0.0, 0.0, 0.0)):
    """``(volume, settings)`` for a dvr render that matches VTK's: the volume in the
    ``"points"`` box (VTK's), and [`dvr.RenderSettings`][dvr.model.settings.RenderSettings] with the step Δ = d (``step =
    d / min(spacing)``), ``background`` and early termination at ε = 1/255 (VTK stops a ray
    once A > 1 − 1/255), the samples where VTK's GPU mapper puts them (``samples =
    "vtk"``, [`vtk_rays`][dvr.verify.vtk.vtk_rays])."""
    f = "matched_settings"
    if not isinstance(volume, Volume):
        raise bad(f, "volume", volume, "a dvr.Volume")
    if not (isinstance(sample_distance, (int, float)) and math.isfinite(sample_distance)
            and sample_distance > 0):
        raise bad(f, "sample_distance", sample_distance, "a length > 0 in world units")
    st = RenderSettings(step=float(sample_distance) / min(volume.spacing), background=background,
                        early_termination=1.0 - VTK_OPACITY_THRESHOLD, samples="vtk")
    return volume.with_box("points"), st


def vtk_rays(cameras, volume: Volume, sample_distance: float) -> Rays:
    """The rays of ``cameras`` through ``volume``'s ``"points"`` box with dvr's steps of
    Δ = d centred on VTK's GPU samples ``t_in + k·d`` (``Rays.placed(\"vtk\", d)``:
    ``[t_in + d/2, t_in + (n + ½)·d]`` with ``n = max(⌊(t_out − t_in)/d⌋, 1)`` samples;
    VTK always takes its first sample, and beyond the box both clamp to the edge value)."""
    cams, _ = cameras_list("vtk_rays", cameras)
    vol, _ = matched_settings(volume, sample_distance)  # checks volume and sample_distance
    return Rays.from_cameras(cams, vol).placed("vtk", float(sample_distance))


def render_matched(volume: Volume, tf: TransferFunction, cameras, *, sample_distance: float,
                   background=(0.0, 0.0, 0.0)) -> list:
    """dvr's images (float32 ``(H, W, 4)``, one per camera) at VTK's conventions
    ([`matched_settings`][dvr.verify.vtk.matched_settings]: the points box, Δ = d, VTK's sample positions)."""
    if not isinstance(tf, TransferFunction):
        raise bad("render_matched", "tf", tf, "a dvr.TransferFunction")
    cams, _ = cameras_list("render_matched", cameras)
    vol, st = matched_settings(volume, sample_distance, background=background)
    return render(vol, tf, cams, st)


def psnr(image, reference, peak: float | None = None) -> float:
    """Peak signal-to-noise ratio of the RGB channels, ``10·log10(peak²/MSE)`` dB, with
    ``peak`` = the reference's largest RGB value unless given (inf for equal images)."""
    a = np.asarray(image, dtype=np.float64)[..., :3]
    r = np.asarray(reference, dtype=np.float64)[..., :3]
    if a.shape != r.shape:
        raise bad("psnr", "image", a, f"the reference's shape {r.shape}")
    top = float(r.max()) if peak is None else float(peak)
    mse = float(np.mean((a - r) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(top * top / mse)
