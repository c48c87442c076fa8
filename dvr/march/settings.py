"""The static parameters of a march: everything that selects a compiled kernel.

[`MarchSettings`][dvr.march.settings.MarchSettings] is derived from a volume's geometry, the knot count and the user's
[`dvr.model.RenderSettings`][dvr.model.settings.RenderSettings] ([`MarchSettings.of`][dvr.march.settings.MarchSettings.of]); the marcher reads only it.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..model.settings import RenderSettings

__all__ = ["MarchSettings"]


@dataclass(frozen=True)
class MarchSettings:
    """Static parameters of a march.

    shape_xyz: voxels per axis (nx, ny, nz); spacing, origin: world units, x, y, z;
    step: the world step Δ; knots: R; background: RGB radiance behind the volume;
    early_termination: stop when T < ε (0 disables); double: float64 arithmetic."""

    shape_xyz: tuple
    spacing: tuple
    origin: tuple
    step: float
    knots: int
    background: tuple = (0.0, 0.0, 0.0)
    early_termination: float = 0.0
    double: bool = False

    @staticmethod
    def of(volume, knots: int, settings: RenderSettings | None = None) -> "MarchSettings":
        """The march of ``volume`` with R = ``knots`` under ``settings`` (default
        [`RenderSettings`][dvr.model.settings.RenderSettings]); the world step is ``settings.step · min(spacing)``."""
        s = settings or RenderSettings()
        return MarchSettings(shape_xyz=volume.shape_xyz, spacing=volume.spacing,
                             origin=volume.origin, step=volume.step_length(s.step),
                             knots=int(knots), background=s.background,
                             early_termination=s.ert, double=s.double)
