//! End-to-end protection: checksums and counters as production ECUs
//! compute them. Pure, a leaf.
//!
//! - [`profile`]: a profile as data ([`Profile`]: checksum kind, covered
//!   sequence, Data ID source, final XOR, counter range), and [`Protected`],
//!   a profile bound to one message's Data ID and fields, which seals and
//!   verifies frames.
//! - [`catalogue`]: the shipped profiles by name: AUTOSAR P01 (four Data ID
//!   modes), P02, P05, P11, P22, and the OEM schemes VW MQB, VW PQ, Hyundai
//!   CAN FD, Toyota, Honda.
//! - [`receive`]: the receiver's counter check (statuses OK, OKSOMELOST,
//!   REPEATED, WRONGSEQUENCE, SYNC, ERROR, NODATA) and the AUTOSAR E2E state
//!   machine over a window of statuses.
//!
//! `dbc/tcu.dbc` uses `P11` (Data ID mode BOTH): CRC-8 polynomial 0x1D,
//! start value 0x00, no final XOR, over the Data ID's low byte, its high
//! byte, then payload bytes 1..7; CRC in byte 0, counter 0..14 in the low
//! nibble of byte 1.

pub mod catalogue;
pub mod profile;
pub mod receive;

pub use profile::{CanId, DataId, DataIdKind, E2eError, Field, Mismatch, Profile, Protected};
pub use receive::{CounterCheck, CounterRule, SmConfig, SmState, StateMachine, Status};
