"""How much memory a piece of work may take: checked before anything is allocated.

`check_memory` refuses work whose size (in bytes, estimated by the caller) exceeds
80 % of what this process can still allocate (`available_memory`: the system's
``MemAvailable`` and, under ``ulimit -v``, what the address-space limit leaves), with a
message naming the parameter and the knob that makes the work smaller.
"""

from __future__ import annotations

from ..errors import bad

__all__ = ["check_memory", "available_memory", "BYTES_PER_RAY"]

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


def available_memory() -> int | None:
    """The bytes this process can still allocate: ``MemAvailable``, and under a
    ``ulimit -v`` what the limit leaves (the smaller of the two)."""
    known = [v for v in (_physical_available(), _address_space_left()) if v is not None]
    return min(known) if known else None


def check_memory(need: int, where: str, param: str, got: str,
                 advice: str = "use fewer or smaller views") -> None:
    """Refuse (``ValueError`` naming ``where``, ``param`` and ``got``, with the numbers and
    ``advice``: the knob that makes the work smaller) work that needs ``need`` bytes when
    more than 80 % of the memory available now (`available_memory`) would be taken,
    before anything is allocated."""
    avail = available_memory()
    if avail is not None and need > 0.8 * avail:
        raise bad(where, param, got,
                  f"a size that fits in memory: about {need / 2 ** 30:.1f} GiB would be "
                  f"needed and {avail / 2 ** 30:.1f} GiB are available; {advice}")
