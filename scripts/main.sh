#!/usr/bin/env bash
# Sets itself up, then runs the main job: a transfer-function fit on the bundled CT head
# (targets rendered from a skin-and-bone transfer function at 8 views, flat start).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup.sh"
cd "$ROOT"
OUT="${1:-$ROOT/runs/ct_head}"
exec .venv/bin/dvr fit scenes/ct_head.toml --out "$OUT"
