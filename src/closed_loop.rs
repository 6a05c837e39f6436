//! The closed loop on simulated time, in one process and without CAN: the
//! strategy, the plant and the engine ECU's control law, stepped at the
//! control period. Used by `tcu-emu simulate --drive`, the strategy's
//! scenario tests and parameter studies. Pure.

use serde::Deserialize;

use crate::core::Selector;
use crate::engine::{Engine, EngineParams, EngineReport, TorqueRequest};
use crate::model::{ClutchState, DrivelineParams};
use crate::shift::{StrategyEvent, StrategyOutputs, StrategyParams};
use crate::transmission::{Readings, Transmission};

const RPM_PER_RAD_S: f64 = 60.0 / (2.0 * std::f64::consts::PI);

/// What the driver does this period.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Driver {
    pub pedal_pct: f64,
    pub brake: bool,
    pub selector: Selector,
    pub paddle_up: bool,
    pub paddle_down: bool,
}

/// One sample of the loop, for traces and tests.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub t_s: f64,
    pub engine_rpm: f64,
    pub primary_rad_s: f64,
    pub secondary_rad_s: f64,
    pub engine_rad_s: f64,
    pub vehicle_kmh: f64,
    pub vehicle_accel_m_s2: f64,
    pub c_p_nm: f64,
    pub clutch_torque_nm: f64,
    pub clutch: ClutchState,
    pub engine: EngineReport,
    pub strategy: StrategyOutputs,
    pub sync_torque_nm: Vec<f64>,
}

/// Strategy, plant and engine.
pub struct ClosedLoop {
    /// The same strategy + plant the TCU daemon runs.
    pub transmission: Transmission,
    pub engine: Engine,
    pub t_s: f64,
    report: EngineReport,
    last_kmh: f64,
}

impl ClosedLoop {
    /// Engine running at idle, gearbox in neutral, car at rest.
    pub fn new(
        plant: &DrivelineParams,
        engine: EngineParams,
        strategy: StrategyParams,
    ) -> Result<Self, String> {
        engine.validate()?;
        let mut transmission = Transmission::new(plant, strategy)?;
        transmission.state.w_engine_rad_s = engine.idle_rpm / RPM_PER_RAD_S;
        let mut eng = Engine::new(engine);
        let report = eng.step(
            0.0,
            transmission.state.w_engine_rad_s,
            0.0,
            TorqueRequest::None,
        );
        Ok(Self {
            transmission,
            engine: eng,
            t_s: 0.0,
            report,
            last_kmh: 0.0,
        })
    }

    /// One control period of `dt_s`: the strategy decides from the engine's
    /// last report, the engine answers the request, the plant advances.
    pub fn step(&mut self, drv: &Driver, dt_s: f64, events: &mut Vec<StrategyEvent>) -> Sample {
        let o = self.transmission.outputs();
        let kmh = o.vehicle_speed_m_s * 3.6;
        let r = Readings {
            selector_request: Some(drv.selector),
            brake: drv.brake,
            paddle_up: drv.paddle_up,
            paddle_down: drv.paddle_down,
            pedal_pct: self.report.pedal_pct,
            kickdown: self.report.kickdown,
            engine_torque_nm: self.report.torque_actual_nm,
            driver_demand_nm: self.report.torque_driver_demand_nm,
            engine_loss_nm: self.report.torque_loss_nm,
            engine_running: self.report.running,
        };
        let s = self.transmission.decide(self.t_s, &r, events);
        self.report = self
            .engine
            .step(dt_s, o.engine_speed_rad_s, drv.pedal_pct, s.torque_request);
        self.transmission
            .advance(&s, self.report.torque_actual_nm, drv.brake, dt_s);
        self.t_s += dt_s;
        let accel = (kmh - self.last_kmh) / 3.6 / dt_s;
        self.last_kmh = kmh;
        Sample {
            t_s: self.t_s,
            engine_rpm: o.engine_speed_rad_s * RPM_PER_RAD_S,
            engine_rad_s: o.engine_speed_rad_s,
            primary_rad_s: o.primary_speed_rad_s,
            secondary_rad_s: o.secondary_speed_rad_s,
            vehicle_kmh: kmh,
            vehicle_accel_m_s2: accel,
            c_p_nm: o.c_p_nm,
            clutch_torque_nm: o.clutch_torque_nm,
            clutch: o.clutch,
            engine: self.report,
            strategy: s,
            sync_torque_nm: self
                .transmission
                .state
                .gearbox
                .sync_torque_nm
                .iter()
                .copied()
                .collect(),
        }
    }
}

/// A driving cycle: `points = [[t_s, pedal_pct, brake 0/1, "P|R|N|D|M"], ...]`
/// (pedal interpolated, the rest held) and `paddles = [[t_s, "up"|"down"], ...]`
/// (a 0.1 s pull each).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cycle {
    pub duration_s: f64,
    pub points: Vec<(f64, f64, u8, String)>,
    #[serde(default)]
    pub paddles: Vec<(f64, String)>,
}

impl Cycle {
    pub fn parse(text: &str) -> Result<Self, String> {
        let c: Self = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(1, |s| {
                text[..s.start.min(text.len())].matches('\n').count() + 1
            });
            format!("line {line}: {}", e.message())
        })?;
        if c.points.is_empty() || c.points.windows(2).any(|w| w[1].0 < w[0].0) {
            return Err("points: at least one, times not decreasing".into());
        }
        for (t, pedal, _, sel) in &c.points {
            if !(0.0..=100.0).contains(pedal) || !t.is_finite() {
                return Err(format!("points: pedal {pedal} at t = {t} outside 0..100"));
            }
            selector(sel)
                .ok_or_else(|| format!("points: selector {sel:?} is not P, R, N, D or M"))?;
        }
        for (_, p) in &c.paddles {
            if p != "up" && p != "down" {
                return Err(format!("paddles: {p:?} is not \"up\" or \"down\""));
            }
        }
        Ok(c)
    }

    /// The driver at time `t`.
    #[must_use]
    pub fn at(&self, t: f64) -> Driver {
        let i = self.points.partition_point(|p| p.0 <= t).max(1) - 1;
        let p = &self.points[i];
        let pedal = match self.points.get(i + 1) {
            Some(n) if n.0 > p.0 && t >= p.0 => p.1 + (n.1 - p.1) * (t - p.0) / (n.0 - p.0),
            _ => p.1,
        };
        let pulled = |dir: &str| {
            self.paddles
                .iter()
                .any(|(pt, d)| d == dir && t >= *pt && t < pt + 0.1)
        };
        Driver {
            pedal_pct: pedal,
            brake: p.2 != 0,
            selector: selector(&p.3).unwrap_or(Selector::N),
            paddle_up: pulled("up"),
            paddle_down: pulled("down"),
        }
    }
}

fn selector(s: &str) -> Option<Selector> {
    match s {
        "P" => Some(Selector::P),
        "R" => Some(Selector::R),
        "N" => Some(Selector::N),
        "D" => Some(Selector::D),
        "M" => Some(Selector::M),
        _ => None,
    }
}
