//! The kernel's ISO-TP transport (`CAN_ISOTP`, module `can-isotp`): one
//! socket per address pair carries whole diagnostic messages (up to 4095
//! bytes); the kernel does the segmentation and the flow control. Opened
//! with socket2, made async with tokio's `AsyncFd`, no `unsafe`.

use std::io::{self, Read as _, Write as _};

use socket2::{Domain, Protocol, Socket, Type};
use socketcan::{CanAddr, SocketOptions, StandardId};
use tokio::io::unix::AsyncFd;

/// `SOL_CAN_ISOTP` (`SOL_CAN_BASE + CAN_ISOTP`), linux/can/isotp.h.
const SOL_CAN_ISOTP: i32 = 100 + socketcan::socket::CAN_ISOTP;
/// `CAN_ISOTP_OPTS`: struct `can_isotp_options`.
const CAN_ISOTP_OPTS: i32 = 1;
/// `CAN_ISOTP_TX_PADDING`: frames padded to 8 bytes.
const CAN_ISOTP_TX_PADDING: u32 = 0x004;
/// The padding byte.
const PAD: u8 = 0x00;

/// An ISO-TP socket bound to one receive and one transmit ID.
pub struct IsoTpSocket {
    fd: AsyncFd<Fd>,
}

/// The socket2 socket as what socketcan's option setters take.
struct Fd(Socket);

impl std::os::fd::AsRawFd for Fd {
    fn as_raw_fd(&self) -> std::os::fd::RawFd {
        self.0.as_raw_fd()
    }
}

impl SocketOptions for Fd {}

fn std_id(id: u32) -> io::Result<StandardId> {
    StandardId::new(id as u16)
        .filter(|_| id <= 0x7FF)
        .ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("bad ISO-TP ID 0x{id:X}"),
            )
        })
}

impl IsoTpSocket {
    /// Opens a socket on `iface` that receives on `rx_id` and sends on
    /// `tx_id` (standard IDs, normal addressing, frames padded with 0x00).
    /// Must be called within a tokio runtime.
    pub fn open(iface: &str, rx_id: u32, tx_id: u32) -> io::Result<Self> {
        let socket = Socket::new(
            Domain::from(libc::AF_CAN),
            Type::DGRAM,
            Some(Protocol::from(socketcan::socket::CAN_ISOTP)),
        )?;
        let fd = Fd(socket);
        // struct can_isotp_options { u32 flags; u32 frame_txtime;
        // u8 ext_address; u8 txpad_content; u8 rxpad_content; u8 rx_ext_address; }
        let mut opts = [0u8; 12];
        opts[..4].copy_from_slice(&CAN_ISOTP_TX_PADDING.to_ne_bytes());
        opts[9] = PAD;
        opts[10] = PAD;
        fd.set_socket_option_bytes(SOL_CAN_ISOTP, CAN_ISOTP_OPTS, &opts)?;
        let addr = CanAddr::from_iface_isotp(iface, std_id(rx_id)?, std_id(tx_id)?)?;
        fd.0.bind(&addr.into_sock_addr())?;
        fd.0.set_nonblocking(true)?;
        // `AsyncFd::new` is deprecated because a `T` that does not own its
        // descriptor could close it under tokio; `Fd` owns its socket for as
        // long as the `AsyncFd` lives, which is the safe case (and
        // `register`, the replacement, is `unsafe`, which this crate denies).
        #[allow(deprecated)]
        let fd = AsyncFd::new(fd)?;
        Ok(Self { fd })
    }

    /// The next whole message.
    pub async fn recv(&self) -> io::Result<Vec<u8>> {
        let mut buf = [0u8; 4096];
        loop {
            let mut guard = self.fd.readable().await?;
            match guard.try_io(|s| (&s.get_ref().0).read(&mut buf)) {
                Ok(n) => return n.map(|n| buf[..n].to_vec()),
                Err(_would_block) => {}
            }
        }
    }

    /// Sends one whole message (the kernel segments it).
    pub async fn send(&self, data: &[u8]) -> io::Result<()> {
        loop {
            let mut guard = self.fd.writable().await?;
            match guard.try_io(|s| (&s.get_ref().0).write(data)) {
                Ok(r) => return r.map(|_| ()),
                Err(_would_block) => {}
            }
        }
    }
}
