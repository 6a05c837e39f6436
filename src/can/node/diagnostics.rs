//! What the UDS server reads and changes in the TCU node: the data
//! identifiers, the DTC memory, resets, communication control and routines.

use automotive_diag::uds::{ResetType, RoutineControlType, UdsError};

use super::Node;
use crate::can::peer::{Level, Note};
use crate::diag::Server;
use crate::diag::dtc::StoreError;
use crate::diag::uds::{Addressing, UdsEvent};
use crate::diag::uds::{Application, did};
use crate::diag::{Dtc, DtcMemory};
use crate::tcu::core::Output;

/// `RoutineControl` 0x0201: self-test. It watches every DTC for
/// [`SELF_TEST_S`] (longer than P2: the start is answered with NRC 0x78,
/// then the final response); its result is 0x00 when no DTC failed in that
/// time, 0x01 otherwise.
pub const ROUTINE_SELF_TEST: u16 = 0x0201;

/// How long the self-test watches, s.
pub const SELF_TEST_S: f64 = 0.3;

/// `RoutineControl` 0x0301: fault injection. Start with an ASCII command
/// line of `can::inject` as its option record; stop ends every injection.
pub const ROUTINE_FAULT_INJECTION: u16 = 0x0301;

/// Forward gears whose upshift speeds 0x0201.. expose (1->2 .. 5->6).
const UPSHIFT_DIDS: u16 = 5;

/// The software version answered to 0xF195: 8 ASCII characters.
fn software_version() -> Vec<u8> {
    format!("{:<8.8}", env!("CARGO_PKG_VERSION")).into_bytes()
}

fn u16_be(x: f64) -> Vec<u8> {
    (x.round().clamp(0.0, 65_535.0) as u16)
        .to_be_bytes()
        .to_vec()
}

fn deci_degc(x: f64) -> Vec<u8> {
    ((x * 10.0).round().clamp(-32_768.0, 32_767.0) as i16)
        .to_be_bytes()
        .to_vec()
}

impl Node {
    fn supervision_record(&self, slot: Option<usize>) -> [u8; 10] {
        let mut r = [0u8; 10];
        if let Some(rx) = slot.map(|i| &self.rx[i]) {
            let c = rx.sup.counts;
            let st = &rx.stats;
            let sat = |x: u64| (x.min(0xFFFF) as u16).to_be_bytes();
            for (k, v) in [
                sat(u64::from(c.timeouts)),
                sat(u64::from(c.confirmed)),
                sat(st.dropped_crc),
                sat(st.dropped_repeated + st.dropped_sequence + st.dropped_sync),
                sat(st.dropped_length),
            ]
            .into_iter()
            .enumerate()
            {
                r[2 * k..2 * k + 2].copy_from_slice(&v);
            }
        }
        r
    }

    fn upshift_gear(id: u16) -> Option<usize> {
        (did::UPSHIFT_BASE + 1..=did::UPSHIFT_BASE + UPSHIFT_DIDS)
            .contains(&id)
            .then(|| usize::from(id - did::UPSHIFT_BASE - 1))
    }
}

impl Node {
    /// A running self-test watches the DTCs; its result once its time is up.
    pub(super) fn step_self_test(&mut self, now_s: f64) {
        let Some((end_s, failed)) = self.self_test_run else {
            return;
        };
        let failed = failed || self.dtcs.any_failing();
        if now_s + 1e-9 >= end_s {
            self.self_test = Some(u8::from(failed));
            self.self_test_run = None;
        } else {
            self.self_test_run = Some((end_s, failed));
        }
    }
}

impl Application for Node {
    fn read_did(&self, id: u16) -> Option<Vec<u8>> {
        let o = |x| self.core.output(x);
        Some(match id {
            did::VIN => format!("{:<17.17}", self.vin).into_bytes(),
            did::SOFTWARE_VERSION => software_version(),
            did::GEAR => vec![o(Output::GearActual) as u8],
            did::INPUT_SHAFT_RPM => u16_be(o(Output::InputShaftSpeedRpm)),
            did::OUTPUT_SHAFT_RPM => u16_be(o(Output::OutputShaftSpeedRpm)),
            did::VEHICLE_SPEED => u16_be(o(Output::VehicleSpeedKmh) * 100.0),
            did::OIL_TEMP => deci_degc(o(Output::OilTempDegc)),
            did::CLUTCH_TEMP => deci_degc(o(Output::ClutchTempDegc)),
            did::CLUTCH_WEAR => ((self.core.clutch_energy_j() / 1e3).round().clamp(0.0, 4e9)
                as u32)
                .to_be_bytes()
                .to_vec(),
            did::ENGINE_RPM => u16_be(o(Output::EngineSpeedRpm)),
            did::TIMING => {
                let t = self.timing;
                let us = |x: f64| (x * 1e6).round();
                let mut r = (t.ticks.min(u64::from(u32::MAX)) as u32)
                    .to_be_bytes()
                    .to_vec();
                r.extend((t.overruns.min(u64::from(u32::MAX)) as u32).to_be_bytes());
                r.extend(
                    (us(t.worst_margin_s).clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32)
                        .to_be_bytes(),
                );
                r.extend((us(t.trail_s).clamp(0.0, f64::from(u32::MAX)) as u32).to_be_bytes());
                r
            }
            did::CALIBRATION_LOG if self.xcp.is_some() => self.calibration_log_text(4000),
            did::SUPERVISION => {
                let mut r = self.supervision_record(self.engine_slot).to_vec();
                r.extend(self.supervision_record(self.driver_slot));
                r
            }
            _ => {
                let k = Self::upshift_gear(id)?;
                let row = self.core.strategy_params().upshift_kmh.get(k)?;
                let mut r = u16_be(row[0] * 10.0);
                r.extend(u16_be(row[1] * 10.0));
                r
            }
        })
    }

    fn write_did(&mut self, id: u16, data: &[u8]) -> Result<(), UdsError> {
        let gear = Self::upshift_gear(id).ok_or(UdsError::RequestOutOfRange)?;
        let &[l0, l1, f0, f1] = data else {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        };
        let light_kmh = f64::from(u16::from_be_bytes([l0, l1])) / 10.0;
        let full_kmh = f64::from(u16::from_be_bytes([f0, f1])) / 10.0;
        let mut params = self.core.strategy_params().clone();
        let row = params
            .upshift_kmh
            .get_mut(gear)
            .ok_or(UdsError::RequestOutOfRange)?;
        *row = [light_kmh, full_kmh];
        // A schedule that would hunt or never shift is refused.
        self.core
            .set_strategy_params(params)
            .map_err(|_| UdsError::RequestOutOfRange)?;
        self.notes.push(crate::can::peer::Note::new(
            crate::can::peer::Level::Info,
            format!(
                "UDS: upshift {} -> {} now at {light_kmh:.1} / {full_kmh:.1} km/h",
                gear + 1,
                gear + 2
            ),
        ));
        Ok(())
    }

    fn dtcs(&self) -> &DtcMemory {
        &self.dtcs
    }

    fn dtcs_mut(&mut self) -> &mut DtcMemory {
        &mut self.dtcs
    }

    fn fdc(&self, dtc: Dtc) -> i8 {
        let slot = match dtc {
            Dtc::EngineLost | Dtc::EngineInvalid => self.engine_slot,
            Dtc::DriverLost | Dtc::DriverInvalid => self.driver_slot,
            _ => None,
        };
        slot.map_or(0, |i| self.rx[i].sup.fdc(&self.supervision))
    }

    fn reset(&mut self, kind: ResetType) {
        self.dtcs.new_operation_cycle();
        self.restart_supervision(self.now_s);
        self.notes.push(crate::can::peer::Note::new(
            crate::can::peer::Level::Info,
            format!("UDS: ECUReset ({kind:?}): a new operation cycle"),
        ));
    }

    fn at_standstill(&self) -> bool {
        self.core.output(Output::VehicleSpeedKmh).abs() < 1.0
    }

    fn set_communication(&mut self, rx: bool, tx: bool) {
        if rx && !self.comm_rx {
            // Supervision starts again when reception does.
            self.restart_supervision(self.now_s);
        }
        self.comm_rx = rx;
        self.comm_tx = tx;
    }

    fn routine(
        &mut self,
        control: RoutineControlType,
        id: u16,
        data: &[u8],
    ) -> Result<Vec<u8>, UdsError> {
        if id == ROUTINE_FAULT_INJECTION {
            let now = self.now_s;
            return match control {
                RoutineControlType::StartRoutine => {
                    let line =
                        std::str::from_utf8(data).map_err(|_| UdsError::RequestOutOfRange)?;
                    let cmd =
                        crate::can::inject::parse(line).map_err(|_| UdsError::RequestOutOfRange)?;
                    self.inject(now, &cmd)
                        .map_err(|_| UdsError::RequestOutOfRange)?;
                    Ok(vec![0x00])
                }
                RoutineControlType::StopRoutine => {
                    self.inject(now, &crate::can::inject::Command::Clear(None))
                        .map_err(|_| UdsError::RequestOutOfRange)?;
                    Ok(vec![0x00])
                }
                RoutineControlType::RequestRoutineResult => Err(UdsError::SubFunctionNotSupported),
            };
        }
        if id != ROUTINE_SELF_TEST {
            return Err(UdsError::RequestOutOfRange);
        }
        match control {
            RoutineControlType::StartRoutine => {
                self.self_test = None;
                self.self_test_run = Some((self.now_s + SELF_TEST_S, self.dtcs.any_failing()));
                Err(UdsError::RequestCorrectlyReceivedResponsePending)
            }
            RoutineControlType::RequestRoutineResult => self
                .self_test
                .map(|r| vec![r])
                .ok_or(UdsError::RequestSequenceError),
            RoutineControlType::StopRoutine => Err(UdsError::SubFunctionNotSupported),
        }
    }

    fn routine_result(&mut self, id: u16) -> Option<Vec<u8>> {
        (id == ROUTINE_SELF_TEST && self.self_test_run.is_none())
            .then_some(self.self_test?)
            .map(|r| vec![r])
    }
}

impl Node {
    pub(super) fn take_uds_events(&mut self, server: &mut Server) {
        for e in server.events.drain(..) {
            let text = match e {
                UdsEvent::Session(s) => format!("UDS: session 0x{s:02X}"),
                UdsEvent::Unlocked => "UDS: security level 1 unlocked".into(),
                UdsEvent::LockedOut => "UDS: too many wrong keys, security locked out".into(),
                UdsEvent::S3Timeout => "UDS: S3 timeout, back to the default session".into(),
            };
            self.notes.push(Note::new(Level::Info, text));
        }
    }

    /// A diagnostic request (a whole ISO-TP message) that came at `now_s`;
    /// the response to send, if any. A routine it starts counts from
    /// `now_s`, which may be later than the last step (a request between
    /// steps, a late wake-up): a timed routine never ends early on the clock.
    pub fn on_diag_request(
        &mut self,
        now_s: f64,
        addressing: Addressing,
        req: &[u8],
    ) -> Option<Vec<u8>> {
        self.now_s = self.now_s.max(now_s);
        let mut server = self.uds.take()?;
        let r = server.handle(now_s, req, addressing, self);
        self.take_uds_events(&mut server);
        self.uds = Some(server);
        r
    }

    /// The DTC memory.
    #[must_use]
    pub fn dtcs(&self) -> &DtcMemory {
        &self.dtcs
    }

    /// The DTC memory's stored form when it changed since the last call.
    pub fn take_dtc_state(&mut self) -> Option<String> {
        self.dtcs.take_changed().then(|| self.dtcs.to_json())
    }

    /// Replaces the DTC memory with a stored one (at start-up).
    pub fn restore_dtcs(&mut self, text: &str) -> Result<(), StoreError> {
        self.dtcs = DtcMemory::from_json(self.dtcs.params(), text)?;
        Ok(())
    }

    /// Ends the operation cycle (the daemon stops).
    pub fn end_operation_cycle(&mut self) {
        self.dtcs.end_operation_cycle();
    }
}
