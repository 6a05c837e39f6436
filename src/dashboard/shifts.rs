//! The shifts as the dashboard shows them: each one's phases, end slip and
//! clutch energy, and the last one's three-phase trace (`w_e`, `w_p`,
//! `w_s` times the engaged gear's ratio, `w_oby`, the phase), as
//! `shift.png` draws it. Fed one [`StepSample`] per control step; a shift
//! is the time the strategy's phase is not 0. Pure.

use std::collections::VecDeque;
use std::sync::Arc;

use serde::Serialize;

use crate::units::RPM_PER_RAD_S;

/// Shifts kept in the table.
pub const SHIFTS_KEPT: usize = 10;
/// Samples kept before a shift starts, and after it ends, for its plot.
pub const PRE_ROLL: usize = 100;
pub const POST_ROLL: usize = 100;
/// A shift's trace holds at most this many samples (longer shifts keep
/// their first ones).
pub const TRACE_MAX: usize = 8000;

/// What one control step gives the recorder.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct StepSample {
    pub t_s: f64,
    /// The strategy's phase: 0 none, 1..=3.
    pub phase: u8,
    /// The gear engaged, in the bus coding (0 N, 1..6, 7 R).
    pub gear: u8,
    pub w_e_rad_s: f64,
    pub w_p_rad_s: f64,
    /// `w_s` times the ratio of the gear engaged (0 in neutral), rad/s.
    pub w_s_geared_rad_s: f64,
    pub w_oby_rad_s: f64,
    /// Clutch slip energy since the start, J.
    pub clutch_energy_j: f64,
}

/// One shift, as the table shows it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ShiftRow {
    pub from: u8,
    pub to: u8,
    pub start_s: f64,
    pub duration_ms: f64,
    /// Time in phases I, II and III, ms.
    pub phase_ms: [f64; 3],
    /// Phases that ended on their time limit (1..=3).
    pub time_limits: Vec<u8>,
    /// Engine minus primary shaft speed at the end, rpm.
    pub end_slip_rpm: f64,
    /// Clutch slip energy during the shift, J.
    pub clutch_energy_j: f64,
}

/// The samples of one shift and around it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ShiftTrace {
    pub row: ShiftRow,
    pub t_s: Vec<f64>,
    pub w_e_rad_s: Vec<f64>,
    pub w_p_rad_s: Vec<f64>,
    pub w_s_geared_rad_s: Vec<f64>,
    pub w_oby_rad_s: Vec<f64>,
    pub phase: Vec<u8>,
}

impl ShiftTrace {
    fn push(&mut self, s: &StepSample) {
        if self.t_s.len() >= TRACE_MAX {
            return;
        }
        self.t_s.push(s.t_s);
        self.w_e_rad_s.push(s.w_e_rad_s);
        self.w_p_rad_s.push(s.w_p_rad_s);
        self.w_s_geared_rad_s.push(s.w_s_geared_rad_s);
        self.w_oby_rad_s.push(s.w_oby_rad_s);
        self.phase.push(s.phase);
    }
}

/// A shift under way (or its post-roll).
#[derive(Debug)]
struct Open {
    row: ShiftRow,
    trace: ShiftTrace,
    energy_start_j: f64,
    last_t_s: f64,
    /// Post-roll samples still to take once it ended.
    ended: Option<usize>,
}

/// Records the shifts from the control steps.
#[derive(Debug, Default)]
pub struct ShiftRecorder {
    recent: VecDeque<StepSample>,
    open: Option<Open>,
    rows: VecDeque<ShiftRow>,
    last: Option<Arc<ShiftTrace>>,
    count: u64,
}

impl ShiftRecorder {
    /// One control step; `timeout` is a phase (1..=3) that hit its time
    /// limit in it.
    pub fn observe(&mut self, s: &StepSample, timeout: Option<u8>) {
        let mut finished = false;
        match &mut self.open {
            None if s.phase != 0 => {
                let mut trace = ShiftTrace::default();
                for r in &self.recent {
                    trace.push(r);
                }
                let from = self.recent.back().map_or(s.gear, |r| r.gear);
                self.open = Some(Open {
                    row: ShiftRow {
                        from,
                        start_s: s.t_s,
                        ..ShiftRow::default()
                    },
                    trace,
                    energy_start_j: self
                        .recent
                        .back()
                        .map_or(s.clutch_energy_j, |r| r.clutch_energy_j),
                    last_t_s: s.t_s,
                    ended: None,
                });
                if let Some(o) = &mut self.open {
                    o.trace.push(s);
                }
            }
            None => {}
            Some(o) => {
                o.trace.push(s);
                match o.ended {
                    None if s.phase == 0 => {
                        o.row.to = s.gear;
                        o.row.duration_ms = (s.t_s - o.row.start_s) * 1e3;
                        o.row.end_slip_rpm = (s.w_e_rad_s - s.w_p_rad_s) * RPM_PER_RAD_S;
                        o.row.clutch_energy_j = s.clutch_energy_j - o.energy_start_j;
                        o.ended = Some(POST_ROLL);
                        self.count += 1;
                        if self.rows.len() == SHIFTS_KEPT {
                            self.rows.pop_front();
                        }
                        self.rows.push_back(o.row.clone());
                    }
                    None => {
                        let k = usize::from(s.phase.clamp(1, 3) - 1);
                        o.row.phase_ms[k] += (s.t_s - o.last_t_s) * 1e3;
                        if let Some(p) = timeout.filter(|p| (1..=3).contains(p))
                            && !o.row.time_limits.contains(&p)
                        {
                            o.row.time_limits.push(p);
                        }
                    }
                    Some(ref mut left) => {
                        *left -= 1;
                        finished = *left == 0 || s.phase != 0;
                    }
                }
                o.last_t_s = s.t_s;
            }
        }
        if finished && let Some(mut o) = self.open.take() {
            o.trace.row = o.row;
            self.last = Some(Arc::new(o.trace));
            // A shift that starts within the post-roll starts on the next step.
        }
        if self.recent.len() == PRE_ROLL {
            self.recent.pop_front();
        }
        self.recent.push_back(*s);
    }

    /// The last shifts, oldest first.
    pub fn rows(&self) -> impl Iterator<Item = &ShiftRow> {
        self.rows.iter()
    }

    /// Shifts ended since the start.
    #[must_use]
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The last shift's trace, once its post-roll is taken.
    #[must_use]
    pub fn last_trace(&self) -> Option<Arc<ShiftTrace>> {
        self.last.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64, phase: u8, gear: u8) -> StepSample {
        StepSample {
            t_s,
            phase,
            gear,
            w_e_rad_s: 200.0 + f64::from(phase),
            w_p_rad_s: 200.0,
            w_s_geared_rad_s: 199.0,
            w_oby_rad_s: 150.0,
            clutch_energy_j: t_s * 10.0,
        }
    }

    #[test]
    fn a_shift_is_its_phases_with_a_trace_around_it() {
        let mut r = ShiftRecorder::default();
        let mut t = 0.0;
        let mut step = |r: &mut ShiftRecorder, phase, gear, n: usize, timeout| {
            for _ in 0..n {
                t += 0.001;
                r.observe(&sample(t, phase, gear), timeout);
            }
        };
        step(&mut r, 0, 1, 500, None);
        step(&mut r, 1, 1, 100, None);
        step(&mut r, 2, 0, 50, Some(2));
        step(&mut r, 3, 2, 200, None);
        assert_eq!(r.count(), 0, "not ended yet");
        step(&mut r, 0, 2, 1, None);
        assert_eq!(r.count(), 1);
        let row = r.rows().next().expect("row").clone();
        assert_eq!((row.from, row.to), (1, 2));
        assert!((row.duration_ms - 350.0).abs() < 1.5, "{row:?}");
        for (got, want) in row.phase_ms.iter().zip([100.0, 50.0, 200.0]) {
            assert!((got - want).abs() < 1.5, "{row:?}");
        }
        assert_eq!(row.time_limits, vec![2]);
        assert!((row.end_slip_rpm - 0.0).abs() < 1e-9);
        assert!((row.clutch_energy_j - 3.5).abs() < 0.05, "{row:?}");
        assert!(r.last_trace().is_none(), "the post-roll first");
        step(&mut r, 0, 2, POST_ROLL, None);
        let tr = r.last_trace().expect("trace");
        assert_eq!(tr.row, row);
        assert_eq!(tr.t_s.len(), PRE_ROLL + 350 + 1 + POST_ROLL);
        assert_eq!(tr.phase.iter().filter(|p| p.eq(&&2)).count(), 50);
        assert!(tr.t_s.windows(2).all(|w| w[1] > w[0]));
    }

    #[test]
    fn the_table_keeps_the_last_shifts() {
        let mut r = ShiftRecorder::default();
        let mut t = 0.0;
        for k in 0..(SHIFTS_KEPT as u8 + 3) {
            for phase in [0, 1, 3, 0] {
                for _ in 0..20 {
                    t += 0.001;
                    r.observe(&sample(t, phase, k), None);
                }
            }
        }
        assert_eq!(r.count(), u64::from(SHIFTS_KEPT as u8 + 3));
        assert_eq!(r.rows().count(), SHIFTS_KEPT);
        assert_eq!(r.rows().last().map(|s| s.to), Some(SHIFTS_KEPT as u8 + 2));
    }
}
