"""NumPy's OpenBLAS thread count, set for a block of code.

On the 2-core machines this project runs on, multi-threaded OpenBLAS next to Dr.Jit's and
XLA's thread pools made the Jacobian products 5–40× slower and erratic; one thread is
steady. [`blas_threads`][fit.blas.blas_threads] sets the count inside a ``with`` block (best effort: a NumPy
without a bundled OpenBLAS is left alone).
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

__all__ = ["blas_threads"]


def _openblas():
    """NumPy's bundled OpenBLAS (ctypes handle and symbol prefix), or None."""
    import ctypes
    import glob
    import os

    if "lib" in _OPENBLAS:
        return _OPENBLAS["lib"]
    lib = None
    d = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
    for path in sorted(glob.glob(os.path.join(d, "*openblas*.so*"))):
        try:
            h = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                          ("openblas_get_num_threads", "openblas_set_num_threads")):
            if hasattr(h, get) and hasattr(h, set_):
                lib = (getattr(h, get), getattr(h, set_))
                break
        if lib:
            break
    _OPENBLAS["lib"] = lib
    return lib


_OPENBLAS: dict = {}


@contextmanager
def blas_threads(n: int):
    """Run NumPy's OpenBLAS with ``n`` threads inside the block (module docstring)."""
    lib = _openblas()
    if lib is None:
        yield
        return
    get, set_ = lib
    old = int(get())
    set_(int(n))
    try:
        yield
    finally:
        set_(old)
