"""PSNR and SSIM (``fit.metrics``) on known cases."""

from __future__ import annotations

import numpy as np
import pytest

from fit.metrics import psnr, ssim

def test_psnr_ssim():
    rng = np.random.default_rng(1)
    a = rng.random((2, 20, 20, 4)).astype(np.float32)
    assert psnr(a, a) == float("inf") and ssim(a, a) == pytest.approx(1.0)
    b = a.copy()
    b[..., :3] += 0.01
    assert psnr(b, a, peak=1.0) == pytest.approx(40.0, abs=1e-3)
    noisy = a + 0.1 * rng.standard_normal(a.shape).astype(np.float32)
    assert 0 < ssim(noisy, a) < ssim(0.5 * (noisy + a), a) < 1
    assert ssim(b, a) == pytest.approx(ssim(a, b), rel=1e-6)
