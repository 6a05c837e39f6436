//! The J1939-21 transport protocol: parameter groups longer than 8 bytes
//! as a TP.CM announcement and TP.DT packets of 7 bytes. Pure.
//!
//! Receiving: broadcasts (BAM) and the connection mode addressed to the
//! TCU (RTS/CTS: it answers CTS, then End of Message Acknowledgement, or
//! Abort on a sequence error) are reassembled.
//!
//! Sending ([`Transport::send`]): to the global address as a broadcast
//! (a BAM announcement, then the packets 100 ms apart, within J1939-21's 50..200 ms);
//! to one node by the connection mode (RTS, the packets each CTS asks for,
//! until its End of Message Acknowledgement; Abort after T3 without an
//! answer, T4 after a CTS that holds). One group at a time per destination;
//! the others wait in order, a newer copy of a waiting group replacing it.

use crate::bus::Frame;
use crate::dbc::FrameId;

use super::{
    GLOBAL, PGN_TP_CM, PGN_TP_DT, destination, id, pgn, pgn_bytes, pgn_from_bytes, source,
};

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
/// The sender's: T3 for a CTS or acknowledgement after packets (or the
/// RTS), T4 after a CTS that holds the connection (0 packets), s.
const T3_S: f64 = 1.25;
const T4_S: f64 = 1.05;
/// A broadcast's packets are this far apart, s: J1939-21 wants 50..200 ms
/// on the wire; the middle leaves 50 ms each way for the scheduler's
/// jitter (in the QEMU/TCG VM on a loaded host, 60 ms apart in the node's
/// time measured 49..71 ms on the wire).
pub const BAM_INTERVAL_S: f64 = 0.1;
/// Groups waiting to be sent; more are dropped (counted).
const MAX_QUEUED: usize = 8;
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

/// One group being sent.
#[derive(Clone, Debug)]
struct Outgoing {
    /// [`GLOBAL`] for a broadcast.
    dest: u8,
    pgn: u32,
    data: Vec<u8>,
    packets: u8,
    /// The announcement (BAM or RTS) went out.
    announced: bool,
    next_seq: u8,
    /// The last packet the receiver's CTS allows (a connection).
    window_end: u8,
    /// Waiting for the receiver (a connection): a CTS or the acknowledgement.
    waiting: bool,
    /// The next packet of a broadcast is due, or the wait ends, s.
    due_s: f64,
}

impl Outgoing {
    fn broadcast(&self) -> bool {
        self.dest == GLOBAL
    }
}

/// Transport counts, for the summary.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TransportStats {
    pub completed: u64,
    /// Announcements refused, sequence errors, aborts by the sender.
    pub aborted: u64,
    pub timed_out: u64,
    /// Groups sent whole: broadcasts, and connections acknowledged.
    pub sent: u64,
    /// Groups not sent whole: aborted by the receiver, timed out (T3, T4),
    /// or dropped from a full queue.
    pub send_failed: u64,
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
    outgoing: Vec<Outgoing>,
    queue: std::collections::VecDeque<(u8, u32, Vec<u8>)>,
    pub stats: TransportStats,
}

impl Transport {
    #[must_use]
    pub fn new(address: u8) -> Self {
        Self {
            address,
            sessions: Vec::new(),
            outgoing: Vec::new(),
            queue: std::collections::VecDeque::new(),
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
        let group = pgn_from_bytes([data[5], data[6], data[7]]);
        let start = match data[0] {
            CM_BAM => !connection,
            CM_RTS => connection,
            CM_ABORT => {
                if let Some(i) = slot.filter(|&i| self.sessions[i].pgn == group) {
                    self.sessions.swap_remove(i);
                    self.stats.aborted += 1;
                }
                if let Some(i) = self.sending_to(source, group).filter(|_| connection) {
                    self.outgoing.swap_remove(i);
                    self.stats.send_failed += 1;
                }
                return;
            }
            CM_CTS | CM_EOMA if connection => {
                self.on_answer(now_s, source, group, data);
                return;
            }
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

    fn sending_to(&self, dest: u8, pgn: u32) -> Option<usize> {
        self.outgoing
            .iter()
            .position(|o| o.dest == dest && o.pgn == pgn)
    }

    /// A receiver's CTS or End of Message Acknowledgement for a group we send.
    fn on_answer(&mut self, now_s: f64, from: u8, group: u32, data: &[u8]) {
        let Some(i) = self.sending_to(from, group) else {
            return;
        };
        let o = &mut self.outgoing[i];
        if data[0] == CM_EOMA {
            self.outgoing.swap_remove(i);
            self.stats.sent += 1;
            return;
        }
        let (n, next) = (data[1], data[2]);
        if n == 0 {
            // Hold: the receiver asks us to wait.
            o.waiting = true;
            o.due_s = now_s + T4_S;
        } else if (1..=o.packets).contains(&next) {
            o.next_seq = next;
            o.window_end = next.saturating_add(n - 1).min(o.packets);
            o.waiting = false;
        }
    }

    /// Queues a parameter group longer than 8 bytes (at most
    /// [`MAX_TP_BYTES`]) for `dest` ([`GLOBAL`]: a broadcast); sent by
    /// [`Transport::poll`]. Returns `false` when refused (size or a full queue).
    pub fn send(&mut self, dest: u8, pgn: u32, data: Vec<u8>) -> bool {
        if !(9..=MAX_TP_BYTES).contains(&data.len()) {
            self.stats.send_failed += 1;
            return false;
        }
        if let Some(q) = self.queue.iter_mut().find(|q| q.0 == dest && q.1 == pgn) {
            q.2 = data;
            return true;
        }
        if self.queue.len() >= MAX_QUEUED {
            self.stats.send_failed += 1;
            return false;
        }
        self.queue.push_back((dest, pgn, data));
        true
    }

    /// Groups being sent or waiting.
    #[must_use]
    pub fn sending(&self) -> usize {
        self.outgoing.len() + self.queue.len()
    }

    fn dt(&self, o: &Outgoing, seq: u8) -> Frame {
        let start = usize::from(seq - 1) * 7;
        let mut data = vec![0xFF; 8];
        data[0] = seq;
        let chunk = &o.data[start..(start + 7).min(o.data.len())];
        data[1..=chunk.len()].copy_from_slice(chunk);
        Frame {
            id: id(7, PGN_TP_DT, o.dest, self.address),
            data,
            fd: false,
        }
    }

    /// Advances the groups being sent at `now_s` (announcements, packets,
    /// time-outs); the frames go to `out`.
    fn poll_sending(&mut self, now_s: f64, out: &mut Vec<Frame>) {
        // Start what waits, one group per destination at a time.
        let mut k = 0;
        while k < self.queue.len() {
            let dest = self.queue[k].0;
            if self.outgoing.iter().any(|o| o.dest == dest) {
                k += 1;
                continue;
            }
            let Some((dest, pgn, data)) = self.queue.remove(k) else {
                break;
            };
            self.outgoing.push(Outgoing {
                dest,
                pgn,
                packets: data.len().div_ceil(7) as u8,
                data,
                announced: false,
                next_seq: 1,
                window_end: 0,
                waiting: false,
                due_s: now_s,
            });
        }
        let mut i = 0;
        while i < self.outgoing.len() {
            let o = &self.outgoing[i];
            let size = o.data.len() as u16;
            let (size_lo, size_hi) = (size as u8, (size >> 8) as u8);
            let mut done = false;
            if !o.announced {
                let control = if o.broadcast() { CM_BAM } else { CM_RTS };
                out.push(self.cm(o.dest, [control, size_lo, size_hi, o.packets, 0xFF], o.pgn));
                let o = &mut self.outgoing[i];
                o.announced = true;
                o.waiting = !o.broadcast();
                o.due_s = now_s + if o.broadcast() { BAM_INTERVAL_S } else { T3_S };
            } else if o.broadcast() {
                if now_s + 1e-9 >= o.due_s {
                    out.push(self.dt(o, o.next_seq));
                    let o = &mut self.outgoing[i];
                    o.next_seq += 1;
                    o.due_s = now_s + BAM_INTERVAL_S;
                    done = o.next_seq > o.packets;
                    if done {
                        self.stats.sent += 1;
                    }
                }
            } else if o.waiting {
                if now_s > o.due_s {
                    out.push(self.abort(o.dest, ABORT_TIMEOUT, o.pgn));
                    self.stats.send_failed += 1;
                    done = true;
                }
            } else {
                for seq in o.next_seq..=o.window_end {
                    out.push(self.dt(o, seq));
                }
                let o = &mut self.outgoing[i];
                o.next_seq = o.window_end + 1;
                o.waiting = true;
                o.due_s = now_s + T3_S;
            }
            if done {
                self.outgoing.swap_remove(i);
            } else {
                i += 1;
            }
        }
    }

    /// Sends what is due of the groups being sent, and ends reassemblies
    /// whose sender fell silent (T1 between packets, T2 after a CTS), with
    /// an Abort for a connection.
    pub fn poll(&mut self, now_s: f64, out: &mut Vec<Frame>) {
        self.poll_sending(now_s, out);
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

    /// Feeds `frames` to `tp` at `now_s`; what it answers, and a group it
    /// completed.
    fn feed(tp: &mut Transport, now_s: f64, frames: &[Frame]) -> (Vec<Frame>, Option<Frame>) {
        let mut out = Vec::new();
        let mut done = None;
        for f in frames {
            if let TpOutcome::Complete(g) = tp.on_frame(now_s, f.id, &f.data, &mut out) {
                done = Some(g);
            }
        }
        (out, done)
    }

    #[test]
    fn a_broadcast_goes_out_as_bam_with_packets_100_ms_apart() {
        let mut tp = Transport::new(3);
        let d: Vec<u8> = (1..=10).collect();
        assert!(tp.send(GLOBAL, 0xFECA, d.clone()));
        let mut out = Vec::new();
        tp.poll(0.0, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id.raw, 0x1CEC_FF03, "TP.CM to all from 0x03");
        assert_eq!(out[0].data, [CM_BAM, 10, 0, 2, 0xFF, 0xCA, 0xFE, 0x00]);
        tp.poll(0.099, &mut out);
        assert_eq!(out.len(), 1, "no packet before 100 ms");
        tp.poll(0.1, &mut out);
        tp.poll(0.19, &mut out);
        assert_eq!(out.len(), 2, "the next one 100 ms after");
        tp.poll(0.2, &mut out);
        assert_eq!(out[1].id.raw, 0x1CEB_FF03);
        assert_eq!(out[1].data, [1, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(out[2].data, [2, 8, 9, 10, 0xFF, 0xFF, 0xFF, 0xFF]);
        assert_eq!((tp.stats.sent, tp.sending()), (1, 0));
        // A receiver reassembles it.
        let (answers, group) = feed(&mut Transport::new(0xF9), 0.1, &out);
        assert!(answers.is_empty());
        assert_eq!(group.map(|g| (g.id.raw, g.data)), Some((0x18FE_CA03, d)));
    }

    #[test]
    fn a_connection_sends_what_each_cts_asks_until_acknowledged() {
        let mut tp = Transport::new(3);
        let d: Vec<u8> = (0..20).collect();
        tp.send(0xF9, 0xFECB, d.clone());
        let mut out = Vec::new();
        tp.poll(0.0, &mut out);
        assert_eq!(out[0].id.raw, 0x1CEC_F903, "RTS to 0xF9");
        assert_eq!(out[0].data, [CM_RTS, 20, 0, 3, 0xFF, 0xCB, 0xFE, 0x00]);
        // The receiver: one packet per CTS.
        let cts = |n: u8, next: u8| Frame {
            id: ext(0x1CEC_03F9),
            data: vec![CM_CTS, n, next, 0xFF, 0xFF, 0xCB, 0xFE, 0x00],
            fd: false,
        };
        let (_, none) = feed(&mut tp, 0.01, &[cts(1, 1)]);
        assert!(none.is_none());
        out.clear();
        tp.poll(0.01, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].id.raw, out[0].data[0]), (0x1CEB_F903, 1));
        out.clear();
        tp.poll(0.5, &mut out);
        assert!(out.is_empty(), "waits for the next CTS");
        // A hold, then the rest (and packet 2 again).
        feed(&mut tp, 0.6, &[cts(0, 0)]);
        tp.poll(1.6, &mut out);
        assert!(out.is_empty(), "held within T4");
        feed(&mut tp, 1.6, &[cts(2, 2)]);
        tp.poll(1.6, &mut out);
        assert_eq!(out.iter().map(|f| f.data[0]).collect::<Vec<_>>(), [2, 3]);
        let eoma = Frame {
            id: ext(0x1CEC_03F9),
            data: vec![CM_EOMA, 20, 0, 3, 0xFF, 0xCB, 0xFE, 0x00],
            fd: false,
        };
        feed(&mut tp, 1.7, &[eoma]);
        assert_eq!((tp.stats.sent, tp.sending()), (1, 0));
        // With our own receiver at the other end, in one exchange.
        let mut rx = Transport::new(0xF9);
        tp.send(0xF9, 0xFECB, d.clone());
        let (mut to_rx, mut group) = (Vec::new(), None);
        for k in 0..4 {
            let now = 2.0 + f64::from(k) * 0.01;
            tp.poll(now, &mut to_rx);
            let (answers, g) = feed(&mut rx, now, &to_rx);
            to_rx.clear();
            group = group.or(g);
            feed(&mut tp, now, &answers);
        }
        assert_eq!(group.map(|g| g.data), Some(d));
        assert_eq!(tp.stats.sent, 2, "acknowledged");
    }

    #[test]
    fn a_silent_or_aborting_receiver_ends_the_connection() {
        let mut tp = Transport::new(3);
        let mut out = Vec::new();
        tp.send(0xF9, 0xFECB, vec![0; 12]);
        tp.poll(0.0, &mut out);
        tp.poll(T3_S, &mut out);
        assert_eq!(out.len(), 1, "within T3");
        tp.poll(T3_S + 0.01, &mut out);
        assert_eq!(out[1].id.raw, 0x1CEC_F903);
        assert_eq!(out[1].data[..2], [CM_ABORT, ABORT_TIMEOUT]);
        assert_eq!((tp.stats.send_failed, tp.sending()), (1, 0));
        // An Abort by the receiver.
        tp.send(0xF9, 0xFECB, vec![0; 12]);
        tp.poll(2.0, &mut out);
        let abort = Frame {
            id: ext(0x1CEC_03F9),
            data: vec![CM_ABORT, ABORT_BUSY, 0xFF, 0xFF, 0xFF, 0xCB, 0xFE, 0x00],
            fd: false,
        };
        feed(&mut tp, 2.1, &[abort]);
        assert_eq!((tp.stats.send_failed, tp.sending()), (2, 0));
        // One group per destination at a time; a newer copy replaces a waiting one.
        tp.send(GLOBAL, 0xFECA, vec![1; 10]);
        tp.send(GLOBAL, 0xFECA, vec![2; 10]);
        tp.send(GLOBAL, 0xFECB, vec![3; 10]);
        assert_eq!(tp.sending(), 2);
        out.clear();
        tp.poll(3.0, &mut out);
        assert_eq!(out.len(), 1, "one broadcast at a time");
        for k in 1..=4 {
            tp.poll(3.0 + f64::from(k) * BAM_INTERVAL_S, &mut out);
        }
        assert_eq!(out[1].data[1], 2, "the newer copy");
        assert_eq!(out[3].data[..1], [CM_BAM], "then the next group");
        assert!(
            !tp.send(GLOBAL, 0xFECA, vec![0; 8]),
            "short groups are not the transport's"
        );
    }
}
