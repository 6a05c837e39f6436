//! The resolved database: messages and signals with everything the codec and
//! the daemon need (attributes, comments, value tables, multiplexing) looked
//! up once at load time. Built on the `can-dbc` syntax tree.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use can_dbc::{
    AttributeDefinition, AttributeValue, AttributeValueType, ByteOrder as AstByteOrder, Dbc,
    MessageId, MultiplexIndicator, NumericValue, SignalExtendedValueType, ValueType,
};

use super::bits::{ByteOrder, bit_positions};
use super::error::LoadError;

/// A CAN arbitration ID with its format. `raw` never carries DBC's bit 31.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct FrameId {
    pub raw: u32,
    pub extended: bool,
}

impl FrameId {
    #[must_use]
    pub const fn standard(raw: u16) -> Self {
        Self {
            raw: raw as u32,
            extended: false,
        }
    }

    #[must_use]
    pub const fn extended(raw: u32) -> Self {
        Self {
            raw: raw & 0x1FFF_FFFF,
            extended: true,
        }
    }

    fn from_ast(id: MessageId) -> Self {
        match id {
            MessageId::Standard(v) => Self::standard(v),
            // `MessageId::Extended` holds the 29-bit value; `raw()` would add bit 31.
            MessageId::Extended(v) => Self::extended(v),
        }
    }
}

impl fmt::Display for FrameId {
    /// candump/cansend spelling: 3 hex digits for standard IDs, 8 for extended.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.extended {
            write!(f, "{:08X}", self.raw)
        } else {
            write!(f, "{:03X}", self.raw)
        }
    }
}

/// How the raw bits are interpreted.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum SignalKind {
    Integer {
        signed: bool,
    },
    /// `SIG_VALTYPE_ ... : 1`
    Float32,
    /// `SIG_VALTYPE_ ... : 2`
    Float64,
}

/// The condition under which a multiplexed signal is present.
#[derive(Clone, Debug, PartialEq)]
pub struct MuxCondition {
    /// Index (within the message) of the multiplexor signal.
    pub multiplexor: usize,
    /// Inclusive ranges of the multiplexor's raw value.
    pub ranges: Vec<(i64, i64)>,
}

impl MuxCondition {
    #[must_use]
    pub fn selects(&self, raw: i64) -> bool {
        self.ranges.iter().any(|&(lo, hi)| lo <= raw && raw <= hi)
    }
}

/// One signal, resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct Signal {
    pub name: String,
    /// DBC start bit (LSB for Intel, MSB for Motorola).
    pub start_bit: u16,
    /// Length in bits, 1..=64.
    pub size: u16,
    pub byte_order: ByteOrder,
    pub kind: SignalKind,
    pub factor: f64,
    pub offset: f64,
    /// `Some((factor, offset))` when both are integers: the codec then works in
    /// exact integer arithmetic (64-bit signals keep every bit).
    pub(crate) int_scaling: Option<(i128, i128)>,
    /// Physical minimum and maximum from the DBC (`[0|0]` means "not given").
    pub minimum: f64,
    pub maximum: f64,
    pub unit: String,
    /// Value table (`VAL_`), raw value -> name.
    pub choices: Vec<(i64, String)>,
    /// `GenSigStartValue` (a raw value), if the DBC defines it.
    pub start_value_raw: Option<f64>,
    pub comment: Option<String>,
    pub receivers: Vec<String>,
    /// This signal selects other signals.
    pub is_multiplexor: bool,
    /// Present only when its multiplexor selects it.
    pub mux: Option<MuxCondition>,
    /// 1-based line of the `SG_` in the file (0 if not found).
    pub line: usize,
}

impl Signal {
    /// Raw integer range that fits the signal's bits (for float kinds, the bit range).
    #[must_use]
    pub fn raw_range(&self) -> (i128, i128) {
        let bits = u32::from(self.size);
        match self.kind {
            SignalKind::Integer { signed: true } => {
                (-(1i128 << (bits - 1)), (1i128 << (bits - 1)) - 1)
            }
            _ => (0, (1i128 << bits) - 1),
        }
    }

    /// `(factor, offset)` when both are integers (exact integer scaling).
    #[must_use]
    pub fn int_scaling_public(&self) -> Option<(i128, i128)> {
        self.int_scaling
    }

    /// `GenSigStartValue` as raw bits, clamped to what the signal can hold.
    #[must_use]
    pub fn start_raw(&self) -> Option<u64> {
        let (lo, hi) = self.raw_range();
        self.start_value_raw
            .map(|v| (v.round() as i128).clamp(lo, hi) as u64)
    }

    /// Whether the DBC gives a physical range (`[0|0]` means none).
    #[must_use]
    pub fn has_phys_range(&self) -> bool {
        !(self.minimum == 0.0 && self.maximum == 0.0)
    }

    /// Name of a raw value in the signal's value table.
    #[must_use]
    pub fn choice_name(&self, raw: i64) -> Option<&str> {
        self.choices
            .iter()
            .find(|(v, _)| *v == raw)
            .map(|(_, n)| n.as_str())
    }

    /// Raw value of a value-table name.
    #[must_use]
    pub fn choice_value(&self, name: &str) -> Option<i64> {
        self.choices
            .iter()
            .find(|(_, n)| n == name)
            .map(|(v, _)| *v)
    }
}

/// One message (frame), resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    pub name: String,
    pub id: FrameId,
    /// Payload length in bytes (DLC as a length, up to 64 for CAN FD).
    pub size: usize,
    pub transmitter: Option<String>,
    pub signals: Vec<Signal>,
    /// `GenMsgCycleTime` in ms (message value or the attribute's default); 0 is `None`.
    pub cycle_time_ms: Option<u32>,
    /// `GenMsgSendType` as its enum name.
    pub send_type: Option<String>,
    pub comment: Option<String>,
    /// CAN FD frame (`VFrameFormat` ends in `_FD`, or more than 8 bytes).
    pub fd: bool,
    /// 1-based line of the `BO_` in the file (0 if not found).
    pub line: usize,
    /// What makes this message unusable, with the line: a signal outside the
    /// payload. Lenient loading keeps such a message (and the codec refuses
    /// it); strict loading fails on the first.
    pub problems: Vec<(usize, String)>,
    /// Numeric message attributes set explicitly with `BA_ ... BO_` (defaults
    /// are not copied here), e.g. `E2EDataID`.
    pub attributes: Vec<(String, f64)>,
    /// String message attributes set explicitly, e.g. `E2EProfile`.
    pub text_attributes: Vec<(String, String)>,
    /// Doubtful but decodable (overlapping signals, a multiplexor not marked
    /// `M`): strict loading fails on these too.
    pub warnings: Vec<(usize, String)>,
}

impl Message {
    /// Index of a signal by name.
    #[must_use]
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.name == name)
    }

    /// A string attribute set on this message (not the default).
    #[must_use]
    pub fn text_attribute(&self, name: &str) -> Option<&str> {
        self.text_attributes
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// A numeric attribute set on this message (not the default).
    #[must_use]
    pub fn attribute(&self, name: &str) -> Option<f64> {
        self.attributes
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
    }

    #[must_use]
    pub fn signal(&self, name: &str) -> Option<&Signal> {
        self.signals.iter().find(|s| s.name == name)
    }
}

/// A loaded DBC file.
#[derive(Clone, Debug)]
pub struct Database {
    pub path: PathBuf,
    pub nodes: Vec<String>,
    pub messages: Vec<Message>,
    by_id: HashMap<FrameId, usize>,
    /// Problems of the file as a whole (no message at all), `(line, text)`.
    pub warnings: Vec<(usize, String)>,
}

impl Database {
    /// Reads and resolves a DBC file. UTF-8 is tried first, then Windows-1252
    /// (common in files from Vector tools).
    pub fn load(path: &Path) -> Result<Self, LoadError> {
        let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let text = match String::from_utf8(bytes) {
            Ok(t) => t,
            Err(e) => match can_dbc::decode_cp1252(e.as_bytes()) {
                Some(t) => t.into_owned(),
                None => {
                    return Err(LoadError::Invalid {
                        path: path.to_path_buf(),
                        line: None,
                        message: "file is neither UTF-8 nor Windows-1252 text".into(),
                    });
                }
            },
        };
        Self::parse(path, &text)
    }

    /// Resolves DBC text; `path` is only used in error messages. Lenient:
    /// a message with a signal outside its payload or overlapping signals is
    /// kept but unusable (see [`Message::problems`]), as cantools' non-strict mode.
    pub fn parse(path: &Path, text: &str) -> Result<Self, LoadError> {
        // A UTF-8 byte-order mark (some editors write one) is not DBC text.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let dbc = parse_ast(path, text)?;
        let lines = LineIndex::new(text);
        resolve(path, &dbc, &lines)
    }

    /// As [`Database::parse`], but any message problem is a load error.
    pub fn parse_strict(path: &Path, text: &str) -> Result<Self, LoadError> {
        Self::parse(path, text)?.into_strict()
    }

    /// As [`Database::load`], but any message problem is a load error.
    pub fn load_strict(path: &Path) -> Result<Self, LoadError> {
        Self::load(path)?.into_strict()
    }

    fn into_strict(self) -> Result<Self, LoadError> {
        if let Some((line, problem)) = self.warnings.first().or_else(|| {
            self.messages
                .iter()
                .find_map(|m| m.problems.first().or(m.warnings.first()))
        }) {
            return Err(LoadError::Invalid {
                path: self.path.clone(),
                line: (*line > 0).then_some(*line),
                message: problem.clone(),
            });
        }
        Ok(self)
    }

    /// Every message problem and warning, as `(line, text)`.
    pub fn diagnostics(&self) -> impl Iterator<Item = (usize, &str)> {
        self.warnings
            .iter()
            .map(|(l, p)| (*l, p.as_str()))
            .chain(self.messages.iter().flat_map(|m| {
                m.problems
                    .iter()
                    .chain(&m.warnings)
                    .map(|(l, p)| (*l, p.as_str()))
            }))
    }

    /// Adds a message of another database (a skin's bench messages beside
    /// a production DBC). Refused, returning the message, when its ID or
    /// name is taken.
    pub fn add_message(&mut self, m: Message) -> Result<(), Box<Message>> {
        if self.by_id.contains_key(&m.id) || self.messages.iter().any(|x| x.name == m.name) {
            return Err(Box::new(m));
        }
        self.by_id.insert(m.id, self.messages.len());
        self.messages.push(m);
        Ok(())
    }

    #[must_use]
    pub fn message_by_id(&self, id: FrameId) -> Option<&Message> {
        self.by_id.get(&id).map(|&i| &self.messages[i])
    }

    /// The index in `messages` of the message with this ID.
    #[must_use]
    pub fn message_index(&self, id: FrameId) -> Option<usize> {
        self.by_id.get(&id).copied()
    }

    #[must_use]
    pub fn message_by_name(&self, name: &str) -> Option<&Message> {
        self.messages.iter().find(|m| m.name == name)
    }

    /// Messages transmitted by `node`.
    pub fn transmitted_by<'a>(&'a self, node: &'a str) -> impl Iterator<Item = &'a Message> + 'a {
        self.messages
            .iter()
            .filter(move |m| m.transmitter.as_deref() == Some(node))
    }
}

fn parse_ast(path: &Path, text: &str) -> Result<Dbc, LoadError> {
    // can-dbc's grammar wants a trailing newline after the last statement.
    let owned;
    let text = if text.ends_with('\n') {
        text
    } else {
        owned = format!("{text}\n");
        &owned
    };
    Dbc::try_from(text).map_err(|e| match e {
        can_dbc::DbcError::Pest(pe) => {
            let (line, column) = match pe.line_col {
                pest::error::LineColLocation::Pos(p) | pest::error::LineColLocation::Span(p, _) => {
                    p
                }
            };
            let message = match &pe.variant {
                pest::error::ErrorVariant::ParsingError { positives, .. }
                    if !positives.is_empty() =>
                {
                    format!(
                        "unexpected text {:?}, expected {}",
                        text.lines()
                            .nth(line.saturating_sub(1))
                            .map(|l| l
                                .chars()
                                .skip(column.saturating_sub(1))
                                .take(24)
                                .collect::<String>())
                            .unwrap_or_default(),
                        positives
                            .iter()
                            .map(|r| format!("{r:?}"))
                            .collect::<Vec<_>>()
                            .join(" or ")
                    )
                }
                v => v.message().into_owned(),
            };
            LoadError::Syntax {
                path: path.to_path_buf(),
                line,
                column,
                message,
            }
        }
        other => {
            // No position from the parser: find the offending token in the text.
            let msg = other.to_string();
            let line = quoted_token(&msg).and_then(|tok| {
                text.lines()
                    .position(|l| l.contains(tok.as_str()))
                    .map(|i| i + 1)
            });
            LoadError::Invalid {
                path: path.to_path_buf(),
                line,
                message: msg,
            }
        }
    })
}

/// The `'...'` part of a can-dbc error message, if any.
fn quoted_token(msg: &str) -> Option<String> {
    let start = msg.find('\'')? + 1;
    let len = msg[start..].find('\'')?;
    Some(msg[start..start + len].to_string())
}

/// Where each `BO_` and `SG_` is in the text, for error messages. can-dbc
/// keeps messages and signals in file order, so the n-th `BO_` line is the
/// n-th message; the ID as written is kept (can-dbc truncates IDs that are
/// neither 11-bit nor flagged extended).
struct LineIndex {
    /// (line, ID as written, signal lines in order)
    messages: Vec<(usize, u64, Vec<usize>)>,
}

impl LineIndex {
    fn new(text: &str) -> Self {
        let mut messages: Vec<(usize, u64, Vec<usize>)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let mut words = line.split_whitespace();
            match words.next() {
                Some("BO_") => {
                    let id = words
                        .next()
                        .and_then(|w| w.parse::<u64>().ok())
                        .unwrap_or(u64::MAX);
                    messages.push((i + 1, id, Vec::new()));
                }
                Some("SG_") => {
                    if let Some(m) = messages.last_mut() {
                        m.2.push(i + 1);
                    }
                }
                _ => {}
            }
        }
        Self { messages }
    }

    /// Line and written ID of the `index`-th message, if the text lines up.
    fn message(&self, index: usize, count: usize) -> (usize, Option<u64>) {
        if self.messages.len() != count {
            return (0, None);
        }
        self.messages
            .get(index)
            .map_or((0, None), |m| (m.0, Some(m.1)))
    }

    fn signal(&self, index: usize, count: usize, signal: usize) -> usize {
        if self.messages.len() != count {
            return 0;
        }
        self.messages
            .get(index)
            .and_then(|m| m.2.get(signal))
            .copied()
            .unwrap_or(0)
    }
}

fn numeric(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

fn attr_number(v: &AttributeValue) -> Option<f64> {
    match v {
        AttributeValue::Uint(u) => Some(*u as f64),
        AttributeValue::Int(i) => Some(*i as f64),
        AttributeValue::Double(d) => Some(*d),
        AttributeValue::String(s) => s.trim().parse().ok(),
    }
}

/// An enum attribute's value as its name (values may be given as an index).
fn attr_enum_name(dbc: &Dbc, attr: &str, v: &AttributeValue) -> Option<String> {
    let names = dbc.attribute_definitions.iter().find_map(|d| match d {
        AttributeDefinition::Message(n, AttributeValueType::Enum(names))
        | AttributeDefinition::Plain(n, AttributeValueType::Enum(names))
            if n == attr =>
        {
            Some(names)
        }
        _ => None,
    });
    match v {
        AttributeValue::String(s) => Some(s.clone()),
        other => {
            let idx = attr_number(other)? as usize;
            names.and_then(|n| n.get(idx).cloned())
        }
    }
}

fn integral(x: f64) -> Option<i128> {
    (x.is_finite() && x.fract() == 0.0 && x.abs() < 9.0e15).then_some(x as i128)
}

#[allow(clippy::too_many_lines)] // one pass over the messages; split pieces would share all locals
fn resolve(path: &Path, dbc: &Dbc, lines: &LineIndex) -> Result<Database, LoadError> {
    let invalid = |line: usize, message: String| LoadError::Invalid {
        path: path.to_path_buf(),
        line: (line > 0).then_some(line),
        message,
    };
    let mut messages = Vec::with_capacity(dbc.messages.len());
    let mut by_id = HashMap::new();
    let count = dbc.messages.len();
    for (index, m) in dbc.messages.iter().enumerate() {
        // Vector's pseudo-message that holds signals not yet mapped to a frame.
        if m.name == "VECTOR__INDEPENDENT_SIG_MSG" {
            continue;
        }
        let id = FrameId::from_ast(m.id);
        let (mline, written) = lines.message(index, count);
        let written_ok = written.is_none_or(|w| w == u64::from(m.id.raw()));
        if !written_ok || (!id.extended && id.raw > 0x7FF) {
            let w = written.unwrap_or(u64::from(id.raw));
            return Err(invalid(
                mline,
                format!(
                    "message {}: ID {w} (0x{w:X}) is neither an 11-bit standard ID nor a 29-bit extended ID with bit 31 set",
                    m.name
                ),
            ));
        }
        let size = usize::try_from(m.size).unwrap_or(usize::MAX);
        if size > 64 {
            return Err(invalid(
                mline,
                format!("message {}: length {} exceeds 64 bytes", m.name, m.size),
            ));
        }
        if let Some(prev) = by_id.insert(id, messages.len()) {
            let prev: &Message = &messages[prev];
            return Err(invalid(
                mline,
                format!(
                    "message {}: ID {id} is already used by {} (line {})",
                    m.name, prev.name, prev.line
                ),
            ));
        }
        let mut signals = Vec::with_capacity(m.signals.len());
        let mut problems = Vec::new();
        for (si, s) in m.signals.iter().enumerate() {
            let line = lines.signal(index, count, si);
            let sig = resolve_signal(dbc, m, s, line).map_err(|e| invalid(e.0, e.1))?;
            let bits = bit_positions(sig.byte_order, sig.start_bit, sig.size);
            if let Some(&bad) = bits.iter().find(|&&b| usize::from(b) >= size * 8) {
                problems.push((
                    line,
                    format!(
                        "signal {}.{}: bit {bad} lies outside the {size}-byte message (start bit {}, length {})",
                        m.name, s.name, s.start_bit, s.size
                    ),
                ));
            }
            signals.push(sig);
        }
        let mut warnings =
            resolve_multiplexing(dbc, m, &mut signals).map_err(|e| invalid(e.0, e.1))?;
        // Two signals of one name: decoding by name would keep one.
        for (si, s) in m.signals.iter().enumerate() {
            if let Some(first) = m.signals[..si].iter().position(|o| o.name == s.name) {
                warnings.push((
                    lines.signal(index, count, si),
                    format!(
                        "signal {}.{} is defined twice (also line {}): one of them would be lost in decoding",
                        m.name,
                        s.name,
                        lines.signal(index, count, first)
                    ),
                ));
            }
        }
        // A classic frame carries 0..8 bytes, a CAN FD frame one of its
        // lengths; a J1939 parameter group goes by its transport protocol.
        let fd_lengths = [12, 16, 20, 24, 32, 48, 64];
        let j1939 = frame_format_of(dbc, m.id).is_some_and(|f| f == "J1939PG");
        if size > 8 && !j1939 && !fd_lengths.contains(&size) {
            warnings.push((
                mline,
                format!(
                    "message {}: length {size} is neither a classic CAN length (0..8) nor a CAN FD one (12, 16, 20, 24, 32, 48, 64)",
                    m.name
                ),
            ));
        }
        if problems.is_empty() {
            warnings.extend(overlaps(&m.name, &signals));
        }
        // Names longer than 32 characters live in attributes (Vector's convention).
        for s in &mut signals {
            if let Some(AttributeValue::String(long)) =
                dbc.signal_attribute(m.id, &s.name, "SystemSignalLongSymbol")
                && !long.is_empty()
            {
                s.name.clone_from(long);
            }
        }
        let name = match dbc.message_attribute(m.id, "SystemMessageLongSymbol") {
            Some(AttributeValue::String(long)) if !long.is_empty() => long.clone(),
            _ => m.name.clone(),
        };
        let cycle_time_ms = dbc
            .resolved_message_attribute(m.id, "GenMsgCycleTime")
            .and_then(attr_number)
            .filter(|&t| t > 0.0)
            .map(|t| t as u32);
        let send_type = dbc
            .resolved_message_attribute(m.id, "GenMsgSendType")
            .and_then(|v| attr_enum_name(dbc, "GenMsgSendType", v));
        let frame_format = dbc
            .resolved_message_attribute(m.id, "VFrameFormat")
            .and_then(|v| attr_enum_name(dbc, "VFrameFormat", v));
        // A J1939 parameter group longer than 8 bytes travels by the
        // transport protocol in classic frames, not as one CAN FD frame.
        let fd = frame_format.map_or(size > 8, |f| {
            f.ends_with("_FD") || (size > 8 && f != "J1939PG")
        });
        messages.push(Message {
            name,
            id,
            size,
            transmitter: m.transmitter.clone(),
            signals,
            cycle_time_ms,
            send_type,
            comment: dbc.message_comment(m.id).map(str::to_string),
            fd,
            line: mline,
            problems,
            warnings,
            attributes: dbc
                .attribute_values_message
                .iter()
                .filter(|a| a.message_id == m.id)
                .filter_map(|a| attr_number(&a.value).map(|v| (a.name.clone(), v)))
                .collect(),
            text_attributes: dbc
                .attribute_values_message
                .iter()
                .filter(|a| a.message_id == m.id)
                .filter_map(|a| match &a.value {
                    AttributeValue::String(t) => Some((a.name.clone(), t.clone())),
                    _ => None,
                })
                .collect(),
        });
    }
    let mut warnings = Vec::new();
    if messages.is_empty() {
        warnings.push((0, "the file defines no message (BO_)".to_string()));
    }
    // A second message of one name: lookups by name would find the first.
    for (k, m) in messages.iter().enumerate() {
        if let Some(first) = messages[..k].iter().find(|o| o.name == m.name) {
            warnings.push((
                m.line,
                format!(
                    "message name {} is used twice (also line {}): lookups by name find only the first",
                    m.name, first.line
                ),
            ));
        }
    }
    Ok(Database {
        path: path.to_path_buf(),
        nodes: dbc.nodes.iter().map(|n| n.0.clone()).collect(),
        messages,
        by_id,
        warnings,
    })
}

/// The `VFrameFormat` of message `id`, by name.
fn frame_format_of(dbc: &Dbc, id: can_dbc::MessageId) -> Option<String> {
    dbc.resolved_message_attribute(id, "VFrameFormat")
        .and_then(|v| attr_enum_name(dbc, "VFrameFormat", v))
}

fn resolve_signal(
    dbc: &Dbc,
    m: &can_dbc::Message,
    s: &can_dbc::Signal,
    line: usize,
) -> Result<Signal, (usize, String)> {
    let err = |msg: String| (line, format!("signal {}.{}: {msg}", m.name, s.name));
    if s.size == 0 || s.size > 64 {
        return Err(err(format!("length {} bits is not in 1..=64", s.size)));
    }
    let kind = match dbc.extended_value_type_for_signal(m.id, &s.name) {
        Some(SignalExtendedValueType::IEEEfloat32Bit) => SignalKind::Float32,
        Some(SignalExtendedValueType::IEEEdouble64bit) => SignalKind::Float64,
        _ => SignalKind::Integer {
            signed: s.value_type == ValueType::Signed,
        },
    };
    let required = match kind {
        SignalKind::Float32 => Some(32),
        SignalKind::Float64 => Some(64),
        SignalKind::Integer { .. } => None,
    };
    if let Some(bits) = required
        && s.size != bits
    {
        return Err(err(format!(
            "SIG_VALTYPE_ says a {bits}-bit float but the signal has {} bits",
            s.size
        )));
    }
    let byte_order = match s.byte_order {
        AstByteOrder::LittleEndian => ByteOrder::LittleEndian,
        AstByteOrder::BigEndian => ByteOrder::BigEndian,
    };
    let start_bit = u16::try_from(s.start_bit).map_err(|_| err("start bit too large".into()))?;
    let size = s.size as u16;
    if !s.factor.is_finite() || !s.offset.is_finite() {
        return Err(err("factor and offset must be finite numbers".into()));
    }
    let int_scaling = match (kind, integral(s.factor), integral(s.offset)) {
        (SignalKind::Integer { .. }, Some(f), Some(o)) if f != 0 => Some((f, o)),
        _ => None,
    };
    let choices = dbc
        .value_descriptions_for_signal(m.id, &s.name)
        .map(|v| v.iter().map(|d| (d.id, d.description.clone())).collect())
        .unwrap_or_default();
    let start_value_raw = dbc
        .signal_attribute(m.id, &s.name, "GenSigStartValue")
        .or_else(|| dbc.attribute_default("GenSigStartValue"))
        .and_then(attr_number);
    Ok(Signal {
        name: s.name.clone(),
        start_bit,
        size,
        byte_order,
        kind,
        factor: s.factor,
        offset: s.offset,
        int_scaling,
        minimum: numeric(&s.min),
        maximum: numeric(&s.max),
        unit: s.unit.clone(),
        choices,
        start_value_raw,
        comment: dbc.signal_comment(m.id, &s.name).map(str::to_string),
        receivers: s.receivers.clone(),
        is_multiplexor: matches!(
            s.multiplexer_indicator,
            MultiplexIndicator::Multiplexor
                | MultiplexIndicator::MultiplexorAndMultiplexedSignal(_)
        ),
        mux: None,
        line,
    })
}

/// Links multiplexed signals to their multiplexor: `SG_MUL_VAL_` where given
/// (extended multiplexing), else the message's single `M` signal. Returns
/// warnings (line, text).
#[allow(clippy::too_many_lines)] // simple and extended multiplexing, then the cycle check
fn resolve_multiplexing(
    dbc: &Dbc,
    m: &can_dbc::Message,
    signals: &mut [Signal],
) -> Result<Vec<(usize, String)>, (usize, String)> {
    let mut warnings = Vec::new();
    let multiplexors: Vec<usize> = (0..signals.len())
        .filter(|&i| signals[i].is_multiplexor)
        .collect();
    for (i, s) in m.signals.iter().enumerate() {
        let simple_value = match s.multiplexer_indicator {
            MultiplexIndicator::MultiplexedSignal(v)
            | MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => Some(v),
            _ => None,
        };
        let extended: Vec<_> = dbc
            .extended_multiplex
            .iter()
            .filter(|e| e.message_id == m.id && e.signal_name == s.name)
            .collect();
        let line = signals[i].line;
        let err = |msg: String| (line, format!("signal {}.{}: {msg}", m.name, s.name));
        let condition = if let Some(first) = extended.first() {
            let mux_idx = m
                .signals
                .iter()
                .position(|x| x.name == first.multiplexor_signal_name)
                .ok_or_else(|| {
                    err(format!(
                        "SG_MUL_VAL_ names multiplexor {}, which the message lacks",
                        first.multiplexor_signal_name
                    ))
                })?;
            let ranges = extended
                .iter()
                .flat_map(|e| e.mappings.iter())
                .map(|r| (r.min_value as i64, r.max_value as i64))
                .collect();
            Some(MuxCondition {
                multiplexor: mux_idx,
                ranges,
            })
        } else if let Some(v) = simple_value {
            // Simple multiplexing: the one multiplexor that is not itself multiplexed.
            let roots: Vec<usize> = multiplexors
                .iter()
                .copied()
                .filter(|&j| {
                    j != i
                        && matches!(
                            m.signals[j].multiplexer_indicator,
                            MultiplexIndicator::Multiplexor
                        )
                })
                .collect();
            let mux_idx = match roots.as_slice() {
                [one] => *one,
                [] => {
                    return Err(err(format!(
                        "is multiplexed (m{v}) but the message has no multiplexor"
                    )));
                }
                _ => {
                    return Err(err(format!(
                        "is multiplexed (m{v}) but the message has several multiplexors and no SG_MUL_VAL_ says which"
                    )));
                }
            };
            Some(MuxCondition {
                multiplexor: mux_idx,
                ranges: vec![(v as i64, v as i64)],
            })
        } else {
            None
        };
        let mut condition = condition;
        if let Some(c) = &mut condition
            && !signals[c.multiplexor].is_multiplexor
        {
            // SG_MUL_VAL_ naming a signal not marked M (vw_pq.dbc has `m`):
            // like cantools, the dependent is never present.
            warnings.push((
                line,
                format!(
                    "signal {}.{}: its multiplexor {} is not marked M, so it is never decoded",
                    m.name, s.name, signals[c.multiplexor].name
                ),
            ));
            c.ranges.clear();
        }
        signals[i].mux = condition;
    }
    // Reject cycles (a multiplexor selected, directly or not, by itself).
    for start in 0..signals.len() {
        let mut at = start;
        for _ in 0..=signals.len() {
            match &signals[at].mux {
                Some(c) => at = c.multiplexor,
                None => break,
            }
            if at == start {
                return Err((
                    signals[start].line,
                    format!(
                        "signal {}.{}: multiplexing refers back to itself",
                        m.name, signals[start].name
                    ),
                ));
            }
        }
    }
    Ok(warnings)
}

/// Pairs of signals that share bits and can be present at the same time.
fn overlaps(message: &str, signals: &[Signal]) -> Vec<(usize, String)> {
    let bits: Vec<Vec<u16>> = signals
        .iter()
        .map(|s| bit_positions(s.byte_order, s.start_bit, s.size))
        .collect();
    let mut out = Vec::new();
    for j in 0..signals.len() {
        for i in 0..j {
            let exclusive = match (&signals[i].mux, &signals[j].mux) {
                (Some(a), Some(b)) if a.multiplexor == b.multiplexor => !a
                    .ranges
                    .iter()
                    .any(|&(lo, hi)| b.ranges.iter().any(|&(l2, h2)| lo <= h2 && l2 <= hi)),
                // Different multiplexors may be selected together; be conservative
                // only for signals without any multiplexing.
                (Some(_), Some(_)) => true,
                _ => false,
            };
            if !exclusive && bits[i].iter().any(|b| bits[j].contains(b)) {
                out.push((
                    signals[j].line,
                    format!(
                        "signal {message}.{} overlaps {} (they share bits)",
                        signals[j].name, signals[i].name
                    ),
                ));
            }
        }
    }
    out
}
