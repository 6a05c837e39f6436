//! The UDS server through the TCU node: a sequence of requests (split at
//! each 0xFF), physical and functional, never panics, and every response
//! is positive (SID + 0x40) or a 3-byte negative response to its request.
#![no_main]
mod common;

use libfuzzer_sys::fuzz_target;
use tcu_emu::diag::Addressing;

fuzz_target!(|data: &[u8]| {
    let mut node = common::node();
    let mut t = 0.0;
    for (k, req) in data.split(|b| *b == 0xFF).enumerate() {
        t += 0.01;
        node.step(t);
        let addressing = if k % 5 == 4 {
            Addressing::Functional
        } else {
            Addressing::Physical
        };
        if let Some(r) = node.on_diag_request(t, addressing, req) {
            let sid = req[0];
            assert!(
                r[0] == sid.wrapping_add(0x40) || (r.len() == 3 && r[0] == 0x7F && r[1] == sid),
                "{req:02X?} -> {r:02X?}"
            );
        }
    }
});
