#!/usr/bin/env bash
# Model figures (a benchmark, not a test): driveline speed against real time
# over a 60 s drive with shifts (exact method cold and warm, with and without
# the energy ledger, and the fine method), a steady cruise, and the
# stick/slip method against the naive hard-sgn scheme at equal accuracy.
# Release build, one core. `scripts/bench_model.sh -- exact` runs only the
# exact drives, `-- cruise` only the cruise (for profiling).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo bench -j 2 --bench model "$@" 2>/dev/null
