"""The main job, timed end to end: ``dvr fit scenes/ct_head.toml`` into a fresh folder.

    .venv/bin/python bench/main_job.py [--out FILE]

Runs the command ``scripts/main.sh`` runs (in a new process, into a temporary run folder)
and prints ONE JSON line: the end-to-end seconds of the process (start-up, scene, targets,
histograms, the fit, the report), the fit's own times from ``metrics.json``
(``solve_time_s``: solver work after the set-up; ``compile_time_s``; ``wall_time_s``:
``fit()`` altogether), iterations, status, training and held-out PSNR/SSIM, the TF errors,
the rounds of λ, the unobserved and non-identifiable knots and the size of
``report.html`` — the numbers ``docs/fitting.md`` quotes for the main job.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from emit import emit_json  # noqa: E402  (bench/emit.py: one JSON line, --out)

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the JSON line here")
    a = ap.parse_args()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "ct_head"
        cmd = [str(ROOT / ".venv" / "bin" / "dvr"), "fit", "scenes/ct_head.toml", "--out", str(run),
               "--no-progress"]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            print(p.stderr[-3000:], file=sys.stderr)
            return p.returncode
        m = json.loads((run / "metrics.json").read_text())
        report = run / "report.html"
        unc = m.get("uncertainty") or {}
        ev = m.get("evidence") or {}
        out = {
            "job": "dvr fit scenes/ct_head.toml --out RUN (what scripts/main.sh runs)",
            "end_to_end_seconds": round(wall, 2),
            "fit_wall_seconds": m.get("wall_time_s"), "solve_seconds": m.get("solve_time_s"),
            "compile_seconds": m.get("compile_time_s"), "iterations": m.get("iterations"),
            "status": m.get("status"), "solver": m.get("solver"),
            "train": m.get("train"), "heldout": m.get("heldout"), "tf_error": m.get("tf_error"),
            "unobserved_knots": m.get("unobserved_knots"),
            "not_identifiable_knots": [i for i, ok in enumerate(unc.get("identifiable") or []) if not ok],
            "rounds": ev.get("rounds"), "lam": ev.get("lam"), "sigma": ev.get("sigma"),
            "report_html_bytes": report.stat().st_size if report.is_file() else None,
            "last_stdout_line": p.stdout.strip().splitlines()[-1].replace(str(run), "RUN"),
            "machine": {"cpus": os.cpu_count(), "load_average": [round(x, 2) for x in load0],
                        "load_average_at_end": [round(x, 2) for x in os.getloadavg()]},
        }
    emit_json(out, a.out, "main_job.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
