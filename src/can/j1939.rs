//! J1939 on the TCU's node: 29-bit identifiers matched by parameter group
//! number (PGN) whatever the priority and the sender (and, for PDU1 groups,
//! the destination), and the address claim of J1939-81 done in the
//! application. Pure.
//!
//! Address claim: at start-up the node sends Address Claimed (PGN 60928)
//! with its NAME from its source address, and again on a Request (PGN
//! 59904) for PGN 60928 to it or to all. When another node claims the same
//! address with a NAME of higher priority (numerically lower), the TCU has
//! lost it: it sends Cannot Claim Address (from the null address 254) and
//! transmits nothing else. A claim of lower priority is answered with our
//! own claim.
//!
//! Transport protocol (J1939-21, [`transport`]): parameter groups longer
//! than 8 bytes (EC1, the engine configuration, coming in; DM1 and DM2 going
//! out) as a TP.CM announcement and TP.DT packets, by broadcast (BAM) or by
//! the connection mode (RTS/CTS). [`dm`]: the DTC memory as J1939-73's
//! diagnostic messages. [`Requester`] asks for a parameter group (Request,
//! PGN 59904) until it arrives; other requests are the node's to answer.

use serde::Deserialize;

use crate::bus::Frame;
use crate::dbc::FrameId;

/// J1939 settings of a skin (`[j1939]`).
#[derive(Copy, Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct J1939Settings {
    /// The TCU's source address (0x03: transmission #1).
    pub source_address: u8,
    /// The 64-bit NAME of J1939-81 sent in the address claim.
    pub name: u64,
    /// The engine reference torque (SPN 544), N m, assumed until the
    /// engine's EC1 gives it: percent torques (`percent_of_reference`
    /// conversions) are of this. Default none (a skin with such a
    /// conversion must set it).
    pub reference_torque_nm: Option<f64>,
}

/// PGN 59904, Request.
pub const PGN_REQUEST: u32 = 0xEA00;
/// PGN 60928, Address Claimed (and Cannot Claim from address 254).
pub const PGN_ADDRESS_CLAIMED: u32 = 0xEE00;
/// PGN 60416, TP.CM (transport connection management).
pub const PGN_TP_CM: u32 = 0xEC00;
/// PGN 60160, TP.DT (transport data).
pub const PGN_TP_DT: u32 = 0xEB00;
/// PGN 65251, EC1 (engine configuration 1), sent by the transport protocol.
pub const PGN_EC1: u32 = 0xFEE3;
/// The null address.
pub const NULL_ADDRESS: u8 = 0xFE;
/// The global (broadcast) address.
pub const GLOBAL: u8 = 0xFF;

/// The PGN of a 29-bit identifier (PDU1: destination address cleared).
#[must_use]
pub fn pgn(raw: u32) -> u32 {
    let p = (raw >> 8) & 0x3_FFFF;
    if (p >> 8) & 0xFF < 240 {
        p & 0x3_FF00
    } else {
        p
    }
}

/// The sender's source address.
#[must_use]
pub fn source(raw: u32) -> u8 {
    raw as u8
}

/// The destination of a PDU1 identifier (`None` for PDU2, broadcast).
#[must_use]
pub fn destination(raw: u32) -> Option<u8> {
    ((raw >> 16) & 0xFF < 240).then_some((raw >> 8) as u8)
}

/// What receive matching uses: an extended ID reduced to its PGN (11-bit
/// IDs unchanged).
#[must_use]
pub fn key(id: FrameId) -> FrameId {
    if id.extended {
        FrameId {
            raw: pgn(id.raw) << 8,
            extended: true,
        }
    } else {
        id
    }
}

/// The kernel filter mask (within `CAN_EFF_MASK`) that matches an extended
/// ID by PGN.
#[must_use]
pub fn pgn_mask(raw: u32) -> u32 {
    if destination(raw).is_some() {
        0x03FF_0000
    } else {
        0x03FF_FF00
    }
}

/// A 29-bit identifier from its parts (`dest` is ignored for PDU2 groups).
#[must_use]
pub fn id(priority: u32, pgn: u32, dest: u8, source: u8) -> FrameId {
    let dest = if (pgn >> 8) & 0xFF < 240 { dest } else { 0 };
    FrameId {
        raw: (priority << 26) | ((pgn | u32::from(dest)) << 8) | u32::from(source),
        extended: true,
    }
}

/// The claim state.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Claim {
    /// A claim is to be sent.
    Pending,
    Claimed,
    /// Another node holds the address; `cannot_claim_sent` once sent.
    Lost {
        cannot_claim_sent: bool,
    },
}

/// Address claim of one node.
#[derive(Clone, Debug)]
pub struct AddressClaim {
    pub settings: J1939Settings,
    state: Claim,
    /// Claims sent (start-up, answers to requests and to contenders).
    pub claims_sent: u64,
}

impl AddressClaim {
    #[must_use]
    pub fn new(settings: J1939Settings) -> Self {
        Self {
            settings,
            state: Claim::Pending,
            claims_sent: 0,
        }
    }

    #[must_use]
    pub fn state(&self) -> Claim {
        self.state
    }

    /// Start (or restart) the claim: sent with the next frames.
    pub fn start(&mut self) {
        if self.state == Claim::Claimed {
            self.state = Claim::Pending;
        }
    }

    /// The node may transmit its application messages.
    #[must_use]
    pub fn may_transmit(&self) -> bool {
        !matches!(self.state, Claim::Lost { .. })
    }

    /// The IDs the claim needs to hear (requests and claims, by PGN).
    #[must_use]
    pub fn rx_ids(&self) -> [FrameId; 2] {
        [
            id(6, PGN_REQUEST, GLOBAL, 0),
            id(6, PGN_ADDRESS_CLAIMED, GLOBAL, 0),
        ]
    }

    /// Handles a frame if it is a request for claims or a claim; returns
    /// whether it was one (other requests are the application's).
    pub fn on_frame(&mut self, frame_id: FrameId, data: &[u8]) -> bool {
        if !frame_id.extended {
            return false;
        }
        let raw = frame_id.raw;
        let ours = self.settings.source_address;
        match pgn(raw) {
            PGN_REQUEST => {
                let asks = data.len() >= 3
                    && pgn_from_bytes([data[0], data[1], data[2]]) == PGN_ADDRESS_CLAIMED;
                let to_us = destination(raw).is_some_and(|d| d == ours || d == GLOBAL);
                if asks && to_us {
                    if let Claim::Lost { .. } = self.state {
                        self.state = Claim::Lost {
                            cannot_claim_sent: false,
                        };
                    } else {
                        self.state = Claim::Pending;
                    }
                }
                asks
            }
            PGN_ADDRESS_CLAIMED => {
                if source(raw) == ours && data.len() == 8 {
                    let theirs = u64::from_le_bytes(data.try_into().unwrap_or([0xFF; 8]));
                    if theirs < self.settings.name {
                        self.state = Claim::Lost {
                            cannot_claim_sent: false,
                        };
                    } else if theirs > self.settings.name && self.may_transmit() {
                        self.state = Claim::Pending;
                    }
                }
                true
            }
            _ => false,
        }
    }

    /// Appends the claim (or Cannot Claim) frame that is due.
    pub fn due(&mut self, out: &mut Vec<Frame>) {
        let name = self.settings.name.to_le_bytes().to_vec();
        match self.state {
            Claim::Pending => {
                out.push(Frame {
                    id: id(6, PGN_ADDRESS_CLAIMED, GLOBAL, self.settings.source_address),
                    data: name,
                    fd: false,
                });
                self.claims_sent += 1;
                self.state = Claim::Claimed;
            }
            Claim::Lost {
                cannot_claim_sent: false,
            } => {
                out.push(Frame {
                    id: id(6, PGN_ADDRESS_CLAIMED, GLOBAL, NULL_ADDRESS),
                    data: name,
                    fd: false,
                });
                self.state = Claim::Lost {
                    cannot_claim_sent: true,
                };
            }
            _ => {}
        }
    }
}

/// The three bytes of a PGN in a request or an announcement, low first.
fn pgn_bytes(pgn: u32) -> [u8; 3] {
    [pgn as u8, (pgn >> 8) as u8, (pgn >> 16) as u8]
}

/// The PGN of three bytes, low first (the inverse of `pgn_bytes`).
#[must_use]
pub fn pgn_from_bytes(b: [u8; 3]) -> u32 {
    u32::from(b[0]) | (u32::from(b[1]) << 8) | (u32::from(b[2]) << 16)
}

pub mod dm;
pub mod transport;

/// Asks for a parameter group (a global Request, so that a long answer
/// comes as a broadcast) every `interval_s` until it is answered.
#[derive(Clone, Debug)]
pub struct Requester {
    pub pgn: u32,
    interval_s: f64,
    next_s: f64,
    answered: bool,
    /// Requests sent.
    pub sent: u64,
}

impl Requester {
    #[must_use]
    pub fn new(pgn: u32, interval_s: f64) -> Self {
        Self {
            pgn,
            interval_s,
            next_s: 0.0,
            answered: false,
            sent: 0,
        }
    }

    /// The group arrived: no more requests.
    pub fn answered(&mut self) {
        self.answered = true;
    }

    /// Ask again at `now_s` (a restart of the schedule).
    pub fn restart(&mut self, now_s: f64) {
        self.next_s = now_s;
    }

    /// Appends the Request from `source` if one is due.
    pub fn due(&mut self, now_s: f64, source: u8, out: &mut Vec<Frame>) {
        if self.answered || now_s + 1e-9 < self.next_s {
            return;
        }
        out.push(Frame {
            id: id(6, PGN_REQUEST, GLOBAL, source),
            data: pgn_bytes(self.pgn).to_vec(),
            fd: false,
        });
        self.sent += 1;
        self.next_s = now_s + self.interval_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: J1939Settings = J1939Settings {
        source_address: 3,
        name: 0x8000_0300_0000_0010,
        reference_torque_nm: None,
    };

    #[test]
    fn pgns_whatever_priority_sender_and_destination() {
        // EEC1 from the engine (0x00) at priority 3, and from address 0x01 at 6.
        assert_eq!(pgn(0x0CF0_0400), 61444);
        assert_eq!(pgn(0x18F0_0401), 61444);
        // TSC1 (PDU1) to 0x00 and to 0x01: the same PGN 0.
        assert_eq!(pgn(0x0C00_0003), 0);
        assert_eq!(pgn(0x0C00_0103), 0);
        assert_eq!(destination(0x0C00_0103), Some(1));
        assert_eq!(destination(0x0CF0_0400), None);
        let k = |raw| {
            key(FrameId {
                raw,
                extended: true,
            })
        };
        assert_eq!(k(0x0CF0_0400), k(0x18F0_0401));
        assert_ne!(k(0x0CF0_0400), k(0x0CF0_0300));
        assert_eq!(pgn_mask(0x0C00_0003), 0x03FF_0000);
        assert_eq!(pgn_mask(0x0CF0_0400), 0x03FF_FF00);
    }

    #[test]
    fn claims_at_start_answers_requests_and_yields_to_a_higher_priority_name() {
        let mut c = AddressClaim::new(S);
        let mut out = Vec::new();
        c.due(&mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id.raw, 0x18EE_FF03);
        assert_eq!(out[0].data, S.name.to_le_bytes().to_vec());
        out.clear();
        c.due(&mut out);
        assert!(out.is_empty(), "claimed once");
        // A global request for PGN 60928 (from the tool at 0xF9).
        assert!(c.on_frame(
            FrameId {
                raw: 0x18EA_FFF9,
                extended: true
            },
            &[0x00, 0xEE, 0x00]
        ));
        c.due(&mut out);
        assert_eq!(out.len(), 1, "answered");
        out.clear();
        // A contender of lower priority (higher NAME): we claim again.
        let claim = |name: u64| {
            (
                FrameId {
                    raw: 0x18EE_FF03,
                    extended: true,
                },
                name.to_le_bytes(),
            )
        };
        let (i, d) = claim(S.name + 1);
        c.on_frame(i, &d);
        c.due(&mut out);
        assert_eq!(out.len(), 1);
        assert!(c.may_transmit());
        out.clear();
        // One of higher priority: we lose and say so from the null address.
        let (i, d) = claim(S.name - 1);
        c.on_frame(i, &d);
        assert!(!c.may_transmit());
        c.due(&mut out);
        assert_eq!(out[0].id.raw, 0x18EE_FFFE);
        out.clear();
        c.due(&mut out);
        assert!(out.is_empty(), "Cannot Claim sent once");
    }

    #[test]
    fn requests_repeat_until_answered() {
        let mut r = Requester::new(PGN_EC1, 5.0);
        let mut out = Vec::new();
        r.due(0.0, 3, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id.raw, 0x18EA_FF03, "a global request from 0x03");
        assert_eq!(out[0].data, [0xE3, 0xFE, 0x00]);
        r.due(4.9, 3, &mut out);
        assert_eq!(out.len(), 1);
        r.due(5.0, 3, &mut out);
        assert_eq!(out.len(), 2, "again after 5 s");
        r.answered();
        r.due(20.0, 3, &mut out);
        assert_eq!(out.len(), 2);
    }
}
