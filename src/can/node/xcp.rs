//! The TCU's XCP slave: its registry (what the plant, the strategy and the
//! node let a master measure and calibrate), the values filled each
//! control step, DAQ at the event channels, and calibration taken whole
//! at the next step. Pure: the daemon carries the packets (CAN frames on
//! the bus; UDP datagrams through [`Node::on_xcp`]).

use super::Node;
use crate::bus::Frame;
use crate::can::peer::{Level, Note};
use crate::can::xcp::{
    CAL_LOG_KEPT, CalChange, EVENT_10MS, EVENT_SHIFT, EVENT_STEP, Source, Target, Via, XcpNode,
    XcpSettings, ecu_page_bytes, page_params,
};
use crate::dbc::FrameId;
use crate::e2e::receive::SmState;
use crate::model::driveline::DrivelineOutputs;
use crate::model::thermal::ThermalParams;
use crate::tcu::core::Output;
use crate::tcu::strategy::StrategyParams;
use crate::xcp::registry::{Axis, Registry, Shape, Spec};

const PHASES: &[(u32, &str)] = &[
    (0, "None"),
    (1, "TorqueOffClutchOpen"),
    (2, "Synchronize"),
    (3, "ClutchClose"),
];
const GEARS: &[(u32, &str)] = &[
    (0, "N"),
    (1, "1"),
    (2, "2"),
    (3, "3"),
    (4, "4"),
    (5, "5"),
    (6, "6"),
    (7, "R"),
];
const SELECTOR: &[(u32, &str)] = &[(0, "P"), (1, "R"), (2, "N"), (3, "D"), (4, "M")];
const REQUEST: &[(u32, &str)] = &[(0, "None"), (1, "TorqueLimit"), (2, "SpeedControl")];
const CLUTCH: &[(u32, &str)] = &[(0, "Open"), (1, "Slipping"), (2, "Locked")];
const E2E: &[(u32, &str)] = &[(0, "NoData"), (1, "Init"), (2, "Valid"), (3, "Invalid")];
const FLAG: &[(u32, &str)] = &[(0, "false"), (1, "true")];

/// A scalar calibration of the strategy: name, unit, limits, field, what.
type StrategyValue = (
    &'static str,
    &'static str,
    f64,
    f64,
    fn(&mut StrategyParams) -> &mut f64,
    &'static str,
);

fn strategy_values() -> Vec<StrategyValue> {
    vec![
        (
            "Strategy.ClutchKp_per_nm",
            "1/Nm",
            0.0,
            0.05,
            |p| &mut p.clutch_kp_per_nm,
            "K_p of the clutch law r_c = K_p (C_p + b_c - C_r) + f_T(C_r - b_c)",
        ),
        (
            "Strategy.SlipGain_nm_s_rad",
            "Nm s/rad",
            0.0,
            5.0,
            |p| &mut p.slip_gain_nm_s_rad,
            "phase III: clutch torque per rad/s of slip above C_r",
        ),
        (
            "Strategy.ClutchMargin_nm",
            "Nm",
            0.0,
            200.0,
            |p| &mut p.clutch_margin_nm,
            "clutch capacity above the engine torque when locked",
        ),
        (
            "Strategy.ClutchCapacityFactor",
            "",
            1.0,
            3.0,
            |p| &mut p.clutch_capacity_factor,
            "locked clutch capacity over the engine's maximum torque",
        ),
        (
            "Strategy.SyncTolerance_rad_s",
            "rad/s",
            0.1,
            50.0,
            |p| &mut p.sync_tolerance_rad_s,
            "phase II: slip below which the synchronizer is taken as matched",
        ),
        (
            "Strategy.RevMatchBand_rad_s",
            "rad/s",
            1.0,
            100.0,
            |p| &mut p.rev_match_band_rad_s,
            "engine speed band around w_oby for the speed request",
        ),
        (
            "Strategy.LockSlip_rad_s",
            "rad/s",
            0.1,
            50.0,
            |p| &mut p.lock_slip_rad_s,
            "phase III ends below this slip",
        ),
        (
            "Strategy.TorqueRampDown_s",
            "s",
            0.01,
            2.0,
            |p| &mut p.torque_ramp_down_s,
            "phase I torque ramp",
        ),
        (
            "Strategy.TorqueRampUp_s",
            "s",
            0.01,
            2.0,
            |p| &mut p.torque_ramp_up_s,
            "after phase III: torque ramp back",
        ),
        (
            "Strategy.SlipCloseTimeConstant_s",
            "s",
            0.01,
            2.0,
            |p| &mut p.slip_close_time_constant_s,
            "phase III: slowest slip closing",
        ),
        (
            "Strategy.MinTimeBetweenShifts_s",
            "s",
            0.0,
            10.0,
            |p| &mut p.min_time_between_shifts_s,
            "no shift sooner after one",
        ),
    ]
}

type ThermalValue = (
    &'static str,
    &'static str,
    f64,
    f64,
    fn(&mut ThermalParams) -> &mut f64,
);

fn thermal_values() -> Vec<ThermalValue> {
    vec![
        (
            "Thermal.ClutchHeatCapacity_j_k",
            "J/K",
            100.0,
            100_000.0,
            |p| &mut p.clutch_heat_capacity_j_k,
        ),
        ("Thermal.ClutchToOil_w_k", "W/K", 0.1, 1000.0, |p| {
            &mut p.clutch_to_oil_w_k
        }),
        (
            "Thermal.OilHeatCapacity_j_k",
            "J/K",
            100.0,
            100_000.0,
            |p| &mut p.oil_heat_capacity_j_k,
        ),
        ("Thermal.OilToAmbient_w_k", "W/K", 0.1, 1000.0, |p| {
            &mut p.oil_to_ambient_w_k
        }),
        ("Thermal.ClutchLimit_degc", "degC", 50.0, 500.0, |p| {
            &mut p.clutch_limit_degc
        }),
        ("Thermal.ClutchRecover_degc", "degC", 20.0, 500.0, |p| {
            &mut p.clutch_recover_degc
        }),
        ("Thermal.OilLimit_degc", "degC", 50.0, 250.0, |p| {
            &mut p.oil_limit_degc
        }),
        ("Thermal.OilRecover_degc", "degC", 20.0, 250.0, |p| {
            &mut p.oil_recover_degc
        }),
    ]
}

/// The XCP slave of `node`: its registry of the plant, strategy and
/// messages, the configuration's values as the reference page.
pub(super) fn xcp_node(node: &Node, settings: &XcpSettings, seed_entropy: [u8; 32]) -> XcpNode {
    let (registry, sources, targets) = registry_of(node);
    let forward = node.core.strategy_params().upshift_kmh.len() + 1;
    let mut reference = vec![0; registry.calibration_size()];
    write_page(&registry, &targets, node, &mut reference);
    XcpNode::new(
        (registry, sources, targets),
        reference,
        forward,
        settings,
        seed_entropy,
    )
}

/// The configuration's values into `page` (the reference page).
fn write_page(registry: &Registry, targets: &[Target], node: &Node, page: &mut [u8]) {
    let mut s = node.core.strategy_params().clone();
    let mut t = node.core.thermal_params().clone();
    for (e, target) in registry.characteristics.iter().zip(targets) {
        let values: Vec<f64> = match *target {
            Target::Upshift => s.upshift_kmh.iter().flatten().copied().collect(),
            Target::Downshift => s.downshift_kmh.iter().flatten().copied().collect(),
            Target::PhaseTimeout => s.phase_timeout_s.to_vec(),
            Target::Strategy(f) => vec![*f(&mut s)],
            Target::Thermal(f) => vec![*f(&mut t)],
        };
        let span = e.span(crate::xcp::registry::CALIBRATION_BASE);
        let size = e.dtype.size();
        for (k, v) in values.into_iter().enumerate() {
            let at = span.start + k * size;
            e.dtype.encode(v, &mut page[at..at + size]);
        }
    }
}

#[allow(clippy::too_many_lines)] // the list itself
pub(super) fn registry_of(node: &Node) -> (Registry, Vec<Source>, Vec<Target>) {
    let mut r = Registry::default();
    let mut src = Vec::new();
    let mut m = |r: &mut Registry, spec: Spec, s: Source| {
        r.measure(spec);
        src.push(s);
    };
    let speed = |name: &str, what: &str| Spec::float(name, "rad/s", -2000.0, 2000.0).describe(what);
    let plant = &node.core.transmission().plant;
    m(
        &mut r,
        speed("Plant.w_e_rad_s", "engine speed w_e"),
        Source::EngineRadS,
    );
    m(
        &mut r,
        speed("Plant.w_p_rad_s", "primary (input) shaft speed w_p"),
        Source::PrimaryRadS,
    );
    m(
        &mut r,
        speed("Plant.w_s_rad_s", "secondary (output) shaft speed w_s"),
        Source::SecondaryRadS,
    );
    m(
        &mut r,
        speed(
            "Plant.w_s_geared_rad_s",
            "w_s times the ratio of the gear engaged (0 in neutral): w_p's speed when locked",
        ),
        Source::SecondaryGearedRadS,
    );
    m(
        &mut r,
        speed("Plant.w_wheel_rad_s", "wheel speed"),
        Source::WheelRadS,
    );
    m(
        &mut r,
        Spec::float("Plant.VehicleSpeed_kmh", "km/h", 0.0, 400.0).describe("vehicle speed"),
        Source::Output(Output::VehicleSpeedKmh),
    );
    m(
        &mut r,
        Spec::float("Plant.ClutchTorque_nm", "Nm", -2000.0, 2000.0)
            .describe("torque through the clutch (C_p sensor)"),
        Source::Output(Output::ClutchTorqueNm),
    );
    m(
        &mut r,
        Spec::float("Plant.DamperTorque_nm", "Nm", -2000.0, 2000.0).describe("damper torque C_p"),
        Source::DamperNm,
    );
    m(
        &mut r,
        Spec::float("Plant.ClutchEngagement", "", 0.0, 1.0)
            .describe("clutch engagement (0 open .. 1 closed)"),
        Source::ClutchEngagement,
    );
    m(
        &mut r,
        Spec::states("Plant.ClutchState", "ClutchState", CLUTCH)
            .describe("open, slipping or locked"),
        Source::Output(Output::ClutchState),
    );
    for (i, g) in plant.params.gearbox.gears.iter().enumerate() {
        m(
            &mut r,
            Spec::float(
                format!("Plant.Sync{}_slip_rad_s", g.name),
                "rad/s",
                -2000.0,
                2000.0,
            )
            .describe(format!("gear {}'s synchronizer slip", g.name)),
            Source::Slip(i),
        );
        m(
            &mut r,
            Spec::float(
                format!("Plant.Sync{}_torque_nm", g.name),
                "Nm",
                -5000.0,
                5000.0,
            )
            .describe(format!("gear {}'s synchronizer friction torque", g.name)),
            Source::SyncTorque(i),
        );
    }
    for j in 0..node.core.transmission().state.gearbox.theta.len() {
        m(
            &mut r,
            Spec::float(format!("Plant.Mesh{j}_deflection_rad"), "rad", -1.0, 1.0)
                .describe(format!("mesh {j}'s deflection (backlash position)")),
            Source::Backlash(j),
        );
    }
    for (name, o, lo, hi, unit) in [
        (
            "Plant.ClutchTemp_degc",
            Output::ClutchTempDegc,
            -40.0,
            600.0,
            "degC",
        ),
        (
            "Plant.OilTemp_degc",
            Output::OilTempDegc,
            -40.0,
            300.0,
            "degC",
        ),
        (
            "Plant.ClutchPosition_mm",
            Output::ClutchPositionMm,
            0.0,
            20.0,
            "mm",
        ),
        (
            "Plant.ShiftPosition_mm",
            Output::ShiftPositionMm,
            -20.0,
            20.0,
            "mm",
        ),
        (
            "Plant.HydraulicPressure_bar",
            Output::HydraulicPressureBar,
            0.0,
            200.0,
            "bar",
        ),
        (
            "Strategy.TorqueLimit_nm",
            Output::TorqueRequestLimitNm,
            -2000.0,
            2000.0,
            "Nm",
        ),
        (
            "Strategy.SpeedRequest_rpm",
            Output::EngineSpeedRequestRpm,
            0.0,
            10000.0,
            "rpm",
        ),
    ] {
        m(
            &mut r,
            Spec::float(name, unit, lo, hi).describe(o.key()),
            Source::Output(o),
        );
    }
    m(
        &mut r,
        Spec::float("Plant.ClutchEnergy_j", "J", 0.0, 1e9)
            .describe("friction work in the clutch since the start"),
        Source::ClutchEnergyJ,
    );
    for (name, table, rows, o) in [
        ("Strategy.Phase", "Phase", PHASES, Output::ShiftPhase),
        ("Strategy.Gear", "Gear", GEARS, Output::GearActual),
        ("Strategy.GearTarget", "Gear", GEARS, Output::GearTarget),
        (
            "Strategy.Selector",
            "Selector",
            SELECTOR,
            Output::SelectorPosition,
        ),
        (
            "Strategy.TorqueRequestMode",
            "TorqueRequest",
            REQUEST,
            Output::TorqueRequestMode,
        ),
        ("Strategy.LimpHome", "Flag", FLAG, Output::LimpHome),
        ("Strategy.ShiftActive", "Flag", FLAG, Output::ShiftActive),
    ] {
        m(
            &mut r,
            Spec::states(name, table, rows).describe(o.key()),
            Source::Output(o),
        );
    }
    m(
        &mut r,
        speed("Strategy.w_oby_rad_s", "w_oby = tau_new w_s during a shift"),
        Source::WOby,
    );
    for (name, what, s) in [
        (
            "Strategy.ClutchCommand",
            "clutch engagement commanded (0 open .. 1 closed)",
            Source::ClutchCommand,
        ),
        (
            "Strategy.r_c",
            "phase III: r_c = K_p (C_p + b_c - C_r) + f_T(C_r - b_c)",
            Source::LawRc,
        ),
        (
            "Strategy.r_c_feedback",
            "phase III: K_p (C_p + b_c - C_r)",
            Source::LawFeedback,
        ),
        (
            "Strategy.r_c_feedforward",
            "phase III: f_T(C_r - b_c)",
            Source::LawFeedforward,
        ),
    ] {
        m(&mut r, Spec::float(name, "", -10.0, 10.0).describe(what), s);
    }
    m(
        &mut r,
        Spec::float("Strategy.C_r_nm", "Nm", -2000.0, 2000.0)
            .describe("phase III: the clutch torque aimed at"),
        Source::LawCrNm,
    );
    let inputs: std::collections::BTreeSet<_> = node
        .rx
        .iter()
        .flat_map(|rx| rx.inputs.iter().map(|(_, i, _)| *i))
        .collect();
    for input in inputs {
        m(
            &mut r,
            Spec::float(format!("Input.{}", input.key()), "", -1e6, 1e6)
                .describe("as received (the TCU's units)"),
            Source::Input(input),
        );
    }
    for (slot, rx) in node.rx.iter().enumerate() {
        let name = &node.db.messages[rx.message].name;
        m(
            &mut r,
            Spec::states(format!("Rx.{name}.E2eState"), "E2eState", E2E)
                .describe("the E2E state machine"),
            Source::E2eState(slot),
        );
        m(
            &mut r,
            Spec::count(format!("Rx.{name}.Received"), "").describe("frames received"),
            Source::Received(slot),
        );
        m(
            &mut r,
            Spec::count(format!("Rx.{name}.Dropped"), "")
                .describe("frames dropped (length, E2E, decode)"),
            Source::Dropped(slot),
        );
    }
    for (slot, tx) in node.tx.iter().enumerate() {
        let name = &node.db.messages[tx.message].name;
        m(
            &mut r,
            Spec::count(format!("Tx.{name}.Sent"), "").describe("frames sent"),
            Source::TxSent(slot),
        );
        m(
            &mut r,
            Spec::count(format!("Tx.{name}.Late"), "")
                .describe("frames that left after their slot"),
            Source::TxLate(slot),
        );
    }
    for (name, unit, what, s) in [
        (
            "Node.Ticks",
            "",
            "scheduler wake-ups (told once a second)",
            Source::Ticks,
        ),
        (
            "Node.Overruns",
            "",
            "wake-ups that overran their period",
            Source::Overruns,
        ),
        (
            "Xcp.Errors",
            "",
            "XCP error packets sent",
            Source::XcpErrors,
        ),
        ("Xcp.DaqPackets", "", "DAQ packets made", Source::DaqPackets),
        (
            "Xcp.CalChanges",
            "",
            "calibration changes since the start",
            Source::CalChanges,
        ),
    ] {
        m(&mut r, Spec::count(name, unit).describe(what), s);
    }
    m(
        &mut r,
        Spec::float("Node.WorstMargin_us", "us", -1e7, 1e7)
            .describe("worst period - (latency + cost) of a wake-up"),
        Source::WorstMarginUs,
    );
    m(
        &mut r,
        Spec::float("Node.SimTrail_ms", "ms", 0.0, 1e7)
            .describe("how far simulated time trails the clock"),
        Source::SimTrailMs,
    );

    let mut targets = Vec::new();
    let sp = node.core.strategy_params();
    let rows = sp.upshift_kmh.len();
    let pedal = Axis {
        quantity: "accelerator pedal",
        unit: "%",
        points: vec![0.0, 100.0],
    };
    let gears = |first: usize| Axis {
        quantity: "gear",
        unit: "",
        points: (0..rows).map(|k| (k + first) as f64).collect(),
    };
    r.calibrate(
        Spec::float("Strategy.Upshift_kmh", "km/h", 0.0, 300.0)
            .describe("upshift speed from the gear (rows) at 0 and 100 % pedal (columns)")
            .shaped(Shape::Map {
                x: pedal.clone(),
                y: gears(1),
            }),
    );
    targets.push(Target::Upshift);
    r.calibrate(
        Spec::float("Strategy.Downshift_kmh", "km/h", 0.0, 300.0)
            .describe("downshift speed into the gear (rows) at 0 and 100 % pedal (columns)")
            .shaped(Shape::Map {
                x: pedal,
                y: gears(1),
            }),
    );
    targets.push(Target::Downshift);
    r.calibrate(
        Spec::float("Strategy.PhaseTimeout_s", "s", 0.05, 5.0)
            .describe("time limit of shift phase I, II and III")
            .shaped(Shape::Curve {
                x: Axis {
                    quantity: "phase",
                    unit: "",
                    points: vec![1.0, 2.0, 3.0],
                },
            }),
    );
    targets.push(Target::PhaseTimeout);
    for (name, unit, lo, hi, f, what) in strategy_values() {
        r.calibrate(Spec::float(name, unit, lo, hi).describe(what));
        targets.push(Target::Strategy(f));
    }
    for (name, unit, lo, hi, f) in thermal_values() {
        r.calibrate(Spec::float(name, unit, lo, hi).describe("thermal model"));
        targets.push(Target::Thermal(f));
    }
    (r, src, targets)
}

fn e2e_code(s: SmState) -> f64 {
    match s {
        SmState::NoData => 0.0,
        SmState::Init => 1.0,
        SmState::Valid => 2.0,
        SmState::Invalid => 3.0,
    }
}

/// A gear from its bus coding (0 N, 1..6, 7 R).
fn gear_of_code(code: f64) -> crate::tcu::Gear {
    use crate::tcu::Gear;
    match code.round() as i64 {
        k @ 1..=6 => Gear::Forward(k as usize - 1),
        7 => Gear::Reverse,
        _ => Gear::Neutral,
    }
}

impl Node {
    /// `w_s` times the ratio of the gear engaged, rad/s (0 in neutral).
    pub(super) fn w_s_geared_rad_s(&self, secondary_rad_s: f64) -> f64 {
        let g = gear_of_code(self.core.output(Output::GearActual));
        secondary_rad_s * self.core.transmission().gear_ratio(g)
    }

    /// The XCP slave of `settings` (its CAN IDs checked against the DBC).
    pub(super) fn attach_xcp(
        &mut self,
        settings: &XcpSettings,
        uds_entropy: [u8; 32],
    ) -> Result<(), super::NodeError> {
        let mut x = settings.clone();
        if let Some(ids) = x.can
            && let Err(e) = super::check_xcp_ids(&self.db, ids)
        {
            if x.can_configured {
                return Err(e);
            }
            self.notes.push(Note::new(
                Level::Warn,
                format!("XCP on CAN is off: {e} (set [xcp] can_id_master and can_id_slave)"),
            ));
            x.can = None;
        }
        // The XCP seeds from the UDS key, turned: not the UDS seeds.
        let mut key = uds_entropy;
        for b in &mut key {
            *b ^= 0x5A;
        }
        self.xcp = Some(xcp_node(self, &x, key));
        Ok(())
    }

    /// The XCP slave's values from this step, its calibration taken at
    /// the step's start, and its events.
    pub(super) fn xcp_before_step(&mut self, now_s: f64) {
        let Some(x) = self.xcp.as_mut() else { return };
        if !x.space.take_changed() {
            return;
        }
        let params = (self.core.strategy_params(), self.core.thermal_params());
        // The ECU's page (the master may be on the other one).
        let ecu_page = ecu_page_bytes(&x.space);
        let (s, t) = page_params(&x.space, &x.targets, &ecu_page, params);
        let changes = x.space.take_changes();
        match self.core.set_strategy_params(s) {
            Ok(()) => {
                self.core.set_thermal_params(t);
                for c in changes {
                    self.notes.push(Note::new(
                        Level::Info,
                        format!(
                            "XCP: calibration {}[{}] {} -> {}",
                            c.name, c.element, c.old, c.new
                        ),
                    ));
                    if x.log.len() == CAL_LOG_KEPT {
                        x.log.pop_front();
                    }
                    x.changes += 1;
                    x.log.push_back(CalChange {
                        at_s: now_s,
                        name: c.name,
                        element: c.element,
                        old: c.old,
                        new: c.new,
                    });
                }
            }
            Err(e) => self.notes.push(Note::new(
                Level::Warn,
                format!("XCP: calibration page refused by the strategy: {e}"),
            )),
        }
    }

    /// After the step: the measurements, and the step's events.
    pub(super) fn xcp_after_step(&mut self, now_s: f64, shifted: bool) {
        let Some(mut x) = self.xcp.take() else { return };
        x.steps += 1;
        if x.slave.connected() && x.slave.daq.running() {
            let hot = std::mem::take(&mut x.hot);
            self.fill_measurements(&mut x, Some(&hot));
            x.hot = hot;
            x.fire(EVENT_STEP, now_s);
            if x.steps.is_multiple_of(x.steps_per_10ms) {
                x.fire(EVENT_10MS, now_s);
            }
            if shifted {
                x.fire(EVENT_SHIFT, now_s);
            }
        }
        self.xcp = Some(x);
    }

    pub(super) fn source_value(
        &self,
        xcp: Option<&XcpNode>,
        source: Source,
        o: &DrivelineOutputs,
    ) -> f64 {
        let t = self.core.transmission();
        let law = t.clutch_law();
        match source {
            Source::Output(out) => self.core.output(out),
            Source::Input(i) => self.inputs.get(i).unwrap_or(0.0),
            Source::EngineRadS => o.engine_speed_rad_s,
            Source::PrimaryRadS => o.primary_speed_rad_s,
            Source::SecondaryRadS => o.secondary_speed_rad_s,
            Source::SecondaryGearedRadS => self.w_s_geared_rad_s(o.secondary_speed_rad_s),
            Source::WheelRadS => t.state.w_wheel_rad_s,
            Source::DamperNm => o.c_p_nm,
            Source::ClutchEngagement => t.state.clutch_engagement,
            Source::Slip(i) => t.state.gearbox.slips().get(i).copied().unwrap_or(0.0),
            Source::SyncTorque(i) => t
                .state
                .gearbox
                .sync_torque_nm
                .get(i)
                .copied()
                .unwrap_or(0.0),
            Source::Backlash(j) => t.state.gearbox.theta.get(j).copied().unwrap_or(0.0),
            Source::ClutchEnergyJ => self.core.clutch_energy_j(),
            Source::WOby => t.w_oby_rad_s(),
            Source::ClutchCommand => t.clutch_command(),
            Source::LawRc => law.r_c,
            Source::LawFeedback => law.feedback,
            Source::LawFeedforward => law.feedforward,
            Source::LawCrNm => law.c_r_nm,
            Source::E2eState(slot) => e2e_code(self.rx[slot].sm.state()),
            Source::Received(slot) => self.rx[slot].stats.received as f64,
            Source::Dropped(slot) => self.rx[slot].stats.dropped() as f64,
            Source::TxSent(slot) => self.tx[slot].stats.sent as f64,
            Source::TxLate(slot) => self.tx[slot].stats.late as f64,
            Source::Ticks => self.timing.ticks as f64,
            Source::Overruns => self.timing.overruns as f64,
            Source::WorstMarginUs => self.timing.worst_margin_s * 1e6,
            Source::SimTrailMs => self.timing.trail_s * 1e3,
            Source::XcpErrors => xcp.map_or(0.0, |x| x.slave.errors as f64),
            Source::DaqPackets => xcp.map_or(0.0, |x| x.slave.daq.packets as f64),
            Source::CalChanges => xcp.map_or(0.0, |x| x.changes as f64),
        }
    }

    /// An XCP command from the UDP transport; the response.
    pub fn on_xcp(&mut self, now_s: f64, packet: &[u8]) -> Option<Vec<u8>> {
        self.xcp_command(now_s, Via::Udp, packet)
    }

    pub(super) fn xcp_command(&mut self, now_s: f64, via: Via, packet: &[u8]) -> Option<Vec<u8>> {
        // Every measurement as of the last step, for an UPLOAD (the steps
        // fill only what a running DAQ list samples).
        let mut x = self.xcp.take()?;
        self.fill_measurements(&mut x, None);
        let params = (self.core.strategy_params(), self.core.thermal_params());
        let r = x.command(now_s, via, packet, params);
        x.hot = x.sampled_measurements();
        self.xcp = Some(x);
        r
    }

    /// The measurements' values now: `only` these, or all.
    fn fill_measurements(&self, x: &mut XcpNode, only: Option<&[usize]>) {
        // The plant's outputs once (they are computed from its state).
        let o = self.core.transmission().outputs();
        match only {
            Some(hot) => {
                for &i in hot {
                    let v = self.source_value(Some(x), x.sources[i], &o);
                    x.space.set_measurement(i, v);
                }
            }
            None => {
                for i in 0..x.sources.len() {
                    let v = self.source_value(Some(x), x.sources[i], &o);
                    x.space.set_measurement(i, v);
                }
            }
        }
    }

    /// An XCP command frame from the bus; the response is sent with the
    /// next frames.
    /// A frame with the master's command ID goes to the slave (`true`).
    pub(super) fn on_xcp_frame(&mut self, now_s: f64, id: FrameId, data: &[u8]) -> bool {
        if self
            .xcp
            .as_ref()
            .and_then(|x| x.can)
            .is_none_or(|(master, _)| master != id)
        {
            return false;
        }
        if let Some(r) = self.xcp_command(now_s, Via::Can, data)
            && let Some(x) = self.xcp.as_mut()
        {
            x.queue(Via::Can, r);
        }
        true
    }

    /// The CAN side's waiting packets, as frames.
    pub(super) fn xcp_can_frames(&mut self, out: &mut Vec<Frame>) {
        if let Some(x) = self.xcp.as_mut() {
            x.can_frames(out);
        }
    }

    /// The scheduler's wake-up event.
    pub(super) fn xcp_wake(&mut self, now_s: f64) {
        if let Some(x) = self.xcp.as_mut() {
            x.wake(now_s);
        }
    }

    /// The UDP side's waiting packets (DAQ).
    pub fn take_xcp_udp(&mut self, out: &mut Vec<Vec<u8>>) {
        if let Some(x) = self.xcp.as_mut() {
            x.take_udp(out);
        }
    }

    /// The scheduler's wake-up period, s: the "wake" event's cycle, in the
    /// slave and its A2L.
    pub fn set_xcp_wake_period(&mut self, wake_s: f64) {
        if let Some(x) = self.xcp.as_mut() {
            x.set_wake_period(wake_s);
        }
    }

    /// The A2L of this node's XCP slave (none without XCP).
    #[must_use]
    pub fn a2l(&self) -> Option<&str> {
        self.xcp.as_ref().map(|x| x.a2l.as_str())
    }

    /// The last calibration changes (oldest first) and how many there
    /// were since the start.
    pub fn calibration_log(&self) -> (impl Iterator<Item = &CalChange>, u64) {
        let x = self.xcp.as_ref();
        (
            x.into_iter().flat_map(|x| x.log.iter()),
            x.map_or(0, |x| x.changes),
        )
    }

    /// UDS DID `CALIBRATION_LOG`: ASCII, a line `changes N` and then one
    /// line per change, the newest last (`t_s NAME[k] old -> new`), as
    /// many of the last ones as fit in `max_bytes`.
    pub(super) fn calibration_log_text(&self, max_bytes: usize) -> Vec<u8> {
        let (log, n) = self.calibration_log();
        let lines: Vec<String> = log
            .map(|c| {
                format!(
                    "{:.3} {}[{}] {} -> {}\n",
                    c.at_s, c.name, c.element, c.old, c.new
                )
            })
            .collect();
        let mut out = format!("changes {n}\n");
        let mut room = max_bytes.saturating_sub(out.len());
        let mut keep = 0;
        for l in lines.iter().rev() {
            if l.len() > room {
                break;
            }
            room -= l.len();
            keep += 1;
        }
        for l in &lines[lines.len() - keep..] {
            out.push_str(l);
        }
        out.into_bytes()
    }
}
