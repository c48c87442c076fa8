"""Uniform error messages: every bad input names the function, the parameter, what was
given and what is valid (``docs/theory.md`` has the conventions)."""

from __future__ import annotations

import numpy as np


def bad(func: str, param: str, got, valid: str, exc=ValueError) -> Exception:
    """Build ``exc("func(): parameter 'param' got <got>; valid: <valid>")``."""
    return exc(f"{func}(): parameter '{param}' got {_show(got)}; valid: {valid}")


def _show(x) -> str:
    if isinstance(x, np.ndarray):
        return f"array of shape {x.shape} and dtype {x.dtype}"
    s = repr(x)
    return s if len(s) <= 80 else s[:77] + "..."


def _has_non_number(x, depth: int = 0) -> bool:
    """A bool, complex or text somewhere in nested lists/tuples (NumPy would turn
    ``[1, True]`` into ``[1, 1]`` silently)."""
    if isinstance(x, (bool, np.bool_, complex, str, bytes)):
        return True
    if isinstance(x, (list, tuple)) and depth < 8:
        return any(_has_non_number(v, depth + 1) for v in x)
    return False


def finite_array(func: str, param: str, x, *, ndim: int | None = None,
                 nonneg: bool = False, dtype=np.float64) -> np.ndarray:
    """Return ``x`` as a finite float array, checking rank and sign."""
    try:
        raw = np.asarray(x) if not isinstance(x, (list, tuple)) or not _has_non_number(x) else None
        if raw is None or raw.dtype.kind in "bcSUVMm" or (raw.dtype.kind == "O" and any(
                isinstance(v, (bool, np.bool_, complex, str, bytes)) for v in raw.flat)):
            # complex would be truncated, text parsed, true/false read as 1/0
            raise TypeError("not real numbers")
        a = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError):
        raise bad(func, param, x, "a numeric array (real numbers, not complex, text or "
                                  "true/false)") from None
    if ndim is not None and a.ndim != ndim:
        raise bad(func, param, a, f"an array of rank {ndim}")
    if a.size == 0:
        raise bad(func, param, a, "a non-empty array")
    if not np.all(np.isfinite(a)):
        n = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise bad(func, param, a, f"finite values (found {n} NaN/inf)")
    if nonneg and np.any(a < 0):
        raise bad(func, param, a, f"values >= 0 (min is {a.min():g})")
    return a


def positive_vec3(func: str, param: str, x) -> np.ndarray:
    a = finite_array(func, param, x, ndim=1)
    if a.shape != (3,) or np.any(a <= 0):
        raise bad(func, param, x, "three positive numbers (x, y, z)")
    return a
