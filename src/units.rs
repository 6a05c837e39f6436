//! Unit conversions, written once. A leaf: no other module of the crate.

/// rpm per rad/s: `60 / (2 pi)`.
pub const RPM_PER_RAD_S: f64 = 60.0 / (2.0 * std::f64::consts::PI);
/// rad/s per rpm: `2 pi / 60`.
pub const RAD_S_PER_RPM: f64 = 2.0 * std::f64::consts::PI / 60.0;
/// km/h per m/s.
pub const KMH_PER_M_S: f64 = 3.6;
/// Standard gravity, m/s^2.
pub const GRAVITY_M_S2: f64 = 9.81;
