//! The XCP slave core alone (no node): a sequence of command packets
//! (each prefixed by its length byte) at 1 ms steps, with the DAQ events
//! sampled between them. Never panics; every response is a positive one
//! (0xFF ...) or an error packet (0xFE code) of the standard's codes, no
//! longer than MAX_CTO; every DAQ packet fits MAX_DTO; the reference page
//! and the limits of every calibration hold whatever the master sends.
//! Bit 0 of the first byte unlocks every resource first (the fuzzer
//! cannot compute keys), bit 1 makes it a CAN slave (MAX_CTO 8).
#![no_main]

use libfuzzer_sys::fuzz_target;
use tcu_emu::xcp::registry::{Axis, Shape};
use tcu_emu::xcp::slave::{RES_CAL_PAG, RES_DAQ, RES_STIM};
use tcu_emu::xcp::{EventChannel, Registry, Slave, SlaveParams, Space, Spec, key_for_seed};

const CODES: &[u8] = &[0x00, 0x10, 0x11, 0x20, 0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2A, 0x30];

fn rig(max_cto: u8) -> (Slave, Space, Vec<u8>) {
    let mut r = Registry::default();
    r.measure(Spec::float("w_e", "rad/s", 0.0, 1000.0));
    r.measure(Spec::states("gear", "Gear", &[(0, "N"), (1, "1")]));
    r.calibrate(Spec::float("kp", "1/Nm", 0.0, 1.0));
    r.calibrate(Spec::float("up", "km/h", 0.0, 300.0).shaped(Shape::Map {
        x: Axis { quantity: "pedal", unit: "%", points: vec![0.0, 100.0] },
        y: Axis { quantity: "gear", unit: "", points: vec![1.0, 2.0] },
    }));
    let mut page = vec![0; r.calibration_size()];
    page[0..4].copy_from_slice(&0.5f32.to_le_bytes());
    for k in 0..4 {
        page[4 + 4 * k..8 + 4 * k].copy_from_slice(&(20.0f32 + k as f32).to_le_bytes());
    }
    let reference = page.clone();
    let space = Space::new(r, page, "EPK fuzz");
    let ev = |name: &str, cycle| EventChannel { name: name.into(), cycle, unit: 6, priority: 0 };
    let slave = Slave::new(SlaveParams {
        max_cto,
        max_dto: if max_cto == 8 { 8 } else { 1024 },
        events: vec![ev("step", 1), ev("10ms", 10)],
        protected: RES_CAL_PAG | RES_DAQ | RES_STIM,
        a2l_name: "fuzz".into(),
        a2l: "ASAP2_VERSION 1 71\n".into(),
        max_odt_entries: 64,
        seed_entropy: [3; 32],
    });
    (slave, space, reference)
}

fuzz_target!(|data: &[u8]| {
    let Some((&flags, mut rest)) = data.split_first() else { return };
    let max_cto = if flags & 2 != 0 { 8 } else { 255 };
    let (mut slave, mut space, reference) = rig(max_cto);
    // Accepts a page whose first map element is below 250 (a stand-in for
    // the strategy's own check).
    let check = |sp: &Space, page: &[u8]| sp.value_on(page, 1, 0) < 250.0;
    let mut t = 0.0;
    if flags & 1 != 0 {
        slave.command(t, &[0xFF, 0], &mut space, &check);
        for res in [RES_CAL_PAG, RES_DAQ, RES_STIM] {
            let s = slave.command(t, &[0xF8, 0, res], &mut space, &check).expect("seed");
            let k = key_for_seed([s[2], s[3], s[4], s[5]], res);
            slave.command(t, &[0xF7, 4, k[0], k[1], k[2], k[3]], &mut space, &check);
        }
    }
    let mut daq = Vec::new();
    while let Some((&n, tail)) = rest.split_first() {
        let n = usize::from(n).min(tail.len());
        let (packet, next) = tail.split_at(n);
        rest = next;
        t += 0.001;
        space.set_measurement(0, t * 10.0);
        if let Some(r) = slave.command(t, packet, &mut space, &check) {
            assert!(r.len() <= usize::from(max_cto), "{packet:02X?} -> {r:02X?}");
            match r.first() {
                Some(0xFF) => {}
                Some(0xFE) => assert!(r.len() == 2 && CODES.contains(&r[1]), "{packet:02X?} -> {r:02X?}"),
                _ => panic!("{packet:02X?} -> {r:02X?}"),
            }
        }
        daq.clear();
        slave.event(0, t, &space, &mut daq);
        slave.event(1, t, &space, &mut daq);
        let max_dto = usize::from(slave.params().max_dto);
        for p in &daq {
            assert!(!p.is_empty() && p.len() <= max_dto, "DAQ packet of {} bytes", p.len());
        }
        // The reference page is the configuration's; the calibrations stay
        // within their limits on every page.
        assert_eq!(space.page(0), Some(&reference[..]), "the reference page changed");
        let working = space.page(1).expect("working page").to_vec();
        for (i, e) in space.registry.characteristics.iter().enumerate() {
            for k in 0..e.shape.elements() {
                let v = space.value_on(&working, i, k);
                assert!(v >= e.min && v <= e.max, "{} [{k}] = {v}", e.name);
            }
        }
        assert!(check(&space, &working), "a page the check refuses");
    }
});
