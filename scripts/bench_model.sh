#!/usr/bin/env bash
# Model figures (a benchmark, not a test): driveline speed against real time
# over a 60 s drive with shifts, and the stick/slip method against the naive
# hard-sgn scheme at equal accuracy. Release build, one core.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo bench -j 2 --bench model 2>/dev/null
