#!/usr/bin/env bash
# Boots the simulated-encoder firmware in QEMU (netduinoplus2, an STM32F405) and checks what its
# USART2 sends. QEMU wires its serial ports to USART1, USART2, ... in order, so USART2 is the
# second -serial. The capture is decoded with the host driver (drivers/encoder) when the project's
# Python is there, otherwise its lines are counted.
# Usage: bash firmware/qemu_check.sh [path/to/fusemap-encoder-qemu.elf] [seconds]
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(dirname "$here")
elf=${1:-$here/build/arm/fusemap-encoder-qemu.elf}
seconds=${2:-3}
[ -f "$elf" ] || { echo "no $elf: run bash firmware/ci.sh first (it builds the QEMU image)" >&2; exit 1; }
command -v qemu-system-arm >/dev/null || { echo "qemu-system-arm not installed: apt-get install qemu-system-arm" >&2; exit 1; }

capture=$(mktemp)
trap 'rm -f "$capture"' EXIT
timeout "$seconds" qemu-system-arm -M netduinoplus2 -kernel "$elf" -display none -monitor none \
  -serial null -serial "file:$capture" || [ $? -eq 124 ]

lines=$(grep -c '^\$E,' "$capture" || true)
echo "qemu: $lines sample lines from USART2 in ${seconds} s"
[ "$lines" -ge 50 ] || { echo "qemu: expected at least 50 sample lines (100 Hz after boot); is USART2 the second -serial?" >&2; exit 1; }

python=${PYTHON:-$root/.venv/bin/python}
if [ -x "$python" ] && (cd "$root" && "$python" -c "import drivers.encoder.parser") 2>/dev/null; then
  (cd "$root" && "$python" -m drivers.encoder.check_capture "$capture")
else
  echo "qemu: project Python not found ($python), lines counted but not decoded"
fi
