//! The dashboard's side of the node on simulated time, with the engine ECU
//! and the page's driver (`LivePedals` behind the driver tool's own code)
//! as peers: the snapshot names every registry measurement and agrees
//! with the node's outputs, the shift table and the last shift's trace
//! hold the 1->2 upshift, `clear-dtc` clears. No clock, no socket (the
//! server and the browser: `tests/vcan/test_dashboard.py`).

// Exact: codes (selector, gear) and the same value read twice.
#![allow(clippy::float_cmp)]

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use tcu_emu::bus::Frame;
use tcu_emu::can::Peer;
use tcu_emu::can::mapping::{self, Scope};
use tcu_emu::can::node::{Node, NodeSettings};
use tcu_emu::dbc::Database;
use tcu_emu::peers::driver::DriverPeer;
use tcu_emu::peers::ecm::EcmPeer;
use tcu_emu::peers::engine::EngineParams;
use tcu_emu::peers::live::{DriveRequest, LiveControls, LivePedals};
use tcu_emu::tcu::core::Output;

struct Bench {
    node: Node,
    ecm: EcmPeer,
    driver: DriverPeer,
    controls: Arc<Mutex<LiveControls>>,
    t_s: f64,
}

fn bench() -> Bench {
    let db = Arc::new(
        Database::load_strict(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/tcu.dbc"))
            .expect("tcu.dbc"),
    );
    let settings = NodeSettings::default();
    let tcu_map = mapping::resolve(&db, &BTreeMap::new(), Scope::Tcu).expect("table");
    let bench_map = mapping::resolve(&db, &BTreeMap::new(), Scope::Bench).expect("table");
    let mut node = Node::new(Arc::clone(&db), &tcu_map, &settings).expect("node");
    node.attach_dashboard();
    node.start_schedule(0.0);
    let ecm = EcmPeer::new(
        Arc::clone(&db),
        &bench_map,
        &settings.e2e,
        EngineParams::default(),
    )
    .expect("ecm");
    let controls = Arc::new(Mutex::new(LiveControls::default()));
    let driver = DriverPeer::new(
        db,
        &bench_map,
        &settings.e2e,
        Box::new(LivePedals::new(Arc::clone(&controls))),
    )
    .expect("driver");
    Bench {
        node,
        ecm,
        driver,
        controls,
        t_s: 0.0,
    }
}

impl Bench {
    /// `secs` of 1 ms steps; the peers at 10 ms, every frame delivered.
    fn run(&mut self, secs: f64) {
        let (mut frames, mut notes) = (Vec::<Frame>::new(), Vec::new());
        let steps = (secs * 1000.0).round() as u64;
        for _ in 0..steps {
            self.t_s += 0.001;
            let t = self.t_s;
            frames.clear();
            self.node.tick(t, &mut frames, &mut notes);
            let tenth = ((t * 1000.0).round() as u64).is_multiple_of(10);
            let mut theirs = Vec::new();
            if tenth {
                self.ecm.tick(t, &mut theirs, &mut notes);
                self.driver.tick(t, &mut theirs, &mut notes);
            }
            for f in &frames {
                let _ = self.ecm.on_frame(t, f);
                let _ = self.driver.on_frame(t, f);
            }
            for f in &theirs {
                let _ = Peer::on_frame(&mut self.node, t, f);
                let _ = self.ecm.on_frame(t, f);
            }
            notes.clear();
        }
    }

    fn value(&self, name: &str) -> f64 {
        let signals = self.node.dashboard_signals().expect("dashboard on");
        let i = signals
            .iter()
            .position(|s| s.name == name)
            .unwrap_or_else(|| panic!("{name} in the registry"));
        self.node.dashboard_snapshot().expect("snapshot").values[i]
    }
}

#[test]
fn the_snapshot_is_the_registry_and_the_shifts_are_recorded() {
    let mut b = bench();
    b.run(1.5);
    let signals = b.node.dashboard_signals().expect("dashboard on");
    let snap = b.node.dashboard_snapshot().expect("snapshot");
    assert_eq!(snap.values.len(), signals.len());
    assert!(signals.iter().any(|s| s.name == "Plant.w_s_geared_rad_s"));
    assert!(
        signals
            .iter()
            .find(|s| s.name == "Strategy.Gear")
            .is_some_and(|s| !s.states.is_empty()),
        "the gear's states are named"
    );
    for rx in &snap.rx {
        assert_eq!(rx.e2e, "VALID", "{rx:?}");
        assert!(rx.received > 0, "{rx:?}");
    }
    assert!(snap.tx.iter().all(|t| t.sent > 0 && t.late == 0));
    // The page's controls: D and the pedal, through the driver tool's frames.
    b.controls
        .lock()
        .expect("controls")
        .apply(&DriveRequest {
            selector: Some("D".into()),
            pedal_pct: Some(40.0),
            ..DriveRequest::default()
        })
        .expect("valid");
    b.run(12.0);
    assert_eq!(b.value("Strategy.Selector"), 3.0, "D");
    assert_eq!(
        b.value("Strategy.Gear"),
        b.node.core().output(Output::GearActual),
        "the snapshot's gear is the node's"
    );
    assert!(b.value("Plant.VehicleSpeed_kmh") > 20.0);
    let snap = b.node.dashboard_snapshot().expect("snapshot");
    let up = snap
        .shifts
        .iter()
        .find(|s| (s.from, s.to) == (1, 2))
        .unwrap_or_else(|| panic!("a 1->2 upshift in {:?}", snap.shifts));
    let phases: f64 = up.phase_ms.iter().sum();
    assert!(
        (phases - up.duration_ms).abs() <= 2.0,
        "the phases make up the shift: {up:?}"
    );
    assert!(up.phase_ms.iter().all(|p| *p > 0.0), "three phases: {up:?}");
    assert!(up.end_slip_rpm.abs() < 100.0, "{up:?}");
    assert!(snap.shift_count >= 1);
    let trace = b.node.dashboard_last_shift().expect("a trace");
    assert_eq!(trace.row, *snap.shifts.last().expect("row"));
    assert!(trace.phase.contains(&0), "pre- and post-roll");
    assert_eq!(trace.t_s.len(), trace.w_oby_rad_s.len());
}

#[test]
fn clear_dtc_clears_the_table_the_page_shows() {
    let mut b = bench();
    b.run(1.5);
    // The engine ECU falls silent: U0100 fails.
    let (mut frames, mut notes) = (Vec::new(), Vec::new());
    for k in 0..1000 {
        let t = b.t_s + f64::from(k) * 0.001;
        frames.clear();
        b.node.tick(t, &mut frames, &mut notes);
    }
    b.t_s += 1.0;
    let before = b.node.dashboard_snapshot().expect("snapshot").dtcs;
    assert!(
        before
            .iter()
            .any(|d| d.name.starts_with("U0100") && d.status & 1 == 1),
        "{before:?}"
    );
    let reply = Peer::inject(&mut b.node, b.t_s, "clear-dtc").expect("a command");
    assert!(reply.contains("cleared"), "{reply}");
    let after = b.node.dashboard_snapshot().expect("snapshot").dtcs;
    assert!(
        after
            .iter()
            .all(|d| !d.name.starts_with("U0100") || d.status & 0x08 == 0),
        "confirmed no more: {after:?}"
    );
}
