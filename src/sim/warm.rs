//! The plant's matrices built ahead of need: a short built-in drive through
//! the closed loop (launch, every gear up and down, a kickdown, braking to
//! rest, reverse) on the daemon's own driveline, solver and strategy
//! settings, whose configurations' matrices then warm the daemon's plant.
//! Natively it takes about a tenth of a second; under QEMU/TCG several, on
//! the daemon's build worker thread, off the real-time path. Pure.

use std::path::Path;

use crate::model::DrivelineParams;
use crate::peers::cycle::{Cycle, CycleError};
use crate::peers::engine::EngineParams;
use crate::sim::SimError;
use crate::sim::closed_loop::ClosedLoop;
use crate::sim::drive;
use crate::solver::{Built, SolverParams};
use crate::tcu::StrategyParams;

/// The built-in drive (the driving-cycle format of `tests/cycles`).
const DRIVE: &str = r#"
duration_s = 52.0
#         t_s   pedal  brake  selector
points = [
  [0.0,   0.0,   1, "N"],
  [0.5,   0.0,   1, "D"],
  [1.0,   70.0,  0, "D"],
  [14.0,  30.0,  0, "D"],
  [20.0,  100.0, 0, "D"],
  [22.0,  20.0,  0, "D"],
  [26.0,  0.0,   0, "D"],
  [28.0,  0.0,   1, "D"],
  [41.0,  0.0,   1, "N"],
  [42.0,  0.0,   1, "R"],
  [43.0,  20.0,  0, "R"],
  [47.0,  0.0,   1, "R"],
  [50.0,  0.0,   1, "N"],
]
"#;

/// Why the warm-up drive could not run.
#[derive(Debug, thiserror::Error)]
pub enum WarmUpError {
    #[error(transparent)]
    Cycle(#[from] CycleError),
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// The built-in drive in progress, advanced a slice at a time (so that
/// the build worker can serve the plant's own requests in between).
pub struct WarmUp {
    cycle: Cycle,
    cl: ClosedLoop,
    k: usize,
    steps: usize,
    events: Vec<crate::tcu::StrategyEvent>,
    /// Keys already handed out by [`Self::new_built`].
    sent: std::collections::HashSet<u64>,
}

impl WarmUp {
    pub fn new(
        driveline: &DrivelineParams,
        solver: &SolverParams,
        engine: EngineParams,
        strategy: StrategyParams,
    ) -> Result<Self, WarmUpError> {
        let cycle = Cycle::parse(Path::new("<built-in warm-up drive>"), DRIVE)?;
        let cl = ClosedLoop::new(driveline, solver, engine, strategy)?;
        let steps = (cycle.duration_s / drive::PERIOD_S) as usize;
        Ok(Self {
            cycle,
            cl,
            k: 0,
            steps,
            events: Vec::new(),
            sent: std::collections::HashSet::new(),
        })
    }

    /// Drives `periods` more control periods; `false` once the drive is over.
    pub fn advance(&mut self, periods: usize) -> bool {
        let end = (self.k + periods).min(self.steps);
        while self.k < end {
            let d = self.cycle.at(self.k as f64 * drive::PERIOD_S);
            self.events.clear();
            let _ = self.cl.step(&d, drive::PERIOD_S, &mut self.events);
            self.k += 1;
        }
        self.k < self.steps
    }

    /// The configurations built since the last call.
    pub fn new_built(&mut self) -> Vec<Built> {
        let mut all = self.cl.transmission.solver.export_built();
        all.retain(|b| self.sent.insert(b.key()));
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_warm_up_drive_builds_the_common_configurations() {
        let mut w = WarmUp::new(
            &DrivelineParams::default(),
            &SolverParams::default(),
            EngineParams::default(),
            StrategyParams::default(),
        )
        .expect("runs");
        while w.advance(1000) {}
        let built = w.new_built();
        assert!(built.len() > 100, "{} configurations", built.len());
    }

    /// The keys a run built, requested by a later run with deferred builds
    /// and built before it drives, leave it little to rent: it queues a
    /// fraction of a cold run's build jobs during the drive and spends less
    /// plant time in the fine method.
    #[test]
    fn kept_configurations_are_built_ahead_of_need() {
        let new = || {
            WarmUp::new(
                &DrivelineParams::default(),
                &SolverParams::default(),
                EngineParams::default(),
                StrategyParams::default(),
            )
            .expect("runs")
        };
        let mut first = new();
        while first.advance(1000) {}
        let keys = first.cl.transmission.solver.built_keys();
        assert!(keys.len() > 100, "{} keys", keys.len());
        // Cold and kept runs, both with deferred builds served at each period.
        let run = |kept: &[u64]| {
            let mut w = new();
            let t = &mut w.cl.transmission;
            let mut builder = t.solver.defer_builds(&t.plant);
            let queued = t.solver.request_builds(&t.plant, kept);
            let mut jobs = Vec::new();
            t.solver.take_build_jobs(&mut jobs);
            for j in jobs.drain(..) {
                t.solver.insert_built(builder.build(&j));
            }
            let mut during = 0;
            while w.advance(1) {
                let t = &mut w.cl.transmission;
                t.solver.take_build_jobs(&mut jobs);
                during += jobs.len();
                for j in jobs.drain(..) {
                    t.solver.insert_built(builder.build(&j));
                }
            }
            (queued, during, w.cl.transmission.solver.stats().fine_s)
        };
        let (q0, during0, fine0) = run(&[]);
        let (q1, during1, fine1) = run(&keys);
        assert_eq!(q0, 0);
        assert_eq!(q1, keys.len(), "every kept key is a configuration");
        eprintln!(
            "kept {} keys; jobs during the drive {during0} cold, {during1} kept; plant time by the fine method {fine0:.4} s cold, {fine1:.4} s kept",
            keys.len()
        );
        assert!(
            during0 > 100 && during1 * 4 < during0,
            "{during0} {during1}"
        );
        // Builds served at once here: the rent saved is small (most fine
        // pieces are events); with a build worker's delay it is the rest.
        assert!(
            fine1 < 0.9 * fine0,
            "fine method {fine1} s kept, {fine0} s cold"
        );
        // Keys this driveline has no configuration for are ignored.
        let t = &mut new().cl.transmission;
        let _ = t.solver.defer_builds(&t.plant);
        assert_eq!(t.solver.request_builds(&t.plant, &[u64::MAX, 3 << 40]), 0);
    }
}
