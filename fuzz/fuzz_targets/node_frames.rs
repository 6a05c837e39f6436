//! The node's frame handling: any frames on its receive IDs (and others),
//! any length, between steps; no panic, and its outputs stay finite.
#![no_main]
mod common;

use libfuzzer_sys::fuzz_target;
use tcu_emu::dbc::FrameId;
use tcu_emu::tcu::core::Output;

const IDS: [u32; 5] = [0x110, 0x118, 0x200, 0x201, 0x123];

fuzz_target!(|data: &[u8]| {
    let mut node = common::node();
    let mut t = 0.0;
    let mut rest = data;
    // Each frame: [id selector, length, payload...].
    while let [sel, len, tail @ ..] = rest {
        let n = usize::from(*len % 10).min(tail.len());
        let (payload, next) = tail.split_at(n);
        node.on_frame(
            t,
            FrameId::standard(IDS[usize::from(*sel) % IDS.len()] as u16),
            payload,
        );
        t += 0.001;
        node.step(t);
        let mut out = Vec::new();
        node.due_frames(t, &mut out);
        rest = next;
    }
    for o in Output::ALL {
        assert!(node.core().output(*o).is_finite(), "{o:?}");
    }
});
