"""The marcher: the emission–absorption step and the passes over it, in Dr.Jit.

- ``backend.py`` — the Dr.Jit backend (LLVM/CUDA), array types, device copies of grids
  and rays;
- ``settings.py`` — [`MarchSettings`][dvr.march.settings.MarchSettings], the static parameters of a compiled kernel;
- ``step.py`` — one EA step: trilinear sample, TF lookup, φ/φ′, contribution, adjoint and
  tangent terms;
- ``paths.py`` — what a pass walks: rays through the grid, or linear-s segments;
- ``passes.py`` — primal, replayed adjoint, forward (tangent) and Jacobian passes.
"""

from .backend import (CompileClock, LanePermutation, Ray, backend, device_floats, device_grid, device_rays,
                      lane_order, lanes_for, rgba_numpy, set_backend, types)
from .passes import (EA, JACOBIAN_COLUMNS, Material, adjoint, jacobian, primal,
                     sample_counts, tangent, visibility)
from .paths import Segments, VolumeRays
from .settings import MarchSettings
from .step import ea_step, gather_hat, pack_table, phi_series, sample_s, scatter_hat, tf_lookup

__all__ = ["CompileClock", "EA", "JACOBIAN_COLUMNS", "LanePermutation", "MarchSettings", "Material", "Ray",
           "Segments", "lane_order", "lanes_for",
           "VolumeRays", "adjoint", "backend", "device_floats", "device_grid", "device_rays",
           "ea_step", "gather_hat", "jacobian", "pack_table", "phi_series", "primal",
           "rgba_numpy", "sample_counts", "sample_s", "scatter_hat", "set_backend", "tangent", "tf_lookup",
           "types", "visibility"]
