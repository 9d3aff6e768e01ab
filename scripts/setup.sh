#!/usr/bin/env bash
# Set up fusemap on a Debian/Ubuntu machine: system libraries, then a Python 3.11 virtualenv in .venv.
#   bash scripts/setup.sh          runtime + test dependencies
# Root (CI, containers) installs the Debian packages directly; otherwise sudo is used if present.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# Open3D needs libusb, libGL and libgomp; the firmware build needs the ARM toolchain; QEMU runs it.
PKGS=(libusb-1.0-0 libgl1 libgomp1 cmake gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)
missing=()
for p in "${PKGS[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO="sudo"; else SUDO="none"; fi
  if [ "$SUDO" = none ]; then
    echo "setup: please install these Debian packages as root: ${missing[*]}" >&2
  else
    echo "setup: installing ${missing[*]}"
    $SUDO apt-get update -qq || true
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
  fi
fi

PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.11 python3; do
    if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then PY=$c; break; fi
  done
fi
[ -n "$PY" ] || { echo "setup: fusemap needs Python 3.11 (set PYTHON=/path/to/python3.11)" >&2; exit 1; }

if [ ! -x .venv/bin/python ]; then "$PY" -m venv .venv; fi
stamp=.venv/.fusemap-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/pip install -q --upgrade pip >/dev/null
  .venv/bin/pip install -q -e '.[test,ray]'
  touch "$stamp"
fi
.venv/bin/python -c "import open3d, slam, drivers, app" || { echo "setup: the environment does not import; see above" >&2; exit 1; }
echo "setup: ready (.venv/bin/fusemap)"
