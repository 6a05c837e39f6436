//! The TCU strategy in the closed loop on simulated time (no CAN): launch,
//! upshifts through 6th, kickdown, paddles, refusals, no hunting, and the
//! paper's clutch law with and without its torque feedback.

#![allow(clippy::float_cmp)]

use tcu_emu::closed_loop::{ClosedLoop, Driver, Sample};
use tcu_emu::core::Selector;
use tcu_emu::engine::EngineParams;
use tcu_emu::model::DrivelineParams;
use tcu_emu::shift::{Gear, Phase, StrategyEvent, StrategyParams};

const DT: f64 = 1e-3;

fn run(
    params: StrategyParams,
    duration_s: f64,
    driver: impl Fn(f64, &Sample) -> Driver,
) -> (Vec<Sample>, Vec<StrategyEvent>) {
    let mut cl = ClosedLoop::new(&DrivelineParams::default(), EngineParams::default(), params)
        .expect("valid");
    let mut events = Vec::new();
    let mut samples: Vec<Sample> = Vec::new();
    let idle = Driver {
        pedal_pct: 0.0,
        brake: true,
        selector: Selector::N,
        paddle_up: false,
        paddle_down: false,
    };
    let steps = (duration_s / DT) as usize;
    for _ in 0..steps {
        let d = samples.last().map_or(idle, |s| driver(cl.t_s, s));
        let s = cl.step(&d, DT, &mut events);
        samples.push(s);
    }
    (samples, events)
}

fn drive(pedal: f64) -> impl Fn(f64, &Sample) -> Driver {
    move |t, _| Driver {
        pedal_pct: if t < 0.5 { 0.0 } else { pedal },
        brake: t < 0.5,
        selector: if t < 0.2 { Selector::N } else { Selector::D },
        paddle_up: false,
        paddle_down: false,
    }
}

/// Shifts as (from, to, start, end, phases seen in order).
fn shifts(events: &[StrategyEvent]) -> Vec<(Gear, Gear, f64, f64, Vec<Phase>)> {
    let mut out = Vec::new();
    let mut cur: Option<(Gear, Gear, f64, Vec<Phase>)> = None;
    for e in events {
        match e {
            StrategyEvent::ShiftStarted { from, to, t_s } => {
                cur = Some((*from, *to, *t_s, Vec::new()))
            }
            StrategyEvent::PhaseEntered { phase, .. } => {
                if let Some(c) = cur.as_mut() {
                    c.3.push(*phase);
                }
            }
            StrategyEvent::ShiftDone { duration_s, .. } => {
                if let Some((f, t, s, ph)) = cur.take() {
                    out.push((f, t, s, s + duration_s, ph));
                }
            }
            _ => {}
        }
    }
    out
}

#[test]
fn full_throttle_launch_and_upshifts_to_sixth() {
    let (samples, events) = run(StrategyParams::default(), 60.0, drive(100.0));
    let sh = shifts(&events);
    let limit: f64 = StrategyParams::default().phase_timeout_s.iter().sum();
    let mut report = String::new();
    for (from, to, start, end, phases) in &sh {
        assert_eq!(
            phases,
            &[
                Phase::TorqueOffClutchOpen,
                Phase::Synchronize,
                Phase::ClutchClose
            ],
            "{from:?}->{to:?}"
        );
        assert!(
            end - start < limit,
            "{from:?}->{to:?} took {} s",
            end - start
        );
        report.push_str(&format!(
            " {}->{} {:.0} ms,",
            from.code(),
            to.code(),
            (end - start) * 1e3
        ));
    }
    println!("shift times:{report}");
    let ups: Vec<u8> = sh
        .iter()
        .filter(|s| s.1.code() > s.0.code())
        .map(|s| s.1.code())
        .collect();
    assert_eq!(ups, vec![2, 3, 4, 5, 6], "upshift sequence");
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, StrategyEvent::PhaseTimeout { .. })),
        "no phase hit its time limit"
    );
    // The new synchronizer engages only after speed matching: at every entry
    // into phase III the primary shaft is at w_oby within the tolerance.
    for w in samples.windows(2) {
        if w[1].strategy.phase == Phase::ClutchClose && w[0].strategy.phase == Phase::Synchronize {
            let err = (w[0].primary_rad_s - w[0].strategy.w_oby_rad_s).abs();
            assert!(err < 2.5, "engaged with w_p - w_oby = {err} rad/s");
        }
    }
    assert!(
        samples.iter().all(|s| s.engine.running),
        "the engine never stalls"
    );
    let max_rpm = samples.iter().map(|s| s.engine_rpm).fold(0.0, f64::max);
    assert!(max_rpm < 6500.0, "engine over-revved: {max_rpm} rpm");
    let last = samples.last().expect("samples");
    assert_eq!(last.strategy.gear_actual, Gear::Forward(5));
    println!(
        "60 s full throttle: {:.0} km/h, max engine speed {max_rpm:.0} rpm",
        last.vehicle_kmh
    );
}
