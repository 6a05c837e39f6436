#!/usr/bin/env bash
# The README's test command: format, module graph and lint checks, unit and
# property tests (cargo test), the DBC codec against golden vectors made by
# cantools (our fixtures always; the shared corpus where it exists), the
# E2E profiles against autosar-e2e and opendbc, the
# host-side Python checks, then the integration tests on a bus: natively on
# the socketcand hub (tcu-emu bus serve) always, and on a kernel vcan0 where
# the host has one (every test), else in a virtme-ng VM with Debian's kernel
# (only what needs a kernel: vcan itself, ISO-TP, the kernel's J1939). Exit status is non-zero on any failure; a check that could
# not run is named in a NOT RUN line, never counted as passed.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=never
export MPLCONFIGDIR="${TMPDIR:-/tmp}/tcu-emu-mpl"

scripts/setup.sh

echo "== cargo fmt --check" >&2
cargo fmt --all -- --check
echo "== module dependency graph" >&2
python3 scripts/deps.py
echo "== cargo clippy" >&2
cargo clippy -j 2 --all-targets -- -D warnings
echo "== cargo test" >&2
cargo test -j 2

echo "== DBC codec against cantools: the project's fixture DBCs" >&2
vectors="$PWD/target/fixture-vectors"
.venv/bin/python tests/python/golden.py "$vectors"
TCU_FIXTURE_VECTORS="$vectors" cargo test -j 2 --test dbc_golden -- --ignored fixture_golden_vectors
echo "== E2E profiles against autosar-e2e and opendbc" >&2
.venv/bin/python tests/python/e2e_vectors.py "$PWD/target/e2e-vectors.json"
TCU_E2E_VECTORS="$PWD/target/e2e-vectors.json" cargo test -j 2 --test e2e_reference -- --ignored --nocapture
echo "== skins on production DBCs (opendbc's, from the installed package), in memory" >&2
TCU_DBC_PATH="$(.venv/bin/python -c 'import opendbc, os; print(os.path.join(os.path.dirname(opendbc.__file__), "dbc"))')"
export TCU_DBC_PATH
export TCU_SKIN_LOG="$PWD/target/vw_mqb_skin.log"
cargo test -j 2 --test skins -- --ignored --nocapture
corpus="${TCU_DBC_CORPUS:-$PWD/../shared/dbc-corpus}"
not_run=()
if [ -d "$corpus" ]; then
  echo "== DBC codec against cantools: the shared corpus at $corpus" >&2
  TCU_DBC_CORPUS="$corpus" cargo test -j 2 --test dbc_golden -- --ignored corpus_golden_vectors
else
  not_run+=("the DBC corpus check (no corpus at $corpus; set TCU_DBC_CORPUS)")
fi

echo "== cargo build --release" >&2
cargo build --release -j 2

echo "== host-side checks against cantools" >&2
TCU_DBC_CORPUS="$corpus" .venv/bin/python -m pytest -q -rs tests/python

echo "== fuzzing: ${TCU_FUZZ_SECS:-10} s per target (cargo-fuzz on stable, -s none)" >&2
if command -v c++ >/dev/null; then
  scripts/fuzz.sh "${TCU_FUZZ_SECS:-10}"
else
  not_run+=("fuzzing (libFuzzer needs a C++ compiler: apt-get install g++)")
fi

echo "== bus integration tests natively, on the socketcand hub (tcu-emu bus serve; python-can's socketcand interface)" >&2
if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then
  not_run+=("the dashboard's browser tests (no chromium or chromedriver; scripts/setup.sh installs them)")
fi
TCU_BUS=hub .venv/bin/python -m pytest -q -s -rs -p no:cacheprovider tests/vcan
buses=("the socketcand hub natively (tests/vcan but those marked kernel)")

if scripts/vcan.sh probe; then
  echo "== bus integration tests on vcan0, natively (every test of tests/vcan)" >&2
  scripts/vcan.sh up vcan0
  TCU_BUS=vcan .venv/bin/python -m pytest -q -s tests/vcan
  buses+=("vcan0 natively (all of tests/vcan)")
else
  echo "== what needs a kernel (vcan itself, ISO-TP, the kernel's J1939) on vcan0 in a VM: this host's kernel has no vcan (QEMU/TCG, about 40 s to boot)" >&2
  # Through a pipe: the guest reopens a host stdout that is a file and would truncate it.
  scripts/vcan.sh vm "scripts/vcan.sh up vcan0 && TCU_BUS=vcan .venv/bin/python -m pytest -q -s -p no:cacheprovider -m kernel tests/vcan" 2>&1 | cat
  buses+=("vcan0 in a VM (the tests marked kernel)")
fi

for n in "${not_run[@]}"; do
  echo "NOT RUN: $n" >&2
done
for b in "${buses[@]}"; do
  echo "bus: $b" >&2
done
echo "scripts/test.sh: all checks that ran passed" >&2
