//! tcu-emu: the transmission control unit of a 6-speed automated manual
//! transmission, emulated on a CAN bus (`SocketCAN` or socketcand).
//!
//! # Layout
//! Leaves first; each module uses only those above it
//! (`scripts/deps.py` prints the graph and fails on a cycle or an edge
//! against this order).
//!
//! - [`units`]: unit conversions, once. A leaf.
//! - [`timing`]: the scheduler's account of its own timing (wake-up
//!   latency, tick cost, overruns). Pure, a leaf.
//! - [`dbc`]: DBC loading, bit positions, the signal codec, candump text.
//!   Pure, a leaf.
//! - [`e2e`]: E2E profiles as data (AUTOSAR and OEM checksums, counters)
//!   and the receiver's checks. Pure, a leaf.
//! - [`bus`]: frames through one interface (`FrameSink`, `FrameSource`) on
//!   any transport: `SocketCAN`, a socketcand client, memory; and the
//!   socketcand hub (`tcu-emu bus serve`). Knows frames, not signals.
//! - [`model`]: physics only: the gearbox of the paper (with its fine,
//!   semi-implicit step and the stick/slip algorithm) and the driveline.
//!   Pure.
//! - [`solver`]: how the driveline is integrated: settings, the exact
//!   integrator between events, quiet periods, the matrix cache. Pure.
//! - [`tcu`]: the TCU's vocabulary (`Selector`, `Gear`, `Phase`,
//!   `TorqueRequest`), the strategy, strategy + plant, and the core that
//!   turns logical inputs into logical outputs. Pure: handed the time.
//! - [`diag`]: receive supervision with debounce, the DTC memory (ISO
//!   14229 status bits), a UDS server over the node. Pure.
//! - [`can`]: the TCU as a CAN node: the signal table, Counter/CRC layout,
//!   frames in and out on their cycles; the `Peer` interface. Pure.
//! - [`peers`]: the engine ECU's law, the simulated engine ECU and the
//!   driver tool as CAN nodes, and driving cycles. Pure.
//! - [`sim`]: offline runs on simulated time: the closed loop, its trace,
//!   the model rigs.
//! - [`skin`]: a production contract (DBC, signal table, E2E profiles,
//!   cycle times) in one TOML file, read and checked.
//! - [`config`]: the TOML file (raw) resolved into validated settings for
//!   every subcommand.
//! - [`daemon`]: the only owner of the clock and of I/O; drives any peer.
//!   A file per job: start-up, scheduler, receive, services, builds, os.
//! - [`cli`], [`tools`]: clap arguments; the `dbc` subcommands (`dbc encode`
//!   seals a protected message through `can::protection`).

pub mod bus;
pub mod can;
pub mod cli;
pub mod config;
pub mod daemon;
pub mod dashboard;
pub mod dbc;
pub mod diag;
pub mod e2e;
pub mod model;
pub mod peers;
pub mod sim;
pub mod skin;
pub mod solver;
pub mod tcu;
pub mod timing;
pub mod tools;
pub mod units;
pub mod xcp;
