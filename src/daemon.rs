//! The daemon: the only owner of the clock and of I/O.
//!
//! - A tokio task receives frames (kernel-filtered to the node's RX IDs) and
//!   hands them to the [`Node`] with their arrival time.
//! - The scheduler ticks every `control_period_s` at absolute deadlines: it
//!   steps the core and transmits every message that is due. By default it is
//!   a dedicated thread sleeping with `clock_nanosleep(TIMER_ABSTIME)` and a
//!   timer slack of 1 ns; `timer = "tokio"` uses `tokio::time::sleep_until`
//!   instead (`scripts/measure_jitter.sh` compares the two).
//! - SIGINT/SIGTERM: the scheduler finishes its cycle, then a summary of
//!   frames sent/received/dropped per message is logged.
//! - The interface going down is logged and survived; sending resumes and
//!   the receive socket is reopened when it comes back.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use nix::sys::time::{TimeSpec, TimeValLike as _};
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use tracing::{error, info, warn};

use crate::bus::socketcan::{SocketTx, convert, explain_open_error, open_rx};
use crate::bus::{Frame, FrameSink, Peer};
use crate::config::{Settings, TimerKind};
use crate::core::Event;
use crate::dbc::Database;
use crate::mapping;
use crate::node::{Node, RxOutcome};

/// Why the daemon could not start (exit code 2) or stopped.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Dbc(#[from] crate::dbc::LoadError),
    #[error(transparent)]
    Mapping(#[from] mapping::MappingError),
    #[error(transparent)]
    Node(#[from] crate::node::NodeError),
    #[error("{0}")]
    Interface(String),
    #[error("{0}")]
    Runtime(String),
}

fn lock<P>(node: &Mutex<P>) -> MutexGuard<'_, P> {
    node.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Peer for Node {
    fn rx_ids(&self) -> Vec<crate::dbc::FrameId> {
        Node::rx_ids(self)
    }

    fn on_frame(&mut self, now_s: f64, frame: &Frame) -> Option<String> {
        match Node::on_frame(self, now_s, frame.id, &frame.data) {
            RxOutcome::Dropped {
                message,
                why,
                log: true,
            } => Some(format!("dropped {message} ({}): {why:?}", frame.id)),
            _ => None,
        }
    }

    fn tick(&mut self, now_s: f64, out: &mut Vec<Frame>) {
        for e in self.step(now_s) {
            log_event(e);
        }
        self.due_frames(now_s, out);
    }

    fn send_failed(&mut self, id: crate::dbc::FrameId) {
        self.count_send_failure(id);
    }

    fn summary(&self) -> String {
        Node::summary(self)
    }
}

fn log_event(e: Event) {
    match e {
        Event::LimpHomeEntered { reason } => warn!("limp-home: {reason}"),
        Event::LimpHomeLeft => info!("limp-home left: peers present"),
        Event::SelectorChanged { from, to } => info!("selector {from:?} -> {to:?}"),
        Event::Strategy(ev) => match ev {
            crate::shift::StrategyEvent::Refused { what, .. } => warn!("refused: {what}"),
            crate::shift::StrategyEvent::ShiftDone {
                from,
                to,
                duration_s,
            } => {
                info!(
                    "shift {} -> {} done in {:.0} ms",
                    from.code(),
                    to.code(),
                    duration_s * 1e3
                );
            }
            crate::shift::StrategyEvent::PhaseTimeout { phase, .. } => {
                warn!("shift phase {phase:?} hit its time limit");
            }
            other => tracing::debug!("{other:?}"),
        },
    }
}

/// Seconds on the monotonic clock since `origin`.
fn since(origin: Instant) -> f64 {
    origin.elapsed().as_secs_f64()
}

/// Builds the node from the settings (no I/O but reading the DBC).
pub fn build_node(settings: &Settings) -> Result<Node, DaemonError> {
    let db = Arc::new(Database::load_strict(&settings.dbc)?);
    let map = mapping::resolve(&db, &settings.signals)?;
    Ok(Node::new(db, &map, &settings.node)?)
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
    run_peer(
        node,
        &settings.interface,
        settings.control_period_s,
        settings.timer,
    )
}

/// Runs any peer on `iface` until SIGINT/SIGTERM or until it is finished.
pub fn run_peer<P: Peer>(
    peer: P,
    iface: &str,
    period_s: f64,
    timer: TimerKind,
) -> Result<String, DaemonError> {
    let iface = iface.to_string();
    let tx = SocketTx::open(&iface)
        .map_err(|e| DaemonError::Interface(explain_open_error(&iface, &e)))?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| DaemonError::Runtime(format!("tokio runtime: {e}")))?;
    let rx_ids = peer.rx_ids();
    let rx_socket = {
        let _guard = rt.enter();
        open_rx(&iface, &rx_ids)
            .map_err(|e| DaemonError::Interface(explain_open_error(&iface, &e)))?
    };
    info!(
        "receiving {} message IDs on {iface}; timer {timer:?}, control period {:.3} ms",
        rx_ids.len(),
        period_s * 1e3
    );
    let origin = Instant::now();
    let node = Arc::new(Mutex::new(peer));
    let stop = Arc::new(AtomicBool::new(false));

    let summary = rt.block_on(async {
        let rx_task = tokio::spawn(receive_loop(
            rx_socket,
            iface.clone(),
            rx_ids,
            Arc::clone(&node),
            origin,
        ));
        let scheduler: tokio::task::JoinHandle<()> = match timer {
            TimerKind::Thread => {
                let (node, stop) = (Arc::clone(&node), Arc::clone(&stop));
                let handle = std::thread::Builder::new()
                    .name("tcu-scheduler".into())
                    .spawn(move || thread_scheduler(&node, tx, period_s, origin, &stop))
                    .map_err(|e| DaemonError::Runtime(format!("scheduler thread: {e}")))?;
                tokio::task::spawn_blocking(move || {
                    let _ = handle.join();
                })
            }
            TimerKind::Tokio => tokio::spawn(tokio_scheduler(
                Arc::clone(&node),
                tx,
                period_s,
                origin,
                Arc::clone(&stop),
            )),
        };
        let finished = {
            let node = Arc::clone(&node);
            async move {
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
                        break;
                    }
                }
            }
        };
        tokio::select! {
            () = wait_for_signal() => info!("stopping: finishing the current cycle"),
            () = finished => info!("finished"),
        }
        stop.store(true, Ordering::SeqCst);
        let _ = scheduler.await;
        rx_task.abort();
        Ok::<_, DaemonError>(lock(&node).summary())
    })?;
    Ok(summary)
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

async fn receive_loop<P: Peer>(
    mut socket: socketcan::tokio::CanFdSocket,
    iface: String,
    ids: Vec<crate::dbc::FrameId>,
    node: Arc<Mutex<P>>,
    origin: Instant,
) {
    let mut throttle = Throttle(None);
    let mut failing_since: Option<Instant> = None;
    loop {
        match socket.read_frame().await {
            Ok(any) => {
                failing_since = None;
                let Some(frame) = convert(&any) else { continue };
                if let Some(line) = lock(&node).on_frame(since(origin), &frame) {
                    warn!("{line}");
                }
            }
            Err(e) => {
                if throttle.ready() {
                    warn!("receive on {iface} failed: {e}; retrying");
                }
                let first = *failing_since.get_or_insert_with(Instant::now);
                tokio::time::sleep(Duration::from_millis(100)).await;
                if first.elapsed() > Duration::from_millis(500) {
                    // The interface may have been removed and re-created: reopen.
                    if let Ok(s) = open_rx(&iface, &ids) {
                        info!("receive socket on {iface} reopened");
                        socket = s;
                        failing_since = None;
                    }
                }
            }
        }
    }
}

/// One scheduler cycle: step the core, send what is due.
fn cycle<P: Peer>(
    node: &Mutex<P>,
    sink: &mut dyn FrameSink,
    now_s: f64,
    frames: &mut Vec<Frame>,
    down: &mut Throttle,
) {
    frames.clear();
    lock(node).tick(now_s, frames);
    for f in frames.iter() {
        if let Err(e) = sink.send(f) {
            lock(node).send_failed(f.id);
            if down.ready() {
                warn!("send {} failed: {e} (interface down?); continuing", f.id);
            }
        }
    }
}

fn thread_scheduler<P: Peer>(
    node: &Mutex<P>,
    mut sink: SocketTx,
    period_s: f64,
    origin: Instant,
    stop: &AtomicBool,
) {
    if let Err(e) = nix::sys::prctl::set_timerslack(1) {
        warn!("cannot set timer slack: {e}");
    }
    let clock = ClockId::CLOCK_MONOTONIC;
    let t0 = clock_gettime(clock).unwrap_or_else(|_| TimeSpec::new(0, 0));
    // The node's time 0 is `origin`; the clock_gettime base is taken right after it.
    let offset_s = since(origin);
    let tick_ns = (period_s * 1e9).round() as i64;
    let mut frames = Vec::new();
    let mut down = Throttle(None);
    let mut k: i64 = 0;
    while !stop.load(Ordering::SeqCst) {
        let deadline = t0 + TimeSpec::from_duration(Duration::from_nanos((k * tick_ns) as u64));
        // Interrupted sleeps resume to the same absolute deadline.
        while let Err(nix::errno::Errno::EINTR) =
            clock_nanosleep(clock, ClockNanosleepFlags::TIMER_ABSTIME, &deadline)
        {}
        let now_s = offset_s + (k * tick_ns) as f64 * 1e-9;
        cycle(node, &mut sink, now_s, &mut frames, &mut down);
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
    stop: Arc<AtomicBool>,
) {
    let start = tokio::time::Instant::now();
    let offset_s = since(origin);
    let period = Duration::from_secs_f64(period_s);
    let mut frames = Vec::new();
    let mut down = Throttle(None);
    let mut k: u32 = 0;
    while !stop.load(Ordering::SeqCst) {
        tokio::time::sleep_until(start + period * k).await;
        let now_s = offset_s + (period * k).as_secs_f64();
        cycle(&node, &mut sink, now_s, &mut frames, &mut down);
        k += 1;
    }
}
