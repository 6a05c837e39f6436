//! The daemon: the only owner of the clock and of I/O, a file for each of
//! its jobs:
//!
//! - start-up ([`run`], [`run_peer`], here): the node or peer from the
//!   settings, then each resource opened by the file that owns it, in order;
//! - [`scheduler`]: the wake-ups at absolute deadlines (a thread with
//!   `clock_nanosleep(TIMER_ABSTIME)`, or a tokio task), the control steps
//!   and the sends that fall due;
//! - [`receive`]: the bus's frames, drained at each wake-up from any
//!   transport ([`crate::bus::BusAddr`]: `SocketCAN` or socketcand);
//! - [`services`]: the fault injection socket, UDS over ISO-TP, the DTC
//!   memory's file;
//! - [`builds`]: the plant's matrix builds on a worker and the
//!   configurations kept between runs;
//! - [`os`]: priorities, signals, files written whole.
//!
//! Shutdown (SIGINT/SIGTERM, or the peer finished) goes out once on a
//! watch channel: every task and the scheduler end at their next wake-up;
//! the scheduler finishes its cycle first. Then a summary of frames
//! sent/received/dropped per message is returned. A bus that goes away (an
//! interface down, a socketcand server gone) is logged and survived:
//! sending resumes and receiving reopens when it comes back. What the
//! peers have to say ([`Note`]s) is logged here.

mod builds;
pub mod dashboard;
mod error;
mod os;
mod receive;
mod scheduler;
mod services;
mod xcp;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::watch;
use tracing::{error, info, warn};

use crate::bus::FrameSink;
use crate::bus::socketcan::{ExtMask, explain_open_error, open_rx};
use crate::bus::socketcand::hub::{self, HubSettings, HubStats};
use crate::can::j1939;
use crate::can::{Mapping, Node, Peer, Scope, mapping};
use crate::config::{Settings, TimerKind};
use crate::dbc::Database;
use crate::peers::{DriverPeer, EcmPeer};
use crate::timing::TickWatch;

pub use error::DaemonError;
pub use os::write_atomically;
use os::{lock, wait_for_signal};
use receive::{PolledRx, receive_loop};
use scheduler::Stepping;
pub use services::Services;

/// The DBC and the signal table of the settings (no I/O but reading the DBC).
fn contract(settings: &Settings, scope: Scope) -> Result<(Arc<Database>, Mapping), DaemonError> {
    let db = match &settings.contract {
        Some(db) => Arc::clone(db),
        None => Arc::new(Database::load_strict(&settings.dbc)?),
    };
    let map = mapping::resolve_with(&db, &settings.signals, &settings.conversions, scope)
        .map_err(|e| in_file(&settings.origin, e.into()))?;
    Ok((db, map))
}

/// `error`, said of `file`.
fn in_file(file: &std::path::Path, error: DaemonError) -> DaemonError {
    DaemonError::Setting {
        file: file.to_path_buf(),
        source: Box::new(error),
    }
}

/// A node's error, named with the file it comes from: `tx_nodes` the
/// settings', a message's protection the DBC's.
fn node_error(settings: &Settings, e: crate::can::NodeError) -> DaemonError {
    match e {
        crate::can::NodeError::UnknownTxNode { .. } | crate::can::NodeError::XcpIdTaken { .. } => {
            in_file(&settings.origin, e.into())
        }
        crate::can::NodeError::Protection(_) | crate::can::NodeError::BothWays { .. } => {
            in_file(&settings.dbc, e.into())
        }
        crate::can::NodeError::Core(_) => e.into(),
    }
}

/// Builds the TCU's node from the settings, its UDS seeds keyed by the
/// operating system's random bytes (a start never repeats another's seeds).
pub fn build_node(settings: &Settings) -> Result<Node, DaemonError> {
    let (db, map) = contract(settings, Scope::Tcu)?;
    let mut node = settings.node.clone();
    match os::entropy() {
        Ok(key) => node.uds.seed_entropy = key,
        Err(e) => error!(
            "the operating system's random source failed ({e}): the UDS seeds repeat those of other starts"
        ),
    }
    Node::new(db, &map, &node).map_err(|e| node_error(settings, e))
}

/// Builds the simulated engine ECU from the settings.
pub fn build_ecm(settings: &Settings) -> Result<EcmPeer, DaemonError> {
    let (db, map) = contract(settings, Scope::Bench)?;
    Ok(EcmPeer::new(
        db,
        &map,
        &settings.node.e2e,
        settings.engine.clone(),
    )?)
}

/// Builds the driver tool for `cycle` from the settings.
pub fn build_driver(
    settings: &Settings,
    cycle: Box<dyn crate::peers::pedals::Pedals + Send>,
) -> Result<DriverPeer, DaemonError> {
    let (db, map) = contract(settings, Scope::Bench)?;
    Ok(DriverPeer::new(db, &map, &settings.node.e2e, cycle)?)
}

/// Runs the TCU until SIGINT/SIGTERM. Returns the per-message summary.
pub fn run(settings: &Settings) -> Result<String, DaemonError> {
    let mut node = build_node(settings)?;
    if let Some(p) = node.min_period_s() {
        let ticks = p / settings.control_period_s;
        if (ticks - ticks.round()).abs() > 1e-6 {
            warn!(
                "the shortest cycle time {:.1} ms is not a multiple of the control period {:.3} ms: frames will jitter by one tick",
                p * 1e3,
                settings.control_period_s * 1e3
            );
        }
    }
    for (name, period) in node.tx_messages() {
        info!("transmitting {name} every {:.0} ms", period * 1e3);
    }
    let steps_per_wake = wake_steps(settings, &node);
    node.set_xcp_wake_period(settings.control_period_s * f64::from(steps_per_wake));
    node.start_schedule(0.0);
    let dashboard = settings.dashboard.as_ref().map(|d| {
        if d.allow_remote && !d.listen.ip().is_loopback() {
            warn!(
                "the dashboard listens on {}, reachable from other machines: anyone who reaches it sees the TCU; writes still need the token",
                d.listen
            );
        }
        node.attach_dashboard();
        dashboard::DashboardPlan {
            listen: d.listen,
            driver: Some((
                settings.bus.clone(),
                Arc::new(Mutex::new(crate::peers::live::LiveControls::default())),
            )),
        }
    });
    if let Some(path) = &settings.diag.state_file {
        services::restore_state(&mut node, path);
    }
    let services = Services {
        uds_ids: settings.diag.uds_ids,
        state_file: settings.diag.state_file.clone(),
        control_socket: settings.diag.control_socket.clone(),
        steps_per_wake,
        xcp_eth: settings
            .node
            .xcp
            .as_ref()
            .map_or((None, None), |x| (x.udp, x.tcp)),
        dashboard,
    };
    run_services(node, settings, &services)
}

/// The A2L of the TCU these settings make (`tcu-emu a2l`): the node built
/// as `run` builds it, its wake-up period the same; `None` with XCP off.
pub fn a2l(settings: &Settings) -> Result<Option<String>, DaemonError> {
    let mut node = build_node(settings)?;
    let steps = wake_steps(settings, &node);
    node.set_xcp_wake_period(settings.control_period_s * f64::from(steps));
    Ok(node.a2l().map(str::to_string))
}

/// Control steps per scheduler wake-up: the configured wake period, or the
/// longest one (at most 10 ms) that divides every transmit cycle.
fn wake_steps(settings: &Settings, node: &Node) -> u32 {
    let control_s = settings.control_period_s;
    let per_wake = if let Some(w) = settings.wake_period_s {
        let n = ((w / control_s).round() as u32).max(1);
        for (name, p) in node.tx_messages() {
            let cycles = p / (control_s * f64::from(n));
            if (cycles - cycles.round()).abs() > 1e-6 {
                warn!(
                    "{name}'s cycle {:.1} ms is not a multiple of the wake period {:.1} ms: it goes out up to one wake period late",
                    p * 1e3,
                    w * 1e3
                );
            }
        }
        n
    } else {
        let periods: Vec<f64> = node.tx_messages().map(|(_, p)| p).collect();
        crate::timing::steps_per_wake(control_s, &periods, crate::timing::MAX_AUTO_WAKE_S)
    };
    info!(
        "the scheduler wakes every {:.1} ms and runs {per_wake} control step(s) of {:.3} ms",
        control_s * f64::from(per_wake) * 1e3,
        control_s * 1e3
    );
    per_wake
}

/// Runs any peer on the settings' bus until SIGINT/SIGTERM or until it is
/// finished.
pub fn run_peer<P: Peer>(peer: P, settings: &Settings) -> Result<String, DaemonError> {
    run_services(peer, settings, &Services::default())
}

/// The bus's ends for `timer`: with the thread timer (or any transport but
/// `SocketCAN`) the scheduler drains the receive side at each wake-up
/// itself, so frames are taken at its priority and on its timeline (a
/// peer's presence is not judged by the scheduler's own late ticks) and no
/// thread wakes per frame; with the tokio timer on `SocketCAN` a task
/// receives (the second value).
fn open_bus<P: Peer>(
    peer: &P,
    settings: &Settings,
    rt: &tokio::runtime::Runtime,
) -> Result<(receive::BusEnds, Option<socketcan::tokio::CanFdSocket>), DaemonError> {
    let bus = &settings.bus;
    let refuse = |reason: String| DaemonError::Interface {
        iface: bus.to_string(),
        reason,
    };
    if !bus.carries_fd() && peer.uses_fd() {
        return Err(refuse(format!(
            "{bus}: socketcand carries classic CAN only, and this contract has CAN FD messages; run it on a kernel interface (vcan0, can0)"
        )));
    }
    let interface = |e: &std::io::Error| {
        refuse(match bus.kernel_interface() {
            Some(iface) => explain_open_error(iface, e),
            None => format!("cannot reach {bus}: {e}"),
        })
    };
    let ids = peer.rx_ids();
    let masks = rx_masks(settings);
    if let (TimerKind::Tokio, Some(iface)) = (settings.timer, bus.kernel_interface()) {
        let tx = crate::bus::socketcan::SocketTx::open(iface).map_err(|e| interface(&e))?;
        let _guard = rt.enter();
        let rx = open_rx(iface, &ids, masks).map_err(|e| interface(&e))?;
        return Ok(((Box::new(tx) as Box<dyn FrameSink>, None), Some(rx)));
    }
    let (tx, rx) = crate::bus::open(bus, &ids, masks).map_err(|e| interface(&e))?;
    Ok(((tx, Some(PolledRx::new(rx, bus.to_string()))), None))
}

/// A J1939 contract matches extended IDs by PGN.
fn rx_masks(settings: &Settings) -> Option<ExtMask> {
    settings
        .node
        .j1939
        .map(|_| j1939::pgn_mask as fn(u32) -> u32)
}

/// [`run_peer`] with the diagnostic services: start-up in order (plant
/// builds before any socket, the bus, the services, the scheduler), then
/// the wait for a stop, then the shutdown in reverse.
pub fn run_services<P: Peer>(
    mut peer: P,
    settings: &Settings,
    services: &Services,
) -> Result<String, DaemonError> {
    // The bench peers tick at their messages' cycles: on an emulated CPU
    // their wake-ups every control period would take it from the TCU.
    let step_s = peer.tick_period_s().unwrap_or(settings.control_period_s);
    let stepping = Stepping {
        step_s,
        steps: services.steps_per_wake.max(1),
    };
    let rt = os::runtime()?;
    let signals = {
        let _guard = rt.enter();
        os::install_signals()
    };
    // The kept configurations go to the build worker: the node sends at
    // once, the plant uses the fine method until they come.
    let (builds, kept) = builds::start(&mut peer, settings)?.unzip();
    // Only a peer with a plant keeps them (the ECM and the driver read the
    // same config, and must not touch the TCU's file).
    let kept = kept.and_then(|keys| settings.plant_cache.clone().map(|p| (p, keys)));
    let rx_ids = peer.rx_ids();
    let (ends, rx_socket) = open_bus(&peer, settings, &rt)?;
    let origin = Instant::now();
    let node = Arc::new(Mutex::new(peer));
    let (stop_tx, stop_rx) = watch::channel(false);
    let dashboard = services.dashboard.as_ref().and_then(|plan| {
        let signals = lock(&node).dashboard_signals()?;
        let driver = plan.driver.as_ref().and_then(|(_, controls)| {
            let pedals = crate::peers::live::LivePedals::new(Arc::clone(controls));
            build_driver(settings, Box::new(pedals))
                .map_err(|e| warn!("the dashboard has no driver controls: {e}"))
                .ok()
        });
        let token = os::entropy().map_or_else(
            |e| {
                error!("the operating system's random source failed ({e}): the dashboard takes no writes");
                String::new()
            },
            |k| crate::dashboard::security::token_from(k[..16].try_into().unwrap_or([0; 16])),
        );
        Some((signals, driver, token))
    });
    let running = services::start(&rt, services, &settings.bus, &stop_rx, dashboard);
    // The last line of the start-up, once every socket is open: tools
    // and tests wait for it.
    info!(
        "receiving {} message IDs on {}; timer {:?}, control period {:.3} ms, wake-up every {:.3} ms",
        rx_ids.len(),
        settings.bus,
        settings.timer,
        step_s * 1e3,
        stepping.wake_s() * 1e3
    );
    let links = running.links;
    let result = rt.block_on(async {
        let rx_task = rx_socket.map(|socket| {
            tokio::spawn(receive_loop(
                socket,
                settings.bus.to_string(),
                (rx_ids, rx_masks(settings)),
                Arc::clone(&node),
                origin,
                stop_rx.clone(),
            ))
        });
        let scheduler = start_scheduler(
            &node,
            settings,
            (ends, stepping, builds, links),
            origin,
            &stop_rx,
        )?;
        tokio::select! {
            () = wait_for_signal(signals) => info!("stopping: finishing the current cycle"),
            () = watch_peer(Arc::clone(&node)) => info!("finished"),
        }
        // Every task and the scheduler see this at their next wake-up.
        let _ = stop_tx.send(true);
        let watch = scheduler
            .await
            .unwrap_or_else(|_| TickWatch::new(stepping.wake_s()));
        if let Some(t) = rx_task {
            let _ = t.await;
        }
        for t in running.tasks {
            let _ = t.await;
        }
        Ok::<_, DaemonError>(lock(&node).summary() + &watch.summary())
    });
    shut_down(&node, settings, services, running.writer, kept);
    result
}

/// `tcu-emu bus serve`: the socketcand hub on `listen` until SIGINT or
/// SIGTERM; returns its counts. An address other machines reach needs
/// `allow_remote`, and is warned about.
pub fn serve_hub(
    listen: std::net::SocketAddr,
    allow_remote: bool,
    settings: HubSettings,
) -> Result<String, DaemonError> {
    let refuse = |reason: String| DaemonError::Interface {
        iface: listen.to_string(),
        reason,
    };
    if !hub::is_loopback(&listen) {
        if !allow_remote {
            return Err(refuse(format!(
                "--listen {listen} is reachable from other machines, and socketcand has no authentication: add --allow-remote to mean it"
            )));
        }
        warn!(
            "listening on {listen}, reachable from other machines: socketcand has no authentication, anyone who reaches it can send on the bus"
        );
    }
    let rt = os::runtime()?;
    let stats = Arc::new(HubStats::default());
    rt.block_on(async {
        let signals = os::install_signals();
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .map_err(|e| refuse(format!("cannot listen on {listen}: {e}")))?;
        let (stop_tx, stop_rx) = watch::channel(false);
        info!(
            "hub: serving a virtual CAN bus in socketcand's protocol on {}, at most {} clients (python-can: interface=\"socketcand\", host, port, channel; tcu-emu: --can socketcand://{}/CHANNEL)",
            listener.local_addr().unwrap_or(listen),
            settings.max_clients,
            listener.local_addr().unwrap_or(listen)
        );
        let task = tokio::spawn(hub::serve(listener, settings, Arc::clone(&stats), stop_rx));
        wait_for_signal(signals).await;
        let _ = stop_tx.send(true);
        let _ = tokio::time::timeout(Duration::from_secs(1), task).await;
        Ok::<_, DaemonError>(())
    })?;
    Ok(stats.summary())
}

/// What a scheduler is handed: the bus's ends, its grid, the build
/// worker's channels and the services' links.
type SchedulerParts = (
    receive::BusEnds,
    Stepping,
    Option<builds::Builds>,
    services::Links,
);

/// Starts the scheduler of `settings.timer`; its handle gives its timing
/// account when it ends.
fn start_scheduler<P: Peer>(
    node: &Arc<Mutex<P>>,
    settings: &Settings,
    (ends, stepping, builds, links): SchedulerParts,
    origin: Instant,
    stop: &watch::Receiver<bool>,
) -> Result<tokio::task::JoinHandle<TickWatch>, DaemonError> {
    let period_s = stepping.wake_s();
    Ok(match settings.timer {
        TimerKind::Thread => {
            let (node, stop) = (Arc::clone(node), stop.clone());
            let priority = settings.realtime_priority;
            let handle = std::thread::Builder::new()
                .name("tcu-scheduler".into())
                .spawn(move || {
                    if let Some(p) = priority {
                        os::realtime(p);
                    }
                    scheduler::thread_scheduler(
                        &node,
                        ends,
                        (stepping, builds, links),
                        origin,
                        &stop,
                    )
                })
                .map_err(|source| DaemonError::Runtime {
                    what: "scheduler thread",
                    source,
                })?;
            tokio::task::spawn_blocking(move || {
                handle.join().unwrap_or_else(|_| TickWatch::new(period_s))
            })
        }
        TimerKind::Tokio => tokio::spawn(scheduler::tokio_scheduler(
            Arc::clone(node),
            ends,
            (stepping, builds, links),
            origin,
            stop.clone(),
        )),
    })
}

/// After the scheduler: the control socket removed, the DTC memory and the
/// kept configurations written.
fn shut_down<P: Peer>(
    node: &Mutex<P>,
    settings: &Settings,
    services: &Services,
    writer: Option<std::thread::JoinHandle<()>>,
    kept: Option<(std::path::PathBuf, Vec<u64>)>,
) {
    if let Some(path) = &services.control_socket {
        let _ = std::fs::remove_file(path);
    }
    // The scheduler's sender is gone: the writer ends after its last write.
    if let Some(w) = writer {
        let _ = w.join();
    }
    let final_state = {
        let mut n = lock(node);
        n.end_operation_cycle();
        n.take_state()
    };
    if let (Some(path), Some(text)) = (&services.state_file, final_state) {
        match write_atomically(path, &text) {
            Ok(()) => info!("DTC memory written to {}", path.display()),
            Err(e) => error!("cannot write the DTC memory {}: {e}", path.display()),
        }
    }
    if let Some((path, keys)) = kept {
        builds::keep(settings, &path, keys, lock(node).built_keys());
    }
}

/// Shows the peer's live status line now and then; returns when the peer
/// has finished its work.
async fn watch_peer<P: Peer>(node: Arc<Mutex<P>>) {
    let mut k = 0u32;
    loop {
        tokio::time::sleep(Duration::from_millis(50)).await;
        k += 1;
        let (done, status) = {
            let n = lock(&node);
            (
                n.finished(),
                if k.is_multiple_of(4) {
                    n.status()
                } else {
                    None
                },
            )
        };
        if let Some(line) = status {
            use std::io::Write as _;
            let mut out = std::io::stdout().lock();
            // One live line: carriage return, erase to the end of the line.
            let _ = write!(out, "\r{line}\x1b[K");
            let _ = out.flush();
        }
        if done {
            return;
        }
    }
}
