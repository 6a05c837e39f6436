#!/usr/bin/env bash
# The main job: the emulator on vcan0 with scripted engine ECU and driver
# peers, a live status line, a candump log and its decoded JSON trace in out/.
# Uses native vcan where the host has it, else a virtme-ng VM.
set -euo pipefail
cd "$(dirname "$0")/.."
DURATION="${DEMO_SECONDS:-15}"

if [ "${1:-}" != "--inside" ]; then
  scripts/setup.sh
  cargo build --release -j 2
  if scripts/vcan.sh probe; then
    exec "$0" --inside
  fi
  echo "host kernel has no vcan: running the demo in a VM (QEMU/TCG, ~20 s to boot)" >&2
  mkdir -p out
  scripts/vcan.sh vm "$0 --inside"
  cp -r target/vm-out/demo/. out/ 2>/dev/null || true
  echo "results in out/" >&2
  exit 0
fi

scripts/vcan.sh up vcan0
dir=out; [ -d target/vm-out ] && [ ! -w . ] && dir=target/vm-out/demo
[ -w . ] || dir=target/vm-out/demo
mkdir -p "$dir" target/vm-out/demo
candump -L vcan0 > target/vm-out/demo/candump.log &
dump=$!
./target/release/tcu-emu run --can vcan0 --dbc dbc/tcu.dbc 2> target/vm-out/demo/tcu-emu.log &
tcu=$!
sleep 0.5
.venv/bin/python scripts/demo_peers.py vcan0 "$DURATION"
kill -INT $tcu; wait $tcu || true
kill -INT $dump; wait $dump || true
./target/release/tcu-emu dbc decode dbc/tcu.dbc < target/vm-out/demo/candump.log > target/vm-out/demo/trace.jsonl
grep "summary" target/vm-out/demo/tcu-emu.log | sed 's/.*summary: /  /' >&2
[ "$dir" = out ] && cp target/vm-out/demo/* out/
echo "candump log, decoded trace (trace.jsonl) and daemon log written" >&2
