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

__all__ = ["save_checkpoint", "load_checkpoint", "check_checkpoint", "CHECKPOINT_NAME"]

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
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (ValueError, RecursionError) as e:
        raise bad("load_checkpoint", "path", str(path),
                  f"a fit checkpoint whose 'meta' entry is JSON ({p.name}'s is not: {e}; run "
                  "with --overwrite to start again)") from None
    if not isinstance(meta, dict):
        raise bad("load_checkpoint", "path", str(path),
                  f"a fit checkpoint whose 'meta' entry is a JSON object ({p.name}'s is a "
                  f"{type(meta).__name__}; run with --overwrite to start again)")
    return meta, arrays


def _number(x, *, integer=False, low=None) -> bool:
    if isinstance(x, bool):
        return False
    if integer:
        return isinstance(x, int) and (low is None or x >= low)
    if isinstance(x, str):  # how save_checkpoint writes ±inf
        return x in ("inf", "-inf")
    return isinstance(x, (int, float)) and (low is None or x >= low)


#: what [`check_checkpoint`][fit.checkpoint.check_checkpoint] asks of meta: key → (what it is, test)
_META = {
    "iteration": ("an integer >= 0", lambda x: _number(x, integer=True, low=0)),
    "best_iteration": ("an integer >= 0", lambda x: _number(x, integer=True, low=0)),
    "best_loss": ("a number", _number),
    "lam": ("a number >= 0", lambda x: _number(x, low=0) and x != "-inf"),
    "n_state": ("an integer >= 0", lambda x: _number(x, integer=True, low=0)),
}
_META_OPTIONAL = {
    "round": ("an integer >= 0", lambda x: _number(x, integer=True, low=0)),
    "history": ("a list", lambda x: isinstance(x, list) and all(isinstance(h, dict) for h in x)),
    "rounds": ("a list", lambda x: isinstance(x, list) and all(isinstance(h, dict) for h in x)),
    "renderer_calls": ("a table of counts",
                       lambda x: isinstance(x, dict) and all(_number(v, integer=True) for v in x.values())),
    "solve_seconds": ("a number >= 0", lambda x: _number(x, low=0)),
    "solve_cpu_seconds": ("a number >= 0", lambda x: _number(x, low=0)),
    "robust_scale": ("a number > 0 or null",
                     lambda x: x is None or (_number(x) and not isinstance(x, str) and x > 0)),
    "gain": ("a number > 0 or null",
             lambda x: x is None or (_number(x) and not isinstance(x, str) and x > 0)),
}


def check_checkpoint(path, meta: dict, arrays: dict, n_free: int, z_shape: tuple) -> None:
    """Check that a checkpoint read by [`load_checkpoint`][fit.checkpoint.load_checkpoint] holds what a resumed fit
    needs: the meta keys of `_META` with their types, arrays ``y`` and ``y_best`` of
    ``n_free`` finite values, ``z_fixed`` of shape ``z_shape`` and ``state_000 …`` up to
    ``n_state``. Else ``ValueError`` naming ``--resume``, the file and what is wrong."""
    def no(why):
        return bad("fit", "resume", str(path), f"a checkpoint a fit can continue from "
                                               f"({Path(path).name}: {why}; run with "
                                               "--overwrite to start again)")

    for key, (what, ok) in _META.items():
        if key not in meta:
            raise no(f"its meta has no {key!r}")
        if not ok(meta[key]):
            raise no(f"its meta {key!r} is {meta[key]!r}, not {what}")
    for key, (what, ok) in _META_OPTIONAL.items():
        if key in meta and not ok(meta[key]):
            raise no(f"its meta {key!r} is {str(meta[key])[:40]!r}, not {what}")
    want = {"y": (n_free,), "y_best": (n_free,), "z_fixed": tuple(z_shape)}
    want.update({f"state_{i:03d}": None for i in range(meta["n_state"])})
    for key, shape in want.items():
        if key not in arrays:
            raise no(f"it has no array {key!r}")
        a = arrays[key]
        if shape is None:
            continue
        if a.dtype.kind not in "fiu" or a.shape != shape:
            raise no(f"its {key!r} is an array of shape {a.shape} and dtype {a.dtype}, "
                     f"this problem needs shape {shape}")
        if not np.all(np.isfinite(a)):
            raise no(f"its {key!r} holds NaN or inf")
