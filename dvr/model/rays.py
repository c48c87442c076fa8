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
from .volume import Volume

__all__ = ["Rays", "jitter_offsets", "check_ray_memory", "check_memory", "BYTES_PER_RAY"]

#: host and device bytes a render holds per ray (origins, directions, intervals and offsets
#: in float64/float32, the device copy, RGBA out, and the adjoint's C and T), rounded up
BYTES_PER_RAY = 320


def _physical_available() -> int | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        import os

        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _address_space_left() -> int | None:
    """What ``ulimit -v`` (RLIMIT_AS) leaves this process: the limit less its virtual size
    now (None without a limit)."""
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft == resource.RLIM_INFINITY:
            return None
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return max(soft - int(line.split()[1]) * 1024, 0)
        return soft
    except (ImportError, OSError, ValueError):
        return None


def _available_memory() -> int | None:
    """The bytes this process can still allocate: ``MemAvailable``, and under a
    ``ulimit -v`` what the limit leaves (the smaller of the two)."""
    known = [v for v in (_physical_available(), _address_space_left()) if v is not None]
    return min(known) if known else None


def check_memory(need: int, where: str, param: str, got: str,
                 advice: str = "use fewer or smaller views") -> None:
    """Refuse (``ValueError`` naming ``where``, ``param`` and ``got``, with the numbers and
    ``advice``: the knob that makes the work smaller) work that needs ``need`` bytes when
    more than 80 % of the memory available now (:func:`_available_memory`) would be taken,
    before anything is allocated."""
    avail = _available_memory()
    if avail is not None and need > 0.8 * avail:
        raise bad(where, param, got,
                  f"a size that fits in memory: about {need / 2 ** 30:.1f} GiB would be "
                  f"needed and {avail / 2 ** 30:.1f} GiB are available; {advice}")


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
    ``count``; :attr:`hit` says which rays meet the box."""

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

    def subset(self, keep, volume: Volume) -> "Rays":
        """The rays selected by the boolean mask or index array ``keep``, in order."""
        return Rays(self.origins[keep], self.directions[keep], volume, self.xi[keep])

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
