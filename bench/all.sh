#!/usr/bin/env bash
# Every benchmark whose numbers the docs quote, one after the other (never two at once:
# they time the same two cores), each writing its JSON line to DIR (default
# docs/generated/bench). Then `docs/figures/make.py --only bench` turns them into the
# tables and figures of docs/benchmarks.md and docs/fitting.md.
#
#     bash bench/all.sh [DIR] [--tune]     # --tune: also redo the Adam tuning (~20 min)
#
# About 1.5 hours on the 2-core machine (the LM-JAX run alone is capped at 15 minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
DIR=${1:-docs/generated/bench}
mkdir -p "$DIR"
PY=.venv/bin/python
run() { local name=$1; shift; echo "== $name: $*" >&2; "$PY" "$@" --out "$DIR/$name.json" | tail -c 300; echo; }
if [[ " $* " == *" --tune "* || ! -f "$DIR/adam_tuning.json" ]]; then
  run adam_tuning bench/fit.py --tune-adam --no-progress
fi
run main_job bench/main_job.py
run render bench/render.py
run bridge bench/bridge.py
run fit bench/fit.py --no-progress --adam-tuning "$DIR/adam_tuning.json"
run fit_diffdvr bench/fit.py --size diffdvr --no-progress
run scaling bench/scaling.py
run jacobian_paths bench/fit.py --jacobian-paths --no-progress
run tau_sweep bench/fit.py --tau-sweep --no-progress
run lambda_sweep bench/fit.py --lambda-sweep --no-progress
run illposed bench/fit.py --illposed --no-progress
run foreign bench/foreign.py
run vtk bench/vtk.py --step-study
