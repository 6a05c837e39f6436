//! The XCP slave through the TCU node, on simulated time: the generated
//! A2L read back by the `a2lfile` crate (a parser we did not write), and a
//! calibration session: unlock, a DOWNLOAD that the next control step
//! takes, whole, its log line and UDS DID, a refused value. No socket
//! (the UDP and CAN transports with pyxcp: `tests/python/test_xcp.py`,
//! `tests/vcan/test_xcp.py`).

// Exact: the values written are f32-representable, read back as written.
#![allow(clippy::float_cmp)]

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use a2lfile::A2lObjectName as _;
use tcu_emu::can::Peer as _;
use tcu_emu::can::mapping;
use tcu_emu::can::node::{Node, NodeSettings, XcpSettings};
use tcu_emu::dbc::{Database, FrameId};
use tcu_emu::diag::Addressing;
use tcu_emu::diag::uds::did;
use tcu_emu::xcp::key_for_seed;

fn setup() -> Node {
    let db = Arc::new(
        Database::load_strict(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/tcu.dbc"))
            .expect("tcu.dbc"),
    );
    let map = mapping::resolve(&db, &BTreeMap::new(), mapping::Scope::Tcu).expect("table");
    let settings = NodeSettings {
        xcp: Some(XcpSettings::default()),
        ..NodeSettings::default()
    };
    let mut node = Node::new(db, &map, &settings).expect("node");
    node.set_xcp_wake_period(0.01);
    node.start_schedule(0.0);
    node
}

fn a2l(node: &Node) -> a2lfile::A2lFile {
    let text = node.a2l().expect("XCP on");
    let (file, log) = a2lfile::load_from_string(text, None, true).expect("the A2L loads");
    assert!(log.is_empty(), "{log:?}");
    file
}

fn address(file: &a2lfile::A2lFile, name: &str) -> u32 {
    let m = &file.project.module[0];
    m.characteristic
        .get(name)
        .map(|c| c.address)
        .or_else(|| {
            m.measurement
                .get(name)
                .and_then(|x| x.ecu_address.as_ref().map(|a| a.address))
        })
        .unwrap_or_else(|| panic!("{name} in the A2L"))
}

/// A command over CAN (`MAX_CTO` 8); its response from the slave's ID.
fn can(node: &mut Node, t: f64, packet: &[u8]) -> Vec<u8> {
    assert!(packet.len() <= 8);
    node.on_frame(t, FrameId::standard(0x7F0), packet);
    let mut out = Vec::new();
    node.tick(t, &mut out, &mut Vec::new());
    let r: Vec<_> = out
        .iter()
        .filter(|f| f.id == FrameId::standard(0x7F1))
        .collect();
    assert_eq!(r.len(), 1, "one response to {packet:02X?}");
    r[0].data.clone()
}

fn unlock(node: &mut Node, t: f64, resource: u8) {
    let r = can(node, t, &[0xF8, 0, resource]);
    assert_eq!(r[..2], [0xFF, 4], "{r:02X?}");
    let k = key_for_seed([r[2], r[3], r[4], r[5]], resource);
    let r = can(node, t, &[0xF7, 4, k[0], k[1], k[2], k[3]]);
    assert_eq!(r[0], 0xFF, "{r:02X?}");
}

fn set_mta(node: &mut Node, t: f64, a: u32) {
    let b = a.to_le_bytes();
    assert_eq!(
        can(node, t, &[0xF6, 0, 0, 0, b[0], b[1], b[2], b[3]]),
        [0xFF]
    );
}

#[test]
fn the_a2l_passes_a2lfiles_check_and_names_both_transports() {
    let node = setup();
    let file = a2l(&node);
    assert!(file.check().is_empty(), "{:?}", file.check());
    let m = &file.project.module[0];
    assert!(m.measurement.len() > 50, "{}", m.measurement.len());
    assert!(m.characteristic.get("Strategy.Upshift_kmh").is_some());
    assert_eq!(m.if_data.len(), 1);
    assert!(m.if_data[0].ifdata_valid, "IF_DATA XCP follows its A2ML");
    let text = node.a2l().expect("A2L");
    for needle in [
        "CAN_ID_MASTER 0x7F0",
        "CAN_ID_SLAVE 0x7F1",
        "XCP_ON_UDP_IP",
        "XCP_ON_TCP_IP",
        "\"127.0.0.1\"",
        "/begin EVENT \"step\"",
        "/begin EVENT \"10ms\"",
        "/begin EVENT \"wake\"",
        "/begin EVENT \"shift\"",
    ] {
        assert!(text.contains(needle), "{needle} missing");
    }
    // Every measurement lies in the measurement segment.
    let seg = &m.mod_par.as_ref().expect("MOD_PAR").memory_segment[0];
    for x in &m.measurement {
        let a = x.ecu_address.as_ref().expect("ECU_ADDRESS").address;
        assert!(
            a >= seg.address && a < seg.address + seg.size,
            "{}",
            x.get_name()
        );
    }
}

#[test]
fn a_download_takes_effect_whole_at_the_next_step_and_is_logged() {
    let mut node = setup();
    let file = a2l(&node);
    let up = address(&file, "Strategy.Upshift_kmh");
    let t = 0.1;
    let r = can(&mut node, t, &[0xFF, 0]);
    assert_eq!(r[0], 0xFF);
    assert_eq!(r[3], 8, "MAX_CTO 8 on classic CAN");

    // Locked: the DOWNLOAD is refused (ERR_ACCESS_LOCKED), nothing moves.
    set_mta(&mut node, t, up);
    assert_eq!(
        can(&mut node, t, &[0xF0, 4, 0, 0, 0x70, 0x41]),
        [0xFE, 0x25]
    );
    unlock(&mut node, t, 0x01);

    let before = node.core().strategy_params().upshift_kmh[0];
    // Row 0 (1->2) at light and full pedal: 17.5 and 30 km/h, as one
    // 8-byte master block (6 bytes, then 2 with DOWNLOAD_NEXT). Between
    // the two packets a control step runs: the half-written row must not
    // reach the strategy.
    let mut bytes = 17.5f32.to_le_bytes().to_vec();
    bytes.extend(30f32.to_le_bytes());
    set_mta(&mut node, t, up);
    let mut first = vec![0xF0, 8];
    first.extend(&bytes[..6]);
    node.on_frame(t, FrameId::standard(0x7F0), &first);
    node.step(t + 0.001);
    assert_eq!(
        node.core().strategy_params().upshift_kmh[0],
        before,
        "half a block"
    );
    let mut next = vec![0xEF, 2];
    next.extend(&bytes[6..]);
    assert_eq!(can(&mut node, t + 0.001, &next), [0xFF]);
    node.step(t + 0.002);
    assert_eq!(node.core().strategy_params().upshift_kmh[0], [17.5, 30.0]);

    // Out of range (the table's limit is 300 km/h): refused, unchanged.
    set_mta(&mut node, t, up);
    let mut bad = vec![0xF0, 4];
    bad.extend(400f32.to_le_bytes());
    assert_eq!(can(&mut node, t + 0.002, &bad), [0xFE, 0x22]);
    // Below the downshift of the same gear: the strategy refuses the
    // page (ERR_OUT_OF_RANGE too), unchanged.
    set_mta(&mut node, t, up);
    let mut low = vec![0xF0, 4];
    low.extend(1f32.to_le_bytes());
    assert_eq!(can(&mut node, t + 0.002, &low)[0], 0xFE);
    node.step(t + 0.003);
    assert_eq!(node.core().strategy_params().upshift_kmh[0], [17.5, 30.0]);

    // Logged, and readable by UDS.
    let (log, n) = node.calibration_log();
    let log: Vec<_> = log.cloned().collect();
    assert_eq!(n, 2, "{log:?}");
    assert_eq!(log[0].name, "Strategy.Upshift_kmh");
    assert_eq!((log[0].element, log[0].new), (0, 17.5));
    assert_eq!((log[1].element, log[1].new), (1, 30.0));
    let id = did::CALIBRATION_LOG.to_be_bytes();
    let r = node
        .on_diag_request(0.2, Addressing::Physical, &[0x22, id[0], id[1]])
        .expect("a response");
    assert_eq!(r[..3], [0x62, id[0], id[1]]);
    let text = String::from_utf8(r[3..].to_vec()).expect("ASCII");
    assert!(text.starts_with("changes 2\n"), "{text}");
    assert!(text.contains("Strategy.Upshift_kmh[1]"), "{text}");
    assert!(text.contains("-> 30"), "{text}");
}

#[test]
fn measurements_read_at_their_a2l_address_follow_the_plant() {
    let mut node = setup();
    let file = a2l(&node);
    let gear = address(&file, "Strategy.Gear");
    let t = 0.05;
    can(&mut node, t, &[0xFF, 0]);
    node.step(t);
    // SHORT_UPLOAD of 1 byte at the gear's address: the strategy's gear.
    let g = gear.to_le_bytes();
    let r = can(&mut node, t, &[0xF4, 1, 0, 0, g[0], g[1], g[2], g[3]]);
    assert_eq!(r[0], 0xFF);
    assert_eq!(
        f64::from(r[1]),
        node.core().output(tcu_emu::tcu::core::Output::GearActual)
    );
    // A write to a measurement is refused (ERR_WRITE_PROTECTED, 0x23), even
    // unlocked.
    unlock(&mut node, t, 0x01);
    set_mta(&mut node, t, gear);
    assert_eq!(can(&mut node, t, &[0xF0, 1, 3]), [0xFE, 0x23]);
}

#[test]
fn xcp_ids_of_a_contract_message_are_refused_when_named_and_dropped_when_default() {
    let db = Arc::new(
        Database::load_strict(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/tcu.dbc"))
            .expect("tcu.dbc"),
    );
    let map = mapping::resolve(&db, &BTreeMap::new(), mapping::Scope::Tcu).expect("table");
    let taken = (FrameId::standard(0x120), FrameId::standard(0x7F1));
    let named = NodeSettings {
        xcp: Some(XcpSettings {
            can: Some(taken),
            can_configured: true,
            ..XcpSettings::default()
        }),
        ..NodeSettings::default()
    };
    let e = Node::new(Arc::clone(&db), &map, &named)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("0x120") && e.contains("TCU_Status"), "{e}");
    // The same IDs as defaults (a skin's DBC took them): XCP on CAN off,
    // UDP still on.
    let default = NodeSettings {
        xcp: Some(XcpSettings {
            can: Some(taken),
            can_configured: false,
            ..XcpSettings::default()
        }),
        ..NodeSettings::default()
    };
    let node = Node::new(db, &map, &default).expect("built");
    let a2l = node.a2l().expect("XCP on");
    assert!(!a2l.contains("/begin XCP_ON_CAN") && a2l.contains("/begin XCP_ON_UDP_IP"));
}
