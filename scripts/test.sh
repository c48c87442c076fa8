#!/usr/bin/env bash
# Sets itself up, then runs the test suite. Extra arguments go to pytest.
# The tests run in DVR_TEST_WORKERS processes (default 2, pytest-xdist, one test file per
# process at a time); DVR_TEST_WORKERS=0 runs them in this one.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup.sh"
cd "$ROOT"
WORKERS="${DVR_TEST_WORKERS:-2}"
if [[ "$WORKERS" == "0" ]]; then
  exec .venv/bin/python -m pytest "$@"
fi
# a short temporary root: error messages that quote a test's file paths stay whole
BASE="$(mktemp -d /tmp/dvrt.XXXXXX)"
exec .venv/bin/python -m pytest -n "$WORKERS" --dist loadfile --basetemp "$BASE" "$@"
