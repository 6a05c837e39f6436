//! Counter-based debouncing of a monitor's reports, as AUTOSAR's Dem does
//! it: each report moves a counter one step toward the failed or the passed
//! threshold ("jump" to zero first when the direction changes), and a test
//! result is qualified only when a threshold is reached. Pure.

/// The debouncer's thresholds, in monitor reports.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct DebounceParams {
    /// Consecutive failed reports before the fault is qualified, >= 1.
    pub fail_reports: u16,
    /// Consecutive passed reports before the fault is healed, >= 1.
    pub pass_reports: u16,
}

/// A qualified test result.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Verdict {
    Failed,
    Passed,
}

/// The counter of one monitored fault.
#[derive(Clone, Debug, Default)]
pub struct Debounce {
    /// In `-pass_reports..=fail_reports`.
    counter: i32,
    qualified: Option<Verdict>,
}

impl Debounce {
    /// Feeds one report (`true`: the monitor saw the fault). Returns the
    /// verdict when this report qualified one that differs from the last.
    pub fn report(&mut self, failed: bool, p: DebounceParams) -> Option<Verdict> {
        let (fail, pass) = (
            i32::from(p.fail_reports.max(1)),
            i32::from(p.pass_reports.max(1)),
        );
        if failed {
            self.counter = self.counter.max(0) + 1;
            self.counter = self.counter.min(fail);
        } else {
            self.counter = self.counter.min(0) - 1;
            self.counter = self.counter.max(-pass);
        }
        let v = match self.counter {
            c if c >= fail => Verdict::Failed,
            c if c <= -pass => Verdict::Passed,
            _ => return None,
        };
        (self.qualified != Some(v)).then(|| {
            self.qualified = Some(v);
            v
        })
    }

    /// The last qualified verdict (`None`: none yet).
    #[must_use]
    pub fn qualified(&self) -> Option<Verdict> {
        self.qualified
    }

    /// ISO 14229's fault detection counter: -128 (passed) ..= 127 (failed).
    #[must_use]
    pub fn fdc(&self, p: DebounceParams) -> i8 {
        let c = f64::from(self.counter);
        let v = if c >= 0.0 {
            c * 127.0 / f64::from(p.fail_reports.max(1))
        } else {
            c * 128.0 / f64::from(p.pass_reports.max(1))
        };
        v.round().clamp(-128.0, 127.0) as i8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: DebounceParams = DebounceParams {
        fail_reports: 3,
        pass_reports: 5,
    };

    #[test]
    fn a_fault_qualifies_after_its_reports_and_heals_after_its_own() {
        let mut d = Debounce::default();
        assert_eq!(d.report(true, P), None);
        assert_eq!(d.report(true, P), None);
        assert_eq!(d.fdc(P), 85);
        assert_eq!(d.report(true, P), Some(Verdict::Failed));
        assert_eq!(d.fdc(P), 127);
        assert_eq!(d.report(true, P), None, "no new verdict while it stays");
        for _ in 0..4 {
            assert_eq!(d.report(false, P), None);
        }
        assert_eq!(d.qualified(), Some(Verdict::Failed));
        assert_eq!(d.report(false, P), Some(Verdict::Passed));
        assert_eq!(d.fdc(P), -128);
    }

    #[test]
    fn a_glitch_shorter_than_the_qualification_does_not_fail() {
        let mut d = Debounce::default();
        for _ in 0..5 {
            d.report(false, P);
        }
        assert_eq!(d.qualified(), Some(Verdict::Passed));
        // Two failed reports jump the counter to 0 and up; one pass jumps back.
        assert_eq!(d.report(true, P), None);
        assert_eq!(d.report(true, P), None);
        assert_eq!(d.report(false, P), None);
        assert_eq!(d.report(true, P), None);
        assert_eq!(d.report(true, P), None);
        assert_eq!(d.qualified(), Some(Verdict::Passed));
        assert_eq!(d.report(true, P), Some(Verdict::Failed));
    }
}
