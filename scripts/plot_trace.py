#!/usr/bin/env python3
"""Draws a `tcu-emu simulate` trace: shaft speeds, synchronizer torques, mesh
deflections (gearbox rig) or engine/primary/secondary speeds, clutch torque
and synchronizer torques (driveline rig).

usage: scripts/plot_trace.py trace.csv [out.png]
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def load(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, data = rows[0], [[float(x) for x in r] for r in rows[1:]]
    return {h: [r[i] for r in data] for i, h in enumerate(header)}, header


def main():
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    src = sys.argv[1]
    out = sys.argv[2] if len(sys.argv) > 2 else src.rsplit(".", 1)[0] + ".png"
    col, header = load(src)
    t = col["t"]
    gears = [h[2:] for h in header if h.startswith("F_")]
    if "w_e" in col:
        fig, ax = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
        for k, label in [("w_e", "engine w_e"), ("w_p", "primary w_p"), ("w_s", "secondary w_s")]:
            ax[0].plot(t, col[k], label=label)
        ax[0].set_ylabel("rad/s")
        ax[1].plot(t, col["c_p_nm"], label="C_p (damper, torque sensor)")
        ax[1].plot(t, col["clutch_torque_nm"], label="clutch torque")
        ax[1].plot(t, col["clutch_capacity_nm"], "--", label="clutch capacity")
        ax[1].set_ylabel("N m")
        for g in gears:
            if any(abs(x) > 1.0 for x in col[f"F_{g}"]):
                ax[2].plot(t, col[f"F_{g}"], label=f"sync {g}")
        ax[2].set_ylabel("N m")
        ax[2].set_ylim(-100, 100)
    else:
        fig, ax = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
        ax[0].plot(t, col["w_p"], label="w_p")
        ax[0].plot(t, col["w_s"], label="w_s")
        for g in gears:
            ax[0].plot(t, col[f"w_{g}"], lw=0.6, label=f"w_{g}")
        ax[0].set_ylabel("rad/s")
        for g in gears:
            if any(abs(x) > 1.0 for x in col[f"F_{g}"]):
                ax[1].plot(t, col[f"F_{g}"], label=f"F_{g}")
        ax[1].set_ylabel("sync torque, N m")
        ax[1].set_ylim(-100, 100)
        for g in gears:
            ax[2].plot(t, [1e3 * x for x in col[f"theta_{g}"]], lw=0.6, label=f"theta_{g}")
        ax[2].set_ylabel("mesh deflection, mrad")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=7, ncol=4)
    ax[-1].set_xlabel("t, s")
    fig.suptitle(src)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
