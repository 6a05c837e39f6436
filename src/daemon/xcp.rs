//! XCP on Ethernet (UDP and TCP): the sockets' task. Each datagram holds one or
//! more messages `LEN (u16) CTR (u16) packet`, little-endian (ASAM XCP
//! on Ethernet); commands go to the scheduler, which answers them at its
//! next wake-up and hands over the DAQ packets after its steps. None of
//! this runs in the tick: the socket is this task's.
//!
//! One master at a time: the address of the last CONNECT. A datagram from
//! another address that is not a CONNECT is dropped and counted (a second
//! tool cannot steer the session it did not open).

use std::net::SocketAddr;
use std::time::Duration;

use tokio::sync::watch;
use tracing::{info, warn};

use super::os::Throttle;

/// Commands in, packets out (a wake-up's packets in one message).
pub(super) type XcpLink = (
    std::sync::mpsc::Receiver<Vec<u8>>,
    tokio::sync::mpsc::UnboundedSender<Vec<Vec<u8>>>,
);

/// The scheduler takes at most this many commands per wake-up.
pub(super) const XCP_COMMANDS_PER_TICK: usize = 16;

/// Binds the UDP and the TCP address (each optional) and starts the
/// task; `None` when neither could be bound (logged).
pub(super) fn start(
    rt: &tokio::runtime::Runtime,
    (udp, tcp): (Option<SocketAddr>, Option<SocketAddr>),
    stop: &watch::Receiver<bool>,
) -> Option<(XcpLink, tokio::task::JoinHandle<()>)> {
    let _guard = rt.enter();
    let udp = udp.and_then(|addr| {
        match std::net::UdpSocket::bind(addr)
            .and_then(|s| s.set_nonblocking(true).map(|()| s))
            .and_then(tokio::net::UdpSocket::from_std)
        {
            Ok(s) => {
                info!(
                    "XCP on UDP on {} (pyxcp: Transport.layer ETH, protocol UDP; tcu-emu a2l writes the A2L)",
                    s.local_addr().unwrap_or(addr)
                );
                Some(s)
            }
            Err(e) => {
                warn!("XCP on UDP is off: cannot bind {addr}: {e}");
                None
            }
        }
    });
    let tcp = tcp.and_then(|addr| {
        match std::net::TcpListener::bind(addr)
            .and_then(|s| s.set_nonblocking(true).map(|()| s))
            .and_then(tokio::net::TcpListener::from_std)
        {
            Ok(s) => {
                info!("XCP on TCP on {}", s.local_addr().unwrap_or(addr));
                Some(s)
            }
            Err(e) => {
                warn!("XCP on TCP is off: cannot bind {addr}: {e}");
                None
            }
        }
    });
    if udp.is_none() && tcp.is_none() {
        return None;
    }
    let (cmd_tx, cmd_rx) = std::sync::mpsc::channel();
    let (out_tx, out_rx) = tokio::sync::mpsc::unbounded_channel();
    let task = rt.spawn(serve(udp, tcp, cmd_tx, out_rx, stop.clone()));
    Some(((cmd_rx, out_tx), task))
}

/// Bytes waiting for a TCP master that does not read are capped: DAQ
/// packets past this are dropped (the master sees the gap in CTR).
const TCP_BACKLOG_BYTES: usize = 1 << 20;

/// The messages of one datagram; `Err` with the offset of the first
/// malformed one (the rest is dropped).
pub(super) fn split(datagram: &[u8]) -> Result<Vec<&[u8]>, usize> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < datagram.len() {
        let Some(head) = datagram.get(at..at + 4) else {
            return Err(at);
        };
        let len = usize::from(u16::from_le_bytes([head[0], head[1]]));
        let Some(packet) = datagram.get(at + 4..at + 4 + len).filter(|p| !p.is_empty()) else {
            return Err(at);
        };
        out.push(packet);
        at += 4 + len;
    }
    Ok(out)
}

/// Who the session's master is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Master {
    Udp(SocketAddr),
    Tcp(SocketAddr),
}

/// The TCP master's connection: its stream, what came in, what waits to go.
struct Conn {
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    input: Vec<u8>,
    output: Vec<u8>,
}

async fn recv_udp(
    s: Option<&tokio::net::UdpSocket>,
    buf: &mut [u8],
) -> std::io::Result<(usize, SocketAddr)> {
    match s {
        Some(s) => s.recv_from(buf).await,
        None => std::future::pending().await,
    }
}

async fn accept(
    l: Option<&tokio::net::TcpListener>,
) -> std::io::Result<(tokio::net::TcpStream, SocketAddr)> {
    match l {
        Some(l) => l.accept().await,
        None => std::future::pending().await,
    }
}

async fn readable(c: Option<&Conn>, want_write: bool) -> (bool, bool) {
    match c {
        Some(c) if want_write => tokio::select! {
            r = c.stream.readable() => (r.is_ok(), false),
            w = c.stream.writable() => (false, w.is_ok()),
        },
        Some(c) => (c.stream.readable().await.is_ok(), false),
        None => std::future::pending().await,
    }
}

/// The whole messages at the start of a TCP stream's bytes, how many bytes
/// they took, and whether a message of length 0 (malformed) stopped it; a
/// partial message waits for the rest.
fn messages(input: &[u8]) -> (Vec<&[u8]>, usize, bool) {
    let mut used = 0;
    let mut out = Vec::new();
    while let Some(head) = input.get(used..used + 4) {
        let len = usize::from(u16::from_le_bytes([head[0], head[1]]));
        if len == 0 {
            return (out, used, true);
        }
        let Some(p) = input.get(used + 4..used + 4 + len) else {
            break;
        };
        out.push(p);
        used += 4 + len;
    }
    (out, used, false)
}

/// One message `LEN CTR packet` into `frame`.
fn frame_into(frame: &mut Vec<u8>, ctr: &mut u16, p: &[u8]) {
    frame.extend_from_slice(&(p.len() as u16).to_le_bytes());
    frame.extend_from_slice(&ctr.to_le_bytes());
    frame.extend_from_slice(p);
    *ctr = ctr.wrapping_add(1);
}

/// Hands a master's packets to the scheduler; `false` once it is gone.
fn forward(
    packets: Vec<&[u8]>,
    from: Master,
    master: &mut Option<Master>,
    commands: &std::sync::mpsc::Sender<Vec<u8>>,
    strangers: &mut Throttle,
) -> bool {
    for p in packets {
        let connect = p.first() == Some(&0xFF);
        if master.is_some_and(|m| m != from) && !connect {
            if strangers.ready() {
                warn!(
                    "XCP: {from:?} is not the connected master ({}): its command is dropped",
                    master.map_or_else(String::new, |m| format!("{m:?}"))
                );
            }
            continue;
        }
        if connect && *master != Some(from) {
            info!("XCP: master {from:?} connects");
            *master = Some(from);
        }
        if commands.send(p.to_vec()).is_err() {
            return false;
        }
    }
    true
}

#[allow(clippy::too_many_lines)] // one select over both transports
async fn serve(
    udp: Option<tokio::net::UdpSocket>,
    tcp: Option<tokio::net::TcpListener>,
    commands: std::sync::mpsc::Sender<Vec<u8>>,
    mut out: tokio::sync::mpsc::UnboundedReceiver<Vec<Vec<u8>>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut master: Option<Master> = None;
    let mut conn: Option<Conn> = None;
    let mut ctr: u16 = 0;
    let mut buf = vec![0u8; 65_536];
    let mut frame = Vec::with_capacity(2048);
    let mut malformed = Throttle(None);
    let mut strangers = Throttle(None);
    let mut dropped = 0u64;
    loop {
        let want_write = conn.as_ref().is_some_and(|c| !c.output.is_empty());
        tokio::select! {
            r = recv_udp(udp.as_ref(), &mut buf) => {
                let Ok((n, from)) = r else {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                match split(&buf[..n]) {
                    Ok(p) => {
                        if !forward(p, Master::Udp(from), &mut master, &commands, &mut strangers) {
                            return;
                        }
                    }
                    Err(at) => {
                        if malformed.ready() {
                            warn!("XCP on UDP: a malformed datagram from {from} (bad LEN at byte {at}, {n} bytes): dropped");
                        }
                    }
                }
            }
            r = accept(tcp.as_ref()) => {
                let Ok((stream, peer)) = r else {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                if let Some(old) = &conn {
                    info!("XCP on TCP: {peer} connects; {} is closed", old.peer);
                }
                if matches!(master, Some(Master::Tcp(_))) {
                    master = None;
                }
                let _ = stream.set_nodelay(true);
                conn = Some(Conn { stream, peer, input: Vec::new(), output: Vec::new() });
            }
            (read, write) = readable(conn.as_ref(), want_write) => {
                let Some(c) = conn.as_mut() else { continue };
                if write {
                    match c.stream.try_write(&c.output) {
                        Ok(n) => { c.output.drain(..n); }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                        Err(_) => { conn = None; }
                    }
                    continue;
                }
                if !read {
                    conn = None;
                    continue;
                }
                match c.stream.try_read(&mut buf) {
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                    Ok(0) | Err(_) => {
                        info!("XCP on TCP: {} closed the connection", c.peer);
                        if master == Some(Master::Tcp(c.peer)) {
                            master = None;
                        }
                        conn = None;
                    }
                    Ok(n) => {
                        c.input.extend_from_slice(&buf[..n]);
                        let from = Master::Tcp(c.peer);
                        let (packets, used, bad) = messages(&c.input);
                        let packets: Vec<Vec<u8>> = packets.into_iter().map(<[u8]>::to_vec).collect();
                        c.input.drain(..used);
                        if !forward(packets.iter().map(Vec::as_slice).collect(), from, &mut master, &commands, &mut strangers) {
                            return;
                        }
                        if bad {
                            warn!("XCP on TCP: a message of length 0 from {}: the connection is closed", c.peer);
                            if master == Some(from) {
                                master = None;
                            }
                            conn = None;
                        }
                    }
                }
            }
            Some(batch) = out.recv() => {
                match master {
                    Some(Master::Udp(to)) => {
                        if let Some(s) = &udp {
                            for p in batch {
                                frame.clear();
                                frame_into(&mut frame, &mut ctr, &p);
                                // A full socket buffer drops the packet (UDP):
                                // the master sees the gap in CTR.
                                let _ = s.try_send_to(&frame, to);
                            }
                        }
                    }
                    Some(Master::Tcp(peer)) => {
                        if let Some(c) = conn.as_mut().filter(|c| c.peer == peer) {
                            for p in batch {
                                if c.output.len() + p.len() + 4 > TCP_BACKLOG_BYTES {
                                    dropped += 1;
                                    if malformed.ready() {
                                        warn!("XCP on TCP: {peer} does not read: {dropped} packets dropped so far");
                                    }
                                    ctr = ctr.wrapping_add(1);
                                    continue;
                                }
                                frame_into(&mut c.output, &mut ctr, &p);
                            }
                            match c.stream.try_write(&c.output) {
                                Ok(n) => { c.output.drain(..n); }
                                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                                Err(_) => { conn = None; }
                            }
                        }
                    }
                    None => {}
                }
            }
            _ = stop.changed() => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_datagram_splits_into_its_messages() {
        let d = [1, 0, 0, 0, 0xFF, 2, 0, 1, 0, 0xF5, 4];
        assert_eq!(split(&d), Ok(vec![&[0xFF][..], &[0xF5, 4][..]]));
        assert_eq!(split(&[5, 0, 0, 0, 1]), Err(0), "LEN past the end");
        assert_eq!(split(&[0, 0, 0, 0]), Err(0), "an empty packet");
        assert_eq!(split(&[1, 0, 0, 0, 0xFF, 9]), Err(5), "a stray byte");
    }

    #[test]
    fn a_tcp_stream_gives_its_whole_messages_and_keeps_a_partial_one() {
        let s = [1, 0, 0, 0, 0xFF, 2, 0, 1, 0, 0xF5];
        assert_eq!(messages(&s), (vec![&[0xFF][..]], 5, false));
        assert_eq!(messages(&[0, 0, 0, 0, 1]), (vec![], 0, true), "LEN 0");
        assert_eq!(messages(&[1, 0]), (vec![], 0, false), "half a header");
    }
}
