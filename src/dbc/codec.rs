//! The signal codec: raw bits <-> physical values. Pure: bytes in, values out.
//!
//! Rules (those of the DBC format, checked against cantools' golden vectors):
//! - Intel signals occupy bits `start..start+size` counting bit `b` of byte `n`
//!   as `8n+b`, least significant first.
//! - Motorola signals start at their most significant bit and walk down
//!   within a byte, then to bit 7 of the next byte.
//! - physical = raw * factor + offset; encoding rounds half to even and
//!   refuses a raw value that does not fit the signal's bits.
//! - Unused bits encode as zero; only signals selected by their multiplexor
//!   are decoded or encoded.

use std::collections::HashMap;
use std::fmt;

use super::bits::ByteOrder;
use super::database::{Message, Signal, SignalKind};
use super::error::CodecError;

/// A physical value. Integers stay exact (a 64-bit counter keeps every bit);
/// a signal with non-integer factor or offset, or a float signal, gives `Float`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum Value {
    Int(i128),
    Float(f64),
}

impl Value {
    #[must_use]
    pub fn as_f64(self) -> f64 {
        match self {
            Self::Int(i) => i as f64,
            Self::Float(f) => f,
        }
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Int(i) => write!(f, "{i}"),
            Self::Float(x) => write!(f, "{x}"),
        }
    }
}

impl From<f64> for Value {
    fn from(x: f64) -> Self {
        Self::Float(x)
    }
}

/// Encoding options.
#[derive(Copy, Clone, Debug, Default)]
pub struct EncodeOptions {
    /// Also refuse values outside the DBC's physical `[min|max]` (when given).
    /// The raw bit range is always checked.
    pub check_physical_range: bool,
    /// A selected signal without a value and without `GenSigStartValue`
    /// encodes as raw 0 instead of being an error.
    pub fill_missing: bool,
}

/// A payload (up to 64 bytes) copied into a zeroed buffer 16 bytes longer,
/// so that every signal reads a fixed 16-byte window without a bounds case.
struct Padded([u8; 80]);

impl Padded {
    fn of(data: &[u8]) -> Self {
        let mut p = [0u8; 80];
        let n = data.len().min(64);
        p[..n].copy_from_slice(&data[..n]);
        Self(p)
    }

    fn window(&self, first: usize) -> [u8; 16] {
        let mut w = [0u8; 16];
        w.copy_from_slice(&self.0[first..first + 16]);
        w
    }
}

/// Reads a signal's raw bits (right-aligned), a 16-byte window at a time:
/// a signal of up to 64 bits spans at most 9 bytes.
fn extract_padded(p: &Padded, s: &Signal) -> u64 {
    let size = u32::from(s.size);
    if size == 0 {
        return 0;
    }
    let start = usize::from(s.start_bit).min(511);
    match s.byte_order {
        ByteOrder::LittleEndian => {
            // Bit b of byte n is bit 8n + b of the payload, least significant first.
            let w = u128::from_le_bytes(p.window(start / 8));
            let v = w >> (start % 8);
            (v & ((1u128 << size) - 1)) as u64
        }
        ByteOrder::BigEndian => {
            // The start bit is the most significant; counted from the first
            // byte's bit 7 down, the signal's bits are consecutive.
            let msb = 8 * (start / 8) + 7 - start % 8;
            let w = u128::from_be_bytes(p.window(msb / 8));
            ((w << (msb % 8)) >> (128 - size)) as u64
        }
    }
}

fn extract(data: &[u8], s: &Signal) -> u64 {
    extract_padded(&Padded::of(data), s)
}

/// Writes a signal's raw bits, clearing what was there.
fn insert(data: &mut [u8], s: &Signal, raw: u64) {
    let mut put = |pos: usize, bit: u64| {
        let mask = 1u8 << (pos % 8);
        if bit & 1 == 1 {
            data[pos / 8] |= mask;
        } else {
            data[pos / 8] &= !mask;
        }
    };
    match s.byte_order {
        ByteOrder::LittleEndian => {
            for i in 0..s.size {
                put(usize::from(s.start_bit + i), raw >> i);
            }
        }
        ByteOrder::BigEndian => {
            let mut pos = usize::from(s.start_bit);
            for i in (0..s.size).rev() {
                put(pos, raw >> i);
                pos = if pos % 8 == 0 { pos + 15 } else { pos - 1 };
            }
        }
    }
}

/// Raw bits as a signed or unsigned integer.
fn raw_integer(s: &Signal, bits: u64) -> i128 {
    match s.kind {
        SignalKind::Integer { signed: true } => {
            let shift = 64 - u32::from(s.size);
            i128::from(((bits << shift) as i64) >> shift)
        }
        _ => i128::from(bits),
    }
}

/// A multiplexor's raw value, from the padded payload.
fn mux_raw(p: &Padded, s: &Signal) -> i64 {
    raw_integer(s, extract_padded(p, s)) as i64
}

/// The raw value used for multiplexer selection and value tables.
#[must_use]
pub fn decode_raw(data: &[u8], s: &Signal) -> i128 {
    raw_integer(s, extract(data, s))
}

/// Physical value of one signal (no length or multiplexing check: see `decode`).
#[must_use]
pub fn decode_signal(data: &[u8], s: &Signal) -> Value {
    physical(s, extract(data, s))
}

/// Physical value of a signal's raw bits.
fn physical(s: &Signal, bits: u64) -> Value {
    match s.kind {
        SignalKind::Float32 => {
            Value::Float(f64::from(f32::from_bits(bits as u32)) * s.factor + s.offset)
        }
        SignalKind::Float64 => Value::Float(f64::from_bits(bits) * s.factor + s.offset),
        SignalKind::Integer { .. } => {
            let raw = raw_integer(s, bits);
            match s.int_scaling {
                Some((f, o)) => Value::Int(raw * f + o),
                None => Value::Float(raw as f64 * s.factor + s.offset),
            }
        }
    }
}

/// Raw bits for a physical value, or why there are none.
#[allow(clippy::many_single_char_names)] // f, o, r, x: the DBC formula raw = (x - o) / f
pub fn encode_signal(s: &Signal, value: Value, opts: EncodeOptions) -> Result<u64, CodecError> {
    let x = value.as_f64();
    if !x.is_finite() {
        return Err(CodecError::NotFinite {
            signal: s.name.clone(),
            value: x,
        });
    }
    if opts.check_physical_range && s.has_phys_range() {
        let tol = 1e-9 * (s.maximum.abs().max(s.minimum.abs()).max(1.0));
        if x < s.minimum - tol || x > s.maximum + tol {
            return Err(CodecError::PhysOutOfRange {
                signal: s.name.clone(),
                value: x,
                min: s.minimum,
                max: s.maximum,
            });
        }
    }
    match s.kind {
        SignalKind::Float32 => Ok(u64::from((((x - s.offset) / s.factor) as f32).to_bits())),
        SignalKind::Float64 => Ok(((x - s.offset) / s.factor).to_bits()),
        SignalKind::Integer { .. } => {
            let raw: i128 = match (value, s.int_scaling) {
                (Value::Int(v), Some((f, o))) if (v - o) % f == 0 => (v - o) / f,
                _ => {
                    if s.factor == 0.0 {
                        return Err(CodecError::ZeroFactor {
                            signal: s.name.clone(),
                            value: x,
                        });
                    }
                    let r = ((x - s.offset) / s.factor).round_ties_even();
                    if r.abs() > 1.8e19 {
                        i128::MAX
                    } else {
                        r as i128
                    }
                }
            };
            let (min, max) = s.raw_range();
            if raw < min || raw > max {
                return Err(CodecError::RawOutOfRange {
                    signal: s.name.clone(),
                    value: value.to_string(),
                    min,
                    max,
                    bits: s.size,
                });
            }
            // Two's complement truncated to the signal's width.
            let mask = if s.size == 64 {
                u64::MAX
            } else {
                (1u64 << s.size) - 1
            };
            Ok((raw as u64) & mask)
        }
    }
}

/// Reused buffers of [`Message::decode_into`]: once grown to the largest
/// message, decoding into it allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct DecodeBuf {
    /// The decoded signals, `(signal index, value)`, in DBC order.
    pub values: Vec<(usize, Value)>,
    /// Presence of each signal while multiplexing is resolved.
    state: Vec<Option<bool>>,
}

impl Message {
    /// Which signals are present in this payload (multiplexing resolved).
    #[must_use]
    pub fn active(&self, data: &[u8]) -> Vec<bool> {
        let mut state = Vec::new();
        self.resolve_active(&Padded::of(data), &mut state);
        state.into_iter().map(|s| s.unwrap_or(false)).collect()
    }

    /// Fills `state` with each signal's presence (`None`: not present).
    fn resolve_active(&self, p: &Padded, state: &mut Vec<Option<bool>>) {
        let n = self.signals.len();
        state.clear();
        state.resize(n, None);
        // Signals without a condition are always present; others follow their
        // multiplexor's activity and raw value. Resolution depth <= n (no cycles at load).
        for _ in 0..=n {
            let mut changed = false;
            for i in 0..n {
                if state[i].is_some() {
                    continue;
                }
                let v = match &self.signals[i].mux {
                    None => Some(true),
                    Some(c) => state[c.multiplexor].map(|mux_active| {
                        mux_active && c.selects(mux_raw(p, &self.signals[c.multiplexor]))
                    }),
                };
                if v.is_some() {
                    state[i] = v;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        // A multiplexor value that selects none of the defined branches is
        // legal (cantools agrees): only the unconditional signals are present.
    }

    fn check_length(&self, data: &[u8]) -> Result<(), CodecError> {
        if let Some((_, problem)) = self.problems.first() {
            return Err(CodecError::Unusable {
                message: self.name.clone(),
                problem: problem.clone(),
            });
        }
        if data.len() < self.size {
            return Err(CodecError::Length {
                message: self.name.clone(),
                expected: self.size,
                got: data.len(),
            });
        }
        Ok(())
    }

    /// Decodes every present signal, in DBC order: `(signal index, value)`.
    pub fn decode(&self, data: &[u8]) -> Result<Vec<(usize, Value)>, CodecError> {
        let mut buf = DecodeBuf::default();
        self.decode_into(data, &mut buf)?;
        Ok(buf.values)
    }

    /// [`Message::decode`] into `buf.values` (cleared first): no allocation
    /// on success once `buf` has grown.
    pub fn decode_into(&self, data: &[u8], buf: &mut DecodeBuf) -> Result<(), CodecError> {
        self.check_length(data)?;
        buf.values.clear();
        let padded = Padded::of(data);
        let decode = |s| physical(s, extract_padded(&padded, s));
        if self.signals.iter().all(|s| s.mux.is_none()) {
            buf.values
                .extend(self.signals.iter().enumerate().map(|(i, s)| (i, decode(s))));
            return Ok(());
        }
        self.resolve_active(&padded, &mut buf.state);
        for (i, s) in self.signals.iter().enumerate() {
            if buf.state[i] == Some(true) {
                buf.values.push((i, decode(s)));
            }
        }
        Ok(())
    }

    /// Encodes values given by signal index. Every signal that the multiplexors
    /// select must have a value (`None` falls back to `GenSigStartValue`);
    /// values for signals the multiplexors do not select are an error.
    pub fn encode_indexed(
        &self,
        values: &[Option<Value>],
        opts: EncodeOptions,
    ) -> Result<Vec<u8>, CodecError> {
        self.check_length(&vec![0u8; self.size])?;
        let given = |i: usize| values.get(i).copied().flatten();
        // 1. Multiplexor values decide which signals are present: place them
        //    first (start values, then given values on top).
        let mut data = vec![0u8; self.size];
        for (i, s) in self.signals.iter().enumerate() {
            if s.is_multiplexor
                && given(i).is_none()
                && let Some(raw) = s.start_raw()
            {
                insert(&mut data, s, raw);
            }
        }
        for (i, s) in self.signals.iter().enumerate() {
            if let (true, Some(v)) = (s.is_multiplexor, given(i)) {
                insert(&mut data, s, encode_signal(s, v, opts)?);
            }
        }
        let active = self.active(&data);
        // 2. Only selected signals are written; unused bits stay zero.
        let mut out = vec![0u8; self.size];
        for (i, s) in self.signals.iter().enumerate() {
            match (active[i], given(i)) {
                (true, Some(v)) => insert(&mut out, s, encode_signal(s, v, opts)?),
                (true, None) => match s.start_raw() {
                    Some(raw) => insert(&mut out, s, raw),
                    None if opts.fill_missing => {}
                    None => {
                        return Err(CodecError::MissingSignal {
                            signal: s.name.clone(),
                        });
                    }
                },
                (false, Some(_)) => {
                    let mux = s
                        .mux
                        .as_ref()
                        .map_or(String::new(), |c| self.signals[c.multiplexor].name.clone());
                    return Err(CodecError::InactiveSignal {
                        message: self.name.clone(),
                        signal: s.name.clone(),
                        multiplexor: mux,
                    });
                }
                (false, None) => {}
            }
        }
        Ok(out)
    }

    /// Encodes values given by name (see `encode_indexed`).
    pub fn encode(
        &self,
        values: &HashMap<String, Value>,
        opts: EncodeOptions,
    ) -> Result<Vec<u8>, CodecError> {
        let mut indexed = vec![None; self.signals.len()];
        for (name, v) in values {
            let i = self
                .signal_index(name)
                .ok_or_else(|| CodecError::UnknownSignal {
                    message: self.name.clone(),
                    signal: name.clone(),
                })?;
            indexed[i] = Some(*v);
        }
        self.encode_indexed(&indexed, opts)
    }
}
