//! How the driveline of `crate::model` is integrated in time: the solver's
//! settings ([`SolverParams`], the `[solver]` table of the config), and the
//! [`Solver`] that owns them with the exact integrator's matrix cache, apart
//! from the physical state it advances (as rapier keeps its integration
//! parameters apart from the bodies).
//!
//! - [`exact`]: exact pieces between events (matrix exponentials per
//!   contact and stick/slip configuration), the fine method for the pieces
//!   in which something changes; the cache and its counters.
//! - `system`: one configuration's linear system, the state layout, the
//!   matrices of a piece, the inputs a control period holds.
//! - `quiet`: whole 1 ms periods in one product where an energy bound
//!   proves that nothing changes inside them.
//! - [`keep`]: the configurations a run built, kept for the next run.
//! - [`rig`]: the same exact pieces for the gearbox alone (the rig of
//!   `simulate --scenario`).
//!
//! Pure: no clock, no I/O. The trajectory depends only on the inputs and
//! the settings, never on timing.

pub mod exact;
pub mod keep;
mod quiet;
pub mod rig;
mod system;

use serde::Deserialize;

pub use exact::{BuildJob, Builder, Built, ExactCache, ExactStats};
pub use rig::{GearboxExact, RigStats};
pub use system::MAX_EXACT_GEARS;

use crate::model::driveline::{Driveline, DrivelineInputs, DrivelineState, Event};
use system::Steps;

/// Integration method of the driveline.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// Exact matrix-exponential pieces between events, the fine method for
    /// the pieces in which something changes ([`exact`]).
    Exact,
    /// The paper's semi-implicit method at `mesh_step_rad` steps throughout.
    Substep,
}

/// Solver settings (the `[solver]` table).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverParams {
    /// How the driveline is integrated. Default `exact`.
    pub integrator: Integrator,
    /// Fine method: largest step, s (the gearbox meshes need ~1e-5), in
    /// (0, 1e-3]. Default 1e-5.
    pub max_substep_s: f64,
    /// Fine method: phase advance of the stiffest mesh oscillation per step,
    /// rad, in (0, 1.5] (stable below 2). 0.1 resolves the rattle; up to ~1
    /// trades that accuracy for speed on slow machines. Default 0.1.
    pub mesh_step_rad: f64,
    /// Exact method: phase advance of the stiffest mesh oscillation per
    /// event-detection piece, rad, in (0, 4] (the pieces are exact whatever
    /// their length; this sets how finely contact changes are looked for: a
    /// quintic Hermite interpolation of every mesh deflection over the
    /// piece). Default 3.
    pub event_step_rad: f64,
    /// Exact method: in quiet stretches take six such pieces (a 1 ms period)
    /// in one, where an energy bound proves that nothing changes inside it
    /// (same trajectory, to rounding). `false` keeps the short pieces
    /// throughout (for comparison). Default true.
    pub quiet_periods: bool,
}

impl Default for SolverParams {
    fn default() -> Self {
        Self {
            integrator: Integrator::Exact,
            max_substep_s: 1e-5,
            mesh_step_rad: 0.1,
            event_step_rad: 3.0,
            quiet_periods: true,
        }
    }
}

/// A solver setting out of its range; `field` is the key in `[solver]`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: must be within {range}")]
pub struct SolverError {
    pub field: &'static str,
    pub value: f64,
    pub range: &'static str,
}

impl SolverParams {
    pub fn validate(&self) -> Result<(), SolverError> {
        let check = |field, ok: bool, value: f64, range| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(SolverError {
                    field,
                    value,
                    range,
                })
            }
        };
        let (s, m, e) = (self.max_substep_s, self.mesh_step_rad, self.event_step_rad);
        check("max_substep_s", s > 0.0 && s <= 1e-3, s, "(0, 1e-3]")?;
        check("mesh_step_rad", m > 0.0 && m <= 1.5, m, "(0, 1.5]")?;
        check("event_step_rad", e > 0.0 && e <= 4.0, e, "(0, 4]")
    }
}

/// The integrator of one driveline: its settings, resolved step sizes and
/// the exact method's cache. Clone it to keep a warm cache.
#[derive(Clone, Debug)]
pub struct Solver {
    pub params: SolverParams,
    steps: Steps,
    cache: ExactCache,
}

impl Solver {
    /// Resolves the step sizes for `dl`'s meshes.
    pub fn new(dl: &Driveline, params: &SolverParams) -> Result<Self, SolverError> {
        params.validate()?;
        let gb = &dl.gearbox;
        // Exact pieces: a whole number of them per millisecond.
        let per_ms = (1e-3 / gb.step_for(1e-3, params.event_step_rad)).ceil();
        Ok(Self {
            params: params.clone(),
            steps: Steps {
                exact_s: 1e-3 / per_ms,
                fine_s: gb.step_for(params.max_substep_s, params.mesh_step_rad),
                quiet: params.quiet_periods,
            },
            cache: ExactCache::default(),
        })
    }

    /// Advances `dt` seconds with inputs held, with the configured
    /// [`Integrator`].
    pub fn step(
        &mut self,
        dl: &Driveline,
        st: &mut DrivelineState,
        u: &DrivelineInputs,
        dt: f64,
        events: &mut Vec<Event>,
    ) {
        if self.params.integrator == Integrator::Exact && dl.gearbox.n <= MAX_EXACT_GEARS {
            exact::step(dl, &self.steps, &mut self.cache, st, u, dt, events);
        } else {
            dl.step_fine(st, u, dt, self.steps.fine_s, events);
        }
    }

    /// From now on the exact method's matrices are built by the returned
    /// [`Builder`] (on another thread: the daemon's real-time path then does
    /// no build), not inline: a configuration due for them is queued
    /// ([`take_build_jobs`](Self::take_build_jobs)) and keeps the fine method
    /// until [`insert_built`](Self::insert_built) brings them. The trajectory
    /// then depends on when they arrive; offline runs keep inline builds.
    pub fn defer_builds(&mut self, dl: &Driveline) -> Builder {
        self.cache.defer();
        Builder::new(dl, self.steps)
    }

    /// Moves the queued build jobs to `out`.
    pub fn take_build_jobs(&mut self, out: &mut Vec<BuildJob>) {
        self.cache.take_jobs(out);
    }

    /// Brings built matrices into the cache (counted in `configs_built`).
    pub fn insert_built(&mut self, built: Built) {
        self.cache.insert(built);
    }

    /// Every configuration's matrices built so far (to warm another
    /// solver of the same driveline and settings).
    #[must_use]
    pub fn export_built(&self) -> Vec<Built> {
        self.cache.export()
    }

    /// The keys of the configurations whose matrices were built so far, in
    /// the order they came: a later run of the same driveline can build
    /// them ahead of need ([`request_builds`](Self::request_builds)).
    #[must_use]
    pub fn built_keys(&self) -> Vec<u64> {
        self.cache.built_keys()
    }

    /// With deferred builds, queues the configurations `keys` (from
    /// [`built_keys`](Self::built_keys), perhaps of an earlier run) for the
    /// [`Builder`]; keys that `dl` has no configuration for are ignored.
    /// Returns how many were queued.
    pub fn request_builds(&mut self, dl: &Driveline, keys: &[u64]) -> usize {
        self.cache.request(keys, dl.gearbox.n)
    }

    /// Piece length of the exact method, s.
    #[must_use]
    pub fn exact_step_s(&self) -> f64 {
        self.steps.exact_s
    }

    /// The exact integrator's counters since the start (or the last reset).
    #[must_use]
    pub fn stats(&self) -> ExactStats {
        self.cache.stats
    }

    #[cfg(test)]
    pub(crate) fn cache(&self) -> &ExactCache {
        &self.cache
    }

    /// Zeroes the counters; the cache stays.
    pub fn reset_stats(&mut self) {
        self.cache.stats = ExactStats::default();
    }
}
