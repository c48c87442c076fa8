"""How a run's PSNR and SSIM are written, in one place: the report page, the view figures'
titles and the docs' tables (``docs/figures``) all use these two functions."""

from __future__ import annotations

import math

__all__ = ["fmt_psnr", "fmt_ssim"]


def fmt_psnr(x) -> str:
    """A PSNR for every page and line of a run: ``"29.66 dB"`` (two decimals), ``"∞ dB"``
    for an exact fit (``inf`` or the JSON string ``"inf"``), ``"—"`` for None."""
    if x is None:
        return "—"
    if x == "inf" or (isinstance(x, float) and math.isinf(x) and x > 0):
        return "∞ dB"
    return f"{float(x):.2f} dB"


def fmt_ssim(x) -> str:
    """An SSIM for every page and line of a run: four decimals (``"0.9517"``); within
    5e-5 of 1, where four decimals would print a bare ``"1.0000"``, the gap to 1 instead
    (``"1 − 3.2e-09"``); ``"—"`` for None."""
    if x is None:
        return "—"
    x = float(x)
    if not math.isfinite(x):
        return "—"
    if x < 1 and 1 - x < 5e-5:
        return f"1 − {1 - x:.1e}"
    return f"{x:.4f}"
