//! Helpers shared by the node tests: the bench contract and P11 frames.
#![allow(dead_code)] // each test file uses some of them

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use tcu_emu::can::mapping;
use tcu_emu::can::node::{Node, NodeSettings};
use tcu_emu::dbc::{Database, EncodeOptions, Value};

pub fn setup() -> (Arc<Database>, Node) {
    let db = Arc::new(
        Database::load_strict(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/tcu.dbc"))
            .expect("tcu.dbc"),
    );
    let map = mapping::resolve(&db, &BTreeMap::new(), mapping::Scope::Tcu).expect("table");
    let node = Node::new(Arc::clone(&db), &map, &NodeSettings::default()).expect("node");
    (db, node)
}

/// AUTOSAR E2E P11 (Data ID mode BOTH), bit by bit, written here from the
/// specification so that the node is checked against a second
/// implementation: CRC-8 poly 0x1D, start 0x00, no final XOR, over the Data
/// ID low byte, high byte, then payload bytes 1.. (the CRC is byte 0).
pub fn p11_crc(data_id: u16, data: &[u8]) -> u8 {
    let mut crc = 0u8;
    let bytes = [data_id as u8, (data_id >> 8) as u8];
    for b in bytes.iter().chain(&data[1..]) {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x1D
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// A frame of `name` with `values`, its CRC set with `data_id`.
pub fn protected(db: &Database, name: &str, data_id: u16, values: &[(&str, Value)]) -> Vec<u8> {
    let m = db.message_by_name(name).expect("message");
    let vals = values.iter().map(|(k, v)| ((*k).to_string(), *v)).collect();
    let opts = EncodeOptions {
        check_physical_range: true,
        fill_missing: true,
    };
    let mut data = m.encode(&vals, opts).expect("encodes");
    data[0] = p11_crc(data_id, &data);
    data
}

pub fn ecm_torque(db: &Database, counter: u8) -> Vec<u8> {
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

/// A `DRV_Controls` frame (selector N) with its P11 CRC.
pub fn drv_controls(db: &Database, counter: u8) -> Vec<u8> {
    protected(
        db,
        "DRV_Controls",
        0x1200,
        &[
            ("Counter", Value::Int(i128::from(counter))),
            ("SelectorRequest", Value::Int(2)),
        ],
    )
}
