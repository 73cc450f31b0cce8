#!/usr/bin/env bash
# Create .venv and install avh with everything it needs (its test tools, the benchmarks' extra
# dependencies and Dask for the cluster tests too: the test suite runs every benchmark once), including
# the system library that Open3D loads (libusb-1.0), and the browser viewer's node modules (viewer/package-lock.json) when npm is there.
# TORCH_SPEC picks the torch build: the default is the CPU build that lies on this kind of machine; on a
# GPU machine use e.g. TORCH_SPEC="torch" for the regular CUDA build. `setup.sh --viewer` does only the
# viewer's part; `setup.sh --chromium` installs Chromium, which only the viewer's tests need. The
# packages are pinned to scripts/constraints.txt (the versions the figures were measured with);
# AVH_UNPINNED=1 lets pip resolve the newest.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
CHROMIUM=${AVH_CHROMIUM:-/usr/bin/chromium}
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"

setup_viewer() {
  if command -v npm >/dev/null 2>&1; then
    if [ ! -f viewer/node_modules/.package-lock.json ] \
        || [ viewer/package-lock.json -nt viewer/node_modules/.package-lock.json ]; then
      echo "installing the viewer's node modules (npm ci --prefix viewer)"
      npm ci --prefix viewer --no-audit --no-fund --loglevel=error
    fi
  else
    echo "npm not found: avh view and the viewer's tests need Node.js >= 20 with npm (the tests will skip)"
  fi
}

if [ "${1:-}" = "--viewer" ]; then
  setup_viewer
  exit 0
fi
if [ "${1:-}" = "--chromium" ]; then
  if [ ! -x "$CHROMIUM" ]; then
    echo "installing chromium (the viewer's tests run it headless)"
    $SUDO apt-get update -qq && $SUDO apt-get install -y -qq chromium >/dev/null
  fi
  exit 0
fi

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "installing libusb-1.0 (needed by open3d)"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip show torch >/dev/null 2>&1 || "$VENV/bin/python" -m pip install -q "$TORCH_SPEC"
PIN=(-c scripts/constraints.txt); [ -z "${AVH_UNPINNED:-}" ] || PIN=()
"$VENV/bin/python" -m pip install -q "${PIN[@]}" -e ".[dev,bench,cluster]"
setup_viewer
touch "$VENV/.installed"
