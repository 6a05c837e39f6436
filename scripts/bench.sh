#!/usr/bin/env bash
# The benchmark suite (issue 13): release builds, one table of figure, ours,
# peer, ratio, goal (scripts/bench_table.py). Not a test: nothing here
# fails on a missed goal; the table says which are met.
#
# Host rows: the DBC codec against cantools on the same random frames of
# opendbc's vw_mqb.dbc (dbc/tcu.dbc when opendbc is not installed), in-process
# and end to end, with heap allocations counted; the daemon's tick (`cargo
# bench --bench tick`); the physics' real-time factors (`benches/model.rs`),
# and the gearbox rig against an independent scipy reference on the same
# scenarios (`scripts/bench_reference.py`).
# Native rows on the socketcand hub (`scripts/bench_hub.py`): the hub's cost
# per frame with 10 clients, N TCU + ECM pairs until a cycle is late, and a
# soak of TCU + ECM + driver (TCU_SOAK_S, default 600 s); XCP's cost with
# pyxcp recording 50 signals at 1 ms over UDP (`scripts/bench_xcp.py`); the
# dashboard with 0, 1 and 5 browsers (`scripts/bench_dashboard.py`).
# VM rows (QEMU/TCG, `scripts/vcan.sh vm`; `--no-vm` skips them): TCU_Status's
# period against can-utils' cangen in the same run, and a load run.
#
# Usage: scripts/bench.sh [--no-vm]     Figures and the table: target/bench/
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/bench
mkdir -p "$out"
vm=1
[ "${1:-}" = "--no-vm" ] && vm=0
py=.venv/bin/python
[ -x "$py" ] || { echo "bench: run scripts/setup.sh first (.venv)" >&2; exit 1; }
cargo build --release -j 2 >&2
dbc=$($py -c 'import opendbc, os; print(os.path.join(os.path.dirname(opendbc.__file__), "dbc", "vw_mqb.dbc"))' 2>/dev/null || true)
if [ -z "$dbc" ] || [ ! -f "$dbc" ]; then
  echo "bench: opendbc not installed: the codec rows use dbc/tcu.dbc" >&2
  dbc=dbc/tcu.dbc
fi
basename "$dbc" > "$out/codec_dbc.txt"
echo "== codec: cantools and tcu-emu dbc decode on the same frames" >&2
$py scripts/bench_codec.py "$dbc" "$out/codec.log" 200000 target/release/tcu-emu > "$out/codec_peer.json" 2>/dev/null
echo "== codec: in-process decode_into, allocations counted" >&2
cargo bench -j 2 --bench codec -- "$dbc" "$out/codec.log" 2>/dev/null > "$out/codec_ours.json"
echo "== the daemon's tick" >&2
cargo bench -j 2 --bench tick 2>/dev/null > "$out/tick.txt"
cargo bench -j 2 --bench tick -- xcp 2>/dev/null | grep '^xcp:' >> "$out/tick.txt"
cargo bench -j 2 --bench tick -- dashboard 2>/dev/null | grep '^dashboard:' >> "$out/tick.txt"
echo "== physics" >&2
cargo bench -j 2 --bench model -- exact 2>/dev/null > "$out/model.txt"
cargo bench -j 2 --bench model -- cruise 2>/dev/null >> "$out/model.txt"
echo "== physics against scipy on the gearbox rig (about 1 min)" >&2
$py scripts/bench_reference.py target/release/tcu-emu exact substep > "$out/reference.json"
echo "== shift quality over tests/cycles with every engine behaviour (docs/strategy.md's table)" >&2
$py scripts/shift_quality.py target/release/tcu-emu > "$out/shift_quality.md"
echo "== an hour of simulated city driving offline (simulate --drive --repeat 48)" >&2
$py scripts/soak_drive.py target/release/tcu-emu 48 > "$out/drive_soak.json"
echo "== natively on the socketcand hub: the hub's cost, N instances, a soak of ${TCU_SOAK_S:-600} s" >&2
$py scripts/bench_hub.py target/release/tcu-emu hub > "$out/hub_cost.json"
$py scripts/bench_hub.py target/release/tcu-emu instances ${TCU_INSTANCES:-10 20 30 40 50 60} > "$out/hub_instances.json"
$py scripts/bench_hub.py target/release/tcu-emu soak "${TCU_SOAK_S:-600}" > "$out/hub_soak.json"
echo "== XCP: DAQ of 50 signals on the 1 ms event over UDP with pyxcp, against no master (about 2 min)" >&2
$py scripts/bench_xcp.py target/release/tcu-emu 20 2 > "$out/xcp.json"
echo "== the dashboard: 0, 1 and 5 headless chromium pages on the TCU's dashboard (about 4 min)" >&2
$py scripts/bench_dashboard.py target/release/tcu-emu 15 2 > "$out/dashboard.json"
rm -f "$out/vm.json"
if [ "$vm" = 1 ]; then
  echo "== the VM: cycle timing against cangen, load (about 3 min)" >&2
  rm -f target/vm-out/bench_vm.json
  scripts/vcan.sh vm "scripts/vcan.sh up vcan0 && .venv/bin/python scripts/bench_vm.py target/release/tcu-emu dbc/tcu.dbc > target/vm-out/bench_vm.json" >&2 || true
  cp target/vm-out/bench_vm.json "$out/vm.json" 2>/dev/null || echo "bench: the VM figures did not come" >&2
fi
{
  echo "$(date -u +%Y-%m-%d), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
  echo
  $py scripts/bench_table.py "$out"
} | tee "$out/table.md"
