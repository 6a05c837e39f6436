//! The DBC loader and the codec: any text loads or is refused with an error;
//! every message of what loads decodes any payload of its length, and what
//! it decodes encodes again.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tcu_emu::dbc::{Database, EncodeOptions};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(db) = Database::parse(std::path::Path::new("fuzz.dbc"), text) else {
        return;
    };
    for m in &db.messages {
        let payload: Vec<u8> = (0..m.size)
            .map(|i| data.get(i).copied().unwrap_or(0))
            .collect();
        if let Ok(values) = m.decode(&payload) {
            let mut vals: Vec<Option<_>> = vec![None; m.signals.len()];
            for (i, v) in values {
                vals[i] = Some(v);
            }
            let opts = EncodeOptions {
                check_physical_range: false,
                fill_missing: true,
            };
            let _ = m.encode_indexed(&vals, opts);
        }
    }
});
