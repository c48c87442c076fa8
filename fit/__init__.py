"""fit: recover emission q(s) and absorption κ(s) of a transfer function from images.

Modules, one idea each (``docs/fitting.md``):

- ``problem.py`` — [`FitProblem`][fit.problem.FitProblem]: volume, cameras, targets, scales, residuals;
  ``targets.py`` reading and checking target images; ``sampling.py`` where rays sample s;
- ``params.py`` — the softplus map and the prior (NumPy and JAX from one formula);
- ``model.py`` — the image term on Dr.Jit: residuals, Jacobian, normal equations;
- ``objectives.py`` — what each solver minimises, as JAX functions;
- ``runners.py`` — one runner per solver family (optimistix, Adam);
- ``driver.py`` — [`fit`][fit]: the loop, checkpoints (``checkpoint.py``), Ctrl-C
  (``dvr.interrupts``), budgets;
- ``metrics.py``, ``formats.py``, ``report.py`` — PSNR/SSIM/TF errors, how PSNR and SSIM are
  written, and the run folder (written
  through ``dvr.io.rundir``); ``html_report.py`` and ``report_cli.py`` — ``report.html``
  and ``dvr report RUN``;
- ``distributed.py`` — data-parallel fits on Ray (``--workers N``, ``--ray-address``);
  ``sweep.py`` — ``dvr sweep``: independent fits over a grid of options;
- ``cli.py`` — ``dvr fit SCENE --out RUN_DIR``; ``sweep_cli.py`` — ``dvr sweep``.

Names are imported lazily (``import fit`` loads nothing heavy).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "FitProblem": "fit.problem", "load_targets": "fit.targets",
    "read_targets": "fit.targets", "Targets": "fit.targets", "mask_weights": "fit.targets",
    "sample_histogram": "fit.sampling", "Parametrisation": "fit.params",
    "fit": "fit.driver", "FitResult": "fit.driver", "SOLVERS": "fit.runners",
    "DrjitModel": "fit.model",
    "write_report": "fit.report", "evaluate": "fit.report",
    "psnr": "fit.metrics", "ssim": "fit.metrics", "tf_error": "fit.metrics",
    "save_checkpoint": "fit.checkpoint", "load_checkpoint": "fit.checkpoint",
    "sharded_evaluator": "fit.distributed", "ray_session": "fit.distributed",
    "run_sweep": "fit.sweep",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        mod = importlib.import_module(_EXPORTS[name])
        return getattr(mod, name)
    raise AttributeError(f"module 'fit' has no attribute {name!r}")


def __dir__():
    """The package's names, the lazy ones of ``__all__`` included (``dir(fit)`` lists the
    public API before any module is imported)."""
    return sorted(set(globals()) | set(__all__))
