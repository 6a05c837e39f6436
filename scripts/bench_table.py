#!/usr/bin/env python3
"""Prints scripts/bench.sh's table from the figures it left in a folder:
figure, ours, peer, ratio, goal, met. A figure that was not measured says so.

Usage: bench_table.py DIR"""
import json
import pathlib
import re
import sys


def load_json(path):
    try:
        text = path.read_text().strip().splitlines()
        return json.loads(text[-1]) if text else None
    except (OSError, ValueError):
        return None


def main():
    d = pathlib.Path(sys.argv[1])
    rows = []

    def row(figure, ours, peer="-", ratio="-", goal="-", met="-"):
        rows.append((figure, ours, peer, ratio, goal, met))

    peer, ours = load_json(d / "codec_peer.json"), load_json(d / "codec_ours.json")
    dbc = (d / "codec_dbc.txt").read_text().strip() if (d / "codec_dbc.txt").exists() else "?"
    if peer and ours:
        r = peer["cantools_inprocess_ns_per_frame"] / ours["ns_per_frame"]
        row(f"DBC decode in-process, ns/frame ({ours['frames']:,} random frames of {dbc})",
            f"{ours['ns_per_frame']:.0f}", f"{peer['cantools_inprocess_ns_per_frame']:.0f} (cantools Message.decode)",
            f"{r:.0f}x", ">= 100x", "yes" if r >= 100 else "no")
        a = ours["allocations_per_frame"]
        row("heap allocations per decoded frame (counting allocator)", f"{a:.4f}", "-", "-", "0",
            "yes" if a == 0 else "no")
        r = peer["cli_cantools_ns_per_frame"] / peer["cli_ours_ns_per_frame"]
        row("`dbc decode` end to end, CPU ns/frame (start-up included)", f"{peer['cli_ours_ns_per_frame']:.0f}",
            f"{peer['cli_cantools_ns_per_frame']:.0f} (python -m cantools decode)", f"{r:.0f}x", ">= 50x",
            "yes" if r >= 50 else "no")
    else:
        row("DBC codec", "not measured")
    tick = (d / "tick.txt").read_text() if (d / "tick.txt").exists() else ""
    m = re.search(r"all cycles:\n  tick cost: mean ([\d.]+) us, p50 ([\d.]+) us, p99 ([\d.]+) us, "
                  r"p99.9 ([\d.]+) us, max ([\d.]+) us", tick)
    f = re.search(r"noise floor: the host took the CPU away (\d+) times per second \(gaps over 2 us, ([\d.]+) % "
                  r"of the time\): median ([\d.]+) us, p99 ([\d.]+) us, max ([\d.]+) us", tick)
    floor = (f"the host took the CPU away {f[1]}/s: gaps median {f[3]} us, p99 {f[4]} us, max {f[5]} us "
             "(a thread reading the clock, same run)") if f else "-"
    if m:
        mean, _, p99, p999, mx = (float(x) for x in m.groups())
        row("daemon tick (node + strategy + plant), mean, us", f"{mean:.2f}", "-", "-", "<= 10", "yes" if mean <= 10 else "no")
        row("daemon tick, p99.9, us", f"{p999:.1f}", floor, "-", "<= 20", "yes" if p999 <= 20 else "no")
        row("daemon tick, max, us", f"{mx:.0f}", floor, "-", "<= 100", "yes" if mx <= 100 else "no")
        k = re.search(r"all cycles:\n  tick cost:[^\n]*\n  periods by kind: quiet (\d+) \(p50 ([\d.]+)[^)]*\)"
                      r"(?:, exact \d+ \([^)]*\))?, fine (\d+) \(p50 ([\d.]+)", tick)
        if k:
            row(f"daemon tick, a period of fine pieces (no matrices yet: {k[3]} of the cycles' periods), p50, us",
                k[4], f"quiet period p50 {k[2]} us", f"{float(k[4]) / float(k[2]):.0f}x the quiet", "-", "-")
    else:
        row("daemon tick", "not measured")
    model = (d / "model.txt").read_text() if (d / "model.txt").exists() else ""
    for name in ("exact, cold cache, no ledger", "exact, warm cache, no ledger"):
        m = re.search(re.escape(name) + r": [\d.]+ s wall = +(\d+)x real time(?:[^\n]*median (\d+)x)?", model)
        if m:
            row(f"60 s drive, {name}: real-time factor", f"{m.group(1)}x", "-", "-", "-", "-")
    m = re.search(r"steady cruise[^:]*: (\d+)x real time", model)
    if m:
        row("steady cruise in 4th: real-time factor", f"{m.group(1)}x")
    ref = load_json(d / "reference.json")
    if ref:
        for r in ref["rows"]:
            sim = r["simulated_s"]
            for integ in ref["integrators"]:
                ours_s = r[f"ours_{integ}_cpu_s"]
                for peer, key in (("event-driven exact stick/slip (DOP853)", "event_driven_cpu_s"),
                                  ("Radau IIA, smoothed sgn", "radau_cpu_s")):
                    ratio = r[key] / ours_s
                    extra = (f", max speed error {r['radau_max_speed_error_rad_s']:.2g} rad/s"
                             if key == "radau_cpu_s" else f", {r['event_driven_events']} events")
                    row(f"gearbox rig `{r['scenario']}` ({sim} s), `{integ}`: CPU s, process with CSV, "
                        f"against scipy on the same output times",
                        f"{ours_s:.4f} ({sim / ours_s:.1f}x real time)",
                        f"{r[key]:.2f} ({peer}{extra})", f"{ratio:.0f}x", ">= 10,000x",
                        "yes" if ratio >= 10_000 else "no")
    else:
        row("physics against a Python reference (scipy)", "not measured")
    vm = load_json(d / "vm.json")
    fl = vm.get("floor") if vm else None
    if fl:
        row(f"VM noise floor: gaps over 0.5 ms in a loop reading the clock, {fl['seconds']} s, nothing else running",
            f"{fl['gaps_per_s']}/s: median {fl['median_ms']} ms, p99 {fl['p99_ms']} ms, max {fl['max_ms']} ms",
            "-", "-", "-", "-")
    if vm:
        c = vm["cycle"]
        ours_p99, theirs_p99 = c["tcu_status"]["p99_dev_ms"], c["cangen"]["p99_dev_ms"]
        row("VM: TCU_Status period, p99 of abs(period - 10 ms), ms (p99.9, max)",
            f"{ours_p99} ({c['tcu_status']['p999_dev_ms']}, {c['tcu_status']['max_dev_ms']})",
            f"{theirs_p99} ({c['cangen']['p999_dev_ms']}, {c['cangen']['max_dev_ms']}) cangen -g 10",
            f"{ours_p99 / theirs_p99:.1f}" if theirs_p99 else "-", "<= cangen's", "yes" if ours_p99 <= theirs_p99 else "no")
        row("VM: TCU_Status late cycles in the same run", str(c["tcu_late"]), "-", "-", "0", "yes" if c["tcu_late"] == 0 else "no")
        L = vm["load"]
        late = sum(v or 0 for v in L["tcu_late"].values())
        row(f"VM load ({L['foreign_frames_per_s']:,} foreign frames/s for {L['seconds']} s): TCU cycles late",
            str(late), "-", "-", "0", "yes" if late == 0 else "no")
        sent, got, dropped = L["ecm_torque_sent"], L["ecm_torque_received"], L["ecm_torque_dropped"]
        lost = None if sent is None or got is None else sent - got - (dropped or 0)
        row("VM load: ECM_Torque frames lost (ECM sent - TCU received - dropped)", str(lost),
            f"kernel: rx_dropped {L['kernel']['rx_dropped']}, tx_dropped {L['kernel']['tx_dropped']}; "
            f"the TCU's receive socket dropped {L.get('tcu_socket_dropped')} (SO_RXQ_OVFL, all its IDs)", "-", "0",
            "yes" if lost == 0 else "no")
        rss = L["tcu_peak_rss_kib"] / 1024
        row("VM load: the TCU's CPU time, s (of the run)", f"{L['tcu_cpu_s']} ({L['run_s']} s)")
        row("VM load: the TCU's peak RSS, MiB", f"{rss:.1f}", "-", "-", "< 20", "yes" if rss < 20 else "no")
    else:
        row("VM figures (cycle timing against cangen, load)", "not measured")
    lat = vm.get("latency") if vm else None
    if lat:
        row(f"VM: reaction latency, a DRV_Controls selector change to TCU_Status, ms ({lat['n']} changes; p99, max)",
            f"{lat['median_ms']} ({lat['p99_ms']}, {lat['max_ms']})", "-", "-",
            "within one 10 ms cycle", "yes" if lat["max_ms"] <= 10 else "no")
    else:
        row("VM: reaction latency", "not measured")
    sc = vm.get("scale") if vm else None
    if sc:
        holding = [s["instances"] for s in sc if all(x == 0 for x in s["late"])]
        detail = "; ".join(f"{s['instances']}: late {s['late']}, CPU {s['tcu_cpu_s']} s of {s['seconds']} s" for s in sc)
        row("VM: scale, the most instances (TCU + ECM, each on its vcan) with no late cycle", str(max(holding, default=0)),
            detail, "-", "-", "-")
    else:
        row("VM: scale", "not measured")
    hub_rows(d, row)
    print("| figure | ours | peer | ratio | goal | met |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


def hub_rows(d, row):
    """The native rows on the socketcand hub (scripts/bench_hub.py)."""
    ds = load_json(d / "drive_soak.json")
    if ds:
        row(f"`simulate --drive` city x {ds['repeats']} ({ds['simulated_s']:.0f} s): CPU per simulated s, worst "
            f"repeat after the 2nd / the 2nd ({ds['cpu_second_ms_per_s']:.3f} ms)", f"{ds['cpu_worst_later_ratio']:.3f}",
            "-", "-", "<= 1.10", "yes" if ds["cpu_worst_later_ratio"] <= 1.10 else "no")
        row(f"`simulate --drive` city x {ds['repeats']}: peak RSS last / 2nd repeat ({ds['peak_last_mib']:.1f} / "
            f"{ds['peak_second_mib']:.1f} MiB; last third {ds['peak_last_third_ratio']:.3f})", f"{ds['peak_ratio']:.3f}",
            "-", "-", "<= 1.10", "yes" if ds["peak_ratio"] <= 1.10 else "no")
    else:
        row("`simulate --drive` soak", "not measured")
    soak = load_json(d / "hub_soak.json")
    if soak:
        p = soak["status_period_dev_ms"]
        procs = "; ".join(f"{k} {v['cpu_pct']} %, {v['peak_rss_mib']} MiB" for k, v in soak["processes"].items())
        row(f"hub soak, {soak['secs']:.0f} s, {soak['drives']} demo drives: TCU late cycles (overran ticks of "
            f"{soak['tcu_ticks']})", f"{soak['tcu_late_cycles']} ({soak['tcu_overran_ticks']})", "-", "-", "0",
            "yes" if soak["tcu_late_cycles"] == 0 else "no")
        row(f"hub soak: TCU_Status period at python-can, abs(period - 10 ms), ms ({soak['status_frames']} frames): "
            f"p99 (p50, max)", f"{p['p99']} ({p['p50']}, {p['max']})", "-", "-", "p99 <= 0.5",
            "yes" if p["p99"] <= 0.5 else "no")
        row("hub soak: CPU of a core and peak RSS per process", procs)
    else:
        row("hub soak", "not measured")
    inst = load_json(d / "hub_instances.json")
    if inst:
        detail = "; ".join(f"{r['n']}: late {r['tcu_late_cycles']}, overran {r['tcu_overran_ticks']}, "
                           f"{r['cores_used']} cores" for r in inst["rows"])
        n = inst["largest_n_without_late"]
        row(f"hub: N instances (TCU + ECM, each on its channel, {inst['secs']:.0f} s) with no late cycle",
            str(n), detail, "-", ">= 50", "yes" if n >= 50 else "no")
    else:
        row("hub: N instances", "not measured")
    x = load_json(d / "xcp.json")
    if x:
        row(f"XCP on UDP, hub: DAQ of {x['daq_signals']} signals on the 1 ms event, {x['pairs']} x {x['secs']:.0f} s "
            f"against no master: scheduler CPU added per control step (wall time {x['added_us_per_step']} us), "
            f"late cycles ({x['daq_samples_per_s']} samples/s)",
            f"{x['added_cpu_us_per_step']} us, {x['late_with_daq']} late", "-", "-", "<= 5 us, 0 late",
            "yes" if x["added_cpu_us_per_step"] <= 5 and x["late_with_daq"] == 0 else "no")
    else:
        row("XCP DAQ on the hub", "not measured")
    db = load_json(d / "dashboard.json")
    if db:
        row(f"dashboard, hub: TCU process CPU added by 1 and 5 headless chromium pages ({db['rounds']} x "
            f"{db['secs']:.0f} s, {db['events_per_s_5_pages']} events/s a page); late cycles and overran "
            f"wake-ups with 5 (with the scheduler at SCHED_FIFO 50: {db['late_5_pages_fifo50']} late, "
            f"{db['overran_5_pages_fifo50']:.0f} overran)",
            f"+{db['added_cpu_pct_1_pages']} %, +{db['added_cpu_pct_5_pages']} % of a core; "
            f"{db['late_5_pages']} late, {db['overran_5_pages']:.0f} of {db['wakeups_5_pages']} overran",
            "-", "-", "+<= 2 % with 5, 0 late",
            "yes" if db["added_cpu_pct_5_pages"] <= 2 and db["late_5_pages"] == 0 else "no")
    else:
        row("dashboard with browsers", "not measured")
    h = load_json(d / "hub_cost.json")
    if h:
        row(f"hub: 1 sender, 9 readers (10 clients), {h['frames_sent']:,} frames: in/s, delivered/s, "
            "hub CPU per delivered frame", f"{h['frames_in_per_s']:,}, {h['delivered_per_s']:,}, "
            f"{h['hub_cpu_us_per_delivered_frame']} us")
    else:
        row("hub: cost per frame", "not measured")


if __name__ == "__main__":
    main()
