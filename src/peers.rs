//! The bench's other nodes, speaking only the DBC contract: the simulated
//! engine ECU (`tcu-emu ecm`) and the driver tool (`tcu-emu drive`). Pure:
//! frames and time in, frames out; the daemon's runner owns the socket.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::Arc;

use crate::bus::{Frame, Peer};
use crate::closed_loop::Cycle;
use crate::dbc::{Database, EncodeOptions, FrameId, Value};
use crate::e2e::{self, CounterState};
use crate::engine::{Engine, EngineParams, TorqueRequest};

const RAD_S_PER_RPM: f64 = 2.0 * std::f64::consts::PI / 60.0;

/// A message of the contract, located once.
struct Msg {
    index: usize,
    id: FrameId,
    data_id: Option<u16>,
}

fn locate(db: &Database, name: &str, signals: &[&str]) -> Result<Msg, String> {
    let (index, m) = db
        .messages
        .iter()
        .enumerate()
        .find(|(_, m)| m.name == name)
        .ok_or_else(|| {
            format!(
                "{}: no message {name} (the contract of dbc/tcu.dbc is needed)",
                db.path.display()
            )
        })?;
    for s in signals {
        if m.signal(s).is_none() {
            return Err(format!(
                "{}: message {name} has no signal {s}",
                db.path.display()
            ));
        }
    }
    Ok(Msg {
        index,
        id: m.id,
        data_id: m
            .attribute("E2EDataID")
            .filter(|v| *v > 0.0)
            .map(|v| v as u16),
    })
}

fn encode(db: &Database, msg: &Msg, values: &[(&str, f64)], counter: Option<u8>) -> Option<Frame> {
    let m = &db.messages[msg.index];
    let mut map: HashMap<String, Value> = HashMap::new();
    for (k, v) in values {
        if let Some(s) = m.signal(k) {
            let v = if s.has_phys_range() {
                v.clamp(s.minimum, s.maximum)
            } else {
                *v
            };
            map.insert((*k).to_string(), Value::Float(v));
        }
    }
    if let Some(c) = counter {
        map.insert("Counter".into(), Value::Int(i128::from(c)));
    }
    let mut data = m
        .encode(
            &map,
            EncodeOptions {
                check_physical_range: false,
                fill_missing: true,
            },
        )
        .ok()?;
    if let Some(did) = msg.data_id {
        data[0] = e2e::crc8(did, &data, 0);
    }
    Some(Frame {
        id: m.id,
        data,
        fd: m.fd,
    })
}

fn decode(db: &Database, msg: &Msg, data: &[u8]) -> Option<HashMap<String, f64>> {
    let m = &db.messages[msg.index];
    let vals = m.decode(data).ok()?;
    Some(
        vals.into_iter()
            .map(|(i, v)| (m.signals[i].name.clone(), v.as_f64()))
            .collect(),
    )
}

/// Receive counts of one peer.
#[derive(Clone, Debug, Default)]
struct Counts {
    received: HashMap<String, u64>,
    dropped: HashMap<String, u64>,
    sent: HashMap<String, u64>,
}

impl Counts {
    fn text(&self) -> String {
        let mut names: Vec<&String> = self
            .received
            .keys()
            .chain(self.dropped.keys())
            .chain(self.sent.keys())
            .collect();
        names.sort();
        names.dedup();
        let mut out = String::new();
        for n in names {
            let _ = writeln!(
                out,
                "{n}: sent {} received {} dropped {}",
                self.sent.get(n).unwrap_or(&0),
                self.received.get(n).unwrap_or(&0),
                self.dropped.get(n).unwrap_or(&0)
            );
        }
        out
    }
}

/// The simulated engine ECU: reads the plant's engine speed, the driver's
/// pedal and the TCU's torque request; sends `ECM_Torque` (10 ms) and
/// `ECM_Limits` (100 ms) with Counter and CRC.
pub struct EcmPeer {
    db: Arc<Database>,
    engine: Engine,
    plant: Msg,
    pedal_msg: Msg,
    request_msg: Msg,
    torque: Msg,
    limits: Msg,
    speed_rad_s: f64,
    pedal_pct: f64,
    request: TorqueRequest,
    last_request_s: f64,
    request_counter: CounterState,
    next_torque_s: f64,
    next_limits_s: f64,
    last_step_s: Option<f64>,
    counter_torque: u8,
    counter_limits: u8,
    counts: Counts,
    last_log_s: f64,
}

impl EcmPeer {
    pub fn new(db: Arc<Database>, params: EngineParams) -> Result<Self, String> {
        params.validate()?;
        let plant = locate(&db, "PLANT_Engine", &["EngineSpeed"])?;
        let pedal_msg = locate(&db, "DRV_Pedal", &["PedalPosition"])?;
        let request_msg = locate(
            &db,
            "TCU_TorqueRequest",
            &[
                "TorqueRequestMode",
                "TorqueRequestLimit",
                "EngineSpeedRequest",
                "CRC",
                "Counter",
            ],
        )?;
        let torque = locate(
            &db,
            "ECM_Torque",
            &[
                "EngineTorqueActual",
                "EngineTorqueDriverDemand",
                "EngineTorqueLoss",
                "AcceleratorPedal",
                "Kickdown",
                "EngineRunning",
                "Counter",
                "CRC",
            ],
        )?;
        let limits = locate(
            &db,
            "ECM_Limits",
            &[
                "EngineTorqueMax",
                "IdleSpeedTarget",
                "CoolantTemp",
                "Counter",
                "CRC",
            ],
        )?;
        let idle = params.idle_rpm * RAD_S_PER_RPM;
        Ok(Self {
            db,
            engine: Engine::new(params),
            plant,
            pedal_msg,
            request_msg,
            torque,
            limits,
            speed_rad_s: idle,
            pedal_pct: 0.0,
            request: TorqueRequest::None,
            last_request_s: f64::NEG_INFINITY,
            request_counter: CounterState::default(),
            next_torque_s: 0.0,
            next_limits_s: 0.0,
            last_step_s: None,
            counter_torque: 0,
            counter_limits: 0,
            counts: Counts::default(),
            last_log_s: f64::NEG_INFINITY,
        })
    }

    fn drop_frame(&mut self, now_s: f64, name: &str, why: &str) -> Option<String> {
        *self.counts.dropped.entry(name.into()).or_default() += 1;
        (now_s - self.last_log_s >= 1.0).then(|| {
            self.last_log_s = now_s;
            format!("dropped {name}: {why}")
        })
    }
}

impl Peer for EcmPeer {
    fn rx_ids(&self) -> Vec<FrameId> {
        vec![self.plant.id, self.pedal_msg.id, self.request_msg.id]
    }

    fn on_frame(&mut self, now_s: f64, frame: &Frame) -> Option<String> {
        if frame.id == self.plant.id {
            let v = decode(&self.db, &self.plant, &frame.data)?;
            self.speed_rad_s = v.get("EngineSpeed").copied().unwrap_or(0.0) * RAD_S_PER_RPM;
            *self
                .counts
                .received
                .entry("PLANT_Engine".into())
                .or_default() += 1;
        } else if frame.id == self.pedal_msg.id {
            let v = decode(&self.db, &self.pedal_msg, &frame.data)?;
            self.pedal_pct = v.get("PedalPosition").copied().unwrap_or(0.0);
            *self.counts.received.entry("DRV_Pedal".into()).or_default() += 1;
        } else if frame.id == self.request_msg.id {
            let size = self.db.messages[self.request_msg.index].size;
            if frame.data.len() != size {
                return self.drop_frame(now_s, "TCU_TorqueRequest", "wrong length");
            }
            if let Some(did) = self.request_msg.data_id
                && frame.data[0] != e2e::crc8(did, &frame.data, 0)
            {
                return self.drop_frame(now_s, "TCU_TorqueRequest", "bad CRC");
            }
            let Some(v) = decode(&self.db, &self.request_msg, &frame.data) else {
                return self.drop_frame(now_s, "TCU_TorqueRequest", "cannot decode");
            };
            if now_s - self.last_request_s > 0.05 {
                self.request_counter.reset();
            }
            if !self
                .request_counter
                .check(v.get("Counter").copied().unwrap_or(0.0) as u8, 3)
                .accepted()
            {
                return self.drop_frame(now_s, "TCU_TorqueRequest", "counter");
            }
            self.request = match v.get("TorqueRequestMode").copied().unwrap_or(0.0).round() as i64 {
                1 => TorqueRequest::Limit(v.get("TorqueRequestLimit").copied().unwrap_or(0.0)),
                2 => TorqueRequest::Speed(v.get("EngineSpeedRequest").copied().unwrap_or(0.0)),
                _ => TorqueRequest::None,
            };
            self.last_request_s = now_s;
            *self
                .counts
                .received
                .entry("TCU_TorqueRequest".into())
                .or_default() += 1;
        }
        None
    }

    fn tick(&mut self, now_s: f64, out: &mut Vec<Frame>) {
        if now_s + 1e-9 >= self.next_torque_s {
            self.next_torque_s += 0.01;
            let dt = self
                .last_step_s
                .map_or(0.01, |l| (now_s - l).clamp(0.0, 0.1));
            self.last_step_s = Some(now_s);
            // A TCU gone silent for 50 ms no longer limits the engine.
            let request = if now_s - self.last_request_s > 0.05 {
                TorqueRequest::None
            } else {
                self.request
            };
            let r = self
                .engine
                .step(dt, self.speed_rad_s, self.pedal_pct, request);
            let values = [
                ("EngineTorqueActual", r.torque_actual_nm),
                ("EngineTorqueDriverDemand", r.torque_driver_demand_nm),
                ("EngineTorqueLoss", r.torque_loss_nm),
                ("AcceleratorPedal", r.pedal_pct),
                ("Kickdown", f64::from(u8::from(r.kickdown))),
                ("EngineRunning", f64::from(u8::from(r.running))),
            ];
            if let Some(f) = encode(&self.db, &self.torque, &values, Some(self.counter_torque)) {
                out.push(f);
                self.counter_torque = (self.counter_torque + 1) & 0x0F;
                *self.counts.sent.entry("ECM_Torque".into()).or_default() += 1;
            }
            if now_s + 1e-9 >= self.next_limits_s {
                self.next_limits_s += 0.1;
                let values = [
                    ("EngineTorqueMax", r.torque_max_nm),
                    ("IdleSpeedTarget", r.idle_target_rpm),
                    ("CoolantTemp", 90.0),
                ];
                if let Some(f) = encode(&self.db, &self.limits, &values, Some(self.counter_limits))
                {
                    out.push(f);
                    self.counter_limits = (self.counter_limits + 1) & 0x0F;
                    *self.counts.sent.entry("ECM_Limits".into()).or_default() += 1;
                }
            }
        }
    }

    fn summary(&self) -> String {
        self.counts.text()
    }
}

/// The driver tool: replays a cycle as `DRV_Controls` (100 ms and on
/// change) and `DRV_Pedal` (10 ms), and shows the TCU's status.
pub struct DriverPeer {
    db: Arc<Database>,
    cycle: Cycle,
    controls: Msg,
    pedal: Msg,
    status_msgs: Vec<Msg>,
    start_s: Option<f64>,
    next_pedal_s: f64,
    next_controls_s: f64,
    counter_controls: u8,
    counter_pedal: u8,
    last_controls: Option<(f64, bool, bool, bool)>,
    status: HashMap<String, f64>,
    now_s: f64,
    counts: Counts,
}

impl DriverPeer {
    pub fn new(db: Arc<Database>, cycle: Cycle) -> Result<Self, String> {
        let controls = locate(
            &db,
            "DRV_Controls",
            &[
                "SelectorRequest",
                "PaddleUp",
                "PaddleDown",
                "BrakePressed",
                "Counter",
            ],
        )?;
        let pedal = locate(&db, "DRV_Pedal", &["PedalPosition", "Counter"])?;
        let status_msgs = vec![
            locate(
                &db,
                "TCU_Status",
                &["GearActual", "ShiftPhase", "SelectorPosition"],
            )?,
            locate(&db, "TCU_Speeds", &["InputShaftSpeed", "VehicleSpeed"])?,
            locate(&db, "PLANT_Engine", &["EngineSpeed"])?,
            locate(&db, "ECM_Torque", &["EngineTorqueActual"])?,
        ];
        Ok(Self {
            db,
            cycle,
            controls,
            pedal,
            status_msgs,
            start_s: None,
            next_pedal_s: 0.0,
            next_controls_s: 0.0,
            counter_controls: 0,
            counter_pedal: 0,
            last_controls: None,
            status: HashMap::new(),
            now_s: 0.0,
            counts: Counts::default(),
        })
    }
}

impl Peer for DriverPeer {
    fn rx_ids(&self) -> Vec<FrameId> {
        self.status_msgs.iter().map(|m| m.id).collect()
    }

    fn on_frame(&mut self, _now_s: f64, frame: &Frame) -> Option<String> {
        let msg = self.status_msgs.iter().find(|m| m.id == frame.id)?;
        if let Some(v) = decode(&self.db, msg, &frame.data) {
            self.status.extend(v);
        }
        None
    }

    fn tick(&mut self, now_s: f64, out: &mut Vec<Frame>) {
        self.now_s = now_s;
        let start = *self.start_s.get_or_insert(now_s);
        let t = now_s - start;
        if t > self.cycle.duration_s {
            return;
        }
        let d = self.cycle.at(t);
        if now_s + 1e-9 >= self.next_pedal_s {
            self.next_pedal_s += 0.01;
            if let Some(f) = encode(
                &self.db,
                &self.pedal,
                &[("PedalPosition", d.pedal_pct)],
                Some(self.counter_pedal),
            ) {
                out.push(f);
                self.counter_pedal = (self.counter_pedal + 1) & 0x0F;
                *self.counts.sent.entry("DRV_Pedal".into()).or_default() += 1;
            }
        }
        let controls = (
            f64::from(d.selector as u8),
            d.paddle_up,
            d.paddle_down,
            d.brake,
        );
        if now_s + 1e-9 >= self.next_controls_s || self.last_controls != Some(controls) {
            self.next_controls_s = now_s + 0.1;
            self.last_controls = Some(controls);
            let values = [
                ("SelectorRequest", controls.0),
                ("PaddleUp", f64::from(u8::from(controls.1))),
                ("PaddleDown", f64::from(u8::from(controls.2))),
                ("BrakePressed", f64::from(u8::from(controls.3))),
            ];
            if let Some(f) = encode(
                &self.db,
                &self.controls,
                &values,
                Some(self.counter_controls),
            ) {
                out.push(f);
                self.counter_controls = (self.counter_controls + 1) & 0x0F;
                *self.counts.sent.entry("DRV_Controls".into()).or_default() += 1;
            }
        }
    }

    fn summary(&self) -> String {
        self.counts.text()
    }

    fn finished(&self) -> bool {
        self.start_s
            .is_some_and(|s| self.now_s - s > self.cycle.duration_s + 0.2)
    }

    fn status(&self) -> Option<String> {
        let g = |k: &str| self.status.get(k).copied();
        let gear = match g("GearActual")? as i64 {
            0 => "N".to_string(),
            7 => "R".to_string(),
            k => k.to_string(),
        };
        let sel = ["P", "R", "N", "D", "M"]
            .get(g("SelectorPosition").unwrap_or(2.0) as usize)
            .copied()
            .unwrap_or("?");
        let t = self.start_s.map_or(0.0, |s| self.now_s - s);
        Some(format!(
            "t={t:6.1}s sel={sel} gear={gear} phase={} engine={:5.0} rpm input={:5.0} rpm v={:5.1} km/h torque={:5.1} Nm",
            g("ShiftPhase").unwrap_or(0.0),
            g("EngineSpeed").unwrap_or(0.0),
            g("InputShaftSpeed").unwrap_or(0.0),
            g("VehicleSpeed").unwrap_or(0.0),
            g("EngineTorqueActual").unwrap_or(0.0),
        ))
    }
}
