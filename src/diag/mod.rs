//! Diagnostics, pure: receive supervision with debounced verdicts
//! ([`supervision`], [`debounce`]), the DTC memory with ISO 14229 status
//! bits ([`dtc`]), and a UDS server ([`uds`]) over an [`uds::Application`]
//! that the TCU node implements. No clock, no socket: the daemon owns the
//! ISO-TP sockets and the state file.

pub mod debounce;
pub mod dtc;
pub mod supervision;
pub mod uds;

pub use dtc::{Dtc, DtcMemory, DtcParams};
pub use supervision::{Fault, SupervisionParams, Supervisor};
pub use uds::{Addressing, Application, Server, UdsParams};
