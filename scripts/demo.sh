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
    "$0" --inside
    mkdir -p out && cp -r target/vm-out/demo/. out/
    echo "results in out/" >&2
    exit 0
  fi
  echo "host kernel has no vcan: running the demo in a VM (QEMU/TCG, ~20 s to boot)" >&2
  mkdir -p out
  scripts/vcan.sh vm "$0 --inside" 2>&1 | cat
  cp -r target/vm-out/demo/. out/
  echo "results in out/" >&2
  exit 0
fi

scripts/vcan.sh up vcan0
# target/vm-out is the VM's writable directory (and a plain directory natively).
res=target/vm-out/demo
mkdir -p "$res"
candump -L vcan0 > "$res/candump.log" &
dump=$!
./target/release/tcu-emu run --can vcan0 --dbc dbc/tcu.dbc 2> "$res/tcu-emu.log" &
tcu=$!
until grep -q receiving "$res/tcu-emu.log" 2>/dev/null; do sleep 0.2; done
.venv/bin/python scripts/demo_peers.py vcan0 "$DURATION"
kill -INT $tcu; wait $tcu || true
kill -INT $dump; wait $dump || true
./target/release/tcu-emu dbc decode dbc/tcu.dbc < "$res/candump.log" > "$res/trace.jsonl"
grep "summary" "$res/tcu-emu.log" | sed 's/.*summary: /  /' >&2
echo "$(wc -l < "$res/candump.log") frames: candump.log, decoded trace.jsonl, daemon log tcu-emu.log" >&2
