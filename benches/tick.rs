//! Cost of the daemon's tick (a benchmark, not a test): the TCU's node (frames
//! in, strategy + plant, frames out) with the simulated engine ECU and the
//! driver tool exchanging frames in memory, over the driving cycles, at the
//! 1 ms control period, natively and without CAN. Only the TCU's tick is
//! timed, every period; prints mean, p50, p99, p99.9 and max, and the five
//! worst periods with what the plant did in them.
//!
//! The plant's matrix builds run on a worker thread, handed back at the
//! next tick, as in the daemon; `-- inline` builds them in the tick instead
//! (as the offline paths do).
//!
//! Run: `cargo bench --bench tick` (`-- demo` for one cycle, `-- alone` for
//! the TCU with no peers, `-- rerun` to start each cycle with the
//! configurations a first run of it built, `-- floor` for the host's noise
//! floor alone: a fixed workload timed the same way; `-- xcp` for what an
//! XCP session adds: the demo with a DAQ list of 50 signals on the 1 ms
//! event against the demo with no master, both from the same prebuilt
//! configurations; `-- dashboard` for what the dashboard adds to the tick:
//! the shift recorder's sample each step and a snapshot every 40 ms, as
//! with a page open).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use tcu_emu::bus::Frame;
use tcu_emu::can::mapping::{self, Scope};
use tcu_emu::can::node::{Node, NodeSettings, XcpSettings};
use tcu_emu::can::protection::E2eSettings;
use tcu_emu::can::{Note, Peer};
use tcu_emu::dbc::Database;
use tcu_emu::peers::cycle::Cycle;
use tcu_emu::peers::engine::EngineParams;
use tcu_emu::peers::{DriverPeer, EcmPeer};
use tcu_emu::solver::{BuildJob, Built, ExactStats};

const PERIOD_S: f64 = 1e-3;

/// One timed period.
#[derive(Clone, Copy, Debug)]
struct Period {
    t_s: f64,
    cost_s: f64,
    /// What the plant did in it.
    work: ExactStats,
}

fn deliver(frames: &[Frame], to: &mut [&mut dyn Peer], now_s: f64) {
    for f in frames {
        for p in to.iter_mut() {
            let _ = p.on_frame(now_s, f);
        }
    }
}

/// `alone`: the TCU with no peers on the bus (the engine ECU missing:
/// limp-home, engine stopped); `inline`: builds in the tick.
fn run(
    name: &str,
    cycle: Cycle,
    (alone, inline): (bool, bool),
    seed: Vec<Built>,
) -> (Vec<Period>, Vec<Built>) {
    run_with(name, cycle, (alone, inline), seed, Extra::None)
}

/// An XCP command through the UDP path; its response.
fn xcp(node: &mut Node, packet: &[u8]) -> Vec<u8> {
    let r = node.on_xcp(0.0, packet).expect("a response");
    assert_eq!(r[0], 0xFF, "{packet:02X?}: {r:02X?}");
    r
}

/// CONNECT, unlock DAQ, and one DAQ list of the A2L's first 50 FLOAT32
/// measurements on event 0 (the control step), timestamped, started.
fn start_daq(node: &mut Node) -> usize {
    let text = node.a2l().expect("XCP on").to_string();
    let (file, _) = a2lfile::load_from_string(&text, None, false).expect("A2L");
    let addrs: Vec<u32> = file.project.module[0]
        .measurement
        .iter()
        .filter(|m| m.datatype == a2lfile::DataType::Float32Ieee)
        .filter_map(|m| m.ecu_address.as_ref().map(|a| a.address))
        .take(50)
        .collect();
    xcp(node, &[0xFF, 0]);
    let seed = xcp(node, &[0xF8, 0, 0x04]);
    let k = tcu_emu::xcp::key_for_seed([seed[2], seed[3], seed[4], seed[5]], 0x04);
    xcp(node, &[0xF7, 4, k[0], k[1], k[2], k[3]]);
    xcp(node, &[0xD6]);
    xcp(node, &[0xD5, 0, 1, 0]);
    xcp(node, &[0xD4, 0, 0, 0, 1]);
    xcp(node, &[0xD3, 0, 0, 0, 0, addrs.len() as u8]);
    xcp(node, &[0xE2, 0, 0, 0, 0, 0]);
    for a in &addrs {
        let b = a.to_le_bytes();
        xcp(node, &[0xE1, 0xFF, 4, 0, b[0], b[1], b[2], b[3]]);
    }
    xcp(node, &[0xE0, 0x10, 0, 0, 0, 0, 1, 0]);
    xcp(node, &[0xDE, 2, 0, 0]);
    xcp(node, &[0xDD, 1]);
    addrs.len()
}

/// What a run adds to the plain tick.
#[derive(Copy, Clone, PartialEq, Eq)]
enum Extra {
    None,
    /// A DAQ list of 50 signals on the 1 ms event.
    Daq,
    /// The dashboard: its recorder, and a snapshot every 40 ms.
    Dashboard,
}

fn run_with(
    name: &str,
    cycle: Cycle,
    (alone, inline): (bool, bool),
    seed: Vec<Built>,
    extra: Extra,
) -> (Vec<Period>, Vec<Built>) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let db = Arc::new(Database::load_strict(&root.join("dbc/tcu.dbc")).expect("tcu.dbc"));
    let overrides = BTreeMap::new();
    let tcu_map = mapping::resolve(&db, &overrides, Scope::Tcu).expect("table");
    let bench_map = mapping::resolve(&db, &overrides, Scope::Bench).expect("table");
    let names = E2eSettings::default();
    let settings = NodeSettings {
        xcp: Some(XcpSettings::default()),
        ..NodeSettings::default()
    };
    let mut node = Node::new(Arc::clone(&db), &tcu_map, &settings).expect("node");
    let mut ecm =
        EcmPeer::new(Arc::clone(&db), &bench_map, &names, EngineParams::default()).expect("ecm");
    let duration_s = cycle.duration_s;
    let mut driver =
        DriverPeer::new(Arc::clone(&db), &bench_map, &names, Box::new(cycle)).expect("driver");
    node.start_schedule(0.0);
    node.set_xcp_wake_period(0.01);
    if extra == Extra::Dashboard {
        node.attach_dashboard();
    }
    let publish_every = (tcu_emu::dashboard::PUBLISH_PERIOD_S / PERIOD_S).round() as usize;
    let mut snapshots = 0usize;
    if extra == Extra::Daq {
        println!(
            "{name}: a DAQ list of {} signals on the 1 ms event",
            start_daq(&mut node)
        );
    }
    let mut udp = Vec::new();
    let mut daq_packets = 0usize;
    for b in seed {
        node.insert_built(b);
    }
    let (job_tx, job_rx) = std::sync::mpsc::channel::<BuildJob>();
    let (built_tx, built_rx) = std::sync::mpsc::channel();
    let mut jobs = Vec::new();
    if !inline {
        let mut builder = node.defer_builds().expect("a plant");
        std::thread::spawn(move || {
            for job in job_rx {
                if built_tx.send(builder.build(&job)).is_err() {
                    return;
                }
            }
        });
    }
    let (mut out, mut notes) = (Vec::new(), Vec::<Note>::new());
    let mut periods = Vec::new();
    let steps = (duration_s / PERIOD_S) as usize;
    let peer_every = 10; // the peers tick at their 10 ms cycles
    for k in 0..steps {
        let now_s = k as f64 * PERIOD_S;
        if k % peer_every == 0 && !alone {
            out.clear();
            driver.tick(now_s, &mut out, &mut notes);
            ecm.tick(now_s, &mut out, &mut notes);
            deliver(&out, &mut [&mut node, &mut ecm, &mut driver], now_s);
        }
        let before = node.core().transmission().solver.stats();
        out.clear();
        let start = Instant::now();
        while let Ok(b) = built_rx.try_recv() {
            node.insert_built(b);
        }
        node.tick(now_s, &mut out, &mut notes);
        if extra == Extra::Dashboard && k % publish_every == 0 {
            snapshots += node
                .dashboard_snapshot()
                .map_or(0, |s| s.values.len().min(1));
        }
        node.take_xcp_udp(&mut udp);
        daq_packets += udp.len();
        udp.clear();
        node.take_build_jobs(&mut jobs);
        for j in jobs.drain(..) {
            let _ = job_tx.send(j);
        }
        let cost_s = start.elapsed().as_secs_f64();
        let work = node.core().transmission().solver.stats().since(&before);
        periods.push(Period {
            t_s: now_s,
            cost_s,
            work,
        });
        deliver(&out, &mut [&mut ecm, &mut driver], now_s);
        notes.clear();
    }
    let gear = node.core().output(tcu_emu::tcu::Output::GearActual);
    println!(
        "{name}: {:.0} s, {} periods, last gear {gear}, {daq_packets} XCP packets, {snapshots} dashboard snapshots",
        duration_s,
        periods.len()
    );
    let built = node.core().transmission().solver.export_built();
    (periods, built)
}

/// What `extra` (a DAQ session, the dashboard) adds to the tick: the demo
/// from the same prebuilt configurations, without and with it, twice
/// each, alternately; the mean per control step.
fn added_cost(root: &Path, extra: Extra) {
    let cycle = Cycle::load(&root.join("tests/cycles/demo.toml")).expect("cycle");
    // Each run hands on what it built (its seed with it): every run after
    // the first starts with the same prebuilt configurations.
    let (_, mut built) = run(
        "demo (to build the configurations)",
        cycle.clone(),
        (false, false),
        Vec::new(),
    );
    let mean_us = |p: &[Period]| p.iter().map(|x| x.cost_s).sum::<f64>() / p.len() as f64 * 1e6;
    let mut added = Vec::new();
    for round in 0..2 {
        let (a, kept) = run_with(
            &format!("demo, without ({round})"),
            cycle.clone(),
            (false, false),
            built,
            Extra::None,
        );
        let (b, kept) = run_with(
            &format!("demo, with ({round})"),
            cycle.clone(),
            (false, false),
            kept,
            extra,
        );
        built = kept;
        let (ma, mb) = (mean_us(&a), mean_us(&b));
        println!(
            "  tick mean {ma:.2} us without, {mb:.2} us with: {:+.2} us",
            mb - ma
        );
        added.push(mb - ma);
    }
    let (what, goal) = if extra == Extra::Daq {
        (
            "xcp: DAQ of 50 signals on the 1 ms event adds",
            "; goal <= 5 us",
        )
    } else {
        (
            "dashboard: the shift recorder and a snapshot every 40 ms add",
            "",
        )
    };
    println!(
        "{what} {:.2} us to the mean tick (rounds: {:.2}, {:.2}{goal})",
        f64::midpoint(added[0], added[1]),
        added[0],
        added[1]
    );
}

/// The host's own noise, the peer of the tick figures: a thread reading
/// the clock in a loop for 2 s; every gap of more than 2 us between two
/// readings is time the host took the CPU away (an interrupt, another
/// tenant, the hypervisor). A tick is hit by such a gap with the
/// probability rate x its duration, whatever the emulator does.
fn noise_floor() {
    let start = Instant::now();
    let mut last = start;
    let mut gaps = Vec::new();
    while last.duration_since(start).as_secs_f64() < 2.0 {
        let now = Instant::now();
        let gap = now.duration_since(last).as_secs_f64();
        if gap > 2e-6 {
            gaps.push(gap);
        }
        last = now;
    }
    gaps.sort_by(f64::total_cmp);
    let us = |s: f64| s * 1e6;
    let total: f64 = gaps.iter().sum();
    if gaps.is_empty() {
        println!("noise floor: no gap over 2 us in 2 s");
        return;
    }
    println!(
        "noise floor: the host took the CPU away {:.0} times per second (gaps over 2 us, {:.2} % of the time): median {:.1} us, p99 {:.1} us, max {:.1} us",
        gaps.len() as f64 / 2.0,
        total / 2.0 * 100.0,
        us(quantile(&gaps, 0.5)),
        us(quantile(&gaps, 0.99)),
        us(gaps[gaps.len() - 1])
    );
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

/// Whether a period is of a kind (by what the plant did in it).
type PeriodKind = fn(&Period) -> bool;

fn report(periods: &[Period]) {
    let mut c: Vec<f64> = periods.iter().map(|p| p.cost_s).collect();
    c.sort_by(f64::total_cmp);
    let mean = c.iter().sum::<f64>() / c.len() as f64;
    let us = |s: f64| s * 1e6;
    println!(
        "  tick cost: mean {:.2} us, p50 {:.2} us, p99 {:.2} us, p99.9 {:.1} us, max {:.1} us (of a {:.0} us period)",
        us(mean),
        us(quantile(&c, 0.5)),
        us(quantile(&c, 0.99)),
        us(quantile(&c, 0.999)),
        us(c[c.len() - 1]),
        us(PERIOD_S)
    );
    // What a period of each kind costs: medians are robust to the host's
    // gaps, so they are the work itself (the VM's budget at its ~50x).
    let kinds: [(&str, PeriodKind); 5] = [
        ("quiet", |p| {
            p.work.quiet_steps > 0 && p.work.fine_steps == 0 && p.work.splits == 0
        }),
        ("exact", |p| {
            p.work.exact_steps > 0
                && p.work.quiet_steps == 0
                && p.work.fine_steps == 0
                && p.work.splits == 0
        }),
        ("fine", |p| {
            p.work.fine_steps > 0 && p.work.splits == 0 && p.work.configs_built == 0
        }),
        ("split", |p| p.work.splits > 0 && p.work.configs_built == 0),
        ("built", |p| p.work.configs_built > 0),
    ];
    let by_kind: Vec<String> = kinds
        .iter()
        .filter_map(|(name, is)| {
            let mut k: Vec<f64> = periods.iter().filter(|p| is(p)).map(|p| p.cost_s).collect();
            k.sort_by(f64::total_cmp);
            (!k.is_empty()).then(|| {
                format!(
                    "{name} {} (p50 {:.2}, p90 {:.2} us)",
                    k.len(),
                    us(quantile(&k, 0.5)),
                    us(quantile(&k, 0.9))
                )
            })
        })
        .collect();
    println!("  periods by kind: {}", by_kind.join(", "));
    let mut worst: Vec<&Period> = periods.iter().collect();
    worst.sort_by(|a, b| b.cost_s.total_cmp(&a.cost_s));
    for p in worst.iter().take(5) {
        println!(
            "    {:8.3} s: {:6.1} us; {} built, {} fine pieces, {} splits, {} exact pieces, {} quiet",
            p.t_s,
            us(p.cost_s),
            p.work.configs_built,
            p.work.fine_steps,
            p.work.splits,
            p.work.exact_steps,
            p.work.quiet_steps
        );
    }
}

fn main() {
    let mut only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let inline = only.iter().any(|a| a == "inline");
    // `rerun`: each cycle twice, the second run starting with every
    // configuration the first built (what a cache kept from an earlier run
    // of the same parameters would give); the second is reported.
    let rerun = only.iter().any(|a| a == "rerun");
    only.retain(|a| a != "inline" && a != "rerun");
    println!(
        "matrix builds: {}",
        if inline {
            "inline, in the tick (the offline paths)"
        } else {
            "on a worker thread (the daemon)"
        }
    );
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut all = Vec::new();
    for name in ["demo", "city", "highway"] {
        if !only.is_empty() && !only.iter().any(|o| o == name) {
            continue;
        }
        let cycle = Cycle::load(&root.join(format!("tests/cycles/{name}.toml"))).expect("cycle");
        let seed = if rerun {
            let (_, built) = run(
                &format!("{name} (first run)"),
                cycle.clone(),
                (false, inline),
                Vec::new(),
            );
            println!("  {} configurations kept for the second run", built.len());
            built
        } else {
            Vec::new()
        };
        let (p, _) = run(name, cycle, (false, inline), seed);
        report(&p);
        all.extend(p);
    }
    if only.is_empty() {
        println!("all cycles:");
        report(&all);
    }
    if only.iter().any(|o| o == "xcp") {
        added_cost(root, Extra::Daq);
    }
    if only.iter().any(|o| o == "dashboard") {
        added_cost(root, Extra::Dashboard);
    }
    if only.is_empty() || only.iter().any(|o| o == "floor") {
        noise_floor();
    }
    if only.is_empty() || only.iter().any(|o| o == "alone") {
        // The TCU alone on the bus for 15 s (as in the VM probe of docs/timing.md).
        let cycle = Cycle::load(&root.join("tests/cycles/demo.toml")).expect("cycle");
        let mut c = cycle;
        c.duration_s = 15.0;
        let (p, _) = run("alone (no peers)", c, (true, inline), Vec::new());
        report(&p);
    }
}
