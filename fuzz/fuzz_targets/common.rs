//! What the node targets share: the bench contract, loaded once, and a
//! fresh TCU node on it.
use std::sync::{Arc, OnceLock};

use tcu_emu::can::mapping;
use tcu_emu::can::node::{Node, NodeSettings};
use tcu_emu::dbc::Database;

/// A TCU node on `dbc/tcu.dbc` with the default settings.
pub fn node() -> Node {
    static DB: OnceLock<Arc<Database>> = OnceLock::new();
    let db = Arc::clone(DB.get_or_init(|| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../dbc/tcu.dbc");
        Arc::new(Database::load_strict(&path).expect("tcu.dbc"))
    }));
    let map = mapping::resolve(&db, &Default::default(), mapping::Scope::Tcu).expect("table");
    Node::new(db, &map, &NodeSettings::default()).expect("node")
}
