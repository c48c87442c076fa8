"""Targets that Mitsuba 3 rendered (Monte Carlo, ``dvr_emission``) are recovered within
their error bars.

The analytic phantom with an affine TF (κ = 0.3·s, q = (0.2, 0.15, 0.1)·s: the case where
Mitsuba's per-voxel TF and dvr's TF of interpolated s agree exactly, and a linear function
is in the null space of the curvature prior), 4 views of 32² at 1024 samples per pixel in
16 batches along dvr's own pixel-centre rays, whose spread gives every pixel its noise
(``fit.synthetic.mitsuba_targets``; alpha from an independent transmittance run). Bars:
TF error ≤ 3 % and at least 95 % of the identifiable knot values within 3 sigma of the
truth.
"""

from __future__ import annotations

import numpy as np

import dvr
from dvr.io import scene_from_dict
from fit.driver import fit
from fit.problem import FitProblem
from fit.synthetic import mitsuba_targets

DOC = {"volume": {"analytic": "gaussian_blobs", "shape": [24, 24, 24], "range": [0.0, 1.0]},
       "transfer": {"points": [0.0, 1.0], "absorption": [0.0, 0.3],
                    "emission": [[0.0, 0.0, 0.0], [0.2, 0.15, 0.1]], "knots": 64},
       "render": {"width": 32, "height": 32, "step": 0.5},
       "views": {"kind": "orbit", "count": 4, "distance": 1.6, "elevation": 25.0}}


def test_mitsuba_targets_within_their_error_bars():
    sc = scene_from_dict(DOC)
    images, noise = mitsuba_targets(sc, sc.cameras, spp=1024, batches=16, seed=0)
    p = FitProblem(sc.volume, sc.cameras, images, knots=64, settings=sc.settings,
                   true_tf=sc.transfer, noise=noise)
    res = fit(p, "lm", progress=False)
    e = p.tf_error(res.tf)
    z = p.sigma_distances(res)
    print(f"\nMitsuba targets: TF error kappa {e['kappa']:.4f} q {e['q']:.4f}; "
          f"{z.size} identifiable values, within 1/2/3 sigma: {np.mean(z <= 1):.2f}/"
          f"{np.mean(z <= 2):.2f}/{np.mean(z <= 3):.2f}; lambda {res.evidence['lam']:.2e}")
    assert e["kappa"] <= 0.03 and e["q"] <= 0.03
    assert z.size > 50 and np.mean(z <= 3) >= 0.95
    assert isinstance(res.tf, dvr.TransferFunction)
