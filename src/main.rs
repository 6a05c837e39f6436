//! Thin: parse the command line, resolve settings, run, exit code.
//! Exit codes: 0 success, 1 runtime failure, 2 bad input (DBC, config,
//! cycle, scenario, missing interface, usage).

use std::io::{BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Parser as _;
use tcu_emu::can::protection::{E2eSettings, Protection};
use tcu_emu::cli::{BusCommand, Cli, Command, Common, DbcCommand};
use tcu_emu::config::{self, Overrides, Settings};
use tcu_emu::daemon::{self, DaemonError};
use tcu_emu::dbc::Database;
use tcu_emu::peers::cycle::Cycle;
use tcu_emu::peers::pedals::Pedals;
use tcu_emu::peers::trace::{Trace, TraceDriver};
use tcu_emu::sim::closed_loop::ClosedLoop;
use tcu_emu::skin::{self, Skin};
use tcu_emu::{sim, tools};

/// Bad input: reported, exit code 2.
struct BadInput(String);

impl<E: std::fmt::Display> From<E> for BadInput {
    fn from(e: E) -> Self {
        Self(e.to_string())
    }
}

fn init_logging() {
    use std::io::IsTerminal as _;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

fn settings(common: &Common) -> Result<Settings, BadInput> {
    let s = config::load(
        common.config.as_deref(),
        &Overrides {
            interface: common.can.clone(),
            dbc: common.dbc.clone(),
        },
    )?;
    Ok(match &common.skin {
        Some(path) => config::with_skin(s, Skin::load(path, &skin::search_path())?),
        None => s,
    })
}

/// `run --dashboard ADDR` and `--dashboard-allow-remote` over the config's.
fn with_dashboard(
    mut s: Settings,
    listen: Option<&str>,
    allow_remote: bool,
) -> Result<Settings, BadInput> {
    let listen = listen.map_or_else(
        || {
            s.dashboard
                .as_ref()
                .map_or(String::new(), |d| d.listen.to_string())
        },
        str::to_string,
    );
    let allow = allow_remote || s.dashboard.as_ref().is_some_and(|d| d.allow_remote);
    s.dashboard = config::resolve_dashboard(&listen, allow)?;
    Ok(s)
}

/// Loads a DBC for the tools (lenient: problems are warned about, not fatal).
fn load_db(path: &Path) -> Result<Database, BadInput> {
    let db = Database::load(path)?;
    for (line, text) in db.diagnostics() {
        if line == 0 {
            eprintln!("warning: {}: {text}", path.display());
        } else {
            eprintln!("warning: {}:{line}: {text}", path.display());
        }
    }
    // A profile `run` would refuse (issue 25: it passed `dbc show` and
    // `dbc decode` silently).
    for m in &db.messages {
        if let Some(name) = m.text_attribute("E2EProfile")
            && let Err(e) = tcu_emu::can::protection::profile_named(&m.name, name)
        {
            eprintln!("warning: {}: {e}", path.display());
        }
    }
    Ok(db)
}

fn run_dbc(cmd: DbcCommand) -> anyhow::Result<Result<(), BadInput>> {
    match cmd {
        DbcCommand::Decode { file, choices } => {
            let db = match load_db(&file) {
                Ok(db) => db,
                Err(e) => return Ok(Err(e)),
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
                Err(e) => return Ok(Err(e)),
            };
            let Some(msg) = db.message_by_name(&message) else {
                return Ok(Err(BadInput(format!(
                    "{}: no message named {message}",
                    file.display()
                ))));
            };
            let idx = db
                .messages
                .iter()
                .position(|m| m.name == msg.name)
                .unwrap_or_default();
            let protection = match Protection::of(&db, idx, &E2eSettings::default()) {
                Ok(p) => p,
                Err(e) => return Ok(Err(BadInput(format!("{}: {e}", file.display())))),
            };
            match tools::encode_args(msg, &signals, !no_strict, protection.as_ref()) {
                Ok(line) => println!("{line}"),
                Err(e) => return Ok(Err(e.into())),
            }
        }
        DbcCommand::Show { file, markdown } => {
            let db = match load_db(&file) {
                Ok(db) => db,
                Err(e) => return Ok(Err(e)),
            };
            std::io::stdout().write_all(tools::show(&db, markdown).as_bytes())?;
        }
    }
    Ok(Ok(()))
}

/// `simulate --scenario`: a model rig to CSV.
fn simulate_scenario(
    scenario: &Path,
    out: &Path,
    quiet: bool,
) -> anyhow::Result<Result<(), BadInput>> {
    let sc = match std::fs::read_to_string(scenario)
        .map_err(|e| BadInput(format!("{}: {e}", scenario.display())))
        .and_then(|text| Ok(sim::scenario::parse(scenario, &text)?))
    {
        Ok(s) => s,
        Err(e) => return Ok(Err(e)),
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
    let s = sim::scenario::run(&sc, &mut w, &mut progress).context("write trace")?;
    w.flush()?;
    let wall = start.elapsed().as_secs_f64();
    if !quiet {
        eprintln!();
    }
    let pieces = if s.exact_pieces + s.fine_pieces > 0 {
        format!(
            ", {} exact pieces and {} redone by the fine method ({} configurations built)",
            s.exact_pieces, s.fine_pieces, s.configs_built
        )
    } else {
        String::new()
    };
    eprintln!(
        "{} rows, {:.4} s simulated in {wall:.3} s ({} real time), {} events{pieces}, energy residual {:.3e} J of {:.3e} J",
        s.rows,
        s.simulated_s,
        sim::scenario::realtime_factor(s.simulated_s, wall),
        s.events,
        s.energy_residual_j,
        s.energy_scale_j
    );
    if let Some(d) = s.diverged {
        anyhow::bail!("the model diverged: {d}");
    }
    Ok(Ok(()))
}

/// What drives `simulate`'s closed loop.
enum Source {
    /// A pedal script (`--drive`).
    Cycle(PathBuf),
    /// A speed trace and the driver model (`--trace`).
    Trace(PathBuf),
}

/// `simulate --drive`: the closed loop on simulated time, CSV of the
/// bus-level signals; with `repeat` > 1 the cycle again and again from
/// where it ended, a line per repeat.
fn simulate_drive(
    source: &Source,
    out: &Path,
    config: Option<&Path>,
    repeat: u32,
    shifts_csv: Option<&Path>,
) -> anyhow::Result<Result<(), BadInput>> {
    let setup = || -> Result<(Box<dyn Pedals>, ClosedLoop), BadInput> {
        let s = config::load(config, &Overrides::default())?;
        let cyc: Box<dyn Pedals> = match source {
            Source::Cycle(p) => Box::new(Cycle::load(p)?),
            Source::Trace(p) => Box::new(TraceDriver::new(Trace::load(p)?)),
        };
        let core = &s.node.core;
        let cl = ClosedLoop::new(
            &core.driveline,
            &core.solver,
            s.engine.clone(),
            core.strategy.clone(),
        )?;
        Ok((cyc, cl))
    };
    let (mut cyc, mut cl) = match setup() {
        Ok(x) => x,
        Err(e) => return Ok(Err(e)),
    };
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("create {}", out.display()))?,
    );
    let start = std::time::Instant::now();
    sim::drive::header(&cl, &mut w).context("write trace")?;
    let mut cpu = process_cpu_s();
    let mut shifts = Vec::new();
    let mut quality = String::from(sim::quality::CSV_HEADER);
    for r in 1..=repeat {
        let before = cl.transmission.solver.stats();
        let summary = sim::drive::rows(&mut cl, cyc.as_mut(), &mut w).context("write trace")?;
        if let Some(f) = &summary.fit {
            eprintln!("{}", f.line());
        }
        shifts.extend(summary.shifts());
        for q in &summary.quality.done {
            quality.push_str(&q.csv_row());
        }
        if repeat == 1 {
            for q in &summary.quality.done {
                eprintln!("shift {}", q.line());
            }
            if let Some(m) = summary.quality.engine_min_rpm {
                eprintln!("engine: lowest {m:.0} rpm while running (after the first second)");
            }
        } else {
            let now = process_cpu_s();
            let d = cl.transmission.solver.stats().since(&before);
            let (rss, peak) = memory_mib();
            eprintln!(
                "repeat {r}/{repeat}: {:.1} s simulated, CPU {:.3} ms per simulated s, {} fine pieces, {} configurations built, RSS {rss:.1} MiB (peak {peak:.1})",
                summary.simulated_s,
                (now - cpu) * 1e3 / summary.simulated_s,
                d.fine_steps,
                d.configs_built,
            );
            cpu = now;
        }
    }
    w.flush()?;
    if let Some(path) = shifts_csv {
        std::fs::write(path, quality).with_context(|| format!("write {}", path.display()))?;
    }
    eprintln!(
        "{:.1} s simulated in {:.2} s; shifts: {}",
        cl.t_s,
        start.elapsed().as_secs_f64(),
        if repeat > 1 {
            format!("{} in {repeat} repeats", shifts.len())
        } else {
            shifts.join(", ")
        }
    );
    let w = cl.transmission.solver.stats();
    eprintln!(
        "plant: {} exact pieces, {} quiet periods, {} fine pieces, {} splits, {} configurations built",
        w.exact_steps, w.quiet_steps, w.fine_steps, w.splits, w.configs_built
    );
    Ok(Ok(()))
}

/// This process's CPU time, s (0 if the clock cannot be read).
fn process_cpu_s() -> f64 {
    use nix::time::{ClockId, clock_gettime};
    clock_gettime(ClockId::CLOCK_PROCESS_CPUTIME_ID)
        .map_or(0.0, |t| t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9)
}

/// Resident memory now and at its peak, MiB (Linux's /proc; NaN elsewhere).
fn memory_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(f64::NAN, |kib| kib / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// Runs a daemon-driven peer; a start-up problem is bad input.
fn serve(r: Result<String, DaemonError>) -> anyhow::Result<Result<(), BadInput>> {
    match r {
        Ok(summary) => {
            for line in summary.lines() {
                tracing::info!("summary: {line}");
            }
            Ok(Ok(()))
        }
        Err(e @ DaemonError::Runtime { .. }) => Err(e.into()),
        Err(e) => Ok(Err(e.into())),
    }
}

/// Sends one fault injection command to a running daemon and prints its reply.
fn inject(
    socket: Option<std::path::PathBuf>,
    can: &str,
    words: &[String],
) -> anyhow::Result<Result<(), BadInput>> {
    use std::io::{BufRead as _, Write as _};
    let path = match socket {
        Some(p) => p,
        None => match can.parse::<tcu_emu::bus::BusAddr>() {
            Ok(bus) => tcu_emu::config::default_control_socket(&bus.slug()),
            Err(e) => return Ok(Err(BadInput(format!("--can: {e}")))),
        },
    };
    let mut stream = std::os::unix::net::UnixStream::connect(&path).with_context(|| {
        format!(
            "no daemon answers on {} (is `tcu-emu run --can {can}` running?)",
            path.display()
        )
    })?;
    writeln!(stream, "{}", words.join(" "))?;
    let mut reply = String::new();
    std::io::BufReader::new(stream).read_line(&mut reply)?;
    let reply = reply.trim_end();
    if let Some(e) = reply.strip_prefix("error: ") {
        return Ok(Err(BadInput(e.to_string())));
    }
    println!("{}", reply.strip_prefix("ok: ").unwrap_or(reply));
    Ok(Ok(()))
}

fn real_main() -> anyhow::Result<Result<(), BadInput>> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate {
            scenario: Some(scenario),
            out,
            quiet,
            ..
        } => simulate_scenario(&scenario, &out, quiet),
        Command::Simulate {
            drive,
            trace,
            out,
            config,
            repeat,
            shifts,
            ..
        } if drive.is_some() || trace.is_some() => simulate_drive(
            &drive.map_or_else(|| Source::Trace(trace.unwrap_or_default()), Source::Cycle),
            &out,
            config.as_deref(),
            repeat.unwrap_or(1),
            shifts.as_deref(),
        ),
        Command::Simulate { .. } => Ok(Err(BadInput("give --scenario or --drive".into()))),
        Command::Dbc { command } => run_dbc(command),
        Command::Inject {
            socket,
            can,
            command,
        } => inject(socket, &can, &command),
        Command::Bus {
            command:
                BusCommand::Serve {
                    listen,
                    allow_remote,
                    max_clients,
                    queue,
                },
        } => {
            init_logging();
            let hub = tcu_emu::bus::socketcand::hub::HubSettings {
                max_clients,
                queue: queue.max(1),
                ..Default::default()
            };
            serve(daemon::serve_hub(listen, allow_remote, hub))
        }
        Command::Run {
            common,
            dashboard,
            dashboard_allow_remote,
        } => {
            init_logging();
            match settings(&common)
                .and_then(|s| with_dashboard(s, dashboard.as_deref(), dashboard_allow_remote))
            {
                Ok(s) => serve(daemon::run(&s)),
                Err(e) => Ok(Err(e)),
            }
        }
        Command::A2l { config, skin, dbc } => a2l(&Common {
            can: None,
            dbc,
            config,
            skin,
        }),
        Command::Ecm { common } => {
            init_logging();
            match settings(&common) {
                Ok(s) => serve(daemon::build_ecm(&s).and_then(|p| daemon::run_peer(p, &s))),
                Err(e) => Ok(Err(e)),
            }
        }
        Command::Drive {
            cycle,
            trace,
            common,
        } => {
            init_logging();
            let start = || -> Result<(Settings, Box<dyn Pedals + Send>), BadInput> {
                let pedals: Box<dyn Pedals + Send> = match (&cycle, &trace) {
                    (Some(c), _) => Box::new(Cycle::load(c)?),
                    (None, Some(t)) => Box::new(TraceDriver::new(Trace::load(t)?)),
                    (None, None) => return Err(BadInput("give --cycle or --trace".into())),
                };
                Ok((settings(&common)?, pedals))
            };
            match start() {
                Ok((s, c)) => {
                    serve(daemon::build_driver(&s, c).and_then(|p| daemon::run_peer(p, &s)))
                }
                Err(e) => Ok(Err(e)),
            }
        }
    }
}

/// `tcu-emu a2l`: the A2L of these settings to stdout.
fn a2l(common: &Common) -> anyhow::Result<Result<(), BadInput>> {
    let s = match settings(common) {
        Ok(s) => s,
        Err(e) => return Ok(Err(e)),
    };
    match daemon::a2l(&s) {
        Ok(Some(text)) => {
            std::io::stdout()
                .write_all(text.as_bytes())
                .context("writing the A2L to stdout")?;
            Ok(Ok(()))
        }
        Ok(None) => Ok(Err(BadInput(format!(
            "{}: XCP is off ([xcp] udp = \"\" and can_id_master = 0): no A2L",
            s.origin.display()
        )))),
        Err(e) => Ok(Err(BadInput(e.to_string()))),
    }
}

fn main() -> ExitCode {
    match real_main() {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(BadInput(e))) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
