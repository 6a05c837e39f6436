//! The strategy and the plant it controls: what the TCU daemon's core and
//! the offline closed loop share, so that `simulate --drive` runs exactly the
//! code that runs on the bus. Pure: handed the time.

use crate::model::actuator::{ActuatorSensors, Actuators};
use crate::model::driveline::{DrivelineInputs, Event as PlantEvent, SyncCommand};
use crate::model::{Driveline, DrivelineOutputs, DrivelineParams, DrivelineState};
use crate::solver::{Solver, SolverParams};
use crate::tcu::error::TcuError;
pub use crate::tcu::strategy::Readings;
use crate::tcu::strategy::{
    Strategy, StrategyEvent, StrategyInputs, StrategyOutputs, StrategyParams,
};
use crate::units::{KMH_PER_M_S, RPM_PER_RAD_S};

/// Brake torque at the wheels while the brake switch is on, N m.
pub const BRAKE_TORQUE_NM: f64 = 3000.0;
/// Parking lock, N m at the wheels.
pub const PARK_TORQUE_NM: f64 = 20_000.0;

/// Strategy + plant.
pub struct Transmission {
    pub plant: Driveline,
    pub state: DrivelineState,
    pub solver: Solver,
    /// The clutch and shift actuators between the strategy and the plant.
    pub actuators: Actuators,
    strategy: Strategy,
    /// What the shift actuator hands the synchronizers (kept: no
    /// allocation per period).
    sync: Vec<SyncCommand>,
    /// The strategy's last clutch command (engagement).
    last_clutch_command: f64,
    /// The strategy's last `w_oby`, rad/s.
    last_w_oby_rad_s: f64,
}

impl Transmission {
    /// Plant at rest, engine at the strategy's idle speed, box in neutral.
    pub fn new(
        driveline: &DrivelineParams,
        solver: &SolverParams,
        strategy: StrategyParams,
    ) -> Result<Self, TcuError> {
        let plant = Driveline::new(driveline)?;
        let solver = Solver::new(&plant, solver)?;
        let mut state = plant.rest();
        state.w_engine_rad_s = strategy.idle_rpm / RPM_PER_RAD_S;
        // Nobody reads the plant's energy ledger here (the daemon and the
        // closed-loop drive report speeds and torques): integrating it would
        // triple the plant's cost per period.
        state.track_energy = false;
        let strategy = Strategy::new(strategy, driveline)?;
        let actuators = Actuators::new(&driveline.actuators, &driveline.gearbox)?;
        Ok(Self {
            sync: Vec::with_capacity(plant.gearbox.n),
            last_clutch_command: 0.0,
            last_w_oby_rad_s: 0.0,
            plant,
            state,
            solver,
            actuators,
            strategy,
        })
    }

    #[must_use]
    pub fn strategy_params(&self) -> &StrategyParams {
        &self.strategy.params
    }

    /// Replaces the strategy's parameters, validated against the gearbox.
    pub fn set_strategy_params(&mut self, p: StrategyParams) -> Result<(), TcuError> {
        p.validate(self.strategy.forward_gears())?;
        self.strategy.params = std::sync::Arc::new(p);
        Ok(())
    }

    #[must_use]
    pub fn outputs(&self) -> DrivelineOutputs {
        self.plant.outputs(&self.state)
    }

    /// What the actuators' position and pressure sensors read.
    #[must_use]
    pub fn sensors(&self) -> ActuatorSensors {
        self.actuators.sensors(self.state.clutch_engagement)
    }

    /// The strategy decides at `t_s` from the readings and the plant's sensors.
    pub fn decide(
        &mut self,
        t_s: f64,
        r: &Readings,
        events: &mut Vec<StrategyEvent>,
    ) -> StrategyOutputs {
        let o = self.outputs();
        let sensors = self.sensors();
        let u = StrategyInputs {
            driver: *r,
            engine_speed_rad_s: o.engine_speed_rad_s,
            primary_speed_rad_s: o.primary_speed_rad_s,
            secondary_speed_rad_s: o.secondary_speed_rad_s,
            vehicle_speed_kmh: o.vehicle_speed_m_s * KMH_PER_M_S,
            c_p_nm: o.c_p_nm,
            // The clutch position sensor's reading (the TCU's own last
            // command in its stead when the sensor has failed).
            clutch_engagement: if r.clutch_sensor_failed {
                self.last_clutch_command
            } else {
                (1.0 - sensors.clutch_release_mm / self.actuators.params().clutch.stroke_mm)
                    .clamp(0.0, 1.0)
            },
            gear_engaged: self.actuators.engaged_by_sensor(&sensors),
        };
        let s = self.strategy.step(t_s, &u, events);
        self.last_clutch_command = s.clutch_command;
        self.last_w_oby_rad_s = s.w_oby_rad_s;
        s
    }

    /// The strategy's last clutch command (engagement, 0 open .. 1 closed).
    #[must_use]
    pub fn clutch_command(&self) -> f64 {
        self.last_clutch_command
    }

    /// The strategy's last `w_oby = tau_new * w_s` (0 outside a shift), rad/s.
    #[must_use]
    pub fn w_oby_rad_s(&self) -> f64 {
        self.last_w_oby_rad_s
    }

    /// The ratio `tau` of gear `g` (0 in neutral).
    #[must_use]
    pub fn gear_ratio(&self, g: crate::tcu::types::Gear) -> f64 {
        self.strategy.gear_ratio(g)
    }

    /// The clutch law's terms at the last step.
    #[must_use]
    pub fn clutch_law(&self) -> crate::tcu::strategy::ClutchLaw {
        self.strategy.law
    }

    /// The plant advances `dt_s` under the strategy's commands, braked with
    /// `brake_fraction` of [`BRAKE_TORQUE_NM`]; its events
    /// (locks, contacts, a divergence) are appended to `events`.
    pub fn advance(
        &mut self,
        s: &StrategyOutputs,
        combustion_torque_nm: f64,
        brake_fraction: f64,
        dt_s: f64,
        events: &mut Vec<PlantEvent>,
    ) {
        let brake_nm = brake_fraction.clamp(0.0, 1.0) * BRAKE_TORQUE_NM
            + if s.park { PARK_TORQUE_NM } else { 0.0 };
        // The actuators move toward the strategy's targets; the plant gets
        // where they are.
        let clutch = self.actuators.clutch_step(dt_s, s.clutch_command);
        let force =
            self.actuators
                .shift_step(dt_s, &s.sync, self.state.gearbox.slips(), &mut self.sync);
        let inputs = DrivelineInputs {
            sync_force_fraction: force,
            combustion_torque_nm,
            clutch_command: clutch,
            sync: self.sync.clone(),
            brake_torque_nm: brake_nm,
            grade_rad: 0.0,
        };
        self.solver
            .step(&self.plant, &mut self.state, &inputs, dt_s, events);
    }
}
