"""Every rendering mode of the lecture behind one call, [`render_mode`][dvr.modes.render_mode].

Image order (Dr.Jit; the same rays and the same step boundaries and sample points as the
EA marcher, ``docs/theory.md`` §5):

- ``ea``: the emission–absorption model ([`dvr.render`][dvr.render]);
- ``mip``, ``minip``, ``average``, ``xray``: statistics of the samples
  ([`dvr.modes.stats`][dvr.modes.stats]);
- ``iso``: the shaded first hit of an iso-value ([`dvr.modes.iso`][dvr.modes.iso]);
- ``ea_shaded``: EA with Blinn–Phong-shaded emission and optional gradient-magnitude
  modulation ([`dvr.modes.shading`][dvr.modes.shading]); differentiable w.r.t. TF knots;
- ``preintegrated``: EA with a pre-integrated TF table ([`dvr.modes.preintegration`][dvr.modes.preintegration]);
  differentiable w.r.t. TF knots.

Object order (NumPy; the same EA model, opacity ``1 − e^{−κ·ℓ}`` of a slab of path length
ℓ, back-to-front over operator): ``slice2d`` (object-aligned slices), ``slice3d``
(view-aligned slices, [`dvr.modes.slicing`][dvr.modes.slicing]), ``splat`` (Westover's Gaussian
footprints in sheet order, [`dvr.modes.splatting`][dvr.modes.splatting]).

A new mode goes into a module of its own here, with an entry in `MODES` and
`OPTIONS` and a branch in [`render_mode`][dvr.modes.render_mode].
"""

from __future__ import annotations

from ..errors import bad
from ..model import RenderSettings, TransferFunction, Volume
from ..render import cameras_list, render
from .iso import render_iso
from .preintegration import render_preintegrated
from .shading import Shading, render_shaded
from .slicing import render_slices_2d, render_slices_3d
from .splatting import render_splats
from .stats import render_stats

__all__ = ["MODES", "OPTIONS", "render_mode", "Shading"]

MODES = ("ea", "mip", "minip", "average", "xray", "iso", "ea_shaded", "preintegrated",
         "slice2d", "slice3d", "splat")

_SHADING_KEYS = ("ambient", "diffuse", "specular", "shininess")
#: options each mode accepts besides step/background/iso
OPTIONS = {
    "ea": ("jitter_seed", "early_termination"),
    "mip": ("jitter_seed",), "minip": ("jitter_seed",), "average": ("jitter_seed",),
    "xray": ("jitter_seed",),
    "iso": ("jitter_seed", "bisection", "color") + _SHADING_KEYS,
    "ea_shaded": ("jitter_seed", "gradient_opacity", "gradient_max") + _SHADING_KEYS,
    "preintegrated": ("jitter_seed", "resolution", "samples"),
    "slice2d": ("axis",), "slice3d": ("spacing",), "splat": ("sigma", "cutoff"),
}


def render_mode(mode: str, volume: Volume, tf: TransferFunction, cameras, *, step: float = 0.5,
                background=(0.0, 0.0, 0.0), iso: float | None = None, **options) -> list:
    """Render ``cameras`` (a Camera or a list) in ``mode`` → list of float32 ``(H, W, 4)``.

    ``step``: the marcher's step as a fraction of the smallest spacing (image order); the
    slice spacing along the stack axis as a fraction of that axis' spacing (``slice2d``);
    the plane spacing as a fraction of the smallest spacing (``slice3d``); unused by
    ``splat``. ``background``: RGB radiance behind the volume. ``iso``: the iso-value in s
    units (``iso`` mode; default 0.5). ``options``: per mode, see `OPTIONS`."""
    f = "render_mode"
    if mode not in MODES:
        raise bad(f, "mode", mode, "one of " + ", ".join(repr(x) for x in MODES))
    if not isinstance(volume, Volume):
        raise bad(f, "volume", volume, "a dvr.Volume")
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    cams, _ = cameras_list(f, cameras)
    extra = sorted(set(options) - set(OPTIONS[mode]))
    if extra:
        raise bad(f, extra[0], options[extra[0]],
                  f"an option of mode {mode!r}: {', '.join(OPTIONS[mode]) or 'none'}")
    if iso is not None and mode != "iso":
        raise bad(f, "iso", iso, f"None for mode {mode!r} (only mode 'iso' uses it)")
    opts = dict(options)
    settings = RenderSettings(step=step, background=background,
                              jitter_seed=opts.pop("jitter_seed", None),
                              early_termination=opts.pop("early_termination", None))
    if mode == "ea":
        return list(render(volume, tf, cams, settings))
    if mode in ("mip", "minip", "average", "xray"):
        return render_stats(mode, volume, tf, cams, settings)
    if mode == "iso":
        return render_iso(volume, tf, cams, settings, iso=0.5 if iso is None else iso, **opts)
    if mode == "ea_shaded":
        return render_shaded(volume, tf, cams, settings, **opts)
    if mode == "preintegrated":
        return render_preintegrated(volume, tf, cams, settings, **opts)
    if mode in ("slice2d", "slice3d"):
        fn = render_slices_2d if mode == "slice2d" else render_slices_3d
        return [fn(volume, tf, c, step=step, background=settings.background, **opts) for c in cams]
    return [render_splats(volume, tf, c, background=settings.background, **opts) for c in cams]
