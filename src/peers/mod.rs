//! The bench's other nodes, speaking only the DBC contract: the engine ECU's
//! control law ([`engine`]), the simulated engine ECU on the bus ([`ecm`],
//! `tcu-emu ecm`), the driving cycle ([`cycle`]) and the driver tool that
//! replays it ([`driver`], `tcu-emu drive`). Message and signal names come
//! from the mapping table (`crate::can::mapping`), as the TCU's do. Pure:
//! frames and time in, frames out; the daemon owns the socket.

pub mod contract;
pub mod cycle;
pub mod driver;
pub mod ecm;
pub mod engine;
pub mod error;
pub mod live;
pub mod pedals;
pub mod trace;

pub use driver::DriverPeer;
pub use ecm::EcmPeer;
pub use error::PeerError;
