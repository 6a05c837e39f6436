//! The J1939-21 transport protocol: parameter groups longer than 8 bytes
//! as a TP.CM announcement and TP.DT packets of 7 bytes. Pure.
//!
//! Receiving: broadcasts (BAM) and the connection mode addressed to the
//! TCU (RTS/CTS: it answers CTS, then End of Message Acknowledgement, or
//! Abort on a sequence error) are reassembled.

use crate::bus::Frame;
use crate::dbc::FrameId;

use super::{GLOBAL, PGN_TP_CM, PGN_TP_DT, destination, id, pgn, pgn_bytes, source};

/// TP.CM control bytes (J1939-21).
const CM_RTS: u8 = 0x10;
const CM_CTS: u8 = 0x11;
const CM_EOMA: u8 = 0x13;
const CM_BAM: u8 = 0x20;
const CM_ABORT: u8 = 0xFF;
/// Abort reasons.
const ABORT_BUSY: u8 = 1;
const ABORT_TIMEOUT: u8 = 3;
const ABORT_BAD_SEQUENCE: u8 = 7;
/// The receiver's time-outs: T1 between data packets, T2 after a CTS, s.
const T1_S: f64 = 0.75;
const T2_S: f64 = 1.25;
/// The largest parameter group the transport carries, bytes.
pub const MAX_TP_BYTES: usize = 1785;
/// Reassemblies held at once (one per sender and kind); more are refused.
const MAX_SESSIONS: usize = 8;

/// One reassembly in progress.
#[derive(Clone, Debug)]
struct Session {
    source: u8,
    /// Connection mode (RTS/CTS, addressed to us) rather than a broadcast.
    connection: bool,
    pgn: u32,
    size: usize,
    packets: u8,
    next_seq: u8,
    /// The last sequence number the current CTS allows.
    window_end: u8,
    max_per_cts: u8,
    /// A CTS was sent and its first packet has not come (time-out T2).
    after_cts: bool,
    data: Vec<u8>,
    last_s: f64,
}

/// Transport counts, for the summary.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TransportStats {
    pub completed: u64,
    /// Announcements refused, sequence errors, aborts by the sender.
    pub aborted: u64,
    pub timed_out: u64,
}

/// What a frame was to the transport protocol.
#[derive(Clone, Debug, PartialEq)]
pub enum TpOutcome {
    /// Not TP.CM or TP.DT.
    NotTransport,
    /// Taken (or not for us).
    Consumed,
    /// The last packet of a parameter group: the group as one frame with
    /// the sender's address (priority 6).
    Complete(Frame),
}

/// The receiving side of the J1939 transport protocol. Pure.
#[derive(Clone, Debug)]
pub struct Transport {
    address: u8,
    sessions: Vec<Session>,
    pub stats: TransportStats,
}

impl Transport {
    #[must_use]
    pub fn new(address: u8) -> Self {
        Self {
            address,
            sessions: Vec::new(),
            stats: TransportStats::default(),
        }
    }

    /// The IDs to hear (TP.CM and TP.DT, by PGN).
    #[must_use]
    pub fn rx_ids() -> [FrameId; 2] {
        [id(7, PGN_TP_CM, GLOBAL, 0), id(7, PGN_TP_DT, GLOBAL, 0)]
    }

    fn cm(&self, to: u8, bytes: [u8; 5], pgn: u32) -> Frame {
        let mut data = bytes.to_vec();
        data.extend_from_slice(&pgn_bytes(pgn));
        Frame {
            id: id(7, PGN_TP_CM, to, self.address),
            data,
            fd: false,
        }
    }

    fn cts(&self, s: &Session) -> Frame {
        let n = (s.packets - s.next_seq + 1).min(s.max_per_cts);
        self.cm(s.source, [CM_CTS, n, s.next_seq, 0xFF, 0xFF], s.pgn)
    }

    fn abort(&self, to: u8, reason: u8, pgn: u32) -> Frame {
        self.cm(to, [CM_ABORT, reason, 0xFF, 0xFF, 0xFF], pgn)
    }

    /// Handles one received frame at `now_s`; answers (CTS, End of Message
    /// Acknowledgement, Abort) go to `out`.
    pub fn on_frame(
        &mut self,
        now_s: f64,
        frame_id: FrameId,
        data: &[u8],
        out: &mut Vec<Frame>,
    ) -> TpOutcome {
        if !frame_id.extended {
            return TpOutcome::NotTransport;
        }
        let raw = frame_id.raw;
        let kind = pgn(raw);
        if kind != PGN_TP_CM && kind != PGN_TP_DT {
            return TpOutcome::NotTransport;
        }
        let connection = match destination(raw) {
            Some(d) if d == self.address => true,
            Some(GLOBAL) => false,
            _ => return TpOutcome::Consumed,
        };
        let source = source(raw);
        if data.len() < 8 {
            self.stats.aborted += 1;
            return TpOutcome::Consumed;
        }
        let slot = self
            .sessions
            .iter()
            .position(|s| s.source == source && s.connection == connection);
        if kind == PGN_TP_CM {
            self.on_cm(now_s, source, connection, slot, data, out);
            return TpOutcome::Consumed;
        }
        let Some(i) = slot else {
            return TpOutcome::Consumed;
        };
        let s = &mut self.sessions[i];
        if data[0] != s.next_seq {
            let s = self.sessions.swap_remove(i);
            self.stats.aborted += 1;
            if connection {
                out.push(self.abort(source, ABORT_BAD_SEQUENCE, s.pgn));
            }
            return TpOutcome::Consumed;
        }
        let take = (s.size - s.data.len()).min(7);
        s.data.extend_from_slice(&data[1..=take]);
        s.last_s = now_s;
        s.after_cts = false;
        if s.next_seq < s.packets {
            let window_done = connection && s.next_seq == s.window_end;
            s.next_seq += 1;
            if window_done {
                s.window_end = s.next_seq - 1 + s.max_per_cts.min(s.packets - s.next_seq + 1);
                s.after_cts = true;
                let f = self.cts(&self.sessions[i]);
                out.push(f);
            }
            return TpOutcome::Consumed;
        }
        let s = self.sessions.swap_remove(i);
        self.stats.completed += 1;
        if connection {
            let size = s.size as u16;
            out.push(self.cm(
                source,
                [CM_EOMA, size as u8, (size >> 8) as u8, s.packets, 0xFF],
                s.pgn,
            ));
        }
        TpOutcome::Complete(Frame {
            id: id(6, s.pgn, self.address, source),
            data: s.data,
            fd: false,
        })
    }

    fn on_cm(
        &mut self,
        now_s: f64,
        source: u8,
        connection: bool,
        slot: Option<usize>,
        data: &[u8],
        out: &mut Vec<Frame>,
    ) {
        let size = usize::from(data[1]) | (usize::from(data[2]) << 8);
        let packets = data[3];
        let group = u32::from(data[5]) | (u32::from(data[6]) << 8) | (u32::from(data[7]) << 16);
        let start = match data[0] {
            CM_BAM => !connection,
            CM_RTS => connection,
            CM_ABORT => {
                if let Some(i) = slot {
                    self.sessions.swap_remove(i);
                    self.stats.aborted += 1;
                }
                return;
            }
            // CTS and acknowledgements concern senders; the TCU sends no groups.
            _ => return,
        };
        if !start {
            return;
        }
        // A new announcement ends the sender's previous one.
        if let Some(i) = slot {
            self.sessions.swap_remove(i);
            self.stats.aborted += 1;
        }
        let valid = (9..=MAX_TP_BYTES).contains(&size) && usize::from(packets) == size.div_ceil(7);
        if !valid || self.sessions.len() >= MAX_SESSIONS {
            self.stats.aborted += 1;
            if connection {
                out.push(self.abort(source, ABORT_BUSY, group));
            }
            return;
        }
        let max_per_cts = if data[4] == 0 { 0xFF } else { data[4] };
        let s = Session {
            source,
            connection,
            pgn: group,
            size,
            packets,
            next_seq: 1,
            window_end: max_per_cts.min(packets),
            max_per_cts,
            after_cts: connection,
            data: Vec::with_capacity(size),
            last_s: now_s,
        };
        if connection {
            out.push(self.cts(&s));
        }
        self.sessions.push(s);
    }

    /// Ends reassemblies whose sender fell silent (T1 between packets, T2
    /// after a CTS), with an Abort for a connection.
    pub fn poll(&mut self, now_s: f64, out: &mut Vec<Frame>) {
        let mut k = 0;
        while k < self.sessions.len() {
            let s = &self.sessions[k];
            let limit = if s.after_cts { T2_S } else { T1_S };
            if now_s - s.last_s > limit {
                let s = self.sessions.swap_remove(k);
                self.stats.timed_out += 1;
                if s.connection {
                    out.push(self.abort(s.source, ABORT_TIMEOUT, s.pgn));
                }
            } else {
                k += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ext(raw: u32) -> FrameId {
        FrameId {
            raw,
            extended: true,
        }
    }

    /// A parameter group cut into TP.DT packets (7 bytes each, 0xFF fill).
    fn packets(payload: &[u8]) -> Vec<[u8; 8]> {
        payload
            .chunks(7)
            .enumerate()
            .map(|(k, c)| {
                let mut p = [0xFF; 8];
                p[0] = k as u8 + 1;
                p[1..=c.len()].copy_from_slice(c);
                p
            })
            .collect()
    }

    fn ec1() -> Vec<u8> {
        (0..39u8).map(|b| b.wrapping_mul(7)).collect()
    }

    #[test]
    fn a_broadcast_is_reassembled_with_the_senders_address() {
        let mut tp = Transport::new(3);
        let mut out = Vec::new();
        let d = ec1();
        // BAM from the engine (0x00): 39 bytes, 6 packets, PGN 65251.
        let bam = [CM_BAM, 39, 0, 6, 0xFF, 0xE3, 0xFE, 0x00];
        assert_eq!(
            tp.on_frame(0.0, ext(0x1CEC_FF00), &bam, &mut out),
            TpOutcome::Consumed
        );
        let p = packets(&d);
        for (k, pk) in p.iter().enumerate() {
            let r = tp.on_frame(0.05 * k as f64, ext(0x1CEB_FF00), pk, &mut out);
            if k + 1 < p.len() {
                assert_eq!(r, TpOutcome::Consumed);
            } else {
                let TpOutcome::Complete(f) = r else {
                    panic!("{r:?}")
                };
                assert_eq!(f.id.raw, 0x18FE_E300, "EC1 from 0x00");
                assert_eq!(f.data, d);
            }
        }
        assert!(out.is_empty(), "a broadcast is not answered");
        assert_eq!(tp.stats.completed, 1);
        // Frames that are not the transport protocol pass through.
        assert_eq!(
            tp.on_frame(0.0, ext(0x0CF0_0400), &[0; 8], &mut out),
            TpOutcome::NotTransport
        );
    }

    #[test]
    fn a_connection_to_us_is_answered_with_cts_windows_and_an_acknowledgement() {
        let mut tp = Transport::new(3);
        let mut out = Vec::new();
        let d = ec1();
        // RTS from 0x00 to 0x03: 39 bytes, 6 packets, 2 per CTS.
        let rts = [CM_RTS, 39, 0, 6, 2, 0xE3, 0xFE, 0x00];
        tp.on_frame(0.0, ext(0x1CEC_0300), &rts, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id.raw, 0x1CEC_0003, "CTS from 0x03 to 0x00");
        assert_eq!(out[0].data, [CM_CTS, 2, 1, 0xFF, 0xFF, 0xE3, 0xFE, 0x00]);
        out.clear();
        let p = packets(&d);
        let mut done = None;
        for (k, pk) in p.iter().enumerate() {
            if let TpOutcome::Complete(f) = tp.on_frame(0.01, ext(0x1CEB_0300), pk, &mut out) {
                done = Some(f);
            }
            if k == 1 || k == 3 {
                assert_eq!(out.len(), 1, "CTS after packet {}", k + 1);
                assert_eq!(out[0].data[..3], [CM_CTS, 2, k as u8 + 2]);
                out.clear();
            }
        }
        let f = done.expect("complete");
        assert_eq!(f.id.raw, 0x18FE_E300);
        assert_eq!(f.data, d);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].data, [CM_EOMA, 39, 0, 6, 0xFF, 0xE3, 0xFE, 0x00]);
    }

    #[test]
    fn sequence_errors_time_outs_and_strangers_end_a_reassembly() {
        let mut tp = Transport::new(3);
        let mut out = Vec::new();
        let p = packets(&ec1());
        let bam = [CM_BAM, 39, 0, 6, 0xFF, 0xE3, 0xFE, 0x00];
        tp.on_frame(0.0, ext(0x1CEC_FF00), &bam, &mut out);
        tp.on_frame(0.0, ext(0x1CEB_FF00), &p[0], &mut out);
        // Packet 3 after 1: the broadcast is dropped, silently.
        tp.on_frame(0.0, ext(0x1CEB_FF00), &p[2], &mut out);
        assert_eq!(tp.stats.aborted, 1);
        for pk in &p[3..] {
            assert_eq!(
                tp.on_frame(0.0, ext(0x1CEB_FF00), pk, &mut out),
                TpOutcome::Consumed
            );
        }
        assert!(out.is_empty());
        // A connection with a sequence error is aborted (reason 7).
        let rts = [CM_RTS, 39, 0, 6, 0xFF, 0xE3, 0xFE, 0x00];
        tp.on_frame(0.0, ext(0x1CEC_0300), &rts, &mut out);
        out.clear();
        tp.on_frame(0.0, ext(0x1CEB_0300), &p[1], &mut out);
        assert_eq!(out[0].data[..2], [CM_ABORT, ABORT_BAD_SEQUENCE]);
        out.clear();
        // A sender that falls silent: dropped after T1 (broadcast) or T2
        // (a CTS unanswered), with an Abort for the connection.
        tp.on_frame(1.0, ext(0x1CEC_FF00), &bam, &mut out);
        tp.on_frame(1.0, ext(0x1CEC_0300), &rts, &mut out);
        out.clear();
        tp.poll(1.0 + T1_S + 0.01, &mut out);
        assert_eq!(tp.stats.timed_out, 1, "the broadcast after T1");
        assert!(out.is_empty());
        tp.poll(1.0 + T2_S + 0.01, &mut out);
        assert_eq!(tp.stats.timed_out, 2, "the connection after T2");
        assert_eq!(out[0].data[..2], [CM_ABORT, ABORT_TIMEOUT]);
        out.clear();
        // For another node, or a size the transport cannot carry.
        tp.on_frame(2.0, ext(0x1CEC_0500), &rts, &mut out);
        assert!(out.is_empty(), "an RTS to 0x05 is not ours");
        let huge = [CM_RTS, 0xFF, 0xFF, 0xFF, 0xFF, 0xE3, 0xFE, 0x00];
        tp.on_frame(2.0, ext(0x1CEC_0300), &huge, &mut out);
        assert_eq!(out[0].data[..2], [CM_ABORT, ABORT_BUSY]);
    }
}
