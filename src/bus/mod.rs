//! The CAN bus behind a small interface: `SocketCAN` ([`socketcan`]) for the
//! daemon, an in-memory bus ([`memory`]) for tests. A leaf: it knows frames,
//! not signals.

pub mod memory;
pub mod socketcan;

use crate::dbc::FrameId;

/// A data frame as the node sees it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    pub id: FrameId,
    pub data: Vec<u8>,
    /// Send as CAN FD.
    pub fd: bool,
}

/// Where transmitted frames go.
pub trait FrameSink: Send {
    fn send(&mut self, frame: &Frame) -> std::io::Result<()>;
}

/// A CAN node the daemon can drive: the TCU, the simulated engine ECU, the
/// driver tool. Pure: it is handed the time and the frames.
pub trait Peer: Send + 'static {
    /// IDs to receive (the kernel filter).
    fn rx_ids(&self) -> Vec<FrameId>;
    /// A received frame; returns a line to log (at most once a second for drops).
    fn on_frame(&mut self, now_s: f64, frame: &Frame) -> Option<String>;
    /// One scheduler tick: frames to send are appended to `out`.
    fn tick(&mut self, now_s: f64, out: &mut Vec<Frame>);
    /// A frame the bus refused.
    fn send_failed(&mut self, _id: FrameId) {}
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
}
