//! Clutch and transmission oil temperatures, two lumped heat capacities.
//! Pure: the caller gives the powers and the step.
//!
//! - The clutch (disc, pressure plate, flywheel face) takes the friction
//!   power of its slip, `|C_clutch (w_engine - w_disc)|`, and gives heat to
//!   the oil and housing through a conductance:
//!   `C_c dT_c/dt = P_slip - G_co (T_c - T_o)`.
//! - The oil and case take the gearbox losses (a fraction of the power it
//!   transmits) and the clutch's heat, and lose heat to the ambient:
//!   `C_o dT_o/dt = eta |P| + G_co (T_c - T_o) - G_oa (T_o - T_a)`.
//!
//! The step is explicit: the time constants (`C/G`, minutes) are five
//! orders above the plant's steps.

use serde::Deserialize;

/// Thermal parameters (TOML `[thermal]`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThermalParams {
    /// Heat capacity of the clutch, J/K. Default 3500 (about 7.5 kg of
    /// cast iron and steel at 460 J/(kg K)).
    pub clutch_heat_capacity_j_k: f64,
    /// Clutch to oil and housing, W/K. Default 20.
    pub clutch_to_oil_w_k: f64,
    /// Heat capacity of the oil and the gearbox case, J/K. Default 15000.
    pub oil_heat_capacity_j_k: f64,
    /// Oil and case to the ambient, W/K. Default 12 (600 W of losses hold
    /// the oil 50 K above the ambient).
    pub oil_to_ambient_w_k: f64,
    /// Gearbox losses as a fraction of the transmitted power. Default 0.02.
    pub gearbox_loss_fraction: f64,
    /// Ambient temperature, degC. Default 25.
    pub ambient_degc: f64,
    /// Clutch over-temperature: above it, a DTC and the protective
    /// strategy, degC. Default 250.
    pub clutch_limit_degc: f64,
    /// The clutch over-temperature heals below this, degC. Default 200.
    pub clutch_recover_degc: f64,
    /// Oil over-temperature, degC. Default 130.
    pub oil_limit_degc: f64,
    /// The oil over-temperature heals below this, degC. Default 120.
    pub oil_recover_degc: f64,
}

impl Default for ThermalParams {
    fn default() -> Self {
        Self {
            clutch_heat_capacity_j_k: 3500.0,
            clutch_to_oil_w_k: 20.0,
            oil_heat_capacity_j_k: 15_000.0,
            oil_to_ambient_w_k: 12.0,
            gearbox_loss_fraction: 0.02,
            ambient_degc: 25.0,
            clutch_limit_degc: 250.0,
            clutch_recover_degc: 200.0,
            oil_limit_degc: 130.0,
            oil_recover_degc: 120.0,
        }
    }
}

/// Error in thermal parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("thermal.{key} = {value}: {why}")]
pub struct ThermalError {
    pub key: &'static str,
    pub value: f64,
    pub why: &'static str,
}

impl ThermalParams {
    pub fn validate(&self) -> Result<(), ThermalError> {
        for (key, value) in [
            ("clutch_heat_capacity_j_k", self.clutch_heat_capacity_j_k),
            ("oil_heat_capacity_j_k", self.oil_heat_capacity_j_k),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ThermalError {
                    key,
                    value,
                    why: "must be > 0",
                });
            }
        }
        for (key, value) in [
            ("clutch_to_oil_w_k", self.clutch_to_oil_w_k),
            ("oil_to_ambient_w_k", self.oil_to_ambient_w_k),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ThermalError {
                    key,
                    value,
                    why: "must be >= 0",
                });
            }
        }
        if !(0.0..=0.5).contains(&self.gearbox_loss_fraction) {
            return Err(ThermalError {
                key: "gearbox_loss_fraction",
                value: self.gearbox_loss_fraction,
                why: "must be within 0..=0.5",
            });
        }
        if self
            .clutch_recover_degc
            .partial_cmp(&self.clutch_limit_degc)
            != Some(std::cmp::Ordering::Less)
        {
            return Err(ThermalError {
                key: "clutch_recover_degc",
                value: self.clutch_recover_degc,
                why: "must be below clutch_limit_degc",
            });
        }
        if self.oil_recover_degc.partial_cmp(&self.oil_limit_degc) != Some(std::cmp::Ordering::Less)
        {
            return Err(ThermalError {
                key: "oil_recover_degc",
                value: self.oil_recover_degc,
                why: "must be below oil_limit_degc",
            });
        }
        Ok(())
    }
}

/// The two temperatures.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ThermalState {
    pub clutch_degc: f64,
    pub oil_degc: f64,
    /// Friction work done in the clutch, J.
    pub clutch_energy_j: f64,
}

impl ThermalState {
    /// Both at `degc`.
    #[must_use]
    pub fn at(degc: f64) -> Self {
        Self {
            clutch_degc: degc,
            oil_degc: degc,
            clutch_energy_j: 0.0,
        }
    }

    /// Advances `dt_s` with the clutch's slip power and the power the
    /// gearbox transmits, W.
    pub fn step(&mut self, p: &ThermalParams, slip_power_w: f64, transmitted_w: f64, dt_s: f64) {
        let slip = slip_power_w.abs();
        let to_oil = p.clutch_to_oil_w_k * (self.clutch_degc - self.oil_degc);
        let to_ambient = p.oil_to_ambient_w_k * (self.oil_degc - p.ambient_degc);
        let losses = p.gearbox_loss_fraction * transmitted_w.abs();
        self.clutch_degc += (slip - to_oil) * dt_s / p.clutch_heat_capacity_j_k;
        self.oil_degc += (losses + to_oil - to_ambient) * dt_s / p.oil_heat_capacity_j_k;
        self.clutch_energy_j += slip * dt_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn slip_heat_without_cooling_raises_the_clutch_by_energy_over_capacity() {
        let p = ThermalParams {
            clutch_to_oil_w_k: 0.0,
            oil_to_ambient_w_k: 0.0,
            ..ThermalParams::default()
        };
        let mut s = ThermalState::at(40.0);
        // A launch: 150 N m at 100 rad/s of slip for 1.5 s = 22.5 kJ.
        for _ in 0..1500 {
            s.step(&p, 150.0 * 100.0, 0.0, 1e-3);
        }
        assert_relative_eq!(s.clutch_energy_j, 22_500.0, max_relative = 1e-12);
        assert_relative_eq!(
            s.clutch_degc,
            40.0 + 22_500.0 / 3500.0,
            max_relative = 1e-12
        );
        assert_relative_eq!(s.oil_degc, 40.0);
    }

    #[test]
    fn the_oil_settles_where_losses_meet_cooling_and_heat_is_conserved() {
        let p = ThermalParams::default();
        let mut s = ThermalState::at(25.0);
        // 30 kW through the box: 600 W of losses, 50 K above ambient at rest.
        for _ in 0..(4 * 3600 * 10) {
            s.step(&p, 0.0, 30_000.0, 0.1);
        }
        assert_relative_eq!(s.oil_degc, 75.0, max_relative = 1e-3);
        assert_relative_eq!(s.clutch_degc, s.oil_degc, max_relative = 1e-3);
        // Without losses to the ambient, the heat put in is all stored.
        let q = ThermalParams {
            oil_to_ambient_w_k: 0.0,
            ..ThermalParams::default()
        };
        let mut s = ThermalState::at(25.0);
        for _ in 0..10_000 {
            s.step(&q, 5_000.0, 10_000.0, 0.01);
        }
        let stored = (s.clutch_degc - 25.0) * q.clutch_heat_capacity_j_k
            + (s.oil_degc - 25.0) * q.oil_heat_capacity_j_k;
        assert_relative_eq!(stored, (5_000.0 + 200.0) * 100.0, max_relative = 1e-9);
    }

    #[test]
    fn bad_parameters_are_named() {
        let p = ThermalParams {
            clutch_recover_degc: 300.0,
            ..ThermalParams::default()
        };
        assert_eq!(p.validate().map_err(|e| e.key), Err("clutch_recover_degc"));
        assert!(ThermalParams::default().validate().is_ok());
    }
}
