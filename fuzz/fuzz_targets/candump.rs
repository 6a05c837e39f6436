//! The candump line parser: any line parses or is refused, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(line) = std::str::from_utf8(data) {
        let _ = tcu_emu::dbc::candump::parse_line(line);
        let _ = tcu_emu::dbc::candump::parse_cansend(line);
    }
});
