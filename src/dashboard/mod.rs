//! The dashboard's pure side (issue 27): what the scheduler publishes for
//! the browser ([`Snapshot`], made once per publication in the node), the
//! shifts as a calibration engineer reads them ([`shifts`]), the checks a
//! write must pass ([`security`]) and the page itself ([`assets`], embedded
//! in the binary). No clock, no socket: the daemon serves it
//! (`daemon::dashboard`).

pub mod assets;
pub mod security;
pub mod shifts;

use serde::Serialize;

pub use shifts::{ShiftRecorder, ShiftRow, ShiftTrace, StepSample};

/// One registry measurement as the page lists it: the XCP registry's name,
/// unit, limits and description, and its states' names for an enumeration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Signal {
    pub name: String,
    pub unit: String,
    pub min: f64,
    pub max: f64,
    pub description: String,
    /// `(value, name)` of an enumeration (gear, phase, selector, E2E state).
    pub states: Vec<(u32, String)>,
}

/// A transmitted message's health.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TxHealth {
    pub name: String,
    pub sent: u64,
    /// Frames that left after their slot.
    pub late: u64,
    /// Frames the bus refused (interface down, queue full) or that could
    /// not be encoded.
    pub refused: u64,
    /// Frames a fault injection stopped, froze, corrupted, delayed or held.
    pub injected: u64,
    /// The injections in force on it ("" for none).
    pub faults: String,
}

/// A received message's health.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RxHealth {
    pub name: String,
    /// The E2E state machine's state ("" for an unprotected message).
    pub e2e: String,
    pub received: u64,
    pub dropped: u64,
    /// Reception timeouts seen by the supervision.
    pub timeouts: u64,
    /// The supervision's fault in force ("" for none).
    pub fault: String,
}

/// A DTC that is or was failing, with its ISO 14229-1 status byte.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct DtcRow {
    pub name: String,
    /// The 3-byte DTC number.
    pub code: u32,
    pub status: u8,
    pub occurrences: u32,
}

/// What the scheduler publishes at most every [`PUBLISH_PERIOD_S`]: every
/// registry measurement (in the registry's order) and the health tables.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Snapshot {
    /// The node's time, s.
    pub t_s: f64,
    /// By registry index ([`Signal`] list).
    pub values: Vec<f64>,
    pub tx: Vec<TxHealth>,
    pub rx: Vec<RxHealth>,
    pub dtcs: Vec<DtcRow>,
    /// The last shifts, oldest first.
    pub shifts: Vec<ShiftRow>,
    /// Shifts since the start (the last one's trace is `/api/last-shift`).
    pub shift_count: u64,
    /// The fault injections in force, one per line.
    pub injections: Vec<String>,
}

/// The scheduler publishes at most this often with a page open (25 Hz),
/// s; each page's stream sends every publication.
pub const PUBLISH_PERIOD_S: f64 = 0.04;
/// And this often with none (a `GET /api/snapshot` is then at most this
/// old), s.
pub const IDLE_PUBLISH_PERIOD_S: f64 = 0.2;

/// The ISO 14229-1 DTC status bits, bit 0 first, as the page names them.
pub const DTC_STATUS_BITS: [&str; 8] = [
    "testFailed",
    "testFailedThisOperationCycle",
    "pendingDTC",
    "confirmedDTC",
    "testNotCompletedSinceLastClear",
    "testFailedSinceLastClear",
    "testNotCompletedThisOperationCycle",
    "warningIndicatorRequested",
];
