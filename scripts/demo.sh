#!/usr/bin/env bash
# The main job: the emulator, the simulated engine ECU and the driver tool
# on one bus driving 1->6 and back, with a live status line; writes a
# candump log, the decoded trace (JSON lines and CSV) and shift.png into out/.
#
# The bus: native vcan0 where the host kernel has vcan; elsewhere the
# socketcand hub (`tcu-emu bus serve` on loopback), natively, no VM.
# `scripts/demo.sh --vm` runs it on vcan0 in a virtme-ng VM instead;
# `--hub` takes the hub even where vcan exists.
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLCONFIGDIR="${TMPDIR:-/tmp}/tcu-emu-mpl"
res=target/vm-out/demo

case "${1:-}" in
  --inside) mode=inside ;;
  --vm) mode=vm ;;
  --hub) mode=hub ;;
  "") mode=auto ;;
  *) echo "usage: $0 [--vm | --hub]" >&2; exit 2 ;;
esac

if [ "$mode" != inside ]; then
  scripts/setup.sh
  cargo build --release -j 2
  if [ "$mode" = auto ]; then
    if scripts/vcan.sh probe; then mode=vcan; else mode=hub; fi
  fi
  rm -rf "$res"
  case "$mode" in
    vcan)
      echo "demo: on vcan0 (the host kernel's vcan)" >&2
      "$0" --inside ;;
    vm)
      echo "demo: on vcan0 in a VM (QEMU/TCG, about 40 s to boot)" >&2
      scripts/vcan.sh vm "TCU_IN_VM=1 $0 --inside" 2>&1 | cat ;;
    hub)
      port=$(.venv/bin/python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
      echo "demo: natively on the socketcand hub (tcu-emu bus serve on 127.0.0.1:$port, channel vcan0): this host's kernel has no vcan" >&2
      TCU_DEMO_HUB=$port "$0" --inside ;;
  esac
  mkdir -p out && cp -r "$res"/. out/
  echo "results in out/" >&2
  exit 0
fi

mkdir -p "$res"
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
if [ -n "${TCU_DEMO_HUB:-}" ]; then
  bus="socketcand://127.0.0.1:$TCU_DEMO_HUB/vcan0"
  ./target/release/tcu-emu bus serve --listen "127.0.0.1:$TCU_DEMO_HUB" 2> "$res/hub.log" &
  hub=$!; pids+=($hub)
  until grep -q serving "$res/hub.log" 2>/dev/null; do sleep 0.1; done
  # candump's log by python-can's own socketcand interface.
  .venv/bin/python scripts/bus_dump.py 127.0.0.1 "$TCU_DEMO_HUB" vcan0 "$res/candump.log" 2> "$res/dump.err" &
  dump=$!; pids+=($dump)
  until grep -q ready "$res/dump.err" 2>/dev/null; do sleep 0.1; done
else
  bus=vcan0
  scripts/vcan.sh up vcan0
  candump -L vcan0 > "$res/candump.log" &
  dump=$!; pids+=($dump)
fi
# Under QEMU/TCG the plant needs the coarser mesh step to keep real time,
# and the VM's home is read-only: the DTC memory goes beside the results,
# the plant's kept configurations where the next demo finds them.
cfg=()
if [ -n "${TCU_IN_VM:-}" ]; then
  cfg=(--config scripts/vm-plant.toml)
  export XDG_STATE_HOME="$PWD/$res/state" XDG_CACHE_HOME="$PWD/target/vm-out/cache"
fi
./target/release/tcu-emu run --can "$bus" --dbc dbc/tcu.dbc "${cfg[@]}" 2> "$res/tcu-emu.log" &
tcu=$!; pids+=($tcu)
./target/release/tcu-emu ecm --can "$bus" --dbc dbc/tcu.dbc 2> "$res/ecm.log" &
ecm=$!; pids+=($ecm)
until grep -q receiving "$res/tcu-emu.log" 2>/dev/null; do sleep 0.2; done
# The live dashboard (not reachable from the host when the TCU runs in the VM).
if [ -z "${TCU_IN_VM:-}" ]; then
  url=$(grep -o 'open http://[^)]*' "$res/tcu-emu.log" | head -1 | cut -d' ' -f2)
  if [ -n "$url" ]; then echo "demo: live dashboard: open $url in a browser (while the drive runs)" >&2; fi
fi
# The driver replays the cycle and shows the live status line.
./target/release/tcu-emu drive --can "$bus" --dbc dbc/tcu.dbc --cycle "${DEMO_CYCLE:-tests/cycles/demo.toml}" 2> "$res/drive.log"
echo
kill -INT $tcu $ecm; wait $tcu $ecm || true
kill -INT $dump; wait $dump || true
if [ -n "${TCU_DEMO_HUB:-}" ]; then kill -INT $hub; wait $hub || true; fi
trap - EXIT
./target/release/tcu-emu dbc decode dbc/tcu.dbc < "$res/candump.log" > "$res/trace.jsonl"
.venv/bin/python scripts/jsonl_to_csv.py "$res/trace.jsonl" "$res/trace.csv"
.venv/bin/python scripts/plot_shift.py "$res/trace.jsonl" "$res/shift.png" >/dev/null
# The same cycle through the same strategy and plant offline: its trace also
# has the synchronizer torques, which are internal to the plant.
./target/release/tcu-emu simulate --drive "${DEMO_CYCLE:-tests/cycles/demo.toml}" --out "$res/offline.csv" 2>/dev/null
.venv/bin/python scripts/plot_shift.py "$res/offline.csv" "$res/shift_offline.png" >/dev/null
grep -E "shift .* done|refused|limp" "$res/tcu-emu.log" | sed 's/.*daemon[^ ]* //' >&2 || true
grep -E "summary: timing: [0-9]+ ticks" "$res/tcu-emu.log" | sed 's/.*summary: //' >&2 || true
echo "bus: $bus; $(wc -l < "$res/candump.log") frames: candump.log, trace.jsonl, trace.csv, shift.png; offline.csv, shift_offline.png; logs" >&2
