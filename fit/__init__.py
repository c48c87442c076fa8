"""fit: recover emission q(s) and absorption κ(s) of a transfer function from images.

- :class:`fit.problem.FitProblem` — volume, cameras, targets (EXR files or rendered from
  a known TF), softplus-parametrised unknowns, residuals, sampled-value histogram;
- :func:`fit.solve.fit` — LM / GN / BFGS (optimistix) on the Dr.Jit renderer, the
  DiffDVR Adam baseline, LM on the pure-JAX reference; checkpoints, Ctrl-C, resume;
- :func:`fit.report.write_report` — ``transfer.toml``, ``metrics.json`` and plots;
- :mod:`fit.cli` — ``dvr fit SCENE --out RUN_DIR``.

See ``docs/fitting.md``. Names are imported lazily (``import fit`` loads nothing heavy).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "FitProblem": "fit.problem", "load_targets": "fit.problem",
    "sample_histogram": "fit.problem",
    "fit": "fit.solve", "FitResult": "fit.solve", "SOLVERS": "fit.solve",
    "write_report": "fit.report", "evaluate": "fit.report",
    "psnr": "fit.metrics", "ssim": "fit.metrics", "tf_error": "fit.metrics",
    "save_checkpoint": "fit.checkpoint", "load_checkpoint": "fit.checkpoint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        mod = importlib.import_module(_EXPORTS[name])
        return getattr(mod, name)
    raise AttributeError(f"module 'fit' has no attribute {name!r}")
