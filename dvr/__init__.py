"""dvr: differentiable direct volume rendering for transfer-function fitting.

The emission–absorption model of ``docs/theory.md``, rendered with Dr.Jit (CPU via
LLVM, GPU via CUDA) in primal, forward and replayed-reverse mode.

Layers (each imports only the ones above it in this list):

- ``dvr.errors``, ``dvr.interrupts`` — the error messages and the Ctrl-C policy (used by
  every layer);
- ``dvr.model`` — Volume, TransferFunction, Camera, Rays, RenderSettings (NumPy);
- ``dvr.analytic`` — analytic test volumes and transfer functions;
- ``dvr.march`` — the EA step and the passes over it (Dr.Jit);
- ``dvr.render`` — the differentiable entry points (``render_rays``, ``render``);
- ``dvr.io``, ``dvr.jax``, ``dvr.modes``, ``dvr.verify`` — files and scenes, the
  renderer as a JAX function, the other rendering modes, the JAX reference / gradcheck /
  Mitsuba cross-check;
- ``fit`` (a package of its own), then ``dvr.cli``.

The names below are the public API; those that need JAX, Mitsuba or VTK are
imported on first use.
"""

import sys
from importlib import import_module

from . import _llvm  # noqa: F401  (must run before drjit is imported)
from .march import backend, set_backend
from .model import (Camera, Rays, RenderSettings, TransferFunction, Volume, fibonacci_sphere,
                    intersect_box, jitter_offsets, orbit, over, over_premultiplied)
from .render import render, render_rays, render_rays_autodiff

_LAZY = {
    "Scene": "dvr.io", "load_scene": "dvr.io", "save_scene": "dvr.io",
    "load_volume": "dvr.io", "load_transfer": "dvr.io", "save_transfer": "dvr.io",
    "read_exr": "dvr.io", "write_exr": "dvr.io", "write_png": "dvr.io",
    "from_paraview": "dvr.io", "to_paraview": "dvr.io", "read_csv": "dvr.io",
    "write_csv": "dvr.io", "read_slicer_preset": "dvr.io", "write_vp": "dvr.io",
    "render_mode": "dvr.modes", "MODES": "dvr.modes",
    "preintegrate": "dvr.modes.preintegration",
    "read_screenshot": "dvr.io", "read_paraview_state": "dvr.io", "read_paraview_camera": "dvr.io",
    "write_paraview_camera": "dvr.io",
    "DrjitRenderer": "dvr.jax", "jax_render_vjp": "dvr.jax", "jax_render_jvp": "dvr.jax",
    "gradcheck": "dvr.verify.gradcheck",
    "render_vtk": "dvr.verify.vtk", "render_matched": "dvr.verify.vtk",
    "read_vti": "dvr.io", "read_vtk_legacy": "dvr.io",
}


#: public names removed in a round, and what replaces them; each raises an error naming its
#: replacement for one round after (``CHANGELOG.md``)
RENAMED = {
    "make_settings": "dvr.RenderSettings (settings=RenderSettings(step=..., background=..., "
                     "early_termination=..., double=...) for render and render_rays; round 2)",
    "reference": "the module dvr.verify.reference (round 2)",
}

#: modules moved in a round: ``import OLD`` raises ``ModuleNotFoundError`` naming the new one
MOVED_MODULES = {
    "dvr.bridge": "dvr.jax", "dvr.camera": "dvr.model.camera", "dvr.composite": "dvr.model.composite",
    "dvr.crosscheck": "dvr.verify.crosscheck", "dvr.gradcheck": "dvr.verify.gradcheck",
    "dvr.mitsuba": "dvr.verify.mitsuba", "dvr.preintegration": "dvr.modes.preintegration",
    "dvr.presets": "dvr.io.presets", "dvr.reference": "dvr.verify.reference",
    "dvr.scene": "dvr.io.scene", "dvr.shading": "dvr.modes.shading", "dvr.slicing": "dvr.modes.slicing",
    "dvr.splatting": "dvr.modes.splatting", "dvr.transfer": "dvr.model.transfer",
    "dvr.volume": "dvr.model.volume", "dvr.cmd_render": "dvr.cli.render",
    "dvr.cli.report": "fit.report_cli", "dvr.cli.sweep": "fit.sweep_cli",
    "fit.solve": "fit.driver (fit, FitResult) and fit.runners (SOLVERS)",
    "fit.rundir": "dvr.io.rundir", "fit.interrupts": "dvr.interrupts",
}


class _MovedFinder:
    """A ``sys.meta_path`` entry that answers an import of a moved module
    (`MOVED_MODULES`) with an error naming where it went, and nothing else."""

    @staticmethod
    def find_spec(fullname, path=None, target=None):
        if fullname in MOVED_MODULES:
            raise ModuleNotFoundError(f"{fullname} was moved: use {MOVED_MODULES[fullname]} "
                                      "(see CHANGELOG.md)", name=fullname)
        return None


if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedFinder())


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    if name in RENAMED:
        raise AttributeError(f"dvr.{name} was removed: use {RENAMED[name]} (see CHANGELOG.md)")
    if f"dvr.{name}" in MOVED_MODULES:
        raise AttributeError(f"dvr.{name} was moved: use {MOVED_MODULES['dvr.' + name]} "
                             "(see CHANGELOG.md)")
    raise AttributeError(f"module 'dvr' has no attribute {name!r}")


__all__ = [
    "Camera", "Rays", "RenderSettings", "TransferFunction", "Volume", "backend",
    "fibonacci_sphere", "intersect_box", "jitter_offsets", "orbit", "over",
    "over_premultiplied", "render", "render_rays", "render_rays_autodiff", "set_backend",
    *sorted(_LAZY),
]


def __dir__():
    """The module's names, the lazy ones of ``__all__`` included (``dir(dvr)`` lists the
    whole public API before any of it is imported)."""
    return sorted(set(globals()) | set(__all__))
