#!/usr/bin/env bash
# Sets itself up, then runs the main job: a transfer-function fit on the bundled CT head
# (targets rendered from a skin-and-bone transfer function at 8 views, flat start).
#
#     bash scripts/main.sh [RUN_DIR [dvr fit options...]]
#
# Without RUN_DIR it writes runs/ct_head, or runs/ct_head-2, -3, ... when that one is
# taken: a finished run is never overwritten (dvr fit refuses a used folder; pass
# --resume or --overwrite after RUN_DIR to continue or redo one).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup.sh"
cd "$ROOT"
if [[ $# -ge 1 ]]; then
  OUT="$1"
  shift
else
  OUT="$ROOT/runs/ct_head"
  n=2
  while [[ -e "$OUT" ]]; do OUT="$ROOT/runs/ct_head-$n"; n=$((n + 1)); done
fi
exec .venv/bin/dvr fit scenes/ct_head.toml --out "$OUT" "$@"
