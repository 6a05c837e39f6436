#!/usr/bin/env bash
# Fuzzes every target of fuzz/ for SECS seconds each (default 60) with
# cargo-fuzz on stable (`-s none`: no sanitizer), seeded from the
# repository's own DBCs, skins and configs plus fuzz/seeds/. Prints one line
# per target: runs, runs per second, coverage, and whether it crashed.
# Usage: scripts/fuzz.sh [SECS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"; shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(dbc candump config skin uds node_frames xcp)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
export CARGO_BUILD_JOBS=2
(cd fuzz && cargo fuzz build -s none >/dev/null)
printf '%-12s %12s %10s %8s %s\n' target runs "runs/s" cov result
status=0
for t in "${targets[@]}"; do
  corpus="fuzz/corpus/$t"
  mkdir -p "$corpus"
  case "$t" in
    dbc) cp dbc/*.dbc "$corpus/" ;;
    skin) cp skins/*.toml "$corpus/" ;;
    config) cp scripts/vm-plant.toml "$corpus/" ;;
  esac
  [ -d "fuzz/seeds/$t" ] && cp "fuzz/seeds/$t"/* "$corpus/"
  log="fuzz/corpus/$t.log"
  if (cd fuzz && cargo fuzz run -s none "$t" "corpus/$t" -- -max_total_time="$secs" -print_final_stats=1) >"$log" 2>&1; then
    result=ok
  else
    result="CRASH (see $log and fuzz/artifacts/$t)"; status=1
  fi
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo 0)
  printf '%-12s %12s %10s %8s %s\n' "$t" "$runs" "$rate" "$cov" "$result"
done
exit $status
