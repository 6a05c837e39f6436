#!/usr/bin/env bash
# The main job: the emulator, the simulated engine ECU and the driver tool on
# vcan0 driving 1->6 and back, with a live status line; writes a candump log,
# the decoded trace (JSON lines and CSV) and shift.png into out/.
# Uses native vcan where the host has it, else a virtme-ng VM.
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLCONFIGDIR="${TMPDIR:-/tmp}/tcu-emu-mpl"

if [ "${1:-}" != "--inside" ]; then
  scripts/setup.sh
  cargo build --release -j 2
  if scripts/vcan.sh probe; then
    "$0" --inside
    mkdir -p out && cp -r target/vm-out/demo/. out/
    echo "results in out/" >&2
    exit 0
  fi
  echo "host kernel has no vcan: running the demo in a VM (QEMU/TCG, about 40 s to boot)" >&2
  mkdir -p out
  scripts/vcan.sh vm "TCU_IN_VM=1 $0 --inside" 2>&1 | cat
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
# Under QEMU/TCG the plant needs the coarser mesh step to keep real time,
# and the VM's home is read-only: the DTC memory goes beside the results,
# the plant's kept configurations where the next demo finds them.
cfg=()
if [ -n "${TCU_IN_VM:-}" ]; then
  cfg=(--config scripts/vm-plant.toml)
  export XDG_STATE_HOME="$PWD/$res/state" XDG_CACHE_HOME="$PWD/target/vm-out/cache"
fi
./target/release/tcu-emu run --can vcan0 --dbc dbc/tcu.dbc "${cfg[@]}" 2> "$res/tcu-emu.log" &
tcu=$!
./target/release/tcu-emu ecm --can vcan0 --dbc dbc/tcu.dbc 2> "$res/ecm.log" &
ecm=$!
until grep -q receiving "$res/tcu-emu.log" 2>/dev/null; do sleep 0.2; done
# The driver replays the cycle and shows the live status line.
./target/release/tcu-emu drive --can vcan0 --dbc dbc/tcu.dbc --cycle "${DEMO_CYCLE:-tests/cycles/demo.toml}" 2> "$res/drive.log"
echo
kill -INT $tcu $ecm; wait $tcu $ecm || true
kill -INT $dump; wait $dump || true
./target/release/tcu-emu dbc decode dbc/tcu.dbc < "$res/candump.log" > "$res/trace.jsonl"
.venv/bin/python scripts/jsonl_to_csv.py "$res/trace.jsonl" "$res/trace.csv"
.venv/bin/python scripts/plot_shift.py "$res/trace.jsonl" "$res/shift.png" >/dev/null
# The same cycle through the same strategy and plant offline: its trace also
# has the synchronizer torques, which are internal to the plant.
./target/release/tcu-emu simulate --drive "${DEMO_CYCLE:-tests/cycles/demo.toml}" --out "$res/offline.csv" 2>/dev/null
.venv/bin/python scripts/plot_shift.py "$res/offline.csv" "$res/shift_offline.png" >/dev/null
grep -E "shift .* done|refused|limp" "$res/tcu-emu.log" | sed 's/.*daemon[^ ]* //' >&2 || true
echo "$(wc -l < "$res/candump.log") frames: candump.log, trace.jsonl, trace.csv, shift.png; offline.csv, shift_offline.png; logs" >&2
