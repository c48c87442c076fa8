"""Mitsuba 3 scenes of a dvr model, and an emission–absorption integrator for Mitsuba.

Mitsuba is the *physical* cross-check of the marcher: it samples the same medium by delta
and ratio tracking (Monte Carlo, no quadrature), so agreement within Monte Carlo error
checks the model, the geometry and the camera conventions of ``docs/theory.md`` at once.

Export ([`mitsuba_scene_dict`][dvr.verify.mitsuba.mitsuba_scene_dict])
-----------------------------------
- The volume's world box ``[o, o + n·sp]`` is a ``cube`` shape (Mitsuba's cube spans
  ``[-1, 1]³``; ``to_world = translate(centre)·scale(half extent)``) with a ``null`` BSDF
  and a ``heterogeneous`` interior medium (``albedo`` 0 unless asked, ``scale`` 1,
  isotropic phase function), declared at the scene root with id ``medium`` so that
  ``mi.traverse`` names its extinction grid ``medium.sigma_t.data``.
- ``sigma_t`` is a ``gridvolume`` holding κ(s) **per voxel** (κ of the voxel's s).
  Axis order: a Mitsuba ``VolumeGrid``/``TensorXf`` is ``(z, y, x, channels)`` with x
  fastest, the same as our ``[z, y, x]`` volumes, so the C-order array goes in unchanged
  (a trailing channel axis of 1 is added). Its ``to_world`` maps the unit cube onto the
  box: ``translate(o)·scale(n·sp)``. Mitsuba's lookup is cell-centred trilinear with
  clamp-to-edge (texel centre at ``(i + ½)/n``), exactly theory §2. Mitsuba 3.9 *ignores*
  the bounding box stored in a ``.vol`` file; the ``to_world`` is what places the grid.
- Because Mitsuba interpolates κ(s_voxel) while dvr takes κ of the interpolated s, the two
  agree exactly only for an affine κ(s) (``κ = a + c·s`` commutes with trilinear
  weights that sum to 1). ``upsample = 2, 4`` shrinks the difference for other transfer
  functions: s is first resampled trilinearly onto a grid ``upsample`` times finer per
  axis (exactly dvr's s at the fine voxel centres), then κ is taken per fine voxel.
- The camera: ``to_world = look_at(eye, target, up)``. Mitsuba's camera frame has x =
  ``normalize(up × forward)`` = −right, y = ``forward × x`` = up', z = forward, and film
  position (0, 0) — column 0, row 0 — at camera-space (+x, +y); hence column 0 is on the
  −right side and row 0 at the top, exactly theory §4: **no flip, no rotation** (checked
  by ``tests/test_mitsuba.py`` with a ray-reporting integrator and an asymmetric scene).
  Pinhole: ``perspective`` with ``fov`` and ``fov_axis = 'y'``. Orthographic: Mitsuba's
  film spans camera x ∈ [−1, 1], y ∈ [−H/W, H/W]; ``to_world = look_at · scale(s, s, 1)``
  with ``s = (height/2)·W/H`` gives our ``x ∈ ±h·W/H``, ``y ∈ ±h``.
- Film: ``hdrfilm`` W×H, RGB float32, ``box`` reconstruction filter. Mitsuba draws each
  sample uniformly inside its pixel, so its expected pixel value is the **pixel-area
  average** (sample positions average to the pixel centre, the pixel value is the average
  over the pixel, not the value at the centre). Compare with [`dvr_pixel_average`][dvr.verify.mitsuba.dvr_pixel_average],
  which renders dvr at ``ss × ss`` sub-pixel centres and averages them.
- The background is a ``constant`` emitter of radiance = background RGB: what reaches the
  camera through the volume is T·background, dvr's ``C + T·bg`` with C = 0 (no emission).

Emission (`DvrEmissionIntegrator`, plugin ``dvr_emission``)
-----------------------------------------------------------------
Stock Mitsuba media do not emit. The integrator estimates theory §1 without bias,

    I = ∫_0^D q(x_t) T(t) dt + T(D)·bg,

with Mitsuba's own medium (σ_t = the ``sigma_t`` grid) and its free-flight sampling
(``medium.sample_interaction`` against the majorant μ̄), plus a second ``gridvolume``
``emission`` holding q(s) RGB per voxel. It uses the **null-collision (ratio-tracking)
collision estimator**, which is unbiased for any σ_t ≥ 0 including σ_t = 0 where q > 0:
tentative collisions t_1 < t_2 < … form a Poisson process of rate λ = μ̄ + ν along the
ray (Mitsuba's majorant process of rate μ̄, united with an optional homogeneous process of
rate ν = ``extra_rate`` so that a medium with μ̄ = 0 still gets samples); then

    I ≈ Σ_j T_j · q(x_j)/λ + T_end · bg,    T_j = Π_{i<j} (1 − σ_t(x_i)/λ).

Why it is unbiased: by the Mecke (Campbell) formula for a Poisson process,
E Σ_j f(t_j, points before t_j) = ∫ λ E[f(t, points on [0, t))] dt, and ratio tracking
gives E[T_ratio(t)] = exp(−∫_0^t σ_t) = T(t), so the expectation of the sum is
∫ λ · T(t) q(t)/λ dt = ∫ q T dt; likewise E[T_end] = T(D). Each weight 1 − σ_t/λ lies in
[0, 1] because λ ≥ μ̄ ≥ σ_t. (The alternative, the real-collision "track-length"
estimator scoring q/σ_t at the first real collision of delta tracking, needs σ_t > 0
wherever q > 0 and is not used.) Optional Russian roulette on T (``rr_threshold``) keeps
it unbiased. Grey media only: σ_t is read from channel 0 (dvr's κ is one channel).
"""

from __future__ import annotations

from pathlib import Path

import drjit as dr  # (dvr/__init__.py has pointed Dr.Jit at a usable libLLVM by now)
import mitsuba as mi
import numpy as np

from ..errors import bad
from ..io import atomic_write_bytes, write_vol
from ..march import rgba_numpy
from ..model import Camera, Rays, RenderSettings, TransferFunction, Volume
from ..render import render_rays

VARIANT = "llvm_ad_rgb"

#: plugin type → XML element tag, for [`dict_to_xml`][dvr.verify.mitsuba.dict_to_xml]
_TAGS = {
    "cube": "shape", "null": "bsdf", "heterogeneous": "medium", "gridvolume": "volume",
    "constvolume": "volume", "constant": "emitter", "perspective": "sensor",
    "orthographic": "sensor", "hdrfilm": "film", "box": "rfilter",
    "independent": "sampler", "volpath": "integrator", "prbvolpath": "integrator",
    "dvr_emission": "integrator", "isotropic": "phase",
}


# ---------------------------------------------------------------------------------------
# Mitsuba set-up
# ---------------------------------------------------------------------------------------
_REGISTERED: set = set()


def load_mitsuba(variant: str = VARIANT):
    """Import Mitsuba, select ``variant`` (default ``llvm_ad_rgb``, which shares Dr.Jit's
    ``drjit.llvm.ad`` arrays with dvr) and register this module's plugins
    (``dvr_emission`` and the test aid ``dvr_raydebug``). Returns the ``mitsuba`` module."""
    if mi.variant() != variant:
        mi.set_variant(variant)
    if variant not in _REGISTERED:
        _register_plugins(mi)
        _REGISTERED.add(variant)
    return mi


def _register_plugins(mi):
    class DvrEmissionIntegrator(mi.SamplingIntegrator):
        """Emission–absorption along the camera ray through a heterogeneous medium
        (module docstring: null-collision ratio-tracking collision estimator).

        Properties: ``emission`` (a 3-channel ``gridvolume``, q RGB per world unit),
        ``medium`` (optional reference; default: the interior medium of the first shape
        that has one), ``extra_rate`` ν ≥ 0 (per world unit, default 0),
        ``rr_threshold`` (Russian roulette on max T below it; default 0 = off).
        Primal only: it is a check of dvr's images, not differentiated."""

        def __init__(self, props):
            super().__init__(props)
            self.emission = props.get("emission", None)
            if self.emission is None:
                raise ValueError("dvr_emission: the integrator needs an 'emission' gridvolume "
                                 "(q RGB per voxel); got none")
            self.medium = props.get("medium", None)
            self.extra_rate = float(props.get("extra_rate", 0.0))
            self.rr_threshold = float(props.get("rr_threshold", 0.0))
            if not (self.extra_rate >= 0 and np.isfinite(self.extra_rate)):
                raise ValueError(f"dvr_emission: extra_rate = {self.extra_rate}; expected a "
                                 "finite rate >= 0 per world unit")
            if not (0.0 <= self.rr_threshold < 1.0):
                raise ValueError(f"dvr_emission: rr_threshold = {self.rr_threshold}; expected "
                                 "0 (off) or a transmittance in (0, 1)")

        def _find_medium(self, scene):
            if self.medium is not None:
                return self.medium
            for shape in scene.shapes():
                med = shape.interior_medium()
                if med is not None:
                    return med
            raise ValueError("dvr_emission: the scene has no shape with an interior medium")

        def traverse(self, cb):
            cb.put("emission", self.emission, mi.ParamFlags.Differentiable)

        @dr.syntax
        def sample(self, scene, sampler, ray, medium=None, active=True):
            med = self._find_medium(scene)
            env = scene.environment()
            nu = self.extra_rate
            rr = self.rr_threshold
            ray = mi.Ray3f(ray)
            ray.maxt = dr.inf
            active = mi.Bool(active)
            L = mi.Spectrum(0.0)
            T = mi.Spectrum(1.0)
            channel = mi.UInt32(0)
            bg = mi.Spectrum(0.0)
            if env is not None:
                si = dr.zeros(mi.SurfaceInteraction3f)
                si.wi = -ray.d
                bg = env.eval(si, active)

            while dr.hint(active, label="dvr_emission"):
                # Mitsuba's tentative collision (majorant process, rate μ̄)
                mei = med.sample_interaction(ray, sampler.next_1d(active), channel, active)
                t_m = dr.select(mei.is_valid(), mei.t, dr.inf)
                # the auxiliary homogeneous process (rate ν) inside the medium's box
                u = sampler.next_1d(active)
                hit, mint, maxt = med.intersect_aabb(ray)
                t_e = dr.inf
                if nu > 0:
                    t_e = dr.maximum(mint, 0.0) - dr.log(1.0 - u) / nu
                    t_e = dr.select(hit & (t_e < maxt), t_e, dr.inf)
                use_e = t_e < t_m
                event = active & (dr.isfinite(t_m) | use_e)
                # the event point and the medium there
                mei_e = dr.zeros(mi.MediumInteraction3f)
                mei_e.t = t_e
                mei_e.p = ray(dr.select(use_e, t_e, 0.0))
                mei_e.wi = -ray.d
                mei_e.medium = mi.MediumPtr(med)
                mu_e = med.get_majorant(mei_e, event & use_e)
                _, _, sig_e = med.get_scattering_coefficients(mei_e, event & use_e)
                p = dr.select(use_e, mei_e.p, mei.p)
                sig_t = dr.select(use_e, sig_e, mei.sigma_t)
                lam = dr.select(use_e, mu_e, mei.combined_extinction)[0] + nu
                it = dr.zeros(mi.Interaction3f)
                it.p = p
                q = self.emission.eval(it, event)
                inv = dr.select(lam > 0, dr.rcp(lam), 0.0)
                L[event] += T * q * inv
                T[event] *= dr.maximum(1.0 - sig_t * inv, 0.0)
                # escape: the rest of the ray sees the background
                escaped = active & ~event
                L[escaped] += T * bg
                ray.o[event] = p
                active &= event
                if rr > 0:
                    tmax = dr.max(T)
                    roulette = active & (tmax < rr)
                    keep = sampler.next_1d(roulette) < tmax / rr
                    T[roulette & keep] *= rr / tmax
                    active &= ~roulette | keep
            return L, mi.Bool(True), []

        def to_string(self):
            return (f"DvrEmissionIntegrator[extra_rate = {self.extra_rate}, "
                    f"rr_threshold = {self.rr_threshold}]")

    class DvrRayDebugIntegrator(mi.SamplingIntegrator):
        """Test aid: returns the camera ray's origin (``quantity = 'origin'``) or its
        direction scaled to unit length along ``forward`` (``'direction'``: d/(d·f), linear
        in the film position, so its pixel average is the ray through the pixel centre)."""

        def __init__(self, props):
            super().__init__(props)
            self.quantity = props.get("quantity", "origin")
            f = props.get("forward", [0.0, 0.0, 1.0])
            self.forward = [float(v) for v in f]

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if self.quantity == "origin":
                return mi.Color3f(ray.o), mi.Bool(True), []
            f = mi.Vector3f(*self.forward)
            return mi.Color3f(ray.d / dr.dot(ray.d, f)), mi.Bool(True), []

    mi.register_integrator("dvr_emission", lambda props: DvrEmissionIntegrator(props))
    mi.register_integrator("dvr_raydebug", lambda props: DvrRayDebugIntegrator(props))


# ---------------------------------------------------------------------------------------
# grids
# ---------------------------------------------------------------------------------------
def _resample_axis(a: np.ndarray, axis: int, factor: int) -> np.ndarray:
    """Linear clamp-to-edge resampling along one axis onto ``factor``× finer cell centres:
    fine centre j sits at coarse coordinate ``u = (j + ½)/factor − ½`` (theory §2)."""
    n = a.shape[axis]
    m = n * factor
    if n == 1:
        return np.repeat(a, m, axis=axis)
    u = np.clip((np.arange(m) + 0.5) / factor - 0.5, 0.0, n - 1)
    i0 = np.minimum(np.floor(u).astype(np.int64), n - 2)
    f = u - i0
    shape = [1] * a.ndim
    shape[axis] = m
    f = f.reshape(shape)
    return np.take(a, i0, axis=axis) * (1 - f) + np.take(a, i0 + 1, axis=axis) * f


def resample_s(volume: Volume, factor: int = 1) -> np.ndarray:
    """The s grid resampled ``factor``× finer per axis, float64 ``(f·nz, f·ny, f·nx)``.

    Fine voxel (i, j, k) covers the same box with spacing ``sp/f``; its value is dvr's
    trilinear s (theory §2) at the fine voxel centre ``o + (i + ½)·sp/f``. The trilinear
    rule is a tensor product of per-axis linear rules with per-axis clamping, so resampling
    one axis after the other is exact. ``factor = 1`` returns ``volume.normalized()``."""
    f = int(factor)
    if f < 1:
        raise bad("resample_s", "factor", factor, "an integer upsampling factor >= 1")
    s = volume.normalized().astype(np.float64)
    if f == 1:
        return s
    for axis in range(3):
        s = _resample_axis(s, axis, f)
    return s


def kappa_grid(volume: Volume, tf: TransferFunction, upsample: int = 1) -> np.ndarray:
    """κ(s) per (fine) voxel, float32 ``(nz', ny', nx')`` indexed [z, y, x]."""
    return tf.absorption_at(resample_s(volume, upsample)).astype(np.float32)


def emission_grid(volume: Volume, tf: TransferFunction, upsample: int = 1) -> np.ndarray:
    """q(s) RGB per (fine) voxel, float32 ``(nz', ny', nx', 3)``."""
    return tf.emission_at(resample_s(volume, upsample)).astype(np.float32)


def _grid_to_world(mi, volume: Volume):
    lo, hi = volume.cells_min, volume.cells_max  # the grid fills the cells whatever the box
    return mi.ScalarTransform4f().translate(lo.tolist()).scale((hi - lo).tolist())


def _cube_to_world(mi, volume: Volume):
    c, half = volume.center, 0.5 * (volume.box_max - volume.box_min)
    return mi.ScalarTransform4f().translate(c.tolist()).scale(half.tolist())


# ---------------------------------------------------------------------------------------
# cameras
# ---------------------------------------------------------------------------------------
def sensor_dict(camera: Camera, volume: Volume | None = None, *, spp: int = 64) -> dict:
    """Mitsuba sensor matching ``camera`` exactly (module docstring, "The camera")."""
    mi = load_mitsuba()
    if not isinstance(camera, Camera):
        raise bad("sensor_dict", "camera", camera, "a dvr.Camera")
    eye, tgt = np.asarray(camera.eye), np.asarray(camera.target)
    scale = np.linalg.norm(tgt - eye) + (volume.diagonal if volume is not None else 0.0)
    near = 1e-5 * scale
    far = 10.0 * scale
    look = mi.ScalarTransform4f().look_at(origin=list(camera.eye), target=list(camera.target),
                                          up=list(camera.up))
    film = {"type": "hdrfilm", "width": int(camera.width), "height": int(camera.height_px),
            "rfilter": {"type": "box"}, "pixel_format": "rgb", "component_format": "float32",
            "sample_border": False}
    sampler = {"type": "independent", "sample_count": int(spp)}
    if camera.projection == "pinhole":
        return {"type": "perspective", "fov": float(camera.fov), "fov_axis": "y",
                "to_world": look, "near_clip": near, "far_clip": far,
                "film": film, "sampler": sampler}
    s = 0.5 * camera.height * camera.width / camera.height_px
    return {"type": "orthographic", "to_world": look @ mi.ScalarTransform4f().scale([s, s, 1.0]),
            "near_clip": near, "far_clip": far, "film": film, "sampler": sampler}


def _check_eye_outside(camera: Camera, volume: Volume, integrator: str):
    o, _ = camera.rays() if camera.projection == "orthographic" else (np.asarray([camera.eye]), None)
    inside = np.all((o > volume.box_min) & (o < volume.box_max), axis=1)
    if np.any(inside) and integrator != "dvr_emission":
        raise bad("mitsuba_scene_dict", "camera", camera,
                  f"a camera outside the volume box for '{integrator}' (its rays start outside "
                  "the medium; only the 'dvr_emission' integrator handles rays starting inside)")


# ---------------------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------------------
def default_extra_rate(volume: Volume, kappa_max: float) -> float:
    """ν for `DvrEmissionIntegrator`: tops the majorant up to 8 tentative collisions
    per box diagonal, so emission is sampled even where the medium's majorant is 0."""
    return float(max(0.0, 8.0 / volume.diagonal - kappa_max))


def mitsuba_scene_dict(volume: Volume, tf: TransferFunction, camera: Camera, *, spp: int,
                       background=(0.0, 0.0, 0.0), upsample: int = 1, albedo: float = 0.0,
                       integrator: str = "volpath", max_depth: int | None = None,
                       extra_rate: float | None = None, rr_threshold: float = 0.0) -> dict:
    """A Mitsuba scene dict (``mi.load_dict``) of the model seen by ``camera``.

    Args:
        volume, tf: the dvr model; the medium's extinction grid holds κ(s) per voxel
            (``upsample``× finer per axis if > 1, see [`resample_s`][dvr.verify.mitsuba.resample_s]).
        camera: a dvr.Camera; must lie outside the box except for ``"dvr_emission"``.
        spp: samples per pixel of the sensor's ``independent`` sampler.
        background: RGB radiance of the ``constant`` environment emitter.
        albedo: single-scattering albedo of the medium (0: pure absorption).
        integrator: ``"volpath"``, ``"prbvolpath"`` (stock; see ``max_depth``) or
            ``"dvr_emission"`` (emission–absorption; adds the q(s) ``emission`` grid).
        max_depth: path depth for the stock integrators; default 1 (the camera ray and the
            environment only: nothing is scattered, exactly T·background) for albedo 0, −1
            (unbounded) otherwise. 2 is single scattering.
        extra_rate, rr_threshold: ``dvr_emission`` settings (module docstring); default
            ``extra_rate`` is [`default_extra_rate`][dvr.verify.mitsuba.default_extra_rate].

    Keys: ``medium`` (the heterogeneous medium, ``mi.traverse`` key
    ``medium.sigma_t.data``), ``box`` (the cube), ``sensor``, ``emitter``, ``integrator``
    (for ``dvr_emission``: ``integrator.emission.data``)."""
    mi = load_mitsuba()
    f = "mitsuba_scene_dict"
    if not isinstance(volume, Volume):
        raise bad(f, "volume", volume, "a dvr.Volume")
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    if integrator not in ("volpath", "prbvolpath", "dvr_emission"):
        raise bad(f, "integrator", integrator, "'volpath', 'prbvolpath' or 'dvr_emission'")
    if not (int(spp) >= 1):
        raise bad(f, "spp", spp, "an integer >= 1")
    if not (0.0 <= float(albedo) <= 1.0):
        raise bad(f, "albedo", albedo, "a single-scattering albedo in [0, 1]")
    bg = np.asarray(background, dtype=np.float64).ravel()
    if bg.shape != (3,) or not np.all(np.isfinite(bg)) or np.any(bg < 0):
        raise bad(f, "background", background, "three finite RGB values >= 0")
    _check_eye_outside(camera, volume, integrator)
    kappa = kappa_grid(volume, tf, upsample)
    grid_tw = _grid_to_world(mi, volume)
    medium = {"type": "heterogeneous",
              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(kappa[..., None]),
                          "to_world": grid_tw, "filter_type": "trilinear", "wrap_mode": "clamp"},
              "albedo": float(albedo), "scale": 1.0, "phase": {"type": "isotropic"}}
    if max_depth is None:
        max_depth = 1 if float(albedo) == 0.0 else -1
    if integrator == "dvr_emission":
        nu = default_extra_rate(volume, float(kappa.max())) if extra_rate is None else float(extra_rate)
        integ = {"type": "dvr_emission", "extra_rate": nu, "rr_threshold": float(rr_threshold),
                 "emission": {"type": "gridvolume",
                              "grid": mi.VolumeGrid(emission_grid(volume, tf, upsample)),
                              "to_world": grid_tw, "filter_type": "trilinear",
                              "wrap_mode": "clamp", "raw": True}}
    else:
        integ = {"type": integrator, "max_depth": int(max_depth)}
    return {
        "type": "scene",
        "medium": medium,
        "integrator": integ,
        "sensor": sensor_dict(camera, volume, spp=spp),
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": bg.tolist()}},
        "box": {"type": "cube", "to_world": _cube_to_world(mi, volume),
                "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "medium"}},
    }


def mitsuba_scene(volume, tf, camera, **kw):
    """``mi.load_dict(mitsuba_scene_dict(...))``."""
    mi = load_mitsuba()
    return mi.load_dict(mitsuba_scene_dict(volume, tf, camera, **kw))


def render_batches(scene, spp: int, batches: int = 16, *, seed: int = 0, params=None,
                   progress=None, max_spp_per_call: int = 256
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render ``batches`` independent images of ``spp // batches`` samples each.

    Returns ``(mean, standard error of the mean, batches)`` as float64 ``(H, W, 3)``,
    ``(H, W, 3)``, ``(B, H, W, 3)``; the standard error is the batch standard deviation/√B.
    Every ``mi.render`` call gets its own seed. A batch of more than ``max_spp_per_call``
    samples is the float64 mean of several calls: Mitsuba's film accumulates in float32,
    and adding n nearly equal samples rounds systematically, by up to ~n·3e-8 relative
    (3e-5 at n = 1024) — visible against the tiny standard errors of nearly deterministic
    pixels."""
    B = int(batches)
    if B < 2 or int(spp) < B:
        raise bad("render_batches", "batches", batches, f"2 <= batches <= spp ({spp})")
    n = int(spp) // B
    calls = -(-n // int(max_spp_per_call))
    per = [n // calls + (1 if k < n % calls else 0) for k in range(calls)]
    imgs = []
    for b in range(B):
        acc = 0.0
        for k, nk in enumerate(per):
            img = mi.render(scene, params, spp=nk, seed=(int(seed) * B + b) * calls + k)
            acc = acc + np.array(img, dtype=np.float64) * (nk / n)
        imgs.append(acc)
        if progress:
            progress(b + 1, B)
    imgs = np.stack(imgs)
    return imgs.mean(0), imgs.std(0, ddof=1) / np.sqrt(B), imgs


def subpixel_rays(camera: Camera, pixels: np.ndarray, ss: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays through the ``ss × ss`` sub-pixel centres of the given pixels (theory §4 with
    the film position ``c + (i + ½)/ss``, ``r + (j + ½)/ss``): float64 ``(P·ss², 3)``
    origins and unit directions, pixel-major (pixel p's rays are ``p·ss² … (p+1)·ss² − 1``).
    ``pixels``: int ``(P, 2)`` of (row, column)."""
    W, H = camera.width, camera.height_px
    fwd, right, upv = camera.frame
    h = np.tan(np.radians(camera.fov) / 2) if camera.projection == "pinhole" else camera.height / 2
    px = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    off = (np.arange(ss) + 0.5) / ss
    oy, ox = np.meshgrid(off, off, indexing="ij")
    u = (px[:, 1, None] + ox.ravel()[None, :]).ravel()
    v = (px[:, 0, None] + oy.ravel()[None, :]).ravel()
    x = ((2 * u / W - 1) * h * W / H)[:, None]
    y = ((1 - 2 * v / H) * h)[:, None]
    eye = np.asarray(camera.eye, dtype=np.float64)
    if camera.projection == "pinhole":
        d = fwd + x * right + y * upv
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(eye, d.shape).copy(), d
    o = eye + x * right + y * upv
    return o, np.broadcast_to(fwd, o.shape).copy()


def _render_ray_batch(volume, tf, o, d, step, background) -> np.ndarray:
    with dr.suspend_grad():
        out = render_rays(volume, tf.emission, tf.absorption, Rays(o, d, volume),
                          RenderSettings(step=step, background=background))
    return rgba_numpy(out).astype(np.float64)


def dvr_pixel_average(volume: Volume, tf: TransferFunction, camera: Camera, *, step: float = 0.1,
                      background=(0.0, 0.0, 0.0), supersample: int = 8,
                      chunk: int = 1 << 21) -> np.ndarray:
    """dvr's image averaged over each pixel: the expectation of Mitsuba's box-filtered
    estimator. float64 ``(H, W, 4)``.

    The midpoint rule on ``supersample``² sub-pixel centres (ss), rendered in chunks of
    about ``chunk`` rays. Its error falls as 1/ss² (also across silhouettes, where the
    image is continuous with a kink); on the CT head at 48² (κ ≤ 0.02/mm) the largest
    pixel error is 2e-4 at ss = 8, 5e-5 at 16, 2e-5 at 24 (against ss = 48)."""
    ss = int(supersample)
    if ss < 1:
        raise bad("dvr_pixel_average", "supersample", supersample, "an integer >= 1")
    H, W = camera.height_px, camera.width
    rc = np.stack(np.meshgrid(np.arange(H), np.arange(W), indexing="ij"), -1).reshape(-1, 2)
    img = np.empty((H * W, 4))
    per = max(1, int(chunk) // (ss * ss))
    for a in range(0, H * W, per):
        o, d = subpixel_rays(camera, rc[a:a + per], ss)
        img[a:a + per] = _render_ray_batch(volume, tf, o, d, step, background).reshape(
            -1, ss * ss, 4).mean(axis=1)
    return img.reshape(H, W, 4)


# ---------------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------------
def _t_to_z(t: np.ndarray, dof: int) -> np.ndarray:
    """Student-t statistics → standard-normal scores with the same tail probability."""
    try:
        from scipy import stats
    except ImportError:  # pragma: no cover - scipy comes with jax
        return t
    # via the smaller tail, so that large |t| does not round to a probability of 1
    t = np.asarray(t, dtype=np.float64)
    z = stats.norm.isf(stats.t.sf(np.abs(t), dof))
    return np.clip(np.sign(t) * z, -40, 40)


def compare_mc(batches: np.ndarray, reference: np.ndarray, *, alpha: float = 1e-3,
               min_se: float = 0.2, rel_floor: float = 1e-5) -> dict:
    """Compare B independent Monte Carlo images with a deterministic reference.

    ``batches``: ``(B, H, W, C)`` images from independent seeds; ``reference``: ``(H, W, C)``
    the expected value under the null hypothesis. Statistics are taken per pixel on the
    channel mean (the channels of one pixel share their paths, so they are not independent
    samples). For pixel p: estimate m_p = mean over batches, SE_p = batch std/√B,
    d_p = m_p − ref_p, and the Student-t statistic d_p/SE_p (B − 1 degrees of freedom)
    mapped to a standard-normal score z_p by its tail probability. ``rel_floor``·|ref_p| is
    added in quadrature to SE_p: both renderers accumulate in float32 (Mitsuba's film,
    dvr's march over thousands of steps), good to ~1e-5 relative, which matters only for
    nearly deterministic pixels (e.g. faint emission through clear air).

    z statistics use the *well-sampled* pixels: at most half of the batches share one value
    and SE_p ≥ ``min_se`` × median SE. The others are pixels that only rare random events
    reach (a ray through faint haze or an almost opaque region: most batches see no event
    and are identical; the sample SE is then 0 or, with one event, far too small, and the
    t statistic is meaningless) or that are deterministic (rays that miss the box); they
    still count in the mean bias, and ``excluded_max_abs_diff`` reports them.

    Checks (``passed``): the mean bias (over all pixels and channels) within 3 standard
    errors, its SE taken from the spread of the B per-batch image means (t with B − 1
    degrees of freedom, mapped to z: |z| ≤ 3); |mean z| ≤ 4/√N; |std z − 1| ≤
    0.1 + 4/√(2N); max |z| ≤ the two-sided Bonferroni quantile at ``alpha``/N (≈ 5.0 for
    N = 2000, ``alpha`` = 1e-3)."""
    from statistics import NormalDist

    b = np.asarray(batches, np.float64)
    ref = np.asarray(reference, np.float64)
    if b.ndim != 4 or b.shape[1:] != ref.shape or b.shape[0] < 2:
        raise bad("compare_mc", "batches", b.shape,
                  f"(B >= 2, H, W, C) images matching the reference {ref.shape}")
    B = b.shape[0]
    bp = b.mean(axis=3)
    m, se = bp.mean(0), bp.std(0, ddof=1) / np.sqrt(B)
    d = m - ref.mean(axis=2)
    dc = b.mean(0) - ref
    med = float(np.median(se[se > 0])) if np.any(se > 0) else 0.0
    mode_count = np.max([(bp == bp[i]).sum(axis=0) for i in range(B)], axis=0)
    sel = (se > 0) & (se >= min_se * med) & (mode_count <= B // 2)
    N = int(sel.sum())
    # the mean bias from the B batch means of the whole image (independent, each an
    # average over all pixels): robust where per-pixel SEs are not (rare-event pixels)
    bk = bp.mean(axis=(1, 2)) - ref.mean()
    bias = float(bk.mean())
    bias_se = float(bk.std(ddof=1) / np.sqrt(B))
    bias_z = float(_t_to_z(np.array(bias / bias_se), B - 1)) if bias_se > 0 else 0.0
    se_eff = np.sqrt(se ** 2 + (rel_floor * np.abs(ref.mean(axis=2))) ** 2)
    z = _t_to_z(d[sel] / se_eff[sel], B - 1) if N else np.zeros(0)
    zmap = np.full(d.shape, np.nan)
    zmap[sel] = z
    zmax_ok = NormalDist().inv_cdf(1 - alpha / (2 * max(N, 1)))
    scale = float(np.abs(ref).max()) or 1.0
    out = {
        "pixels": int(d.size), "z_pixels": N, "batches": int(B),
        "mean_bias": bias, "bias_se": bias_se,
        "bias_in_se": bias / bias_se if bias_se > 0 else 0.0, "bias_z": bias_z,
        "mean_bias_rgb": [float(v) for v in dc.mean(axis=(0, 1))],
        "mean_reference": float(ref.mean()),
        "rmse": float(np.sqrt(np.mean(dc ** 2))),
        "median_se": med,
        "z_mean": float(z.mean()) if N else 0.0,
        "z_std": float(z.std()) if N else 0.0,
        "z_max_abs": float(np.abs(z).max()) if N else 0.0,
        "z_max_allowed": float(zmax_ok),
        "excluded_max_abs_diff": float(np.abs(d[~sel]).max()) if np.any(~sel) else 0.0,
    }
    checks = {
        "bias": abs(bias_z) <= 3 or abs(bias) <= rel_floor * scale,
        "z_mean": N == 0 or abs(out["z_mean"]) <= 4 / np.sqrt(N),
        "z_std": N == 0 or abs(out["z_std"] - 1) <= 0.1 + 4 / np.sqrt(2 * N),
        "z_max": N == 0 or out["z_max_abs"] <= zmax_ok,
    }
    out["checks"] = {k: bool(v) for k, v in checks.items()}
    out["passed"] = bool(all(checks.values()))
    out["z_map"] = zmap
    out["diff_map"] = dc
    return out


def format_stats(name: str, st: dict) -> str:
    return (f"{name}: mean bias {st['mean_bias']:+.3e} (SE {st['bias_se']:.2e}, "
            f"{st['bias_in_se']:+.2f} SE, z {st['bias_z']:+.2f}) of mean {st['mean_reference']:.4f}; "
            f"RMSE {st['rmse']:.3e}; "
            f"z mean {st['z_mean']:+.3f} std {st['z_std']:.3f} max|z| {st['z_max_abs']:.2f} "
            f"(allowed {st['z_max_allowed']:.2f}, N={st['z_pixels']}) "
            f"-> {'ok' if st['passed'] else 'FAIL ' + str(st['checks'])}")


# ---------------------------------------------------------------------------------------
# XML export
# ---------------------------------------------------------------------------------------
def _fmt(v: float) -> str:
    return repr(float(v))


def _xml_value(name: str, v, indent: str) -> list[str]:
    if isinstance(v, bool):
        return [f'{indent}<boolean name="{name}" value="{str(v).lower()}"/>']
    if isinstance(v, (int, np.integer)):
        return [f'{indent}<integer name="{name}" value="{int(v)}"/>']
    if isinstance(v, (float, np.floating)):
        return [f'{indent}<float name="{name}" value="{_fmt(v)}"/>']
    if isinstance(v, str):
        return [f'{indent}<string name="{name}" value="{v}"/>']
    if isinstance(v, mi.ScalarTransform4f):
        mat = np.array(v.matrix, dtype=np.float64).ravel()
        return [f'{indent}<transform name="{name}">',
                f'{indent}    <matrix value="{" ".join(_fmt(x) for x in mat)}"/>',
                f"{indent}</transform>"]
    if isinstance(v, dict):
        t = v.get("type")
        if t == "rgb":
            return [f'{indent}<rgb name="{name}" value="{", ".join(_fmt(x) for x in v["value"])}"/>']
        if t == "ref":
            return [f'{indent}<ref name="{name}" id="{v["id"]}"/>']
        return _xml_object(v, indent, name=name)
    if isinstance(v, (list, tuple)) and len(v) == 3:
        return [f'{indent}<vector name="{name}" value="{", ".join(_fmt(x) for x in v)}"/>']
    raise TypeError(f"dict_to_xml(): cannot write property {name!r} of type {type(v).__name__}")


def _xml_object(d: dict, indent: str, name: str | None = None, oid: str | None = None) -> list[str]:
    t = d["type"]
    tag = _TAGS.get(t)
    if tag is None:
        raise TypeError(f"dict_to_xml(): unknown plugin type {t!r} (known: {sorted(_TAGS)})")
    attrs = f' type="{t}"'
    if oid is not None:
        attrs += f' id="{oid}"'
    if name is not None and tag in ("volume", "medium") and not name.startswith("_"):
        attrs += f' name="{name}"'
    body = []
    for k, v in d.items():
        if k != "type":
            body += _xml_value(k, v, indent + "    ")
    if not body:
        return [f"{indent}<{tag}{attrs}/>"]
    return [f"{indent}<{tag}{attrs}>", *body, f"{indent}</{tag}>"]


def dict_to_xml(scene: dict) -> str:
    """Mitsuba 3 XML text of a scene dict made of the plugins used here (grids must be
    given as ``filename`` entries, not ``VolumeGrid`` objects). Top-level keys become ids;
    ``medium`` objects are written first so that references to them resolve."""
    items = [(k, v) for k, v in scene.items() if k != "type"]
    def is_medium(kv):
        return isinstance(kv[1], dict) and _TAGS.get(kv[1].get("type")) == "medium"

    items.sort(key=lambda kv: 0 if is_medium(kv) else 1)
    lines = ['<?xml version="1.0" encoding="utf-8"?>',
             "<!-- written by dvr.mitsuba.write_mitsuba_scene -->",
             '<scene version="3.0.0">']
    for k, v in items:
        lines += _xml_object(v, "    ", oid=k)
    lines.append("</scene>")
    return "\n".join(lines) + "\n"


def write_mitsuba_scene(scene, out_dir, *, spp: int = 256, albedo: float = 0.0,
                        upsample: int = 1, max_depth: int | None = None,
                        background=None) -> list[Path]:
    """Write Mitsuba 3 XML scenes and ``.vol`` grids for a dvr scene, atomically.

    ``scene`` is a [`dvr.io.Scene`][dvr.io.scene.Scene] (volume, transfer, cameras and its settings'
    background). ``background``: RGB radiance of the constant environment emitter (three
    numbers >= 0) in both XML files; None (default): white ``(1, 1, 1)`` in
    ``transmittance.xml`` — the medium emits nothing there, so it shows only as the
    shadow T·background it casts, which a black background would hide — and the scene's
    background in ``emission.xml``. Files in ``out_dir``:

    - ``sigma_t.vol``: κ(s) per voxel (``(nz, ny, nx)``, x fastest, the scene's box);
    - ``emission.vol``: q(s) RGB per voxel (3 channels);
    - ``transmittance.xml``: ``volpath`` (albedo ``albedo``), the constant background
      emitter, the cube with its heterogeneous medium, one sensor per camera (render sensor
      i with ``mi.render(scene, sensor=i)``);
    - ``emission.xml``: the same with the ``dvr_emission`` integrator (load it after
      ``import dvr.mitsuba; dvr.mitsuba.load_mitsuba()``, which registers the plugin).

    The grids' ``to_world`` is written in the XML: Mitsuba ignores the ``.vol`` box."""
    load_mitsuba()
    vol, tf, cams = scene.volume, scene.transfer, list(scene.cameras)
    if not cams:
        raise bad("write_mitsuba_scene", "scene.cameras", cams, "at least one camera")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if background is not None:
        b = np.asarray(background, dtype=np.float64).ravel()
        if b.shape != (3,) or not np.all(np.isfinite(b)) or np.any(b < 0):
            raise bad("write_mitsuba_scene", "background", background, "three finite RGB values >= 0")
        bgs = {"volpath": tuple(b.tolist()), "dvr_emission": tuple(b.tolist())}
    else:
        bgs = {"volpath": (1.0, 1.0, 1.0), "dvr_emission": tuple(scene.settings.background)}
    paths = []
    kappa = kappa_grid(vol, tf, upsample)
    write_vol(out / "sigma_t.vol", kappa, vol.cells_min, vol.cells_max)
    write_vol(out / "emission.vol", emission_grid(vol, tf, upsample), vol.cells_min, vol.cells_max)
    paths += [out / "sigma_t.vol", out / "emission.vol"]
    for name, integ in (("transmittance.xml", "volpath"), ("emission.xml", "dvr_emission")):
        d = mitsuba_scene_dict(vol, tf, cams[0], spp=spp, background=bgs[integ], upsample=upsample,
                               albedo=albedo, integrator=integ, max_depth=max_depth)
        d.pop("sensor")
        for i, cam in enumerate(cams):
            d[f"sensor_{i}"] = sensor_dict(cam, vol, spp=spp)
        sig = d["medium"]["sigma_t"]
        sig.pop("grid")
        sig["filename"] = "sigma_t.vol"
        if integ == "dvr_emission":
            em = d["integrator"]["emission"]
            em.pop("grid")
            em["filename"] = "emission.vol"
        atomic_write_bytes(out / name, dict_to_xml(d).encode())
        paths.append(out / name)
    return paths


def render_point_rays(volume: Volume, tf: TransferFunction, origins, directions, *, spp: int,
                      batches: int = 16, background=(0.0, 0.0, 0.0), seed: int = 0,
                      alpha: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Mitsuba's ``dvr_emission`` estimate along given rays (no pixel filter: exactly the
    rays dvr traces, e.g. pixel centres), ``spp`` samples each in ``batches`` independent
    batches. Returns ``(mean (N, 3), standard error of the mean (N, 3))`` of the radiance
    ``C + T·background`` — or, with ``alpha``, of ``A = 1 − T`` in every channel (the same
    integrator with no emission in front of a white background estimates T by ratio
    tracking)."""
    mi = load_mitsuba()
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    B = int(batches)
    if B < 2 or int(spp) < B:
        raise bad("render_point_rays", "batches", batches, f"2 <= batches <= spp ({spp})")
    if alpha:
        tf = TransferFunction(np.zeros_like(tf.emission), tf.absorption)
        background = (1.0, 1.0, 1.0)
    cam = Camera(tuple(volume.center + volume.diagonal), tuple(volume.center))  # unused sensor
    scene = mi.load_dict(mitsuba_scene_dict(volume, tf, cam, spp=1, background=background,
                                            integrator="dvr_emission"))
    integ = scene.integrator()
    n, per = o.shape[0], int(spp) // B
    ray = mi.Ray3f(mi.Point3f(*np.repeat(o, per, 0).T.astype(np.float32)),
                   mi.Vector3f(*np.repeat(d, per, 0).T.astype(np.float32)))
    out = []
    for b in range(B):
        sampler = mi.load_dict({"type": "independent", "sample_count": 1})
        sampler.seed(int(seed) * B + b, n * per)
        L, _, _ = integ.sample(scene, sampler, ray)
        L = np.stack([np.asarray(L[c], dtype=np.float64) for c in range(3)], 1)
        out.append(L.reshape(n, per, 3).mean(1))
    out = np.stack(out)
    mean, se = out.mean(0), out.std(0, ddof=1) / np.sqrt(B)
    if alpha:
        mean = 1.0 - mean
    return mean, se
