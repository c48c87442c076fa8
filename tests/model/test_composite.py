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
    """dvr's render of one step through a slab of constant κ and q in front of the
    background 0.9·red equals ``over`` of the step's opacity α = 1 − e^{−κδ} and colour
    q/κ over red of opacity 0.9 (theory §7: RGB = C + T·background is the over
    operator with an opaque back layer)."""
    import dvr

    kappa, delta, q = 0.7, 0.5, np.array([0.2, 0.4, 0.6])
    vol = dvr.Volume(np.zeros((2, 2, 2), np.float32), spacing=(1.0, 1.0, delta / 2),
                     value_range=(0.0, 1.0))
    cam = dvr.Camera((1.0, 1.0, 5.0), (1.0, 1.0, 0.0), up=(0, 1, 0), width=2, height_px=2,
                     projection="orthographic", height=1.0)
    tf = dvr.TransferFunction.constant(q, kappa)
    img = dvr.render(vol, tf, cam, step=100.0, background=0.9 * np.array(RED))  # one step
    c, a = over(q / kappa, 1 - np.exp(-kappa * delta), RED, 0.9)
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(c, (2, 2, 3)), rtol=1e-6)
    # alpha: the render's own (the slab alone), over's includes the opaque back layer
    np.testing.assert_allclose(img[..., 3], 1 - np.exp(-kappa * delta), rtol=1e-6)
    assert a == pytest.approx(1 - np.exp(-kappa * delta) * (1 - 0.9))
