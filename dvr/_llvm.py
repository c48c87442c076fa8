"""Point Dr.Jit at a libLLVM it accepts (>= 16) before drjit is imported.

Order: an existing ``DRJIT_LIBLLVM_PATH``; the library that ``scripts/setup.sh`` recorded
in ``.venv/.dvr-libllvm``; the newest libLLVM 16-20 in the usual Debian/Ubuntu places.
Debian 12's default libLLVM 15 makes Mitsuba kernels abort, so it is never chosen here.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

_CANDIDATES = [f"/usr/lib/{arch}-linux-gnu/{name}"
               for v in (20, 19, 18, 17, 16)
               for arch in ("x86_64", "aarch64")
               for name in (f"libLLVM-{v}.so", f"libLLVM.so.{v}.1", f"libLLVM.so.{v}")] + \
              [f"/usr/lib/llvm-{v}/lib/libLLVM.so" for v in (20, 19, 18, 17, 16)]


def configure() -> str | None:
    cur = os.environ.get("DRJIT_LIBLLVM_PATH")
    if cur and Path(cur).exists():
        return cur
    recorded = Path(sys.prefix) / ".dvr-libllvm"
    paths = []
    if recorded.is_file():
        paths.append(recorded.read_text().strip())
    paths += _CANDIDATES
    for p in paths:
        if p and Path(p).exists():
            os.environ["DRJIT_LIBLLVM_PATH"] = p
            return p
    return None


LIBLLVM = configure()
