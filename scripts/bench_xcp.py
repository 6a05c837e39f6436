#!/usr/bin/env python3
"""XCP's cost to the real-time loop (issue 26), natively on the socketcand hub.

TCU + ECM at standstill on one hub, each run in a TCU process of its own,
SECS long, alternately: XCP enabled but no master (A), and pyxcp connected
over UDP with one DAQ list of 50 signals on the 1 ms event (B). From each
TCU's summary: the tick cost (wall time, mean, per scheduler wake-up,
which runs `steps` control steps), the scheduler thread's CPU per wake-up,
overran ticks and late cycles; the DAQ samples pyxcp received. The added
cost per 1 ms control step is (mean B - mean A) / steps, the median over
the pairs: of CPU, and of wall time (which also counts the time pyxcp and
the hub, on the same cores, take the CPU away).

Prints a JSON line (scripts/bench_table.py reads target/bench/xcp.json).

Usage: bench_xcp.py BIN [SECS] [PAIRS]"""
import json
import re
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hub import DBC, Proc, free_port, hub, isolated_env, tcu_late  # noqa: E402


def key_for_seed(resource, seed):
    """docs/xcp.md's key."""
    s = int.from_bytes(bytes(seed[:4]), "little") ^ (0x58435000 | resource)
    return (((s << 11) | (s >> 21)) & 0xFFFFFFFF).to_bytes(4, "little")


def tick_mean_ms(err):
    m = re.search(r"timing: tick cost mean ([\d.]+) ms", err)
    return float(m[1]) if m else None


def cpu_mean_ms(err):
    m = re.search(r"timing: scheduler CPU per tick \(sleep and work\) mean ([\d.]+) ms", err)
    return float(m[1]) if m else None


def steps_per_wake(err):
    m = re.search(r"timing: \d+ ticks of ([\d.]+) ms", err)
    return round(float(m[1]) / 1.0) if m else None


def measurements(bin_, cfg):
    """(name, address, pyxcp type) of the A2L's FLOAT32 measurements."""
    import subprocess
    text = subprocess.run([bin_, "a2l", "--config", str(cfg), "--dbc", str(DBC)], capture_output=True,
                          check=True, text=True).stdout
    out = []
    for m in re.finditer(r"/begin MEASUREMENT (\S+) \"[^\"]*\"\s+(\w+).*?ECU_ADDRESS (\d+)", text, re.S):
        if m[2] == "FLOAT32_IEEE":
            out.append((m[1], int(m[3]), 0, "F32"))
    return out


def run(bin_, secs, daq):
    d = Path(tempfile.mkdtemp(prefix="tcu-xcp-bench-"))
    (d / "run").mkdir(mode=0o700)
    env = isolated_env(d)
    port = free_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        udp = s.getsockname()[1]
    cfg = d / "xcp.toml"
    cfg.write_text(f'[xcp]\nudp = "127.0.0.1:{udp}"\n')
    h = hub(bin_, port, d)
    bus = f"socketcand://127.0.0.1:{port}/vcan0"
    tcu = Proc("tcu", [bin_, "run", "--can", bus, "--dbc", DBC, "--config", cfg], env=env, wait_for="receiving",
               log_dir=d)
    ecm = Proc("ecm", [bin_, "ecm", "--can", bus, "--dbc", DBC], env=env, wait_for="receiving", log_dir=d)
    samples = 0
    if daq:
        from pyxcp import Master
        from pyxcp.config import create_application_from_config, set_application
        from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
        app = create_application_from_config({
            "Transport": {"Eth": {"host": "127.0.0.1", "port": udp, "protocol": "UDP"}},
            "General": {"seed_n_key_function": key_for_seed},
        })
        app.transport.layer = "ETH"
        set_application(app)
        sig = measurements(bin_, cfg)[:50]
        got = [0]

        class Count(DaqOnlinePolicy):
            def initialize(self):
                pass

            def finalize(self):
                pass

            def on_daq_list(self, daq_list, ts0, ts1, payload):
                got[0] += 1

        policy = Count([DaqList(name="fifty", event_num=0, stim=False, enable_timestamps=True, measurements=sig,
                                priority=0, prescaler=1)])
        with Master("eth", config=app, policy=policy) as x:
            x.connect()
            x.cond_unlock()
            policy.setup()
            policy.start()
            time.sleep(secs)
            policy.stop()
            x.disconnect()
        samples, n_sig = got[0], len(sig)
    else:
        time.sleep(secs)
        n_sig = 0
    tcu_err, _, _ = tcu.stop(), ecm.stop(), h.stop()
    late, overran, ticks = tcu_late(tcu_err)
    return {"daq_signals": n_sig, "daq_samples": samples, "tick_mean_ms": tick_mean_ms(tcu_err),
            "cpu_mean_ms": cpu_mean_ms(tcu_err),
            "steps_per_wake": steps_per_wake(tcu_err), "late": late, "overran": overran, "ticks": ticks,
            "log": str(d)}


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    bin_ = sys.argv[1]
    secs = float(sys.argv[2]) if len(sys.argv) > 2 else 20.0
    pairs = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    rows = []
    for _ in range(pairs):
        rows.append((run(bin_, secs, False), run(bin_, secs, True)))
    steps = rows[0][0]["steps_per_wake"] or 1
    added_us = [(b["tick_mean_ms"] - a["tick_mean_ms"]) * 1e3 / steps for a, b in rows]
    added_cpu_us = [(b["cpu_mean_ms"] - a["cpu_mean_ms"]) * 1e3 / steps for a, b in rows]
    out = {"bench": "xcp_daq_udp", "secs": secs, "pairs": pairs, "steps_per_wake": steps,
           "added_cpu_us_per_step": round(statistics.median(added_cpu_us), 3),
           "added_us_per_step": round(statistics.median(added_us), 3),
           "added_us_per_step_each": [round(x, 3) for x in added_us],
           "late_with_daq": sum(b["late"] for _, b in rows), "overran_with_daq": sum(b["overran"] or 0 for _, b in rows),
           "ticks_with_daq": sum(b["ticks"] or 0 for _, b in rows),
           "daq_samples_per_s": round(statistics.mean(b["daq_samples"] for _, b in rows) / secs, 1),
           "daq_signals": rows[0][1]["daq_signals"], "runs": rows}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
