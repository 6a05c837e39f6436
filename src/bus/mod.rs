//! The CAN bus behind a small interface: `SocketCAN` ([`socketcan`]) for the
//! daemon, an in-memory bus ([`memory`]) for tests. A leaf: it knows frames,
//! not signals (the nodes that speak signals are `crate::can`'s).

pub mod isotp;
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
