#!/usr/bin/env bash
# Checksums of what a refactor must not change: the offline closed loop on
# every driving cycle, every model scenario, and `dbc decode` on the golden
# frames of the DBC corpus (where ../shared/dbc-corpus or TCU_DBC_CORPUS is).
# Run before and after a change and diff the output. Release build.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/tcu-emu
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
for c in tests/cycles/*.toml; do
  "$bin" simulate --drive "$c" --out "$work/drive.csv" 2>"$work/drive.err"
  echo "$(sha256sum < "$work/drive.csv" | cut -c1-16) drive $c: $(sed 's/.*shifts: //' "$work/drive.err")"
done
for s in tests/scenarios/*.toml; do
  "$bin" simulate --quiet --scenario "$s" --out "$work/sc.csv" 2>/dev/null
  echo "$(sha256sum < "$work/sc.csv" | cut -c1-16) scenario $s"
done
corpus=${TCU_DBC_CORPUS:-../shared/dbc-corpus}
if [ -d "$corpus" ]; then
  python3 - "$corpus" "$work/logs" <<'PY'
import json, pathlib, sys
corpus, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
out.mkdir()
for j in sorted(corpus.glob("*/*.dbc.json")):
    d = json.loads(j.read_text())
    lines = []
    for k, f in enumerate(d["frames"]):
        ident = f"{f['id']:08X}" if f["extended"] else f"{f['id']:03X}"
        sep = "##0" if f["fd"] else "#"
        lines.append(f"({k / 1000:.6f}) vcan0 {ident}{sep}{f['data']}")
    (out / f"{j.parent.name}__{j.name[:-5]}.log").write_text("\n".join(lines) + "\n")
PY
  all=$(for l in "$work"/logs/*.log; do
    d=$(basename "$l" .log); d="$corpus/${d%%__*}/${d#*__}"
    "$bin" dbc decode "$d" < "$l" 2>/dev/null | sha256sum | cut -c1-16
  done | sha256sum | cut -c1-16)
  echo "$all dbc decode of $(ls "$work"/logs | wc -l) corpus files"
else
  echo "no DBC corpus at $corpus: dbc decode not fingerprinted"
fi
