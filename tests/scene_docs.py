"""Scene documents several tests build. Tests live in folders that mirror the packages
(``tests/model``, ``tests/march``, …); ``pyproject.toml`` puts ``tests/`` on the path
(``pythonpath``), so ``from scene_docs import make_analytic_doc`` works in every test."""

from __future__ import annotations


def make_analytic_doc(**over) -> dict:
    """A small analytic scene (10×8×6 Gaussian blobs, 3 knots, 3 orbit views of 12×10);
    keyword ``over`` replaces (or, with None, removes) top-level tables."""
    doc = {"volume": {"analytic": "gaussian_blobs", "shape": [10, 8, 6]},
           "transfer": {"absorption": [0.0, 0.5, 1.0], "emission": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]},
           "render": {"width": 12, "height": 10},
           "views": {"kind": "orbit", "count": 3}}
    for k, v in over.items():
        if v is None:
            doc.pop(k, None)
        else:
            doc[k] = v
    return doc

