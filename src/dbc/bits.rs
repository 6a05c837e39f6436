//! Bit numbering of signals: Intel and Motorola, in the DBC's `8*byte + bit`
//! numbering. Pure; shared by the loader (overlap checks) and the codec.

/// Bit numbering of a signal.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum ByteOrder {
    /// Intel: start bit is the least significant bit.
    LittleEndian,
    /// Motorola: start bit is the most significant bit, in DBC "sawtooth" numbering.
    BigEndian,
}

/// Bit positions of a signal, most significant first, in `8*byte + bit` numbering.
#[must_use]
pub fn bit_positions(order: ByteOrder, start_bit: u16, size: u16) -> Vec<u16> {
    let mut out = Vec::with_capacity(usize::from(size));
    match order {
        ByteOrder::LittleEndian => {
            for i in (0..size).rev() {
                out.push(start_bit + i);
            }
        }
        ByteOrder::BigEndian => {
            let mut pos = start_bit;
            for _ in 0..size {
                out.push(pos);
                pos = if pos.is_multiple_of(8) {
                    pos + 15
                } else {
                    pos - 1
                };
            }
        }
    }
    out
}
