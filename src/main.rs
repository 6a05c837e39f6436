//! Thin: parse the command line, resolve settings, run, exit code.
//! Exit codes: 0 success, 1 runtime failure, 2 bad input (DBC, config,
//! missing interface, usage).

use std::io::{BufReader, Write};
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context as _;
use clap::Parser as _;
use tcu_emu::cli::{Cli, Command, DbcCommand};
use tcu_emu::config::{self, Overrides};
use tcu_emu::daemon::{self, DaemonError};
use tcu_emu::dbc::Database;
use tcu_emu::tools;

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

/// Loads a DBC for the tools (lenient: problems are warned about, not fatal).
fn load_db(path: &std::path::Path) -> Result<Database, ExitCode> {
    match Database::load(path) {
        Ok(db) => {
            for (line, text) in db.diagnostics() {
                eprintln!("warning: {}:{line}: {text}", path.display());
            }
            Ok(db)
        }
        Err(e) => {
            eprintln!("error: {e}");
            Err(ExitCode::from(2))
        }
    }
}

fn run_dbc(cmd: DbcCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DbcCommand::Decode { file, choices } => {
            let db = match load_db(&file) {
                Ok(db) => db,
                Err(code) => return Ok(code),
            };
            let stdin = std::io::stdin();
            let stdout = std::io::stdout();
            tools::decode_stream(&db, BufReader::new(stdin.lock()), stdout.lock(), choices)
                .context("decode")?;
        }
        DbcCommand::Encode {
            file,
            message,
            signals,
            no_strict,
        } => {
            let db = match load_db(&file) {
                Ok(db) => db,
                Err(code) => return Ok(code),
            };
            let Some(msg) = db.message_by_name(&message) else {
                eprintln!("error: {}: no message named {message}", file.display());
                return Ok(ExitCode::from(2));
            };
            match tools::encode_args(msg, &signals, !no_strict) {
                Ok(line) => println!("{line}"),
                Err(e) => {
                    eprintln!("error: {e}");
                    return Ok(ExitCode::from(2));
                }
            }
        }
        DbcCommand::Show { file, markdown } => {
            let db = match load_db(&file) {
                Ok(db) => db,
                Err(code) => return Ok(code),
            };
            std::io::stdout().write_all(tools::show(&db, markdown).as_bytes())?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn simulate(
    scenario: &std::path::Path,
    out: &std::path::Path,
    quiet: bool,
) -> anyhow::Result<ExitCode> {
    let text = match std::fs::read_to_string(scenario) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: {}: {e}", scenario.display());
            return Ok(ExitCode::from(2));
        }
    };
    let sc = match tcu_emu::sim::parse(scenario, &text) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    let file = std::fs::File::create(out).with_context(|| format!("create {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let start = std::time::Instant::now();
    let mut progress = |f: f64| {
        if !quiet {
            let n = (f * 40.0) as usize;
            eprint!(
                "\r[{}{}] {:5.1} %",
                "#".repeat(n),
                " ".repeat(40 - n.min(40)),
                f * 100.0
            );
        }
    };
    let s = tcu_emu::sim::run(&sc, &mut w, &mut progress).context("write trace")?;
    w.flush()?;
    let wall = start.elapsed().as_secs_f64();
    if !quiet {
        eprintln!();
    }
    eprintln!(
        "{} rows, {:.4} s simulated in {wall:.3} s ({:.0}x real time), {} events, energy residual {:.3e} J of {:.3e} J",
        s.rows,
        s.simulated_s,
        s.simulated_s / wall.max(1e-9),
        s.events,
        s.energy_residual_j,
        s.energy_scale_j
    );
    if let Some(d) = s.diverged {
        eprintln!("error: the model diverged: {d}");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs a bench peer (ECM, driver) or reports why it cannot start (exit 2).
fn start_peer<P: tcu_emu::bus::Peer>(
    peer: Result<P, String>,
    can: &str,
) -> anyhow::Result<ExitCode> {
    match peer {
        Ok(p) => peer_exit(daemon::run_peer(
            p,
            can,
            0.001,
            tcu_emu::config::TimerKind::Thread,
        )),
        Err(e) => {
            eprintln!("error: {e}");
            Ok(ExitCode::from(2))
        }
    }
}

fn peer_exit(r: Result<String, DaemonError>) -> anyhow::Result<ExitCode> {
    match r {
        Ok(summary) => {
            for line in summary.lines() {
                tracing::info!("summary: {line}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e @ DaemonError::Runtime(_)) => Err(e.into()),
        Err(e) => {
            eprintln!("error: {e}");
            Ok(ExitCode::from(2))
        }
    }
}

/// `simulate --drive`: the closed loop on simulated time, CSV of the bus-level signals.
fn simulate_drive(cycle: &std::path::Path, out: &std::path::Path) -> anyhow::Result<ExitCode> {
    use tcu_emu::closed_loop::{ClosedLoop, Cycle};
    let cyc = match std::fs::read_to_string(cycle)
        .map_err(|e| e.to_string())
        .and_then(|t| Cycle::parse(&t))
    {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {}: {e}", cycle.display());
            return Ok(ExitCode::from(2));
        }
    };
    let mut cl = ClosedLoop::new(
        &tcu_emu::model::DrivelineParams::default(),
        tcu_emu::engine::EngineParams::default(),
        tcu_emu::shift::StrategyParams::default(),
    )
    .map_err(anyhow::Error::msg)?;
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("create {}", out.display()))?,
    );
    let sync_cols =
        cl.transmission
            .plant
            .gearbox
            .params
            .gears
            .iter()
            .fold(String::new(), |mut acc, g| {
                acc.push_str(",F_");
                acc.push_str(&g.name);
                acc
            });
    writeln!(
        w,
        "t,gear_actual,gear_target,shift_phase,selector,engine_rpm,input_rpm,output_rpm,vehicle_kmh,engine_torque_nm,c_p_nm,w_oby_rpm,refused{sync_cols}"
    )?;
    let mut events = Vec::new();
    let start = std::time::Instant::now();
    let steps = (cyc.duration_s / 0.001) as usize;
    let rpm = 60.0 / (2.0 * std::f64::consts::PI);
    for k in 0..steps {
        let d = cyc.at(k as f64 * 0.001);
        let s = cl.step(&d, 0.001, &mut events);
        if k % 10 == 0 {
            write!(
                w,
                "{:.3},{},{},{},{},{:.1},{:.1},{:.1},{:.2},{:.1},{:.1},{:.1},{}",
                s.t_s,
                s.strategy.gear_actual.code(),
                s.strategy.gear_target.code(),
                s.strategy.phase as u8,
                s.strategy.selector as u8,
                s.engine_rpm,
                s.primary_rad_s * rpm,
                s.secondary_rad_s * rpm,
                s.vehicle_kmh,
                s.engine.torque_actual_nm,
                s.c_p_nm,
                s.strategy.w_oby_rad_s * rpm,
                u8::from(s.strategy.refused)
            )?;
            for f in &s.sync_torque_nm {
                write!(w, ",{f:.2}")?;
            }
            writeln!(w)?;
        }
    }
    w.flush()?;
    let shifts: Vec<String> = events
        .iter()
        .filter_map(|e| match e {
            tcu_emu::shift::StrategyEvent::ShiftDone {
                from,
                to,
                duration_s,
            } => Some(format!(
                "{}->{} {:.0} ms",
                from.code(),
                to.code(),
                duration_s * 1e3
            )),
            _ => None,
        })
        .collect();
    eprintln!(
        "{:.1} s simulated in {:.2} s; shifts: {}",
        cyc.duration_s,
        start.elapsed().as_secs_f64(),
        shifts.join(", ")
    );
    Ok(ExitCode::SUCCESS)
}

#[allow(clippy::too_many_lines)] // one arm per subcommand
fn real_main() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate {
            scenario: Some(scenario),
            out,
            quiet,
            ..
        } => simulate(&scenario, &out, quiet),
        Command::Simulate {
            drive: Some(cycle),
            out,
            ..
        } => simulate_drive(&cycle, &out),
        Command::Simulate { .. } => {
            eprintln!("error: give --scenario or --drive");
            Ok(ExitCode::from(2))
        }
        Command::Ecm { can, dbc } => {
            init_logging();
            let peer = Database::load_strict(&dbc)
                .map_err(|e| e.to_string())
                .and_then(|db| {
                    tcu_emu::peers::EcmPeer::new(
                        Arc::new(db),
                        tcu_emu::engine::EngineParams::default(),
                    )
                });
            start_peer(peer, &can)
        }
        Command::Drive { can, cycle, dbc } => {
            init_logging();
            let peer = Database::load_strict(&dbc)
                .map_err(|e| e.to_string())
                .and_then(|db| {
                    let c = std::fs::read_to_string(&cycle)
                        .map_err(|e| e.to_string())
                        .and_then(|t| tcu_emu::closed_loop::Cycle::parse(&t))
                        .map_err(|e| format!("{}: {e}", cycle.display()))?;
                    tcu_emu::peers::DriverPeer::new(Arc::new(db), c)
                });
            start_peer(peer, &can)
        }
        Command::Dbc { command } => run_dbc(command),
        Command::Run { can, dbc, config } => {
            init_logging();
            let settings = match config::load(
                config.as_deref(),
                &Overrides {
                    interface: can,
                    dbc,
                },
            ) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return Ok(ExitCode::from(2));
                }
            };
            peer_exit(daemon::run(&settings))
        }
    }
}

fn main() -> ExitCode {
    match real_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
