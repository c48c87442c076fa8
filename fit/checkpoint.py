"""Checkpoints of a fit: one ``.npz`` file, written atomically after every iteration.

Contents: ``meta`` (a JSON string: solver, iteration, best loss and iteration, history,
elapsed solve time, renderer-call counts, the fingerprint of the problem and options)
and arrays ``y`` (the current iterate, free unknowns), ``y_best``, ``z_fixed`` (all
pre-activations, fixed knots included) and the solver state: ``state_000 …`` (the array
leaves of an optimistix solver state, restored into a freshly initialised state of the
same structure) or ``adam_m``, ``adam_v`` (Adam's moments; the step count is in meta).
A reader never sees a half-written file (``dvr.io.atomic_path``).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from dvr.errors import bad
from dvr.io import atomic_path

__all__ = ["save_checkpoint", "load_checkpoint", "CHECKPOINT_NAME"]

CHECKPOINT_NAME = "checkpoint.npz"


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else (None if np.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def save_checkpoint(path, meta: dict, arrays: dict) -> None:
    """Write ``meta`` (JSON-able) and named arrays to ``path`` (``.npz``) atomically."""
    p = Path(path)
    if p.suffix != ".npz":
        raise bad("save_checkpoint", "path", str(path), "a file name ending in .npz")
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["meta"] = np.array(json.dumps(_jsonable(meta)))
    with atomic_path(p) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **payload)
            fh.flush()


def load_checkpoint(path) -> tuple[dict, dict]:
    """Read a checkpoint: ``(meta, arrays)``. A missing file is ``FileNotFoundError``, a
    file that is not a checkpoint ``ValueError``."""
    p = Path(path)
    if not p.is_file():
        raise bad("load_checkpoint", "path", str(path),
                  "an existing checkpoint (run without --resume first)", FileNotFoundError)
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as e:  # not an .npz
        raise bad("load_checkpoint", "path", str(path), f"a readable .npz checkpoint ({e})") from e
    if "meta" not in arrays:
        raise bad("load_checkpoint", "path", str(path), "a fit checkpoint (it has no 'meta' entry)")
    meta = json.loads(str(arrays.pop("meta")))
    return meta, arrays
