//! The TCU node's J1939-73 diagnostics (a J1939 contract only): DM1 every
//! second and when the active DTCs change, answers to Requests (PGN 59904)
//! for DM1, DM2, DM3 and DM11 and for the parameter groups the TCU sends,
//! and a negative Acknowledgement to a request to the TCU for any other.
//! A long answer to one node goes by the connection mode, to all by BAM.

use super::{DmStats, Node};
use crate::bus::Frame;
use crate::can::j1939::dm::{self, List};
use crate::can::j1939::{self, GLOBAL};

impl Node {
    /// Sends a parameter group from the TCU: one frame up to 8 bytes, else
    /// by the transport protocol (to `dest`, or [`GLOBAL`] by BAM).
    fn send_group(&mut self, dest: u8, pgn: u32, data: Vec<u8>) {
        let (Some(c), Some(tp)) = (&self.claim, &mut self.transport) else {
            return;
        };
        if data.len() <= 8 {
            self.pending.push(Frame {
                id: j1939::id(6, pgn, dest, c.settings.source_address),
                data,
                fd: false,
            });
        } else {
            tp.send(dest, pgn, data);
        }
    }

    /// DM1 when due: every second, and at once when the active DTCs change.
    pub(super) fn dm_frames(&mut self, now_s: f64) {
        let Some(state) = &self.dm else {
            return;
        };
        let same = dm::dtcs(&self.dtcs, List::Active)
            .map(|(s, f, _)| (s, f))
            .eq(state.last_active.iter().copied());
        if same && now_s + 1e-9 < state.next_dm1_s {
            return;
        }
        let active = dm::dtcs(&self.dtcs, List::Active)
            .map(|(s, f, _)| (s, f))
            .collect();
        let data = dm::payload(&self.dtcs, List::Active);
        if let Some(state) = &mut self.dm {
            state.last_active = active;
            state.next_dm1_s = now_s + dm::DM1_PERIOD_S;
            state.stats.dm1_sent += 1;
        }
        self.send_group(GLOBAL, dm::PGN_DM1, data);
    }

    fn dm_count(&mut self, count: impl FnOnce(&mut DmStats)) {
        if let Some(state) = &mut self.dm {
            count(&mut state.stats);
        }
    }

    /// A Request from `from` for `pgn`, to the TCU (`to_us`) or to all.
    pub(super) fn on_request(&mut self, from: u8, to_us: bool, pgn: u32) {
        if self.dm.is_none() {
            return;
        }
        let answer_to = if to_us { from } else { GLOBAL };
        let ack = |control| dm::acknowledgement(control, from, pgn);
        match pgn {
            dm::PGN_DM1 => {
                self.dm_count(|s| s.dm1_sent += 1);
                let data = dm::payload(&self.dtcs, List::Active);
                self.send_group(answer_to, pgn, data);
            }
            dm::PGN_DM2 => {
                self.dm_count(|s| s.dm2_sent += 1);
                let data = dm::payload(&self.dtcs, List::PreviouslyActive);
                self.send_group(answer_to, pgn, data);
            }
            dm::PGN_DM3 | dm::PGN_DM11 => {
                self.dm_count(|s| s.clears += 1);
                if pgn == dm::PGN_DM3 {
                    self.dtcs.clear_inactive();
                } else {
                    // Every DTC, as UDS's 0x14 with group 0xFFFFFF.
                    let _ = self.dtcs.clear(0xFF_FFFF);
                }
                if to_us {
                    self.send_group(GLOBAL, dm::PGN_ACKNOWLEDGEMENT, ack(0));
                }
            }
            _ => {
                let sent = self.tx.iter_mut().find(|t| {
                    let id = self.db.messages[t.message].id;
                    id.extended && j1939::pgn(id.raw) == pgn
                });
                if let Some(t) = sent {
                    t.requested = true;
                    self.dm_count(|s| s.groups_requested += 1);
                } else if to_us {
                    self.dm_count(|s| s.refused += 1);
                    self.send_group(GLOBAL, dm::PGN_ACKNOWLEDGEMENT, ack(1));
                }
            }
        }
    }
}
