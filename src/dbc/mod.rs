//! DBC files: loading (on top of the `can-dbc` parser), the signal codec and
//! candump text. Pure: no clock, no socket; a leaf of the crate.
//!
//! - [`bits`]: bit numbering (Intel, Motorola sawtooth).
//! - [`database`]: messages and signals resolved from the syntax tree, with
//!   attributes (`GenMsgCycleTime`, `GenMsgSendType`, `GenSigStartValue`,
//!   `VFrameFormat`), comments, value tables and multiplexing looked up once.
//! - [`codec`]: raw bits <-> physical values for every signal kind.
//! - [`candump`]: candump/cansend line formats.
//! - [`error`]: load errors name the file and line; codec errors name the signal.

pub mod bits;
pub mod candump;
pub mod codec;
pub mod database;
pub mod error;

pub use bits::ByteOrder;
pub use codec::{DecodeBuf, EncodeOptions, Value};
pub use database::{Database, FrameId, Message, MuxCondition, Signal, SignalKind};
pub use error::{CodecError, LoadError};

#[cfg(test)]
mod tests;
