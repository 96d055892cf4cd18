#!/usr/bin/env bash
# Idempotent set-up: system library, .venv, torch (CPU build) and the project.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# open3d links against libusb-1.0 at import time.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "[setup] installing libusb-1.0-0 (needed by open3d)"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
fi

if ! .venv/bin/python -c 'import torch' >/dev/null 2>&1; then
  echo "[setup] installing torch 2.13.0 (CPU build)"
  .venv/bin/pip install -q torch==2.13.0
fi

stamp=.venv/.project-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[setup] installing the project and its dependencies"
  .venv/bin/pip install -q -e '.[test]'
  touch "$stamp"
fi
