"""A batch of rays and their interval in the volume box (``docs/theory.md`` §5.1–5.3).

``Rays`` holds world origins and unit directions ``(N, 3)`` (float64), the box interval
``[t_start, t_far]`` per ray (slab method, ``t_start = max(t_near, 0)``; a miss has
``t_far <= t_start``) and the jitter offsets ξ ∈ [0, 1) ``(N,)`` (float32). It is plain
NumPy; the marcher makes its own device copy (``dvr.march.device_rays``) and keeps it in
``Rays.cache``.
"""

from __future__ import annotations

import numpy as np

from ..errors import bad
from .camera import Camera, intersect_box
from .memory import BYTES_PER_RAY, check_memory
from .volume import Volume

__all__ = ["Rays", "jitter_offsets", "check_ray_memory", "check_memory", "BYTES_PER_RAY"]


def check_ray_memory(count: int, where: str, bytes_per_ray: int = BYTES_PER_RAY) -> None:
    """Refuse (``ValueError`` with the numbers) a batch of ``count`` rays that would not
    fit in the memory available now, before anything is allocated."""
    check_memory(int(count) * int(bytes_per_ray), where, "cameras",
                 f"{count:,} rays (pixels over all views)")


def jitter_offsets(seed: int, n: int) -> np.ndarray:
    """Reproducible jitter offsets ξ ∈ [0, 1), float32 ``(n,)`` (theory §5.3)."""
    return np.random.default_rng(int(seed)).random(int(n)).astype(np.float32)


class Rays:
    """Rays through a volume's box.

    ``origins``/``directions``: float ``(N, 3)``; ``xi``: jitter offsets ``(N,)`` in
    [0, 1) or None (no jitter). Attributes ``t_start``, ``t_far`` (float64 ``(N,)``),
    ``count``; [`hit`][dvr.model.rays.Rays.hit] says which rays meet the box."""

    def __init__(self, origins, directions, volume: Volume, xi=None):
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
            raise bad("Rays", "origins/directions", (o.shape, d.shape), "two (N, 3) arrays")
        tn, tf = intersect_box(o, d, volume.box_min, volume.box_max)
        ts = np.maximum(tn, 0.0)
        miss = ~(tf > ts)
        self.count = o.shape[0]
        self.origins, self.directions = o, d
        self.t_start = np.where(miss, 0.0, ts)
        self.t_far = np.where(miss, 0.0, tf)  # t_far <= t_start marks a miss
        if xi is None:
            xi = np.zeros(self.count, dtype=np.float32)
        xi = np.asarray(xi, dtype=np.float32)
        if xi.shape != (self.count,) or np.any((xi < 0) | (xi >= 1)):
            raise bad("Rays", "xi", xi, f"{self.count} jitter offsets in [0, 1)")
        self.xi = xi
        self.cache: dict = {}

    @staticmethod
    def from_cameras(cameras, volume: Volume, jitter_seed: int | None = None,
                     only=None) -> "Rays":
        """The rays of every camera, concatenated in camera order (row-major per view);
        with ``jitter_seed`` the offsets are drawn for all of them together. ``only``:
        indices of the cameras to keep (their offsets stay those of the full draw)."""
        f = "Rays.from_cameras"
        if isinstance(cameras, Camera):
            cameras = [cameras]
        try:
            cams = list(cameras)
        except TypeError:
            raise bad(f, "cameras", cameras, "a list of dvr.Camera") from None
        if not cams:
            raise bad(f, "cameras", cams, "at least one dvr.Camera")
        wrong = [i for i, c in enumerate(cams) if not isinstance(c, Camera)]
        if wrong:
            raise bad(f, "cameras", cameras, f"a list of dvr.Camera (entry {wrong[0]} is a "
                                             f"{type(cams[wrong[0]]).__name__})")
        if not isinstance(volume, Volume):
            raise bad(f, "volume", volume, "a dvr.Volume")
        idx = range(len(cams)) if only is None else [int(i) for i in only]
        check_ray_memory(sum(cams[i].pixels for i in idx), "Rays.from_cameras")
        o, d = zip(*(cams[i].rays() for i in idx))
        o, d = np.concatenate(o), np.concatenate(d)
        xi = None
        if jitter_seed is not None:
            starts = np.cumsum([0] + [c.pixels for c in cams])
            full = jitter_offsets(jitter_seed, int(starts[-1]))
            xi = np.concatenate([full[starts[i]:starts[i + 1]] for i in idx])
        return Rays(o, d, volume, xi)

    @staticmethod
    def for_settings(cameras, volume: Volume, settings, only=None) -> "Rays":
        """[`from_cameras`][dvr.model.rays.Rays.from_cameras] with the jitter of ``settings`` (a
        [`dvr.RenderSettings`][dvr.model.settings.RenderSettings]), the steps placed as its ``samples`` say
        ([`placed`][dvr.model.rays.Rays.placed])."""
        rays = Rays.from_cameras(cameras, volume, settings.jitter_seed, only=only)
        return rays.placed(settings.samples, volume.step_length(settings.step))

    def placed(self, samples: str, step_length: float) -> "Rays":
        """These rays with their steps placed as ``samples`` says: ``"midpoints"`` leaves
        them; ``"vtk"`` moves each hit ray's interval ``[t_in, t_out]`` to
        ``[t_in + Δ/2, t_in + (n + ½)·Δ]``, ``n = max(⌊(t_out − t_in)/Δ⌋, 1)``, so that the
        marcher's n steps of Δ = ``step_length`` are centred on the samples
        ``t_in + k·Δ`` (k = 1 … n) of VTK's GPU ray caster (``docs/vtk.md``; beyond the
        box the field is clamped, as VTK's texture is). Needs no jitter."""
        if samples == "midpoints":
            return self
        if samples != "vtk":
            raise bad("Rays.placed", "samples", samples, "'midpoints' or 'vtk'")
        if np.any(self.xi != 0):
            raise bad("Rays.placed", "samples", samples, "'midpoints' for jittered rays (VTK's "
                                                         "samples sit at fixed positions)")
        d = float(step_length)
        out = Rays.__new__(Rays)
        out.__dict__.update(self.__dict__)
        out.cache = {}
        hit = self.hit
        n = np.maximum(np.floor(self.segment_lengths / d), 1.0)
        out.t_start = np.where(hit, self.t_start + 0.5 * d, self.t_start)
        out.t_far = np.where(hit, self.t_start + (n + 0.5) * d, self.t_start)
        return out

    def subset(self, keep, volume: Volume) -> "Rays":
        """The rays selected by the boolean mask or index array ``keep``, in order (their
        intervals as they are)."""
        out = Rays(self.origins[keep], self.directions[keep], volume, self.xi[keep])
        out.t_start, out.t_far = self.t_start[keep], self.t_far[keep]
        return out

    @property
    def hit(self) -> np.ndarray:
        """Boolean ``(N,)``: the ray meets the box."""
        return self.t_far > self.t_start

    @property
    def segment_lengths(self) -> np.ndarray:
        """Length of each ray inside the box, ``max(t_far − t_start, 0)`` (world units)."""
        return np.maximum(self.t_far - self.t_start, 0.0)

    @property
    def entry_points(self) -> np.ndarray:
        """Where each ray enters the box (its origin for a miss), float64 ``(N, 3)``."""
        return self.origins + self.t_start[:, None] * self.directions
