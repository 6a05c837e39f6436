//! What the daemon asks of the operating system: thread priorities,
//! signals, files written whole, and small helpers of its threads (a
//! poison-tolerant lock, a log rate limit, the monotonic clock).

use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tracing::{debug, error, info, warn};

use crate::can::{Level, Note};

pub(super) fn lock<P>(node: &Mutex<P>) -> MutexGuard<'_, P> {
    node.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

pub(super) fn log(note: &Note) {
    match note.level {
        Level::Debug => debug!("{}", note.text),
        Level::Info => info!("{}", note.text),
        Level::Warn => warn!("{}", note.text),
        Level::Error => error!("{}", note.text),
    }
}

/// Rate limit for repeated log lines: at most one per second.
pub(super) struct Throttle(pub(super) Option<Instant>);

impl Throttle {
    pub(super) fn ready(&mut self) -> bool {
        let now = Instant::now();
        if self.0.is_some_and(|t| now - t < Duration::from_secs(1)) {
            return false;
        }
        self.0 = Some(now);
        true
    }
}

/// Seconds on the monotonic clock since `origin`.
pub(super) fn since(origin: Instant) -> f64 {
    origin.elapsed().as_secs_f64()
}

/// Writes `text` to `path` so that a crash leaves the old file or the new
/// one, never a mix: a temporary file, fsync, rename, fsync of the folder.
pub fn write_atomically(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    use std::io::Write as _;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = path.with_extension("json.tmp");
    let mut f = std::fs::File::create(&tmp)?;
    f.write_all(text.as_bytes())?;
    f.sync_all()?;
    drop(f);
    std::fs::rename(&tmp, path)?;
    std::fs::File::open(dir)?.sync_all()
}

/// A folder someone else owns, or others may write, could hold a socket of
/// theirs in our name: refused.
pub(super) fn check_private_dir(dir: &std::path::Path) -> std::io::Result<()> {
    use std::os::unix::fs::MetadataExt as _;
    let m = std::fs::metadata(dir)?;
    let me = nix::unistd::getuid().as_raw();
    if m.uid() != me || m.mode() & 0o022 != 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::PermissionDenied,
            format!(
                "{} is owned by uid {} with mode {:o}: it must be ours and not writable by others",
                dir.display(),
                m.uid(),
                m.mode() & 0o7777
            ),
        ));
    }
    Ok(())
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1..=99,
/// mapped by `thread-priority` onto the policy's range); a refusal (no
/// privilege) is logged and the thread keeps the normal policy.
pub(super) fn realtime(priority: u8) {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let refused = |why: &dyn std::fmt::Debug| {
        warn!(
            "scheduler thread: cannot take SCHED_FIFO priority {priority} ({why:?}); it keeps the normal policy"
        );
    };
    let value = match ThreadPriorityValue::try_from(priority) {
        Ok(v) => v,
        Err(e) => return refused(&e),
    };
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        Ok(()) => info!("scheduler thread: SCHED_FIFO, priority {priority}"),
        Err(e) => refused(&e),
    }
}

/// Puts the calling thread under `SCHED_IDLE`: it runs when nothing else
/// wants the CPU.
pub(super) fn idle_priority() {
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    if let Ok(zero) = ThreadPriorityValue::try_from(0u8)
        && let Err(e) = set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(zero),
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
        )
    {
        debug!("build worker: cannot take SCHED_IDLE ({e:?})");
    }
}

/// The daemon's tokio runtime: one worker (the scheduler is a thread of
/// its own; the runtime serves sockets and signals).
pub(super) fn runtime() -> Result<tokio::runtime::Runtime, super::error::DaemonError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|source| super::error::DaemonError::Runtime {
            what: "tokio runtime",
            source,
        })
}

/// 32 bytes of the operating system's random source (`getrandom`).
pub(super) fn entropy() -> Result<[u8; 32], getrandom::Error> {
    let mut key = [0u8; 32];
    getrandom::fill(&mut key)?;
    Ok(key)
}

/// A fault injection command (the control socket's, the dashboard's) and
/// where its reply goes.
pub(super) type ControlRequest = (String, tokio::sync::oneshot::Sender<String>);

/// SIGINT and SIGTERM.
pub(super) type Signals = (tokio::signal::unix::Signal, tokio::signal::unix::Signal);

/// SIGINT and SIGTERM, caught from start-up on (before the daemon says it
/// is receiving): a stop during start-up is a clean stop, not a kill.
/// Must be called within the runtime.
pub(super) fn install_signals() -> Option<Signals> {
    use tokio::signal::unix::{SignalKind, signal};
    if let (Ok(int), Ok(term)) = (
        signal(SignalKind::interrupt()),
        signal(SignalKind::terminate()),
    ) {
        return Some((int, term));
    }
    error!("cannot install signal handlers; stop with SIGKILL");
    None
}

pub(super) async fn wait_for_signal(signals: Option<Signals>) {
    let Some((mut int, mut term)) = signals else {
        std::future::pending::<()>().await;
        return;
    };
    tokio::select! {
        _ = int.recv() => {}
        _ = term.recv() => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt as _;

    #[test]
    fn the_control_socket_folder_must_be_private() {
        let dir = std::env::temp_dir().join(format!("tcu-emu-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).expect("chmod");
        assert!(check_private_dir(&dir).is_ok());
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).expect("chmod");
        let e = check_private_dir(&dir).expect_err("others may write");
        assert_eq!(e.kind(), std::io::ErrorKind::PermissionDenied);
        assert!(e.to_string().contains("mode 777"), "{e}");
        std::fs::remove_dir(&dir).expect("rm");
    }

    #[test]
    fn state_is_written_whole_or_not_at_all() {
        let dir = std::env::temp_dir().join(format!("tcu-emu-state-{}", std::process::id()));
        let path = dir.join("sub/dtcs.json");
        write_atomically(&path, "{\"a\": 1}").expect("first");
        write_atomically(&path, "{\"a\": 2}").expect("second");
        assert_eq!(std::fs::read_to_string(&path).expect("read"), "{\"a\": 2}");
        assert!(
            !path.with_extension("json.tmp").exists(),
            "no temporary left"
        );
        std::fs::remove_dir_all(&dir).expect("rm");
    }
}
