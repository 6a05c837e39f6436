//! The one registry of what can be measured and calibrated: each entry's
//! name, type, unit, limits, conversion, description and address. The
//! XCP address space ([`super::space`]), the A2L ([`super::a2l`]) and the
//! trace's columns are all made from it, so a name or an address is
//! written once.
//!
//! The registry is generic: it knows types, shapes and addresses, not the
//! TCU. The node builds the TCU's list (`can::node::xcp`) and fills the
//! values.

/// Where the measurements start in the XCP address space (RAM, read-only
/// to a master).
pub const MEASUREMENT_BASE: u32 = 0x0001_0000;
/// Where the calibration segment starts (its working page is RAM, its
/// reference page the configuration).
pub const CALIBRATION_BASE: u32 = 0x0002_0000;
/// Where the EPK (the A2L's identity string) is readable.
pub const EPK_BASE: u32 = 0x0003_0000;

/// An element's type in the ECU's memory (little-endian, as the slave's
/// `BYTE_ORDER` says).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum DataType {
    U8,
    U16,
    U32,
    I16,
    I32,
    F32,
}

impl DataType {
    /// Bytes per element.
    #[must_use]
    pub fn size(self) -> usize {
        match self {
            Self::U8 => 1,
            Self::U16 | Self::I16 => 2,
            Self::U32 | Self::I32 | Self::F32 => 4,
        }
    }

    /// The A2L datatype keyword.
    #[must_use]
    pub fn a2l(self) -> &'static str {
        match self {
            Self::U8 => "UBYTE",
            Self::U16 => "UWORD",
            Self::U32 => "ULONG",
            Self::I16 => "SWORD",
            Self::I32 => "SLONG",
            Self::F32 => "FLOAT32_IEEE",
        }
    }

    /// pyxcp's name for the type in a raw DAQ list (`"F32"`, `"U8"`, ...).
    #[must_use]
    pub fn short(self) -> &'static str {
        match self {
            Self::U8 => "U8",
            Self::U16 => "U16",
            Self::U32 => "U32",
            Self::I16 => "I16",
            Self::I32 => "I32",
            Self::F32 => "F32",
        }
    }

    /// The type's own range (a float's: its finite range).
    #[must_use]
    pub fn range(self) -> (f64, f64) {
        match self {
            Self::U8 => (0.0, f64::from(u8::MAX)),
            Self::U16 => (0.0, f64::from(u16::MAX)),
            Self::U32 => (0.0, f64::from(u32::MAX)),
            Self::I16 => (f64::from(i16::MIN), f64::from(i16::MAX)),
            Self::I32 => (f64::from(i32::MIN), f64::from(i32::MAX)),
            Self::F32 => (f64::from(f32::MIN), f64::from(f32::MAX)),
        }
    }

    /// `value` into `out` (`size()` bytes), saturated to the type's range
    /// and rounded for the integers; NaN stores 0.
    pub fn encode(self, value: f64, out: &mut [u8]) {
        let v = if value.is_nan() { 0.0 } else { value };
        let (lo, hi) = self.range();
        let i = v.round().clamp(lo, hi);
        match self {
            Self::U8 => out[0] = i as u8,
            Self::U16 => out.copy_from_slice(&(i as u16).to_le_bytes()),
            Self::U32 => out.copy_from_slice(&(i as u32).to_le_bytes()),
            Self::I16 => out.copy_from_slice(&(i as i16).to_le_bytes()),
            Self::I32 => out.copy_from_slice(&(i as i32).to_le_bytes()),
            Self::F32 => out.copy_from_slice(&(v.clamp(lo, hi) as f32).to_le_bytes()),
        }
    }

    /// The value in `bytes` (`size()` of them).
    #[must_use]
    pub fn decode(self, b: &[u8]) -> f64 {
        match self {
            Self::U8 => f64::from(b[0]),
            Self::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        }
    }
}

/// How a raw value reads physically. Every number is stored in its
/// physical unit (a float, or an integer count), so the only conversions
/// are the identity and a table of names.
#[derive(Clone, Debug, PartialEq)]
pub enum Conversion {
    Identity,
    /// Named states (an A2L `COMPU_VTAB`): the table's name and its rows.
    Table {
        name: &'static str,
        rows: &'static [(u32, &'static str)],
    },
}

/// A fixed axis of a curve or map (A2L `FIX_AXIS_PAR_LIST`): its
/// quantity, unit and points.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub quantity: &'static str,
    pub unit: &'static str,
    pub points: Vec<f64>,
}

/// The shape of a calibration entry.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// One value (A2L `VALUE`).
    Value,
    /// Values over one axis (A2L `CURVE`).
    Curve { x: Axis },
    /// Values over two axes, stored row by row: `y` outer, `x` inner
    /// (A2L `MAP`, `ROW_DIR`).
    Map { x: Axis, y: Axis },
}

impl Shape {
    /// Elements in the entry.
    #[must_use]
    pub fn elements(&self) -> usize {
        match self {
            Self::Value => 1,
            Self::Curve { x } => x.points.len(),
            Self::Map { x, y } => x.points.len() * y.points.len(),
        }
    }
}

/// One registry entry: a measurement (read-only) or a calibration
/// parameter (written by a master, within `min..=max`).
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// A2L name: letters, digits, `_` and `.`.
    pub name: String,
    pub description: String,
    pub dtype: DataType,
    /// Physical unit ("" for none).
    pub unit: &'static str,
    /// Limits of every element, in the unit.
    pub min: f64,
    pub max: f64,
    pub conversion: Conversion,
    pub shape: Shape,
    /// Its first byte in the XCP address space (extension 0).
    pub address: u32,
}

impl Entry {
    /// Bytes the entry takes.
    #[must_use]
    pub fn size(&self) -> usize {
        self.dtype.size() * self.shape.elements()
    }

    /// The entry's byte range relative to `base`.
    #[must_use]
    pub fn span(&self, base: u32) -> std::ops::Range<usize> {
        let start = (self.address - base) as usize;
        start..start + self.size()
    }
}

/// The registry: measurements and calibration parameters, in address
/// order, each laid out after the one before it (aligned to its type).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Registry {
    pub measurements: Vec<Entry>,
    pub characteristics: Vec<Entry>,
}

/// What an entry is, before it has an address.
#[derive(Clone, Debug)]
pub struct Spec {
    pub name: String,
    pub description: String,
    pub dtype: DataType,
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
    pub conversion: Conversion,
    pub shape: Shape,
}

impl Spec {
    /// A float value in `unit` within `min..=max`.
    #[must_use]
    pub fn float(name: impl Into<String>, unit: &'static str, min: f64, max: f64) -> Self {
        Self {
            name: name.into(),
            description: String::new(),
            dtype: DataType::F32,
            unit,
            min,
            max,
            conversion: Conversion::Identity,
            shape: Shape::Value,
        }
    }

    /// A state named by `table` (a `U8`).
    #[must_use]
    pub fn states(
        name: impl Into<String>,
        table: &'static str,
        rows: &'static [(u32, &'static str)],
    ) -> Self {
        let max = rows.iter().map(|r| r.0).max().unwrap_or(0);
        Self {
            dtype: DataType::U8,
            conversion: Conversion::Table { name: table, rows },
            ..Self::float(name, "", 0.0, f64::from(max))
        }
    }

    /// A count (a `U32`).
    #[must_use]
    pub fn count(name: impl Into<String>, unit: &'static str) -> Self {
        Self {
            dtype: DataType::U32,
            ..Self::float(name, unit, 0.0, f64::from(u32::MAX))
        }
    }

    #[must_use]
    pub fn describe(mut self, text: impl Into<String>) -> Self {
        self.description = text.into();
        self
    }

    #[must_use]
    pub fn shaped(mut self, shape: Shape) -> Self {
        self.shape = shape;
        self
    }
}

fn place(list: &mut Vec<Entry>, base: u32, spec: Spec) -> usize {
    let end = list.last().map_or(base, |e| e.address + e.size() as u32);
    let align = spec.dtype.size() as u32;
    let address = end.div_ceil(align) * align;
    list.push(Entry {
        name: spec.name,
        description: spec.description,
        dtype: spec.dtype,
        unit: spec.unit,
        min: spec.min,
        max: spec.max,
        conversion: spec.conversion,
        shape: spec.shape,
        address,
    });
    list.len() - 1
}

impl Registry {
    /// Adds a measurement; its index.
    pub fn measure(&mut self, spec: Spec) -> usize {
        place(&mut self.measurements, MEASUREMENT_BASE, spec)
    }

    /// Adds a calibration parameter; its index.
    pub fn calibrate(&mut self, spec: Spec) -> usize {
        place(&mut self.characteristics, CALIBRATION_BASE, spec)
    }

    /// Bytes of the measurement segment.
    #[must_use]
    pub fn measurement_size(&self) -> usize {
        segment_size(&self.measurements, MEASUREMENT_BASE)
    }

    /// Bytes of the calibration segment.
    #[must_use]
    pub fn calibration_size(&self) -> usize {
        segment_size(&self.characteristics, CALIBRATION_BASE)
    }

    /// A measurement by name.
    #[must_use]
    pub fn measurement(&self, name: &str) -> Option<&Entry> {
        self.measurements.iter().find(|e| e.name == name)
    }

    /// A calibration parameter by name.
    #[must_use]
    pub fn characteristic(&self, name: &str) -> Option<&Entry> {
        self.characteristics.iter().find(|e| e.name == name)
    }

    /// A stable fingerprint of every name, type, shape, limit and address
    /// (FNV-1a, 64 bits): the EPK changes when any of them does.
    #[must_use]
    pub fn fingerprint(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u64::from(*b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        for e in self.measurements.iter().chain(&self.characteristics) {
            eat(e.name.as_bytes());
            eat(e.dtype.a2l().as_bytes());
            eat(&e.address.to_le_bytes());
            eat(&e.min.to_le_bytes());
            eat(&e.max.to_le_bytes());
            eat(e.unit.as_bytes());
            eat(format!("{:?}", e.shape).as_bytes());
        }
        h
    }
}

fn segment_size(list: &[Entry], base: u32) -> usize {
    list.last()
        .map_or(0, |e| (e.address - base) as usize + e.size())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::float_cmp)] // exact: the values are representable
    use super::*;

    #[test]
    fn entries_are_laid_out_aligned_and_in_order() {
        let mut r = Registry::default();
        r.measure(Spec::states("phase", "Phase", &[(0, "None"), (1, "I")]));
        r.measure(Spec::float("w_e", "rad/s", -100.0, 1000.0));
        r.measure(Spec::count("late", ""));
        assert_eq!(r.measurements[0].address, MEASUREMENT_BASE);
        assert_eq!(r.measurements[1].address, MEASUREMENT_BASE + 4);
        assert_eq!(r.measurements[2].address, MEASUREMENT_BASE + 8);
        assert_eq!(r.measurement_size(), 12);
        assert_eq!(r.measurements[0].max, 1.0);
    }

    #[test]
    fn types_round_trip_and_saturate() {
        let mut b = [0u8; 4];
        DataType::F32.encode(12.5, &mut b);
        assert_eq!(DataType::F32.decode(&b), 12.5);
        DataType::U8.encode(300.0, &mut b[..1]);
        assert_eq!(DataType::U8.decode(&b), 255.0);
        DataType::I16.encode(-40_000.0, &mut b[..2]);
        assert_eq!(DataType::I16.decode(&b), -32768.0);
        DataType::U32.encode(f64::NAN, &mut b);
        assert_eq!(DataType::U32.decode(&b), 0.0);
    }

    #[test]
    fn the_fingerprint_follows_the_layout() {
        let mut a = Registry::default();
        a.calibrate(Spec::float("kp", "1/Nm", 0.0, 1.0));
        let mut b = a.clone();
        assert_eq!(a.fingerprint(), b.fingerprint());
        b.characteristics[0].max = 2.0;
        assert_ne!(a.fingerprint(), b.fingerprint());
    }
}
