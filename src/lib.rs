//! tcu-emu: the transmission control unit of a 6-speed automated manual
//! transmission, emulated on a `SocketCAN` bus.
//!
//! # Layout
//! - [`dbc`]: DBC loading, the signal codec, candump text. Pure, a leaf.
//! - [`e2e`]: the Counter/CRC rule of our CAN contract. Pure, a leaf.
//! - [`core`]: the TCU's logical inputs, outputs and state; the step that
//!   turns inputs into outputs. Pure: handed the time. Physics (`model`) and
//!   shift strategy (`shift`) will plug in here.
//! - [`model`]: the gearbox of the paper and the driveline. Pure.
//! - [`shift`]: the TCU strategy: selector, schedule, launch, the paper's
//!   three-phase shift and clutch law. Pure: handed the time.
//! - [`engine`]: the simulated engine ECU's control law. Pure.
//! - [`transmission`]: strategy + plant, shared by `core` and `closed_loop`. Pure.
//! - [`closed_loop`]: strategy + plant + engine on simulated time. Pure.
//! - [`peers`]: the simulated engine ECU and the driver tool as CAN nodes. Pure.
//! - [`mapping`]: the one table between logical inputs/outputs and
//!   `MESSAGE.SIGNAL` names.
//! - [`node`]: the TCU as a CAN node: frames in (length, Counter, CRC
//!   checked), core stepped, frames out on their cycle. Pure: handed the time.
//! - [`bus`]: frames on `SocketCAN` (tokio receive, blocking transmit) and an
//!   in-memory bus for tests. A leaf.
//! - [`config`]: the TOML file (raw) resolved into validated settings.
//! - [`daemon`]: the only owner of the clock and of I/O; joins the above.
//! - [`sim`]: offline scenarios through the model, CSV out. Simulated time.
//! - [`cli`], [`tools`]: clap arguments; the `dbc` subcommands.
//!
//! Dependency direction: `core <- node <- daemon`; `dbc`, `e2e`, `bus` are
//! leaves; `main` uses `cli`, `config`, `daemon`, `tools`.

pub mod bus;
pub mod cli;
pub mod closed_loop;
pub mod config;
pub mod core;
pub mod daemon;
pub mod dbc;
pub mod e2e;
pub mod engine;
pub mod mapping;
pub mod model;
pub mod node;
pub mod peers;
pub mod shift;
pub mod sim;
pub mod tools;
pub mod transmission;
