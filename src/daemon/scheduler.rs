//! The scheduler: it wakes once per wake period at absolute deadlines,
//! takes what came in (frames, diagnostic requests, injections, built
//! matrices), runs the control steps since the last wake-up and sends what
//! fell due. Two timers: a dedicated thread sleeping with
//! `clock_nanosleep(TIMER_ABSTIME)` (the default) and a tokio task.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nix::sys::time::{TimeSpec, TimeValLike as _};
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use tokio::sync::watch;
use tracing::warn;

use super::builds::{Builds, INSERTS_PER_TICK};
use super::os::{Throttle, lock, log, since};
use super::receive::{BusEnds, PolledRx};
use super::services::{DIAG_REQUESTS_PER_TICK, Links};
use super::xcp::XCP_COMMANDS_PER_TICK;
use crate::bus::{Frame, FrameSink};
use crate::can::{Note, Peer};
use crate::solver::BuildJob;
use crate::timing::{Overrun, Tick, TickWatch};

/// The scheduler's grid: control steps of `step_s`, `steps` of them per
/// wake-up.
#[derive(Clone, Copy, Debug)]
pub(super) struct Stepping {
    pub(super) step_s: f64,
    pub(super) steps: u32,
}

impl Stepping {
    pub(super) fn wake_s(self) -> f64 {
        self.step_s * f64::from(self.steps)
    }

    /// The node time of the first wake-up at or after `since_s`: a whole
    /// number of wake periods, so that cycles that are multiples of the
    /// wake period fall due on wake-ups.
    fn first_wake_s(self, since_s: f64) -> f64 {
        (since_s / self.wake_s() - 1e-9).ceil().max(0.0) * self.wake_s()
    }

    /// The first wake-up after now, with `origin` as the node's time 0: its
    /// node time, and how long from now it is.
    fn first_wake(self, origin: Instant) -> (f64, Duration) {
        let since_s = since(origin);
        let at_s = self.first_wake_s(since_s);
        (at_s, Duration::from_secs_f64((at_s - since_s).max(0.0)))
    }
}

/// Buffers of the scheduler, reused every cycle, and its timing account.
struct Cycle {
    frames: Vec<Frame>,
    notes: Vec<Note>,
    jobs: Vec<BuildJob>,
    builds: Option<Builds>,
    links: Links,
    watch: TickWatch,
    overrun_log: Throttle,
    /// The "host too slow" warning was given.
    told_slow: bool,
    /// When the peer was last told the timing figures, s.
    told_timing_s: f64,
    stepping: Stepping,
    /// The node time of the last wake-up, s.
    last_wake_s: Option<f64>,
}

impl Cycle {
    fn new(stepping: Stepping, builds: Option<Builds>, links: Links) -> Self {
        let period_s = stepping.wake_s();
        Self {
            frames: Vec::new(),
            notes: Vec::new(),
            jobs: Vec::new(),
            builds,
            links,
            watch: TickWatch::new(period_s),
            overrun_log: Throttle(None),
            told_slow: false,
            told_timing_s: f64::NEG_INFINITY,
            stepping,
            last_wake_s: None,
        }
    }

    /// The control steps this wake-up runs: those since the last wake-up,
    /// at most one wake period of them (after a stall the rest is dropped,
    /// as the plant drops it: a slow host falls behind instead of piling up
    /// a catch-up), at least one.
    fn steps_due(&mut self, now_s: f64) -> u32 {
        let Stepping { step_s, steps } = self.stepping;
        let n = self.last_wake_s.map_or(1, |last| {
            let n = ((now_s - last) / step_s).round().max(1.0);
            if n >= f64::from(steps) {
                steps
            } else {
                n as u32
            }
        });
        self.last_wake_s = Some(now_s);
        n
    }

    /// Accounts for one tick at `now_s` (the peer's time); logs an overrun
    /// (at most once a second) with its cause, and once that the host is
    /// too slow.
    fn account<P: Peer>(&mut self, node: &Mutex<P>, now_s: f64, tick: Tick) {
        let period_ms = self.watch.period_s * 1e3;
        if now_s - self.told_timing_s >= 1.0 {
            self.told_timing_s = now_s;
            lock(node).timing(self.watch.figures());
        }
        match self.watch.record(now_s, tick, || lock(node).tick_work()) {
            Some(Overrun::WokeLate { late_s }) if self.overrun_log.ready() => warn!(
                "tick at {now_s:.3} s overran its {period_ms:.1} ms period: it woke {:.2} ms late (the host did not run the scheduler; not the emulator's own work)",
                late_s * 1e3
            ),
            Some(Overrun::Work {
                cost_s,
                cpu_s,
                work,
            }) if self.overrun_log.ready() => warn!(
                "tick at {now_s:.3} s overran its {period_ms:.1} ms period: its work took {:.2} ms{} ({work})",
                cost_s * 1e3,
                cpu_s.map_or(String::new(), |c| format!(
                    ", {:.2} ms of it on the CPU",
                    c * 1e3
                ))
            ),
            Some(Overrun::Preempted { cost_s, cpu_s }) if self.overrun_log.ready() => warn!(
                "tick at {now_s:.3} s overran its {period_ms:.1} ms period: its work took {:.2} ms but only {:.2} ms on the CPU (the host or other processes had the CPU; not the emulator's own work)",
                cost_s * 1e3,
                cpu_s * 1e3
            ),
            _ => {}
        }
        if !self.told_slow && self.watch.cost.count() >= 1000 && self.watch.too_slow() {
            self.told_slow = true;
            warn!(
                "this host cannot run the emulator in real time: {} of {} ticks overran their period, simulated time trails the clock by {:.1} ms; its frames are late to the ECU under test",
                self.watch.overruns,
                self.watch.cost.count(),
                self.watch.trail_s * 1e3
            );
        }
    }
}

/// One scheduler cycle at the wake-up `now_s`: the waiting frames (when the
/// scheduler receives), requests and built matrices, then the control
/// steps since the last wake-up, the sends of what is due and the notes.
/// Frames count from the first of those steps, as a COM main function
/// samples its receive buffers: a stall of the scheduler itself never
/// makes a peer look late (its frames wait in the socket, and are seen
/// before any step judges their timeout). Diagnostic requests and
/// injections count from `woke_s`, the clock read when the scheduler
/// actually woke (after `now_s` when the wake-up is late), so no earlier
/// than they came: a timed routine never answers before its time on the
/// clock.
fn cycle<P: Peer>(
    node: &Mutex<P>,
    (sink, rx): (&mut dyn FrameSink, Option<&mut PolledRx>),
    (now_s, woke_s): (f64, f64),
    buf: &mut Cycle,
    down: &mut Throttle,
) {
    buf.frames.clear();
    buf.notes.clear();
    let first = buf.last_wake_s.is_none();
    let steps = buf.steps_due(now_s);
    let first_s = now_s - f64::from(steps - 1) * buf.stepping.step_s;
    {
        let mut n = lock(node);
        if first {
            n.first_wake(first_s);
        }
        if let Some(rx) = rx {
            rx.drain(&mut *n, first_s, &mut buf.notes);
        }
        if let Some(b) = &buf.builds {
            // A bounded number per tick (the warm-up sends hundreds at once).
            for built in b.built.try_iter().take(INSERTS_PER_TICK) {
                n.insert_built(built);
            }
        }
        if let Some((requests, responses)) = &buf.links.uds {
            for (addressing, req) in requests.try_iter().take(DIAG_REQUESTS_PER_TICK) {
                if let Some(resp) = n.on_diag(woke_s, addressing, &req) {
                    let _ = responses.send(resp);
                }
            }
        }
        if let Some(commands) = &buf.links.control {
            for (line, reply) in commands.try_iter().take(DIAG_REQUESTS_PER_TICK) {
                let _ = reply.send(match n.inject(woke_s, &line) {
                    Ok(r) => format!("ok: {}", r.trim_end().replace('\n', "; ")),
                    Err(e) => format!("error: {e}"),
                });
            }
        }
        if let Some((commands, packets)) = &buf.links.xcp {
            for cmd in commands.try_iter().take(XCP_COMMANDS_PER_TICK) {
                if let Some(resp) = n.on_xcp(woke_s, &cmd) {
                    let _ = packets.send(vec![resp]);
                }
            }
        }
        n.mark_work();
        for i in (0..steps).rev() {
            let t = now_s - f64::from(i) * buf.stepping.step_s;
            n.tick(t, &mut buf.frames, &mut buf.notes);
        }
        n.after_wake(now_s);
        if let Some(d) = &mut buf.links.dashboard {
            d.publish(&*n, now_s);
        }
        if let Some((_, packets)) = &buf.links.xcp {
            // One message per wake-up: the UDP task is woken once.
            let mut batch = Vec::new();
            n.take_xcp(&mut batch);
            if !batch.is_empty() {
                let _ = packets.send(batch);
            }
        }
        if let Some((_, responses)) = &buf.links.uds {
            while let Some(resp) = n.take_diag_response() {
                let _ = responses.send(resp);
            }
        }
        if let Some(state) = &buf.links.state
            && let Some(text) = n.take_state()
        {
            let _ = state.send(text);
        }
        buf.watch.trail_s = n.sim_trail_s();
        n.take_build_jobs(&mut buf.jobs);
    }
    if let Some(b) = &buf.builds {
        for job in buf.jobs.drain(..) {
            // A worker gone (it cannot panic but by a bug): the
            // configurations keep the fine method.
            let _ = b.jobs.send(job);
        }
    }
    for f in &buf.frames {
        if let Err(e) = sink.send(f) {
            lock(node).send_failed(f.id);
            if down.ready() {
                warn!("send {} failed: {e} (interface down?); continuing", f.id);
            }
        }
    }
    for n in &buf.notes {
        log(n);
    }
}

pub(super) fn thread_scheduler<P: Peer>(
    node: &Mutex<P>,
    (mut sink, mut rx): BusEnds,
    (stepping, builds, links): (Stepping, Option<Builds>, Links),
    origin: Instant,
    stop: &watch::Receiver<bool>,
) -> TickWatch {
    if let Err(e) = nix::sys::prctl::set_timerslack(1) {
        warn!("cannot set timer slack: {e}");
    }
    let clock = ClockId::CLOCK_MONOTONIC;
    let base = clock_gettime(clock).unwrap_or_else(|_| TimeSpec::new(0, 0));
    // The node's time 0 is `origin`; the clock_gettime base is taken right
    // before the first wake-up's delay. The first wake-up is on the wake grid.
    let (offset_s, delay) = stepping.first_wake(origin);
    let t0 = base + TimeSpec::from_duration(delay);
    let tick_ns = (stepping.wake_s() * 1e9).round() as i64;
    let mut buf = Cycle::new(stepping, builds, links);
    let mut down = Throttle(None);
    let mut k: i64 = 0;
    let mut last_cpu = clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID).ok();
    let secs = |a: TimeSpec, b: TimeSpec| (a - b).num_nanoseconds() as f64 * 1e-9;
    // A thread cannot await: it reads the shutdown channel once per tick.
    while !*stop.borrow() {
        let deadline = t0 + TimeSpec::from_duration(Duration::from_nanos((k * tick_ns) as u64));
        // Interrupted sleeps resume to the same absolute deadline.
        while let Err(nix::errno::Errno::EINTR) =
            clock_nanosleep(clock, ClockNanosleepFlags::TIMER_ABSTIME, &deadline)
        {}
        let woke = clock_gettime(clock).unwrap_or(deadline);
        let now_s = offset_s + (k * tick_ns) as f64 * 1e-9;
        let woke_s = now_s + secs(woke, deadline).max(0.0);
        cycle(
            node,
            (sink.as_mut(), rx.as_mut()),
            (now_s, woke_s),
            &mut buf,
            &mut down,
        );
        k += 1;
        // Behind by more than a period (stopped in a debugger, overloaded VM): catch up.
        let now = clock_gettime(clock).unwrap_or(deadline);
        let behind = (now - deadline).num_nanoseconds() / tick_ns;
        let skipped = (behind - 1).max(0);
        k += skipped;
        // The thread's own CPU time (one system call a tick): an overrun
        // whose thread was mostly off the CPU was interrupted, not busy.
        let cpu = clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID).ok();
        let tick = Tick {
            late_s: secs(woke, deadline),
            cost_s: secs(now, woke),
            skipped: skipped as u64,
            cpu_s: cpu.zip(last_cpu).map(|(c, l)| secs(c, l)),
        };
        last_cpu = cpu;
        buf.account(node, now_s, tick);
    }
    buf.watch.kernel_rx_dropped = rx.as_ref().map(PolledRx::dropped);
    if let Some(r) = &rx {
        buf.watch.rx_dropper = r.dropper();
    }
    buf.watch
}

pub(super) async fn tokio_scheduler<P: Peer>(
    node: Arc<Mutex<P>>,
    (mut sink, mut rx): BusEnds,
    (stepping, builds, links): (Stepping, Option<Builds>, Links),
    origin: Instant,
    mut stop: watch::Receiver<bool>,
) -> TickWatch {
    let base = tokio::time::Instant::now();
    let (offset_s, delay) = stepping.first_wake(origin);
    let start = base + delay;
    let period = Duration::from_secs_f64(stepping.wake_s());
    let mut buf = Cycle::new(stepping, builds, links);
    let mut down = Throttle(None);
    let mut k: u32 = 0;
    loop {
        let deadline = start + period * k;
        tokio::select! {
            () = tokio::time::sleep_until(deadline) => {}
            _ = stop.changed() => {
                buf.watch.kernel_rx_dropped = rx.as_ref().map(PolledRx::dropped);
                if let Some(r) = &rx {
                    buf.watch.rx_dropper = r.dropper();
                }
                return buf.watch;
            }
        }
        let woke = tokio::time::Instant::now();
        let now_s = offset_s + (period * k).as_secs_f64();
        let woke_s = now_s + (woke - deadline).as_secs_f64();
        cycle(
            &node,
            (sink.as_mut(), rx.as_mut()),
            (now_s, woke_s),
            &mut buf,
            &mut down,
        );
        k += 1;
        let end = tokio::time::Instant::now();
        let tick = Tick {
            late_s: (woke - deadline).as_secs_f64(),
            cost_s: (end - woke).as_secs_f64(),
            skipped: 0,
            // A task moves between the runtime's threads.
            cpu_s: None,
        };
        buf.account(&node, now_s, tick);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wake_up_runs_the_steps_since_the_last_one() {
        let stepping = Stepping {
            step_s: 1e-3,
            steps: 10,
        };
        assert!((stepping.first_wake_s(0.0123) - 0.02).abs() < 1e-12);
        assert!(
            (stepping.first_wake_s(0.02) - 0.02).abs() < 1e-12,
            "on the grid already"
        );
        let mut c = Cycle::new(stepping, None, Links::default());
        assert_eq!(c.steps_due(0.02), 1, "the first wake-up steps once");
        assert_eq!(c.steps_due(0.03), 10);
        assert_eq!(
            c.steps_due(0.07),
            10,
            "after a stall: one wake period, the rest dropped"
        );
        assert_eq!(c.steps_due(0.070_000_000_1), 1, "at least one");
        let mut one = Cycle::new(
            Stepping {
                step_s: 0.01,
                steps: 1,
            },
            None,
            Links::default(),
        );
        assert_eq!((one.steps_due(0.0), one.steps_due(0.05)), (1, 1));
    }
}
