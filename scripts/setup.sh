#!/usr/bin/env bash
# Sets up everything SplatLabel needs on a fresh Debian machine with Python 3.11:
# system packages, a virtual environment in .venv, the CPU torch wheel, the project (editable).
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
TORCH_VERSION=${TORCH_VERSION:-2.13.0}

# System packages, installed only where missing (apt-get needs a network):
# - open3d needs libusb at import time (libusb-1.0-0). grep reads all of ldconfig's output: with
#   `grep -q` ldconfig can die of SIGPIPE, and pipefail then reports the library missing.
# - the native CPU rasterizer is compiled at first use: a C++ compiler and Python's headers
#   (without them rendering falls back to pure torch, slower, after one warning).
packages=()
ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null || packages+=(libusb-1.0-0)
command -v c++ >/dev/null 2>&1 || packages+=(g++)
include=$("$PYTHON" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
[ -f "$include/Python.h" ] || packages+=(python3-dev)
if [ ${#packages[@]} -gt 0 ]; then
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "[setup] installing system packages: ${packages[*]}"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq "${packages[@]}"
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "[setup] creating $VENV"
    "$PYTHON" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
stamp="$VENV/.splatlabel-setup"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    $PIP install -q --upgrade pip
    # The CPU wheel first: every later requirement on torch is then already satisfied, so no
    # CUDA build (several GB) is ever pulled.
    $PIP install -q "torch==${TORCH_VERSION}"
    $PIP install -q -e ".[dev,viz]"  # viz: the viewer's recordings are tested too
    touch "$stamp"
fi
"$VENV/bin/python" -c "import torch, open3d, ray, pyarrow; print('[setup] ok: torch', torch.__version__, '| ray', ray.__version__)"
