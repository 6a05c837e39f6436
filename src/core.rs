//! The TCU's logical inputs, outputs and state. Pure: the caller hands in the
//! time and the inputs; nothing here knows DBC names, sockets or clocks.
//!
//! This is the seam where the physics (`model`) and the shift strategy
//! (`shift`) plug in. Today the core holds the gearbox in neutral with the
//! shafts at rest, follows the selector, and supervises its CAN peers: an
//! engine ECU that falls silent puts the TCU in limp-home mode.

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
    InputShaftSpeedRpm,
    OutputShaftSpeedRpm,
    VehicleSpeedKmh,
    ClutchTorqueNm,
    OilTempDegc,
    ClutchTempDegc,
    EngineSpeedRpm,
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
    InputShaftSpeedRpm => "input_shaft_speed_rpm",
    OutputShaftSpeedRpm => "output_shaft_speed_rpm",
    VehicleSpeedKmh => "vehicle_speed_kmh",
    ClutchTorqueNm => "clutch_torque_nm",
    OilTempDegc => "oil_temp_degc",
    ClutchTempDegc => "clutch_temp_degc",
    EngineSpeedRpm => "engine_speed_rpm",
});

/// Selector positions, as coded on the bus (0 P, 1 R, 2 N, 3 D, 4 M).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Selector {
    P = 0,
    R = 1,
    N = 2,
    D = 3,
    M = 4,
}

impl Selector {
    #[must_use]
    pub fn from_code(code: f64) -> Option<Self> {
        match code.round() as i64 {
            0 => Some(Self::P),
            1 => Some(Self::R),
            2 => Some(Self::N),
            3 => Some(Self::D),
            4 => Some(Self::M),
            _ => None,
        }
    }
}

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
pub struct PeerHealth {
    /// The engine ECU's torque frame has not arrived within its timeout.
    pub engine_missing: bool,
    /// The driver controls frame has not arrived within its timeout.
    pub driver_missing: bool,
}

/// Parameters of the core.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct CoreParams {
    /// Transmission oil temperature reported while no thermal model runs, degC. Default 60.
    pub oil_temp_degc: f64,
}

impl Default for CoreParams {
    fn default() -> Self {
        Self {
            oil_temp_degc: 60.0,
        }
    }
}

/// An event the core reports (the daemon logs them).
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    LimpHomeEntered { reason: &'static str },
    LimpHomeLeft,
    SelectorChanged { from: Selector, to: Selector },
}

/// The TCU's state.
#[derive(Clone, Debug)]
pub struct Tcu {
    params: CoreParams,
    selector: Selector,
    limp_home: bool,
    outputs: Vec<f64>,
}

impl Tcu {
    #[must_use]
    pub fn new(params: CoreParams) -> Self {
        let mut tcu = Self {
            params,
            selector: Selector::N,
            limp_home: false,
            outputs: vec![0.0; Output::ALL.len()],
        };
        tcu.publish();
        tcu
    }

    /// One control step at time `now_s` (seconds, monotonic, from the daemon).
    pub fn step(&mut self, _now_s: f64, inputs: &InputSet, health: PeerHealth) -> Vec<Event> {
        let mut events = Vec::new();
        let limp = health.engine_missing;
        if limp != self.limp_home {
            self.limp_home = limp;
            events.push(if limp {
                Event::LimpHomeEntered {
                    reason: "engine ECU frames missing",
                }
            } else {
                Event::LimpHomeLeft
            });
        }
        if let Some(req) = inputs
            .get(Input::SelectorRequest)
            .and_then(Selector::from_code)
            && req != self.selector
            && !health.driver_missing
        {
            events.push(Event::SelectorChanged {
                from: self.selector,
                to: req,
            });
            self.selector = req;
        }
        self.publish();
        events
    }

    fn publish(&mut self) {
        let mut set = |o: Output, v: f64| self.outputs[o as usize] = v;
        // Gearbox in neutral, shafts at rest, clutch open: the physics and
        // shift strategy fill these in.
        set(Output::GearActual, 0.0);
        set(Output::GearTarget, 0.0);
        set(Output::ShiftActive, 0.0);
        set(Output::ShiftPhase, 0.0);
        set(Output::ClutchState, 0.0);
        set(Output::TorqueRequestMode, 0.0);
        set(Output::TorqueRequestLimitNm, 0.0);
        set(Output::EngineSpeedRequestRpm, 0.0);
        set(Output::InputShaftSpeedRpm, 0.0);
        set(Output::OutputShaftSpeedRpm, 0.0);
        set(Output::VehicleSpeedKmh, 0.0);
        set(Output::ClutchTorqueNm, 0.0);
        set(Output::EngineSpeedRpm, 0.0);
        set(Output::OilTempDegc, self.params.oil_temp_degc);
        set(Output::ClutchTempDegc, self.params.oil_temp_degc);
        set(Output::SelectorPosition, f64::from(self.selector as u8));
        set(Output::LimpHome, f64::from(u8::from(self.limp_home)));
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
    fn limp_home_follows_engine_presence() {
        let mut tcu = Tcu::new(CoreParams::default());
        let inputs = InputSet::default();
        let ev = tcu.step(
            0.0,
            &inputs,
            PeerHealth {
                engine_missing: true,
                driver_missing: false,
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
        let mut tcu = Tcu::new(CoreParams::default());
        let mut inputs = InputSet::default();
        inputs.set(Input::SelectorRequest, 3.0);
        tcu.step(0.0, &inputs, PeerHealth::default());
        assert!((tcu.output(Output::SelectorPosition) - 3.0).abs() < f64::EPSILON);
        inputs.set(Input::SelectorRequest, 7.0);
        tcu.step(0.01, &inputs, PeerHealth::default());
        assert!((tcu.output(Output::SelectorPosition) - 3.0).abs() < f64::EPSILON);
    }
}
