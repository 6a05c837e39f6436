//! The skin loader, its DBC found beside it in the repository's skins/
//! (tcu.dbc and j1939_amt.dbc are in dbc/, on the search path).
#![no_main]
use libfuzzer_sys::fuzz_target;
use tcu_emu::skin::Skin;

fuzz_target!(|data: &[u8]| {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = Skin::from_text(&root.join("skins/fuzz.toml"), text, &[root.join("dbc")]);
    }
});
