//! The configuration loader: any text resolves or is refused with an error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tcu_emu::config::{Overrides, from_text};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = from_text(
            std::path::Path::new("fuzz.toml"),
            text,
            &Overrides::default(),
        );
    }
});
