//! Measurement and calibration over XCP (ASAM MCD-1 XCP 1.5) and the A2L
//! that describes it (ASAM MCD-2 MC 1.7.1). Pure: packets and the time in,
//! packets out; no socket, no clock.
//!
//! - [`registry`]: the one list of what can be measured and calibrated
//!   (names, types, units, limits, addresses), from which the address
//!   space, the A2L and the trace's columns are made;
//! - [`space`]: the address space as a table of segments (measurements,
//!   the calibration pages, the EPK): no pointer, no `unsafe`;
//! - [`slave`]: the protocol: sessions, seed and key, memory, pages;
//! - [`daq`]: dynamic DAQ lists sampled at event channels;
//! - [`a2l`]: the A2L, written with the `a2lfile` crate.

// The standard's names (GET_DAQ_CLOCK, MOD_PAR) are words in these docs.
#![allow(clippy::doc_markdown)]

pub mod a2l;
pub mod daq;
pub mod error;
pub mod registry;
pub mod slave;
pub mod space;

pub use registry::{Axis, Conversion, DataType, Entry, Registry, Shape, Spec};
pub use slave::{ErrorCode, EventChannel, Slave, SlaveParams, key_for_seed};
pub use space::{CalChange, PageCheck, Space};
