//! What the daemon drives: any CAN node that is handed the time and the
//! frames (the TCU's [`Node`](super::node::Node), the simulated engine ECU,
//! the driver tool). A peer is pure: it returns what to log as [`Note`]s and
//! the daemon writes them.

use crate::bus::Frame;
use crate::can::inject::InjectError;
use crate::dbc::FrameId;
use crate::diag::dtc::StoreError;
use crate::diag::uds::Addressing;
use crate::solver::{BuildJob, Builder, Built};
use crate::timing::TimingFigures;

/// How much a note matters.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Debug,
    Info,
    Warn,
    Error,
}

/// A line for the daemon's log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Note {
    pub level: Level,
    pub text: String,
}

impl Note {
    #[must_use]
    pub fn new(level: Level, text: impl Into<String>) -> Self {
        Self {
            level,
            text: text.into(),
        }
    }
}

/// A CAN node the daemon can drive.
pub trait Peer: Send + 'static {
    /// IDs to receive (the kernel filter).
    fn rx_ids(&self) -> Vec<FrameId>;
    /// A received frame; returns a note to log (at most once a second for drops).
    fn on_frame(&mut self, now_s: f64, frame: &Frame) -> Option<Note>;
    /// One scheduler tick: frames to send are appended to `out`, notes to
    /// log to `notes`.
    fn tick(&mut self, now_s: f64, out: &mut Vec<Frame>, notes: &mut Vec<Note>);
    /// The scheduler's tick for this peer, s, where it needs none finer than
    /// its own messages' cycles; `None`: the control period.
    fn tick_period_s(&self) -> Option<f64> {
        None
    }
    /// The scheduler's first wake-up, at `now_s`: the transmit cycles and
    /// the start-up supervision count from here (counted from the node's
    /// time 0, the first deadline was always one period behind: a "late"
    /// cycle in every run).
    fn first_wake(&mut self, _now_s: f64) {}
    /// A frame the bus refused.
    fn send_failed(&mut self, _id: FrameId) {}
    /// Whether any message it sends or receives is CAN FD (a transport
    /// without FD cannot carry its contract).
    fn uses_fd(&self) -> bool {
        false
    }
    /// Per-message counts at shutdown.
    fn summary(&self) -> String;
    /// The peer's work is over (a driving cycle ended): stop as on SIGINT.
    fn finished(&self) -> bool {
        false
    }
    /// A live status line, shown by the daemon now and then.
    fn status(&self) -> Option<String> {
        None
    }
    /// The plant's built configurations, to keep for the next run (none
    /// without a plant).
    fn built_keys(&self) -> Vec<u64> {
        Vec::new()
    }
    /// Queues builds of kept configurations; how many were queued.
    fn request_builds(&mut self, _keys: &[u64]) -> usize {
        0
    }
    /// Starts counting the work of a scheduler wake-up (its steps).
    fn mark_work(&mut self) {}
    /// What the steps since [`mark_work`](Peer::mark_work) did, for the
    /// diagnosis of a wake-up that overran its period.
    fn tick_work(&self) -> String {
        String::new()
    }
    /// How far the peer's simulated time trails the clock, s.
    fn sim_trail_s(&self) -> f64 {
        0.0
    }
    /// Hands the plant's matrix builds to the returned builder, which the
    /// daemon runs on a worker thread; `None`: the peer has no plant.
    fn defer_builds(&mut self) -> Option<Builder> {
        None
    }
    /// Moves the queued build jobs to `out`.
    fn take_build_jobs(&mut self, _out: &mut Vec<BuildJob>) {}
    /// Built matrices back from the worker.
    fn insert_built(&mut self, _built: Built) {}
    /// A diagnostic request (a whole ISO-TP message); the response, if any.
    fn on_diag(&mut self, _now_s: f64, _addressing: Addressing, _req: &[u8]) -> Option<Vec<u8>> {
        None
    }
    /// An XCP command packet from the UDP transport; the response.
    fn on_xcp(&mut self, _now_s: f64, _packet: &[u8]) -> Option<Vec<u8>> {
        None
    }
    /// XCP packets waiting for the UDP transport (DAQ), moved to `out`.
    fn take_xcp(&mut self, _out: &mut Vec<Vec<u8>>) {}
    /// The scheduler's wake-up at `now_s` is done (its steps ran).
    fn after_wake(&mut self, _now_s: f64) {}
    /// A diagnostic response the peer sends unasked (a routine's final
    /// response after NRC 0x78, a reminder), to send now.
    fn take_diag_response(&mut self) -> Option<Vec<u8>> {
        None
    }
    /// The state to persist, when it changed since the last call.
    fn take_state(&mut self) -> Option<String> {
        None
    }
    /// Restores persisted state at start-up.
    fn restore_state(&mut self, _text: &str) -> Result<(), StoreError> {
        Ok(())
    }
    /// The daemon stops: the operation cycle ends.
    fn end_operation_cycle(&mut self) {}
    /// The scheduler's timing, about once a second.
    fn timing(&mut self, _figures: TimingFigures) {}
    /// A fault injection command line (`can::inject`); the reply.
    fn inject(&mut self, _now_s: f64, _line: &str) -> Result<String, InjectError> {
        Err(InjectError::NotSupported)
    }
    /// The dashboard's signals (`None`: no dashboard).
    fn dashboard_signals(&self) -> Option<std::sync::Arc<Vec<crate::dashboard::Signal>>> {
        None
    }
    /// What the dashboard shows, as of the last step (`None`: no dashboard).
    fn dashboard_snapshot(&self) -> Option<crate::dashboard::Snapshot> {
        None
    }
    /// The last shift's trace, for the dashboard.
    fn dashboard_last_shift(&self) -> Option<std::sync::Arc<crate::dashboard::ShiftTrace>> {
        None
    }
}
