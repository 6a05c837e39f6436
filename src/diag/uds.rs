//! A UDS (ISO 14229-1) server, pure: request bytes and the time go in,
//! response bytes come out. The transport (the kernel's ISO-TP) is the
//! daemon's; what the services read and change is the [`Application`]'s
//! (the TCU node). Service, NRC, session and sub-function codes come from
//! the `automotive_diag` crate.
//!
//! Sessions: default (0x01), programming (0x02), extended (0x03); P2 50 ms,
//! P2* 5 s; a non-default session falls back to default after `s3_s`
//! without a request (`TesterPresent` keeps it). Leaving a session locks
//! security again, enables communication and DTC setting.
//!
//! Security: level 1 (seed 0x01, key 0x02), 4-byte seed, key
//! [`key_for_seed`]. A wrong key counts an attempt; the third is refused
//! with NRC 0x36 and seeds are refused (0x37) for `lockout_s`.
//! Everything that changes the emulator (0x2E writes, 0x14 clears, 0x11
//! resets, 0x31 routines) needs the unlocked extended session.
//!
//! A routine that takes longer than P2 answers NRC 0x78 (response pending)
//! at once; the server repeats it every P2*/2 while the routine runs and
//! sends the final response when [`Application::routine_result`] has it
//! (even with the suppress-positive-response bit, as ISO 14229-1 wants
//! after a 0x78). Meanwhile other requests get NRC 0x21 (busy, repeat).

use automotive_diag::uds::{
    CommunicationLevel, DtcSettingType, DtcSubFunction, ResetType, RoutineControlType, UdsCommand,
    UdsError, UdsSessionType,
};

use rand_chacha::ChaCha20Rng;
use rand_chacha::rand_core::{RngCore as _, SeedableRng as _};

use crate::diag::dtc::{self, DTCS, Dtc, DtcMemory};

/// Server timing and security settings (validated by `config`).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct UdsParams {
    /// P2: the server answers within this, ms. Default 50.
    pub p2_ms: u16,
    /// P2*: after NRC 0x78, ms. Default 5000.
    pub p2_star_ms: u32,
    /// S3: a non-default session ends after this long without a request, s. Default 5.
    pub s3_s: f64,
    /// Wrong keys allowed before the lock-out. Default 3.
    pub max_attempts: u8,
    /// Lock-out after too many wrong keys, s. Default 10.
    pub lockout_s: f64,
    /// The key of the seed generator (ChaCha20): 32 bytes. The default is
    /// a constant, for reproducible tests; the daemon puts the operating
    /// system's random bytes here at every start (`getrandom`), so that no
    /// start repeats another's seeds and no seed tells the next.
    pub seed_entropy: [u8; 32],
}

impl Default for UdsParams {
    fn default() -> Self {
        Self {
            p2_ms: 50,
            p2_star_ms: 5000,
            s3_s: 5.0,
            max_attempts: 3,
            lockout_s: 10.0,
            seed_entropy: *b"tcu-emu UDS seeds, tests only...",
        }
    }
}

/// The key of security level 1 for a seed (both 4 bytes, big-endian):
/// `(seed XOR 0x54435545).rotate_left(11)` ("TCUE").
#[must_use]
pub fn key_for_seed(seed: u32) -> u32 {
    (seed ^ 0x5443_5545).rotate_left(11)
}

/// How a request was addressed.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Addressing {
    /// To this ECU (0x7E1).
    Physical,
    /// To all ECUs (0x7DF): NRCs 0x11, 0x12, 0x31, 0x7E and 0x7F are not sent.
    Functional,
}

/// What the diagnostic services read and change.
pub trait Application {
    /// A data identifier's current value.
    fn read_did(&self, did: u16) -> Option<Vec<u8>>;
    /// Writes a data identifier (already authorised).
    fn write_did(&mut self, did: u16, data: &[u8]) -> Result<(), UdsError>;
    fn dtcs(&self) -> &DtcMemory;
    fn dtcs_mut(&mut self) -> &mut DtcMemory;
    /// The monitor's fault detection counter of a DTC.
    fn fdc(&self, dtc: Dtc) -> i8;
    /// `ECUReset` (the response is sent first): the operation cycle ends.
    fn reset(&mut self, kind: ResetType);
    /// The vehicle is at standstill (resets are refused otherwise: 0x22).
    fn at_standstill(&self) -> bool;
    /// `CommunicationControl` of normal messages.
    fn set_communication(&mut self, rx: bool, tx: bool);
    /// `RoutineControl` (already authorised): the status record, or an NRC;
    /// `RequestCorrectlyReceivedResponsePending` for a routine that runs on
    /// (its status record then comes from [`Application::routine_result`]).
    fn routine(
        &mut self,
        control: RoutineControlType,
        id: u16,
        data: &[u8],
    ) -> Result<Vec<u8>, UdsError>;
    /// The status record of routine `id` started with a pending response,
    /// once it is done.
    fn routine_result(&mut self, id: u16) -> Option<Vec<u8>>;
}

/// The DIDs that make up snapshot record 0x01, with their sizes in bytes.
pub const SNAPSHOT_DIDS: [(u16, usize); 6] = [
    (did::GEAR, 1),
    (did::INPUT_SHAFT_RPM, 2),
    (did::OUTPUT_SHAFT_RPM, 2),
    (did::VEHICLE_SPEED, 2),
    (did::OIL_TEMP, 2),
    (did::CLUTCH_TEMP, 2),
];

/// Data identifiers (formats: README "Diagnostics").
pub mod did {
    pub const VIN: u16 = 0xF190;
    pub const SOFTWARE_VERSION: u16 = 0xF195;
    pub const GEAR: u16 = 0x0100;
    pub const INPUT_SHAFT_RPM: u16 = 0x0101;
    pub const OUTPUT_SHAFT_RPM: u16 = 0x0102;
    /// 0.01 km/h.
    pub const VEHICLE_SPEED: u16 = 0x0103;
    /// 0.1 degC, signed.
    pub const OIL_TEMP: u16 = 0x0104;
    /// 0.1 degC, signed.
    pub const CLUTCH_TEMP: u16 = 0x0105;
    /// Friction energy dissipated in the clutch, kJ (u32).
    pub const CLUTCH_WEAR: u16 = 0x0106;
    pub const ENGINE_RPM: u16 = 0x0107;
    /// The scheduler's timing: ticks, overruns (u32 each), the worst
    /// margin of a tick against its period (i32, us; negative: an
    /// overrun), how far simulated time trails the clock (u32, us).
    pub const TIMING: u16 = 0x0120;
    /// The calibration log of XCP (ASCII): `changes N`, then the last
    /// changes, one line each, `t_s NAME[k] old -> new`.
    pub const CALIBRATION_LOG: u16 = 0x0130;
    /// Receive supervision counters (engine, then driver message).
    pub const SUPERVISION: u16 = 0x0110;
    /// Upshift speeds of gear `k` to `k + 1`: `UPSHIFT_BASE + k - 1`,
    /// light and full pedal, u16 each in 0.1 km/h. Writable.
    pub const UPSHIFT_BASE: u16 = 0x0200;
}

/// Encodes a snapshot as its record's DID values.
#[must_use]
pub fn snapshot_values(s: &dtc::Snapshot) -> [(u16, Vec<u8>); 6] {
    let u16_of = |x: f64| {
        (x.round().clamp(0.0, 65_535.0) as u16)
            .to_be_bytes()
            .to_vec()
    };
    let temp = |x: f64| {
        ((x * 10.0).round().clamp(-32_768.0, 32_767.0) as i16)
            .to_be_bytes()
            .to_vec()
    };
    [
        (did::GEAR, vec![s.gear]),
        (did::INPUT_SHAFT_RPM, u16_of(s.input_shaft_rpm)),
        (did::OUTPUT_SHAFT_RPM, u16_of(s.output_shaft_rpm)),
        (did::VEHICLE_SPEED, u16_of(s.vehicle_speed_kmh * 100.0)),
        (did::OIL_TEMP, temp(s.oil_temp_degc)),
        (did::CLUTCH_TEMP, temp(s.clutch_temp_degc)),
    ]
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Security {
    Locked,
    /// A seed was sent; the key is expected.
    Seeded(u32),
    Unlocked,
}

/// Counts of the server's work, for the summary.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct UdsCounts {
    pub requests: u64,
    pub positive: u64,
    pub negative: u64,
    pub suppressed: u64,
    pub wrong_keys: u64,
    pub lockouts: u64,
    pub s3_timeouts: u64,
    /// NRC 0x78 sent (the first and each reminder).
    pub pending: u64,
}

/// Something the server did that the daemon logs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum UdsEvent {
    Session(u8),
    Unlocked,
    LockedOut,
    S3Timeout,
}

/// The server's state.
pub struct Server {
    params: UdsParams,
    session: UdsSessionType,
    last_request_s: f64,
    security: Security,
    attempts: u8,
    locked_until_s: f64,
    rng: ChaCha20Rng,
    /// A routine answered with NRC 0x78: its sub-function and identifier,
    /// and when the next reminder is due, s.
    pending: Option<(u8, u16, f64)>,
    pub counts: UdsCounts,
    pub events: Vec<UdsEvent>,
}

type Reply = Result<Vec<u8>, UdsError>;

impl Server {
    /// The seed generator starts from `params.seed_entropy`.
    #[must_use]
    pub fn new(params: UdsParams) -> Self {
        Self {
            params,
            session: UdsSessionType::Default,
            last_request_s: 0.0,
            security: Security::Locked,
            attempts: 0,
            locked_until_s: f64::NEG_INFINITY,
            rng: ChaCha20Rng::from_seed(params.seed_entropy),
            pending: None,
            counts: UdsCounts::default(),
            events: Vec::new(),
        }
    }

    #[must_use]
    pub fn session(&self) -> UdsSessionType {
        self.session
    }

    #[must_use]
    pub fn unlocked(&self) -> bool {
        self.security == Security::Unlocked
    }

    fn next_seed(&mut self) -> u32 {
        // Zero is reserved for "already unlocked".
        loop {
            let x = self.rng.next_u32();
            if x != 0 {
                return x;
            }
        }
    }

    fn enter(&mut self, session: UdsSessionType, app: &mut dyn Application) {
        if session != self.session || session == UdsSessionType::Default {
            self.security = Security::Locked;
            app.set_communication(true, true);
            app.dtcs_mut().setting_on = true;
        }
        if session != self.session {
            self.events.push(UdsEvent::Session(session as u8));
        }
        self.session = session;
    }

    fn reminder_s(&self) -> f64 {
        f64::from(self.params.p2_star_ms) * 0.5e-3
    }

    /// The S3 timer and a pending routine: call every tick. Returns a
    /// response to send unasked: a routine's final response, or another
    /// NRC 0x78 while it runs.
    pub fn poll(&mut self, now_s: f64, app: &mut dyn Application) -> Option<Vec<u8>> {
        if let Some((sub, id, remind_s)) = self.pending {
            // The tester waits: the session does not time out meanwhile.
            self.last_request_s = now_s;
            if let Some(status) = app.routine_result(id) {
                self.pending = None;
                self.counts.positive += 1;
                let [hi, lo] = id.to_be_bytes();
                let mut r = vec![0x71, sub, hi, lo];
                r.extend(status);
                return Some(r);
            }
            if now_s >= remind_s {
                self.pending = Some((sub, id, now_s + self.reminder_s()));
                self.counts.pending += 1;
                return Some(vec![
                    0x7F,
                    0x31,
                    UdsError::RequestCorrectlyReceivedResponsePending as u8,
                ]);
            }
            return None;
        }
        if self.session != UdsSessionType::Default && now_s - self.last_request_s > self.params.s3_s
        {
            self.counts.s3_timeouts += 1;
            self.events.push(UdsEvent::S3Timeout);
            self.enter(UdsSessionType::Default, app);
        }
        None
    }

    /// Handles one request; `None`: no response (suppressed, or an NRC a
    /// functional request does not get).
    pub fn handle(
        &mut self,
        now_s: f64,
        req: &[u8],
        addressing: Addressing,
        app: &mut dyn Application,
    ) -> Option<Vec<u8>> {
        self.counts.requests += 1;
        self.last_request_s = now_s;
        let &sid = req.first()?;
        if self.pending.is_some() {
            self.counts.negative += 1;
            return Some(vec![0x7F, sid, UdsError::BusyRepeatRequest as u8]);
        }
        let suppress = has_subfunction(sid) && req.get(1).is_some_and(|b| b & 0x80 != 0);
        match self.dispatch(now_s, req, app) {
            Ok(_) if suppress => {
                self.counts.suppressed += 1;
                None
            }
            Ok(resp) => {
                self.counts.positive += 1;
                Some(resp)
            }
            Err(UdsError::RequestCorrectlyReceivedResponsePending) => {
                self.counts.pending += 1;
                Some(vec![
                    0x7F,
                    sid,
                    UdsError::RequestCorrectlyReceivedResponsePending as u8,
                ])
            }
            Err(nrc) => {
                let quiet = addressing == Addressing::Functional
                    && matches!(
                        nrc,
                        UdsError::ServiceNotSupported
                            | UdsError::SubFunctionNotSupported
                            | UdsError::RequestOutOfRange
                            | UdsError::SubFunctionNotSupportedInActiveSession
                            | UdsError::ServiceNotSupportedInActiveSession
                    );
                if quiet {
                    self.counts.suppressed += 1;
                    return None;
                }
                self.counts.negative += 1;
                Some(vec![0x7F, sid, nrc as u8])
            }
        }
    }

    fn dispatch(&mut self, now_s: f64, req: &[u8], app: &mut dyn Application) -> Reply {
        let sid = req[0];
        let cmd = UdsCommand::try_from(sid).map_err(|_| UdsError::ServiceNotSupported)?;
        let sessions = SERVICES
            .iter()
            .find(|(c, _)| *c == cmd)
            .map(|(_, sessions)| *sessions)
            .ok_or(UdsError::ServiceNotSupported)?;
        let allowed = match self.session {
            UdsSessionType::Default => sessions.default,
            UdsSessionType::Programming => sessions.programming,
            _ => sessions.extended,
        };
        if !allowed {
            return Err(UdsError::ServiceNotSupportedInActiveSession);
        }
        let body = &req[1..];
        match cmd {
            UdsCommand::DiagnosticSessionControl => self.session_control(body, app),
            UdsCommand::ECUReset => self.ecu_reset(body, app),
            UdsCommand::ClearDiagnosticInformation => self.clear(body, app),
            UdsCommand::ReadDTCInformation => read_dtc(body, app),
            UdsCommand::ReadDataByIdentifier => read_data(body, app),
            UdsCommand::WriteDataByIdentifier => self.write_data(body, app),
            UdsCommand::SecurityAccess => self.security_access(now_s, body),
            UdsCommand::CommunicationControl => communication_control(body, app),
            UdsCommand::RoutineControl => self.routine_control(now_s, body, app),
            UdsCommand::TesterPresent => match body {
                [0x00 | 0x80] => Ok(vec![0x7E, 0x00]),
                [_] => Err(UdsError::SubFunctionNotSupported),
                _ => Err(UdsError::IncorrectMessageLengthOrInvalidFormat),
            },
            UdsCommand::ControlDTCSetting => match body.first().map(|s| s & 0x7F) {
                None => Err(UdsError::IncorrectMessageLengthOrInvalidFormat),
                Some(s) => {
                    let on = match DtcSettingType::try_from(s) {
                        Ok(DtcSettingType::On) => true,
                        Ok(DtcSettingType::Off) => false,
                        Err(_) => return Err(UdsError::SubFunctionNotSupported),
                    };
                    app.dtcs_mut().setting_on = on;
                    Ok(vec![0xC5, s])
                }
            },
            _ => Err(UdsError::ServiceNotSupported),
        }
    }

    fn session_control(&mut self, body: &[u8], app: &mut dyn Application) -> Reply {
        let [s] = body else {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        };
        let sub = s & 0x7F;
        let Ok(
            session @ (UdsSessionType::Default
            | UdsSessionType::Programming
            | UdsSessionType::Extended),
        ) = UdsSessionType::try_from(sub)
        else {
            return Err(UdsError::SubFunctionNotSupported);
        };
        // Programming is entered from extended, not from default.
        if session == UdsSessionType::Programming && self.session == UdsSessionType::Default {
            return Err(UdsError::SubFunctionNotSupportedInActiveSession);
        }
        self.enter(session, app);
        let p2 = self.params.p2_ms.to_be_bytes();
        let p2s = ((self.params.p2_star_ms / 10).min(0xFFFF) as u16).to_be_bytes();
        Ok(vec![0x50, sub, p2[0], p2[1], p2s[0], p2s[1]])
    }

    fn need_unlocked(&self) -> Result<(), UdsError> {
        if self.security == Security::Unlocked {
            Ok(())
        } else {
            Err(UdsError::SecurityAccessDenied)
        }
    }

    fn ecu_reset(&mut self, body: &[u8], app: &mut dyn Application) -> Reply {
        let [s] = body else {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        };
        let sub = s & 0x7F;
        let Ok(kind @ (ResetType::HardReset | ResetType::KeyOffReset | ResetType::SoftReset)) =
            ResetType::try_from(sub)
        else {
            return Err(UdsError::SubFunctionNotSupported);
        };
        self.need_unlocked()?;
        if !app.at_standstill() {
            return Err(UdsError::ConditionsNotCorrect);
        }
        app.reset(kind);
        self.enter(UdsSessionType::Default, app);
        Ok(vec![0x51, sub])
    }

    fn clear(&mut self, body: &[u8], app: &mut dyn Application) -> Reply {
        let [a, b, c] = body else {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        };
        self.need_unlocked()?;
        let group = u32::from_be_bytes([0, *a, *b, *c]);
        app.dtcs_mut()
            .clear(group)
            .map_err(|_| UdsError::RequestOutOfRange)?;
        Ok(vec![0x54])
    }

    fn write_data(&mut self, body: &[u8], app: &mut dyn Application) -> Reply {
        if body.len() < 3 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let id = u16::from_be_bytes([body[0], body[1]]);
        if app.read_did(id).is_none() {
            return Err(UdsError::RequestOutOfRange);
        }
        self.need_unlocked()?;
        app.write_did(id, &body[2..])?;
        Ok(vec![0x6E, body[0], body[1]])
    }

    fn security_access(&mut self, now_s: f64, body: &[u8]) -> Reply {
        let Some(&s) = body.first() else {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        };
        match s & 0x7F {
            0x01 => {
                if body.len() != 1 {
                    return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
                }
                if now_s < self.locked_until_s {
                    return Err(UdsError::RequiredTimeDelayNotExpired);
                }
                let seed = if self.security == Security::Unlocked {
                    0
                } else {
                    let seed = self.next_seed();
                    self.security = Security::Seeded(seed);
                    seed
                };
                let mut r = vec![0x67, 0x01];
                r.extend_from_slice(&seed.to_be_bytes());
                Ok(r)
            }
            0x02 => {
                let [_, k0, k1, k2, k3] = body else {
                    return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
                };
                let Security::Seeded(seed) = self.security else {
                    return Err(UdsError::RequestSequenceError);
                };
                if u32::from_be_bytes([*k0, *k1, *k2, *k3]) == key_for_seed(seed) {
                    self.security = Security::Unlocked;
                    self.attempts = 0;
                    self.events.push(UdsEvent::Unlocked);
                    return Ok(vec![0x67, 0x02]);
                }
                self.counts.wrong_keys += 1;
                self.security = Security::Locked;
                self.attempts += 1;
                if self.attempts >= self.params.max_attempts.max(1) {
                    self.attempts = 0;
                    self.locked_until_s = now_s + self.params.lockout_s;
                    self.counts.lockouts += 1;
                    self.events.push(UdsEvent::LockedOut);
                    return Err(UdsError::ExceedNumberOfAttempts);
                }
                Err(UdsError::InvalidKey)
            }
            _ => Err(UdsError::SubFunctionNotSupported),
        }
    }

    fn routine_control(&mut self, now_s: f64, body: &[u8], app: &mut dyn Application) -> Reply {
        if body.len() < 3 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let sub = body[0] & 0x7F;
        let control =
            RoutineControlType::try_from(sub).map_err(|_| UdsError::SubFunctionNotSupported)?;
        let id = u16::from_be_bytes([body[1], body[2]]);
        self.need_unlocked()?;
        let status = app.routine(control, id, &body[3..]).inspect_err(|e| {
            if *e == UdsError::RequestCorrectlyReceivedResponsePending {
                self.pending = Some((sub, id, now_s + self.reminder_s()));
            }
        })?;
        let mut r = vec![0x71, sub, body[1], body[2]];
        r.extend(status);
        Ok(r)
    }
}

/// The sessions a service is served in.
#[derive(Copy, Clone)]
struct Sessions {
    default: bool,
    programming: bool,
    extended: bool,
}

const ALL: Sessions = Sessions {
    default: true,
    programming: true,
    extended: true,
};
const DEFAULT_EXTENDED: Sessions = Sessions {
    default: true,
    programming: false,
    extended: true,
};
const NON_DEFAULT: Sessions = Sessions {
    default: false,
    programming: true,
    extended: true,
};
const EXTENDED: Sessions = Sessions {
    default: false,
    programming: false,
    extended: true,
};

/// Every service served, and where (README "Diagnostics" has the table).
const SERVICES: [(UdsCommand, Sessions); 11] = [
    (UdsCommand::DiagnosticSessionControl, ALL),
    (UdsCommand::ECUReset, ALL),
    (UdsCommand::ClearDiagnosticInformation, DEFAULT_EXTENDED),
    (UdsCommand::ReadDTCInformation, DEFAULT_EXTENDED),
    (UdsCommand::ReadDataByIdentifier, ALL),
    (UdsCommand::WriteDataByIdentifier, EXTENDED),
    (UdsCommand::SecurityAccess, NON_DEFAULT),
    (UdsCommand::CommunicationControl, EXTENDED),
    (UdsCommand::RoutineControl, EXTENDED),
    (UdsCommand::TesterPresent, ALL),
    (UdsCommand::ControlDTCSetting, EXTENDED),
];

fn has_subfunction(sid: u8) -> bool {
    matches!(sid, 0x10 | 0x11 | 0x27 | 0x28 | 0x31 | 0x3E | 0x85)
}

fn communication_control(body: &[u8], app: &mut dyn Application) -> Reply {
    let [s, kind] = body else {
        return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
    };
    let sub = s & 0x7F;
    let (rx, tx) = match CommunicationLevel::try_from(sub) {
        Ok(CommunicationLevel::EnableRxAndTx) => (true, true),
        Ok(CommunicationLevel::EnableRxDisableTx) => (true, false),
        Ok(CommunicationLevel::DisableRxEnableTx) => (false, true),
        Ok(CommunicationLevel::DisableRxAndTx) => (false, false),
        _ => return Err(UdsError::SubFunctionNotSupported),
    };
    // Normal communication messages (alone or with network management).
    if !matches!(kind & 0x0F, 0x01 | 0x03) || kind >> 4 != 0 {
        return Err(UdsError::RequestOutOfRange);
    }
    app.set_communication(rx, tx);
    Ok(vec![0x68, sub])
}

fn read_data(body: &[u8], app: &dyn Application) -> Reply {
    if body.is_empty() || !body.len().is_multiple_of(2) {
        return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
    }
    let mut r = vec![0x62];
    for id in body.chunks_exact(2) {
        if let Some(v) = app.read_did(u16::from_be_bytes([id[0], id[1]])) {
            r.extend_from_slice(id);
            r.extend(v);
        }
    }
    if r.len() == 1 {
        return Err(UdsError::RequestOutOfRange);
    }
    // One ISO-TP message carries at most 4095 bytes.
    if r.len() > 4095 {
        return Err(UdsError::ResponseTooLong);
    }
    Ok(r)
}

fn dtc_bytes(code: u32) -> [u8; 3] {
    let b = code.to_be_bytes();
    [b[1], b[2], b[3]]
}

fn read_dtc(body: &[u8], app: &dyn Application) -> Reply {
    let Some(&s) = body.first() else {
        return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
    };
    let mem = app.dtcs();
    let avail = dtc::status::AVAILABILITY_MASK;
    let sub = DtcSubFunction::try_from(s).map_err(|_| UdsError::SubFunctionNotSupported)?;
    let by_dtc = |body: &[u8]| -> Result<(Dtc, u8), UdsError> {
        let [_, a, b, c, rec] = body else {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        };
        let dtc = Dtc::from_code(u32::from_be_bytes([0, *a, *b, *c]))
            .ok_or(UdsError::RequestOutOfRange)?;
        Ok((dtc, *rec))
    };
    match sub {
        DtcSubFunction::ReportNumberOfDtcByStatusMask => {
            let [_, mask] = body else {
                return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
            };
            let n = mem
                .iter()
                .filter(|(_, r)| r.status & mask & avail != 0)
                .count() as u16;
            let n = n.to_be_bytes();
            Ok(vec![0x59, 0x01, avail, 0x01, n[0], n[1]])
        }
        DtcSubFunction::ReportDtcByStatusMask => {
            let [_, mask] = body else {
                return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
            };
            let mut r = vec![0x59, 0x02, avail];
            for (d, rec) in mem.iter().filter(|(_, r)| r.status & mask & avail != 0) {
                r.extend(dtc_bytes(d.code));
                r.push(rec.status);
            }
            Ok(r)
        }
        DtcSubFunction::ReportSupportedDtc => {
            if body.len() != 1 {
                return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
            }
            let mut r = vec![0x59, 0x0A, avail];
            for (d, rec) in mem.iter() {
                r.extend(dtc_bytes(d.code));
                r.push(rec.status);
            }
            Ok(r)
        }
        DtcSubFunction::ReportDtcSnapshotRecordByDtcNumber => {
            let (dtc, rec_no) = by_dtc(body)?;
            if !matches!(rec_no, 0x01 | 0xFF) {
                return Err(UdsError::RequestOutOfRange);
            }
            let rec = mem.record(dtc);
            let mut r = vec![0x59, 0x04];
            r.extend(dtc_bytes(dtc.def().code));
            r.push(rec.status);
            if let Some(s) = &rec.snapshot {
                r.push(0x01);
                r.push(SNAPSHOT_DIDS.len() as u8);
                for (id, v) in snapshot_values(s) {
                    r.extend(id.to_be_bytes());
                    r.extend(v);
                }
            }
            Ok(r)
        }
        DtcSubFunction::ReportDtcExtendedDataRecordByDtcNumber => {
            let (dtc, rec_no) = by_dtc(body)?;
            let rec = mem.record(dtc);
            let mut r = vec![0x59, 0x06];
            r.extend(dtc_bytes(dtc.def().code));
            r.push(rec.status);
            match rec_no {
                0x01 => r.extend([0x01, rec.occurrences]),
                0x02 => r.extend([0x02, rec.aging]),
                0xFF => r.extend([0x01, rec.occurrences, 0x02, rec.aging]),
                _ => return Err(UdsError::RequestOutOfRange),
            }
            Ok(r)
        }
        DtcSubFunction::ReportDtcFaultDetectionCounter => {
            if body.len() != 1 {
                return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
            }
            let mut r = vec![0x59, 0x14];
            for d in &DTCS {
                let fdc = app.fdc(d.dtc);
                if fdc > 0 && fdc < 127 {
                    r.extend(dtc_bytes(d.code));
                    r.push(fdc as u8);
                }
            }
            Ok(r)
        }
        _ => Err(UdsError::SubFunctionNotSupported),
    }
}
