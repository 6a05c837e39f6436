//! The TCU's shared vocabulary: selector positions, gears, shift phases and
//! the torque request to the engine. Every layer above `tcu` (the CAN node,
//! the peers, the offline loop) speaks these. Pure data.

/// What the TCU asks of the engine (`TCU_TorqueRequest`).
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum TorqueRequest {
    None,
    /// Do not exceed this torque, N m.
    Limit(f64),
    /// Control the engine speed to this, rpm.
    Speed(f64),
}

/// Selector positions, as coded on the bus (0 P, 1 R, 2 N, 3 D, 4 M).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Selector {
    P = 0,
    R = 1,
    N = 2,
    D = 3,
    M = 4,
}

impl Selector {
    #[must_use]
    pub fn from_code(code: f64) -> Option<Self> {
        match code.round() as i64 {
            0 => Some(Self::P),
            1 => Some(Self::R),
            2 => Some(Self::N),
            3 => Some(Self::D),
            4 => Some(Self::M),
            _ => None,
        }
    }

    /// From its letter, as cycle files write it: `P`, `R`, `N`, `D` or `M`.
    #[must_use]
    pub fn from_letter(letter: &str) -> Option<Self> {
        match letter {
            "P" => Some(Self::P),
            "R" => Some(Self::R),
            "N" => Some(Self::N),
            "D" => Some(Self::D),
            "M" => Some(Self::M),
            _ => None,
        }
    }

    /// Its letter.
    #[must_use]
    pub fn letter(self) -> &'static str {
        ["P", "R", "N", "D", "M"][self as usize]
    }
}

/// Phases of a shift (the bus coding of `ShiftPhase`).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Phase {
    None = 0,
    TorqueOffClutchOpen = 1,
    Synchronize = 2,
    ClutchClose = 3,
}

/// Gear as the strategy sees it: an index into the gearbox's gear pairs.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Gear {
    Neutral,
    Forward(usize),
    Reverse,
}

impl Gear {
    /// Bus coding: 0 N, 1..6, 7 R.
    #[must_use]
    pub fn code(self) -> u8 {
        match self {
            Self::Neutral => 0,
            Self::Forward(k) => k as u8 + 1,
            Self::Reverse => 7,
        }
    }
}
