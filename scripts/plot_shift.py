#!/usr/bin/env python3
"""Draws shift.png from a decoded bus trace (`tcu-emu dbc decode` JSON lines):
the paper's Fig. 6/7/9-style panels around one shift: engine, primary and
secondary speeds with the three phases marked; clutch (C_p) and engine
torques with the TCU's torque limit; w_oby (the engine speed request of
phase II) against w_p.

usage: scripts/plot_shift.py trace.jsonl [shift.png] [--shift N]
       scripts/plot_shift.py offline.csv [shift.png] [--shift N]
(N: which shift to zoom on, default 1). The second form reads a
`tcu-emu simulate --drive` CSV, which also has the synchronizer torques
(internal to the plant, not on the bus).
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def series(rows, msg, sig):
    return [(r["t"], r["signals"][sig]) for r in rows if r.get("message") == msg and sig in r.get("signals", {})]


def offline_rows(path):
    """A simulate --drive CSV as bus-like rows (same message/signal names)."""
    import csv
    names = {"engine_rpm": ("PLANT_Engine", "EngineSpeed"), "input_rpm": ("TCU_Speeds", "InputShaftSpeed"),
             "output_rpm": ("TCU_Speeds", "OutputShaftSpeed"), "shift_phase": ("TCU_Status", "ShiftPhase"),
             "c_p_nm": ("TCU_Speeds", "ClutchTorque"), "engine_torque_nm": ("ECM_Torque", "EngineTorqueActual")}
    rows = []
    for r in csv.DictReader(open(path)):
        t = float(r["t"])
        for col, (msg, sig) in names.items():
            rows.append({"t": t, "message": msg, "signals": {sig: float(r[col])}})
        phase = int(r["shift_phase"])
        rows.append({"t": t, "message": "TCU_TorqueRequest", "signals": {
            "TorqueRequestMode": 2 if phase == 2 else 0, "EngineSpeedRequest": float(r["w_oby_rpm"])}})
        rows.append({"t": t, "message": "SYNC", "signals": {k: float(v) for k, v in r.items() if k.startswith("F_")}})
    return rows


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if not args:
        print(__doc__, file=sys.stderr)
        return 2
    which = 1
    if "--shift" in sys.argv:
        which = int(sys.argv[sys.argv.index("--shift") + 1])
    src, out = args[0], (args[1] if len(args) > 1 else "shift.png")
    if src.endswith(".csv"):
        rows = offline_rows(src)
    else:
        rows = [json.loads(l) for l in open(src) if l.strip()]
    rows = [r for r in rows if r.get("t") is not None and "error" not in r]
    t0 = rows[0]["t"] if rows else 0.0
    for r in rows:
        r["t"] -= t0
    phase = series(rows, "TCU_Status", "ShiftPhase")
    # Shift windows: phase leaves 0 and comes back.
    windows, start = [], None
    for t, p in phase:
        if p and start is None:
            start = t
        elif not p and start is not None:
            windows.append((start, t))
            start = None
    if not windows:
        print("no shift in the trace", file=sys.stderr)
        return 1
    s0, s1 = windows[min(which, len(windows)) - 1]
    lo, hi = s0 - 0.4, s1 + 0.6
    win = lambda xs: [(t, v) for t, v in xs if lo <= t <= hi]
    fig, ax = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for (msg, sig, label) in [("PLANT_Engine", "EngineSpeed", "engine w_e"), ("TCU_Speeds", "InputShaftSpeed", "primary w_p"),
                              ("TCU_Speeds", "OutputShaftSpeed", "secondary w_s")]:
        xs = win(series(rows, msg, sig))
        ax[0].plot([t for t, _ in xs], [v for _, v in xs], label=label)
    ax[0].set_ylabel("rpm")
    for (msg, sig, label) in [("TCU_Speeds", "ClutchTorque", "C_p (torque sensor)"), ("ECM_Torque", "EngineTorqueActual", "engine torque"),
                              ("TCU_TorqueRequest", "TorqueRequestLimit", "TCU torque limit")]:
        xs = win(series(rows, msg, sig))
        ax[1].plot([t for t, _ in xs], [v for _, v in xs], label=label)
    syncs = sorted({k for r in rows if r.get("message") == "SYNC" for k in r["signals"]})
    for k in syncs:
        xs = win(series(rows, "SYNC", k))
        if any(abs(v) > 1.0 and abs(v) < 1000 for _, v in xs):
            ax[1].plot([t for t, _ in xs], [max(-150, min(150, v)) for _, v in xs], lw=0.8, label=f"synchronizer {k[2:]} (clipped)")
    ax[1].set_ylabel("N m")
    mode = dict(win(series(rows, "TCU_TorqueRequest", "TorqueRequestMode")))
    oby = [(t, v) for t, v in win(series(rows, "TCU_TorqueRequest", "EngineSpeedRequest")) if mode.get(t) == 2]
    ax[2].plot([t for t, _ in oby], [v for _, v in oby], ".", ms=2, label="w_oby (speed request, phase II)")
    xs = win(series(rows, "TCU_Speeds", "InputShaftSpeed"))
    ax[2].plot([t for t, _ in xs], [v for _, v in xs], label="w_p")
    ax[2].set_ylabel("rpm")
    colors = {1: "#f4cccc", 2: "#cfe2f3", 3: "#d9ead3"}
    for a in ax:
        prev = None
        for t, p in win(phase):
            if p and p != prev:
                a.axvline(t, ls="--", c="grey", lw=0.8)
            prev = p
        for p, c in colors.items():
            ts = [t for t, v in win(phase) if v == p]
            if ts:
                a.axvspan(min(ts), max(ts), color=c, alpha=0.5, lw=0)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    ax[-1].set_xlabel("t since the start of the log, s (phases I red, II blue, III green)")
    fig.suptitle(f"shift {which} of {len(windows)}: {s1 - s0:.3f} s")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
