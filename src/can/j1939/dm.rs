//! J1939-73 diagnostic messages of the TCU's DTC memory. Pure.
//!
//! - DM1 (active DTCs, PGN 65226): the DTCs failing now (testFailed), sent
//!   every second and at once when that set changes;
//! - DM2 (previously active, PGN 65227): the DTCs failed since the last clear
//!   that are not failing now, on request;
//! - DM3 (PGN 65228) clears the previously active ones, DM11 (PGN 65235)
//!   all; both on request, acknowledged when the request was to the TCU.
//!
//! Layout: byte 1 the lamps (2 bits each, 00 off, 01 on: bits 8-7 the
//! malfunction indicator, 6-5 red stop, 4-3 amber warning, 2-1 protect),
//! byte 2 their flashing (0xFF: none), then 4 bytes per DTC: the SPN's low
//! 16 bits, its 3 high bits above the 5-bit FMI, and the conversion method
//! bit (0) above the 7-bit occurrence count. Without a DTC the message is
//! SPN 0, FMI 0; one DTC is padded to 8 bytes with 0xFF; more go by the
//! transport protocol. The SPN and FMI of each DTC are in
//! [`DTCS`](crate::diag::dtc::DTCS); a DTC with its warning flag lights the amber lamp.

use crate::diag::DtcMemory;
use crate::diag::dtc::{DtcDef, DtcRecord, status};

/// PGN 65226, DM1.
pub const PGN_DM1: u32 = 0xFECA;
/// PGN 65227, DM2.
pub const PGN_DM2: u32 = 0xFECB;
/// PGN 65228, DM3.
pub const PGN_DM3: u32 = 0xFECC;
/// PGN 65235, DM11.
pub const PGN_DM11: u32 = 0xFED3;
/// PGN 59392, Acknowledgement.
pub const PGN_ACKNOWLEDGEMENT: u32 = 0xE800;
/// DM1's period, s.
pub const DM1_PERIOD_S: f64 = 1.0;
/// The amber warning lamp on (byte 1).
const AMBER_ON: u8 = 0b0000_0100;
/// The largest occurrence count (0x7F: not available).
const MAX_OCCURRENCES: u8 = 126;

/// Which list.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum List {
    /// DM1.
    Active,
    /// DM2.
    PreviouslyActive,
}

impl List {
    #[must_use]
    pub fn pgn(self) -> u32 {
        match self {
            Self::Active => PGN_DM1,
            Self::PreviouslyActive => PGN_DM2,
        }
    }

    fn holds(self, r: &DtcRecord) -> bool {
        let failing = r.failing();
        match self {
            Self::Active => failing,
            Self::PreviouslyActive => {
                !failing && r.status & status::TEST_FAILED_SINCE_LAST_CLEAR != 0
            }
        }
    }
}

/// The DTCs of a list: (SPN, FMI, occurrence count), in table order.
pub fn dtcs(memory: &DtcMemory, list: List) -> impl Iterator<Item = (u32, u8, u8)> + '_ {
    memory
        .iter()
        .filter(move |(_, r)| list.holds(r))
        .map(|(d, r): (&DtcDef, &DtcRecord)| (d.spn, d.fmi, r.occurrences.min(MAX_OCCURRENCES)))
}

/// The 4 bytes of one DTC (conversion method 0).
#[must_use]
pub fn dtc_bytes(spn: u32, fmi: u8, occurrences: u8) -> [u8; 4] {
    [
        spn as u8,
        (spn >> 8) as u8,
        (((spn >> 16) as u8 & 0x07) << 5) | (fmi & 0x1F),
        occurrences & 0x7F,
    ]
}

/// The message of a list: lamps, flashing, DTCs (at least 8 bytes).
#[must_use]
pub fn payload(memory: &DtcMemory, list: List) -> Vec<u8> {
    let amber = memory.iter().any(|(d, r)| d.warning && r.failing());
    let mut data = vec![if amber { AMBER_ON } else { 0 }, 0xFF];
    for (spn, fmi, oc) in dtcs(memory, list) {
        data.extend_from_slice(&dtc_bytes(spn, fmi, oc));
    }
    if data.len() == 2 {
        data.extend_from_slice(&[0, 0, 0, 0]);
    }
    data.resize(data.len().max(8), 0xFF);
    data
}

/// An Acknowledgement (PGN 59392) of a request from `requester` for `pgn`:
/// `control` 0 positive, 1 negative.
#[must_use]
pub fn acknowledgement(control: u8, requester: u8, pgn: u32) -> Vec<u8> {
    vec![
        control,
        0xFF,
        0xFF,
        0xFF,
        requester,
        pgn as u8,
        (pgn >> 8) as u8,
        (pgn >> 16) as u8,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diag::dtc::{Dtc, DtcParams, Snapshot};

    #[test]
    fn no_dtc_is_spn_0_and_one_is_padded_to_8_bytes() {
        let mut m = DtcMemory::new(DtcParams::default());
        assert_eq!(payload(&m, List::Active), [0, 0xFF, 0, 0, 0, 0, 0xFF, 0xFF]);
        m.failed(Dtc::OilOverTemperature, Snapshot::default());
        // SPN 177 = 0xB1, FMI 16, 1 occurrence; the oil lights no lamp.
        assert_eq!(
            payload(&m, List::Active),
            [0, 0xFF, 0xB1, 0x00, 16, 1, 0xFF, 0xFF]
        );
        assert_eq!(
            payload(&m, List::PreviouslyActive),
            [0, 0xFF, 0, 0, 0, 0, 0xFF, 0xFF]
        );
    }

    #[test]
    fn active_and_previously_active_follow_the_status_bits() {
        let mut m = DtcMemory::new(DtcParams::default());
        m.failed(Dtc::EngineLost, Snapshot::default());
        m.failed(Dtc::DriverLost, Snapshot::default());
        let d = payload(&m, List::Active);
        // Amber on (the engine's DTC asks for the warning).
        assert_eq!(d[..2], [0x04, 0xFF]);
        // SPN 513 = 0x201, FMI 9; SPN 520192 = 0x7F000: high bits 0b111.
        assert_eq!(d[2..6], [0x01, 0x02, 9, 1]);
        assert_eq!(d[6..10], [0x00, 0xF0, (0b111 << 5) | 9, 1]);
        assert_eq!(d.len(), 10);
        m.passed(Dtc::EngineLost);
        m.failed(Dtc::DriverLost, Snapshot::default());
        assert_eq!(
            dtcs(&m, List::PreviouslyActive).collect::<Vec<_>>(),
            [(513, 9, 1)]
        );
        assert_eq!(payload(&m, List::Active)[..2], [0, 0xFF], "lamp off");
        // DM3 clears the previously active; the failing one stays.
        m.clear_inactive();
        assert_eq!(dtcs(&m, List::PreviouslyActive).count(), 0);
        assert_eq!(
            dtcs(&m, List::Active).collect::<Vec<_>>(),
            [(520_192, 9, 1)]
        );
    }

    #[test]
    fn the_spn_high_bits_and_the_occurrence_count_are_packed() {
        // SPN 0x7FFFF, FMI 31, 127 occurrences: every bit of the field set.
        assert_eq!(dtc_bytes(0x7_FFFF, 31, 127), [0xFF, 0xFF, 0xFF, 0x7F]);
        assert_eq!(dtc_bytes(0x4_0000, 0, 0), [0, 0, 0x80, 0]);
        assert_eq!(
            acknowledgement(1, 0xF9, PGN_DM2),
            [1, 0xFF, 0xFF, 0xFF, 0xF9, 0xCB, 0xFE, 0x00]
        );
    }
}
