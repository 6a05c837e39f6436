//! Command-line arguments (raw), following can-utils and cantools conventions.

use std::path::PathBuf;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "tcu-emu",
    version,
    about = "TCU emulator of a 6-speed AMT on SocketCAN"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the TCU daemon on a CAN interface.
    Run {
        /// CAN interface (e.g. vcan0); overrides the config file.
        #[arg(long = "can", value_name = "IFACE")]
        can: Option<String>,
        /// DBC file of the CAN contract; default dbc/tcu.dbc.
        #[arg(long, value_name = "FILE")]
        dbc: Option<PathBuf>,
        /// TOML configuration file.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Run a scripted scenario through the gearbox or driveline model, faster than real time.
    Simulate {
        /// Scenario file (TOML), see tests/scenarios/README.md.
        #[arg(
            long,
            value_name = "FILE",
            conflicts_with = "drive",
            required_unless_present = "drive"
        )]
        scenario: Option<PathBuf>,
        /// Closed loop instead: a driving cycle through strategy, plant and engine, no CAN.
        #[arg(long, value_name = "FILE")]
        drive: Option<PathBuf>,
        /// CSV trace to write.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// The simulated engine ECU: an independent CAN node of the contract.
    Ecm {
        #[arg(long = "can", value_name = "IFACE")]
        can: String,
        #[arg(long, value_name = "FILE", default_value = "dbc/tcu.dbc")]
        dbc: PathBuf,
    },
    /// Replay a driving cycle (pedal, brake, selector, paddles) on the bus.
    Drive {
        #[arg(long = "can", value_name = "IFACE")]
        can: String,
        /// Cycle file (TOML), see tests/cycles/.
        #[arg(long, value_name = "FILE")]
        cycle: PathBuf,
        #[arg(long, value_name = "FILE", default_value = "dbc/tcu.dbc")]
        dbc: PathBuf,
    },
    /// DBC tools: decode candump logs, encode frames, show a database.
    Dbc {
        #[command(subcommand)]
        command: DbcCommand,
    },
}

#[derive(Debug, Subcommand)]
pub enum DbcCommand {
    /// Decode candump lines from stdin to one JSON object per line.
    Decode {
        file: PathBuf,
        /// Print value-table names instead of numbers where the DBC has them.
        #[arg(long)]
        choices: bool,
    },
    /// Encode one message; prints ID#HEX (cansend syntax).
    Encode {
        file: PathBuf,
        message: String,
        /// SIGNAL=VALUE (physical value, or a value-table name).
        #[arg(value_name = "SIGNAL=VALUE")]
        signals: Vec<String>,
        /// Allow values outside the DBC's [min|max] (the raw range is always checked).
        #[arg(long)]
        no_strict: bool,
    },
    /// List messages, IDs, cycle times and signals with units.
    Show {
        file: PathBuf,
        /// Markdown table (the README's CAN contract).
        #[arg(long)]
        markdown: bool,
    },
}
