use super::*;
use crate::xcp::registry::{CALIBRATION_BASE, MEASUREMENT_BASE, Registry, Spec};

const OK: PageCheck = &|_, _| true;

fn rig(max_cto: u8) -> (Slave, Space) {
    let mut r = Registry::default();
    r.measure(Spec::float("w_e", "rad/s", 0.0, 1000.0));
    r.measure(Spec::float("w_p", "rad/s", 0.0, 1000.0));
    r.calibrate(Spec::float("kp", "1/Nm", 0.0, 1.0));
    r.calibrate(Spec::float("tau", "s", 0.01, 1.0));
    let mut page = vec![0; r.calibration_size()];
    page[0..4].copy_from_slice(&0.002f32.to_le_bytes());
    page[4..8].copy_from_slice(&0.1f32.to_le_bytes());
    let mut space = Space::new(r, page, "EPK1");
    space.set_measurement(0, 83.0);
    space.set_measurement(1, 42.5);
    let slave = Slave::new(SlaveParams {
        max_cto,
        max_dto: u16::from(max_cto),
        events: vec![
            EventChannel {
                name: "step".into(),
                cycle: 1,
                unit: 6,
                priority: 0,
            },
            EventChannel {
                name: "10ms".into(),
                cycle: 10,
                unit: 6,
                priority: 0,
            },
        ],
        protected: RES_CAL_PAG | RES_DAQ,
        a2l_name: "tcu-emu".into(),
        a2l: "ASAP2_VERSION 1 71".into(),
        max_odt_entries: 64,
        seed_entropy: [7; 32],
    });
    (slave, space)
}

fn cmd(s: &mut Slave, sp: &mut Space, packet: &[u8]) -> Vec<u8> {
    s.command(0.5, packet, sp, OK).expect("a response")
}

fn unlock(s: &mut Slave, sp: &mut Space, resource: u8) {
    let r = cmd(s, sp, &[0xF8, 0, resource]);
    assert_eq!(r[..2], [0xFF, 4]);
    let key = key_for_seed([r[2], r[3], r[4], r[5]], resource);
    let r = cmd(s, sp, &[0xF7, 4, key[0], key[1], key[2], key[3]]);
    assert_eq!(r[0], 0xFF, "{r:02X?}");
    assert_eq!(r[1] & resource, 0);
}

fn set_mta(s: &mut Slave, sp: &mut Space, a: u32) {
    let b = a.to_le_bytes();
    assert_eq!(cmd(s, sp, &[0xF6, 0, 0, 0, b[0], b[1], b[2], b[3]]), [0xFF]);
}

#[test]
fn nothing_but_connect_is_answered_while_disconnected() {
    let (mut s, mut sp) = rig(8);
    assert_eq!(s.command(0.0, &[0xFD], &mut sp, OK), None);
    let r = cmd(&mut s, &mut sp, &[0xFF, 0]);
    assert_eq!(r, [0xFF, 0x05, 0x80, 8, 8, 0, 1, 1]);
    let r = cmd(&mut s, &mut sp, &[0xFD]);
    assert_eq!(r, [0xFF, 0, RES_CAL_PAG | RES_DAQ, 0, 0, 0]);
}

#[test]
fn upload_reads_measurements_and_advances_the_mta() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    set_mta(&mut s, &mut sp, MEASUREMENT_BASE);
    let r = cmd(&mut s, &mut sp, &[0xF5, 4]);
    assert_eq!(r[1..], 83.0f32.to_le_bytes());
    let r = cmd(&mut s, &mut sp, &[0xF5, 4]);
    assert_eq!(r[1..], 42.5f32.to_le_bytes());
    // Past the segment, and more than MAX_CTO - 1.
    assert_eq!(cmd(&mut s, &mut sp, &[0xF5, 4]), [0xFE, 0x22]);
    set_mta(&mut s, &mut sp, MEASUREMENT_BASE);
    assert_eq!(cmd(&mut s, &mut sp, &[0xF5, 8]), [0xFE, 0x22]);
}

#[test]
fn download_needs_the_key_and_its_limits() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    set_mta(&mut s, &mut sp, CALIBRATION_BASE + 4);
    let v = 0.3f32.to_le_bytes();
    let dl = [0xF0, 4, v[0], v[1], v[2], v[3]];
    assert_eq!(cmd(&mut s, &mut sp, &dl), [0xFE, 0x25], "locked");
    unlock(&mut s, &mut sp, RES_CAL_PAG);
    assert_eq!(cmd(&mut s, &mut sp, &dl), [0xFF]);
    assert!((sp.value(1, 0) - 0.3).abs() < 1e-6);
    assert!(sp.take_changed());
    set_mta(&mut s, &mut sp, CALIBRATION_BASE + 4);
    let bad = 7.0f32.to_le_bytes();
    assert_eq!(
        cmd(&mut s, &mut sp, &[0xF0, 4, bad[0], bad[1], bad[2], bad[3]]),
        [0xFE, 0x22]
    );
    assert!((sp.value(1, 0) - 0.3).abs() < 1e-6, "unchanged");
    assert!(!sp.take_changed());
}

#[test]
fn a_wrong_key_is_refused_and_ends_the_session() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    cmd(&mut s, &mut sp, &[0xF8, 0, RES_DAQ]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xF7, 4, 1, 2, 3, 4]), [0xFE, 0x25]);
    assert!(!s.connected());
    // An UNLOCK without a seed is out of sequence.
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xF7, 4, 1, 2, 3, 4]), [0xFE, 0x29]);
}

#[test]
fn a_block_download_lands_whole_or_not_at_all() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    unlock(&mut s, &mut sp, RES_CAL_PAG);
    set_mta(&mut s, &mut sp, CALIBRATION_BASE);
    let mut data = 0.004f32.to_le_bytes().to_vec();
    data.extend(0.2f32.to_le_bytes());
    assert_eq!(
        s.command(
            0.0,
            &[
                0xF0, 8, data[0], data[1], data[2], data[3], data[4], data[5]
            ],
            &mut sp,
            OK
        ),
        None,
        "the block's first packet has no response"
    );
    assert!((sp.value(0, 0) - 0.002).abs() < 1e-6, "nothing yet");
    let r = cmd(&mut s, &mut sp, &[0xEF, 2, data[6], data[7]]);
    assert_eq!(r, [0xFF]);
    assert!((sp.value(0, 0) - 0.004).abs() < 1e-6);
    assert!((sp.value(1, 0) - 0.2).abs() < 1e-6);
    // A wrong remaining count ends the block with ERR_SEQUENCE.
    set_mta(&mut s, &mut sp, CALIBRATION_BASE);
    s.command(0.0, &[0xF0, 8, 0, 0, 0, 0, 0, 0], &mut sp, OK);
    assert_eq!(cmd(&mut s, &mut sp, &[0xEF, 3, 0, 0]), [0xFE, 0x29]);
    assert!((sp.value(0, 0) - 0.004).abs() < 1e-6);
}

#[test]
fn malformed_and_unknown_commands_get_error_packets() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xC0]), [0xFE, 0x20]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xF6, 0, 0]), [0xFE, 0x21], "short");
    assert_eq!(
        cmd(&mut s, &mut sp, &[0xFD, 0, 0, 0, 0, 0, 0, 0, 0]),
        [0xFE, 0x21],
        "long"
    );
    assert_eq!(cmd(&mut s, &mut sp, &[0xFC]), [0xFE, 0x00]);
    // DAQ is locked until unlocked.
    assert_eq!(cmd(&mut s, &mut sp, &[0xD6]), [0xFE, 0x25]);
    unlock(&mut s, &mut sp, RES_DAQ);
    assert_eq!(
        cmd(&mut s, &mut sp, &[0xD4, 0, 0, 0, 1]),
        [0xFE, 0x29],
        "ALLOC_ODT first"
    );
    assert_eq!(s.errors, 6);
}

#[test]
fn get_id_leaves_the_a2l_for_upload() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    let r = cmd(&mut s, &mut sp, &[0xFA, 4]);
    let n = u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as usize;
    let mut text = Vec::new();
    while text.len() < n {
        let k = (n - text.len()).min(7);
        let r = cmd(&mut s, &mut sp, &[0xF5, k as u8]);
        text.extend_from_slice(&r[1..]);
    }
    assert_eq!(text, b"ASAP2_VERSION 1 71");
}

#[test]
fn a_daq_list_sends_its_odts_with_a_timestamp_at_its_event() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    unlock(&mut s, &mut sp, RES_DAQ);
    let a = MEASUREMENT_BASE.to_le_bytes();
    let b = (MEASUREMENT_BASE + 4).to_le_bytes();
    for c in [
        vec![0xD6],
        vec![0xD5, 0, 1, 0],
        vec![0xD4, 0, 0, 0, 2],
        vec![0xD3, 0, 0, 0, 0, 0],
        vec![0xD3, 0, 0, 0, 1, 2],
        vec![0xE2, 0, 0, 0, 1, 0],
        vec![0xE1, 0xFF, 4, 0, a[0], a[1], a[2], a[3]],
        vec![0xE1, 0xFF, 2, 0, b[0], b[1], b[2], b[3]],
        vec![0xE0, 0x10, 0, 0, 1, 0, 2, 0],
    ] {
        assert_eq!(cmd(&mut s, &mut sp, &c), [0xFF], "{c:02X?}");
    }
    assert_eq!(cmd(&mut s, &mut sp, &[0xDE, 2, 0, 0]), [0xFF, 0]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xDD, 1]), [0xFF]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xFD])[1], 0x40, "DAQ running");
    let mut out = Vec::new();
    s.event(0, 1.0, &sp, &mut out);
    assert!(out.is_empty(), "not its event");
    s.event(1, 1.0, &sp, &mut out);
    assert!(out.is_empty(), "prescaler 2");
    s.event(1, 1.001, &sp, &mut out);
    assert_eq!(out.len(), 2);
    assert_eq!(out[0], [0, 0x28, 0x46, 0x0F, 0], "PID 0 and 1,001,000 us");
    let mut second = vec![1];
    second.extend(&83.0f32.to_le_bytes());
    second.extend(&42.5f32.to_le_bytes()[..2]);
    assert_eq!(out[1], second);
    assert_eq!(cmd(&mut s, &mut sp, &[0xDD, 0]), [0xFF]);
    out.clear();
    s.event(1, 1.002, &sp, &mut out);
    s.event(1, 1.003, &sp, &mut out);
    assert!(out.is_empty(), "stopped");
}

#[test]
fn an_inconsistent_daq_configuration_is_refused() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    unlock(&mut s, &mut sp, RES_DAQ);
    for c in [
        vec![0xD6],
        vec![0xD5, 0, 1, 0],
        vec![0xD4, 0, 0, 0, 1],
        vec![0xD3, 0, 0, 0, 0, 2],
    ] {
        assert_eq!(cmd(&mut s, &mut sp, &c), [0xFF]);
    }
    // No event, entries unwritten: ERR_DAQ_CONFIG.
    assert_eq!(cmd(&mut s, &mut sp, &[0xDE, 1, 0, 0]), [0xFE, 0x2A]);
    // An entry outside the address space, a list that does not exist,
    // an event that does not exist.
    cmd(&mut s, &mut sp, &[0xE2, 0, 0, 0, 0, 0]);
    assert_eq!(
        cmd(&mut s, &mut sp, &[0xE1, 0xFF, 4, 0, 0, 0, 0, 0x70]),
        [0xFE, 0x22]
    );
    assert_eq!(cmd(&mut s, &mut sp, &[0xDE, 1, 5, 0]), [0xFE, 0x22]);
    assert_eq!(
        cmd(&mut s, &mut sp, &[0xE0, 0, 0, 0, 9, 0, 1, 0]),
        [0xFE, 0x22]
    );
    // Two entries of 4 after a timestamp overflow MAX_DTO 8.
    let a = MEASUREMENT_BASE.to_le_bytes();
    for _ in 0..2 {
        assert_eq!(
            cmd(&mut s, &mut sp, &[0xE1, 0xFF, 4, 0, a[0], a[1], a[2], a[3]]),
            [0xFF]
        );
    }
    assert_eq!(
        cmd(&mut s, &mut sp, &[0xE0, 0x10, 0, 0, 0, 0, 1, 0]),
        [0xFF]
    );
    assert_eq!(cmd(&mut s, &mut sp, &[0xDE, 1, 0, 0]), [0xFE, 0x2A]);
    // Too many entries.
    cmd(&mut s, &mut sp, &[0xD6]);
    cmd(&mut s, &mut sp, &[0xD5, 0, 1, 0]);
    cmd(&mut s, &mut sp, &[0xD4, 0, 0, 0, 1]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xD3, 0, 0, 0, 0, 100]), [0xFE, 0x30]);
}

#[test]
fn pages_switch_and_the_reference_page_is_read_only() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    unlock(&mut s, &mut sp, RES_CAL_PAG);
    set_mta(&mut s, &mut sp, CALIBRATION_BASE + 4);
    let v = 0.5f32.to_le_bytes();
    cmd(&mut s, &mut sp, &[0xF0, 4, v[0], v[1], v[2], v[3]]);
    sp.take_changed();
    // The ECU on the reference page: 0.1 again.
    assert_eq!(cmd(&mut s, &mut sp, &[0xEB, 0x01, 0, 0]), [0xFF]);
    assert!(sp.take_changed());
    assert!((sp.value(1, 0) - 0.1).abs() < 1e-6);
    assert_eq!(cmd(&mut s, &mut sp, &[0xEA, 0x01, 0]), [0xFF, 0, 0, 0]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xEA, 0x02, 0]), [0xFF, 0, 0, 1]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xEB, 0x01, 0, 2]), [0xFE, 0x26]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xEB, 0x01, 3, 0]), [0xFE, 0x28]);
    assert_eq!(cmd(&mut s, &mut sp, &[0xE4, 0, 1, 0, 0]), [0xFE, 0x23]);
    // Back to the working page, reset from the reference.
    assert_eq!(cmd(&mut s, &mut sp, &[0xE4, 0, 0, 0, 1]), [0xFF]);
    cmd(&mut s, &mut sp, &[0xEB, 0x03, 0, 1]);
    assert!((sp.value(1, 0) - 0.1).abs() < 1e-6);
}

#[test]
fn build_checksum_is_the_crc_32_of_the_range() {
    let (mut s, mut sp) = rig(8);
    cmd(&mut s, &mut sp, &[0xFF, 0]);
    set_mta(&mut s, &mut sp, CALIBRATION_BASE);
    let r = cmd(&mut s, &mut sp, &[0xF3, 0, 0, 0, 8, 0, 0, 0]);
    let expect = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC)
        .checksum(sp.read(CALIBRATION_BASE, 8).expect("page"));
    assert_eq!(r[..2], [0xFF, 0x09]);
    assert_eq!(u32::from_le_bytes([r[4], r[5], r[6], r[7]]), expect);
}
