#!/usr/bin/env bash
# Set up a development environment from a fresh clone: libLLVM >= 16 for
# Dr.Jit's LLVM backend and Mesa's off-screen OpenGL (libosmesa6, for the
# OpenGL comparison test) via apt-get when missing and apt is available, a
# virtualenv in .venv and the package with its dev extras (mitsuba and drjit
# pinned exactly in pyproject.toml). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

have_llvm() {
  local f v
  for f in /usr/lib/*-linux-gnu/libLLVM-*.so* /usr/lib/*-linux-gnu/libLLVM.so.* \
           /usr/lib64/libLLVM-*.so* /usr/lib/libLLVM-*.so* /usr/lib/llvm-*/lib/libLLVM.so*; do
    [ -e "$f" ] || continue
    v=$(basename "$f" | sed -nE 's/^libLLVM-([0-9]+).*/\1/p; s/^libLLVM\.so\.([0-9]+).*/\1/p')
    [ -z "$v" ] && v=$(echo "$f" | sed -nE 's#.*/llvm-([0-9]+)/.*#\1#p')
    [ -n "$v" ] && [ "$v" -ge 16 ] && return 0
  done
  return 1
}

if [ -z "${DRJIT_LIBLLVM_PATH:-}" ] && ! have_llvm; then
  if command -v apt-get >/dev/null 2>&1; then
    echo "bootstrap: no libLLVM >= 16 found; installing libllvm19 with apt-get" >&2
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19 >/dev/null
  else
    echo "bootstrap: warning: no libLLVM >= 16 and no apt-get; install LLVM >= 16 or set DRJIT_LIBLLVM_PATH" >&2
  fi
fi

have_osmesa() {
  local f
  for f in /usr/lib/*-linux-gnu/libOSMesa.so* /usr/lib64/libOSMesa.so* /usr/lib/libOSMesa.so*; do
    [ -e "$f" ] && return 0
  done
  return 1
}

# tests/test_renderer_opengl.py renders with Mesa's OSMesa (skipped without it)
if ! have_osmesa; then
  if command -v apt-get >/dev/null 2>&1; then
    echo "bootstrap: no libOSMesa found; installing libosmesa6 with apt-get" >&2
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libosmesa6 >/dev/null
  else
    echo "bootstrap: warning: no libOSMesa and no apt-get; the OpenGL comparison test will be skipped" >&2
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e ".[dev]"
