#!/usr/bin/env bash
# Runs CMD beside N busy loops on this host: a slower machine, for the
# real-time margins of the VM tests (docs/performance.md). Exit status: CMD's.
#   scripts/loaded.sh 2 scripts/vcan.sh vm "scripts/vcan.sh up vcan0 && .venv/bin/python -m pytest -q -s -p no:cacheprovider tests/vcan"
set -uo pipefail
n="${1:?usage: $0 N CMD...}"; shift
pids=()
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
for _ in $(seq "$n"); do ( while :; do :; done ) & pids+=($!); done
"$@"
