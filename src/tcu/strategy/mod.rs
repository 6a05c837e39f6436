//! The TCU strategy, pure and handed the time: selector handling, the shift
//! schedule, launch, and the paper's three-phase gear shift with the clutch
//! law `r_c = K_p (C_p + b_c - C_r) + f_T(C_r - b_c)`.
//!
//! Clutch convention: the actuator command here is an *engagement*
//! (0 open .. 1 closed). The paper's `r_c` is a release position, so
//! `engagement = 1 - r_c` with `f_T` the release position that transmits a
//! torque (`1 - DrivelineParams::clutch_engagement_for`).

pub mod params;

pub use params::{EngineSpeedControl, StrategyParams};

use crate::model::DrivelineParams;
use crate::model::driveline::SyncCommand;
use crate::tcu::error::TcuError;
use crate::tcu::types::{Gear, GearRequest, Phase, Selector, TorqueRequest};
use crate::units::RAD_S_PER_RPM;

/// What the strategy learns from the driver and the engine ECU.
#[allow(clippy::struct_excessive_bools)] // the driver's switches, as on the bus
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct Readings {
    pub selector_request: Option<Selector>,
    /// A gear asked for directly (it comes with its selector position in
    /// `selector_request`); in M the TCU shifts toward it one gear at a
    /// time, as the engine speed limits allow, and the paddles are ignored.
    pub gear_request: Option<GearRequest>,
    pub brake: bool,
    pub paddle_up: bool,
    pub paddle_down: bool,
    pub pedal_pct: f64,
    pub kickdown: bool,
    /// `EngineTorqueActual`, N m.
    pub engine_torque_nm: f64,
    /// `EngineTorqueDriverDemand`, N m.
    pub driver_demand_nm: f64,
    /// `EngineTorqueLoss` (`b_c`), N m.
    pub engine_loss_nm: f64,
    pub engine_running: bool,
    /// Limp-home: the driver's shift requests are ignored and the box
    /// steps toward [`LIMP_GEAR`] (1st at standstill).
    pub limp: bool,
    /// The clutch is over its temperature limit: launches are held to a
    /// lower engine speed and the clutch closes faster after a shift.
    pub clutch_hot: bool,
    /// An actuator fault: no shift is started (one under way ends), and a
    /// request is refused.
    pub shift_inhibit: bool,
    /// The clutch position sensor is out of range: the TCU takes its own
    /// command for the clutch's position.
    pub clutch_sensor_failed: bool,
}

/// A hot clutch launches at this fraction of the normal launch speed rise
/// (less slip speed, less heat).
pub const HOT_LAUNCH_FRACTION: f64 = 0.4;
/// A hot clutch closes after a shift with this many times the slip gain.
pub const HOT_SLIP_GAIN_FACTOR: f64 = 2.0;

/// The safe gear of limp-home at speed (1-based).
pub const LIMP_GEAR: usize = 3;

/// What the strategy reads each control period: the readings and the
/// plant's sensors.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct StrategyInputs {
    pub driver: Readings,
    pub engine_speed_rad_s: f64,
    pub primary_speed_rad_s: f64,
    pub secondary_speed_rad_s: f64,
    pub vehicle_speed_kmh: f64,
    /// Torque sensor on the primary shaft (`C_p`), N m.
    pub c_p_nm: f64,
    /// Clutch position sensor, engagement 0..1.
    pub clutch_engagement: f64,
    /// The gear whose dog teeth the shift actuator's position sensor says
    /// are held (an index into the gearbox's gears), if any.
    pub gear_engaged: Option<usize>,
}

/// What the strategy commands.
#[derive(Clone, Debug, PartialEq)]
pub struct StrategyOutputs {
    pub clutch_command: f64,
    pub sync: Vec<SyncCommand>,
    pub torque_request: TorqueRequest,
    pub gear_actual: Gear,
    pub gear_target: Gear,
    pub phase: Phase,
    pub selector: Selector,
    /// Parking lock engaged (P).
    pub park: bool,
    /// The last selector or paddle request was refused (held 1 s).
    pub refused: bool,
    /// The reference `w_oby = tau_new * w_s` during a shift, rad/s.
    pub w_oby_rad_s: f64,
}

/// Something the strategy decided (returned, not logged).
#[derive(Clone, Debug, PartialEq)]
pub enum StrategyEvent {
    ShiftStarted {
        from: Gear,
        to: Gear,
        t_s: f64,
    },
    PhaseEntered {
        phase: Phase,
        t_s: f64,
    },
    ShiftDone {
        from: Gear,
        to: Gear,
        duration_s: f64,
    },
    PhaseTimeout {
        phase: Phase,
        t_s: f64,
    },
    Refused {
        what: String,
        t_s: f64,
    },
    SelectorAccepted {
        to: Selector,
        t_s: f64,
    },
    /// The engine did not follow a speed request on an upshift: from now on
    /// the TCU limits its torque instead.
    SpeedControlIgnored {
        t_s: f64,
    },
}

#[derive(Copy, Clone, Debug, PartialEq)]
enum Mode {
    /// Clutch open, every synchronizer released.
    Neutral,
    /// Clutch open, bringing the target gear's synchronizer to zero slip;
    /// `from` is the gear left when this is a coasting downshift (reported
    /// as a shift in phase II), `None` for an engagement out of neutral.
    Engaging {
        gear: Gear,
        since: f64,
        from: Option<Gear>,
        /// Past phase II's time limit (reported once).
        late: bool,
    },
    /// In gear; `launching` while the clutch slips under launch control.
    Drive { gear: Gear, launching: bool },
    Shifting {
        from: Gear,
        to: Gear,
        phase: Phase,
        phase_start: f64,
        start: f64,
        torque_start: f64,
    },
}

/// What the TCU has seen of the engine's speed control.
#[derive(Clone, Debug, Default)]
struct SpeedWatch {
    /// When the engine was declared to ignore speed requests (torque
    /// limits only from then on), s.
    declared_at_s: Option<f64>,
    /// It ignored the speed request in this shift: limits for the rest of it.
    this_shift: bool,
    /// Consecutive upshifts in which it ignored the speed request; at 3 it
    /// is declared (a late frame is not a refusal).
    streak: u8,
}

/// The strategy's state.
#[derive(Clone, Debug)]
pub struct Strategy {
    /// Shared so that a step can read it while the state changes (no copy per step).
    pub params: std::sync::Arc<StrategyParams>,
    clutch: DrivelineParams,
    n_gears: usize,
    forward: Vec<usize>,
    reverse: Option<usize>,
    ratios: Vec<f64>,
    mode: Mode,
    selector: Selector,
    last_shift_end: f64,
    refused_until: f64,
    paddle_up_was: bool,
    paddle_down_was: bool,
    kickdown_was: bool,
    /// Whether the engine follows speed requests.
    speed_watch: SpeedWatch,
    /// The engine speed at the last step (time s, rad/s), for its rate.
    last_engine: Option<(f64, f64)>,
    /// The clutch law's terms at the last step (zero outside phase III).
    pub law: ClutchLaw,
}

/// The terms of phase III's clutch law `r_c = K_p (C_p + b_c - C_r) +
/// f_T(C_r - b_c)` at one step (all zero outside phase III), for
/// measurement.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct ClutchLaw {
    /// The release command `r_c` (0 closed .. 1 open).
    pub r_c: f64,
    /// The feedback term `K_p (C_p + b_c - C_r)`.
    pub feedback: f64,
    /// The feed-forward term `f_T(C_r - b_c)` (as a release).
    pub feedforward: f64,
    /// The clutch torque aimed at, `C_r` plus the slip's share, N m.
    pub c_r_nm: f64,
}

impl Strategy {
    /// `plant` gives the gear ratios and the clutch characteristic (`f_T`).
    pub fn new(params: StrategyParams, plant: &DrivelineParams) -> Result<Self, TcuError> {
        let gears = &plant.gearbox.gears;
        let forward: Vec<usize> = (1..=gears.len())
            .filter_map(|k| plant.gearbox.gear_index(&k.to_string()))
            .collect();
        if forward.is_empty() {
            return Err(TcuError::strategy(
                "driveline.gearbox.gears",
                "the strategy needs forward gears named \"1\", \"2\", ...",
            ));
        }
        params.validate(forward.len())?;
        let mut clutch = plant.clone();
        if let Some(t) = &params.clutch_capacity_table {
            clutch.clutch_capacity_table.clone_from(t);
            clutch
                .validate()
                .map_err(|e| TcuError::strategy(format!("strategy.{}", e.field), e.problem))?;
        }
        Ok(Self {
            params: std::sync::Arc::new(params),
            clutch,
            n_gears: gears.len(),
            reverse: plant.gearbox.gear_index("R"),
            ratios: gears.iter().map(|g| g.ratio).collect(),
            forward,
            mode: Mode::Neutral,
            selector: Selector::N,
            last_shift_end: f64::NEG_INFINITY,
            refused_until: f64::NEG_INFINITY,
            paddle_up_was: false,
            paddle_down_was: false,
            kickdown_was: false,
            speed_watch: SpeedWatch::default(),
            last_engine: None,
            law: ClutchLaw::default(),
        })
    }

    /// Forward gears of the gearbox.
    #[must_use]
    pub fn forward_gears(&self) -> usize {
        self.forward.len()
    }

    fn index(&self, g: Gear) -> Option<usize> {
        match g {
            Gear::Neutral => None,
            Gear::Forward(k) => self.forward.get(k).copied(),
            Gear::Reverse => self.reverse,
        }
    }

    fn ratio(&self, g: Gear) -> f64 {
        self.index(g).map_or(0.0, |i| self.ratios[i])
    }

    /// The ratio `tau` of gear `g` (0 in neutral).
    #[must_use]
    pub fn gear_ratio(&self, g: Gear) -> f64 {
        self.ratio(g)
    }

    /// Release position `f_T` that transmits `torque_nm`, then as engagement.
    fn engagement_for(&self, torque_nm: f64) -> f64 {
        self.clutch.clutch_engagement_for(torque_nm.max(0.0))
    }

    fn refuse(&mut self, t: f64, what: String, events: &mut Vec<StrategyEvent>) {
        self.refused_until = t + self.params.refused_hold_s;
        events.push(StrategyEvent::Refused { what, t_s: t });
    }

    fn selector_logic(&mut self, t: f64, u: &StrategyInputs, events: &mut Vec<StrategyEvent>) {
        let Some(req) = u.driver.selector_request else {
            return;
        };
        if req == self.selector {
            return;
        }
        let slow = u.vehicle_speed_kmh.abs() < self.params.standstill_kmh;
        let ok = match req {
            Selector::P | Selector::R => slow && u.driver.brake,
            Selector::N => true,
            // Forward from R only near standstill; D <-> M always.
            Selector::D | Selector::M => self.selector != Selector::R || slow,
        };
        if !ok {
            if self.refused_until < t {
                self.refuse(
                    t,
                    format!(
                        "selector {:?} -> {req:?} at {:.1} km/h{}",
                        self.selector,
                        u.vehicle_speed_kmh,
                        if u.driver.brake { "" } else { " without brake" }
                    ),
                    events,
                );
            }
            return;
        }
        events.push(StrategyEvent::SelectorAccepted { to: req, t_s: t });
        self.selector = req;
        match req {
            Selector::P | Selector::N => self.mode = Mode::Neutral,
            Selector::R => {
                self.mode = Mode::Engaging {
                    gear: Gear::Reverse,
                    since: t,
                    from: None,
                    late: false,
                }
            }
            Selector::D | Selector::M => {
                if !matches!(
                    self.mode,
                    Mode::Drive {
                        gear: Gear::Forward(_),
                        ..
                    } | Mode::Shifting { .. }
                ) {
                    let g = self.gear_for_speed(u);
                    self.mode = Mode::Engaging {
                        gear: Gear::Forward(g),
                        since: t,
                        from: None,
                        late: false,
                    };
                }
            }
        }
    }

    /// The forward gear whose engine speed suits the current vehicle speed.
    fn gear_for_speed(&self, u: &StrategyInputs) -> usize {
        let mut g = 0;
        while g + 1 < self.forward.len()
            && u.vehicle_speed_kmh > self.params.upshift_kmh(g, u.driver.pedal_pct)
        {
            g += 1;
        }
        g
    }

    /// The engine is controlled by torque limits alone (configured, or seen
    /// ignoring a speed request).
    fn torque_limits_only(&self) -> bool {
        self.speed_watch.declared_at_s.is_some()
            || self.speed_watch.this_shift
            || self.params.engine_speed_control == EngineSpeedControl::Limit
    }

    /// A torque limit that brings the engine from `w_e` to `w_target` with
    /// the time constant `slip_time_constant_s`, on top of `base_nm`, N m.
    fn approach_limit(&self, base_nm: f64, w_target: f64, w_e: f64) -> f64 {
        let j = self.clutch.engine_inertia_kg_m2;
        (base_nm + j * (w_target - w_e) / self.params.slip_time_constant_s).max(0.0)
    }

    fn engine_rpm_in(&self, g: usize, u: &StrategyInputs) -> f64 {
        self.ratio(Gear::Forward(g)) * u.secondary_speed_rad_s / RAD_S_PER_RPM
    }

    fn schedule(
        &mut self,
        t: f64,
        gear: usize,
        u: &StrategyInputs,
        events: &mut Vec<StrategyEvent>,
    ) -> Option<usize> {
        let p = std::sync::Arc::clone(&self.params);
        let up_edge = u.driver.paddle_up && !self.paddle_up_was;
        let down_edge = u.driver.paddle_down && !self.paddle_down_was;
        // The dwell time keeps the automatic schedule from hunting; paddles are
        // explicit requests and are served at once.
        if self.selector != Selector::M && t - self.last_shift_end < p.min_time_between_shifts_s {
            return None;
        }
        let last = self.forward.len() - 1;
        if u.driver.shift_inhibit {
            if (up_edge || down_edge) && self.refused_until < t {
                self.refuse(t, "shift: an actuator fault".into(), events);
            }
            return None;
        }
        let toward = if u.driver.limp {
            // Limp-home: the safe gear, whatever the driver asks.
            let slow = u.vehicle_speed_kmh.abs() < p.standstill_kmh;
            Some(if slow { 1 } else { LIMP_GEAR })
        } else if let (Selector::M, Some(GearRequest::Forward(n))) =
            (self.selector, u.driver.gear_request)
        {
            Some(n)
        } else {
            None
        };
        if let Some(n) = toward {
            // Toward the requested gear; a step the engine speed does not
            // allow yet waits (no refusal: the request stands).
            let target = n.clamp(1, last + 1) - 1;
            if target > gear && self.engine_rpm_in(gear + 1, u) >= p.min_rpm_after_upshift {
                return Some(gear + 1);
            }
            if target < gear && self.engine_rpm_in(gear - 1, u) <= p.max_rpm_after_downshift {
                return Some(gear - 1);
            }
            return None;
        }
        if self.selector == Selector::M {
            if up_edge && gear < last {
                if self.engine_rpm_in(gear + 1, u) >= p.min_rpm_after_upshift {
                    return Some(gear + 1);
                }
                self.refuse(
                    t,
                    format!("upshift to {} would lug the engine", gear + 2),
                    events,
                );
            }
            if down_edge && gear > 0 {
                let rpm = self.engine_rpm_in(gear - 1, u);
                if rpm <= p.max_rpm_after_downshift {
                    return Some(gear - 1);
                }
                self.refuse(
                    t,
                    format!("downshift to {gear} would over-rev the engine ({rpm:.0} rpm)"),
                    events,
                );
            }
            return None;
        }
        // Kickdown acts when the pedal enters the detent, not while it stays there.
        if u.driver.kickdown && !self.kickdown_was {
            // The lowest gear that stays below the over-rev limit.
            let mut target = gear;
            while target > 0 && self.engine_rpm_in(target - 1, u) <= p.kickdown_rpm_target {
                target -= 1;
            }
            if target < gear {
                return Some(target);
            }
        }
        let v = u.vehicle_speed_kmh;
        if gear < last && v > p.upshift_kmh(gear, u.driver.pedal_pct) {
            return Some(gear + 1);
        }
        if gear > 0 && v < p.downshift_kmh(gear - 1, u.driver.pedal_pct) {
            return Some(gear - 1);
        }
        None
    }

    /// One control step at time `t_s`.
    #[allow(clippy::too_many_lines)] // the state machine in one place
    pub fn step(
        &mut self,
        t: f64,
        u: &StrategyInputs,
        events: &mut Vec<StrategyEvent>,
    ) -> StrategyOutputs {
        self.selector_logic(t, u, events);
        let p = std::sync::Arc::clone(&self.params);
        let mut sync = vec![SyncCommand::Released; self.n_gears];
        let mut clutch = 0.0;
        let mut request = TorqueRequest::None;
        let mut w_oby = 0.0;
        self.law = ClutchLaw::default();
        let slip_e = u.engine_speed_rad_s - u.primary_speed_rad_s;
        let idle = p.idle_rpm * RAD_S_PER_RPM;
        // `EngineTorqueLoss` (b_c); an engine ECU that reports none (0) has
        // the TCU's own model of the losses (the plant's nominal friction)
        // stand in.
        let loss = if u.driver.engine_loss_nm > 0.0 {
            u.driver.engine_loss_nm
        } else {
            self.clutch.engine_friction_nm
                + self.clutch.engine_friction_nm_s_rad * u.engine_speed_rad_s.max(0.0)
        };
        // Where the engine will be when an opening clutch lets it go: its
        // speed now plus its fall over `anti_stall_lookahead_s`.
        let engine_rate = match self.last_engine {
            Some((t0, w0)) if t > t0 => (u.engine_speed_rad_s - w0) / (t - t0),
            _ => 0.0,
        };
        self.last_engine = Some((t, u.engine_speed_rad_s));
        let engine_ahead = u.engine_speed_rad_s + engine_rate.min(0.0) * p.anti_stall_lookahead_s;
        let mode = self.mode;
        let (gear_actual, gear_target, phase) = match mode {
            Mode::Neutral => (Gear::Neutral, Gear::Neutral, Phase::None),
            Mode::Engaging {
                gear,
                since,
                from,
                late,
            } => {
                let i = self.index(gear).unwrap_or(0);
                sync[i] = SyncCommand::Synchronizing;
                let w_target = self.ratio(gear) * u.secondary_speed_rad_s;
                if from.is_some() {
                    w_oby = w_target;
                }
                // Not in by phase II's limit: said once, and the box waits
                // in neutral for the gear (a shift actuator that does not
                // move is the monitors' to find); it never claims a gear
                // its sensor does not read.
                if !late && t - since > p.phase_timeout_s[1] {
                    events.push(StrategyEvent::PhaseTimeout {
                        phase: Phase::Synchronize,
                        t_s: t,
                    });
                    self.mode = Mode::Engaging {
                        gear,
                        since,
                        from,
                        late: true,
                    };
                }
                // In gear when the shift actuator's sensor says the dog
                // teeth hold (the blocker let the sleeve through at zero slip).
                if u.gear_engaged == Some(i) {
                    sync[i] = SyncCommand::Engaged;
                    self.mode = Mode::Drive {
                        gear,
                        launching: true,
                    };
                    if let Some(from) = from {
                        self.last_shift_end = t;
                        events.push(StrategyEvent::ShiftDone {
                            from,
                            to: gear,
                            duration_s: t - since,
                        });
                    }
                }
                let phase = if from.is_some() {
                    Phase::Synchronize
                } else {
                    Phase::None
                };
                (Gear::Neutral, gear, phase)
            }
            Mode::Drive { gear, launching } => {
                let i = self.index(gear).unwrap_or(0);
                sync[i] = SyncCommand::Engaged;
                if launching {
                    // Launch/creep: transmit the engine torque beyond its losses, plus a
                    // correction that holds the engine at its launch speed.
                    let w_launch = (p.idle_rpm
                        + u.driver.pedal_pct / 100.0
                            * (p.launch_rpm_full_pedal - p.idle_rpm)
                            * if u.driver.clutch_hot {
                                HOT_LAUNCH_FRACTION
                            } else {
                                1.0
                            })
                        * RAD_S_PER_RPM;
                    let mut c_des = u.driver.engine_torque_nm - loss
                        + p.launch_gain_nm_s_rad * (u.engine_speed_rad_s - w_launch);
                    if u.driver.pedal_pct < p.pedal_released_pct {
                        // Creep: a fixed clutch torque that the idle controller carries,
                        // backed off if the engine sags toward a stall.
                        c_des = if u.driver.brake {
                            0.0
                        } else {
                            let sag = (idle - u.engine_speed_rad_s).max(0.0);
                            (p.creep_torque_nm - p.launch_gain_nm_s_rad * sag).max(0.0)
                        };
                    }
                    clutch = if c_des > 0.0 {
                        self.engagement_for(c_des)
                    } else {
                        0.0
                    };
                    // Coasting or braking with the clutch open: follow the vehicle
                    // speed down through the gears (no torque to interrupt).
                    if let Gear::Forward(k) = gear {
                        let want = self.gear_for_speed(u);
                        if u.driver.pedal_pct < p.pedal_released_pct
                            && want < k
                            && t - self.last_shift_end
                                > p.min_time_between_shifts_s * p.coast_downshift_dwell_fraction
                        {
                            // With the clutch open there is no torque to take
                            // off: the shift is phase II alone, and says so.
                            self.mode = Mode::Engaging {
                                gear: Gear::Forward(k - 1),
                                since: t,
                                from: Some(gear),
                                late: false,
                            };
                            self.last_shift_end = t;
                            events.push(StrategyEvent::ShiftStarted {
                                from: gear,
                                to: Gear::Forward(k - 1),
                                t_s: t,
                            });
                            events.push(StrategyEvent::PhaseEntered {
                                phase: Phase::Synchronize,
                                t_s: t,
                            });
                        }
                    }
                    if slip_e.abs() < p.lock_slip_rad_s
                        && u.engine_speed_rad_s > idle * p.launch_lock_min_idle_fraction
                        && c_des > 0.0
                        && u.driver.pedal_pct >= p.pedal_released_pct
                    {
                        self.mode = Mode::Drive {
                            gear,
                            launching: false,
                        };
                        clutch = 1.0;
                    }
                } else {
                    clutch = 1.0;
                    // Anti-stall: engine pulled below idle (or about to be,
                    // braking hard in gear) -> back to launch control.
                    if engine_ahead < idle * p.anti_stall_fraction {
                        self.mode = Mode::Drive {
                            gear,
                            launching: true,
                        };
                    } else if let Gear::Forward(k) = gear
                        && matches!(self.selector, Selector::D | Selector::M)
                        && let Some(to) = self.schedule(t, k, u, events)
                    {
                        self.mode = Mode::Shifting {
                            from: gear,
                            to: Gear::Forward(to),
                            phase: Phase::TorqueOffClutchOpen,
                            phase_start: t,
                            start: t,
                            torque_start: u.driver.engine_torque_nm,
                        };
                        events.push(StrategyEvent::ShiftStarted {
                            from: gear,
                            to: Gear::Forward(to),
                            t_s: t,
                        });
                        events.push(StrategyEvent::PhaseEntered {
                            phase: Phase::TorqueOffClutchOpen,
                            t_s: t,
                        });
                    }
                }
                (gear, gear, Phase::None)
            }
            Mode::Shifting {
                from,
                to,
                phase,
                phase_start,
                start,
                torque_start,
            } => {
                let dt = t - phase_start;
                let (fi, ti) = (self.index(from).unwrap_or(0), self.index(to).unwrap_or(0));
                w_oby = self.ratio(to) * u.secondary_speed_rad_s;
                let timeout = dt > p.phase_timeout_s[phase as usize - 1];
                let mut next = None;
                let mut stall = false;
                let mut abandon = None;
                match phase {
                    Phase::TorqueOffClutchOpen => {
                        // Torque down as a ramp; the clutch follows the actual torque so
                        // the engine neither flares nor jerks the driveline.
                        let c_lim =
                            torque_start.max(0.0) * (1.0 - dt / p.torque_ramp_down_s).max(0.0);
                        request = TorqueRequest::Limit(c_lim);
                        sync[fi] = SyncCommand::Engaged;
                        let transmitted = (u.driver.engine_torque_nm - loss).max(0.0);
                        clutch = if transmitted > p.torque_zero_nm {
                            self.engagement_for(
                                transmitted * p.clutch_capacity_factor + p.clutch_margin_nm,
                            )
                        } else {
                            0.0
                        };
                        if (u.driver.engine_torque_nm.abs() < p.torque_zero_nm
                            && self.clutch.clutch_capacity_nm(u.clutch_engagement)
                                < p.clutch_open_nm)
                            || timeout
                        {
                            next = Some(Phase::Synchronize);
                        }
                    }
                    Phase::Synchronize => {
                        // An upshift under speed control cuts the torque; an
                        // engine still above its losses after a moment does
                        // not follow speed requests: this shift goes on with
                        // limits, and after three such upshifts in a row, all.
                        if !self.torque_limits_only()
                            && w_oby < u.engine_speed_rad_s - p.sync_tolerance_rad_s
                            && dt > p.speed_ignored_after_s
                            && u.driver.engine_torque_nm > loss + p.torque_zero_nm
                        {
                            self.speed_watch.this_shift = true;
                            self.speed_watch.streak += 1;
                            if self.speed_watch.streak >= 3 {
                                self.speed_watch.declared_at_s = Some(t);
                                events.push(StrategyEvent::SpeedControlIgnored { t_s: t });
                            }
                        }
                        request = if self.torque_limits_only() {
                            TorqueRequest::Limit(self.approach_limit(
                                loss,
                                w_oby,
                                u.engine_speed_rad_s,
                            ))
                        } else {
                            TorqueRequest::Speed(w_oby / RAD_S_PER_RPM)
                        };
                        sync[ti] = SyncCommand::Synchronizing;
                        // A downshift is rev-matched: the engine, asked for
                        // w_oby, is there before the clutch closes (it speeds
                        // up in tens of ms). An upshift's engine falls only by
                        // its friction: phase III's clutch brings it down.
                        // An engine that has not come up by half the phase's
                        // time limit (it ignores speed requests, not yet
                        // known from an upshift) is left to the clutch.
                        let rev_matched = self.torque_limits_only()
                            || w_oby <= u.engine_speed_rad_s
                            || w_oby - u.engine_speed_rad_s < p.rev_match_band_rad_s
                            || dt > 0.5 * p.phase_timeout_s[1];
                        // The actuator's sensor says when the new gear is in.
                        let engaged = u.gear_engaged == Some(ti);
                        if engaged {
                            sync[ti] = SyncCommand::Engaged;
                        }
                        if engaged && (rev_matched || timeout) {
                            sync[ti] = SyncCommand::Engaged;
                            next = Some(Phase::ClutchClose);
                        } else if timeout {
                            // The new gear did not come: back into the old
                            // one if it is still in, else wait in neutral
                            // for the new one; never a phase III on a gear
                            // the sensor does not read.
                            abandon = Some(if u.gear_engaged == Some(fi) { from } else { to });
                        }
                    }
                    Phase::ClutchClose => {
                        sync[ti] = SyncCommand::Engaged;
                        // C_r ramps back to the driver's demand; the paper's law.
                        let c_r =
                            u.driver.driver_demand_nm.max(0.0) * (dt / p.torque_ramp_up_s).min(1.0);
                        // The engine is limited to C_r. Without speed control
                        // the engine may arrive with slip left from phase II:
                        // the limit then also brings it to the primary shaft.
                        let base = c_r.max(loss);
                        request = if self.torque_limits_only() {
                            TorqueRequest::Limit(self.approach_limit(
                                base,
                                u.primary_speed_rad_s,
                                u.engine_speed_rad_s,
                            ))
                        } else if slip_e < 0.0 {
                            // A downshift's engine behind the primary shaft
                            // (braking slows the shaft as the clutch closes):
                            // the rev match goes on, to the shaft's speed,
                            // until the clutch locks. (Dropping to the limit
                            // C_r, near 0 at the phase's start, once within
                            // lock_slip_rad_s let a prompt engine fall back
                            // by its friction: the braking 6->5 took 66 ms
                            // instead of 21 and ended at -27 rpm.)
                            TorqueRequest::Speed(u.primary_speed_rad_s / RAD_S_PER_RPM)
                        } else {
                            TorqueRequest::Limit(base)
                        };
                        let b_c = loss;
                        let gain = if u.driver.clutch_hot {
                            p.slip_gain_nm_s_rad * HOT_SLIP_GAIN_FACTOR
                        } else {
                            p.slip_gain_nm_s_rad
                        };
                        // The slip closes with the time constant
                        // `slip_close_time_constant_s` at least: the clutch
                        // carries the engine's inertia torque J_e slip / tau
                        // on top of C_r (an upshift's engine falls only by its
                        // friction, a downshift's may still be below w_oby).
                        let inertia = self.clutch.engine_inertia_kg_m2 * slip_e.abs()
                            / p.slip_close_time_constant_s;
                        let c_x = c_r + (gain * slip_e.abs()).max(inertia);
                        // The paper's law holds for an engine driving the
                        // clutch (the engine's losses b_c are its own). With
                        // the engine behind the shaft (a downshift, its
                        // speed match left to the clutch) the torque is the
                        // other way: the clutch pulls the engine up against
                        // its losses net of its own torque, feed-forward.
                        let (feedback, feedforward) = if slip_e >= 0.0 {
                            (
                                p.clutch_kp_per_nm * (u.c_p_nm + b_c - c_x),
                                1.0 - self.engagement_for(c_x - b_c),
                            )
                        } else {
                            let deficit = (b_c - u.driver.engine_torque_nm).max(0.0);
                            (0.0, 1.0 - self.engagement_for(c_x + deficit))
                        };
                        let r_c = feedback + feedforward;
                        self.law = ClutchLaw {
                            r_c,
                            feedback,
                            feedforward,
                            c_r_nm: c_x,
                        };
                        clutch = (1.0 - r_c).clamp(0.0, 1.0);
                        if engine_ahead < idle * p.anti_stall_fraction {
                            // The car stops under a braking downshift (its
                            // actuators took their time): closing would
                            // stall the engine. The gear is in; launch
                            // control takes the clutch, and opens it.
                            stall = true;
                            next = Some(Phase::None);
                        } else if dt > p.min_clutch_close_s && slip_e.abs() < p.lock_slip_rad_s
                            || timeout
                        {
                            next = Some(Phase::None);
                        }
                    }
                    Phase::None => {}
                }
                if timeout {
                    events.push(StrategyEvent::PhaseTimeout { phase, t_s: t });
                }
                if let Some(g) = abandon {
                    self.speed_watch.this_shift = false;
                    self.last_shift_end = t;
                    self.refuse(
                        t,
                        format!(
                            "shift {}->{}: gear {} did not engage",
                            from.code(),
                            to.code(),
                            to.code()
                        ),
                        events,
                    );
                    self.mode = if g == from {
                        Mode::Drive {
                            gear: from,
                            launching: true,
                        }
                    } else {
                        Mode::Engaging {
                            gear: to,
                            since: t,
                            from: None,
                            late: true,
                        }
                    };
                }
                match next {
                    Some(Phase::None) => {
                        self.mode = Mode::Drive {
                            gear: to,
                            launching: stall,
                        };
                        // An upshift the engine followed breaks the streak.
                        if to.code() > from.code() && !self.speed_watch.this_shift {
                            self.speed_watch.streak = 0;
                        }
                        self.speed_watch.this_shift = false;
                        self.last_shift_end = t;
                        events.push(StrategyEvent::ShiftDone {
                            from,
                            to,
                            duration_s: t - start,
                        });
                        clutch = if stall { 0.0 } else { 1.0 };
                    }
                    Some(ph) => {
                        self.mode = Mode::Shifting {
                            from,
                            to,
                            phase: ph,
                            phase_start: t,
                            start,
                            torque_start,
                        };
                        events.push(StrategyEvent::PhaseEntered { phase: ph, t_s: t });
                    }
                    None => {}
                }
                let actual = if matches!(phase, Phase::TorqueOffClutchOpen) {
                    from
                } else if matches!(phase, Phase::ClutchClose) {
                    to
                } else {
                    Gear::Neutral
                };
                (actual, to, phase)
            }
        };
        self.paddle_up_was = u.driver.paddle_up;
        self.paddle_down_was = u.driver.paddle_down;
        self.kickdown_was = u.driver.kickdown;
        StrategyOutputs {
            clutch_command: clutch,
            sync,
            torque_request: request,
            gear_actual,
            gear_target,
            phase,
            selector: self.selector,
            park: self.selector == Selector::P,
            refused: t < self.refused_until,
            w_oby_rad_s: w_oby,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A strategy launching in 1st: D at standstill, engaged, then `rpm`
    /// at `pedal_pct`; the clutch command after one step.
    fn launch_command(clutch_hot: bool, rpm: f64, pedal_pct: f64) -> f64 {
        let plant = DrivelineParams::default();
        let mut s = Strategy::new(StrategyParams::default(), &plant).expect("strategy");
        let mut ev = Vec::new();
        let mut u = StrategyInputs {
            driver: Readings {
                selector_request: Some(Selector::D),
                brake: true,
                engine_running: true,
                clutch_hot,
                ..Readings::default()
            },
            engine_speed_rad_s: 800.0 * RAD_S_PER_RPM,
            ..StrategyInputs::default()
        };
        s.step(0.0, &u, &mut ev);
        // The shift actuator's sensor: 1st is in.
        u.gear_engaged = Some(0);
        s.step(0.001, &u, &mut ev);
        assert!(
            matches!(
                s.mode,
                Mode::Drive {
                    launching: true,
                    ..
                }
            ),
            "{:?}",
            s.mode
        );
        u.driver.brake = false;
        u.driver.pedal_pct = pedal_pct;
        u.driver.engine_torque_nm = 120.0;
        u.driver.engine_loss_nm = 20.0;
        u.engine_speed_rad_s = rpm * RAD_S_PER_RPM;
        s.step(0.002, &u, &mut ev).clutch_command
    }

    #[test]
    fn a_hot_clutch_launches_at_a_lower_engine_speed() {
        // At 50 % pedal the normal launch speed is 1500 rpm, the hot one 1080:
        // at 1300 rpm the cold clutch lets the engine rise, the hot one pulls it down.
        let (cold, hot) = (
            launch_command(false, 1300.0, 50.0),
            launch_command(true, 1300.0, 50.0),
        );
        assert!(hot > cold + 0.01, "hot {hot} cold {cold}");
        // At the hot launch speed the hot clutch carries the engine's torque alone.
        let at = launch_command(true, 800.0 + 0.5 * 0.4 * (2200.0 - 800.0), 50.0);
        let none = launch_command(false, 800.0 + 0.5 * (2200.0 - 800.0), 50.0);
        assert!((at - none).abs() < 1e-9, "{at} {none}");
    }

    /// An actuator fault (`shift_inhibit`) refuses the shift the schedule
    /// would start, and a paddle; without it the same step starts it.
    #[test]
    fn an_actuator_fault_refuses_shifts() {
        let plant = DrivelineParams::default();
        for inhibit in [false, true] {
            let mut s = Strategy::new(StrategyParams::default(), &plant).expect("strategy");
            let mut ev = Vec::new();
            let mut u = StrategyInputs {
                driver: Readings {
                    selector_request: Some(Selector::D),
                    engine_running: true,
                    pedal_pct: 30.0,
                    ..Readings::default()
                },
                engine_speed_rad_s: 300.0,
                primary_speed_rad_s: 300.0,
                gear_engaged: Some(0),
                ..StrategyInputs::default()
            };
            s.step(0.0, &u, &mut ev);
            s.step(0.001, &u, &mut ev);
            // Locked in 1st at 50 km/h: the schedule wants 2nd.
            s.mode = Mode::Drive {
                gear: Gear::Forward(0),
                launching: false,
            };
            u.vehicle_speed_kmh = 50.0;
            u.secondary_speed_rad_s = 300.0 / 3.6;
            u.driver.shift_inhibit = inhibit;
            ev.clear();
            s.step(10.0, &u, &mut ev);
            let started = ev
                .iter()
                .any(|e| matches!(e, StrategyEvent::ShiftStarted { .. }));
            assert_eq!(started, !inhibit, "inhibit {inhibit}: {ev:?}");
        }
    }
}
