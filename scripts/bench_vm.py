#!/usr/bin/env python3
"""The kernel-bus figures of scripts/bench.sh, run inside the VM on vcan0
(`scripts/vcan.sh vm`): prints one JSON object.

- cycle: the TCU and `tcu-emu ecm` for 20 s while can-utils' cangen sends
  one frame every 10 ms (`cangen -g 10`) in the same run; the periods of
  TCU_Status and of cangen's frames as candump timestamps them: median,
  p99, p99.9 and max of |period - 10 ms|.
- load: 60 s (`LOAD_S`) of foreign traffic by cangen at a 0.05 ms gap
  (asked: 20,000 frames/s; what it managed is measured) beside the ECM's
  frames: the TCU's late cycles,
  the ECM frames the ECM sent against those the TCU received, the kernel's
  interface counters, the daemon's CPU time and peak RSS.

- latency: the TCU and the ECM; a driver written here (cantools, autosar-e2e)
  sends DRV_Controls every 100 ms and moves the selector N <-> D every
  second, brake on: from each first DRV_Controls frame with the new selector
  to the first TCU_Status with that SelectorPosition, in candump's
  timestamps. (No TCU frame echoes the engine's torque; the selector is the
  input that the TCU reflects at once.)
- scale: N instances (TCU and ECM) each on its own vcan for 15 s, N = 1, 2,
  3: late cycles and CPU per instance.

Usage (in the VM): bench_vm.py BIN DBC"""
import json
import os
import re
import signal
import statistics
import subprocess as sp
import sys
import tempfile
import time

IFACE = "vcan0"
ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def periods_ms(ts):
    return [(b - a) * 1e3 for a, b in zip(ts, ts[1:])]


def deviation(ts, period_ms):
    dev = sorted(abs(p - period_ms) for p in periods_ms(ts))
    if not dev:
        return None
    pick = lambda q: dev[min(len(dev) - 1, int(q * (len(dev) - 1)))]
    return {"n": len(ts), "median_period_ms": round(statistics.median(periods_ms(ts)), 3),
            "p99_dev_ms": round(pick(0.99), 3), "p999_dev_ms": round(pick(0.999), 3),
            "max_dev_ms": round(dev[-1], 3)}


def read_dump(path):
    out = []
    for line in open(path):
        parts = line.split()
        if len(parts) != 3:
            continue
        ident = parts[2].partition("#")[0]
        out.append((float(parts[0].strip("()")), int(ident, 16)))
    return out


def stop(p):
    p.send_signal(signal.SIGINT)
    try:
        return p.communicate(timeout=30)
    except sp.TimeoutExpired:
        p.kill()
        return p.communicate()


def summary_value(err, message, field):
    for line in err.splitlines():
        if f" {message}:" in line and field in line:
            m = re.search(rf"{field} (\d+)", line)
            if m:
                return int(m.group(1))
    return None


def socket_dropped(err):
    """What the kernel dropped for the TCU's receive socket (SO_RXQ_OVFL), all its IDs."""
    m = re.search(r"receive: (\d+) frames dropped by the kernel", err)
    return int(m.group(1)) if m else None


def kernel_counters():
    base = f"/sys/class/net/{IFACE}/statistics/"
    return {k: int(open(base + k).read()) for k in ("rx_packets", "tx_packets", "rx_dropped", "tx_dropped")}


def proc_figures(pid):
    """A running process's CPU time (s) and peak RSS (KiB), from /proc."""
    stat = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    cpu_s = (int(stat[11]) + int(stat[12])) / os.sysconf("SC_CLK_TCK")
    hwm = next(int(l.split()[1]) for l in open(f"/proc/{pid}/status") if l.startswith("VmHWM:"))
    return round(cpu_s, 2), hwm


def cycle(binary, dbc, seconds=20):
    dump = open("/tmp/bench_cycle.log", "w")
    cd = sp.Popen(["candump", "-L", IFACE], stdout=dump)
    tcu = sp.Popen([binary, "run", "--can", IFACE, "--dbc", dbc, "--config", "scripts/vm-plant.toml"],
                   stderr=sp.PIPE, text=True)
    ecm = sp.Popen([binary, "ecm", "--can", IFACE, "--dbc", dbc], stderr=sp.PIPE, text=True)
    time.sleep(3)
    gen = sp.Popen(["cangen", IFACE, "-g", "10", "-I", "555", "-L", "8", "-D", "i", "-n", str(seconds * 100)])
    gen.wait()
    stop(ecm)
    _, err = stop(tcu)
    cd.send_signal(signal.SIGINT)
    cd.wait()
    dump.close()
    frames = read_dump("/tmp/bench_cycle.log")
    t0 = min((t for t, i in frames if i == 0x555), default=0.0)
    t1 = max((t for t, i in frames if i == 0x555), default=0.0)
    ours = [t for t, i in frames if i == 0x120 and t0 <= t <= t1]
    theirs = [t for t, i in frames if i == 0x555]
    return {"tcu_status": deviation(ours, 10.0), "cangen": deviation(theirs, 10.0),
            "tcu_late": summary_value(err, "TCU_Status", "late")}


def load(binary, dbc, seconds):
    before = kernel_counters()
    tcu = sp.Popen([binary, "run", "--can", IFACE, "--dbc", dbc, "--config", "scripts/vm-plant.toml"],
                   stderr=sp.PIPE, text=True)
    # The TCU listens before the ECM's first frame (and hears its last:
    # the ECM stops first).
    time.sleep(2)
    ecm = sp.Popen([binary, "ecm", "--can", IFACE, "--dbc", dbc], stderr=sp.PIPE, text=True)
    time.sleep(3)
    gen = sp.Popen(["cangen", IFACE, "-g", "0.05", "-I", "7A0", "-L", "8", "-D", "r", "-n", str(seconds * 20000)],
                   stderr=sp.DEVNULL)
    t_start = time.monotonic()
    try:
        gen.wait(timeout=seconds)
    except sp.TimeoutExpired:
        gen.kill()
    gen_s = time.monotonic() - t_start
    tcu_cpu_s, tcu_rss_kib = proc_figures(tcu.pid)
    _, ecm_err = stop(ecm)
    _, err = stop(tcu)
    after = kernel_counters()
    sent = lambda text: sum(int(x) for x in re.findall(r"summary: (?:tx |rx )?[^:]+: sent (\d+)", text))
    kernel = {k: after[k] - before[k] for k in after}
    # What cangen managed (under QEMU/TCG it does not reach 20,000/s): every
    # frame on the interface less the TCU's and the ECM's.
    foreign = kernel["tx_packets"] - sent(err) - sent(ecm_err)
    return {
        "seconds": round(gen_s), "foreign_frames": foreign, "foreign_frames_per_s": round(foreign / gen_s),
        "tcu_late": {m: summary_value(err, m, "late") for m in ("TCU_Status", "TCU_Speeds", "TCU_TorqueRequest")},
        "ecm_torque_sent": summary_value(ecm_err, "ECM_Torque", "sent"),
        "ecm_torque_received": summary_value(err, "ECM_Torque", "received"),
        "ecm_torque_dropped": summary_value(err, "ECM_Torque", "dropped"),
        "tcu_socket_dropped": socket_dropped(err),
        "kernel": kernel,
        "tcu_cpu_s": tcu_cpu_s, "tcu_peak_rss_kib": tcu_rss_kib, "run_s": round(gen_s + 3, 1),
    }


def latency(binary, dbc, seconds=20):
    sys.path[:0] = [str(ROOT / "tests" / "python")]
    import can
    import cantools
    from tcu_ref import COUNTER_MODULO, protect
    db = cantools.database.load_file(dbc)
    drv, st = db.get_message_by_name("DRV_Controls"), db.get_message_by_name("TCU_Status")
    dump = open("/tmp/bench_latency.log", "w")
    cd = sp.Popen(["candump", "-L", IFACE], stdout=dump)
    tcu = sp.Popen([binary, "run", "--can", IFACE, "--dbc", dbc, "--config", "scripts/vm-plant.toml"],
                   stderr=sp.PIPE, text=True)
    ecm = sp.Popen([binary, "ecm", "--can", IFACE, "--dbc", dbc], stderr=sp.PIPE, text=True)
    bus = can.Bus(interface="socketcan", channel=IFACE)
    k, t0 = 0, time.monotonic()
    nxt = t0
    while time.monotonic() - t0 < seconds:
        elapsed = time.monotonic() - t0
        sel = 2 if elapsed < 3 or int(elapsed) % 2 == 0 else 3
        vals = {s.name: 0 for s in drv.signals}
        vals.update(Counter=k % COUNTER_MODULO, SelectorRequest=sel, BrakePressed=1)
        bus.send(can.Message(arbitration_id=drv.frame_id, is_extended_id=False,
                             data=protect(drv, bytearray(drv.encode(vals)))))
        k += 1
        nxt += 0.1
        time.sleep(max(0.0, nxt - time.monotonic()))
    bus.shutdown()
    stop(ecm)
    stop(tcu)
    cd.send_signal(signal.SIGINT)
    cd.wait()
    dump.close()
    events, want, since = [], None, None
    for line in open("/tmp/bench_latency.log"):
        ts, _, frame = line.split()
        ident, _, data = frame.partition("#")
        t, i = float(ts.strip("()")), int(ident, 16)
        if i == drv.frame_id:
            v = db.decode_message(i, bytes.fromhex(data), decode_choices=False)["SelectorRequest"]
            if v != want:
                want, since = v, t
        elif i == st.frame_id and since is not None:
            if db.decode_message(i, bytes.fromhex(data), decode_choices=False)["SelectorPosition"] == want:
                events.append((t - since) * 1e3)
                since = None
    events = sorted(events[1:])  # the first is the start-up's N
    if not events:
        return None
    return {"n": len(events), "median_ms": round(statistics.median(events), 1),
            "p99_ms": round(events[min(len(events) - 1, int(0.99 * (len(events) - 1)))], 1),
            "max_ms": round(events[-1], 1)}


def scale(binary, dbc, seconds=15, most=3):
    out = []
    for n in range(1, most + 1):
        ifaces = [f"vcan{k}" for k in range(1, n + 1)]
        for i in ifaces:
            sp.run(["ip", "link", "add", "dev", i, "type", "vcan"], stderr=sp.DEVNULL)
            sp.run(["ip", "link", "set", i, "up"], check=True)
        procs = []
        for i in ifaces:
            procs.append(sp.Popen([binary, "run", "--can", i, "--dbc", dbc, "--config", "scripts/vm-plant.toml"],
                                  stderr=sp.PIPE, text=True, env={**os.environ, "XDG_STATE_HOME": f"/tmp/state-{i}"}))
            procs.append(sp.Popen([binary, "ecm", "--can", i, "--dbc", dbc], stderr=sp.PIPE, text=True))
        time.sleep(seconds)
        cpu = [proc_figures(p.pid)[0] for p in procs[0::2]]
        errs = [stop(p)[1] for p in procs]
        late = [summary_value(e, "TCU_Status", "late") for e in errs[0::2]]
        out.append({"instances": n, "late": late, "tcu_cpu_s": cpu, "seconds": seconds})
    return out


# The plant's kept configurations in a fresh folder (the VM's home is
# read-only): the bench's first daemon starts cold, later ones find what
# earlier ones built, as a user's second run does.
os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="tcu-bench-cache-")


def floor(seconds=3.0, gap_s=0.5e-3):
    """The VM's noise floor, the peer of its timing rows: a loop reading the
    clock with nothing else running; every gap over 0.5 ms is time the
    emulated CPU was not run (or this process not scheduled)."""
    gaps = []
    t0 = last = time.perf_counter()
    while last - t0 < seconds:
        now = time.perf_counter()
        if now - last > gap_s:
            gaps.append(now - last)
        last = now
    gaps.sort()
    q = lambda p: round(gaps[min(len(gaps) - 1, int(p * len(gaps)))] * 1e3, 2) if gaps else 0.0
    return {"seconds": seconds, "gaps_per_s": round(len(gaps) / seconds), "median_ms": q(0.5), "p99_ms": q(0.99),
            "max_ms": round(gaps[-1] * 1e3, 2) if gaps else 0.0}


def main():
    binary, dbc = sys.argv[1], sys.argv[2]
    seconds = int(os.environ.get("LOAD_S", "60"))
    result = {"floor": floor(), "cycle": cycle(binary, dbc), "load": load(binary, dbc, seconds),
              "latency": latency(binary, dbc), "scale": scale(binary, dbc)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
