//! The UDS server through the TCU node: a sequence of requests (split at
//! 0xFF 0xFF), physical and functional, never panics, and every response
//! is positive (SID + 0x40) or a 3-byte negative response to its request.
#![no_main]
use std::sync::{Arc, OnceLock};

use libfuzzer_sys::fuzz_target;
use tcu_emu::can::mapping;
use tcu_emu::can::node::{Node, NodeSettings};
use tcu_emu::dbc::Database;
use tcu_emu::diag::Addressing;

fn db() -> Arc<Database> {
    static DB: OnceLock<Arc<Database>> = OnceLock::new();
    Arc::clone(DB.get_or_init(|| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../dbc/tcu.dbc");
        Arc::new(Database::load_strict(&path).expect("tcu.dbc"))
    }))
}

fuzz_target!(|data: &[u8]| {
    let db = db();
    let map = mapping::resolve(&db, &Default::default(), mapping::Scope::Tcu).expect("table");
    let mut node = Node::new(db, &map, &NodeSettings::default()).expect("node");
    let mut t = 0.0;
    for (k, req) in data.split(|b| *b == 0xFF).enumerate() {
        t += 0.01;
        node.step(t);
        let addressing = if k % 5 == 4 { Addressing::Functional } else { Addressing::Physical };
        if let Some(r) = node.on_diag_request(t, addressing, req) {
            let sid = req[0];
            assert!(
                r[0] == sid.wrapping_add(0x40) || (r.len() == 3 && r[0] == 0x7F && r[1] == sid),
                "{req:02X?} -> {r:02X?}"
            );
        }
    }
});
