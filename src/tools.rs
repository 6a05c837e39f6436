//! The `tcu-emu dbc` subcommands: text in, text out. Pure apart from the
//! streams they are handed.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::{BufRead, Write};

use serde_json::{Value as Json, json};

use crate::can::protection::Protection;
use crate::dbc::candump::{format_cansend, parse_line};
use crate::dbc::codec::decode_raw;
use crate::dbc::{CodecError, Database, DecodeBuf, EncodeOptions, Message, SignalKind, Value};

/// Appends one scalar or string as JSON (`serde_json`'s own formatting).
fn put_json<T: serde::Serialize + ?Sized>(out: &mut Vec<u8>, v: &T) {
    // Writing into a Vec cannot fail; a value that cannot be JSON is null.
    if serde_json::to_writer(&mut *out, v).is_err() {
        out.extend_from_slice(b"null");
    }
}

fn put_value(out: &mut Vec<u8>, v: Value) {
    match v {
        Value::Int(i) => {
            if let Ok(x) = i64::try_from(i) {
                put_json(out, &x);
            } else if let Ok(x) = u64::try_from(i) {
                put_json(out, &x);
            } else {
                put_json(out, &(i as f64));
            }
        }
        Value::Float(x) => put_json(out, &x),
    }
}

/// What [`write_decoded`] keeps from line to line: the decode buffer and
/// each message's signal names as JSON keys (`"Name":`), made at first use.
#[derive(Default)]
pub struct DecodeScratch {
    buf: DecodeBuf,
    keys: Vec<Option<Vec<Vec<u8>>>>,
}

impl DecodeScratch {
    fn keys(&mut self, db: &Database, index: usize) -> &[Vec<u8>] {
        if self.keys.len() < db.messages.len() {
            self.keys.resize(db.messages.len(), None);
        }
        self.keys[index].get_or_insert_with(|| {
            db.messages[index]
                .signals
                .iter()
                .map(|s| {
                    let mut k = Vec::new();
                    put_json(&mut k, s.name.as_str());
                    k.push(b':');
                    k
                })
                .collect()
        })
    }
}

/// One candump line's JSON object, appended to `out` without building a
/// JSON tree: `{"t":..,"id":..[,"extended":true],"message":..,"signals":{..}[,"error":..]}`.
pub fn write_decoded(
    db: &Database,
    line: &str,
    choices: bool,
    scratch: &mut DecodeScratch,
    out: &mut Vec<u8>,
) {
    let frame = match parse_line(line) {
        Ok(f) => f,
        Err(e) => {
            out.extend_from_slice(br#"{"t":null,"id":null,"message":null,"signals":{},"error":"#);
            put_json(out, &e.to_string());
            out.push(b'}');
            return;
        }
    };
    out.extend_from_slice(br#"{"t":"#);
    match frame.t {
        Some(t) => put_json(out, &t),
        None => out.extend_from_slice(b"null"),
    }
    out.extend_from_slice(br#","id":"#);
    put_json(out, &frame.id.raw);
    if frame.id.extended {
        out.extend_from_slice(br#","extended":true"#);
    }
    let Some(index) = db.message_index(frame.id) else {
        out.extend_from_slice(br#","message":null,"signals":{},"error":"#);
        put_json(out, &format!("unknown frame ID {}", frame.id));
        out.push(b'}');
        return;
    };
    let msg = &db.messages[index];
    out.extend_from_slice(br#","message":"#);
    put_json(out, msg.name.as_str());
    let result = if frame.remote {
        Err("remote frame: no data".to_string())
    } else {
        msg.decode_into(&frame.data, &mut scratch.buf)
            .map_err(|e| e.to_string())
    };
    out.extend_from_slice(br#","signals":{"#);
    match result {
        Ok(()) => {
            let values = std::mem::take(&mut scratch.buf.values);
            let keys = scratch.keys(db, index);
            for (k, &(i, v)) in values.iter().enumerate() {
                if k > 0 {
                    out.push(b',');
                }
                let s = &msg.signals[i];
                out.extend_from_slice(&keys[i]);
                let named = choices
                    .then(|| decode_raw(&frame.data, s))
                    .and_then(|raw| s.choice_name(raw as i64));
                match named {
                    Some(n) => put_json(out, n),
                    None => put_value(out, v),
                }
            }
            scratch.buf.values = values;
            out.extend_from_slice(b"}}");
        }
        Err(e) => {
            out.extend_from_slice(br#"},"error":"#);
            put_json(out, &e);
            out.push(b'}');
        }
    }
}

/// `dbc decode`: every input line gets exactly one output line, in order.
/// The output of whatever input has arrived is written (and flushed) at
/// once: a live `candump` pipe sees each frame as it comes, a file is
/// written in large blocks.
pub fn decode_stream(
    db: &Database,
    mut input: impl BufRead,
    mut out: impl Write,
    choices: bool,
) -> std::io::Result<()> {
    let mut number = 0usize;
    let mut scratch = DecodeScratch::default();
    let (mut carry, mut lines) = (Vec::new(), Vec::with_capacity(1 << 16));
    let mut one = |raw: &[u8], lines: &mut Vec<u8>| {
        number += 1;
        let bytes = raw.strip_suffix(b"\r").unwrap_or(raw);
        match std::str::from_utf8(bytes) {
            Err(e) => {
                let j = bad_line(
                    number,
                    &format!("invalid UTF-8 at byte {}", e.valid_up_to()),
                );
                put_json(lines, &j);
            }
            Ok(line) if line.trim().is_empty() => put_json(lines, &bad_line(number, "empty line")),
            Ok(line) => write_decoded(db, line, choices, &mut scratch, lines),
        }
        lines.push(b'\n');
    };
    loop {
        let chunk = input.fill_buf()?;
        if chunk.is_empty() {
            if !carry.is_empty() {
                one(&carry, &mut lines);
            }
            out.write_all(&lines)?;
            return out.flush();
        }
        let n = chunk.len();
        let mut start = 0;
        while let Some(k) = chunk[start..].iter().position(|&b| b == b'\n') {
            let end = start + k;
            if carry.is_empty() {
                one(&chunk[start..end], &mut lines);
            } else {
                carry.extend_from_slice(&chunk[start..end]);
                one(&carry, &mut lines);
                carry.clear();
            }
            start = end + 1;
        }
        carry.extend_from_slice(&chunk[start..]);
        input.consume(n);
        out.write_all(&lines)?;
        out.flush()?;
        lines.clear();
    }
}

/// The output line of an input line that is no frame at all.
fn bad_line(number: usize, why: &str) -> Json {
    json!({"t": null, "id": null, "message": null, "signals": {}, "error": format!("line {number}: {why}")})
}

/// Parses `SIGNAL=VALUE` arguments (numbers or value-table names) and encodes.
///
/// A protected message (`protection`) gets its checksum computed, with the
/// counter given (`Counter=N`, default 0).
pub fn encode_args(
    msg: &Message,
    args: &[String],
    strict: bool,
    protection: Option<&Protection>,
) -> Result<String, CodecError> {
    let mut values = HashMap::new();
    for a in args {
        let (name, text) = a.split_once('=').ok_or_else(|| CodecError::UnknownChoice {
            signal: a.clone(),
            text: "(expected SIGNAL=VALUE)".into(),
        })?;
        let s = msg.signal(name).ok_or_else(|| CodecError::UnknownSignal {
            message: msg.name.clone(),
            signal: name.into(),
        })?;
        let v = if let Ok(i) = text.parse::<i128>() {
            Value::Int(i)
        } else if let Ok(x) = text.parse::<f64>() {
            Value::Float(x)
        } else if let Some(raw) = s.choice_value(text) {
            // A value-table name means a raw value: convert to physical.
            match s.int_scaling_public() {
                Some((f, o)) => Value::Int(i128::from(raw) * f + o),
                None => Value::Float(raw as f64 * s.factor + s.offset),
            }
        } else {
            return Err(CodecError::UnknownChoice {
                signal: name.into(),
                text: text.into(),
            });
        };
        values.insert(name.to_string(), v);
    }
    let opts = EncodeOptions {
        check_physical_range: strict,
        fill_missing: true,
    };
    let mut data = msg.encode(&values, opts)?;
    if let Some(p) = protection {
        let counter = p
            .counter_signal
            .map_or(0, |c| decode_raw(&data, &msg.signals[c]) as u16);
        p.seal(&mut data, counter);
    }
    Ok(format_cansend(msg.id, &data, msg.fd))
}

fn kind_text(kind: SignalKind) -> &'static str {
    match kind {
        SignalKind::Integer { signed: true } => "signed",
        SignalKind::Integer { signed: false } => "unsigned",
        SignalKind::Float32 => "float32",
        SignalKind::Float64 => "float64",
    }
}

/// `dbc show`: a plain listing or a Markdown table.
#[must_use]
pub fn show(db: &Database, markdown: bool) -> String {
    let mut s = String::new();
    if markdown {
        s.push_str("| Message | ID | Sender | Cycle | Signal | Bits | Type | Factor, offset | Range | Unit | Values |\n");
        s.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    }
    for m in &db.messages {
        let cycle = m
            .cycle_time_ms
            .map_or_else(|| "-".into(), |c| format!("{c} ms"));
        let sender = m.transmitter.as_deref().unwrap_or("-");
        if !markdown {
            let _ = writeln!(
                s,
                "{} 0x{} {} bytes{} from {sender}, cycle {cycle}{}",
                m.name,
                m.id,
                m.size,
                if m.fd { " (CAN FD)" } else { "" },
                m.send_type
                    .as_deref()
                    .map_or(String::new(), |t| format!(", {t}"))
            );
        }
        for (i, sig) in m.signals.iter().enumerate() {
            let order = match sig.byte_order {
                crate::dbc::ByteOrder::LittleEndian => "Intel",
                crate::dbc::ByteOrder::BigEndian => "Motorola",
            };
            let values = sig
                .choices
                .iter()
                .map(|(v, n)| format!("{v} {n}"))
                .collect::<Vec<_>>()
                .join(", ");
            let range = if sig.has_phys_range() {
                format!("{}..{}", sig.minimum, sig.maximum)
            } else {
                "-".into()
            };
            if markdown {
                let (mname, mid, msender, mcycle) = if i == 0 {
                    (
                        m.name.as_str(),
                        format!("0x{}", m.id),
                        sender,
                        cycle.as_str(),
                    )
                } else {
                    ("", String::new(), "", "")
                };
                let _ = writeln!(
                    s,
                    "| {mname} | {mid} | {msender} | {mcycle} | {} | {}\\|{} {order} | {} | {}, {} | {range} | {} | {values} |",
                    sig.name,
                    sig.start_bit,
                    sig.size,
                    kind_text(sig.kind),
                    sig.factor,
                    sig.offset,
                    sig.unit
                );
            } else {
                let _ = writeln!(
                    s,
                    "  {:<26} {:>2}|{:<2} {order:<8} {:<8} x{} {:+} [{range}] {}{}",
                    sig.name,
                    sig.start_bit,
                    sig.size,
                    kind_text(sig.kind),
                    sig.factor,
                    sig.offset,
                    sig.unit,
                    if values.is_empty() {
                        String::new()
                    } else {
                        format!("  ({values})")
                    }
                );
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::protection::E2eSettings;
    use crate::dbc::FrameId;
    use serde_json::Map;
    use std::path::Path;

    fn json_number(v: Value) -> Json {
        match v {
            Value::Int(i) => i64::try_from(i)
                .map(Json::from)
                .or_else(|_| u64::try_from(i).map(Json::from))
                .unwrap_or_else(|_| json!(i as f64)),
            Value::Float(x) => serde_json::Number::from_f64(x).map_or(Json::Null, Json::Number),
        }
    }

    /// One candump line to its JSON tree: the reference the direct writer
    /// ([`write_decoded`]) is checked against, byte for byte.
    fn decode_line(db: &Database, line: &str, choices: bool) -> Json {
        let frame = match parse_line(line) {
            Ok(f) => f,
            Err(e) => {
                return json!({"t": null, "id": null, "message": null, "signals": {}, "error": e.to_string()});
            }
        };
        let mut obj = Map::new();
        obj.insert("t".into(), frame.t.map_or(Json::Null, |t| json!(t)));
        obj.insert("id".into(), json!(frame.id.raw));
        if frame.id.extended {
            obj.insert("extended".into(), json!(true));
        }
        let Some(msg) = db.message_by_id(frame.id) else {
            obj.insert("message".into(), Json::Null);
            obj.insert("signals".into(), json!({}));
            obj.insert(
                "error".into(),
                json!(format!("unknown frame ID {}", frame.id)),
            );
            return Json::Object(obj);
        };
        obj.insert("message".into(), json!(msg.name));
        let result = if frame.remote {
            Err("remote frame: no data".to_string())
        } else {
            msg.decode(&frame.data).map_err(|e| e.to_string())
        };
        match result {
            Ok(values) => {
                let mut sigs = Map::new();
                for (i, v) in values {
                    let s = &msg.signals[i];
                    let named = choices
                        .then(|| crate::dbc::codec::decode_raw(&frame.data, s))
                        .and_then(|raw| s.choice_name(raw as i64));
                    sigs.insert(
                        s.name.clone(),
                        named.map_or_else(|| json_number(v), |n| json!(n)),
                    );
                }
                obj.insert("signals".into(), Json::Object(sigs));
            }
            Err(e) => {
                obj.insert("signals".into(), json!({}));
                obj.insert("error".into(), json!(e));
            }
        }
        Json::Object(obj)
    }

    fn db() -> Database {
        Database::load_strict(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/tcu.dbc"))
            .expect("tcu.dbc")
    }

    #[test]
    fn every_line_gets_a_line() {
        let db = db();
        let input = "(1.5) vcan0 120#0000000000000000\nvcan0 7FF [1] 00\ngarbage\n  vcan0  110   [2]  00 00\n";
        let mut out = Vec::new();
        decode_stream(&db, input.as_bytes(), &mut out, false).expect("io");
        let lines: Vec<Json> = String::from_utf8(out)
            .expect("utf8")
            .lines()
            .map(|l| serde_json::from_str(l).expect("json"))
            .collect();
        assert_eq!(lines.len(), 4);
        assert_eq!(lines[0]["message"], "TCU_Status");
        assert_eq!(lines[0]["t"], 1.5);
        assert_eq!(lines[0]["signals"]["GearActual"], 0);
        assert!(
            lines[1]["error"]
                .as_str()
                .expect("error")
                .contains("unknown frame ID")
        );
        assert!(lines[2]["error"].is_string());
        assert!(
            lines[3]["error"]
                .as_str()
                .expect("error")
                .contains("2 bytes")
        );
    }

    /// Lines cut across the reader's buffer come out whole and in order.
    #[test]
    fn lines_across_read_chunks_are_whole() {
        let db = db();
        let input = b"(1.5) vcan0 120#0000000000000000\n\nvcan0 110#00\r\nvcan0 120#00\xff00\nlast"
            .to_vec();
        let mut whole = Vec::new();
        decode_stream(&db, input.as_slice(), &mut whole, false).expect("io");
        for capacity in [1, 3, 7, 16] {
            let mut cut = Vec::new();
            let reader = std::io::BufReader::with_capacity(capacity, input.as_slice());
            decode_stream(&db, reader, &mut cut, false).expect("io");
            assert_eq!(cut, whole, "capacity {capacity}");
        }
        assert_eq!(String::from_utf8(whole).expect("utf8").lines().count(), 5);
    }

    /// The direct writer gives [`decode_line`]'s bytes, for every kind of
    /// line: frames of every message with random payloads and lengths,
    /// unknown and extended IDs, remote frames, garbage; with and without
    /// value-table names.
    #[test]
    fn the_direct_writer_is_byte_for_byte_the_json_tree() {
        let db = db();
        let mut x = 0x2545_F491_u32;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        let mut scratch = DecodeScratch::default();
        let mut lines = vec![
            "garbage".to_string(),
            "(1.0) vcan0 7FF#R".to_string(),
            "(2.0) vcan0 1ABCDEF0#0102".to_string(),
            "vcan0 110#R".to_string(),
        ];
        for k in 0..2000 {
            let m = &db.messages[next() as usize % db.messages.len()];
            let len = if k % 7 == 0 {
                next() as usize % 9
            } else {
                m.size
            };
            let bytes: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            let data = format_cansend(FrameId::standard(0), &bytes, false)[4..].to_string();
            lines.push(format!(
                "({k}.{:06}) vcan0 {:03X}#{data}",
                next() % 1_000_000,
                m.id.raw
            ));
        }
        for line in &lines {
            for choices in [false, true] {
                let mut out = Vec::new();
                write_decoded(&db, line, choices, &mut scratch, &mut out);
                assert_eq!(
                    String::from_utf8(out).expect("utf8"),
                    decode_line(&db, line, choices).to_string(),
                    "{line}"
                );
            }
        }
    }

    /// Issue 14: invalid UTF-8 and blank lines each get an error line with
    /// their number, and the lines after them are still decoded.
    #[test]
    fn bad_bytes_and_blank_lines_do_not_end_the_stream() {
        let db = db();
        let mut input = b"vcan0 120#0000000000000000\n".to_vec();
        input.extend_from_slice(b"vcan0 120#00\xff\xfe00\r\n\n");
        input.extend_from_slice(b"vcan0 120#0000000000000000");
        let mut out = Vec::new();
        decode_stream(&db, input.as_slice(), &mut out, false).expect("io");
        let lines: Vec<Json> = String::from_utf8(out)
            .expect("utf8")
            .lines()
            .map(|l| serde_json::from_str(l).expect("json"))
            .collect();
        assert_eq!(lines.len(), 4, "{lines:?}");
        assert_eq!(lines[1]["error"], "line 2: invalid UTF-8 at byte 12");
        assert_eq!(lines[2]["error"], "line 3: empty line");
        assert_eq!(lines[0]["message"], "TCU_Status");
        assert_eq!(lines[3]["message"], "TCU_Status");
    }

    #[test]
    fn encode_accepts_names_and_checks_range() {
        let db = db();
        let m = db.message_by_name("DRV_Controls").expect("message");
        assert_eq!(
            encode_args(
                m,
                &["SelectorRequest=D".into(), "BrakePressed=1".into()],
                true,
                None
            )
            .expect("ok"),
            "200#0000230000000000"
        );
        // With its protection (P11, Data ID 0x1200): counter 3 written, and a
        // CRC that verifies.
        let idx = db
            .messages
            .iter()
            .position(|x| x.name == "DRV_Controls")
            .expect("idx");
        let p = Protection::of(&db, idx, &E2eSettings::default())
            .expect("layout")
            .expect("protected");
        let line = encode_args(
            m,
            &["SelectorRequest=D".into(), "Counter=3".into()],
            true,
            Some(&p),
        )
        .expect("ok");
        let bytes: Vec<u8> = (0..8)
            .map(|i| u8::from_str_radix(&line[4 + 2 * i..6 + 2 * i], 16).expect("hex"))
            .collect();
        assert_eq!(bytes[1], 3);
        assert_eq!(p.verify(&bytes), Ok(3));
        assert!(encode_args(m, &["SelectorRequest=Q".into()], true, None).is_err());
        assert!(
            encode_args(m, &["SelectorRequest=5".into()], true, None).is_err(),
            "physical range"
        );
        let line = encode_args(
            db.message_by_name("TCU_Status").expect("m"),
            &["GearActual=G3".into()],
            true,
            None,
        )
        .expect("ok");
        let back = decode_line(&db, &line, true);
        assert_eq!(back["signals"]["GearActual"], "G3");
    }
}
