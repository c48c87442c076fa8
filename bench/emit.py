"""How every benchmark reports: ONE JSON object on the last line of stdout, and the same
line written atomically to ``--out`` when given (``bench/all.sh`` collects them in
``docs/generated/bench/``, which ``docs/figures/make.py --only bench`` turns into tables)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def strict(x):
    """``x`` with every NaN or ±Infinity float (not JSON) replaced by None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [strict(v) for v in x]
    return x


def emit_json(result: dict, out, script: str, argv=None) -> str:
    """Print ``result`` as one JSON line (strict JSON: NaN and Infinity become null) and
    write it to ``out`` (a path, or None); ``command`` records how it was made
    (``python bench/SCRIPT`` and ``argv``, default the process's arguments) unless
    already set."""
    from dvr.io import atomic_write_bytes

    args = sys.argv[1:] if argv is None else argv
    result.setdefault("command", f"python bench/{script} " + " ".join(str(a) for a in args))
    text = json.dumps(strict(result), allow_nan=False)
    if out:
        p = Path(out)
        p.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(p, (text + "\n").encode("utf-8"))
    print(text)
    return text
