#!/usr/bin/env python3
"""The physics against an independent Python reference on the same gearbox
(issue 13): each gearbox-rig scenario through `tcu-emu simulate --scenario`
(CPU time of the process, CSV written, best of 5) and through the two scipy
solvers of tests/python/gearbox_ref.py on the same output times (event-driven
exact stick/slip, and Radau IIA with a smoothed sgn), with the Radau
solution's distance from the event-driven one.

Usage: bench_reference.py BIN [INTEGRATOR ...]   One JSON line on stdout.
INTEGRATOR: the rig's `integrator` values to time (default: exact).
"""
import json
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "python"))
from gearbox_ref import Rig, solve_event_driven, solve_radau, with_integrator  # noqa: E402

SCENARIOS = ["sync_1_2", "backlash_reversal", "locked_run_up"]


def child_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def ours(binary, scenario, out, integrator):
    path = out + f".{integrator}.toml"
    pathlib.Path(path).write_text(with_integrator(pathlib.Path(scenario).read_text(), integrator))
    best = None
    for _ in range(5):
        before = child_cpu()
        args = [binary, "simulate", "--scenario", path, "--out", out, "--quiet"]
        subprocess.run(args, check=True, capture_output=True)
        cpu = child_cpu() - before
        best = cpu if best is None else min(best, cpu)
    return best


def main():
    binary = sys.argv[1]
    integrators = sys.argv[2:] or ["exact"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in SCENARIOS:
            scenario = ROOT / "tests" / "scenarios" / f"{name}.toml"
            out = os.path.join(tmp, f"{name}.csv")
            row = {"scenario": name}
            for integ in integrators:
                row[f"ours_{integ}_cpu_s"] = ours(binary, scenario, out, integ)
            t = np.genfromtxt(out, delimiter=",", skip_header=1, usecols=0)
            rig = Rig(scenario)
            row["simulated_s"] = rig.duration_s
            c0 = time.process_time()
            _, ref, _, events = solve_event_driven(rig, t)
            row["event_driven_cpu_s"] = time.process_time() - c0
            row["event_driven_events"] = events
            c0 = time.process_time()
            _, rad, steps = solve_radau(rig, t)
            row["radau_cpu_s"] = time.process_time() - c0
            row["radau_steps"] = steps
            m = rig.m
            row["radau_max_speed_error_rad_s"] = float(np.abs(rad[:, :m] - ref[:, :m]).max())
            rows.append(row)
    print(json.dumps({"rows": rows, "integrators": integrators}))


if __name__ == "__main__":
    main()
