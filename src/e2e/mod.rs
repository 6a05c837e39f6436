//! Counter and CRC of the CAN contract, in the style of AUTOSAR E2E Profile 1.
//! Pure.
//!
//! The rule (also in `dbc/tcu.dbc` and the README):
//! - CRC: CRC-8 SAE J1850 (polynomial 0x1D, init 0xFF, no reflection, final
//!   XOR 0xFF) over the low byte of the message's 16-bit Data ID, its high
//!   byte, then every payload byte except the CRC byte, in order.
//! - Counter: 4 bits, +1 per transmitted frame, 15 wraps to 0.
//! - A receiver drops a frame whose CRC is wrong, whose counter repeats the
//!   previous one, or jumps by more than `max_delta`.

use crc::{CRC_8_SAE_J1850, Crc};

const J1850: Crc<u8> = Crc::<u8>::new(&CRC_8_SAE_J1850);

/// CRC over the Data ID and `payload` without the byte at `crc_byte`.
#[must_use]
pub fn crc8(data_id: u16, payload: &[u8], crc_byte: usize) -> u8 {
    let mut d = J1850.digest();
    d.update(&data_id.to_le_bytes());
    for (i, b) in payload.iter().enumerate() {
        if i != crc_byte {
            d.update(&[*b]);
        }
    }
    d.finalize()
}

/// Outcome of checking a received counter against the previous one.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum CounterCheck {
    /// First frame seen (or after a resynchronisation).
    Initial,
    /// Expected successor.
    Ok,
    /// Frames were lost in between but within `max_delta`.
    OkLost(u8),
    /// Same counter as the previous frame.
    Repeated,
    /// Jumped too far.
    WrongSequence(u8),
}

impl CounterCheck {
    #[must_use]
    pub fn accepted(self) -> bool {
        matches!(self, Self::Initial | Self::Ok | Self::OkLost(_))
    }
}

/// Receiver-side counter state of one message.
#[derive(Clone, Debug, Default)]
pub struct CounterState {
    last: Option<u8>,
}

impl CounterState {
    /// Checks `counter` (4 bits). A wrong sequence resynchronises on that frame,
    /// so one glitch costs one frame, not all following ones.
    pub fn check(&mut self, counter: u8, max_delta: u8) -> CounterCheck {
        let counter = counter & 0x0F;
        let result = match self.last {
            None => CounterCheck::Initial,
            Some(prev) => match counter.wrapping_sub(prev) & 0x0F {
                0 => CounterCheck::Repeated,
                1 => CounterCheck::Ok,
                d if d <= max_delta => CounterCheck::OkLost(d - 1),
                d => CounterCheck::WrongSequence(d),
            },
        };
        if result != CounterCheck::Repeated {
            self.last = Some(counter);
        }
        result
    }

    /// Forget the history (after a timeout): the next frame is `Initial`.
    pub fn reset(&mut self) {
        self.last = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_catalogue_check_value() {
        // The SAE J1850 check value over "123456789" is 0x4B.
        assert_eq!(J1850.checksum(b"123456789"), 0x4B);
    }

    #[test]
    fn crc_skips_its_own_byte_and_covers_the_data_id() {
        let mut p = [0u8, 0x13, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77];
        let c = crc8(0x1110, &p, 0);
        p[0] = c;
        assert_eq!(crc8(0x1110, &p, 0), c, "the CRC byte itself is not covered");
        assert_ne!(crc8(0x1111, &p, 0), c, "the data ID is covered");
        p[7] ^= 1;
        assert_ne!(crc8(0x1110, &p, 0), c, "every other byte is covered");
        // Same as a CRC over [id_lo, id_hi, bytes 1..] computed in one go.
        p[7] ^= 1;
        let mut flat = vec![0x10, 0x11];
        flat.extend_from_slice(&p[1..]);
        assert_eq!(J1850.checksum(&flat), c);
    }

    #[test]
    fn counter_sequences() {
        let mut s = CounterState::default();
        assert_eq!(s.check(14, 3), CounterCheck::Initial);
        assert_eq!(s.check(15, 3), CounterCheck::Ok);
        assert_eq!(s.check(0, 3), CounterCheck::Ok, "wraps 15 -> 0");
        assert_eq!(s.check(0, 3), CounterCheck::Repeated);
        assert_eq!(s.check(3, 3), CounterCheck::OkLost(2));
        assert_eq!(s.check(8, 3), CounterCheck::WrongSequence(5));
        assert!(!CounterCheck::WrongSequence(5).accepted());
        assert_eq!(s.check(9, 3), CounterCheck::Ok, "resynchronised");
        s.reset();
        assert_eq!(s.check(2, 3), CounterCheck::Initial);
    }
}
