//! The node on simulated time and the in-memory bus: no clock, no socket.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use tcu_emu::bus::FrameSink;
use tcu_emu::bus::memory::MemoryBus;
use tcu_emu::can::mapping;
use tcu_emu::can::node::{Drop, Node, NodeSettings, RxOutcome};
use tcu_emu::dbc::{Database, EncodeOptions, Value};
use tcu_emu::e2e;
use tcu_emu::tcu::core::Output;

fn setup() -> (Arc<Database>, Node) {
    let db = Arc::new(
        Database::load_strict(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/tcu.dbc"))
            .expect("tcu.dbc"),
    );
    let map = mapping::resolve(&db, &BTreeMap::new(), mapping::Scope::Tcu).expect("table");
    let node = Node::new(Arc::clone(&db), &map, &NodeSettings::default()).expect("node");
    (db, node)
}

/// A frame of `name` with `values`, its CRC set with `data_id`.
fn protected(db: &Database, name: &str, data_id: u16, values: &[(&str, Value)]) -> Vec<u8> {
    let m = db.message_by_name(name).expect("message");
    let vals = values.iter().map(|(k, v)| ((*k).to_string(), *v)).collect();
    let opts = EncodeOptions {
        check_physical_range: true,
        fill_missing: true,
    };
    let mut data = m.encode(&vals, opts).expect("encodes");
    data[0] = e2e::crc8(data_id, &data, 0);
    data
}

fn ecm_torque(db: &Database, counter: u8) -> Vec<u8> {
    let c = Value::Int(i128::from(counter));
    protected(
        db,
        "ECM_Torque",
        0x1110,
        &[
            ("Counter", c),
            ("EngineRunning", Value::Int(1)),
            ("EngineTorqueActual", Value::Float(80.0)),
        ],
    )
}

#[test]
fn schedule_counters_and_crc_on_simulated_time() {
    let (db, mut node) = setup();
    let bus = MemoryBus::new();
    let mut tx = bus.endpoint();
    let listener = bus.endpoint();
    node.start_schedule(0.0);
    let mut frames = Vec::new();
    for k in 0..1000 {
        let now = f64::from(k) * 0.001;
        node.step(now);
        frames.clear();
        node.due_frames(now, &mut frames);
        for f in &frames {
            tx.send(f).expect("send");
        }
    }
    let got = listener.drain();
    // 1 s of traffic: 10 ms messages 100 times, 100 ms messages 10 times.
    for (name, n) in [
        ("TCU_Status", 100),
        ("TCU_Speeds", 100),
        ("TCU_TorqueRequest", 100),
        ("PLANT_Engine", 100),
        ("TCU_Temps", 10),
    ] {
        let m = db.message_by_name(name).expect("message");
        let mine: Vec<_> = got.iter().filter(|f| f.id == m.id).collect();
        assert_eq!(mine.len(), n, "{name}");
        if let Some(did) = m.attribute("E2EDataID") {
            for (i, f) in mine.iter().enumerate() {
                assert_eq!(f.data[0], e2e::crc8(did as u16, &f.data, 0), "{name} CRC");
                assert_eq!(usize::from(f.data[1] & 0x0F), i % 16, "{name} counter");
            }
        }
    }
}

#[test]
fn bad_frames_are_counted_and_dropped_and_silence_means_limp_home() {
    let (db, mut node) = setup();
    let id = db.message_by_name("ECM_Torque").expect("m").id;
    assert_eq!(
        node.on_frame(0.0, id, &ecm_torque(&db, 0)),
        RxOutcome::Accepted
    );
    assert_eq!(
        node.on_frame(0.01, id, &ecm_torque(&db, 1)),
        RxOutcome::Accepted
    );
    // Repeated counter.
    assert!(matches!(
        node.on_frame(0.02, id, &ecm_torque(&db, 1)),
        RxOutcome::Dropped {
            why: Drop::Counter(_),
            log: true,
            ..
        }
    ));
    // Bad CRC, logged at most once a second.
    let mut bad = ecm_torque(&db, 2);
    bad[0] ^= 1;
    assert!(matches!(
        node.on_frame(0.03, id, &bad),
        RxOutcome::Dropped {
            why: Drop::Crc { .. },
            log: false,
            ..
        }
    ));
    // Wrong length.
    assert!(matches!(
        node.on_frame(0.04, id, &[0, 0]),
        RxOutcome::Dropped {
            why: Drop::Length {
                got: 2,
                expected: 8
            },
            ..
        }
    ));
    let st = node
        .stats()
        .find(|(n, d, _)| *n == "ECM_Torque" && *d == "rx")
        .expect("stats")
        .2
        .clone();
    assert_eq!(
        (
            st.received,
            st.dropped_counter,
            st.dropped_crc,
            st.dropped_length
        ),
        (2, 1, 1, 1)
    );
    // Foreign IDs are ignored.
    assert_eq!(
        node.on_frame(0.05, tcu_emu::dbc::FrameId::standard(0x321), &[0; 8]),
        RxOutcome::Ignored
    );
    node.step(0.04);
    assert!(node.core().output(Output::LimpHome) < 0.5, "engine present");
    node.step(0.2);
    assert!(
        node.core().output(Output::LimpHome) > 0.5,
        "engine silent for 5 cycles: limp-home"
    );
    // Back: the first frame after the outage is accepted whatever its counter.
    assert_eq!(
        node.on_frame(0.21, id, &ecm_torque(&db, 9)),
        RxOutcome::Accepted
    );
    node.step(0.21);
    assert!(node.core().output(Output::LimpHome) < 0.5);
}

#[test]
fn contradictory_engine_input_is_clamped_and_counted() {
    let (db, mut node) = setup();
    let limits = protected(
        &db,
        "ECM_Limits",
        0x1118,
        &[
            ("Counter", Value::Int(0)),
            ("EngineTorqueMax", Value::Float(150.0)),
        ],
    );
    let limits_id = db.message_by_name("ECM_Limits").expect("m").id;
    assert_eq!(node.on_frame(0.0, limits_id, &limits), RxOutcome::Accepted);
    // 80 N m actual is fine; then 200 N m claimed against a 150 N m maximum.
    let id = db.message_by_name("ECM_Torque").expect("m").id;
    assert_eq!(
        node.on_frame(0.001, id, &ecm_torque(&db, 0)),
        RxOutcome::Accepted
    );
    let data = protected(
        &db,
        "ECM_Torque",
        0x1110,
        &[
            ("Counter", Value::Int(1)),
            ("EngineRunning", Value::Int(1)),
            ("EngineTorqueActual", Value::Float(200.0)),
        ],
    );
    assert_eq!(node.on_frame(0.011, id, &data), RxOutcome::Accepted);
    let st = node
        .stats()
        .find(|(n, d, _)| *n == "ECM_Torque" && *d == "rx")
        .expect("stats")
        .2
        .clone();
    assert_eq!(st.clamped, 1, "the implausible torque is counted");
}
