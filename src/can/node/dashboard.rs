//! The node's side of the dashboard (issue 27): the registry's measurements
//! named for the page, the shift recorder fed each control step, and the
//! snapshot the scheduler publishes (at most every
//! [`crate::dashboard::PUBLISH_PERIOD_S`], never per step).

use std::sync::Arc;

use super::Node;
use crate::dashboard::{
    DtcRow, RxHealth, ShiftRecorder, ShiftTrace, Signal, Snapshot, StepSample, TxHealth,
};
use crate::tcu::core::{Event, Output};
use crate::tcu::strategy::StrategyEvent;
use crate::xcp::registry::Conversion;

impl Node {
    /// Turns the dashboard's recording on: its signals are the XCP
    /// registry's measurements (the same names, units and limits as the A2L).
    pub fn attach_dashboard(&mut self) {
        let (registry, sources, _) = super::xcp::registry_of(self);
        let signals = registry
            .measurements
            .iter()
            .map(|e| Signal {
                name: e.name.clone(),
                unit: e.unit.to_string(),
                min: e.min,
                max: e.max,
                description: e.description.clone(),
                states: match e.conversion {
                    Conversion::Identity => Vec::new(),
                    Conversion::Table { rows, .. } => {
                        rows.iter().map(|(v, n)| (*v, (*n).to_string())).collect()
                    }
                },
            })
            .collect();
        self.dash = Some(Box::new(super::DashNode {
            signals: Arc::new(signals),
            sources,
            shifts: ShiftRecorder::default(),
        }));
    }

    /// The dashboard's signals (`None`: no dashboard).
    #[must_use]
    pub fn dashboard_signals(&self) -> Option<Arc<Vec<Signal>>> {
        self.dash.as_ref().map(|d| Arc::clone(&d.signals))
    }

    /// After each control step: the shift recorder's sample.
    pub(super) fn dash_after_step(&mut self, now_s: f64, events: &[Event]) {
        if self.dash.is_none() {
            return;
        }
        let t = self.core.transmission();
        let o = t.outputs();
        let sample = StepSample {
            t_s: now_s,
            phase: self.core.output(Output::ShiftPhase).round().clamp(0.0, 3.0) as u8,
            gear: self
                .core
                .output(Output::GearActual)
                .round()
                .clamp(0.0, 255.0) as u8,
            w_e_rad_s: o.engine_speed_rad_s,
            w_p_rad_s: o.primary_speed_rad_s,
            w_s_geared_rad_s: self.w_s_geared_rad_s(o.secondary_speed_rad_s),
            w_oby_rad_s: t.w_oby_rad_s(),
            clutch_energy_j: self.core.clutch_energy_j(),
        };
        let timeout = events.iter().find_map(|e| match e {
            Event::Strategy(StrategyEvent::PhaseTimeout { phase, .. }) => Some(*phase as u8),
            _ => None,
        });
        if let Some(d) = self.dash.as_mut() {
            d.shifts.observe(&sample, timeout);
        }
    }

    /// The last shift's trace, for `/api/last-shift`.
    #[must_use]
    pub fn dashboard_last_shift(&self) -> Option<Arc<ShiftTrace>> {
        self.dash.as_ref().and_then(|d| d.shifts.last_trace())
    }

    /// Everything the page shows, as of the last step.
    #[must_use]
    pub fn dashboard_snapshot(&self) -> Option<Snapshot> {
        let d = self.dash.as_ref()?;
        let o = self.core.transmission().outputs();
        let values = d
            .sources
            .iter()
            .map(|s| self.source_value(self.xcp.as_ref(), *s, &o))
            .collect();
        let list = self.injection_list();
        let faults_of = |name: &str| {
            list.lines()
                .find_map(|l| l.strip_prefix(name).and_then(|r| r.strip_prefix(": ")))
                .unwrap_or("")
                .to_string()
        };
        let tx = self
            .tx
            .iter()
            .map(|t| {
                let name = &self.db.messages[t.message].name;
                TxHealth {
                    name: name.clone(),
                    sent: t.stats.sent,
                    late: t.stats.late,
                    refused: t.stats.encode_errors,
                    injected: t.stats.injected,
                    faults: faults_of(name),
                }
            })
            .collect();
        let rx = self
            .rx
            .iter()
            .map(|r| RxHealth {
                name: self.db.messages[r.message].name.clone(),
                e2e: if r.e2e.is_some() {
                    r.sm.state().name().to_string()
                } else {
                    String::new()
                },
                received: r.stats.received,
                dropped: r.stats.dropped(),
                timeouts: u64::from(r.sup.counts.timeouts),
                fault: r
                    .sup
                    .fault()
                    .map_or(String::new(), |f| f.describe().to_string()),
            })
            .collect();
        let dtcs = self
            .dtcs
            .iter()
            .filter(|(_, r)| {
                use crate::diag::dtc::status::{
                    CONFIRMED_DTC, PENDING_DTC, TEST_FAILED, TEST_FAILED_SINCE_LAST_CLEAR,
                };
                r.status
                    & (TEST_FAILED | PENDING_DTC | CONFIRMED_DTC | TEST_FAILED_SINCE_LAST_CLEAR)
                    != 0
            })
            .map(|(def, r)| DtcRow {
                name: def.name.to_string(),
                code: def.code,
                status: r.status,
                occurrences: u32::from(r.occurrences),
            })
            .collect();
        Some(Snapshot {
            t_s: self.now_s,
            values,
            tx,
            rx,
            dtcs,
            shifts: d.shifts.rows().cloned().collect(),
            shift_count: d.shifts.count(),
            injections: list
                .lines()
                .filter(|l| *l != "no injections")
                .map(str::to_string)
                .collect(),
        })
    }
}
