#!/usr/bin/env python3
"""Turns `tcu-emu dbc decode` JSON lines into one CSV: t, message, then one
column per MESSAGE.SIGNAL seen (empty where a row is another message)."""
import csv
import json
import sys

rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
cols = []
for r in rows:
    for s in r.get("signals", {}):
        c = f"{r['message']}.{s}"
        if c not in cols:
            cols.append(c)
with open(sys.argv[2], "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["t", "message"] + cols)
    for r in rows:
        if r.get("message") is None:
            continue
        vals = {f"{r['message']}.{k}": v for k, v in r["signals"].items()}
        w.writerow([r["t"], r["message"]] + [vals.get(c, "") for c in cols])
