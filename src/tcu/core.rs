//! The TCU's logical inputs, outputs and state. Pure: the caller hands in the
//! time and the inputs; nothing here knows DBC names, sockets or clocks.
//!
//! The core joins the shift strategy (`strategy`) and the plant (`model`,
//! through `transmission`): each
//! step the strategy decides from the latest CAN inputs and the plant's
//! sensors, and the plant advances to the time the daemon hands in. It also
//! supervises the CAN peers: an engine ECU that falls silent puts the TCU in
//! limp-home mode (and the plant sees no combustion torque).

use crate::model::actuator::{ActuatorFaults, SyncCommand};
use crate::model::driveline::Event as PlantEvent;
use crate::model::thermal::{ThermalParams, ThermalState};
use crate::model::{ClutchState, DrivelineParams};
use crate::solver::{BuildJob, Builder, Built, SolverParams};
use crate::tcu::error::TcuError;
use crate::tcu::monitor::{ActuatorFault, MonitorInputs, MonitorParams, Monitors};
use crate::tcu::strategy::{StrategyEvent, StrategyOutputs, StrategyParams};
use crate::tcu::transmission::{Readings, Transmission};
use crate::tcu::types::{GearRequest, Phase, Selector, TorqueRequest};
use crate::units::{KMH_PER_M_S, RPM_PER_RAD_S};

/// `EngineSpeedRequest` with a torque limit: no speed limit, rpm.
pub const NO_SPEED_LIMIT_RPM: f64 = 8000.0;
/// Logical inputs, named after what they mean, not after a DBC signal.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Input {
    EngineTorqueActualNm,
    EngineTorqueDriverDemandNm,
    EngineTorqueLossNm,
    AcceleratorPedalPct,
    Kickdown,
    EngineRunning,
    EngineTorqueMaxNm,
    IdleSpeedTargetRpm,
    CoolantTempDegc,
    SelectorRequest,
    PaddleUp,
    PaddleDown,
    BrakePressed,
    /// A gear asked for directly ([`GearRequest`]'s coding); it overrides
    /// `SelectorRequest` while its message is present.
    RequestedGear,
    /// The engine reference torque (J1939 EC1, SPN 544), N m: what percent
    /// torques are of.
    EngineReferenceTorqueNm,
    /// The brake pedal, % of the plant's full brake torque (a bench
    /// signal: where above 0 the plant brakes with it, else the brake
    /// switch brakes fully).
    BrakePedalPct,
}

/// Logical outputs.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Output {
    TorqueRequestMode,
    TorqueRequestLimitNm,
    EngineSpeedRequestRpm,
    GearActual,
    GearTarget,
    ShiftActive,
    ShiftPhase,
    SelectorPosition,
    ClutchState,
    LimpHome,
    SelectorRefused,
    InputShaftSpeedRpm,
    OutputShaftSpeedRpm,
    VehicleSpeedKmh,
    ClutchTorqueNm,
    OilTempDegc,
    ClutchTempDegc,
    EngineSpeedRpm,
    /// Clutch release travel from the actuator's sensor, mm (0 closed).
    ClutchPositionMm,
    /// Shift sleeve travel on the selected rail, mm (+ the rail's first
    /// gear, - its second, 0 neutral).
    ShiftPositionMm,
    /// The rail the shift finger is on (0-based).
    ShiftRail,
    /// Actuator supply pressure, bar.
    HydraulicPressureBar,
}

macro_rules! names {
    ($t:ty { $($v:ident => $n:literal),* $(,)? }) => {
        impl $t {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$t] = &[$(<$t>::$v),*];
            /// The key used in the configuration's signal table.
            #[must_use]
            pub fn key(self) -> &'static str {
                match self { $(<$t>::$v => $n),* }
            }
        }
    };
}

names!(Input {
    EngineTorqueActualNm => "engine_torque_actual_nm",
    EngineTorqueDriverDemandNm => "engine_torque_driver_demand_nm",
    EngineTorqueLossNm => "engine_torque_loss_nm",
    AcceleratorPedalPct => "accelerator_pedal_pct",
    Kickdown => "kickdown",
    EngineRunning => "engine_running",
    EngineTorqueMaxNm => "engine_torque_max_nm",
    IdleSpeedTargetRpm => "idle_speed_target_rpm",
    CoolantTempDegc => "coolant_temp_degc",
    SelectorRequest => "selector_request",
    PaddleUp => "paddle_up",
    PaddleDown => "paddle_down",
    BrakePressed => "brake_pressed",
    RequestedGear => "requested_gear",
    EngineReferenceTorqueNm => "engine_reference_torque_nm",
    BrakePedalPct => "brake_pedal_pct",
});

names!(Output {
    TorqueRequestMode => "torque_request_mode",
    TorqueRequestLimitNm => "torque_request_limit_nm",
    EngineSpeedRequestRpm => "engine_speed_request_rpm",
    GearActual => "gear_actual",
    GearTarget => "gear_target",
    ShiftActive => "shift_active",
    ShiftPhase => "shift_phase",
    SelectorPosition => "selector_position",
    ClutchState => "clutch_state",
    LimpHome => "limp_home",
    SelectorRefused => "selector_refused",
    InputShaftSpeedRpm => "input_shaft_speed_rpm",
    OutputShaftSpeedRpm => "output_shaft_speed_rpm",
    VehicleSpeedKmh => "vehicle_speed_kmh",
    ClutchTorqueNm => "clutch_torque_nm",
    OilTempDegc => "oil_temp_degc",
    ClutchTempDegc => "clutch_temp_degc",
    EngineSpeedRpm => "engine_speed_rpm",
    ClutchPositionMm => "clutch_position_mm",
    ShiftPositionMm => "shift_position_mm",
    ShiftRail => "shift_rail",
    HydraulicPressureBar => "hydraulic_pressure_bar",
});

/// The latest value of every input and when it last arrived.
#[derive(Clone, Debug)]
pub struct InputSet {
    values: Vec<Option<f64>>,
}

impl Default for InputSet {
    fn default() -> Self {
        Self {
            values: vec![None; Input::ALL.len()],
        }
    }
}

impl InputSet {
    pub fn set(&mut self, input: Input, value: f64) {
        self.values[input as usize] = Some(value);
    }

    #[must_use]
    pub fn get(&self, input: Input) -> Option<f64> {
        self.values[input as usize]
    }
}

/// Health of the CAN peers, given by the daemon from frame arrival times.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
#[allow(clippy::struct_excessive_bools)] // independent verdicts, one per peer and kind
pub struct PeerHealth {
    /// The engine ECU's torque message is lost or refused (a confirmed fault).
    pub engine_missing: bool,
    /// What is wrong with it, for the log.
    pub engine_fault: Option<&'static str>,
    /// No frame of the engine ECU's torque message has been accepted within
    /// its timeout (not debounced): the plant has no engine torque to
    /// apply. While it is false the plant applies the last accepted report,
    /// whatever the diagnosis: the TCU's limp-home does not stop the
    /// engine on the bench.
    pub engine_silent: bool,
    /// The driver controls frame has not arrived within its timeout.
    pub driver_missing: bool,
    /// The gear request's frame (TC1) has not arrived within its timeout.
    pub gear_request_missing: bool,
}

/// Parameters of the core.
#[derive(Clone, Debug, PartialEq)]
pub struct CoreParams {
    /// Oil and clutch temperature at start-up, degC. Default 60.
    pub oil_temp_degc: f64,
    /// Clutch and oil temperatures.
    pub thermal: ThermalParams,
    /// The plant: gearbox and driveline.
    pub driveline: DrivelineParams,
    /// How the plant is integrated.
    pub solver: SolverParams,
    pub strategy: StrategyParams,
    /// The actuator monitors' thresholds (`[monitors]`).
    pub monitors: MonitorParams,
}

impl Default for CoreParams {
    fn default() -> Self {
        Self {
            oil_temp_degc: 60.0,
            thermal: ThermalParams::default(),
            driveline: DrivelineParams::default(),
            solver: SolverParams::default(),
            strategy: StrategyParams::default(),
            monitors: MonitorParams::default(),
        }
    }
}

/// An event the core reports (the daemon logs them).
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    LimpHomeEntered {
        reason: &'static str,
    },
    LimpHomeLeft,
    SelectorChanged {
        from: Selector,
        to: Selector,
    },
    Strategy(StrategyEvent),
    /// The plant's state left the physical range (reported once; the TCU
    /// keeps running on what the plant gives).
    PlantDiverged {
        what: String,
    },
    /// Above its temperature limit.
    OverTemperature {
        what: Hot,
        degc: f64,
    },
    /// An actuator monitor qualified a fault (`failed`) or healed it.
    Actuator {
        fault: ActuatorFault,
        failed: bool,
    },
    /// Back below its recovery temperature.
    Cooled {
        what: Hot,
        degc: f64,
    },
}

/// What is too hot.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Hot {
    Clutch,
    Oil,
}

/// Most simulated time the plant advances in one control step, s.
const MAX_PLANT_STEP_S: f64 = 0.005;

/// The TCU's state: the strategy and the plant it controls.
#[allow(clippy::struct_excessive_bools)] // independent states: limp-home, divergence, two temperatures
pub struct Tcu {
    params: CoreParams,
    limp_home: bool,
    outputs: Vec<f64>,
    box_: Transmission,
    last_now_s: Option<f64>,
    /// Elapsed time not yet simulated (less than one plant piece), s.
    plant_debt_s: f64,
    /// Elapsed time never simulated (ticks more than `MAX_PLANT_STEP_S`
    /// apart), s.
    plant_dropped_s: f64,
    selector: Selector,
    plant_events: Vec<PlantEvent>,
    diverged: bool,
    /// Clutch and oil temperatures, and the clutch's friction work.
    thermal: ThermalState,
    clutch_hot: bool,
    oil_hot: bool,
    /// The actuator monitors, and their changes of the last step.
    monitors: Monitors,
    monitor_changes: Vec<(ActuatorFault, bool)>,
}

impl Tcu {
    /// The plant starts at rest with the engine at idle and the box in neutral.
    pub fn new(params: CoreParams) -> Result<Self, TcuError> {
        let box_ = Transmission::new(&params.driveline, &params.solver, params.strategy.clone())?;
        let thermal = ThermalState::at(params.oil_temp_degc);
        let mut tcu = Self {
            params,
            limp_home: false,
            outputs: vec![0.0; Output::ALL.len()],
            box_,
            last_now_s: None,
            plant_debt_s: 0.0,
            plant_dropped_s: 0.0,
            selector: Selector::N,
            plant_events: Vec::new(),
            diverged: false,
            thermal,
            clutch_hot: false,
            oil_hot: false,
            monitors: Monitors::default(),
            monitor_changes: Vec::new(),
        };
        tcu.set(Output::OilTempDegc, tcu.params.oil_temp_degc);
        tcu.set(Output::ClutchTempDegc, tcu.params.oil_temp_degc);
        tcu.set(Output::SelectorPosition, f64::from(Selector::N as u8));
        tcu.set(
            Output::EngineSpeedRpm,
            tcu.box_.state.w_engine_rad_s * RPM_PER_RAD_S,
        );
        Ok(tcu)
    }

    fn set(&mut self, o: Output, v: f64) {
        self.outputs[o as usize] = v;
    }

    #[allow(clippy::too_many_lines)] // inputs, strategy, plant, outputs: one step in order
    /// One control step at time `now_s` (seconds, monotonic, from the daemon):
    /// the strategy decides from the latest inputs, the plant advances to `now_s`.
    pub fn step(&mut self, now_s: f64, inputs: &InputSet, health: PeerHealth) -> Vec<Event> {
        let mut events = Vec::new();
        let limp = health.engine_missing;
        if limp != self.limp_home {
            self.limp_home = limp;
            events.push(if limp {
                Event::LimpHomeEntered {
                    reason: health.engine_fault.unwrap_or("engine ECU frames missing"),
                }
            } else {
                Event::LimpHomeLeft
            });
        }
        // On a machine too slow for the plant, simulated time falls behind
        // rather than piling a long catch-up into one tick (which would delay
        // every frame after it).
        let elapsed = self.last_now_s.map_or(0.0, |l| (now_s - l).max(0.0));
        let dt = elapsed.min(MAX_PLANT_STEP_S);
        self.plant_dropped_s += elapsed - dt;
        self.last_now_s = Some(now_s);
        let get = |i: Input, d: f64| inputs.get(i).unwrap_or(d);
        let flag = |i: Input| inputs.get(i).is_some_and(|v| v > 0.5);
        // A silent engine ECU is a stopped engine for the plant; in
        // limp-home the strategy trusts no engine torque.
        let engine_torque = if health.engine_silent {
            0.0
        } else {
            get(Input::EngineTorqueActualNm, 0.0)
        };
        // A gear request (TC1) rules while its message is present; the
        // selector input otherwise.
        let gear_request = if health.gear_request_missing {
            None
        } else {
            inputs
                .get(Input::RequestedGear)
                .and_then(GearRequest::from_code)
        };
        let selector_request = match gear_request {
            Some(g) => Some(g.selector()),
            None if health.driver_missing => None,
            None => inputs
                .get(Input::SelectorRequest)
                .and_then(Selector::from_code),
        };
        let r = Readings {
            selector_request,
            gear_request,
            brake: flag(Input::BrakePressed),
            paddle_up: flag(Input::PaddleUp),
            paddle_down: flag(Input::PaddleDown),
            pedal_pct: get(Input::AcceleratorPedalPct, 0.0),
            kickdown: flag(Input::Kickdown),
            engine_torque_nm: if limp { 0.0 } else { engine_torque },
            driver_demand_nm: get(Input::EngineTorqueDriverDemandNm, 0.0),
            engine_loss_nm: get(Input::EngineTorqueLossNm, 0.0),
            // A contract without the signal: running while the engine ECU is present.
            engine_running: !limp && inputs.get(Input::EngineRunning).is_none_or(|v| v > 0.5),
            limp,
            clutch_hot: self.clutch_hot,
            // An actuator fault: no new shift (one under way ends).
            shift_inhibit: self.monitors.any(),
            clutch_sensor_failed: self.monitors.failed(ActuatorFault::ClutchSensor),
        };
        // The plant's brake: the pedal where it says, else the switch.
        let brake_fraction = match inputs.get(Input::BrakePedalPct) {
            Some(pct) if pct > 0.0 => (pct / 100.0).min(1.0),
            _ => f64::from(u8::from(r.brake)),
        };
        let mut sev = Vec::new();
        let s = self.box_.decide(now_s, &r, &mut sev);
        events.extend(sev.into_iter().map(Event::Strategy));
        if s.selector != self.selector {
            events.push(Event::SelectorChanged {
                from: self.selector,
                to: s.selector,
            });
            self.selector = s.selector;
        }
        // The plant advances in whole pieces of its exact method (1/6 ms by
        // default); the rest of the elapsed time is carried to the next tick,
        // so simulated time trails the clock by less than one piece instead
        // of ending every tick with a fine-method remainder.
        let piece = self.box_.solver.exact_step_s();
        let due = self.plant_debt_s + dt;
        let pieces = (due / piece + 1e-9).floor();
        self.plant_debt_s = (due - pieces * piece).max(0.0);
        if pieces > 0.0 {
            self.plant_events.clear();
            self.box_.advance(
                &s,
                engine_torque,
                brake_fraction,
                pieces * piece,
                &mut self.plant_events,
            );
            self.watch_plant(&mut events);
        }
        let o = self.box_.outputs();
        if pieces > 0.0 {
            let slip_w = if o.clutch == ClutchState::Slipping {
                o.clutch_torque_nm * (o.engine_speed_rad_s - o.primary_speed_rad_s)
            } else {
                0.0
            };
            self.thermal.step(
                &self.params.thermal,
                slip_w,
                o.c_p_nm * o.primary_speed_rad_s,
                pieces * piece,
            );
            self.watch_temperatures(&mut events);
        }
        // Limp-home: no torque interventions.
        let request = if limp {
            TorqueRequest::None
        } else {
            s.torque_request
        };
        let (mode, limit, speed) = match request {
            TorqueRequest::None => (0.0, 0.0, 0.0),
            // A torque limit says no speed limit (J1939's TSC1 mode 3 carries both).
            TorqueRequest::Limit(l) => (1.0, l, NO_SPEED_LIMIT_RPM),
            TorqueRequest::Speed(r) => (2.0, 0.0, r),
        };
        self.set(Output::TorqueRequestMode, mode);
        self.set(Output::TorqueRequestLimitNm, limit);
        self.set(Output::EngineSpeedRequestRpm, speed);
        self.set(Output::GearActual, f64::from(s.gear_actual.code()));
        self.set(Output::GearTarget, f64::from(s.gear_target.code()));
        self.set(
            Output::ShiftActive,
            f64::from(u8::from(s.phase != Phase::None)),
        );
        self.set(Output::ShiftPhase, f64::from(s.phase as u8));
        self.set(Output::SelectorPosition, f64::from(s.selector as u8));
        self.set(Output::SelectorRefused, f64::from(u8::from(s.refused)));
        // Released by the actuator is open, whatever the plant's stick/slip
        // state: with no capacity, engine and input shaft may turn together
        // (in neutral, nothing loads the input shaft) without being coupled.
        let clutch = match o.clutch {
            _ if s.clutch_command <= 0.0 => 0.0,
            ClutchState::Open => 0.0,
            ClutchState::Slipping => 1.0,
            ClutchState::Stuck => 2.0,
        };
        self.set(Output::ClutchState, clutch);
        let sensors = self.box_.sensors();
        self.set(Output::ClutchPositionMm, sensors.clutch_release_mm);
        self.set(Output::ShiftPositionMm, sensors.shift_position_mm);
        self.set(Output::ShiftRail, sensors.rail as f64);
        self.set(Output::HydraulicPressureBar, sensors.pressure_bar);
        self.watch_actuators(now_s, &s, &mut events);
        // The degraded strategy: peers missing, or an actuator fault.
        self.set(
            Output::LimpHome,
            f64::from(u8::from(self.limp_home || self.monitors.any())),
        );
        self.set(
            Output::InputShaftSpeedRpm,
            o.primary_speed_rad_s.abs() * RPM_PER_RAD_S,
        );
        self.set(
            Output::OutputShaftSpeedRpm,
            o.secondary_speed_rad_s.abs() * RPM_PER_RAD_S,
        );
        self.set(
            Output::VehicleSpeedKmh,
            o.vehicle_speed_m_s.abs() * KMH_PER_M_S,
        );
        self.set(Output::ClutchTorqueNm, o.c_p_nm);
        self.set(Output::OilTempDegc, self.thermal.oil_degc);
        self.set(Output::ClutchTempDegc, self.thermal.clutch_degc);
        self.set(
            Output::EngineSpeedRpm,
            o.engine_speed_rad_s.max(0.0) * RPM_PER_RAD_S,
        );
        events
    }

    /// The actuator monitors on this step's commands and sensors.
    fn watch_actuators(&mut self, now_s: f64, s: &StrategyOutputs, events: &mut Vec<Event>) {
        let sensors = self.box_.sensors();
        let a = self.box_.actuators.params();
        let stroke = a.clutch.stroke_mm;
        let asked = s.sync.iter().position(|c| *c != SyncCommand::Released);
        let u = MonitorInputs {
            clutch_commanded_mm: (1.0 - s.clutch_command.clamp(0.0, 1.0)) * stroke,
            clutch_sensed_mm: sensors.clutch_release_mm,
            clutch_stroke_mm: stroke,
            gear_awaited: asked.is_some()
                && asked != self.box_.actuators.engaged_by_sensor(&sensors),
            pressure_fraction: sensors.pressure_bar / a.hydraulic.nominal_bar,
        };
        self.monitor_changes.clear();
        self.monitors
            .step(&self.params.monitors, now_s, &u, &mut self.monitor_changes);
        events.extend(
            self.monitor_changes
                .iter()
                .map(|&(fault, failed)| Event::Actuator { fault, failed }),
        );
    }

    /// Whether an actuator monitor holds `fault` as qualified.
    #[must_use]
    pub fn actuator_failed(&self, fault: ActuatorFault) -> bool {
        self.monitors.failed(fault)
    }

    /// The faults put into the plant's actuators (fault injection).
    pub fn actuator_faults_mut(&mut self) -> &mut ActuatorFaults {
        &mut self.box_.actuators.faults
    }

    #[must_use]
    pub fn actuator_faults(&self) -> &ActuatorFaults {
        &self.box_.actuators.faults
    }

    /// Over-temperatures, with hysteresis.
    fn watch_temperatures(&mut self, events: &mut Vec<Event>) {
        let p = &self.params.thermal;
        let t = self.thermal;
        for (hot, degc, limit, recover, what) in [
            (
                &mut self.clutch_hot,
                t.clutch_degc,
                p.clutch_limit_degc,
                p.clutch_recover_degc,
                Hot::Clutch,
            ),
            (
                &mut self.oil_hot,
                t.oil_degc,
                p.oil_limit_degc,
                p.oil_recover_degc,
                Hot::Oil,
            ),
        ] {
            if !*hot && degc > limit {
                *hot = true;
                events.push(Event::OverTemperature { what, degc });
            } else if *hot && degc < recover {
                *hot = false;
                events.push(Event::Cooled { what, degc });
            }
        }
    }

    /// The clutch is over its temperature limit (until it cools below the
    /// recovery temperature).
    #[must_use]
    pub fn clutch_hot(&self) -> bool {
        self.clutch_hot
    }

    /// The oil is over its temperature limit.
    #[must_use]
    pub fn oil_hot(&self) -> bool {
        self.oil_hot
    }

    /// Reports the first divergence of the plant among its events.
    fn watch_plant(&mut self, events: &mut Vec<Event>) {
        if self.diverged {
            return;
        }
        for e in &self.plant_events {
            if let PlantEvent::Gearbox(crate::model::Event::Diverged { what }) = e {
                self.diverged = true;
                events.push(Event::PlantDiverged { what: what.clone() });
                return;
            }
        }
    }

    /// How far simulated time trails the clock, s: the carried remainder
    /// (under one plant piece) and the time dropped by ticks more than
    /// 5 ms apart.
    #[must_use]
    pub fn sim_trail_s(&self) -> f64 {
        self.plant_debt_s + self.plant_dropped_s
    }

    /// Leaves the plant's matrix builds to the returned builder (see
    /// [`Solver::defer_builds`](crate::solver::Solver::defer_builds)).
    pub fn defer_builds(&mut self) -> Builder {
        let b = &mut self.box_;
        b.solver.defer_builds(&b.plant)
    }

    /// Moves the plant's queued build jobs to `out`.
    pub fn take_build_jobs(&mut self, out: &mut Vec<BuildJob>) {
        self.box_.solver.take_build_jobs(out);
    }

    /// The plant's built configurations, in the order they came (see
    /// [`Solver::built_keys`](crate::solver::Solver::built_keys)).
    #[must_use]
    pub fn built_keys(&self) -> Vec<u64> {
        self.box_.solver.built_keys()
    }

    /// Queues builds of kept configurations; how many were queued.
    pub fn request_builds(&mut self, keys: &[u64]) -> usize {
        let b = &mut self.box_;
        b.solver.request_builds(&b.plant, keys)
    }

    /// Brings built matrices into the plant's cache.
    pub fn insert_built(&mut self, built: Built) {
        self.box_.solver.insert_built(built);
    }

    /// Friction work done in the clutch since the start, J.
    #[must_use]
    pub fn clutch_energy_j(&self) -> f64 {
        self.thermal.clutch_energy_j
    }

    /// Sets the temperatures (a fault injection, or a test).
    pub fn set_temperatures(&mut self, clutch_degc: f64, oil_degc: f64) {
        self.thermal.clutch_degc = clutch_degc;
        self.thermal.oil_degc = oil_degc;
    }

    #[must_use]
    pub fn strategy_params(&self) -> &StrategyParams {
        self.box_.strategy_params()
    }

    /// The clutch and oil temperature model's parameters.
    #[must_use]
    pub fn thermal_params(&self) -> &ThermalParams {
        &self.params.thermal
    }

    /// Replaces the thermal parameters (a calibration).
    pub fn set_thermal_params(&mut self, p: ThermalParams) {
        self.params.thermal = p;
    }

    /// Replaces the strategy's parameters (a diagnostic write), validated.
    pub fn set_strategy_params(&mut self, p: StrategyParams) -> Result<(), TcuError> {
        self.box_.set_strategy_params(p)
    }

    /// The plant and its solver (counters, state), for tests and benchmarks.
    #[must_use]
    pub fn transmission(&self) -> &Transmission {
        &self.box_
    }

    #[must_use]
    pub fn output(&self, o: Output) -> f64 {
        self.outputs[o as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_unique() {
        let mut k: Vec<&str> = Input::ALL.iter().map(|i| i.key()).collect();
        k.extend(Output::ALL.iter().map(|o| o.key()));
        let n = k.len();
        k.sort_unstable();
        k.dedup();
        assert_eq!(k.len(), n);
    }

    #[test]
    fn a_gear_request_overrides_the_selector_while_present() {
        let mut tcu = Tcu::new(CoreParams::default()).expect("core");
        let mut inputs = InputSet::default();
        inputs.set(Input::SelectorRequest, f64::from(Selector::D as u8));
        inputs.set(Input::BrakePressed, 1.0);
        let changes = |ev: &[Event]| {
            ev.iter()
                .filter_map(|e| match e {
                    Event::SelectorChanged { to, .. } => Some(*to),
                    _ => None,
                })
                .collect::<Vec<_>>()
        };
        // TC1 asks for neutral: the selector's D is not taken.
        inputs.set(Input::RequestedGear, 0.0);
        let ev = tcu.step(0.0, &inputs, PeerHealth::default());
        assert!(changes(&ev).is_empty(), "{ev:?}");
        // Reverse (-1), at standstill with the brake on.
        inputs.set(Input::RequestedGear, -1.0);
        let ev = tcu.step(0.01, &inputs, PeerHealth::default());
        assert_eq!(changes(&ev), [Selector::R]);
        // Third gear: manual mode.
        inputs.set(Input::RequestedGear, 3.0);
        let ev = tcu.step(0.02, &inputs, PeerHealth::default());
        assert_eq!(changes(&ev), [Selector::M]);
        // Not available (130 logical, 255 raw): no request, the selector rules.
        inputs.set(Input::RequestedGear, 130.0);
        let ev = tcu.step(0.03, &inputs, PeerHealth::default());
        assert_eq!(changes(&ev), [Selector::D]);
        // Park, then TC1 lost: the selector again.
        inputs.set(Input::RequestedGear, GearRequest::PARK_CODE);
        let ev = tcu.step(0.04, &inputs, PeerHealth::default());
        assert_eq!(changes(&ev), [Selector::P]);
        let lost = PeerHealth {
            gear_request_missing: true,
            ..PeerHealth::default()
        };
        let ev = tcu.step(0.05, &inputs, lost);
        assert_eq!(changes(&ev), [Selector::D]);
    }

    #[test]
    fn the_plant_keeps_the_engine_torque_in_limp_home_until_the_ecu_is_silent() {
        // The engine at idle in neutral, its ECU reporting 30 N m: limp-home
        // (a confirmed fault, still healing) leaves the plant's engine
        // running on that torque; a silent ECU leaves it none.
        let run = |silent: bool| {
            let mut tcu = Tcu::new(CoreParams::default()).expect("core");
            let mut inputs = InputSet::default();
            inputs.set(Input::EngineTorqueActualNm, 30.0);
            let health = PeerHealth {
                engine_missing: true,
                engine_silent: silent,
                ..PeerHealth::default()
            };
            for k in 0..=500 {
                tcu.step(f64::from(k) * 1e-3, &inputs, health);
            }
            tcu.output(Output::EngineSpeedRpm)
        };
        let (healing, silent) = (run(false), run(true));
        assert!(healing > 700.0, "the engine runs on: {healing} rpm");
        assert!(
            silent < healing - 200.0,
            "no torque: {silent} rpm against {healing}"
        );
    }

    #[test]
    fn limp_home_follows_engine_presence() {
        let mut tcu = Tcu::new(CoreParams::default()).expect("core");
        let inputs = InputSet::default();
        let ev = tcu.step(
            0.0,
            &inputs,
            PeerHealth {
                engine_missing: true,
                ..PeerHealth::default()
            },
        );
        assert!(matches!(ev.as_slice(), [Event::LimpHomeEntered { .. }]));
        assert!((tcu.output(Output::LimpHome) - 1.0).abs() < f64::EPSILON);
        let ev = tcu.step(0.01, &inputs, PeerHealth::default());
        assert_eq!(ev, vec![Event::LimpHomeLeft]);
        assert!(tcu.output(Output::LimpHome).abs() < f64::EPSILON);
    }

    #[test]
    fn selector_follows_request_and_ignores_garbage() {
        let mut tcu = Tcu::new(CoreParams::default()).expect("core");
        let mut inputs = InputSet::default();
        inputs.set(Input::SelectorRequest, 3.0);
        tcu.step(0.0, &inputs, PeerHealth::default());
        assert!((tcu.output(Output::SelectorPosition) - 3.0).abs() < f64::EPSILON);
        inputs.set(Input::SelectorRequest, 7.0);
        tcu.step(0.01, &inputs, PeerHealth::default());
        assert!((tcu.output(Output::SelectorPosition) - 3.0).abs() < f64::EPSILON);
    }

    #[test]
    fn plant_advances_in_whole_pieces_and_trails_the_clock_by_less_than_one() {
        let mut tcu = Tcu::new(CoreParams::default()).expect("core");
        let inputs = InputSet::default();
        let piece = tcu.box_.solver.exact_step_s();
        // Jittery ticks around 1 ms (0.7..1.3 ms), as a loaded host gives.
        let mut now = 0.0;
        for k in 0..2000 {
            now += 1e-3 + 3e-4 * ((f64::from(k) * 0.7).sin());
            tcu.step(now, &inputs, PeerHealth::default());
            // The plant's clock starts at the first tick (1e-3 s).
            let t = tcu.box_.state.t_s;
            let lag = (now - 1e-3) - t;
            assert!(
                (-1e-9..piece + 1e-9).contains(&lag),
                "lag {lag} s at {now} s"
            );
            let whole = (t / piece).round() * piece;
            assert!(
                (t - whole).abs() < 1e-9,
                "plant time {t} s is not whole pieces"
            );
        }
        // Every piece exact (the engine idles, nothing changes): no
        // fine-method remainders at the ends of the ticks.
        let s = tcu.box_.solver.stats();
        assert!(s.fine_s < 0.01 * s.exact_s, "{s:?}");
    }
}
