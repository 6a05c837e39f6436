//! The configuration file (TOML, raw) and its resolution into validated
//! settings. Validation happens once, here; nothing inside sees raw input.
//! Every subcommand that runs something (`run`, `ecm`, `drive`,
//! `simulate --drive`) takes `--config` and reads its part of the same
//! [`Settings`].
//!
//! ```toml
//! [can]
//! interface = "vcan0"          # or "socketcand://HOST:PORT/CHANNEL"; --can overrides
//! dbc = "dbc/tcu.dbc"          # --dbc overrides
//!
//! [node]
//! tx_nodes = ["TCU", "PLANT"]  # DBC nodes whose cyclic messages we send
//! counter_signal = "Counter"
//! crc_signal = "CRC"
//! e2e_profile = "P11"          # profile of messages with an E2EDataID (see e2e::catalogue)
//! max_delta_counter = 3        # largest accepted counter step
//! sync_frames = 2              # frames in sequence to trust a counter again after a jump
//! timeout_cycles = 5.0         # a peer is missing after this many cycle times
//!
//! [daemon]
//! control_period_ms = 1        # core step, ms
//! wake_period_ms = 10          # scheduler wake-up, a multiple of the step (default: see Settings)
//! timer = "thread"             # "thread" (clock_nanosleep) or "tokio"
//! plant_builds = "worker"      # the plant's matrix builds: "worker" thread or "inline" in the tick
//! realtime_priority = 50       # SCHED_FIFO priority 1..99 of the scheduler thread (default: none)
//! warm_up = false              # build the plant's matrices ahead of need from a built-in drive
//! plant_cache = "..."          # the plant's configurations kept between runs ("" none);
//!                              # default $XDG_CACHE_HOME/tcu-emu/plant-<settings id>.json
//!
//! [diag]
//! uds = true                   # UDS over the kernel's ISO-TP (module can-isotp)
//! physical_rx = 0x7E1          # requests to the TCU; responses go on physical_tx
//! physical_tx = 0x7E9
//! functional_rx = 0x7DF        # requests to all ECUs
//! state_file = "..."           # the DTC memory ("" none); default $XDG_STATE_HOME/tcu-emu/dtcs.json
//! control_socket = "..."      # fault injection ("" none); default $XDG_RUNTIME_DIR/tcu-emu/IFACE.sock
//! vin = "TCUEMU00000000001"    # 0xF190, 17 characters
//! startup_timeout_ms = 1000    # first frame of a supervised message within this
//! qualify_ms = 100             # a receive fault is confirmed after this long
//! heal_ms = 500                # and healed after this long of good frames
//! confirm_cycles = 1           # operation cycles with a failure before confirmedDTC
//! aging_cycles = 40            # operation cycles without one that age it out
//! s3_ms = 5000                 # a non-default session ends after this without a request
//! security_lockout_ms = 10000  # seeds refused after too many wrong keys
//!
//! [driveline]                  # the plant's physics, DrivelineParams
//! [solver]                     # how it is integrated, SolverParams
//! [strategy]                   # StrategyParams
//! [thermal]                    # clutch and oil temperatures, ThermalParams
//! [engine]                     # the simulated engine ECU, EngineParams
//! [monitors]                   # actuator fault detection, MonitorParams
//!
//! [signals]                    # logical name = "MESSAGE.SIGNAL" ("" removes)
//! gear_actual = "TCU_Status.GearActual"
//!
//! [substitute]                 # logical input = value while its message is lost or refused
//! engine_torque_max_nm = 200.0
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::can::mapping::Conversion;
use crate::can::node::NodeSettings;
use crate::can::protection::E2eSettings;
use crate::dbc::Database;
use crate::peers::engine::EngineParams;
use crate::skin::Skin;
use crate::solver::SolverParams;
use std::sync::Arc;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    #[serde(default)]
    can: RawCan,
    #[serde(default)]
    node: RawNode,
    #[serde(default)]
    daemon: RawDaemon,
    #[serde(default)]
    signals: BTreeMap<String, String>,
    /// Logical input -> value while its message is faulty.
    #[serde(default)]
    substitute: BTreeMap<String, f64>,
    #[serde(default)]
    diag: RawDiag,
    /// The plant (gearbox and driveline), `DrivelineParams`.
    driveline: Option<crate::model::DrivelineParams>,
    /// How the plant is integrated, `SolverParams`.
    solver: Option<SolverParams>,
    /// The strategy, `StrategyParams`.
    strategy: Option<crate::tcu::strategy::StrategyParams>,
    /// Clutch and oil temperatures, `ThermalParams`.
    thermal: Option<crate::model::thermal::ThermalParams>,
    /// The simulated engine ECU, `EngineParams`.
    engine: Option<EngineParams>,
    /// The actuator monitors, `MonitorParams`.
    monitors: Option<crate::tcu::monitor::MonitorParams>,
    #[serde(default)]
    xcp: RawXcp,
    #[serde(default)]
    dashboard: RawDashboard,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDashboard {
    listen: Option<String>,
    allow_remote: Option<bool>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawXcp {
    udp: Option<String>,
    tcp: Option<String>,
    allow_remote: Option<bool>,
    can_id_master: Option<u32>,
    can_id_slave: Option<u32>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCan {
    interface: Option<String>,
    dbc: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNode {
    tx_nodes: Option<Vec<String>>,
    counter_signal: Option<String>,
    crc_signal: Option<String>,
    e2e_profile: Option<String>,
    max_delta_counter: Option<u16>,
    sync_frames: Option<u16>,
    timeout_cycles: Option<f64>,
    oil_temp_degc: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDaemon {
    control_period_ms: Option<f64>,
    wake_period_ms: Option<f64>,
    timer: Option<String>,
    plant_builds: Option<String>,
    realtime_priority: Option<u8>,
    warm_up: Option<bool>,
    plant_cache: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDiag {
    uds: Option<bool>,
    physical_rx: Option<u32>,
    physical_tx: Option<u32>,
    functional_rx: Option<u32>,
    state_file: Option<PathBuf>,
    control_socket: Option<PathBuf>,
    vin: Option<String>,
    startup_timeout_ms: Option<f64>,
    qualify_ms: Option<f64>,
    heal_ms: Option<f64>,
    confirm_cycles: Option<u8>,
    aging_cycles: Option<u8>,
    s3_ms: Option<f64>,
    security_lockout_ms: Option<f64>,
}

/// The daemon's diagnostic transport and storage.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DiagSettings {
    /// ISO-TP IDs (physical request, physical response, functional
    /// request), standard 11-bit; `None`: no UDS. Default 0x7E1, 0x7E9, 0x7DF.
    pub uds_ids: Option<(u32, u32, u32)>,
    /// Where the DTC memory is kept; `None`: not kept. Default
    /// `$XDG_STATE_HOME/tcu-emu/dtcs.json` (`~/.local/state/...`).
    pub state_file: Option<PathBuf>,
    /// The fault injection socket (`tcu-emu inject`), owner-only; `None`:
    /// none. Default [`default_control_socket`].
    pub control_socket: Option<PathBuf>,
}

/// `$XDG_RUNTIME_DIR/tcu-emu/BUS.sock`, else
/// `/tmp/tcu-emu-UID/BUS.sock` (the folder made owner-only); BUS is the
/// bus's [`crate::bus::BusAddr::slug`]: `vcan0`, `127.0.0.1-29536-vcan0`.
#[must_use]
pub fn default_control_socket(iface: &str) -> PathBuf {
    let dir = std::env::var_os("XDG_RUNTIME_DIR").map_or_else(
        || PathBuf::from(format!("/tmp/tcu-emu-{}", nix::unistd::getuid())),
        |d| PathBuf::from(d).join("tcu-emu"),
    );
    dir.join(format!("{iface}.sock"))
}

fn default_plant_cache(
    driveline: &crate::model::DrivelineParams,
    solver: &SolverParams,
) -> Option<PathBuf> {
    xdg_dir("XDG_CACHE_HOME", ".cache").map(|d| {
        d.join(format!(
            "tcu-emu/plant-{}.json",
            crate::solver::keep::settings_id(driveline, solver)
        ))
    })
}

fn default_state_file() -> Option<PathBuf> {
    xdg_dir("XDG_STATE_HOME", ".local/state").map(|d| d.join("tcu-emu/dtcs.json"))
}

/// An XDG base directory: `$var`, else `$HOME/fallback`.
fn xdg_dir(var: &str, fallback: &str) -> Option<PathBuf> {
    std::env::var_os(var)
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(fallback)))
}

/// The `[diag]` table, checked, into the node's and the daemon's settings.
fn resolve_diag(
    d: RawDiag,
    iface: &str,
    node: &mut NodeSettings,
    invalid: &dyn Fn(String) -> ConfigError,
) -> Result<DiagSettings, ConfigError> {
    let ms = |key: &str, v: Option<f64>, default_s: f64, max_s: f64| {
        let x = v.map_or(default_s, |m| m * 1e-3);
        if x.is_finite() && x > 0.0 && x <= max_s {
            Ok(x)
        } else {
            Err(invalid(format!(
                "diag.{key} = {}: must be within 0..={} ms",
                x * 1e3,
                max_s * 1e3
            )))
        }
    };
    let sp = &mut node.supervision;
    sp.startup_timeout_s = ms(
        "startup_timeout_ms",
        d.startup_timeout_ms,
        sp.startup_timeout_s,
        60.0,
    )?;
    sp.qualify_s = ms("qualify_ms", d.qualify_ms, sp.qualify_s, 60.0)?;
    sp.heal_s = ms("heal_ms", d.heal_ms, sp.heal_s, 600.0)?;
    node.uds.s3_s = ms("s3_ms", d.s3_ms, node.uds.s3_s, 3600.0)?;
    node.uds.lockout_s = ms(
        "security_lockout_ms",
        d.security_lockout_ms,
        node.uds.lockout_s,
        3600.0,
    )?;
    for (key, v, slot) in [
        (
            "confirm_cycles",
            d.confirm_cycles,
            &mut node.dtc.confirm_cycles,
        ),
        ("aging_cycles", d.aging_cycles, &mut node.dtc.aging_cycles),
    ] {
        match v {
            Some(0) => return Err(invalid(format!("diag.{key} = 0: must be >= 1"))),
            Some(n) => *slot = n,
            None => {}
        }
    }
    if let Some(vin) = d.vin {
        if vin.len() != 17 || !vin.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(invalid(format!(
                "diag.vin = {vin:?}: must be 17 printable ASCII characters"
            )));
        }
        node.vin = vin;
    }
    let ids = (
        d.physical_rx.unwrap_or(0x7E1),
        d.physical_tx.unwrap_or(0x7E9),
        d.functional_rx.unwrap_or(0x7DF),
    );
    for (key, id) in [
        ("physical_rx", ids.0),
        ("physical_tx", ids.1),
        ("functional_rx", ids.2),
    ] {
        if id > 0x7FF {
            return Err(invalid(format!(
                "diag.{key} = 0x{id:X}: must be a standard 11-bit ID"
            )));
        }
    }
    Ok(DiagSettings {
        uds_ids: d.uds.unwrap_or(true).then_some(ids),
        state_file: match d.state_file {
            Some(p) if p.as_os_str().is_empty() => None,
            Some(p) => Some(p),
            None => default_state_file(),
        },
        control_socket: match d.control_socket {
            Some(p) if p.as_os_str().is_empty() => None,
            Some(p) => Some(p),
            None => Some(default_control_socket(iface)),
        },
    })
}

/// How the scheduler sleeps to its deadlines.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum TimerKind {
    /// A dedicated thread, `clock_nanosleep(TIMER_ABSTIME)`, timer slack 1 ns.
    Thread,
    /// A tokio task, `sleep_until`.
    Tokio,
}

/// Validated settings of every subcommand.
#[derive(Clone, Debug)]
pub struct Settings {
    /// The bus: a kernel CAN interface (`vcan0`) or a socketcand server's
    /// channel (`socketcand://127.0.0.1:29536/vcan0`). Default `vcan0`.
    pub bus: crate::bus::BusAddr,
    /// Where the settings came from, for errors found later (against the
    /// DBC): the config file, `<defaults>`, or the skin.
    pub origin: PathBuf,
    pub dbc: PathBuf,
    pub node: NodeSettings,
    /// Logical name -> `MESSAGE.SIGNAL` overrides of the default table.
    pub signals: BTreeMap<String, String>,
    /// The core's control step, s. Default 0.001.
    pub control_period_s: f64,
    /// How often the scheduler wakes, s: at each wake-up it takes the
    /// received frames, runs the control steps since the last one and
    /// sends what is due. A whole multiple of
    /// `control_period_s`. `None` (the default): the longest period that
    /// divides every transmit cycle, at most 10 ms
    /// ([`crate::timing::steps_per_wake`]).
    pub wake_period_s: Option<f64>,
    pub timer: TimerKind,
    /// The plant's matrix builds run on a worker thread (`true`, the
    /// default) or inline in the tick that needs them.
    pub builds_on_worker: bool,
    /// `SCHED_FIFO` priority (1..=99) of the scheduler thread; `None` (the
    /// default): the normal policy.
    pub realtime_priority: Option<u8>,
    /// The build worker first runs a built-in drive to build the plant's
    /// matrices ahead of need. Default false (under QEMU/TCG it did not
    /// finish within a 40 s drive and took CPU from the peers).
    pub warm_up: bool,
    /// Where the plant's built configurations are kept between runs
    /// ([`crate::solver::keep`]): read and built at start-up before the
    /// sockets open, written at shutdown (with builds on the worker only);
    /// `None`: not kept. Default
    /// `$XDG_CACHE_HOME/tcu-emu/plant-<settings id>.json`
    /// (`~/.cache/...`), one file per driveline and solver settings.
    pub plant_cache: Option<PathBuf>,
    /// The simulated engine ECU (`ecm`, `simulate --drive`).
    pub engine: EngineParams,
    /// The contract database a skin built (with its cycle times and bench
    /// messages); `None`: load `dbc`.
    pub contract: Option<Arc<Database>>,
    /// A skin's conversions by logical name (none without a skin).
    pub conversions: BTreeMap<String, Conversion>,
    pub diag: DiagSettings,
    /// The dashboard (`run`): where it listens; `None` off. Default
    /// `127.0.0.1:8080` (`[dashboard] listen`, `run --dashboard ADDR`).
    pub dashboard: Option<DashboardSettings>,
}

/// The dashboard's address.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DashboardSettings {
    pub listen: std::net::SocketAddr,
    /// An address other machines reach was asked for (and is warned about).
    pub allow_remote: bool,
}

/// The dashboard's default address.
pub const DASHBOARD_LISTEN: &str = "127.0.0.1:8080";

/// A dashboard address that cannot be used.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DashboardAddrError {
    #[error("dashboard listen = {0:?}: not an address and port (\"127.0.0.1:8080\"; \"\" is off)")]
    NotAnAddress(String),
    #[error(
        "dashboard listen = {0:?} is reachable from other machines: set dashboard.allow_remote = true (or --dashboard-allow-remote) to mean it"
    )]
    Remote(String),
}

/// A dashboard address: `""` off; an address other machines reach only
/// with `allow_remote`.
pub fn resolve_dashboard(
    listen: &str,
    allow_remote: bool,
) -> Result<Option<DashboardSettings>, DashboardAddrError> {
    if listen.is_empty() {
        return Ok(None);
    }
    let addr: std::net::SocketAddr = listen
        .parse()
        .map_err(|_| DashboardAddrError::NotAnAddress(listen.to_string()))?;
    if !addr.ip().is_loopback() && !allow_remote {
        return Err(DashboardAddrError::Remote(listen.to_string()));
    }
    Ok(Some(DashboardSettings {
        listen: addr,
        allow_remote,
    }))
}

/// Applies a skin to resolved settings: its DBC, signal table, transmitting
/// nodes and per-message protection replace the configuration's.
#[must_use]
pub fn with_skin(mut s: Settings, skin: Skin) -> Settings {
    s.dbc.clone_from(&skin.db.path);
    s.origin.clone_from(&skin.path);
    s.signals = skin.signals;
    if let Some(t) = skin.tx_nodes {
        s.node.tx_nodes = t;
    }
    s.node.e2e.messages = skin.e2e;
    s.node.j1939 = skin.j1939;
    s.conversions = skin.conversions;
    s.contract = Some(Arc::new(skin.db));
    s
}

/// A configuration problem, naming the file and, for syntax, the line.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

/// Command-line values that override the file.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub interface: Option<String>,
    pub dbc: Option<PathBuf>,
}

/// Reads `path` (or the defaults when `None`) and applies `overrides`.
pub fn load(path: Option<&Path>, overrides: &Overrides) -> Result<Settings, ConfigError> {
    let (raw, origin) = match path {
        None => (RawConfig::default(), PathBuf::from("<defaults>")),
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|source| ConfigError::Io {
                path: p.to_path_buf(),
                source,
            })?;
            return from_text(p, &text, overrides);
        }
    };
    resolve(raw, &origin, overrides)
}

/// Resolves the configuration `text` (read from `path`, named in errors).
pub fn from_text(path: &Path, text: &str, overrides: &Overrides) -> Result<Settings, ConfigError> {
    resolve(parse(path, text)?, path, overrides)
}

fn parse(path: &Path, text: &str) -> Result<RawConfig, ConfigError> {
    toml::from_str(text).map_err(|e| {
        let line = e.span().map_or(1, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        });
        ConfigError::Parse {
            path: path.to_path_buf(),
            line,
            message: e.message().to_string(),
        }
    })
}

fn resolve(raw: RawConfig, path: &Path, o: &Overrides) -> Result<Settings, ConfigError> {
    let invalid = |message: String| ConfigError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let defaults = NodeSettings::default();
    let sched = resolve_daemon(&raw.daemon, &invalid)?;
    let timeout_cycles = raw.node.timeout_cycles.unwrap_or(defaults.timeout_cycles);
    if !(timeout_cycles.is_finite() && timeout_cycles >= 1.0) {
        return Err(invalid(format!(
            "node.timeout_cycles = {timeout_cycles}: must be >= 1"
        )));
    }
    let e2e = resolve_e2e(&raw.node, defaults.e2e.clone(), &invalid)?;
    let mut core = defaults.core;
    if let Some(d) = raw.driveline {
        d.validate()
            .map_err(|e| invalid(format!("driveline.{e}")))?;
        core.driveline = d;
    }
    if let Some(st) = raw.strategy {
        let forward = (1..=core.driveline.gearbox.gears.len())
            .filter(|k| core.driveline.gearbox.gear_index(&k.to_string()).is_some())
            .count();
        st.validate(forward).map_err(|e| invalid(e.to_string()))?;
        core.strategy = st;
    }
    if let Some(th) = raw.thermal {
        th.validate().map_err(|e| invalid(e.to_string()))?;
        core.thermal = th;
    }
    if let Some(m) = raw.monitors {
        m.validate().map_err(|e| invalid(e.to_string()))?;
        core.monitors = m;
    }
    if let Some(sv) = raw.solver {
        sv.validate().map_err(|e| invalid(format!("solver.{e}")))?;
        core.solver = sv;
    }
    let engine = raw.engine.unwrap_or_default();
    engine.validate().map_err(|e| invalid(e.to_string()))?;
    if let Some(t) = raw.node.oil_temp_degc {
        if !(-40.0..=200.0).contains(&t) {
            return Err(invalid(format!(
                "node.oil_temp_degc = {t}: must be within -40..=200"
            )));
        }
        core.oil_temp_degc = t;
    }
    let mut node = NodeSettings {
        tx_nodes: resolve_tx_nodes(raw.node.tx_nodes, defaults.tx_nodes, &invalid)?,
        e2e,
        e2e_window: defaults.e2e_window,
        timeout_cycles,
        j1939: None,
        supervision: defaults.supervision,
        dtc: defaults.dtc,
        uds: defaults.uds,
        vin: defaults.vin,
        substitutes: resolve_substitutes(&raw.substitute, &invalid)?,
        core,
        xcp: resolve_xcp(&raw.xcp, sched.control_period_ms * 1e-3, &invalid)?,
    };
    let bus = resolve_bus(o.interface.as_deref(), raw.can.interface, &invalid)?;
    let diag = resolve_diag(raw.diag, &bus.slug(), &mut node, &invalid)?;
    let plant_cache = match raw.daemon.plant_cache {
        Some(p) if p.as_os_str().is_empty() => None,
        Some(p) => Some(p),
        None => default_plant_cache(&node.core.driveline, &node.core.solver),
    };
    Ok(Settings {
        origin: path.to_path_buf(),
        bus,
        dbc: o
            .dbc
            .clone()
            .or(raw.can.dbc)
            .unwrap_or_else(|| PathBuf::from("dbc/tcu.dbc")),
        node,
        signals: raw.signals,
        control_period_s: sched.control_period_ms * 1e-3,
        wake_period_s: sched.wake_period_ms.map(|w| w * 1e-3),
        timer: sched.timer,
        builds_on_worker: sched.builds_on_worker,
        realtime_priority: sched.realtime_priority,
        warm_up: raw.daemon.warm_up.unwrap_or(false),
        plant_cache,
        engine,
        contract: None,
        conversions: BTreeMap::new(),
        diag,
        dashboard: resolve_dashboard(
            raw.dashboard.listen.as_deref().unwrap_or(DASHBOARD_LISTEN),
            raw.dashboard.allow_remote == Some(true),
        )
        .map_err(|e| invalid(e.to_string()))?,
    })
}

/// `[xcp]`: UDP on loopback unless `allow_remote` is set; a CAN ID with bit 31
/// set is extended (the convention of pyxcp and `CANape`); 0 turns a transport
/// off.
fn resolve_xcp(
    raw: &RawXcp,
    control_period_s: f64,
    invalid: &dyn Fn(String) -> ConfigError,
) -> Result<Option<crate::can::node::XcpSettings>, ConfigError> {
    let defaults = crate::can::node::XcpSettings::default();
    let eth = |field: &str, value: Option<&str>, default| match value {
        None => Ok(default),
        Some("") => Ok(None),
        Some(text) => {
            let addr: std::net::SocketAddr = text.parse().map_err(|_| {
                invalid(format!(
                    "xcp.{field} = {text:?}: not an address and port (\"127.0.0.1:5555\"; \"\" is off)"
                ))
            })?;
            if !addr.ip().is_loopback() && raw.allow_remote != Some(true) {
                return Err(invalid(format!(
                    "xcp.{field} = {text:?} is reachable from other machines: add xcp.allow_remote = true to mean it (XCP's seed and key is all that guards calibration)"
                )));
            }
            Ok(Some(addr))
        }
    };
    let udp = eth("udp", raw.udp.as_deref(), defaults.udp)?;
    let tcp = eth("tcp", raw.tcp.as_deref(), defaults.tcp)?;
    let id = |field: &str, v: u32| -> Result<crate::dbc::FrameId, ConfigError> {
        if v & 0x8000_0000 != 0 {
            let raw = v & 0x7FFF_FFFF;
            if raw > 0x1FFF_FFFF {
                return Err(invalid(format!("xcp.{field} = 0x{v:X}: more than 29 bits")));
            }
            Ok(crate::dbc::FrameId::extended(raw))
        } else if v > 0x7FF {
            Err(invalid(format!(
                "xcp.{field} = 0x{v:X}: a standard ID is at most 0x7FF (set bit 31 for an extended one, 0x80000000 | ID)"
            )))
        } else {
            Ok(crate::dbc::FrameId::standard(v as u16))
        }
    };
    let can = match (raw.can_id_master, raw.can_id_slave) {
        (Some(0), _) | (_, Some(0)) => None,
        (None, None) => defaults.can,
        (m, s) => {
            let (dm, ds) = defaults.can.map_or((0x7F0, 0x7F1), |(a, b)| (a.raw, b.raw));
            let master = id("can_id_master", m.unwrap_or(dm))?;
            let slave = id("can_id_slave", s.unwrap_or(ds))?;
            if master == slave {
                return Err(invalid(format!(
                    "xcp.can_id_master and can_id_slave are both {master}: the master's commands and the slave's responses need two IDs"
                )));
            }
            Some((master, slave))
        }
    };
    Ok(
        (udp.is_some() || tcp.is_some() || can.is_some()).then_some(
            crate::can::node::XcpSettings {
                udp,
                tcp,
                can,
                can_configured: raw.can_id_master.is_some() || raw.can_id_slave.is_some(),
                wake_period_s: 0.0,
                control_period_s,
            },
        ),
    )
}

/// `node.tx_nodes`: an empty list would send nothing (refused; `["GHOST"]`
/// is refused against the DBC, by the node).
fn resolve_tx_nodes(
    given: Option<Vec<String>>,
    default: Vec<String>,
    invalid: &dyn Fn(String) -> ConfigError,
) -> Result<Vec<String>, ConfigError> {
    match given {
        Some(t) if t.is_empty() => Err(invalid(
            "node.tx_nodes = []: the TCU would send nothing (leave it out for [\"TCU\", \"PLANT\"])"
                .into(),
        )),
        Some(t) => Ok(t),
        None => Ok(default),
    }
}

/// The bus: `--can` over `can.interface` over `vcan0`, each refused where
/// it was given.
fn resolve_bus(
    cli: Option<&str>,
    file: Option<String>,
    invalid: &dyn Fn(String) -> ConfigError,
) -> Result<crate::bus::BusAddr, ConfigError> {
    match (cli, file) {
        (Some(cli), _) => cli.parse().map_err(|e| ConfigError::Invalid {
            path: PathBuf::from("--can"),
            message: format!("{e}"),
        }),
        (None, Some(file)) => file
            .parse()
            .map_err(|e| invalid(format!("can.interface = {file:?}: {e}"))),
        (None, None) => Ok(crate::bus::BusAddr::SocketCan("vcan0".into())),
    }
}

/// The `[substitute]` table: logical inputs and finite values.
fn resolve_substitutes(
    table: &BTreeMap<String, f64>,
    invalid: &dyn Fn(String) -> ConfigError,
) -> Result<Vec<(crate::tcu::Input, f64)>, ConfigError> {
    use crate::tcu::Input;
    table
        .iter()
        .map(|(key, &x)| {
            let input = Input::ALL.iter().find(|i| i.key() == key).ok_or_else(|| {
                let inputs: Vec<&str> = Input::ALL.iter().map(|i| i.key()).collect();
                invalid(format!(
                    "substitute.{key}: not an input of the TCU (inputs: {})",
                    inputs.join(", ")
                ))
            })?;
            if x.is_finite() {
                Ok((*input, x))
            } else {
                Err(invalid(format!("substitute.{key} = {x}: must be finite")))
            }
        })
        .collect()
}

/// The `[daemon]` table, checked: control period (ms), timer, whether the
/// plant's builds go to a worker, the scheduler's priority.
/// The `[daemon]` table, checked.
struct Scheduling {
    control_period_ms: f64,
    wake_period_ms: Option<f64>,
    timer: TimerKind,
    builds_on_worker: bool,
    realtime_priority: Option<u8>,
}

fn resolve_daemon(
    d: &RawDaemon,
    invalid: &dyn Fn(String) -> ConfigError,
) -> Result<Scheduling, ConfigError> {
    let control_period_ms = d.control_period_ms.unwrap_or(1.0);
    if !(0.1..=100.0).contains(&control_period_ms) {
        return Err(invalid(format!(
            "daemon.control_period_ms = {control_period_ms}: must be within 0.1..=100"
        )));
    }
    if let Some(w) = d.wake_period_ms {
        let steps = w / control_period_ms;
        if !(w <= 100.0 && steps.is_finite() && steps >= 1.0 - 1e-9)
            || (steps - steps.round()).abs() > 1e-6
        {
            return Err(invalid(format!(
                "daemon.wake_period_ms = {w}: must be a whole multiple of control_period_ms ({control_period_ms}) and at most 100"
            )));
        }
    }
    let timer = match d.timer.as_deref().unwrap_or("thread") {
        "thread" => TimerKind::Thread,
        "tokio" => TimerKind::Tokio,
        other => {
            return Err(invalid(format!(
                "daemon.timer = {other:?}: must be \"thread\" or \"tokio\""
            )));
        }
    };
    let builds_on_worker = match d.plant_builds.as_deref().unwrap_or("worker") {
        "worker" => true,
        "inline" => false,
        other => {
            return Err(invalid(format!(
                "daemon.plant_builds = {other:?}: must be \"worker\" or \"inline\""
            )));
        }
    };
    let realtime_priority = d.realtime_priority;
    if let Some(p) = realtime_priority.filter(|p| !(1..=99).contains(p)) {
        return Err(invalid(format!(
            "daemon.realtime_priority = {p}: must be within 1..=99"
        )));
    }
    Ok(Scheduling {
        control_period_ms,
        wake_period_ms: d.wake_period_ms,
        timer,
        builds_on_worker,
        realtime_priority,
    })
}

/// The `[node]` keys of E2E protection, checked.
fn resolve_e2e(
    n: &RawNode,
    mut e: E2eSettings,
    invalid: &dyn Fn(String) -> ConfigError,
) -> Result<E2eSettings, ConfigError> {
    if let Some(c) = &n.counter_signal {
        e.counter_signal.clone_from(c);
    }
    if let Some(c) = &n.crc_signal {
        e.crc_signal.clone_from(c);
    }
    if let Some(p) = &n.e2e_profile {
        let Some(known) = crate::e2e::catalogue::named(p) else {
            return Err(invalid(format!(
                "node.e2e_profile = {p:?}: unknown profile (known: {})",
                crate::e2e::catalogue::names().join(", ")
            )));
        };
        e.profile = known.name.to_string();
    }
    if let Some(d) = n.max_delta_counter {
        if !(1..=255).contains(&d) {
            return Err(invalid(format!(
                "node.max_delta_counter = {d}: must be within 1..=255"
            )));
        }
        e.rule.max_delta = d;
    }
    if let Some(f) = n.sync_frames {
        if f > 100 {
            return Err(invalid(format!(
                "node.sync_frames = {f}: must be within 0..=100"
            )));
        }
        e.rule.sync_frames = f;
    }
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults() {
        let s = load(None, &Overrides::default()).expect("defaults");
        assert_eq!(s.bus.to_string(), "vcan0");
        assert_eq!(s.timer, TimerKind::Thread);
        assert!((s.control_period_s - 0.001).abs() < 1e-12);
    }

    #[test]
    fn syntax_error_names_file_and_line() {
        let e = parse(
            Path::new("c.toml"),
            "[can]\ninterface = \"vcan1\"\n\n[node]\nmax_delta_counter = x\n",
        )
        .expect_err("bad");
        assert!(e.to_string().starts_with("c.toml:5: "), "{e}");
        let e =
            parse(Path::new("c.toml"), "[daemon]\ntimr = \"tokio\"\n").expect_err("unknown field");
        assert!(
            e.to_string().starts_with("c.toml:2: ") && e.to_string().contains("timr"),
            "{e}"
        );
    }

    #[test]
    fn invalid_values_name_the_field() {
        let raw = parse(Path::new("c.toml"), "[daemon]\ntimer = \"fast\"\n").expect("parses");
        let e = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect_err("bad timer");
        assert!(e.to_string().contains("daemon.timer"), "{e}");
        let raw = parse(Path::new("c.toml"), "[node]\ntimeout_cycles = 0.5\n").expect("parses");
        assert!(resolve(raw, Path::new("c.toml"), &Overrides::default()).is_err());
        for (body, field) in [
            (
                "[daemon]\nrealtime_priority = 0\n",
                "daemon.realtime_priority",
            ),
            (
                "[daemon]\nplant_builds = \"later\"\n",
                "daemon.plant_builds",
            ),
            ("[daemon]\nwake_period_ms = 2.5\n", "daemon.wake_period_ms"),
            (
                "[daemon]\ncontrol_period_ms = 2\nwake_period_ms = 1\n",
                "daemon.wake_period_ms",
            ),
            (
                "[substitute]\ngear_actual = 1.0\n",
                "substitute.gear_actual",
            ),
        ] {
            let raw = parse(Path::new("c.toml"), body).expect("parses");
            let e = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect_err(body);
            assert!(e.to_string().contains(field), "{e}");
        }
    }

    #[test]
    fn substitutes_are_inputs_with_values() {
        use crate::tcu::Input;
        let raw = parse(
            Path::new("c.toml"),
            "[substitute]\nengine_torque_max_nm = 200.0\nbrake_pressed = 1\n",
        )
        .expect("parses");
        let s = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect("ok");
        assert_eq!(
            s.node.substitutes,
            [
                (Input::BrakePressed, 1.0),
                (Input::EngineTorqueMaxNm, 200.0)
            ]
        );
    }

    #[test]
    fn the_daemons_timing_settings() {
        let s = load(None, &Overrides::default()).expect("defaults");
        assert!(s.builds_on_worker && !s.warm_up && s.realtime_priority.is_none());
        assert_eq!(s.wake_period_s, None, "chosen from the transmit cycles");
        let raw = parse(
            Path::new("c.toml"),
            "[daemon]\nrealtime_priority = 50\nplant_builds = \"inline\"\nwarm_up = true\nwake_period_ms = 5\n",
        )
        .expect("parses");
        let s = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect("ok");
        assert_eq!(s.realtime_priority, Some(50));
        assert!(s.wake_period_s.is_some_and(|w| (w - 0.005).abs() < 1e-12));
        assert!(!s.builds_on_worker && s.warm_up);
    }

    #[test]
    fn plant_integrator_is_configurable_and_checked() {
        let raw = parse(
            Path::new("c.toml"),
            "[solver]\nintegrator = \"substep\"\nevent_step_rad = 2.0\nquiet_periods = false\n",
        )
        .expect("parses");
        let s = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect("ok");
        assert_eq!(
            s.node.core.solver.integrator,
            crate::solver::Integrator::Substep
        );
        assert!((s.node.core.solver.event_step_rad - 2.0).abs() < 1e-12);
        assert!(!s.node.core.solver.quiet_periods);
        assert!(SolverParams::default().quiet_periods);
        let e = parse(Path::new("c.toml"), "[solver]\nintegrator = \"rk4\"\n")
            .expect_err("unknown integrator");
        assert!(e.to_string().starts_with("c.toml:2: "), "{e}");
        let raw = parse(Path::new("c.toml"), "[solver]\nevent_step_rad = 9.0\n").expect("parses");
        let e = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect_err("too long");
        assert!(e.to_string().contains("solver.event_step_rad"), "{e}");
        // The solver's settings are not the plant's physics.
        let e = parse(Path::new("c.toml"), "[driveline]\nmesh_step_rad = 0.8\n")
            .expect_err("moved to [solver]");
        assert!(e.to_string().contains("mesh_step_rad"), "{e}");
        let raw = parse(Path::new("c.toml"), "[engine]\nstall_rpm = 900.0\n").expect("parses");
        let e = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect_err("above idle");
        assert!(e.to_string().contains("engine.stall_rpm"), "{e}");
    }

    #[test]
    fn command_line_overrides_file() {
        let raw = parse(Path::new("c.toml"), "[can]\ninterface = \"can1\"\n").expect("parses");
        let o = Overrides {
            interface: Some("vcan7".into()),
            dbc: None,
        };
        assert_eq!(
            resolve(raw, Path::new("c.toml"), &o)
                .expect("ok")
                .bus
                .to_string(),
            "vcan7"
        );
    }

    #[test]
    fn empty_tx_nodes_are_refused_with_the_file() {
        // Issue 25: `tx_nodes = []` was accepted silently, `["GHOST"]` refused.
        let raw = parse(Path::new("bench.toml"), "[node]\ntx_nodes = []\n").expect("parses");
        let e = resolve(raw, Path::new("bench.toml"), &Overrides::default()).expect_err("empty");
        assert!(
            e.to_string()
                .starts_with("bench.toml: node.tx_nodes = []: the TCU would send nothing"),
            "{e}"
        );
    }

    #[test]
    fn a_bus_address_is_checked_where_it_was_given() {
        let o = Overrides {
            interface: Some("tcp://bench:1/can0".into()),
            dbc: None,
        };
        let e = resolve(RawConfig::default(), Path::new("c.toml"), &o).expect_err("scheme");
        assert!(e.to_string().starts_with("--can: "), "{e}");
        assert!(e.to_string().contains("unknown scheme \"tcp\""), "{e}");
        let raw = parse(
            Path::new("bench.toml"),
            "[can]\ninterface = \"socketcand://bench/\"\n",
        )
        .expect("parses");
        let e = resolve(raw, Path::new("bench.toml"), &Overrides::default()).expect_err("channel");
        assert!(
            e.to_string().starts_with("bench.toml: can.interface"),
            "{e}"
        );
        let raw = parse(
            Path::new("c.toml"),
            "[can]\ninterface = \"socketcand://127.0.0.1:29536/vcan0\"\n",
        )
        .expect("parses");
        let s = resolve(raw, Path::new("c.toml"), &Overrides::default()).expect("ok");
        assert_eq!(s.bus.to_string(), "socketcand://127.0.0.1:29536/vcan0");
        let socket = s.diag.control_socket.expect("socket");
        assert!(
            socket.ends_with("127.0.0.1-29536-vcan0.sock"),
            "{}",
            socket.display()
        );
    }
}
