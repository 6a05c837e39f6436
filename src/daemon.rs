//! The daemon: the only owner of the clock and of I/O.
//!
//! - A tokio task receives frames (kernel-filtered to the peer's RX IDs) and
//!   hands them to the [`Peer`] with their arrival time.
//! - The scheduler ticks every control period at absolute deadlines: it
//!   steps the peer and transmits every frame that is due. By default it is
//!   a dedicated thread sleeping with `clock_nanosleep(TIMER_ABSTIME)` and a
//!   timer slack of 1 ns; `timer = "tokio"` uses `tokio::time::sleep_until`
//!   instead.
//! - Shutdown (SIGINT/SIGTERM, or the peer finished) goes out once on a
//!   watch channel: every task and the scheduler end at their next wake-up;
//!   the scheduler finishes its cycle first. Then a summary of frames
//!   sent/received/dropped per message is returned.
//! - The interface going down is logged and survived; sending resumes and
//!   the receive socket is reopened when it comes back.
//! - What the peers have to say ([`Note`]s) is logged here.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use nix::sys::time::{TimeSpec, TimeValLike as _};
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use tokio::sync::watch;
use tracing::{debug, error, info, warn};

use crate::bus::socketcan::{ExtMask, SocketTx, convert, explain_open_error, open_rx};
use crate::bus::{Frame, FrameSink};
use crate::can::j1939;
use crate::can::{Level, Mapping, MappingError, Node, NodeError, Note, Peer, Scope, mapping};
use crate::config::{Settings, TimerKind};
use crate::dbc::{Database, FrameId, LoadError};
use crate::peers::{DriverPeer, EcmPeer, PeerError};

/// Why the daemon could not start (exit code 2) or stopped.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Dbc(Box<LoadError>),
    #[error(transparent)]
    Mapping(#[from] MappingError),
    #[error(transparent)]
    Node(#[from] NodeError),
    #[error(transparent)]
    Peer(Box<PeerError>),
    /// The CAN interface cannot be opened; `reason` says what to do.
    #[error("{reason}")]
    Interface { iface: String, reason: String },
    /// The runtime itself failed (exit code 1).
    #[error("{what}: {source}")]
    Runtime {
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
}

impl From<LoadError> for DaemonError {
    fn from(e: LoadError) -> Self {
        Self::Dbc(Box::new(e))
    }
}

impl From<PeerError> for DaemonError {
    fn from(e: PeerError) -> Self {
        Self::Peer(Box::new(e))
    }
}

fn lock<P>(node: &Mutex<P>) -> MutexGuard<'_, P> {
    node.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn log(note: &Note) {
    match note.level {
        Level::Debug => debug!("{}", note.text),
        Level::Info => info!("{}", note.text),
        Level::Warn => warn!("{}", note.text),
        Level::Error => error!("{}", note.text),
    }
}

/// The DBC and the signal table of the settings (no I/O but reading the DBC).
fn contract(settings: &Settings, scope: Scope) -> Result<(Arc<Database>, Mapping), DaemonError> {
    let db = match &settings.contract {
        Some(db) => Arc::clone(db),
        None => Arc::new(Database::load_strict(&settings.dbc)?),
    };
    let map = mapping::resolve_with(&db, &settings.signals, &settings.conversions, scope)?;
    Ok((db, map))
}

/// Builds the TCU's node from the settings.
pub fn build_node(settings: &Settings) -> Result<Node, DaemonError> {
    let (db, map) = contract(settings, Scope::Tcu)?;
    Ok(Node::new(db, &map, &settings.node)?)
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
    cycle: crate::peers::cycle::Cycle,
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
    node.start_schedule(0.0);
    run_peer(node, settings)
}

/// Runs any peer on the settings' interface until SIGINT/SIGTERM or until
/// it is finished.
pub fn run_peer<P: Peer>(peer: P, settings: &Settings) -> Result<String, DaemonError> {
    let iface = settings.interface.clone();
    // The bench peers tick at their messages' cycles: on an emulated CPU
    // their wake-ups every control period would take it from the TCU.
    let period_s = peer.tick_period_s().unwrap_or(settings.control_period_s);
    let timer = settings.timer;
    let interface = |e: &std::io::Error| DaemonError::Interface {
        iface: iface.clone(),
        reason: explain_open_error(&iface, e),
    };
    let tx = SocketTx::open(&iface).map_err(|e| interface(&e))?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|source| DaemonError::Runtime {
            what: "tokio runtime",
            source,
        })?;
    let rx_ids = peer.rx_ids();
    // A J1939 contract matches extended IDs by PGN.
    let masks: Option<fn(u32) -> u32> = settings
        .node
        .j1939
        .map(|_| j1939::pgn_mask as fn(u32) -> u32);
    let rx_socket = {
        let _guard = rt.enter();
        open_rx(&iface, &rx_ids, masks).map_err(|e| interface(&e))?
    };
    info!(
        "receiving {} message IDs on {iface}; timer {timer:?}, control period {:.3} ms",
        rx_ids.len(),
        period_s * 1e3
    );
    let origin = Instant::now();
    let node = Arc::new(Mutex::new(peer));
    let (stop_tx, stop_rx) = watch::channel(false);

    rt.block_on(async {
        let rx_task = tokio::spawn(receive_loop(
            rx_socket,
            iface.clone(),
            (rx_ids, masks),
            Arc::clone(&node),
            origin,
            stop_rx.clone(),
        ));
        let scheduler: tokio::task::JoinHandle<()> = match timer {
            TimerKind::Thread => {
                let (node, stop) = (Arc::clone(&node), stop_rx.clone());
                let handle = std::thread::Builder::new()
                    .name("tcu-scheduler".into())
                    .spawn(move || thread_scheduler(&node, tx, period_s, origin, &stop))
                    .map_err(|source| DaemonError::Runtime {
                        what: "scheduler thread",
                        source,
                    })?;
                tokio::task::spawn_blocking(move || {
                    let _ = handle.join();
                })
            }
            TimerKind::Tokio => tokio::spawn(tokio_scheduler(
                Arc::clone(&node),
                tx,
                period_s,
                origin,
                stop_rx.clone(),
            )),
        };
        tokio::select! {
            () = wait_for_signal() => info!("stopping: finishing the current cycle"),
            () = watch_peer(Arc::clone(&node)) => info!("finished"),
        }
        // Every task and the scheduler see this at their next wake-up.
        let _ = stop_tx.send(true);
        let _ = scheduler.await;
        let _ = rx_task.await;
        Ok::<_, DaemonError>(lock(&node).summary())
    })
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

async fn wait_for_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    let (Ok(mut int), Ok(mut term)) = (
        signal(SignalKind::interrupt()),
        signal(SignalKind::terminate()),
    ) else {
        error!("cannot install signal handlers; stop with SIGKILL");
        std::future::pending::<()>().await;
        return;
    };
    tokio::select! {
        _ = int.recv() => {}
        _ = term.recv() => {}
    }
}

/// Rate limit for repeated log lines: at most one per second.
struct Throttle(Option<Instant>);

impl Throttle {
    fn ready(&mut self) -> bool {
        let now = Instant::now();
        if self.0.is_some_and(|t| now - t < Duration::from_secs(1)) {
            return false;
        }
        self.0 = Some(now);
        true
    }
}

/// Seconds on the monotonic clock since `origin`.
fn since(origin: Instant) -> f64 {
    origin.elapsed().as_secs_f64()
}

async fn receive_loop<P: Peer>(
    mut socket: socketcan::tokio::CanFdSocket,
    iface: String,
    (ids, masks): (Vec<FrameId>, Option<ExtMask>),
    node: Arc<Mutex<P>>,
    origin: Instant,
    mut stop: watch::Receiver<bool>,
) {
    let mut throttle = Throttle(None);
    let mut failing_since: Option<Instant> = None;
    loop {
        let read = tokio::select! {
            r = socket.read_frame() => r,
            _ = stop.changed() => return,
        };
        match read {
            Ok(any) => {
                failing_since = None;
                let Some(frame) = convert(&any) else { continue };
                if let Some(note) = lock(&node).on_frame(since(origin), &frame) {
                    log(&note);
                }
            }
            Err(e) => {
                if throttle.ready() {
                    warn!("receive on {iface} failed: {e}; retrying");
                }
                let first = *failing_since.get_or_insert_with(Instant::now);
                tokio::select! {
                    () = tokio::time::sleep(Duration::from_millis(100)) => {}
                    _ = stop.changed() => return,
                }
                if first.elapsed() > Duration::from_millis(500) {
                    // The interface may have been removed and re-created: reopen.
                    if let Ok(s) = open_rx(&iface, &ids, masks) {
                        info!("receive socket on {iface} reopened");
                        socket = s;
                        failing_since = None;
                    }
                }
            }
        }
    }
}

/// Buffers of the scheduler, reused every cycle.
#[derive(Default)]
struct Cycle {
    frames: Vec<Frame>,
    notes: Vec<Note>,
}

/// One scheduler cycle: step the peer, send what is due, log its notes.
fn cycle<P: Peer>(
    node: &Mutex<P>,
    sink: &mut dyn FrameSink,
    now_s: f64,
    buf: &mut Cycle,
    down: &mut Throttle,
) {
    buf.frames.clear();
    buf.notes.clear();
    lock(node).tick(now_s, &mut buf.frames, &mut buf.notes);
    for f in &buf.frames {
        if let Err(e) = sink.send(f) {
            lock(node).send_failed(f.id);
            if down.ready() {
                warn!("send {} failed: {e} (interface down?); continuing", f.id);
            }
        }
    }
    for n in &buf.notes {
        log(n);
    }
}

fn thread_scheduler<P: Peer>(
    node: &Mutex<P>,
    mut sink: SocketTx,
    period_s: f64,
    origin: Instant,
    stop: &watch::Receiver<bool>,
) {
    if let Err(e) = nix::sys::prctl::set_timerslack(1) {
        warn!("cannot set timer slack: {e}");
    }
    let clock = ClockId::CLOCK_MONOTONIC;
    let t0 = clock_gettime(clock).unwrap_or_else(|_| TimeSpec::new(0, 0));
    // The node's time 0 is `origin`; the clock_gettime base is taken right after it.
    let offset_s = since(origin);
    let tick_ns = (period_s * 1e9).round() as i64;
    let mut buf = Cycle::default();
    let mut down = Throttle(None);
    let mut k: i64 = 0;
    // A thread cannot await: it reads the shutdown channel once per tick.
    while !*stop.borrow() {
        let deadline = t0 + TimeSpec::from_duration(Duration::from_nanos((k * tick_ns) as u64));
        // Interrupted sleeps resume to the same absolute deadline.
        while let Err(nix::errno::Errno::EINTR) =
            clock_nanosleep(clock, ClockNanosleepFlags::TIMER_ABSTIME, &deadline)
        {}
        let now_s = offset_s + (k * tick_ns) as f64 * 1e-9;
        cycle(node, &mut sink, now_s, &mut buf, &mut down);
        k += 1;
        // Behind by more than a period (stopped in a debugger, overloaded VM): catch up.
        let now = clock_gettime(clock).unwrap_or(deadline);
        let behind = (now - deadline).num_nanoseconds() / tick_ns;
        if behind > 1 {
            k += behind - 1;
        }
    }
}

async fn tokio_scheduler<P: Peer>(
    node: Arc<Mutex<P>>,
    mut sink: SocketTx,
    period_s: f64,
    origin: Instant,
    mut stop: watch::Receiver<bool>,
) {
    let start = tokio::time::Instant::now();
    let offset_s = since(origin);
    let period = Duration::from_secs_f64(period_s);
    let mut buf = Cycle::default();
    let mut down = Throttle(None);
    let mut k: u32 = 0;
    loop {
        tokio::select! {
            () = tokio::time::sleep_until(start + period * k) => {}
            _ = stop.changed() => return,
        }
        let now_s = offset_s + (period * k).as_secs_f64();
        cycle(&node, &mut sink, now_s, &mut buf, &mut down);
        k += 1;
    }
}
