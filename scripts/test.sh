#!/usr/bin/env bash
# The README's test command: unit and property tests (cargo test), the
# host-side Python checks against cantools, then the integration tests on a
# real kernel CAN bus: native vcan where the host has it, else inside a
# virtme-ng VM with Debian's kernel. Exit status is non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=never
export MPLCONFIGDIR="${TMPDIR:-/tmp}/tcu-emu-mpl"

scripts/setup.sh

echo "== cargo test" >&2
cargo test -j 2
echo "== cargo build --release" >&2
cargo build --release -j 2

echo "== host-side checks against cantools" >&2
.venv/bin/python -m pytest -q tests/python

echo "== vcan integration tests" >&2
if scripts/vcan.sh probe; then
  scripts/vcan.sh up vcan0
  .venv/bin/python -m pytest -q -s tests/vcan
else
  echo "host kernel has no vcan: running the integration tests in a VM (QEMU/TCG, ~20 s to boot)" >&2
  # Through a pipe: the guest reopens a host stdout that is a file and would truncate it.
  scripts/vcan.sh vm "scripts/vcan.sh up vcan0 && .venv/bin/python -m pytest -q -s -p no:cacheprovider tests/vcan" 2>&1 | cat
fi
