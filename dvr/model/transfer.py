"""Piecewise-linear transfer functions: emission q(s) (RGB) and absorption κ(s).

``docs/theory.md`` section 3: R ≥ 2 uniform knots ``s_k = k/(R − 1)``; between knots the
values are linear; ``q`` is radiance per world unit (R×3, ≥ 0), ``κ`` is per world unit
(R, ≥ 0).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from ..errors import bad, finite_array


@dataclass(frozen=True)
class TransferFunction:
    """Knot values of q (``emission``, float64 ``(R, 3)``) and κ (``absorption``, ``(R,)``)."""

    emission: np.ndarray
    absorption: np.ndarray

    def __post_init__(self):
        f = "TransferFunction"
        q = finite_array(f, "emission", self.emission, nonneg=True)
        if q.ndim == 1:
            q = np.repeat(q[:, None], 3, axis=1)
        if q.ndim != 2 or q.shape[1] != 3:
            raise bad(f, "emission", q, "an (R, 3) array of RGB rows (or (R,) for grey)")
        k = finite_array(f, "absorption", self.absorption, ndim=1, nonneg=True)
        if k.shape[0] < 2:
            raise bad(f, "absorption", k, "at least 2 knots")
        if q.shape[0] != k.shape[0]:
            raise bad(f, "emission", q, f"as many rows as absorption has knots ({k.shape[0]})")
        object.__setattr__(self, "emission", q)
        object.__setattr__(self, "absorption", k)

    @property
    def knots(self) -> int:
        return int(self.absorption.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """Knot positions ``s_k = k/(R − 1)``."""
        return np.linspace(0.0, 1.0, self.knots)

    # -- construction -----------------------------------------------------------------
    @staticmethod
    def from_control_points(points, emission, absorption, knots: int = 64) -> "TransferFunction":
        """Bake non-uniform control points to ``knots`` uniform knots.

        Args:
            points: increasing s positions in [0, 1], shape (P,).
            emission: (P, 3) RGB values at the points.
            absorption: (P,) values at the points.
        Values are linear between points and constant beyond the first and last.
        """
        f = "TransferFunction.from_control_points"
        s = finite_array(f, "points", points, ndim=1)
        if np.any(np.diff(s) <= 0) or s.min() < 0 or s.max() > 1:
            raise bad(f, "points", points, "strictly increasing positions within [0, 1]")
        q = finite_array(f, "emission", emission, ndim=2, nonneg=True)
        k = finite_array(f, "absorption", absorption, ndim=1, nonneg=True)
        if q.shape != (s.size, 3) or k.shape != (s.size,):
            raise bad(f, "emission/absorption", (q.shape, k.shape), f"shapes ({s.size}, 3) and ({s.size},)")
        knots = check_knots(f, "knots", knots)
        sk = np.linspace(0.0, 1.0, knots)
        qk = np.stack([np.interp(sk, s, q[:, c]) for c in range(3)], axis=1)
        return TransferFunction(qk, np.interp(sk, s, k))

    @staticmethod
    def constant(emission, absorption, knots: int = 2) -> "TransferFunction":
        """The same q (RGB, or one grey value) and κ at every one of ``knots`` knots."""
        knots = check_knots("TransferFunction.constant", "knots", knots)
        q = np.broadcast_to(np.asarray(emission, dtype=np.float64), (3,))
        return TransferFunction(np.tile(q, (knots, 1)), np.full(knots, float(absorption)))

    def resampled(self, knots: int) -> "TransferFunction":
        """The same piecewise-linear function read at ``knots`` uniform knots."""
        sk = np.linspace(0.0, 1.0, check_knots("TransferFunction.resampled", "knots", knots))
        return TransferFunction(self.emission_at(sk), self.absorption_at(sk))

    # -- evaluation (NumPy, float64; the renderers have their own) ---------------------
    def _segment(self, s):
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
        u = s * (self.knots - 1)
        k = np.minimum(np.floor(u).astype(np.int64), self.knots - 2)
        return k, u - k

    def absorption_at(self, s) -> np.ndarray:
        """κ(s) for an array of s, same shape."""
        k, f = self._segment(s)
        return (1 - f) * self.absorption[k] + f * self.absorption[k + 1]

    def emission_at(self, s) -> np.ndarray:
        """q(s), shape ``s.shape + (3,)``."""
        k, f = self._segment(s)
        return (1 - f)[..., None] * self.emission[k] + f[..., None] * self.emission[k + 1]

    # -- tables (files: dvr.io.load_transfer / save_transfer) --------------------------
    def to_dict(self) -> dict:
        """The scene file's ``[transfer]`` table."""
        return {"absorption": [float(v) for v in self.absorption],
                "emission": [[float(c) for c in row] for row in self.emission]}

    @staticmethod
    def from_dict(table: dict, where: str = "[transfer]") -> "TransferFunction":
        """Read a ``[transfer]`` table: ``absorption``/``emission`` knot lists, or
        ``points`` + ``absorption`` + ``emission`` control points with optional ``knots``."""
        f = "TransferFunction.from_dict"
        if not isinstance(table, dict):
            raise bad(f, where, table, "a table with 'absorption' and 'emission' keys")
        allowed = {"absorption", "emission", "points", "knots"}
        extra = set(table) - allowed
        if extra:
            raise bad(f, where, sorted(extra), f"keys among {sorted(allowed)}")
        for key in ("absorption", "emission"):
            if key not in table:
                raise bad(f, where, sorted(table), f"a table with an '{key}' key")
        if "points" in table:
            return TransferFunction.from_control_points(
                table["points"], table["emission"], table["absorption"],
                check_knots(f, where + ".knots", table.get("knots", 64)))
        if "knots" in table:
            raise bad(f, where + ".knots", table["knots"], "'knots' only together with 'points'")
        return TransferFunction(table["emission"], table["absorption"])


#: the most knots a transfer function may have (a table of 4R floats; a fit's matrices are
#: 4R × 4R, so fits are bounded by memory well below this)
MAX_KNOTS = 65536


def check_knots(func: str, param: str, knots) -> int:
    """``knots`` as an int 2 <= R <= `MAX_KNOTS`; anything else (2.7, "64", [3],
    True, 1e8) is an error."""
    if isinstance(knots, bool) or not isinstance(knots, numbers.Integral) or not 2 <= knots <= MAX_KNOTS:
        raise bad(func, param, knots, f"an integer number of knots R from 2 to {MAX_KNOTS:,}")
    return int(knots)
