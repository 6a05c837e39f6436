//! A socketcand client for the daemon: one TCP connection in rawmode,
//! kept by a thread of its own, so that the scheduler never waits on the
//! network.
//!
//! - The scheduler's sends go into a bounded queue ([`QUEUE`] frames); a
//!   writer thread puts them on the connection. A send while the
//!   connection is down, or with the queue full, fails at once: the caller
//!   counts it, as a send the kernel refused.
//! - A reader thread connects (with backoff: 100 ms doubling to 2 s),
//!   greets, opens the channel, enters rawmode, then reads frames into a
//!   bounded queue that the scheduler drains without blocking. A frame
//!   that finds the queue full is dropped and counted, as the kernel's
//!   socket queue does.
//! - Closing flushes: dropping the sending half lets the writer put what
//!   is queued on the connection and end its half of it (a FIN after the
//!   last frame, at most [`CLOSE_TIMEOUT`] later), and waits for the
//!   server to close its half. A process that exits right after its last
//!   send loses no frame it counted as sent, and the server sees an orderly
//!   close, not a reset.
//! - An outage (no server at start, the server closing, a read or write
//!   error) is logged once when it starts and once when it ends, with the
//!   frames that could not be sent meanwhile; receive supervision sees the
//!   peers go missing, as on a real bus.

use std::io::{self, Read as _, Write as _};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs as _};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tracing::{info, warn};

use super::proto::{self, Message, Splitter};
use crate::bus::{Frame, FrameSink, FrameSource};
use crate::dbc::FrameId;

/// Frames waiting to be sent, and frames received and not yet taken, at most.
pub const QUEUE: usize = 4096;

/// How long a connection attempt and each answer of the handshake may take.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(2);
/// The reader's read timeout: how soon it sees the client closed.
const READ_TIMEOUT: Duration = Duration::from_millis(200);
/// How long closing waits for the queued frames to be written, and then
/// for the server to close its half.
pub const CLOSE_TIMEOUT: Duration = Duration::from_secs(1);
const BACKOFF_MIN: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

/// What the client's halves and threads share.
struct Shared {
    name: String,
    /// The connection while it is up (the writer's clone of it).
    stream: Mutex<Option<TcpStream>>,
    up: AtomicBool,
    /// The sending half is gone: its queue is being flushed, and the end of
    /// the connection that follows is the close, not an outage.
    closing: AtomicBool,
    /// Both halves are gone: the reader stops.
    closed: AtomicBool,
    /// Halves not yet dropped (2, then 1, then 0: closed).
    halves: std::sync::atomic::AtomicU8,
    /// Sends refused while down or with the queue full.
    unsent: AtomicU64,
    /// Frames received with the receive queue full.
    dropped: AtomicU64,
}

impl Shared {
    fn lock_stream(&self) -> std::sync::MutexGuard<'_, Option<TcpStream>> {
        self.stream
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Marks the connection lost (by either thread): the reader notices and
    /// reconnects.
    fn lose(&self) {
        self.up.store(false, Ordering::SeqCst);
        if let Some(s) = self.lock_stream().take() {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
    }
}

/// The sending half.
pub struct SocketcandTx {
    shared: Arc<Shared>,
    /// `None` once dropping: the writer then drains what is queued.
    queue: Option<SyncSender<Frame>>,
    writer: Option<std::thread::JoinHandle<()>>,
}

/// The receiving half: frames of the IDs asked for (`ids`, with `masks`
/// for extended IDs), as the kernel's filters would pass them.
pub struct SocketcandRx {
    shared: Arc<Shared>,
    frames: Receiver<Frame>,
}

/// The receive filter: exact 11-bit IDs, and extended IDs under a mask.
struct Filter {
    ids: Vec<FrameId>,
    masks: Option<super::super::socketcan::ExtMask>,
}

impl Filter {
    fn passes(&self, id: FrameId) -> bool {
        self.ids.iter().any(|want| {
            want.extended == id.extended
                && if id.extended {
                    let m = self.masks.map_or(0x1FFF_FFFF, |f| f(want.raw));
                    (want.raw & m) == (id.raw & m)
                } else {
                    want.raw == id.raw
                }
        })
    }
}

/// Connects to `host:port` and joins `channel`. Never fails for the
/// network: a server that is not there yet is an outage the reader thread
/// waits out. Fails only for an address that does not resolve or a thread
/// that cannot start.
pub fn connect(
    host: &str,
    port: u16,
    channel: &str,
    ids: &[FrameId],
    masks: Option<super::super::socketcan::ExtMask>,
) -> io::Result<(SocketcandTx, SocketcandRx)> {
    let addrs: Vec<SocketAddr> = (host, port).to_socket_addrs()?.collect();
    if addrs.is_empty() {
        return Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!("{host} has no address"),
        ));
    }
    let shared = Arc::new(Shared {
        name: format!("socketcand://{host}:{port}/{channel}"),
        stream: Mutex::new(None),
        up: AtomicBool::new(false),
        closing: AtomicBool::new(false),
        closed: AtomicBool::new(false),
        halves: std::sync::atomic::AtomicU8::new(2),
        unsent: AtomicU64::new(0),
        dropped: AtomicU64::new(0),
    });
    let (queue, pending) = sync_channel::<Frame>(QUEUE);
    let (deliver, frames) = sync_channel::<Frame>(QUEUE);
    let filter = Filter {
        ids: ids.to_vec(),
        masks,
    };
    {
        let shared = Arc::clone(&shared);
        let channel = channel.to_string();
        std::thread::Builder::new()
            .name("tcu-cand-rx".into())
            .spawn(move || reader(&shared, &addrs, &channel, &filter, &deliver))?;
    }
    let writer = {
        let shared = Arc::clone(&shared);
        std::thread::Builder::new()
            .name("tcu-cand-tx".into())
            .spawn(move || writer(&shared, &pending))?
    };
    Ok((
        SocketcandTx {
            shared: Arc::clone(&shared),
            queue: Some(queue),
            writer: Some(writer),
        },
        SocketcandRx { shared, frames },
    ))
}

impl FrameSink for SocketcandTx {
    fn send(&mut self, frame: &Frame) -> io::Result<()> {
        if frame.fd || frame.data.len() > 8 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "socketcand carries classic CAN only",
            ));
        }
        if !self.shared.up.load(Ordering::Relaxed) {
            self.shared.unsent.fetch_add(1, Ordering::Relaxed);
            return Err(io::Error::new(
                io::ErrorKind::NotConnected,
                format!("{} is not connected", self.shared.name),
            ));
        }
        let queued = self
            .queue
            .as_ref()
            .map_or(Err(TrySendError::Disconnected(())), |q| {
                q.try_send(frame.clone()).map_err(|e| match e {
                    TrySendError::Full(_) => TrySendError::Full(()),
                    TrySendError::Disconnected(_) => TrySendError::Disconnected(()),
                })
            });
        match queued {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(()) | TrySendError::Disconnected(())) => {
                self.shared.unsent.fetch_add(1, Ordering::Relaxed);
                Err(io::Error::new(
                    io::ErrorKind::WouldBlock,
                    format!("{}: send queue full", self.shared.name),
                ))
            }
        }
    }
}

impl Shared {
    /// One half dropped; the second closes the client.
    fn drop_half(&self) {
        if self.halves.fetch_sub(1, Ordering::SeqCst) == 1 {
            self.closed.store(true, Ordering::SeqCst);
        }
    }
}

/// Waits until `done` or `timeout`; returns whether it is done.
fn wait_until(timeout: Duration, done: impl Fn() -> bool) -> bool {
    let end = Instant::now() + timeout;
    while !done() {
        if Instant::now() >= end {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    true
}

impl Drop for SocketcandTx {
    /// Flushes: the writer sends what is queued and ends its half of the
    /// connection; then the server's close is awaited (both bounded by
    /// [`CLOSE_TIMEOUT`]).
    fn drop(&mut self) {
        self.shared.closing.store(true, Ordering::SeqCst);
        self.queue = None;
        if let Some(w) = self.writer.take() {
            if wait_until(CLOSE_TIMEOUT, || w.is_finished()) {
                let _ = w.join();
            } else {
                warn!(
                    "{}: the frames still queued could not be written within {:.1} s of closing",
                    self.shared.name,
                    CLOSE_TIMEOUT.as_secs_f64()
                );
            }
        }
        let _ = wait_until(CLOSE_TIMEOUT, || !self.shared.up.load(Ordering::SeqCst));
        self.shared.drop_half();
    }
}

impl Drop for SocketcandRx {
    fn drop(&mut self) {
        self.shared.drop_half();
    }
}

impl FrameSource for SocketcandRx {
    fn recv(&mut self) -> io::Result<Option<Frame>> {
        match self.frames.try_recv() {
            Ok(f) => Ok(Some(f)),
            Err(TryRecvError::Empty) => Err(io::ErrorKind::WouldBlock.into()),
            Err(TryRecvError::Disconnected) => Err(io::Error::new(
                io::ErrorKind::BrokenPipe,
                "the socketcand reader stopped",
            )),
        }
    }

    fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    fn dropper(&self) -> &'static str {
        "the socketcand client"
    }

    fn reopen(&mut self) -> io::Result<()> {
        // The reader thread reconnects by itself.
        Ok(())
    }
}

/// Sends the queued frames, a batch per write.
fn writer(shared: &Shared, pending: &Receiver<Frame>) {
    let mut text = String::new();
    while let Ok(first) = pending.recv() {
        text.clear();
        text.push_str(&proto::format_send(&first));
        let mut n = 1u64;
        for more in pending.try_iter().take(256) {
            text.push_str(&proto::format_send(&more));
            n += 1;
        }
        let stream = shared
            .lock_stream()
            .as_ref()
            .and_then(|s| s.try_clone().ok());
        let Some(mut stream) = stream else {
            shared.unsent.fetch_add(n, Ordering::Relaxed);
            continue;
        };
        if stream.write_all(text.as_bytes()).is_err() {
            shared.unsent.fetch_add(n, Ordering::Relaxed);
            shared.lose();
        }
    }
    // The sending half was dropped and everything queued is written: a FIN
    // after the last frame tells the server this is the end.
    if let Some(s) = shared.lock_stream().as_ref() {
        let _ = s.shutdown(std::net::Shutdown::Write);
    }
}

/// Reads the next message of the handshake.
fn expect(
    stream: &mut TcpStream,
    split: &mut Splitter,
    want: &Message,
    what: &str,
) -> io::Result<()> {
    let deadline = Instant::now() + HANDSHAKE_TIMEOUT;
    let mut buf = [0u8; 512];
    loop {
        match split.next_message() {
            Ok(Some(text)) => {
                return match proto::parse(&text) {
                    Ok(m) if &m == want => Ok(()),
                    Ok(Message::Error(e)) => Err(io::Error::other(format!("{what}: refused: {e}"))),
                    Ok(m) => Err(io::Error::other(format!("{what}: answered {m:?}"))),
                    Err(e) => Err(io::Error::other(format!("{what}: {e}"))),
                };
            }
            Ok(None) => {}
            Err(e) => return Err(io::Error::other(format!("{what}: {e}"))),
        }
        if Instant::now() > deadline {
            return Err(io::Error::new(
                io::ErrorKind::TimedOut,
                format!("{what}: no answer"),
            ));
        }
        match stream.read(&mut buf) {
            Ok(0) => return Err(io::Error::other(format!("{what}: the server closed"))),
            Ok(n) => split.push(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e),
        }
    }
}

/// Connects and joins the channel in rawmode.
fn handshake(addrs: &[SocketAddr], channel: &str) -> io::Result<(TcpStream, Splitter)> {
    let mut last = io::Error::other("no address");
    for addr in addrs {
        match TcpStream::connect_timeout(addr, HANDSHAKE_TIMEOUT) {
            Ok(mut stream) => {
                stream.set_nodelay(true)?;
                stream.set_read_timeout(Some(READ_TIMEOUT))?;
                let mut split = Splitter::default();
                expect(&mut stream, &mut split, &Message::Hi, "greeting")?;
                stream.write_all(format!("< open {channel} >").as_bytes())?;
                expect(&mut stream, &mut split, &Message::Ok, "open")?;
                stream.write_all(b"< rawmode >")?;
                expect(&mut stream, &mut split, &Message::Ok, "rawmode")?;
                return Ok((stream, split));
            }
            Err(e) => last = e,
        }
    }
    Err(last)
}

/// Connects, reads frames until the connection is lost, and again, until
/// the client is closed.
fn reader(
    shared: &Shared,
    addrs: &[SocketAddr],
    channel: &str,
    filter: &Filter,
    deliver: &SyncSender<Frame>,
) {
    let mut backoff = BACKOFF_MIN;
    let mut outage: Option<(Instant, u64)> = None;
    let mut first = true;
    while !shared.closed.load(Ordering::SeqCst) && !shared.closing.load(Ordering::SeqCst) {
        let (mut stream, mut split) = match handshake(addrs, channel) {
            Ok(c) => c,
            Err(e) => {
                if outage.is_none() {
                    warn!(
                        "{}: {} ({e}); retrying every {:.1} s at most, frames meanwhile are counted as not sent",
                        shared.name,
                        if first {
                            "cannot connect"
                        } else {
                            "connection lost"
                        },
                        BACKOFF_MAX.as_secs_f64()
                    );
                    outage = Some((Instant::now(), shared.unsent.load(Ordering::Relaxed)));
                }
                sleep_unless_closed(shared, backoff);
                backoff = (backoff * 2).min(BACKOFF_MAX);
                continue;
            }
        };
        backoff = BACKOFF_MIN;
        match stream.try_clone() {
            Ok(w) => *shared.lock_stream() = Some(w),
            Err(_) => continue,
        }
        shared.up.store(true, Ordering::SeqCst);
        if let Some((since, unsent)) = outage.take() {
            info!(
                "{}: connected again after {:.1} s; {} frames could not be sent meanwhile",
                shared.name,
                since.elapsed().as_secs_f64(),
                shared.unsent.load(Ordering::Relaxed) - unsent
            );
        } else {
            info!("{}: connected, rawmode", shared.name);
        }
        first = false;
        let why = read_frames(shared, &mut stream, &mut split, filter, deliver);
        shared.lose();
        if shared.closed.load(Ordering::SeqCst) || shared.closing.load(Ordering::SeqCst) {
            return;
        }
        warn!(
            "{}: connection lost ({why}); reconnecting, frames meanwhile are counted as not sent",
            shared.name
        );
        outage = Some((Instant::now(), shared.unsent.load(Ordering::Relaxed)));
    }
}

fn sleep_unless_closed(shared: &Shared, d: Duration) {
    let end = Instant::now() + d;
    while !shared.closed.load(Ordering::SeqCst) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20).min(d));
    }
}

/// Reads frames until the connection fails; returns why.
fn read_frames(
    shared: &Shared,
    stream: &mut TcpStream,
    split: &mut Splitter,
    filter: &Filter,
    deliver: &SyncSender<Frame>,
) -> String {
    let mut buf = [0u8; 8192];
    loop {
        loop {
            match split.next_message() {
                Ok(Some(text)) => match proto::parse(&text) {
                    Ok(Message::Frame { frame, .. }) => {
                        if filter.passes(frame.id) {
                            // A receiving half that is gone wants nothing more.
                            if let Err(TrySendError::Full(_)) = deliver.try_send(frame) {
                                shared.dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    Ok(Message::Echo | Message::Ok) => {}
                    Ok(Message::Error(e)) => warn!("{}: the server says: {e}", shared.name),
                    Ok(m) => warn!("{}: unexpected {m:?}", shared.name),
                    Err(e) => warn!("{}: {e}", shared.name),
                },
                Ok(None) => break,
                Err(e) => return e.to_string(),
            }
        }
        if shared.closed.load(Ordering::SeqCst) {
            return "closed".into();
        }
        match stream.read(&mut buf) {
            Ok(0) => return "the server closed the connection".into(),
            Ok(n) => split.push(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                if !shared.up.load(Ordering::SeqCst) {
                    return "a send failed".into();
                }
            }
            Err(e) => return e.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    /// A socketcand server of one client that floods it with frames (so
    /// that it always has unread data, which turns a careless close into a
    /// reset) and counts the `send`s it gets until the client's FIN.
    fn flooding_server() -> (u16, std::thread::JoinHandle<(usize, io::Result<()>)>) {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let port = listener.local_addr().expect("addr").port();
        let server = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().expect("accept");
            s.set_read_timeout(Some(Duration::from_secs(5)))
                .expect("timeout");
            s.write_all(b"< hi >").expect("hi");
            let mut split = Splitter::default();
            let mut buf = [0u8; 4096];
            let mut sends = 0;
            let mut answered = 0;
            let flood = "< frame 100 0.000000 01 02 03 04 05 06 07 08 >".repeat(64);
            loop {
                while let Ok(Some(text)) = split.next_message() {
                    if text.starts_with("send") {
                        sends += 1;
                    } else if answered < 2 {
                        answered += 1;
                        s.write_all(b"< ok >").expect("ok");
                    }
                }
                if answered == 2 {
                    let _ = s.write_all(flood.as_bytes());
                }
                match s.read(&mut buf) {
                    // The client's FIN: an orderly close.
                    Ok(0) => return (sends, Ok(())),
                    Ok(n) => split.push(&buf[..n]),
                    Err(e) => return (sends, Err(e)),
                }
            }
        });
        (port, server)
    }

    #[test]
    fn closing_right_after_sending_delivers_every_frame_and_closes_in_order() {
        let (port, server) = flooding_server();
        let (mut tx, rx) = connect("127.0.0.1", port, "vcan0", &[], None).expect("connect");
        assert!(
            wait_until(Duration::from_secs(5), || tx
                .shared
                .up
                .load(Ordering::SeqCst)),
            "connected"
        );
        let frame = Frame {
            id: FrameId::standard(0x1A0),
            data: vec![1, 2, 3, 4, 5, 6, 7, 8],
            fd: false,
        };
        let n = 3000;
        for _ in 0..n {
            tx.send(&frame).expect("queued");
        }
        // At once, as a process that exits after its last cycle.
        drop(rx);
        drop(tx);
        let (sends, end) = server.join().expect("server");
        assert_eq!(sends, n, "every frame counted as sent reached the server");
        assert!(end.is_ok(), "an orderly close (FIN), not {end:?}");
    }
}
