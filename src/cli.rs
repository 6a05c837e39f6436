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

/// Where a subcommand finds its settings: the config file, with the
/// interface and the DBC overridable on the command line.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Common {
    /// The bus: a CAN interface (vcan0, can0) or a socketcand server's
    /// channel (socketcand://HOST:PORT/CHANNEL, e.g. `tcu-emu bus serve`'s);
    /// overrides the config file's `can.interface`.
    #[arg(long = "can", value_name = "BUS")]
    pub can: Option<String>,
    /// DBC file of the CAN contract; overrides `can.dbc` (default dbc/tcu.dbc).
    #[arg(long, value_name = "FILE")]
    pub dbc: Option<PathBuf>,
    /// TOML configuration file (README, "Configuration").
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// A skin (skins/*.toml): the contract of a production DBC, with its
    /// signal table, E2E profiles and cycle times; replaces `--dbc` and the
    /// config's signal table.
    #[arg(long, value_name = "FILE", conflicts_with = "dbc")]
    pub skin: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the TCU daemon on a CAN interface.
    Run {
        #[command(flatten)]
        common: Common,
        /// The dashboard's address (default `[dashboard] listen`,
        /// 127.0.0.1:8080; "" off): open it in a browser.
        #[arg(long, value_name = "ADDR")]
        dashboard: Option<String>,
        /// Let the dashboard listen on an address other machines reach.
        #[arg(long)]
        dashboard_allow_remote: bool,
    },
    /// Run a scripted scenario through the gearbox or driveline model, or a
    /// driving cycle through the closed loop, faster than real time.
    Simulate {
        /// Scenario file (TOML), see tests/scenarios/README.md; it carries
        /// its own model parameters.
        #[arg(
            long,
            value_name = "FILE",
            conflicts_with_all = ["drive", "trace", "config", "repeat", "shifts"],
            required_unless_present_any = ["drive", "trace"]
        )]
        scenario: Option<PathBuf>,
        /// Closed loop instead: a driving cycle through strategy, plant and
        /// engine, no CAN, with the config's `[driveline]`, `[solver]`,
        /// `[strategy]` and `[engine]`.
        #[arg(long, value_name = "FILE", conflicts_with = "trace")]
        drive: Option<PathBuf>,
        /// Closed loop following a speed trace instead (CSV `t_s,speed_kmh`,
        /// e.g. `tests/cycles/wltc_class3b.csv`): a driver model works the
        /// pedals (PI on the speed error, with preview); prints how much of
        /// the trace was within +-2 km/h, +-1 s (UN GTR No. 15's band).
        #[arg(long, value_name = "FILE")]
        trace: Option<PathBuf>,
        /// CSV trace to write.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// TOML configuration file (with --drive).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// With --drive or --trace: drive the cycle this many times back to back (a
        /// soak), one line per repeat: CPU per simulated second, the
        /// plant's fine pieces and configurations, resident memory.
        #[arg(long, value_name = "N",
              value_parser = clap::value_parser!(u32).range(1..=100_000))]
        repeat: Option<u32>,
        /// With --drive or --trace: each shift's quality as CSV (phases,
        /// end slip, torque hole, jerk, clutch energy, flare), one row per shift.
        #[arg(long, value_name = "FILE")]
        shifts: Option<PathBuf>,
    },
    /// Write the A2L (ASAM MCD-2 MC 1.7.1) of the TCU that `run` would start
    /// with these settings to stdout: measurements, calibrations, the EPK,
    /// `IF_DATA XCP` with the configured transports (docs/xcp.md).
    A2l {
        /// TOML configuration file.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// A skin (skins/*.toml).
        #[arg(long, value_name = "FILE")]
        skin: Option<PathBuf>,
        /// DBC file; overrides `can.dbc`.
        #[arg(long, value_name = "FILE", conflicts_with = "skin")]
        dbc: Option<PathBuf>,
    },
    /// The simulated engine ECU: an independent CAN node of the contract.
    Ecm {
        #[command(flatten)]
        common: Common,
    },
    /// Replay a driving cycle (pedal, brake, selector, paddles) on the bus,
    /// or follow a speed trace with the driver model.
    Drive {
        /// Cycle file (TOML), see tests/cycles/.
        #[arg(long, value_name = "FILE", required_unless_present = "trace")]
        cycle: Option<PathBuf>,
        /// Speed trace instead (CSV `t_s,speed_kmh`): the driver model
        /// works the pedals from `TCU_Speeds.VehicleSpeed` (PI on the speed
        /// error, with preview), braking with `DRV_Controls.BrakePedal`.
        #[arg(long, value_name = "FILE", conflicts_with = "cycle")]
        trace: Option<PathBuf>,
        #[command(flatten)]
        common: Common,
    },
    /// Fault injection into a running `tcu-emu run`: one command, e.g.
    /// `stop TCU_Status`, `corrupt-crc TCU_Status`, `freeze-counter
    /// TCU_Status`, `delay TCU_Status 30`, `hold TCU_Status.GearActual 3`,
    /// `clutch-temp 280`, `actuator shift-stuck`, `clear`, `list`.
    Inject {
        /// The daemon's control socket; default the one of `--can`'s daemon.
        #[arg(long)]
        socket: Option<std::path::PathBuf>,
        /// The daemon's bus, as given to its `--can` (finds its default socket).
        #[arg(long, value_name = "BUS", default_value = "vcan0")]
        can: String,
        /// The command and its arguments.
        #[arg(required = true, trailing_var_arg = true, allow_hyphen_values = true)]
        command: Vec<String>,
    },
    /// DBC tools: decode candump logs, encode frames, show a database.
    Dbc {
        #[command(subcommand)]
        command: DbcCommand,
    },
    /// A virtual CAN bus for machines without vcan.
    Bus {
        #[command(subcommand)]
        command: BusCommand,
    },
}

#[derive(Debug, Subcommand)]
pub enum BusCommand {
    /// Serve a virtual CAN bus in socketcand's protocol: every client of a
    /// channel (python-can's `interface="socketcand"`, `tcu-emu run --can
    /// socketcand://HOST:PORT/CHANNEL`) receives what the others send.
    Serve {
        /// Address to listen on; loopback unless --allow-remote.
        #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:29536")]
        listen: std::net::SocketAddr,
        /// Listen on an address other machines reach (socketcand has no
        /// authentication: anyone who reaches it can send on the bus).
        #[arg(long)]
        allow_remote: bool,
        /// Clients at once, at most.
        #[arg(long, default_value_t = 64)]
        max_clients: usize,
        /// Messages queued to one client before it counts as too slow and
        /// is disconnected.
        #[arg(long, default_value_t = 4096)]
        queue: usize,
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
