"""The over operator with the seed lecture's worked example (``docs/theory.md`` §7).

The lecture composites green (0, 1, 0), a_f = 0.4 over red (1, 0, 0), a_b = 0.9:
    red   = 0.4·0 + 0.6·0.9·1 = 0.54,  green = 0.4·1 + 0.6·0.9·0 = 0.4,  blue = 0,
    a     = 0.4 + 0.6·0.9 = 0.94.
Then cyan (0, 1, 1), a = 0.4 in front of that result. The result of the first step is
opacity-weighted, so the stack continues with C = C_f + (1 − a_f)·C_b:
    (0.4·0 + 0.6·0.54, 0.4·1 + 0.6·0.4, 0.4·1 + 0.6·0) = (0.324, 0.64, 0.4),  a = 0.964.
The slide prints (0.30, 0.23, 0.40): its red 0.6·0.94·0.54 = 0.305 weights the already
weighted colour by a_b = 0.94 a second time, and its green 0.6·0.94·0.4 = 0.23 also drops
the front term 0.4·1. Both readings are reproduced below, so the difference is explicit.
"""

import numpy as np
import pytest

from dvr import over, over_premultiplied

GREEN, RED, CYAN = (0, 1, 0), (1, 0, 0), (0, 1, 1)


def test_green_over_red():
    c, a = over(GREEN, 0.4, RED, 0.9)
    np.testing.assert_allclose(c, (0.54, 0.4, 0.0), atol=1e-12)
    assert a == pytest.approx(0.94)


def test_cyan_in_front_of_the_stack():
    c1, a1 = over(GREEN, 0.4, RED, 0.9)
    C, a = over_premultiplied(0.4 * np.array(CYAN), 0.4, c1, a1)
    np.testing.assert_allclose(C, (0.324, 0.64, 0.4), atol=1e-12)
    assert a == pytest.approx(0.964)


def test_the_slides_numbers_and_why_they_differ():
    c1, a1 = over(GREEN, 0.4, RED, 0.9)
    # Reading the weighted result as an unweighted colour of opacity 0.94 (the slide's red):
    c_slide, a_slide = over(CYAN, 0.4, c1, a1)
    assert c_slide[0] == pytest.approx(0.6 * 0.94 * 0.54)
    assert round(c_slide[0], 2) == 0.30 and c_slide[2] == pytest.approx(0.4)
    assert a_slide == pytest.approx(0.964)
    # The slide's green 0.23 is that reading without the front term 0.4·1:
    assert round(c_slide[1] - 0.4 * 1.0, 2) == 0.23
    # ... while the correct composite has green 0.64.
    C, _ = over_premultiplied(0.4 * np.array(CYAN), 0.4, c1, a1)
    assert C[1] == pytest.approx(0.64)


def test_order_matters():
    c1, a1 = over(GREEN, 0.4, RED, 0.9)
    front, _ = over_premultiplied(0.4 * np.array(CYAN), 0.4, c1, a1)
    back, a_back = over_premultiplied(c1, a1, 0.4 * np.array(CYAN), 0.4)
    assert a_back == pytest.approx(0.964)  # opacity is symmetric ...
    assert not np.allclose(front, back)    # ... colour is not
    np.testing.assert_allclose(back, (0.54, 0.4 + 0.06 * 0.4, 0.06 * 0.4), atol=1e-12)


def test_ray_caster_step_is_the_over_operator():
    """One EA step of opacity α = 1 − e^{−κδ} and colour q/κ is ``over`` with that α."""
    kappa, delta, q = 0.7, 0.5, np.array([0.2, 0.4, 0.6])
    alpha = 1 - np.exp(-kappa * delta)
    c, a = over(q / kappa, alpha, RED, 0.9)
    C_ea = q * (1 - np.exp(-kappa * delta)) / kappa + (1 - alpha) * 0.9 * np.array(RED)
    np.testing.assert_allclose(c, C_ea, rtol=1e-12)
