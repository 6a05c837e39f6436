//! The node's receive side: a frame decoded into the core's inputs after its
//! length, checksum and counter are checked (AUTOSAR E2E), J1939's network
//! management and transport in front of the messages, and the receive
//! supervision that turns missing or refused frames into DTCs.

use super::{Drop, Node, ReferenceTorque, RxMessage, RxOutcome};
use crate::bus::Frame;
use crate::can::j1939;
use crate::can::j1939::transport::TpOutcome;
use crate::can::peer::{Level, Note};
use crate::dbc::FrameId;
use crate::diag::dtc::Snapshot;
use crate::diag::supervision::{Change, Refusal};
use crate::diag::{Dtc, Fault};
use crate::e2e::{SmState, Status};
use crate::tcu::core::{Input, InputSet, Output, PeerHealth};
use crate::tcu::monitor::ActuatorFault;

impl Node {
    /// Processes one received frame at time `now_s`.
    pub fn on_frame(&mut self, now_s: f64, id: FrameId, data: &[u8]) -> RxOutcome {
        if self.on_xcp_frame(now_s, id, data) {
            return RxOutcome::Accepted;
        }
        let id_raw = id.raw;
        let id = match self.j1939_front(now_s, id, data) {
            Ok(id) => id,
            Err(outcome) => return outcome,
        };
        let Some(&slot) = self.rx_by_id.get(&id) else {
            return RxOutcome::Ignored;
        };
        if !self.comm_rx {
            return RxOutcome::Ignored;
        }
        let rx = &mut self.rx[slot];
        let msg = &self.db.messages[rx.message];
        let why = 'check: {
            if data.len() != msg.size {
                rx.stats.dropped_length += 1;
                rx.sup.refused(now_s, Refusal::Length);
                break 'check Drop::Length {
                    got: data.len(),
                    expected: msg.size,
                };
            }
            if let Some(e) = rx.e2e {
                // A lost link is a new start: do not flag the first frame after it.
                if rx
                    .timeout_s
                    .zip(rx.last_rx_s)
                    .is_some_and(|(t, l)| now_s - l > t)
                {
                    rx.counter.reset();
                }
                let status = match e.verify(data) {
                    Err(m) => {
                        let st = rx.sm.feed(Status::Error, &self.window);
                        rx.sup.set_e2e_invalid(st == SmState::Invalid);
                        rx.sup.refused(now_s, Refusal::Checksum);
                        rx.stats.dropped_crc += 1;
                        break 'check Drop::Checksum(m);
                    }
                    Ok(c) => rx.counter.check(c, e.counter_modulo(), self.e2e.rule),
                };
                let st = rx.sm.feed(status, &self.window);
                rx.sup.set_e2e_invalid(st == SmState::Invalid);
                match status {
                    Status::Repeated => rx.stats.dropped_repeated += 1,
                    Status::WrongSequence(_) => rx.stats.dropped_sequence += 1,
                    Status::Sync => rx.stats.dropped_sync += 1,
                    _ => {}
                }
                if !status.accepted() {
                    rx.sup.refused(now_s, Refusal::Counter);
                    break 'check Drop::Counter(status);
                }
            }
            if let Err(e) = msg.decode_into(data, &mut self.decode_buf) {
                rx.stats.dropped_decode += 1;
                rx.sup.refused(now_s, Refusal::Decode);
                break 'check Drop::Decode(e.to_string());
            }
            let values = &self.decode_buf.values;
            rx.stats.received += 1;
            rx.last_rx_s = Some(now_s);
            rx.sup.valid(now_s);
            let mut reference = None;
            for (sig, input, conv) in &rx.inputs {
                if let Some((_, v)) = values.iter().find(|(i, _)| i == sig) {
                    let x = conv.from_bus(v.as_f64());
                    let sane = plausible(*input, x, &self.inputs);
                    if !sane.is_finite() {
                        rx.stats.clamped += 1;
                        continue;
                    }
                    if (sane - x).abs() > 0.0 {
                        rx.stats.clamped += 1;
                    }
                    self.inputs.set(*input, sane);
                    if *input == Input::EngineReferenceTorqueNm {
                        reference = Some(sane);
                    }
                }
            }
            if let Some(r) = reference {
                self.set_reference(r, j1939::source(id_raw));
            }
            return RxOutcome::Accepted;
        };
        let log = now_s - rx.last_log_s >= 1.0;
        if log {
            rx.last_log_s = now_s;
        }
        RxOutcome::Dropped {
            message: msg.name.clone(),
            why,
            log,
        }
    }

    /// J1939 network management and transport ahead of the messages: the
    /// ID to match (reduced to its PGN), or what became of the frame.
    fn j1939_front(&mut self, now_s: f64, id: FrameId, data: &[u8]) -> Result<FrameId, RxOutcome> {
        let Some(c) = &mut self.claim else {
            return Ok(id);
        };
        if c.on_frame(id, data) {
            return Err(RxOutcome::Accepted);
        }
        let ours = c.settings.source_address;
        // Our own frames, looped back by the kernel to the receive socket
        // (another node using our address is the claim's business, above).
        if id.extended && j1939::source(id.raw) == ours {
            return Err(RxOutcome::Ignored);
        }
        if id.extended && j1939::pgn(id.raw) == j1939::PGN_REQUEST {
            let to = j1939::destination(id.raw);
            if data.len() >= 3 && to.is_some_and(|d| d == ours || d == j1939::GLOBAL) {
                let pgn = j1939::pgn_from_bytes([data[0], data[1], data[2]]);
                self.on_request(j1939::source(id.raw), to == Some(ours), pgn);
            }
            return Err(RxOutcome::Accepted);
        }
        if let Some(tp) = &mut self.transport {
            match tp.on_frame(now_s, id, data, &mut self.pending) {
                TpOutcome::NotTransport => {}
                TpOutcome::Consumed => return Err(RxOutcome::Accepted),
                TpOutcome::Complete(f) => return Err(self.on_group(now_s, &f)),
            }
        }
        // A PDU1 group addressed to another node is not ours.
        if id.extended
            && j1939::destination(id.raw).is_some_and(|d| d != ours && d != j1939::GLOBAL)
        {
            return Err(RxOutcome::Ignored);
        }
        Ok(j1939::key(id))
    }

    /// A parameter group the transport protocol reassembled: fitted to its
    /// DBC length (J1939 lets groups grow: the bytes past the DBC's are
    /// dropped, missing ones read 0xFF, not available), then received as a
    /// frame.
    pub(super) fn on_group(&mut self, now_s: f64, group: &Frame) -> RxOutcome {
        let Some(&slot) = self.rx_by_id.get(&j1939::key(group.id)) else {
            return RxOutcome::Ignored;
        };
        let mut data = group.data.clone();
        data.resize(self.db.messages[self.rx[slot].message].size, 0xFF);
        self.on_frame(now_s, group.id, &data)
    }

    /// The engine told its reference torque: the percent conversions follow.
    pub(super) fn set_reference(&mut self, nm: f64, from: u8) {
        if let Some(r) = &mut self.ec1 {
            r.answered();
        }
        let before = self.reference;
        self.reference.from = Some(from);
        if before.current_nm == Some(nm) && before.from.is_some() {
            return;
        }
        if let Some(current) = before.current_nm {
            let factor = nm / current;
            for rx in &mut self.rx {
                for (_, _, conv) in &mut rx.inputs {
                    *conv = conv.rescaled(factor);
                }
            }
            for tx in &mut self.tx {
                for (_, _, conv) in &mut tx.outputs {
                    *conv = conv.rescaled(factor);
                }
            }
        }
        self.reference.current_nm = Some(nm);
        self.notes.push(Note::new(
            Level::Info,
            format!(
                "engine reference torque {nm:.0} N m from EC1 of 0x{from:02X}{}",
                before
                    .assumed_nm
                    .map_or(String::new(), |a| format!(" (the skin assumed {a:.0} N m)"))
            ),
        ));
    }

    /// The reference torque in use, and where it came from.
    #[must_use]
    pub fn reference_torque(&self) -> ReferenceTorque {
        self.reference
    }

    /// The receive slot that carries `input`, found once at construction.
    pub(super) fn slot_of(rx: &[RxMessage], input: Input) -> Option<usize> {
        rx.iter()
            .position(|r| r.inputs.iter().any(|(_, i, _)| *i == input))
    }

    pub(super) fn missing(&self, now_s: f64, slot: Option<usize>) -> bool {
        slot.is_some_and(|i| {
            let r = &self.rx[i];
            r.timeout_s
                .is_some_and(|t| r.last_rx_s.is_none_or(|l| now_s - l > t))
        })
    }

    pub(super) fn confirmed(&self, slot: Option<usize>) -> Option<Fault> {
        slot.and_then(|i| self.rx[i].sup.fault())
    }

    /// Peer health: the engine ECU and the driver controls are lost when
    /// supervision has confirmed a fault of their message (timeout or
    /// refused frames, debounced); the gear request (optional) is missing
    /// as soon as its frames are overdue.
    #[must_use]
    pub fn health(&self, now_s: f64) -> PeerHealth {
        let engine = self.confirmed(self.engine_slot);
        PeerHealth {
            engine_missing: engine.is_some(),
            engine_fault: engine.map(Fault::describe),
            engine_silent: self.missing(now_s, self.engine_slot),
            driver_missing: self.confirmed(self.driver_slot).is_some(),
            gear_request_missing: self.missing(now_s, self.gear_request_slot),
        }
    }

    /// What the TCU sees now, for a DTC's snapshot.
    pub(super) fn snapshot(&self) -> Snapshot {
        let o = |x| self.core.output(x);
        Snapshot {
            gear: o(Output::GearActual) as u8,
            input_shaft_rpm: o(Output::InputShaftSpeedRpm),
            output_shaft_rpm: o(Output::OutputShaftSpeedRpm),
            vehicle_speed_kmh: o(Output::VehicleSpeedKmh),
            oil_temp_degc: o(Output::OilTempDegc),
            clutch_temp_degc: o(Output::ClutchTempDegc),
        }
    }

    /// Polls every message's supervisor and logs confirmed and healed
    /// faults; then the DTCs of the engine and driver messages follow their
    /// supervisors' verdicts (so a fault still present after a clear is
    /// reported again).
    pub(super) fn supervise(&mut self, now_s: f64) {
        // CommunicationControl disableRx: no deadline monitoring while
        // reception is off (AUTOSAR COM stops it with the I-PDU group), and
        // a fresh start when it is on again (`set_communication`).
        if !self.comm_rx {
            return;
        }
        for rx in &mut self.rx {
            let name = &self.db.messages[rx.message].name;
            match rx.sup.poll(now_s, &self.supervision) {
                Some(Change::Confirmed(f)) => self.notes.push(Note::new(
                    Level::Warn,
                    format!("rx {name}: {} (fault confirmed)", f.describe()),
                )),
                Some(Change::Healed) => self
                    .notes
                    .push(Note::new(Level::Info, format!("rx {name}: fault healed"))),
                _ => {}
            }
            if rx.sup.fault().is_some() {
                for &(input, x) in &rx.substitutes {
                    self.inputs.set(input, x);
                }
            }
        }
        let snap = self.snapshot();
        for (slot, lost, invalid) in [
            (self.engine_slot, Dtc::EngineLost, Dtc::EngineInvalid),
            (self.driver_slot, Dtc::DriverLost, Dtc::DriverInvalid),
        ] {
            let Some(sup) = slot.map(|i| &self.rx[i].sup) else {
                continue;
            };
            match sup.fault() {
                Some(f) => {
                    let d = if f == Fault::Timeout { lost } else { invalid };
                    self.dtcs.report(d, true, snap);
                }
                None if sup.passed() => {
                    self.dtcs.report(lost, false, snap);
                    self.dtcs.report(invalid, false, snap);
                }
                None => {}
            }
        }
    }

    /// The over-temperature and actuator DTCs follow the core's verdicts
    /// (tested once the first step has run).
    pub(super) fn watch_temperatures(&mut self) {
        let snap = self.snapshot();
        self.dtcs
            .report(Dtc::ClutchOverTemperature, self.core.clutch_hot(), snap);
        self.dtcs
            .report(Dtc::OilOverTemperature, self.core.oil_hot(), snap);
        for (dtc, fault) in [
            (Dtc::ClutchSensor, ActuatorFault::ClutchSensor),
            (Dtc::ClutchActuator, ActuatorFault::ClutchActuator),
            (Dtc::ShiftActuator, ActuatorFault::ShiftActuator),
            (Dtc::LowPressure, ActuatorFault::LowPressure),
        ] {
            self.dtcs
                .report(dtc, self.core.actuator_failed(fault), snap);
        }
    }

    /// Restarts every receive supervisor at `now_s` (start-up timeout again).
    pub(super) fn restart_supervision(&mut self, now_s: f64) {
        for r in &mut self.rx {
            r.sup.start(now_s, &self.supervision);
        }
    }
}

/// Contradictory ECM input made consistent: a pedal outside 0..100 %, a
/// torque above the engine's own reported maximum, a negative loss.
fn plausible(input: Input, x: f64, known: &InputSet) -> f64 {
    match input {
        Input::AcceleratorPedalPct => x.clamp(0.0, 100.0),
        Input::EngineTorqueActualNm | Input::EngineTorqueDriverDemandNm => known
            .get(Input::EngineTorqueMaxNm)
            .filter(|m| *m > 0.0)
            .map_or(x, |m| x.min(m)),
        Input::EngineTorqueLossNm | Input::EngineTorqueMaxNm => x.max(0.0),
        // SPN 544's range; 0xFFFF (not available) and 0 are no reference.
        Input::EngineReferenceTorqueNm if !(x > 0.0 && x <= 64_255.0) => f64::NAN,
        _ => x,
    }
}
