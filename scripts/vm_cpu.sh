#!/usr/bin/env bash
# The TCU's and the simulated ECM's CPU in the steady state, per clock
# source and wake period. Run as root where vcan0 is up, e.g. in the VM:
#   scripts/vcan.sh vm "scripts/vcan.sh up vcan0 && scripts/vm_cpu.sh"
# Each row: 5 s to settle, then the CPU time (user + system) of 10 s.
set -euo pipefail
cd "$(dirname "$0")/.."
B=target/release/tcu-emu
out="${TMPDIR:-/tmp}/tcu-vm-cpu"
mkdir -p "$out"
cs=/sys/devices/system/clocksource/clocksource0
ticks() { awk '{print $14 + $15}' "$1"; }
sched() { for t in /proc/"$1"/task/*; do if [ "$(cat "$t/comm")" = tcu-scheduler ]; then ticks "$t/stat"; fi; done; }
hz=$(getconf CLK_TCK)
echo "| clock source | wake period | TCU scheduler thread | TCU process | ECM process | TCU_Status late |"
echo "|---|---|---|---|---|---|"
for source in $(cat "$cs/available_clocksource"); do
  case "$source" in tsc|hpet) ;; *) continue ;; esac
  echo "$source" > "$cs/current_clocksource"
  for wake in 1 10; do
    cfg="$out/c$wake.toml"
    { printf '[daemon]\nwake_period_ms = %s\n' "$wake"; cat scripts/vm-plant.toml; } > "$cfg"
    $B run --can vcan0 --dbc dbc/tcu.dbc --config "$cfg" 2> "$out/tcu.log" > /dev/null &
    tp=$!
    $B ecm --can vcan0 --dbc dbc/tcu.dbc 2> "$out/ecm.log" > /dev/null &
    ep=$!
    sleep 5
    s0=$(sched $tp); t0=$(ticks /proc/$tp/stat); e0=$(ticks /proc/$ep/stat)
    sleep 10
    s1=$(sched $tp); t1=$(ticks /proc/$tp/stat); e1=$(ticks /proc/$ep/stat)
    kill -INT $tp $ep; wait $tp $ep || true
    late=$(grep -o 'tx TCU_Status: .*late [0-9]*' "$out/tcu.log" | grep -o 'late [0-9]*$' || echo '?')
    pct() { echo "$(( ($2 - $1) * 100 / (10 * hz) )) %"; }
    echo "| $source | $wake ms | $(pct "$s0" "$s1") | $(pct "$t0" "$t1") | $(pct "$e0" "$e1") | ${late#late } |"
  done
done
