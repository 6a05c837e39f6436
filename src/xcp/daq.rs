//! Dynamic DAQ: lists of ODTs of entries, configured by the master in the
//! standard's order (FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, then
//! SET_DAQ_PTR / WRITE_DAQ and SET_DAQ_LIST_MODE), sampled at their event
//! channel. Identification by absolute ODT number (one PID byte); the
//! first ODT of a list with timestamps carries 4 bytes of microseconds.

use super::error::ErrorCode;
use super::space::Space;

/// Most DAQ lists.
/// The most DAQ lists (MAX_DAQ).
pub const MAX_LISTS: usize = 16;
/// PIDs 0..=0xFB are DAQ packets (0xFC.. are the slave's CTOs).
const MAX_ODTS: usize = 0xFC;

/// SET_DAQ_LIST_MODE's timestamp bit.
const MODE_TIMESTAMP: u8 = 0x10;
/// GET_DAQ_LIST_MODE's status bits.
const STATUS_SELECTED: u8 = 0x01;
const STATUS_RUNNING: u8 = 0x40;

#[derive(Clone, Debug, Default)]
struct Entry {
    address: u32,
    size: u8,
}

#[derive(Clone, Debug, Default)]
struct List {
    odts: Vec<Vec<Entry>>,
    mode: u8,
    event: Option<u16>,
    prescaler: u8,
    priority: u8,
    selected: bool,
    running: bool,
    /// Events since the last sample (the prescaler's count).
    count: u8,
}

/// Where the configuration stands: what may come next.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Stage {
    /// Nothing allocated (after CONNECT or FREE_DAQ): ALLOC_DAQ next.
    Empty,
    Lists,
    Odts,
    Entries,
}

/// The DAQ lists.
#[derive(Clone, Debug)]
pub struct Daq {
    lists: Vec<List>,
    stage: Stage,
    /// SET_DAQ_PTR's list, ODT and entry.
    ptr: Option<(usize, usize, usize)>,
    events: usize,
    max_entries: usize,
    /// DAQ packets made, and lists' samples skipped (none: every packet is
    /// queued; the transport counts what it could not send).
    pub packets: u64,
}

impl Daq {
    #[must_use]
    pub fn new(events: usize, max_entries: usize) -> Self {
        Self {
            lists: Vec::new(),
            stage: Stage::Empty,
            ptr: None,
            events,
            max_entries,
            packets: 0,
        }
    }

    #[must_use]
    pub fn max_lists(&self) -> usize {
        MAX_LISTS
    }

    /// Whether any list runs.
    #[must_use]
    pub fn running(&self) -> bool {
        self.lists.iter().any(|l| l.running)
    }

    /// The entries (address, size) of the running lists.
    #[must_use]
    pub fn running_entries(&self) -> Vec<(u32, u8)> {
        self.lists
            .iter()
            .filter(|l| l.running)
            .flat_map(|l| l.odts.iter().flatten().map(|e| (e.address, e.size)))
            .collect()
    }

    /// Every list stopped and freed.
    pub fn free(&mut self) {
        self.lists.clear();
        self.stage = Stage::Empty;
        self.ptr = None;
    }

    fn list(&mut self, cmd: &[u8], at: usize) -> Result<&mut List, ErrorCode> {
        let i = usize::from(u16::from_le_bytes([cmd[at], cmd[at + 1]]));
        self.lists.get_mut(i).ok_or(ErrorCode::OutOfRange)
    }

    fn first_pid(&self, list: usize) -> usize {
        self.lists[..list].iter().map(|l| l.odts.len()).sum()
    }

    /// A DAQ command (its code and packet); the response's body after the
    /// 0xFF.
    #[allow(clippy::too_many_lines)] // one arm per command
    pub fn command(
        &mut self,
        code: u8,
        cmd: &[u8],
        space: &Space,
        max_dto: u16,
    ) -> Result<Option<Vec<u8>>, ErrorCode> {
        let body = match code {
            // FREE_DAQ
            0xD6 => {
                self.free();
                vec![]
            }
            // ALLOC_DAQ
            0xD5 => {
                if self.stage != Stage::Empty {
                    return Err(ErrorCode::Sequence);
                }
                let n = usize::from(u16::from_le_bytes([cmd[2], cmd[3]]));
                if n > MAX_LISTS {
                    return Err(ErrorCode::MemoryOverflow);
                }
                self.lists = vec![List::default(); n];
                self.stage = Stage::Lists;
                vec![]
            }
            // ALLOC_ODT
            0xD4 => {
                if !matches!(self.stage, Stage::Lists | Stage::Odts) {
                    return Err(ErrorCode::Sequence);
                }
                let n = usize::from(cmd[4]);
                let total: usize = self.lists.iter().map(|l| l.odts.len()).sum();
                let list = self.list(cmd, 2)?;
                if !list.odts.is_empty() {
                    return Err(ErrorCode::Sequence);
                }
                if total + n > MAX_ODTS {
                    return Err(ErrorCode::MemoryOverflow);
                }
                list.odts = vec![Vec::new(); n];
                self.stage = Stage::Odts;
                vec![]
            }
            // ALLOC_ODT_ENTRY
            0xD3 => {
                if !matches!(self.stage, Stage::Odts | Stage::Entries) {
                    return Err(ErrorCode::Sequence);
                }
                let (odt, n) = (usize::from(cmd[4]), usize::from(cmd[5]));
                let total: usize = self.lists.iter().flat_map(|l| &l.odts).map(Vec::len).sum();
                let max = self.max_entries;
                let list = self.list(cmd, 2)?;
                let entries = list.odts.get_mut(odt).ok_or(ErrorCode::OutOfRange)?;
                if !entries.is_empty() {
                    return Err(ErrorCode::Sequence);
                }
                if total + n > max {
                    return Err(ErrorCode::MemoryOverflow);
                }
                *entries = vec![Entry::default(); n];
                self.stage = Stage::Entries;
                vec![]
            }
            // SET_DAQ_PTR
            0xE2 => {
                let (odt, entry) = (usize::from(cmd[4]), usize::from(cmd[5]));
                let i = usize::from(u16::from_le_bytes([cmd[2], cmd[3]]));
                let list = self.list(cmd, 2)?;
                if list.running {
                    return Err(ErrorCode::DaqActive);
                }
                let entries = list.odts.get(odt).ok_or(ErrorCode::OutOfRange)?;
                if entry >= entries.len() {
                    return Err(ErrorCode::OutOfRange);
                }
                self.ptr = Some((i, odt, entry));
                vec![]
            }
            // WRITE_DAQ (no bit offset; extension 0)
            0xE1 => {
                let Some((l, o, e)) = self.ptr else {
                    return Err(ErrorCode::Sequence);
                };
                let (bit, size, ext) = (cmd[1], cmd[2], cmd[3]);
                let address = u32::from_le_bytes([cmd[4], cmd[5], cmd[6], cmd[7]]);
                let max_entry = (usize::from(max_dto) - 1).min(255);
                if bit != 0xFF || ext != 0 || size == 0 || usize::from(size) > max_entry {
                    return Err(ErrorCode::OutOfRange);
                }
                space.read(address, usize::from(size))?;
                let slot = self.lists[l].odts[o]
                    .get_mut(e)
                    .ok_or(ErrorCode::OutOfRange)?;
                *slot = Entry { address, size };
                // The pointer moves on; past the ODT's last entry it is
                // gone until the next SET_DAQ_PTR.
                self.ptr = (e + 1 < self.lists[l].odts[o].len()).then_some((l, o, e + 1));
                vec![]
            }
            // SET_DAQ_LIST_MODE: timestamps only (no STIM, no PID_OFF).
            0xE0 => {
                let mode = cmd[1];
                let event = u16::from_le_bytes([cmd[4], cmd[5]]);
                let (prescaler, priority) = (cmd[6], cmd[7]);
                if mode & !MODE_TIMESTAMP != 0 {
                    return Err(ErrorCode::ModeNotValid);
                }
                if usize::from(event) >= self.events || prescaler == 0 {
                    return Err(ErrorCode::OutOfRange);
                }
                let list = self.list(cmd, 2)?;
                if list.running {
                    return Err(ErrorCode::DaqActive);
                }
                list.mode = mode;
                list.event = Some(event);
                list.prescaler = prescaler;
                list.priority = priority;
                vec![]
            }
            // GET_DAQ_LIST_MODE
            0xDF => {
                let list = self.list(cmd, 2)?;
                let status = list.mode
                    | if list.selected { STATUS_SELECTED } else { 0 }
                    | if list.running { STATUS_RUNNING } else { 0 };
                let ev = list.event.unwrap_or(0).to_le_bytes();
                vec![status, 0, 0, ev[0], ev[1], list.prescaler, list.priority]
            }
            // START_STOP_DAQ_LIST: 0 stop, 1 start, 2 select.
            0xDE => {
                let mode = cmd[1];
                if mode > 2 {
                    return Err(ErrorCode::ModeNotValid);
                }
                let i = usize::from(u16::from_le_bytes([cmd[2], cmd[3]]));
                let first = self.first_pid(i.min(self.lists.len()));
                let list = self.list(cmd, 2)?;
                if mode > 0 {
                    check_list(list, max_dto)?;
                }
                match mode {
                    0 => list.running = false,
                    1 => {
                        list.running = true;
                        list.count = 0;
                    }
                    _ => list.selected = true,
                }
                vec![first as u8]
            }
            // START_STOP_SYNCH: 0 stop all, 1 start selected, 2 stop selected.
            0xDD => {
                match cmd[1] {
                    0 => self.lists.iter_mut().for_each(|l| l.running = false),
                    m @ (1 | 2) => {
                        for l in self.lists.iter_mut().filter(|l| l.selected) {
                            l.running = m == 1;
                            l.count = 0;
                            l.selected = false;
                        }
                    }
                    _ => return Err(ErrorCode::ModeNotValid),
                }
                vec![]
            }
            // CLEAR_DAQ_LIST
            0xE3 => {
                let list = self.list(cmd, 2)?;
                list.running = false;
                list.selected = false;
                for odt in &mut list.odts {
                    for e in odt.iter_mut() {
                        *e = Entry::default();
                    }
                }
                vec![]
            }
            _ => return Err(ErrorCode::CmdUnknown),
        };
        Ok(Some(body))
    }

    /// The packets of event `event`'s running lists at `ts_us`, appended
    /// to `out`.
    pub fn sample(&mut self, event: usize, ts_us: u32, space: &Space, out: &mut Vec<Vec<u8>>) {
        let mut pid = 0usize;
        for list in &mut self.lists {
            let first = pid;
            pid += list.odts.len();
            if !list.running || list.event.map(usize::from) != Some(event) {
                continue;
            }
            list.count += 1;
            if list.count < list.prescaler {
                continue;
            }
            list.count = 0;
            for (k, odt) in list.odts.iter().enumerate() {
                let mut p = Vec::with_capacity(64);
                p.push((first + k) as u8);
                if k == 0 && list.mode & MODE_TIMESTAMP != 0 {
                    p.extend_from_slice(&ts_us.to_le_bytes());
                }
                for e in odt {
                    // Checked at WRITE_DAQ: the layout does not change
                    // while the slave runs.
                    if let Ok(b) = space.read(e.address, usize::from(e.size)) {
                        p.extend_from_slice(b);
                    }
                }
                out.push(p);
                self.packets += 1;
            }
        }
    }
}

/// A list that can start: ODTs with every entry written, an event, and
/// every ODT within MAX_DTO.
fn check_list(list: &List, max_dto: u16) -> Result<(), ErrorCode> {
    if list.odts.is_empty() || list.event.is_none() {
        return Err(ErrorCode::DaqConfig);
    }
    for (k, odt) in list.odts.iter().enumerate() {
        // An ODT may be empty: on CAN the first one's timestamp can leave
        // no room (pyxcp then sends its PID and timestamp only).
        if odt.iter().any(|e| e.size == 0) {
            return Err(ErrorCode::DaqConfig);
        }
        let ts = if k == 0 && list.mode & MODE_TIMESTAMP != 0 {
            4
        } else {
            0
        };
        let bytes: usize = 1 + ts + odt.iter().map(|e| usize::from(e.size)).sum::<usize>();
        if bytes > usize::from(max_dto) {
            return Err(ErrorCode::DaqConfig);
        }
    }
    Ok(())
}
