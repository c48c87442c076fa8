#!/usr/bin/env bash
# Idempotent set-up: a libLLVM that Dr.Jit accepts (>= 16), Debian's chromium for the
# browser tests, a virtual environment in .venv at the repository root, and the project
# installed into it (editable) with the test, ray and vtk extras (Ray: dvr fit --workers,
# dvr sweep --workers, and their tests on a real local cluster).
# Sourced by scripts/main.sh and scripts/test.sh; safe to run again.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

find_llvm() {
    # Newest libLLVM >= 16 among the usual places.
    local v f
    for v in 20 19 18 17 16; do
        for f in /usr/lib/x86_64-linux-gnu/libLLVM-$v.so /usr/lib/x86_64-linux-gnu/libLLVM.so.$v.1 \
                 /usr/lib/aarch64-linux-gnu/libLLVM-$v.so /usr/lib/aarch64-linux-gnu/libLLVM.so.$v.1 \
                 /usr/lib/llvm-$v/lib/libLLVM.so /usr/lib/llvm-$v/lib/libLLVM-$v.so \
                 /usr/local/opt/llvm/lib/libLLVM.dylib; do
            [ -e "$f" ] && { echo "$f"; return 0; }
        done
    done
    return 1
}

if [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && [ -e "${DRJIT_LIBLLVM_PATH}" ]; then
    LLVM="$DRJIT_LIBLLVM_PATH"
elif LLVM="$(find_llvm)"; then
    :
else
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        echo "[dvr setup] installing libllvm19 with apt-get (Dr.Jit needs libLLVM >= 16)" >&2
        apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
        LLVM="$(find_llvm)" || true
    fi
    if [ -z "${LLVM:-}" ]; then
        cat >&2 <<'MSG'
[dvr setup] ERROR: no libLLVM >= 16 found, and it cannot be installed here (needs root and apt-get).
Dr.Jit's CPU backend needs libLLVM 16 or newer (Debian 12's libLLVM 15 aborts with
"LLVM ERROR: Cannot select ... fminimum"; 14 is refused as too old). Do one of:
  * as root on Debian/Ubuntu:  apt-get update && apt-get install libllvm19
  * conda:                     conda install -c conda-forge 'llvmdev>=16'
  * macOS:                     brew install llvm
then, if it is not in a standard place:
  export DRJIT_LIBLLVM_PATH=/path/to/libLLVM.so   # (libLLVM.dylib on macOS)
and run this command again.
MSG
        exit 3
    fi
fi
export DRJIT_LIBLLVM_PATH="$LLVM"

# Headless Chromium for the browser tests (tests/browser.py: the docs site and the fit
# report opened as a reader opens them). Not needed to render or fit; the tests fail
# without it, so install it where we can and say how otherwise.
if [ ! -x /usr/bin/chromium ] && [ -z "${DVR_CHROMIUM:-}" ]; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        echo "[dvr setup] installing chromium with apt-get (for the browser tests)" >&2
        { apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
            || echo "[dvr setup] WARNING: apt-get install chromium failed; the browser tests will fail" >&2
    else
        cat >&2 <<'MSG'
[dvr setup] NOTE: no /usr/bin/chromium: the browser tests (tests/docs/test_browser.py,
tests/fit/test_report.py) will fail until it is installed. Debian/Ubuntu, as root:
  apt-get update && apt-get install chromium
or point DVR_CHROMIUM at a Chromium/Chrome binary. Rendering and fitting do not need it.
MSG
    fi
fi

# Mesa's software OpenGL for VTK's offscreen rendering (the vtk extra: dvr crosscheck
# --renderer vtk and the VTK tests): EGL first, OSMesa as the fallback.
have_mesa() {
    # EGL, Mesa's software rasteriser and OSMesa, as the dynamic linker sees them.
    local libs; libs="$(ldconfig -p 2>/dev/null)" || return 1
    grep -q 'libEGL.so.1 ' <<<"$libs" && grep -q 'libOSMesa.so' <<<"$libs" \
        && compgen -G "/usr/lib/*/dri/swrast_dri.so" >/dev/null
}
if ! have_mesa; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        echo "[dvr setup] installing Mesa (libegl1 libgl1-mesa-dri libosmesa6) with apt-get (for VTK)" >&2
        { apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
              libegl1 libgl1-mesa-dri libosmesa6 libxrender1 libxcursor1 libxft2 libxinerama1 >/dev/null; } \
            || echo "[dvr setup] WARNING: apt-get install of Mesa failed; the VTK tests will fail" >&2
    else
        cat >&2 <<'MSG'
[dvr setup] NOTE: VTK renders offscreen through Mesa (EGL or OSMesa); without them the
VTK tests fail. Debian/Ubuntu, as root:
  apt-get update && apt-get install libegl1 libgl1-mesa-dri libosmesa6
MSG
    fi
fi

PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "[dvr setup] creating .venv" >&2
    "$PY" -m venv .venv
fi
# Reinstall only when pyproject.toml changed since the last successful install.
STAMP=.venv/.dvr-installed
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
    echo "[dvr setup] installing Python packages into .venv (first run takes a few minutes)" >&2
    .venv/bin/python -m pip install -q --upgrade pip >/dev/null
    .venv/bin/python -m pip install -q -e ".[test,ray,vtk]"
    touch "$STAMP"
fi
# Record the library for the CLI (dvr/__init__.py reads DRJIT_LIBLLVM_PATH).
echo "$LLVM" > .venv/.dvr-libllvm
