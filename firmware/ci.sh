#!/usr/bin/env bash
# Firmware CI: host build + unit tests under CTest, then the ARM cross build with section sizes.
# Needs cmake, a host C compiler, gcc-arm-none-eabi and libnewlib-arm-none-eabi.
# Run from anywhere: bash firmware/ci.sh [BUILD_DIR]
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
build=${1:-$here/build}
generator=()
if command -v ninja >/dev/null; then generator=(-G Ninja); fi

echo "== host build and unit tests"
cmake -S "$here" -B "$build/host" "${generator[@]}"
cmake --build "$build/host" -j2
ctest --test-dir "$build/host" --output-on-failure

echo "== cross build (arm-none-eabi)"
if ! command -v arm-none-eabi-gcc >/dev/null; then
  echo "arm-none-eabi-gcc not found: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi" >&2
  exit 1
fi
cmake -S "$here" -B "$build/arm" "${generator[@]}" \
  -DCMAKE_TOOLCHAIN_FILE="$here/cmake/arm-none-eabi-toolchain.cmake"
cmake --build "$build/arm" -j2

echo "== section sizes (bytes)"
for elf in "$build"/arm/*.elf; do
  arm-none-eabi-size -A "$elf" | awk -v f="$(basename "$elf")" \
    '$1==".text"||$1==".data"||$1==".bss"||$1==".isr_vector"{printf "%s %s %s\n", f, $1, $2}'
  arm-none-eabi-size "$elf"
done

if command -v qemu-system-arm >/dev/null; then
  echo "== QEMU boot check (netduinoplus2)"
  bash "$here/qemu_check.sh" "$build/arm/fusemap-encoder-qemu.elf"
else
  echo "== qemu-system-arm not installed: QEMU boot check skipped"
fi
