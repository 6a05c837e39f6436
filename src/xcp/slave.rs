//! The XCP slave's protocol (ASAM MCD-1 XCP 1.5): command packets and the
//! time in, response, error and DAQ packets out. Pure: the transport (CAN,
//! UDP) and the clock are the daemon's.
//!
//! Supported: CONNECT, DISCONNECT, GET_STATUS, SYNCH, GET_COMM_MODE_INFO,
//! GET_ID, GET_SEED, UNLOCK, SET_MTA, UPLOAD, SHORT_UPLOAD, BUILD_CHECKSUM
//! (XCP_CRC_32), DOWNLOAD (with master block mode), DOWNLOAD_NEXT,
//! SHORT_DOWNLOAD, SET_CAL_PAGE, GET_CAL_PAGE, GET_PAG_PROCESSOR_INFO,
//! COPY_CAL_PAGE, and dynamic DAQ: FREE_DAQ, ALLOC_DAQ, ALLOC_ODT,
//! ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE,
//! GET_DAQ_LIST_MODE, START_STOP_DAQ_LIST, START_STOP_SYNCH, CLEAR_DAQ_LIST,
//! GET_DAQ_CLOCK, GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO,
//! GET_DAQ_EVENT_INFO. Anything else is `ERR_CMD_UNKNOWN`.
//!
//! Seed and key ([`key_for_seed`]): a 4-byte seed; the key is
//! `(seed XOR (0x58435000 | resource)).rotate_left(11)`, both
//! little-endian ("XCP" and the resource's bit).

use rand_chacha::ChaCha20Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};

use super::daq::Daq;
pub use super::error::ErrorCode;
use super::space::{PageCheck, REFERENCE_PAGE, Space, WORKING_PAGE};

/// Resources (CONNECT's `RESOURCE`, the protection status).
pub const RES_CAL_PAG: u8 = 0x01;
pub const RES_DAQ: u8 = 0x04;
pub const RES_STIM: u8 = 0x08;

/// Where GET_ID and GET_DAQ_EVENT_INFO leave their text for UPLOAD.
pub const TEXT_BASE: u32 = 0x8000_0000;

/// The key the slave expects for `seed` and `resource`.
#[must_use]
pub fn key_for_seed(seed: [u8; 4], resource: u8) -> [u8; 4] {
    let s = u32::from_le_bytes(seed);
    ((s ^ (0x5843_5000 | u32::from(resource))).rotate_left(11)).to_le_bytes()
}

/// An event channel (the A2L's `EVENT`).
#[derive(Clone, Debug, PartialEq)]
pub struct EventChannel {
    pub name: String,
    /// Its cycle in `unit`s; 0: sporadic.
    pub cycle: u8,
    /// XCP's time unit code: 3 = 1 us, 6 = 1 ms, 7 = 10 ms.
    pub unit: u8,
    pub priority: u8,
}

impl EventChannel {
    /// The cycle, s (0: sporadic).
    #[must_use]
    pub fn cycle_s(&self) -> f64 {
        f64::from(self.cycle) * 10f64.powi(i32::from(self.unit) - 9)
    }
}

/// What the slave is, for a transport.
#[derive(Clone, Debug, PartialEq)]
pub struct SlaveParams {
    /// Largest command/response packet, bytes (8 on classic CAN).
    pub max_cto: u8,
    /// Largest DAQ packet, bytes.
    pub max_dto: u16,
    pub events: Vec<EventChannel>,
    /// Resources locked at CONNECT until unlocked by seed and key.
    pub protected: u8,
    /// GET_ID type 1: the A2L's name without extension.
    pub a2l_name: String,
    /// GET_ID type 4: the A2L itself.
    pub a2l: String,
    /// Most ODT entries over all DAQ lists (ERR_MEMORY_OVERFLOW above).
    pub max_odt_entries: usize,
    /// The key of the seed generator (ChaCha20).
    pub seed_entropy: [u8; 32],
}

const SESSION_DAQ_RUNNING: u8 = 0x40;

/// A master block-mode DOWNLOAD under way.
#[derive(Clone, Debug)]
struct Block {
    address: u32,
    data: Vec<u8>,
    remaining: usize,
}

/// The slave's session.
pub struct Slave {
    params: SlaveParams,
    connected: bool,
    /// Locked resources.
    locked: u8,
    /// The seed sent, and for which resource.
    seed: Option<(u8, [u8; 4])>,
    rng: ChaCha20Rng,
    mta: u32,
    /// Text left by GET_ID / GET_DAQ_EVENT_INFO at [`TEXT_BASE`].
    text: Vec<u8>,
    block: Option<Block>,
    pub daq: Daq,
    /// Error packets sent, by any cause.
    pub errors: u64,
    /// The next CONNECT's packet limits (`set_packet_limits`).
    next_limits: Option<(u8, u16)>,
}

fn ok(body: &[u8]) -> Vec<u8> {
    let mut r = Vec::with_capacity(1 + body.len());
    r.push(0xFF);
    r.extend_from_slice(body);
    r
}

fn u16_at(cmd: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([cmd[at], cmd[at + 1]])
}

fn u32_at(cmd: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([cmd[at], cmd[at + 1], cmd[at + 2], cmd[at + 3]])
}

/// The DAQ timestamp of `now_s`: microseconds, wrapping at 2^32.
#[must_use]
pub fn timestamp_us(now_s: f64) -> u32 {
    ((now_s.max(0.0) * 1e6).round() as u64 & 0xFFFF_FFFF) as u32
}

/// Shortest packet of each command (its code and fixed parameters).
fn min_len(code: u8) -> usize {
    match code {
        0xFF | 0xFA | 0xF7 | 0xF5 | 0xF0 | 0xEF | 0xDD => 2,
        0xF8 | 0xEA => 3,
        0xEB | 0xE3 | 0xDF | 0xDE | 0xD7 | 0xD5 => 4,
        0xE4 | 0xD4 => 5,
        0xE2 | 0xD3 => 6,
        0xF6 | 0xF4 | 0xF3 | 0xED | 0xE1 | 0xE0 => 8,
        _ => 1,
    }
}

impl Slave {
    #[must_use]
    pub fn new(params: SlaveParams) -> Self {
        Self {
            rng: ChaCha20Rng::from_seed(params.seed_entropy),
            daq: Daq::new(params.events.len(), params.max_odt_entries),
            params,
            connected: false,
            locked: 0,
            seed: None,
            mta: 0,
            text: Vec::new(),
            block: None,
            errors: 0,
            next_limits: None,
        }
    }

    /// The packet limits of the transport the next CONNECT comes by (8
    /// on classic CAN, more on Ethernet): a successful CONNECT takes them,
    /// a session keeps its own.
    pub fn set_packet_limits(&mut self, cto: u8, dto: u16) {
        self.next_limits = Some((cto.max(8), dto.max(8)));
    }

    #[must_use]
    pub fn params(&self) -> &SlaveParams {
        &self.params
    }

    #[must_use]
    pub fn connected(&self) -> bool {
        self.connected
    }

    /// One command packet at `now_s`; the response (or error) packet, or
    /// `None` where the standard wants silence (anything but CONNECT while
    /// disconnected; a DOWNLOAD_NEXT block not yet complete). `check`
    /// decides whether a calibration page can drive the ECU.
    pub fn command(
        &mut self,
        now_s: f64,
        cmd: &[u8],
        space: &mut Space,
        check: PageCheck,
    ) -> Option<Vec<u8>> {
        let &code = cmd.first()?;
        if !self.connected && code != 0xFF {
            return None;
        }
        let r = if cmd.len() < min_len(code) || cmd.len() > usize::from(self.params.max_cto) {
            Err(ErrorCode::CmdSyntax)
        } else if self.block.is_some() && code != 0xEF {
            // Anything but the block's next packet ends it.
            self.block = None;
            Err(ErrorCode::Sequence)
        } else {
            self.dispatch(now_s, code, cmd, space, check)
        };
        match r {
            Ok(resp) => resp,
            Err(e) => {
                self.errors += 1;
                if e == ErrorCode::AccessLocked && code == 0xF7 {
                    // A wrong key ends the session (XCP: UNLOCK).
                    self.disconnect();
                }
                Some(vec![0xFE, e as u8])
            }
        }
    }

    fn disconnect(&mut self) {
        self.connected = false;
        self.daq.free();
        self.seed = None;
        self.block = None;
    }

    fn guard(&self, resource: u8) -> Result<(), ErrorCode> {
        if self.locked & resource == 0 {
            Ok(())
        } else {
            Err(ErrorCode::AccessLocked)
        }
    }

    #[allow(clippy::too_many_lines)] // one arm per command, in the standard's order
    fn dispatch(
        &mut self,
        now_s: f64,
        code: u8,
        cmd: &[u8],
        space: &mut Space,
        check: PageCheck,
    ) -> Result<Option<Vec<u8>>, ErrorCode> {
        Ok(Some(match code {
            // CONNECT: a new session, the protected resources locked.
            0xFF => {
                if cmd[1] > 1 {
                    return Err(ErrorCode::OutOfRange);
                }
                self.disconnect();
                if let Some((cto, dto)) = self.next_limits.take() {
                    self.params.max_cto = cto;
                    self.params.max_dto = dto;
                }
                self.connected = true;
                self.locked = self.params.protected;
                let dto = self.params.max_dto.to_le_bytes();
                // CAL/PAG and DAQ; Intel byte order, byte granularity,
                // GET_COMM_MODE_INFO available.
                ok(&[
                    RES_CAL_PAG | RES_DAQ,
                    0x80,
                    self.params.max_cto,
                    dto[0],
                    dto[1],
                    1,
                    1,
                ])
            }
            0xFE => {
                self.disconnect();
                ok(&[])
            }
            // GET_STATUS
            0xFD => {
                let session = if self.daq.running() {
                    SESSION_DAQ_RUNNING
                } else {
                    0
                };
                ok(&[session, self.locked, 0, 0, 0])
            }
            0xFC => return Err(ErrorCode::CmdSynch),
            // GET_COMM_MODE_INFO: master block mode, MAX_BS, MIN_ST 0,
            // no queue, driver version 1.0.
            0xFB => {
                let per = usize::from(self.params.max_cto) - 2;
                let max_bs = 255usize.div_ceil(per).min(255) as u8;
                ok(&[0, 0x01, 0, max_bs, 0, 0, 0x10])
            }
            // GET_ID: the text at TEXT_BASE for UPLOAD.
            0xFA => {
                self.text = match cmd[1] {
                    0 => format!("tcu-emu {}", env!("CARGO_PKG_VERSION")).into_bytes(),
                    1 => self.params.a2l_name.clone().into_bytes(),
                    2 => format!("{}.a2l", self.params.a2l_name).into_bytes(),
                    4 => self.params.a2l.clone().into_bytes(),
                    _ => Vec::new(),
                };
                self.mta = TEXT_BASE;
                let n = (self.text.len() as u32).to_le_bytes();
                ok(&[0, 0, 0, n[0], n[1], n[2], n[3]])
            }
            // GET_SEED (mode 0: the first part for one resource).
            0xF8 => {
                let &[_, mode, resource, ..] = cmd else {
                    return Err(ErrorCode::CmdSyntax);
                };
                if mode != 0 || !matches!(resource, RES_CAL_PAG | RES_DAQ | RES_STIM) {
                    return Err(ErrorCode::OutOfRange);
                }
                if self.locked & resource == 0 {
                    ok(&[0])
                } else {
                    let mut seed = [0u8; 4];
                    self.rng.fill_bytes(&mut seed);
                    self.seed = Some((resource, seed));
                    ok(&[4, seed[0], seed[1], seed[2], seed[3]])
                }
            }
            // UNLOCK
            0xF7 => {
                let Some((resource, seed)) = self.seed.take() else {
                    return Err(ErrorCode::Sequence);
                };
                let n = usize::from(cmd[1]);
                if n != 4 || cmd.len() < 6 {
                    return Err(ErrorCode::AccessLocked);
                }
                if cmd[2..6] != key_for_seed(seed, resource) {
                    return Err(ErrorCode::AccessLocked);
                }
                self.locked &= !resource;
                ok(&[self.locked])
            }
            // SET_MTA (extension 0 only)
            0xF6 => {
                if cmd[3] != 0 {
                    return Err(ErrorCode::OutOfRange);
                }
                self.mta = u32_at(cmd, 4);
                ok(&[])
            }
            // UPLOAD
            0xF5 => {
                let n = usize::from(cmd[1]);
                if n == 0 || n > usize::from(self.params.max_cto) - 1 {
                    return Err(ErrorCode::OutOfRange);
                }
                let r = ok(self.read(space, self.mta, n)?);
                self.mta += n as u32;
                r
            }
            // SHORT_UPLOAD
            0xF4 => {
                let n = usize::from(cmd[1]);
                if n == 0 || n > usize::from(self.params.max_cto) - 1 || cmd[3] != 0 {
                    return Err(ErrorCode::OutOfRange);
                }
                let at = u32_at(cmd, 4);
                let r = ok(self.read(space, at, n)?);
                self.mta = at + n as u32;
                r
            }
            // BUILD_CHECKSUM: XCP_CRC_32 over MTA..MTA+size.
            0xF3 => {
                let n = u32_at(cmd, 4) as usize;
                let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC)
                    .checksum(self.read(space, self.mta, n)?)
                    .to_le_bytes();
                self.mta += n as u32;
                ok(&[0x09, 0, 0, crc[0], crc[1], crc[2], crc[3]])
            }
            // DOWNLOAD (n above MAX_CTO - 2: the first of a block)
            0xF0 => {
                self.guard(RES_CAL_PAG)?;
                let n = usize::from(cmd[1]);
                let here = &cmd[2..];
                if n == 0 {
                    return Err(ErrorCode::OutOfRange);
                }
                if n <= here.len() {
                    return self.download(space, &here[..n], check).map(Some);
                }
                if here.len() < usize::from(self.params.max_cto) - 2 {
                    return Err(ErrorCode::CmdSyntax);
                }
                self.block = Some(Block {
                    address: self.mta,
                    data: here.to_vec(),
                    remaining: n - here.len(),
                });
                return Ok(None);
            }
            // DOWNLOAD_NEXT
            0xEF => {
                let Some(mut block) = self.block.take() else {
                    return Err(ErrorCode::Sequence);
                };
                let n = usize::from(cmd[1]);
                if n != block.remaining {
                    return Err(ErrorCode::Sequence);
                }
                let here = &cmd[2..];
                let take = here.len().min(n);
                block.data.extend_from_slice(&here[..take]);
                block.remaining -= take;
                if block.remaining > 0 {
                    self.block = Some(block);
                    return Ok(None);
                }
                self.mta = block.address;
                return self.download(space, &block.data, check).map(Some);
            }
            // SHORT_DOWNLOAD
            0xED => {
                self.guard(RES_CAL_PAG)?;
                let n = usize::from(cmd[1]);
                if n == 0 || cmd[3] != 0 || cmd.len() < 8 + n {
                    return Err(ErrorCode::OutOfRange);
                }
                self.mta = u32_at(cmd, 4);
                return self.download(space, &cmd[8..8 + n], check).map(Some);
            }
            // SET_CAL_PAGE
            0xEB => {
                self.guard(RES_CAL_PAG)?;
                let (mode, segment, page) = (cmd[1], cmd[2], cmd[3]);
                if mode.trailing_zeros() >= 2 || mode & !0x83 != 0 {
                    return Err(ErrorCode::ModeNotValid);
                }
                if mode & 0x80 == 0 && segment != 0 {
                    return Err(ErrorCode::SegmentNotValid);
                }
                if page > WORKING_PAGE {
                    return Err(ErrorCode::PageNotValid);
                }
                space.set_pages(
                    (mode & 0x01 != 0).then_some(page),
                    (mode & 0x02 != 0).then_some(page),
                );
                ok(&[])
            }
            // GET_CAL_PAGE
            0xEA => {
                let &[_, mode, segment, ..] = cmd else {
                    return Err(ErrorCode::CmdSyntax);
                };
                if segment != 0 {
                    return Err(ErrorCode::SegmentNotValid);
                }
                let page = match mode {
                    0x01 => space.ecu_page(),
                    0x02 => space.xcp_page(),
                    _ => return Err(ErrorCode::ModeNotValid),
                };
                ok(&[0, 0, page])
            }
            // GET_PAG_PROCESSOR_INFO: one segment, no freeze.
            0xE9 => ok(&[1, 0]),
            // COPY_CAL_PAGE
            0xE4 => {
                self.guard(RES_CAL_PAG)?;
                let &[_, s_seg, s_page, d_seg, d_page, ..] = cmd else {
                    return Err(ErrorCode::CmdSyntax);
                };
                if s_seg != 0 || d_seg != 0 {
                    return Err(ErrorCode::SegmentNotValid);
                }
                if s_page > WORKING_PAGE || d_page > WORKING_PAGE {
                    return Err(ErrorCode::PageNotValid);
                }
                if d_page == REFERENCE_PAGE {
                    return Err(ErrorCode::WriteProtected);
                }
                space.copy_page(s_page, d_page, check)?;
                ok(&[])
            }
            // GET_DAQ_CLOCK (the legacy 4-byte timestamp)
            0xDC => {
                let t = timestamp_us(now_s).to_le_bytes();
                ok(&[0, 0, 0, t[0], t[1], t[2], t[3]])
            }
            // GET_DAQ_PROCESSOR_INFO: dynamic, prescaler, timestamps;
            // absolute ODT numbers.
            0xDA => {
                let max_daq = (self.daq.max_lists() as u16).to_le_bytes();
                let events = (self.params.events.len() as u16).to_le_bytes();
                ok(&[0x13, max_daq[0], max_daq[1], events[0], events[1], 0, 0x00])
            }
            // GET_DAQ_RESOLUTION_INFO: byte granularity, 4-byte timestamps
            // of 1 us.
            0xD9 => {
                let max_entry = (usize::from(self.params.max_dto) - 1).min(255) as u8;
                ok(&[1, max_entry, 1, 0, 0x34, 1, 0])
            }
            // GET_DAQ_EVENT_INFO: the name for UPLOAD.
            0xD7 => {
                let ev = self
                    .params
                    .events
                    .get(usize::from(u16_at(cmd, 2)))
                    .ok_or(ErrorCode::OutOfRange)?;
                let r = ok(&[
                    0x44,
                    0xFF,
                    ev.name.len().min(255) as u8,
                    ev.cycle,
                    ev.unit,
                    ev.priority,
                ]);
                self.text = ev.name.clone().into_bytes();
                self.mta = TEXT_BASE;
                r
            }
            0xD6 | 0xD5 | 0xD4 | 0xD3 | 0xE3 | 0xE2 | 0xE1 | 0xE0 | 0xDF | 0xDE | 0xDD => {
                self.guard(RES_DAQ)?;
                return self
                    .daq
                    .command(code, cmd, space, self.params.max_dto)
                    .map(|r| r.map(|b| ok(&b)));
            }
            _ => return Err(ErrorCode::CmdUnknown),
        }))
    }

    fn read<'a>(&'a self, space: &'a Space, at: u32, n: usize) -> Result<&'a [u8], ErrorCode> {
        if at >= TEXT_BASE {
            let start = (at - TEXT_BASE) as usize;
            return self.text.get(start..start + n).ok_or(ErrorCode::OutOfRange);
        }
        space.read(at, n)
    }

    fn download(
        &mut self,
        space: &mut Space,
        data: &[u8],
        check: PageCheck,
    ) -> Result<Vec<u8>, ErrorCode> {
        space.write(self.mta, data, check)?;
        self.mta += data.len() as u32;
        Ok(ok(&[]))
    }

    /// Event channel `event` at `now_s`: its running DAQ lists' packets
    /// are appended to `out`.
    pub fn event(&mut self, event: usize, now_s: f64, space: &Space, out: &mut Vec<Vec<u8>>) {
        if self.connected {
            self.daq.sample(event, timestamp_us(now_s), space, out);
        }
    }
}

#[cfg(test)]
mod tests;
