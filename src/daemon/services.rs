//! What the daemon serves beside the bus: the fault injection socket, UDS
//! over the kernel's ISO-TP, and the DTC memory's state file (read at
//! start, written by a thread of its own). Each reaches the scheduler
//! through a channel ([`Links`]); none of their work runs in the tick.

use std::time::Duration;

use tokio::sync::watch;
use tracing::{info, warn};

use super::os::{Throttle, check_private_dir, write_atomically};
use crate::bus::BusAddr;
use crate::bus::isotp::IsoTpSocket;
use crate::can::Peer;
use crate::diag::uds::Addressing;

/// What the daemon serves beside the bus: UDS over ISO-TP and the state file.
#[derive(Clone, Debug, Default)]
pub struct Services {
    /// Physical request, physical response, functional request IDs.
    pub uds_ids: Option<(u32, u32, u32)>,
    pub state_file: Option<std::path::PathBuf>,
    /// The fault injection socket.
    pub control_socket: Option<std::path::PathBuf>,
    /// The peer's steps per scheduler wake-up (0 and 1: one).
    pub steps_per_wake: u32,
    /// XCP on Ethernet: UDP and TCP.
    pub xcp_eth: (Option<std::net::SocketAddr>, Option<std::net::SocketAddr>),
    /// The dashboard.
    pub dashboard: Option<super::dashboard::DashboardPlan>,
}

/// What the dashboard is started with besides its plan: the peer's
/// signals, the driver tool its controls start, the write token.
pub(super) type DashboardParts = (
    std::sync::Arc<Vec<crate::dashboard::Signal>>,
    super::dashboard::DriverSlot,
    String,
);

pub(super) use super::os::ControlRequest;

/// The scheduler's ends of the services' channels.
#[derive(Default)]
pub(super) struct Links {
    /// Diagnostic requests in, responses out.
    pub(super) uds: Option<UdsLink>,
    /// State to write.
    pub(super) state: Option<std::sync::mpsc::Sender<String>>,
    /// Fault injection commands.
    pub(super) control: Option<std::sync::mpsc::Receiver<ControlRequest>>,
    /// XCP on UDP: commands in, packets out.
    pub(super) xcp: Option<super::xcp::XcpLink>,
    /// The dashboard's snapshots.
    pub(super) dashboard: Option<super::dashboard::DashLink>,
}

/// Diagnostic requests in, responses out.
pub(super) type UdsLink = (
    std::sync::mpsc::Receiver<(Addressing, Vec<u8>)>,
    tokio::sync::mpsc::UnboundedSender<Vec<u8>>,
);

/// Requests taken per tick, at most.
pub(super) const DIAG_REQUESTS_PER_TICK: usize = 4;

/// The services running: the scheduler's links, and what to wait for at
/// shutdown.
pub(super) struct Running {
    pub(super) links: Links,
    pub(super) writer: Option<std::thread::JoinHandle<()>>,
    pub(super) tasks: Vec<tokio::task::JoinHandle<()>>,
}

/// Starts every service `services` asks for; one that cannot start is
/// logged and left off (the bus side runs without it).
pub(super) fn start(
    rt: &tokio::runtime::Runtime,
    services: &Services,
    bus: &BusAddr,
    stop: &watch::Receiver<bool>,
    dashboard: Option<DashboardParts>,
) -> Running {
    let _guard = rt.enter();
    let mut links = Links::default();
    let mut writer = None;
    let mut tasks = Vec::new();
    if let Some(path) = services.state_file.clone() {
        match spawn_state_writer(path) {
            Ok((tx, handle)) => {
                links.state = Some(tx);
                writer = Some(handle);
            }
            Err(e) => warn!("cannot start the state writer: {e}; DTCs are not kept"),
        }
    }
    // One control channel for the socket and the dashboard: the same
    // commands, applied by the same code.
    let dashboard = dashboard.filter(|_| services.dashboard.is_some());
    let control = (services.control_socket.is_some() || dashboard.is_some()).then(|| {
        let (tx, rx) = std::sync::mpsc::channel();
        links.control = Some(rx);
        tx
    });
    if let (Some(plan), Some((signals, driver, token))) = (&services.dashboard, dashboard)
        && let Some((link, task)) = super::dashboard::start(
            rt,
            plan.clone(),
            (signals, driver),
            control.clone(),
            (token, stop),
        )
    {
        links.dashboard = Some(link);
        tasks.push(task);
    }
    if let (Some(path), Some(tx)) = (&services.control_socket, control) {
        match bind_control(path) {
            Ok(listener) => {
                info!("fault injection on {} (tcu-emu inject)", path.display());
                tasks.push(rt.spawn(control_loop(listener, tx, stop.clone())));
            }
            Err(e) => warn!(
                "no fault injection: cannot listen on {}: {e}",
                path.display()
            ),
        }
    }
    if let Some((link, task)) = super::xcp::start(rt, services.xcp_eth, stop) {
        links.xcp = Some(link);
        tasks.push(task);
    }
    if let Some(ids) = services.uds_ids {
        if let Some(iface) = bus.kernel_interface() {
            if let Some((link, task)) = start_uds(rt, iface, ids, stop) {
                links.uds = Some(link);
                tasks.push(task);
            }
        } else {
            warn!(
                "UDS is off on {bus}: the daemon's ISO-TP is the kernel's, which needs a kernel CAN interface (run on vcan0 or can0 for UDS)"
            );
        }
    }
    Running {
        links,
        writer,
        tasks,
    }
}

fn start_uds(
    rt: &tokio::runtime::Runtime,
    iface: &str,
    (rx, tx, functional): (u32, u32, u32),
    stop: &watch::Receiver<bool>,
) -> Option<(UdsLink, tokio::task::JoinHandle<()>)> {
    let sockets = IsoTpSocket::open(iface, rx, tx)
        .and_then(|p| IsoTpSocket::open(iface, functional, tx).map(|f| (p, f)));
    match sockets {
        Ok(sockets) => {
            let (req_tx, req_rx) = std::sync::mpsc::channel();
            let (resp_tx, resp_rx) = tokio::sync::mpsc::unbounded_channel();
            info!(
                "UDS on {iface}: requests on 0x{rx:03X} (functional 0x{functional:03X}), responses on 0x{tx:03X}"
            );
            let task = rt.spawn(uds_loop(sockets, req_tx, resp_rx, stop.clone()));
            Some(((req_rx, resp_tx), task))
        }
        Err(e) => {
            warn!(
                "UDS is off: cannot open an ISO-TP socket on {iface}: {e} (is the kernel module loaded? sudo modprobe can-isotp)"
            );
            None
        }
    }
}

/// Reads the DTC memory; a corrupt file (not UTF-8, or not a DTC memory)
/// is kept aside as `*.json.corrupt` and replaced.
pub(super) fn restore_state<P: Peer>(peer: &mut P, path: &std::path::Path) {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            info!("no DTC memory at {}: starting empty", path.display());
            return;
        }
        Err(e) => {
            warn!(
                "cannot read the DTC memory {}: {e}; starting empty",
                path.display()
            );
            return;
        }
    };
    let why = match std::str::from_utf8(&bytes) {
        Err(e) => format!("not UTF-8: {e}"),
        Ok(text) => match peer.restore_state(text) {
            Ok(()) => {
                info!("DTC memory read from {}", path.display());
                return;
            }
            Err(e) => e.to_string(),
        },
    };
    let aside = path.with_extension("json.corrupt");
    let _ = std::fs::rename(path, &aside);
    warn!(
        "DTC memory {} is unreadable ({why}): kept as {}, starting empty",
        path.display(),
        aside.display()
    );
}

/// Opens the control socket: its folder made if missing (owner-only), a
/// stale socket replaced, the socket itself owner-only (0600).
pub(super) fn bind_control(path: &std::path::Path) -> std::io::Result<tokio::net::UnixListener> {
    use std::os::unix::fs::PermissionsExt as _;
    if let Some(dir) = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty() && !d.exists())
    {
        std::fs::create_dir_all(dir)?;
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))?;
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        check_private_dir(dir)?;
    }
    match std::os::unix::net::UnixStream::connect(path) {
        Ok(_) => {
            return Err(std::io::Error::new(
                std::io::ErrorKind::AddrInUse,
                "another daemon answers on it",
            ));
        }
        Err(_) => {
            let _ = std::fs::remove_file(path);
        }
    }
    // Bound under a temporary name, made owner-only, then renamed: the
    // socket is never seen at its path with the umask's mode.
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".{}.tmp", std::process::id()));
    let tmp = std::path::PathBuf::from(tmp);
    let _ = std::fs::remove_file(&tmp);
    let listener = tokio::net::UnixListener::bind(&tmp)?;
    let placed = std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o600))
        .and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = placed {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    Ok(listener)
}

/// Serves the control socket: each line is a command, each gets one line back.
async fn control_loop(
    listener: tokio::net::UnixListener,
    commands: std::sync::mpsc::Sender<ControlRequest>,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        let conn = tokio::select! {
            c = listener.accept() => c,
            _ = stop.changed() => return,
        };
        let Ok((stream, _)) = conn else {
            continue;
        };
        let commands = commands.clone();
        tokio::spawn(async move {
            use tokio::io::{AsyncBufReadExt as _, AsyncWriteExt as _};
            let (r, mut w) = stream.into_split();
            let mut lines = tokio::io::BufReader::new(r).lines();
            while let Ok(Some(line)) = lines.next_line().await {
                let (tx, rx) = tokio::sync::oneshot::channel();
                if commands.send((line, tx)).is_err() {
                    return;
                }
                let reply = rx
                    .await
                    .unwrap_or_else(|_| "error: the daemon is stopping".into());
                if w.write_all(format!("{reply}\n").as_bytes()).await.is_err() {
                    return;
                }
            }
        });
    }
}

/// Serves UDS: whole requests from the two ISO-TP sockets go to the
/// scheduler, its responses go out on the physical socket.
async fn uds_loop(
    (physical, functional): (IsoTpSocket, IsoTpSocket),
    requests: std::sync::mpsc::Sender<(Addressing, Vec<u8>)>,
    mut responses: tokio::sync::mpsc::UnboundedReceiver<Vec<u8>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut throttle = Throttle(None);
    loop {
        let got = tokio::select! {
            r = physical.recv() => r.map(|m| Some((Addressing::Physical, m))),
            r = functional.recv() => r.map(|m| Some((Addressing::Functional, m))),
            Some(resp) = responses.recv() => physical.send(&resp).await.map(|()| None),
            _ = stop.changed() => return,
        };
        match got {
            Ok(Some(req)) => {
                if requests.send(req).is_err() {
                    return;
                }
            }
            Ok(None) => {}
            Err(e) => {
                if throttle.ready() {
                    warn!("UDS transport: {e}; continuing");
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    }
}

/// Writes each state it is sent, atomically, on its own thread.
fn spawn_state_writer(
    path: std::path::PathBuf,
) -> std::io::Result<(std::sync::mpsc::Sender<String>, std::thread::JoinHandle<()>)> {
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let handle = std::thread::Builder::new()
        .name("tcu-state".into())
        .spawn(move || {
            while let Ok(mut text) = rx.recv() {
                // Only the latest of a burst matters.
                while let Ok(newer) = rx.try_recv() {
                    text = newer;
                }
                if let Err(e) = write_atomically(&path, &text) {
                    warn!("cannot write the DTC memory {}: {e}", path.display());
                }
            }
        })?;
    Ok((tx, handle))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt as _;

    /// A peer whose state is any text starting with `{`.
    struct Stateful(Option<String>);

    impl Peer for Stateful {
        fn rx_ids(&self) -> Vec<crate::dbc::FrameId> {
            Vec::new()
        }
        fn on_frame(&mut self, _: f64, _: &crate::bus::Frame) -> Option<crate::can::Note> {
            None
        }
        fn tick(&mut self, _: f64, _: &mut Vec<crate::bus::Frame>, _: &mut Vec<crate::can::Note>) {}
        fn summary(&self) -> String {
            String::new()
        }
        fn restore_state(&mut self, text: &str) -> Result<(), crate::diag::dtc::StoreError> {
            if !text.starts_with('{') {
                return Err(crate::diag::dtc::StoreError::Version(0));
            }
            self.0 = Some(text.to_string());
            Ok(())
        }
    }

    #[test]
    fn a_dtc_memory_that_is_not_utf8_is_kept_aside_not_overwritten() {
        // Issue 25: only the corrupt files that were valid UTF-8 were kept.
        let dir = std::env::temp_dir().join(format!("tcu-emu-corrupt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        for (name, bytes) in [
            ("latin1.json", &b"{\"dtcs\": \"\xe9\"}"[..]),
            ("text.json", &b"garbage"[..]),
        ] {
            let path = dir.join(name);
            std::fs::write(&path, bytes).expect("write");
            let mut peer = Stateful(None);
            restore_state(&mut peer, &path);
            assert!(peer.0.is_none(), "{name}: nothing restored");
            assert!(!path.exists(), "{name}: moved aside");
            assert_eq!(
                std::fs::read(path.with_extension("json.corrupt")).expect("kept"),
                bytes,
                "{name}: kept whole"
            );
        }
        let good = dir.join("good.json");
        std::fs::write(&good, "{}").expect("write");
        let mut peer = Stateful(None);
        restore_state(&mut peer, &good);
        assert_eq!(peer.0.as_deref(), Some("{}"));
        std::fs::remove_dir_all(&dir).expect("rm");
    }

    #[test]
    fn the_control_socket_appears_owner_only() {
        let dir = std::env::temp_dir().join(format!("tcu-emu-sock-{}", std::process::id()));
        let path = dir.join("run/tcu.sock");
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        let _guard = rt.enter();
        let listener = bind_control(&path).expect("bind");
        let mode = std::fs::metadata(&path)
            .expect("socket")
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
        let left: Vec<_> = std::fs::read_dir(path.parent().expect("dir"))
            .expect("list")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(
            left,
            vec![std::ffi::OsString::from("tcu.sock")],
            "no temporary left"
        );
        assert_eq!(
            bind_control(&path).expect_err("taken").kind(),
            std::io::ErrorKind::AddrInUse
        );
        drop(listener);
        std::fs::remove_dir_all(&dir).expect("rm");
    }
}
