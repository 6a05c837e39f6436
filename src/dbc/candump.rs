//! candump text formats, parsed and printed. Pure.
//!
//! Accepted input lines:
//! - log form (`candump -L`): `(1700000000.123456) vcan0 123#DEADBEEF`,
//!   CAN FD `123##1DEADBEEF` (flags nibble after `##`), remote `123#R`;
//! - default form: `  vcan0  123   [4]  DE AD BE EF`, optionally preceded by a
//!   `(timestamp)` (`candump -t a`), CAN FD lengths as `[12]`;
//! - bare cansend form: `123#DEADBEEF`.
//!
//! IDs of 3 hex digits are standard, 8 are extended (as cansend/candump write them).

use std::fmt::Write as _;

use super::database::FrameId;

/// A frame read from a candump line.
#[derive(Clone, Debug, PartialEq)]
pub struct DumpFrame {
    /// Timestamp in seconds, when the line has one.
    pub t: Option<f64>,
    pub interface: Option<String>,
    pub id: FrameId,
    pub data: Vec<u8>,
    pub fd: bool,
    pub remote: bool,
}

/// Why a line is not a frame.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("not a candump frame: {0}")]
pub struct ParseError(pub String);

fn err(msg: impl Into<String>) -> ParseError {
    ParseError(msg.into())
}

fn parse_id(text: &str) -> Result<FrameId, ParseError> {
    let raw = u32::from_str_radix(text, 16).map_err(|_| err(format!("bad CAN ID {text:?}")))?;
    if text.len() <= 3 {
        // As candump and cansend: three hex digits are a standard ID.
        if raw > 0x7FF {
            return Err(err(format!("standard CAN ID {text} exceeds 11 bits")));
        }
        Ok(FrameId::standard(raw as u16))
    } else if raw > 0x1FFF_FFFF {
        Err(err(format!("CAN ID {text} exceeds 29 bits")))
    } else {
        Ok(FrameId::extended(raw))
    }
}

/// Hex digits (dots between them allowed, as cansend takes) to bytes: the
/// common case straight from the bytes; anything odd goes to
/// [`parse_hex_checked`] for its exact error.
fn parse_hex(text: &str) -> Result<Vec<u8>, ParseError> {
    let nibble = |b: u8| match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    };
    let mut out = Vec::with_capacity(text.len() / 2);
    let mut high = None;
    for &b in text.as_bytes() {
        if b == b'.' {
            continue;
        }
        let Some(n) = nibble(b) else {
            return parse_hex_checked(text);
        };
        match high.take() {
            None => high = Some(n),
            Some(h) => out.push((h << 4) | n),
        }
    }
    if high.is_some() {
        return parse_hex_checked(text);
    }
    Ok(out)
}

fn parse_hex_checked(text: &str) -> Result<Vec<u8>, ParseError> {
    let clean: String = text.chars().filter(|c| *c != '.').collect();
    // Found by fuzzing (fuzz/fuzz_targets/candump.rs): a multi-byte
    // character cut in two by the pairs below panicked.
    if let Some(c) = clean.chars().find(|c| !c.is_ascii_hexdigit()) {
        return Err(err(format!("{c:?} is not a hex digit in {text:?}")));
    }
    if !clean.len().is_multiple_of(2) {
        return Err(err(format!("odd number of hex digits in {text:?}")));
    }
    (0..clean.len())
        .step_by(2)
        .map(|i| {
            u8::from_str_radix(&clean[i..i + 2], 16)
                .map_err(|_| err(format!("bad hex byte {:?}", &clean[i..i + 2])))
        })
        .collect()
}

/// Parses `ID#DATA`, `ID##FDATA` or `ID#R`.
pub fn parse_cansend(text: &str) -> Result<(FrameId, Vec<u8>, bool, bool), ParseError> {
    let (id_text, rest) = text
        .split_once('#')
        .ok_or_else(|| err(format!("no '#' in {text:?}")))?;
    let id = parse_id(id_text)?;
    if let Some(fd_rest) = rest.strip_prefix('#') {
        let data = fd_rest.get(1..).unwrap_or("");
        if fd_rest.is_empty() || !fd_rest.as_bytes()[0].is_ascii_hexdigit() {
            return Err(err("CAN FD frame needs a flags digit after '##'"));
        }
        let bytes = parse_hex(data)?;
        if bytes.len() > 64 {
            return Err(err("CAN FD payload longer than 64 bytes"));
        }
        return Ok((id, bytes, true, false));
    }
    if rest.starts_with('R') || rest.starts_with('r') {
        return Ok((id, Vec::new(), false, true));
    }
    let bytes = parse_hex(rest)?;
    if bytes.len() > 8 {
        return Err(err(
            "classic CAN payload longer than 8 bytes (use ## for CAN FD)",
        ));
    }
    Ok((id, bytes, false, false))
}

/// The log form (`IFACE ID#DATA`) and bare cansend text, without collecting
/// the words; `None` for the default form.
fn parse_short(t: Option<f64>, rest: &str) -> Option<Result<DumpFrame, ParseError>> {
    let mut it = rest.split_whitespace();
    let (interface, frame) = match (it.next(), it.next()) {
        (Some(frame), None) => (None, frame),
        (Some(iface), Some(frame)) if frame.contains('#') => (Some(iface.to_string()), frame),
        _ => return None,
    };
    Some(
        parse_cansend(frame).map(|(id, data, fd, remote)| DumpFrame {
            t,
            interface,
            id,
            data,
            fd,
            remote,
        }),
    )
}

/// Parses one candump line (either form).
pub fn parse_line(line: &str) -> Result<DumpFrame, ParseError> {
    let mut rest = line.trim();
    let mut t = None;
    if let Some(after) = rest.strip_prefix('(') {
        let (ts, tail) = after
            .split_once(')')
            .ok_or_else(|| err("unclosed timestamp"))?;
        t = Some(
            ts.trim()
                .parse::<f64>()
                .map_err(|_| err(format!("bad timestamp {ts:?}")))?,
        );
        rest = tail.trim_start();
    }
    if let Some(quick) = parse_short(t, rest) {
        return quick;
    }
    let words: Vec<&str> = rest.split_whitespace().collect();
    match words.as_slice() {
        [] => Err(err("empty line")),
        [frame] => {
            let (id, data, fd, remote) = parse_cansend(frame)?;
            Ok(DumpFrame {
                t,
                interface: None,
                id,
                data,
                fd,
                remote,
            })
        }
        [iface, frame, ..] if frame.contains('#') => {
            let (id, data, fd, remote) = parse_cansend(frame)?;
            Ok(DumpFrame {
                t,
                interface: Some((*iface).to_string()),
                id,
                data,
                fd,
                remote,
            })
        }
        [iface, id_text, len_text, bytes @ ..] => {
            let id = parse_id(id_text)?;
            let len: usize = len_text
                .strip_prefix('[')
                .and_then(|s| s.strip_suffix(']'))
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| err(format!("bad length field {len_text:?}")))?;
            if bytes.first().is_some_and(|w| *w == "remote") {
                return Ok(DumpFrame {
                    t,
                    interface: Some((*iface).to_string()),
                    id,
                    data: Vec::new(),
                    fd: false,
                    remote: true,
                });
            }
            let data: Vec<u8> = bytes
                .iter()
                .take_while(|w| w.len() == 2 && w.bytes().all(|b| b.is_ascii_hexdigit()))
                .map(|w| u8::from_str_radix(w, 16).map_err(|_| err("bad byte")))
                .collect::<Result<_, _>>()?;
            if data.len() != len {
                return Err(err(format!(
                    "length field says {len} bytes, line has {}",
                    data.len()
                )));
            }
            if len > 64 {
                return Err(err("payload longer than 64 bytes"));
            }
            Ok(DumpFrame {
                t,
                interface: Some((*iface).to_string()),
                id,
                fd: len > 8 || len_text.len() == 4,
                data,
                remote: false,
            })
        }
        _ => Err(err(format!("unrecognised line {line:?}"))),
    }
}

/// Formats a frame in cansend syntax (`123#DEADBEEF`, `123##0...` for CAN FD).
#[must_use]
pub fn format_cansend(id: FrameId, data: &[u8], fd: bool) -> String {
    let hex = data
        .iter()
        .fold(String::with_capacity(2 * data.len()), |mut s, b| {
            let _ = write!(s, "{b:02X}");
            s
        });
    if fd {
        format!("{id}##0{hex}")
    } else {
        format!("{id}#{hex}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_form() {
        let f = parse_line("(1.000000) vcan0 123#DEADBEEF").expect("parses");
        assert_eq!(f.t, Some(1.0));
        assert_eq!(f.interface.as_deref(), Some("vcan0"));
        assert_eq!(f.id, FrameId::standard(0x123));
        assert_eq!(f.data, vec![0xDE, 0xAD, 0xBE, 0xEF]);
        assert!(!f.fd);
    }

    #[test]
    fn three_digits_are_a_standard_id() {
        let e = parse_line("800#00").expect_err("not 11 bits");
        assert!(e.to_string().contains("exceeds 11 bits"), "{e}");
        assert_eq!(
            parse_line("7FF#00").expect("ok").id,
            FrameId::standard(0x7FF)
        );
        assert_eq!(
            parse_line("00000800#00").expect("ok").id,
            FrameId::extended(0x800)
        );
    }

    #[test]
    fn default_form_and_extended() {
        let f = parse_line("  vcan0  18FEF100   [4]  DE AD BE EF").expect("parses");
        assert_eq!(f.id, FrameId::extended(0x18FE_F100));
        assert_eq!(f.data.len(), 4);
        let g = parse_line(
            " (1700000000.250000)  vcan0  0A0  [12]  00 01 02 03 04 05 06 07 08 09 0A 0B",
        )
        .expect("parses");
        assert!(g.fd);
        assert_eq!(g.t, Some(1_700_000_000.25));
        assert_eq!(g.data.len(), 12);
    }

    #[test]
    fn fd_and_remote() {
        let f = parse_line("(2.5) vcan0 0C8##1112233").expect("parses");
        assert!(f.fd);
        assert_eq!(f.data, vec![0x11, 0x22, 0x33]);
        let r = parse_line("123#R").expect("parses");
        assert!(r.remote);
        assert!(
            parse_line("  vcan0  123   [2]  remote request")
                .expect("parses")
                .remote
        );
    }

    #[test]
    fn bad_lines_are_errors_not_panics() {
        for bad in [
            "",
            "(1.0",
            "(x) vcan0 123#00",
            "vcan0 XYZ#00",
            "123#0",
            "123#001122334455667788",
            "vcan0 123 [3] 00 11",
            "123##",
            "vcan0 123 [x] 00",
            "FFFFFFFFF#00",
            // fuzz/artifacts/candump: a two-byte character across a byte pair.
            "140#0500\u{4}\u{3d1}.\u{5}\u{5}\u{5}",
            "140#0\u{3d1}0",
        ] {
            assert!(parse_line(bad).is_err(), "{bad:?} should be rejected");
        }
    }

    #[test]
    fn cansend_roundtrip() {
        let id = FrameId::extended(0x0CF0_0400);
        let s = format_cansend(id, &[1, 2, 3], false);
        assert_eq!(s, "0CF00400#010203");
        let (id2, d, fd, _) = parse_cansend(&s).expect("parses");
        assert_eq!((id2, d, fd), (id, vec![1, 2, 3], false));
    }
}
