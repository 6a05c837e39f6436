//! The node as the daemon drives it: the [`Peer`] interface, and the log
//! lines of the core's events.

use super::{Node, RxOutcome};

use crate::bus::Frame;
use crate::can::inject::InjectError;
use crate::can::peer::{Level, Note, Peer};
use crate::dbc::FrameId;
use crate::diag::dtc::StoreError;
use crate::diag::uds::Addressing;
use crate::solver::{BuildJob, Builder, Built};
use crate::tcu::core::Event;
use crate::tcu::strategy::StrategyEvent;
use crate::timing::TimingFigures;

/// What the daemon logs of a core event.
fn note(e: Event) -> Note {
    match e {
        Event::LimpHomeEntered { reason } => Note::new(Level::Warn, format!("limp-home: {reason}")),
        Event::LimpHomeLeft => Note::new(Level::Info, "limp-home left: peers present"),
        Event::SelectorChanged { from, to } => {
            Note::new(Level::Info, format!("selector {from:?} -> {to:?}"))
        }
        Event::OverTemperature { what, degc } => Note::new(
            Level::Warn,
            format!("{what:?} over its temperature limit: {degc:.0} degC"),
        ),
        Event::Cooled { what, degc } => {
            Note::new(Level::Info, format!("{what:?} cooled to {degc:.0} degC"))
        }
        Event::Actuator {
            fault,
            failed: true,
        } => Note::new(
            Level::Warn,
            format!(
                "actuator fault: {}; shifts refused, degraded strategy",
                fault.describe()
            ),
        ),
        Event::Actuator {
            fault,
            failed: false,
        } => Note::new(
            Level::Info,
            format!("actuator fault healed: {}", fault.describe()),
        ),
        Event::PlantDiverged { what } => Note::new(
            Level::Error,
            format!("the plant diverged ({what}); the TCU keeps running"),
        ),
        Event::Strategy(ev) => match ev {
            StrategyEvent::Refused { what, .. } => {
                Note::new(Level::Warn, format!("refused: {what}"))
            }
            StrategyEvent::ShiftDone {
                from,
                to,
                duration_s,
            } => Note::new(
                Level::Info,
                format!(
                    "shift {} -> {} done in {:.0} ms",
                    from.code(),
                    to.code(),
                    duration_s * 1e3
                ),
            ),
            StrategyEvent::PhaseTimeout { phase, .. } => Note::new(
                Level::Warn,
                format!("shift phase {phase:?} hit its time limit"),
            ),
            StrategyEvent::SpeedControlIgnored { .. } => Note::new(
                Level::Warn,
                "the engine ECU did not follow a speed request on an upshift: shifting with torque limits only from now on",
            ),
            other => Note::new(Level::Debug, format!("{other:?}")),
        },
    }
}

impl Peer for Node {
    fn rx_ids(&self) -> Vec<FrameId> {
        Node::rx_ids(self)
    }

    fn on_frame(&mut self, now_s: f64, frame: &Frame) -> Option<Note> {
        match Node::on_frame(self, now_s, frame.id, &frame.data) {
            RxOutcome::Dropped {
                message,
                why,
                log: true,
            } => Some(Note::new(
                Level::Warn,
                format!("dropped {message} ({}): {why:?}", frame.id),
            )),
            _ => None,
        }
    }

    fn tick(&mut self, now_s: f64, out: &mut Vec<Frame>, notes: &mut Vec<Note>) {
        notes.append(&mut self.notes);
        notes.extend(self.step(now_s).into_iter().map(note));
        self.due_frames(now_s, out);
        // XCP's responses and DAQ after the contract's frames.
        self.xcp_can_frames(out);
    }

    fn on_xcp(&mut self, now_s: f64, packet: &[u8]) -> Option<Vec<u8>> {
        Node::on_xcp(self, now_s, packet)
    }

    fn take_xcp(&mut self, out: &mut Vec<Vec<u8>>) {
        self.take_xcp_udp(out);
    }

    fn after_wake(&mut self, now_s: f64) {
        self.xcp_wake(now_s);
    }

    fn built_keys(&self) -> Vec<u64> {
        self.core.built_keys()
    }

    fn request_builds(&mut self, keys: &[u64]) -> usize {
        self.core.request_builds(keys)
    }

    fn mark_work(&mut self) {
        self.work_mark = self.core.transmission().solver.stats();
    }

    fn tick_work(&self) -> String {
        let w = self
            .core
            .transmission()
            .solver
            .stats()
            .since(&self.work_mark);
        format!(
            "the plant built {} configurations, took {} fine pieces ({:.2} ms of its time by the fine method), {} splits, {} exact pieces, {} quiet periods",
            w.configs_built,
            w.fine_steps,
            w.fine_s * 1e3,
            w.splits,
            w.exact_steps,
            w.quiet_steps
        )
    }

    fn sim_trail_s(&self) -> f64 {
        self.core.sim_trail_s()
    }

    fn defer_builds(&mut self) -> Option<Builder> {
        Some(self.core.defer_builds())
    }

    fn take_build_jobs(&mut self, out: &mut Vec<BuildJob>) {
        self.core.take_build_jobs(out);
    }

    fn insert_built(&mut self, built: Built) {
        self.core.insert_built(built);
    }

    fn send_failed(&mut self, id: FrameId) {
        self.count_send_failure(id);
    }

    fn first_wake(&mut self, now_s: f64) {
        self.start_schedule(now_s);
    }

    fn uses_fd(&self) -> bool {
        self.rx
            .iter()
            .map(|r| r.message)
            .chain(self.tx.iter().map(|t| t.message))
            .any(|i| self.db.messages[i].fd)
    }

    fn on_diag(&mut self, now_s: f64, addressing: Addressing, req: &[u8]) -> Option<Vec<u8>> {
        self.on_diag_request(now_s, addressing, req)
    }

    fn take_diag_response(&mut self) -> Option<Vec<u8>> {
        (!self.diag_out.is_empty()).then(|| self.diag_out.remove(0))
    }

    fn take_state(&mut self) -> Option<String> {
        self.take_dtc_state()
    }

    fn restore_state(&mut self, text: &str) -> Result<(), StoreError> {
        self.restore_dtcs(text)
    }

    fn end_operation_cycle(&mut self) {
        Node::end_operation_cycle(self);
    }

    fn timing(&mut self, figures: TimingFigures) {
        self.timing = figures;
    }

    fn inject(&mut self, now_s: f64, line: &str) -> Result<String, InjectError> {
        let cmd = crate::can::inject::parse(line)?;
        Node::inject(self, now_s, &cmd)
    }

    fn summary(&self) -> String {
        Node::summary(self)
    }

    fn dashboard_snapshot(&self) -> Option<crate::dashboard::Snapshot> {
        Node::dashboard_snapshot(self)
    }

    fn dashboard_signals(&self) -> Option<std::sync::Arc<Vec<crate::dashboard::Signal>>> {
        Node::dashboard_signals(self)
    }

    fn dashboard_last_shift(&self) -> Option<std::sync::Arc<crate::dashboard::ShiftTrace>> {
        Node::dashboard_last_shift(self)
    }
}
