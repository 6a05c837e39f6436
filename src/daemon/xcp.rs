//! XCP on Ethernet (UDP): the socket's task. Each datagram holds one or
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

/// Binds `addr` and starts the task; `None` (logged) when it cannot.
pub(super) fn start(
    rt: &tokio::runtime::Runtime,
    addr: SocketAddr,
    stop: &watch::Receiver<bool>,
) -> Option<(XcpLink, tokio::task::JoinHandle<()>)> {
    let _guard = rt.enter();
    let socket = match std::net::UdpSocket::bind(addr)
        .and_then(|s| s.set_nonblocking(true).map(|()| s))
        .and_then(tokio::net::UdpSocket::from_std)
    {
        Ok(s) => s,
        Err(e) => {
            warn!("XCP on UDP is off: cannot bind {addr}: {e}");
            return None;
        }
    };
    info!(
        "XCP on UDP on {} (pyxcp: Transport.layer ETH, protocol UDP; tcu-emu a2l writes the A2L)",
        socket.local_addr().unwrap_or(addr)
    );
    let (cmd_tx, cmd_rx) = std::sync::mpsc::channel();
    let (out_tx, out_rx) = tokio::sync::mpsc::unbounded_channel();
    let task = rt.spawn(serve(socket, cmd_tx, out_rx, stop.clone()));
    Some(((cmd_rx, out_tx), task))
}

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

async fn serve(
    socket: tokio::net::UdpSocket,
    commands: std::sync::mpsc::Sender<Vec<u8>>,
    mut out: tokio::sync::mpsc::UnboundedReceiver<Vec<Vec<u8>>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut master: Option<SocketAddr> = None;
    let mut ctr: u16 = 0;
    let mut buf = vec![0u8; 65_536];
    let mut frame = Vec::with_capacity(2048);
    let mut malformed = Throttle(None);
    let mut strangers = Throttle(None);
    loop {
        tokio::select! {
            r = socket.recv_from(&mut buf) => {
                let Ok((n, from)) = r else {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                let packets = match split(&buf[..n]) {
                    Ok(p) => p,
                    Err(at) => {
                        if malformed.ready() {
                            warn!("XCP on UDP: a malformed datagram from {from} (bad LEN at byte {at}, {n} bytes): dropped");
                        }
                        continue;
                    }
                };
                for p in packets {
                    let connect = p.first() == Some(&0xFF);
                    if master.is_some_and(|m| m != from) && !connect {
                        if strangers.ready() {
                            warn!("XCP on UDP: {from} is not the connected master ({}): its command is dropped", master.map_or_else(String::new, |m| m.to_string()));
                        }
                        continue;
                    }
                    if connect && master != Some(from) {
                        info!("XCP on UDP: master {from} connects");
                        master = Some(from);
                    }
                    if commands.send(p.to_vec()).is_err() {
                        return;
                    }
                }
            }
            Some(batch) = out.recv() => {
                let Some(to) = master else { continue };
                for p in batch {
                    frame.clear();
                    frame.extend_from_slice(&(p.len() as u16).to_le_bytes());
                    frame.extend_from_slice(&ctr.to_le_bytes());
                    frame.extend_from_slice(&p);
                    ctr = ctr.wrapping_add(1);
                    // A full socket buffer drops the packet (UDP): the
                    // master sees the gap in CTR.
                    let _ = socket.try_send_to(&frame, to);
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
}
