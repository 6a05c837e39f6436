//! Unit tests of the codec on small hand-written DBC text and candump strings.

use std::collections::HashMap;
use std::path::Path;

use super::*;

const SAMPLE: &str = r#"VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 256 Intel: 8 A
 SG_ U12 : 0|12@1+ (0.5,-10) [-10|2037.5] "rpm" B
 SG_ S8 : 12|8@1- (1,0) [-128|127] "" B
 SG_ Flag : 20|1@1+ (1,0) [0|1] "" B
BO_ 257 Moto: 8 A
 SG_ M16 : 7|16@0+ (1,0) [0|65535] "" B
 SG_ M4 : 19|4@0- (2,1) [0|0] "" B
BO_ 2147484672 Ext: 8 B
 SG_ Mux M : 0|4@1+ (1,0) [0|15] "" A
 SG_ A m1 : 8|8@1+ (1,0) [0|255] "" A
 SG_ B m2 : 8|16@1+ (1,0) [0|65535] "" A
BO_ 258 Floats: 12 A
 SG_ F32 : 0|32@1- (1,0) [0|0] "" B
 SG_ F64 : 32|64@1- (1,0) [0|0] "" B
CM_ SG_ 256 U12 "A 12-bit speed.";
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 256 10;
VAL_ 256 Flag 0 "Off" 1 "On" ;
SIG_VALTYPE_ 258 F32 : 1;
SIG_VALTYPE_ 258 F64 : 2;
"#;

fn db() -> Database {
    Database::parse(Path::new("sample.dbc"), SAMPLE).expect("sample loads")
}

fn vals(pairs: &[(&str, Value)]) -> HashMap<String, Value> {
    pairs.iter().map(|(k, v)| ((*k).to_string(), *v)).collect()
}

#[test]
fn intel_roundtrip_with_scale_offset_and_sign() {
    let db = db();
    let m = db.message_by_name("Intel").expect("message");
    assert_eq!(m.cycle_time_ms, Some(10));
    assert_eq!(
        m.signal("U12").and_then(|s| s.comment.as_deref()),
        Some("A 12-bit speed.")
    );
    let data = m
        .encode(
            &vals(&[
                ("U12", Value::Float(100.0)),
                ("S8", Value::Int(-2)),
                ("Flag", Value::Int(1)),
            ]),
            EncodeOptions::default(),
        )
        .expect("encodes");
    // raw U12 = (100 + 10) / 0.5 = 220 = 0x0DC; S8 = 0xFE at bits 12..20; Flag bit 20.
    assert_eq!(data, vec![0xDC, 0xE0, 0x1F, 0, 0, 0, 0, 0]);
    let dec = m.decode(&data).expect("decodes");
    assert_eq!(dec[0].1, Value::Float(100.0));
    assert_eq!(dec[1].1, Value::Int(-2));
    assert_eq!(dec[2].1, Value::Int(1));
    assert_eq!(m.signals[2].choice_name(1), Some("On"));
}

#[test]
fn motorola_bit_walk() {
    let db = db();
    let m = db.message_by_name("Moto").expect("message");
    let data = m
        .encode(
            &vals(&[("M16", Value::Int(0x1234)), ("M4", Value::Int(-5))]),
            EncodeOptions::default(),
        )
        .expect("encodes");
    // M16 MSB at bit 7 of byte 0: bytes 0..2 big-endian; M4 raw (-5-1)/2=-3 = 0b1101 at bits 19..16.
    assert_eq!(&data[..3], &[0x12, 0x34, 0x0D]);
    let dec = m.decode(&data).expect("decodes");
    assert_eq!(dec[0].1, Value::Int(0x1234));
    assert_eq!(dec[1].1, Value::Int(-5));
}

#[test]
fn raw_range_is_an_error_not_a_wrap() {
    let db = db();
    let m = db.message_by_name("Intel").expect("message");
    let e = m
        .encode(
            &vals(&[
                ("U12", Value::Float(2100.0)),
                ("S8", Value::Int(0)),
                ("Flag", Value::Int(0)),
            ]),
            EncodeOptions::default(),
        )
        .expect_err("out of range");
    assert!(
        matches!(e, CodecError::RawOutOfRange { ref signal, .. } if signal == "U12"),
        "{e}"
    );
    let e = m
        .encode(
            &vals(&[
                ("U12", Value::Float(0.0)),
                ("S8", Value::Int(128)),
                ("Flag", Value::Int(0)),
            ]),
            EncodeOptions::default(),
        )
        .expect_err("out of range");
    assert!(matches!(e, CodecError::RawOutOfRange { .. }));
    // Physical range only when asked.
    let strict = EncodeOptions {
        check_physical_range: true,
        fill_missing: false,
    };
    assert!(
        m.encode(
            &vals(&[
                ("U12", Value::Float(-11.0)),
                ("S8", Value::Int(0)),
                ("Flag", Value::Int(0))
            ]),
            strict
        )
        .is_err()
    );
    assert!(
        m.encode(
            &vals(&[
                ("U12", Value::Float(f64::NAN)),
                ("S8", Value::Int(0)),
                ("Flag", Value::Int(0))
            ]),
            strict
        )
        .is_err()
    );
}

#[test]
fn multiplexing_and_extended_id() {
    let db = db();
    let m = db
        .message_by_id(FrameId::extended(0x400))
        .expect("extended id without bit 31");
    let data = m
        .encode(
            &vals(&[("Mux", Value::Int(2)), ("B", Value::Int(0xBEEF))]),
            EncodeOptions::default(),
        )
        .expect("encodes");
    assert_eq!(&data[..3], &[0x02, 0xEF, 0xBE]);
    let names: Vec<&str> = m
        .decode(&data)
        .expect("decodes")
        .iter()
        .map(|(i, _)| m.signals[*i].name.as_str())
        .collect();
    assert_eq!(names, ["Mux", "B"]);
    // A signal of another branch is refused; an undefined branch does not decode.
    assert!(
        m.encode(
            &vals(&[("Mux", Value::Int(2)), ("A", Value::Int(1))]),
            EncodeOptions::default()
        )
        .is_err()
    );
    // A multiplexor value without a branch decodes to the multiplexor alone.
    let only = m.decode(&[5, 0xFF, 0, 0, 0, 0, 0, 0]).expect("decodes");
    assert_eq!(only, vec![(0, Value::Int(5))]);
}

#[test]
fn floats_and_fd_length() {
    let db = db();
    let m = db.message_by_name("Floats").expect("message");
    assert!(m.fd, "12 bytes is a CAN FD frame");
    let data = m
        .encode(
            &vals(&[("F32", Value::Float(1.5)), ("F64", Value::Float(-2.25))]),
            EncodeOptions::default(),
        )
        .expect("encodes");
    assert_eq!(&data[..4], &1.5f32.to_bits().to_le_bytes());
    let dec = m.decode(&data).expect("decodes");
    assert_eq!(dec[1].1, Value::Float(-2.25));
    assert!(matches!(
        m.decode(&data[..8]),
        Err(CodecError::Length {
            expected: 12,
            got: 8,
            ..
        })
    ));
}

#[test]
fn malformed_dbc_names_file_and_line() {
    let text = SAMPLE.replace(" SG_ S8 : 12|8@1- (1,0)", " SG_ S8 : 12|8@1- (1,,0)");
    let e = Database::parse(Path::new("bad.dbc"), &text).expect_err("syntax error");
    let msg = e.to_string();
    assert!(msg.starts_with("bad.dbc:7:"), "{msg}");
    let text = SAMPLE.replace(" SG_ Flag : 20|1@1+", " SG_ Flag : 70|1@1+");
    let msg = Database::parse_strict(Path::new("bad.dbc"), &text)
        .expect_err("outside")
        .to_string();
    assert!(
        msg.starts_with("bad.dbc:8: signal Intel.Flag: bit 70 lies outside"),
        "{msg}"
    );
    // Lenient loading keeps the file but refuses that one message.
    let lenient = Database::parse(Path::new("bad.dbc"), &text).expect("lenient load");
    let m = lenient.message_by_name("Intel").expect("message");
    assert!(matches!(
        m.decode(&[0; 8]),
        Err(CodecError::Unusable { .. })
    ));
    assert!(
        lenient
            .message_by_name("Moto")
            .expect("message")
            .decode(&[0; 8])
            .is_ok()
    );
    let text = SAMPLE.replace(" SG_ Flag : 20|1@1+", " SG_ Flag : 19|1@1+");
    let msg = Database::parse_strict(Path::new("bad.dbc"), &text)
        .expect_err("overlap")
        .to_string();
    assert!(
        msg.starts_with("bad.dbc:8: signal Intel.Flag overlaps S8"),
        "{msg}"
    );
    let text = SAMPLE.replace("BO_ 257 Moto", "BO_ 256 Moto");
    let msg = Database::parse(Path::new("bad.dbc"), &text)
        .expect_err("dup")
        .to_string();
    assert!(msg.contains("already used by Intel"), "{msg}");
}

#[test]
fn candump_strings_decode() {
    // dbc-codegen style: decode straight from a candump string.
    let db = db();
    let f = candump::parse_line("100#DCE01F0000000000").expect("parses");
    let m = db.message_by_id(f.id).expect("known");
    let dec = m.decode(&f.data).expect("decodes");
    assert_eq!(dec[0].1, Value::Float(100.0));
}

/// Issue 14: a DBC that starts with a UTF-8 byte-order mark loads.
#[test]
fn a_byte_order_mark_is_not_dbc_text() {
    let text = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 16 M: 1 A\n SG_ S : 0|8@1+ (1,0) [0|255] \"\" A\n";
    let plain = Database::parse(Path::new("p.dbc"), text).expect("plain");
    let marked =
        Database::parse(Path::new("b.dbc"), &format!("\u{feff}{text}")).expect("with a BOM");
    assert_eq!(plain.messages.len(), marked.messages.len());
    assert_eq!(marked.messages[0].name, "M");
}

/// Issue 14: accepted without a word before; now a warning of the lenient
/// load (the tools print it) and an error of the strict one (the daemon).
#[test]
fn empty_files_duplicate_names_and_odd_lengths_are_diagnosed() {
    let head = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n";
    let cases = [
        ("", "defines no message", 0),
        (
            "BO_ 16 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|255] \"\" A\n SG_ S : 8|8@1+ (1,0) [0|255] \"\" A\n",
            "signal M.S is defined twice",
            11,
        ),
        (
            "BO_ 16 M: 8 A\nBO_ 17 M: 8 A\n",
            "message name M is used twice",
            10,
        ),
        (
            "BO_ 16 M: 9 A\n",
            "length 9 is neither a classic CAN length",
            9,
        ),
    ];
    for (body, what, line) in cases {
        let text = format!("{head}{body}");
        let db = Database::parse(Path::new("d.dbc"), &text).expect("lenient");
        let diag: Vec<(usize, &str)> = db.diagnostics().collect();
        assert!(
            diag.iter().any(|(l, t)| t.contains(what) && *l == line),
            "{body}: {diag:?}"
        );
        let e = Database::parse_strict(Path::new("d.dbc"), &text).expect_err(body);
        assert!(e.to_string().contains(what), "{e}");
    }
    // CAN FD lengths and J1939 parameter groups are fine.
    let fd = format!("{head}BO_ 16 M: 64 A\n");
    assert!(Database::parse_strict(Path::new("d.dbc"), &fd).is_ok());
}

/// The codec's windowed bit extraction against a bit-by-bit walk of
/// `bits::bit_positions` (the DBC's numbering), for every start bit, size
/// and byte order that fits a 64-byte payload, on random payloads.
#[test]
fn windowed_extraction_matches_the_bit_walk() {
    let base = db().message_by_name("Intel").expect("Intel").signals[0].clone();
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut checked = 0;
    for order in [bits::ByteOrder::LittleEndian, bits::ByteOrder::BigEndian] {
        for size in 1..=64u16 {
            for start in 0..512u16 {
                let positions = bits::bit_positions(order, start, size);
                if positions.iter().any(|&p| p >= 512) {
                    continue;
                }
                let data: Vec<u8> = (0..64).map(|_| next() as u8).collect();
                let mut want = 0u64;
                for &p in &positions {
                    want = (want << 1) | u64::from((data[usize::from(p / 8)] >> (p % 8)) & 1);
                }
                let mut s = base.clone();
                s.byte_order = order;
                s.start_bit = start;
                s.size = size;
                s.kind = SignalKind::Integer { signed: false };
                assert_eq!(
                    codec::decode_raw(&data, &s),
                    i128::from(want),
                    "{order:?} {start}|{size}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 50_000, "{checked}");
}
