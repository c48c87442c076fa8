"""The over operator (Porter & Duff 1984), as in the lecture (``docs/theory.md`` §7).

``over(c_f, a_f, c_b, a_b)`` composites a front layer of (not opacity-weighted) colour
``c_f`` and opacity ``a_f`` over a back layer:

    c = a_f·c_f + (1 − a_f)·a_b·c_b,   a = a_f + (1 − a_f)·a_b

and returns the opacity-weighted colour ``c`` with ``a``. Green (0, 1, 0), a = 0.4 over
red (1, 0, 0), a = 0.9 gives ((0.54, 0.4, 0), 0.94).

``over_premultiplied(C_f, a_f, C_b, a_b)`` takes opacity-weighted colours:
``C = C_f + (1 − a_f)·C_b``; it is what stacks more than two layers (and what the ray
caster's front-to-back loop does each step).
"""

from __future__ import annotations

import numpy as np


def over(c_f, a_f, c_b, a_b):
    """Front ``(c_f, a_f)`` over back ``(c_b, a_b)``; colours (3,) in [0, 1], not weighted.
    Returns ``(opacity-weighted colour (3,), alpha)``."""
    c_f, c_b = np.asarray(c_f, float), np.asarray(c_b, float)
    return a_f * c_f + (1 - a_f) * a_b * c_b, a_f + (1 - a_f) * a_b


def over_premultiplied(C_f, a_f, C_b, a_b):
    """Front ``(C_f, a_f)`` over back ``(C_b, a_b)`` with opacity-weighted colours."""
    C_f, C_b = np.asarray(C_f, float), np.asarray(C_b, float)
    return C_f + (1 - a_f) * C_b, a_f + (1 - a_f) * a_b
