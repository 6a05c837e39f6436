//! The node's transmit side: the cycles at absolute deadlines, each due
//! message encoded with its counter and checksum, J1939's network frames,
//! and the fault injections that stop, delay, hold or corrupt them.

use super::{Node, TxMessage};
use std::fmt::Write as _;
use std::sync::Arc;

use crate::bus::Frame;
use crate::can::inject::{ActuatorInjection, Command, InjectError, TxFaults};
use crate::can::peer::{Level, Note};
use crate::dbc::codec::encode_signal;
use crate::dbc::{EncodeOptions, FrameId, Value};
use crate::model::actuator::ActuatorFaults;
use crate::tcu::core::Output;

impl TxMessage {
    /// Moves the schedule past the deadlines due by `now_s`, sending nothing.
    fn skip_due(&mut self, now_s: f64) {
        while self.next_due_s <= now_s + 1e-9 {
            self.next_due_s += self.period_s;
        }
    }
}

impl Node {
    /// Appends the frames due at `now_s` (absolute deadlines, no drift; a
    /// deadline missed by a whole period is skipped and counted as late).
    pub fn due_frames(&mut self, now_s: f64, out: &mut Vec<Frame>) {
        // With its J1939 address lost the node sends no J1939 (extended)
        // message but Cannot Claim; the bench's own frames (PLANT_Engine on
        // its 11-bit ID: the plant, not the TCU) keep their cycle.
        let j1939_may_send = self.network_frames(now_s, out);
        for t in &mut self.tx {
            let requested = std::mem::take(&mut t.requested);
            let silenced = !j1939_may_send && self.db.messages[t.message].id.extended;
            if silenced {
                t.skip_due(now_s);
                continue;
            }
            if now_s + 1e-9 < t.next_due_s {
                // Not due: sent only as the answer to a J1939 request, out
                // of cycle, its schedule unchanged.
                if !requested || t.faults.stop || !self.comm_tx {
                    continue;
                }
            } else {
                if t.faults.stop {
                    while t.next_due_s <= now_s + 1e-9 {
                        t.next_due_s += t.period_s;
                        t.stats.injected += 1;
                    }
                    continue;
                }
                if !self.comm_tx {
                    // CommunicationControl: the cycle runs on, nothing is sent.
                    t.skip_due(now_s);
                    continue;
                }
                while t.next_due_s + t.period_s <= now_s + 1e-9 {
                    t.next_due_s += t.period_s;
                    t.stats.late += 1;
                }
                t.next_due_s += t.period_s;
            }
            let msg = &self.db.messages[t.message];
            let mut values: Vec<Option<Value>> = vec![None; msg.signals.len()];
            for (sig, output, conv) in &t.outputs {
                let s = &msg.signals[*sig];
                let mut x = conv.to_bus(self.core.output(*output));
                if s.has_phys_range() && (x < s.minimum || x > s.maximum) {
                    x = x.clamp(s.minimum, s.maximum);
                    t.stats.clamped += 1;
                }
                values[*sig] = Some(Value::Float(x));
            }
            for (sig, v) in &t.faults.holds {
                values[*sig] = Some(Value::Float(*v));
            }
            if let Some(e) = t.e2e {
                if let Some(cs) = e.counter_signal {
                    values[cs] = Some(Value::Int(0));
                }
                values[e.crc_signal] = Some(Value::Int(0));
            }
            let opts = EncodeOptions {
                check_physical_range: false,
                fill_missing: true,
            };
            match msg.encode_indexed(&values, opts) {
                Ok(mut data) => {
                    if let Some(e) = t.e2e {
                        e.seal(&mut data, t.counter);
                        if !t.faults.freeze_counter {
                            t.counter = e.next_counter(t.counter);
                        }
                        if t.faults.corrupt_crc {
                            let s = &msg.signals[e.crc_signal];
                            for b in
                                crate::dbc::bits::bit_positions(s.byte_order, s.start_bit, s.size)
                            {
                                data[usize::from(b / 8)] ^= 1 << (b % 8);
                            }
                        }
                    }
                    t.stats.sent += 1;
                    if t.faults.any() {
                        t.stats.injected += 1;
                    }
                    let f = Frame {
                        id: msg.id,
                        data,
                        fd: msg.fd,
                    };
                    if t.faults.delay_s > 0.0 {
                        self.delayed.push((now_s + t.faults.delay_s, f));
                    } else {
                        out.push(f);
                    }
                }
                Err(_) => t.stats.encode_errors += 1,
            }
        }
    }

    /// J1939's address claim and transport, and frames an injected delay
    /// held back; `false` while the node may not send J1939 messages (its
    /// address lost).
    pub(super) fn network_frames(&mut self, now_s: f64, out: &mut Vec<Frame>) -> bool {
        if let Some(c) = &mut self.claim {
            c.due(out);
            if !c.may_transmit() {
                self.pending.clear();
                return false;
            }
            let ours = c.settings.source_address;
            self.dm_frames(now_s);
            out.append(&mut self.pending);
            if let Some(tp) = &mut self.transport {
                tp.poll(now_s, out);
            }
            if let Some(r) = &mut self.ec1 {
                r.due(now_s, ours, out);
            }
        }
        if !self.delayed.is_empty() {
            let (due, held): (Vec<_>, Vec<_>) = self
                .delayed
                .drain(..)
                .partition(|(r, _)| *r <= now_s + 1e-9);
            self.delayed = held;
            out.extend(due.into_iter().map(|(_, f)| f));
        }
        true
    }

    /// Applies a fault injection command at `now_s`; the reply to show.
    pub fn inject(&mut self, now_s: f64, cmd: &Command) -> Result<String, InjectError> {
        let db = Arc::clone(&self.db);
        let find = |tx: &mut Vec<TxMessage>, name: &str| -> Result<usize, InjectError> {
            tx.iter()
                .position(|t| db.messages[t.message].name == name)
                .ok_or_else(|| InjectError::NotSent(name.to_string()))
        };
        let reply = match cmd {
            Command::List => return Ok(self.injection_list()),
            Command::ClearDtc => {
                let _ = self.dtcs.clear(0xFF_FFFF);
                "DTC memory cleared".to_string()
            }
            Command::Stop(m) => {
                let i = find(&mut self.tx, m)?;
                self.tx[i].faults.stop = true;
                format!("{m} stopped")
            }
            Command::FreezeCounter(m) | Command::CorruptCrc(m) => {
                let i = find(&mut self.tx, m)?;
                let t = &mut self.tx[i];
                let Some(e) = t.e2e else {
                    return Err(InjectError::Unprotected {
                        message: m.clone(),
                        what: "counter or checksum",
                    });
                };
                if matches!(cmd, Command::FreezeCounter(_)) {
                    if e.counter_signal.is_none() {
                        return Err(InjectError::Unprotected {
                            message: m.clone(),
                            what: "counter",
                        });
                    }
                    t.faults.freeze_counter = true;
                    format!("{m} counter frozen at {}", t.counter)
                } else {
                    t.faults.corrupt_crc = true;
                    format!("{m} checksum corrupted")
                }
            }
            Command::Delay { message, delay_s } => {
                let i = find(&mut self.tx, message)?;
                self.tx[i].faults.delay_s = *delay_s;
                format!("{message} delayed by {:.0} ms", delay_s * 1e3)
            }
            Command::Hold {
                message,
                signal,
                value,
            } => {
                let i = find(&mut self.tx, message)?;
                let msg = &self.db.messages[self.tx[i].message];
                let sig = msg
                    .signals
                    .iter()
                    .position(|s| s.name == *signal)
                    .ok_or_else(|| InjectError::NoSignal {
                        message: message.clone(),
                        signal: signal.clone(),
                    })?;
                // A value the DBC cannot encode would stop the message
                // (every frame refused by the encoder): refused here, and
                // nothing changes (issue 25).
                let opts = EncodeOptions {
                    check_physical_range: false,
                    fill_missing: true,
                };
                if let Err(e) = encode_signal(&msg.signals[sig], Value::Float(*value), opts) {
                    return Err(InjectError::Unencodable {
                        message: message.clone(),
                        signal: signal.clone(),
                        why: e.to_string(),
                    });
                }
                let holds = &mut self.tx[i].faults.holds;
                holds.retain(|(s, _)| *s != sig);
                holds.push((sig, *value));
                format!("{message}.{signal} held at {value}")
            }
            Command::ClutchTemp(degc) => {
                let oil = self.core.output(Output::OilTempDegc);
                self.core.set_temperatures(*degc, oil);
                format!("clutch at {degc} degC")
            }
            Command::Actuator(a) => self.inject_actuator(*a),
            Command::Clear(None) => {
                for t in &mut self.tx {
                    t.faults = TxFaults::default();
                }
                *self.core.actuator_faults_mut() = ActuatorFaults::default();
                "all injections cleared".into()
            }
            Command::Clear(Some(m)) => {
                let i = find(&mut self.tx, m)?;
                self.tx[i].faults = TxFaults::default();
                format!("{m}: injections cleared")
            }
        };
        self.injections.push((now_s, reply.clone()));
        self.notes
            .push(Note::new(Level::Warn, format!("fault injection: {reply}")));
        Ok(reply)
    }

    /// An actuator fault put into the plant (the monitors must find it).
    fn inject_actuator(&mut self, a: ActuatorInjection) -> String {
        let f = self.core.actuator_faults_mut();
        match a {
            ActuatorInjection::ClutchStuck => f.clutch_stuck = true,
            ActuatorInjection::ClutchSlow(x) => f.clutch_speed_factor = x,
            ActuatorInjection::ShiftStuck => f.shift_stuck = true,
            ActuatorInjection::ShiftSlow(x) => f.shift_speed_factor = x,
            ActuatorInjection::Pressure(x) => f.pressure_fraction = x,
            ActuatorInjection::ClutchSensor(mm) => f.clutch_sensor_offset_mm = mm,
            ActuatorInjection::ShiftSensor(mm) => f.shift_sensor_offset_mm = mm,
            ActuatorInjection::Healthy => *f = ActuatorFaults::default(),
        }
        format!("actuators: {}", describe_actuator_faults(f))
    }

    /// The injections in force, one per line.
    pub(super) fn injection_list(&self) -> String {
        let mut s = String::new();
        for t in self.tx.iter().filter(|t| t.faults.any()) {
            let f = &t.faults;
            let msg = &self.db.messages[t.message];
            let mut what = Vec::new();
            if f.stop {
                what.push("stopped".to_string());
            }
            if f.freeze_counter {
                what.push("counter frozen".into());
            }
            if f.corrupt_crc {
                what.push("checksum corrupted".into());
            }
            if f.delay_s > 0.0 {
                what.push(format!("delayed {:.0} ms", f.delay_s * 1e3));
            }
            for (sig, v) in &f.holds {
                what.push(format!("{} held at {v}", msg.signals[*sig].name));
            }
            let _ = writeln!(s, "{}: {}", msg.name, what.join(", "));
        }
        let f = self.core.actuator_faults();
        if *f != ActuatorFaults::default() {
            let _ = writeln!(s, "actuators: {}", describe_actuator_faults(f));
        }
        if s.is_empty() {
            s.push_str("no injections\n");
        }
        s
    }

    /// Restarts the transmit schedule at `now_s` (all messages due now).
    pub fn start_schedule(&mut self, now_s: f64) {
        for t in &mut self.tx {
            t.next_due_s = now_s;
        }
        self.restart_supervision(now_s);
        if let Some(c) = &mut self.claim {
            c.start();
        }
        if let Some(r) = &mut self.ec1 {
            r.restart(now_s);
        }
    }

    /// Counts a frame the bus refused to send (interface down, buffer full).
    pub fn count_send_failure(&mut self, id: FrameId) {
        if let Some(t) = self
            .tx
            .iter_mut()
            .find(|t| self.db.messages[t.message].id == id)
        {
            t.stats.sent = t.stats.sent.saturating_sub(1);
            t.stats.encode_errors += 1;
        }
    }
}

/// The actuator faults in force, in words.
#[allow(clippy::float_cmp)] // injected values against the healthy defaults, exactly
fn describe_actuator_faults(f: &ActuatorFaults) -> String {
    let h = ActuatorFaults::default();
    let mut what = Vec::new();
    if f.clutch_stuck {
        what.push("clutch stuck".to_string());
    }
    if f.clutch_speed_factor != h.clutch_speed_factor {
        what.push(format!("clutch at {} of its speed", f.clutch_speed_factor));
    }
    if f.shift_stuck {
        what.push("shift stuck".into());
    }
    if f.shift_speed_factor != h.shift_speed_factor {
        what.push(format!("shift at {} of its speed", f.shift_speed_factor));
    }
    if f.pressure_fraction != h.pressure_fraction {
        what.push(format!("pressure at {} of nominal", f.pressure_fraction));
    }
    if f.clutch_sensor_offset_mm != 0.0 {
        what.push(format!("clutch sensor {:+} mm", f.clutch_sensor_offset_mm));
    }
    if f.shift_sensor_offset_mm != 0.0 {
        what.push(format!("shift sensor {:+} mm", f.shift_sensor_offset_mm));
    }
    if what.is_empty() {
        "healthy".into()
    } else {
        what.join(", ")
    }
}
