#!/usr/bin/env python3
"""The dashboard's cost to the TCU (issue 27), natively on the socketcand hub.

TCU + ECM at standstill on one hub, a TCU process of its own per run, SECS
long, with 0, 1 and 5 headless chromium pages (selenium, Debian's
chromedriver) on its dashboard, each receiving the event stream and
drawing. Per run, over the window (the pages open and drawing, their
start-up left out): the TCU process's CPU (user + system, all its
threads: the scheduler, the HTTP server, the serializer) as % of one core,
its late cycles (every transmitted message's) and overran wake-ups (the
registry's Node.Overruns), both read from its own /api/snapshot before and
after, and the events the pages received; from the summary, the scheduler
thread's CPU per wake-up over the whole run.
The added cost is the run's CPU minus the 0-page run's, median over
ROUNDS rounds. The browsers share the machine's cores with the TCU: a
fourth run has the TCU's scheduler at SCHED_FIFO 50 (`[daemon]
realtime_priority`, which needs root or CAP_SYS_NICE), to tell the CPU the
browsers take from the TCU from what its server costs it.

Prints a JSON line (scripts/bench_table.py reads target/bench/dashboard.json).

Usage: bench_dashboard.py BIN [SECS] [ROUNDS]"""
import json
import statistics
import urllib.request
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hub import DBC, Proc, cpu_s, free_port, hub, isolated_env, tcu_late  # noqa: E402
from bench_xcp import cpu_mean_ms, steps_per_wake  # noqa: E402

# (pages, the scheduler's SCHED_FIFO priority)
RUNS = ((0, None), (1, None), (5, None), (5, 50))
COUNT_EVENTS = """
window.__events = 0;
const es = new EventSource('/api/stream');
es.onmessage = () => { window.__events += 1; };
"""


def chromium(profile):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    o = webdriver.ChromeOptions()
    o.binary_location = "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--window-size=1280,1700", f"--user-data-dir={profile}"):
        o.add_argument(a)
    return webdriver.Chrome(options=o, service=Service("/usr/bin/chromedriver"))


def counts(web):
    """(late cycles of every transmitted message, overran wake-ups) now."""
    with urllib.request.urlopen(f"http://127.0.0.1:{web}/api/registry", timeout=5) as r:
        names = [s["name"] for s in json.load(r)]
    with urllib.request.urlopen(f"http://127.0.0.1:{web}/api/snapshot", timeout=5) as r:
        snap = json.load(r)
    return sum(t["late"] for t in snap["tx"]), snap["values"][names.index("Node.Overruns")]


def run(bin_, secs, pages, priority):
    d = Path(tempfile.mkdtemp(prefix="tcu-dash-bench-"))
    (d / "run").mkdir(mode=0o700)
    env = isolated_env(d)
    port, web = free_port(), free_port()
    h = hub(bin_, port, d)
    bus = f"socketcand://127.0.0.1:{port}/vcan0"
    cfg = d / "tcu.toml"
    cfg.write_text(f"[daemon]\nrealtime_priority = {priority}\n" if priority else "")
    tcu = Proc("tcu", [bin_, "run", "--can", bus, "--dbc", DBC, "--config", cfg, "--dashboard", f"127.0.0.1:{web}"],
               env=env, wait_for="receiving", log_dir=d)
    ecm = Proc("ecm", [bin_, "ecm", "--can", bus, "--dbc", DBC], env=env, wait_for="receiving", log_dir=d)
    browsers = []
    try:
        for k in range(pages):
            b = chromium(d / f"profile{k}")
            b.get(f"http://127.0.0.1:{web}/")
            b.execute_script(COUNT_EVENTS)
            browsers.append(b)
        time.sleep(2.0)
        late0, over0 = counts(web)
        c0, t0 = cpu_s(tcu.p.pid), time.monotonic()
        e0 = [b.execute_script("return window.__events") for b in browsers]
        time.sleep(secs)
        c1, t1 = cpu_s(tcu.p.pid), time.monotonic()
        e1 = [b.execute_script("return window.__events") for b in browsers]
        late1, over1 = counts(web)
    finally:
        for b in browsers:
            b.quit()
    tcu_err, _, _ = tcu.stop(), ecm.stop(), h.stop()
    late, overran, ticks = tcu_late(tcu_err)
    return {"pages": pages, "priority": priority, "cpu_pct": round(100 * (c1 - c0) / (t1 - t0), 2),
            "sched_cpu_ms_per_wake": cpu_mean_ms(tcu_err), "steps_per_wake": steps_per_wake(tcu_err),
            "late": late1 - late0, "overran": over1 - over0, "wakeups": round((t1 - t0) / 0.01),
            "whole_run": {"late": late, "overran": overran, "ticks": ticks},
            "events_per_s_per_page": round(statistics.mean(b - a for a, b in zip(e0, e1)) / (t1 - t0), 1)
            if browsers else 0.0, "log": str(d)}


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    bin_ = sys.argv[1]
    secs = float(sys.argv[2]) if len(sys.argv) > 2 else 15.0
    rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    runs = [[run(bin_, secs, n, prio) for n, prio in RUNS] for _ in range(rounds)]
    out = {"bench": "dashboard", "secs": secs, "rounds": rounds, "runs": runs}
    for k, (n, prio) in enumerate(RUNS):
        if n == 0:
            continue
        tag = f"{n}_pages" + (f"_fifo{prio}" if prio else "")
        added = [r[k]["cpu_pct"] - r[0]["cpu_pct"] for r in runs]
        out[f"added_cpu_pct_{tag}"] = round(statistics.median(added), 2)
        out[f"late_{tag}"] = sum(r[k]["late"] for r in runs)
        out[f"overran_{tag}"] = sum(r[k]["overran"] or 0 for r in runs)
        out[f"wakeups_{tag}"] = sum(r[k]["wakeups"] for r in runs)
        out[f"events_per_s_{tag}"] = round(statistics.mean(r[k]["events_per_s_per_page"] for r in runs), 1)
    out["cpu_pct_0_pages"] = statistics.median(r[0]["cpu_pct"] for r in runs)
    out["late_0_pages"] = sum(r[0]["late"] for r in runs)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
