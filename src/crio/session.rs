//! The receiving side of the data frames (`docs/crio-protocol.md` § 5.3) and the client's
//! session states (§ 8), as pure state machines: bytes in, a verdict and counters out.

use super::frame::{CommandFrame, FrameError, SampleFrame};

/// Counters of a link, by the class of § 5.3.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames taken.
    pub accepted: u64,
    /// Frames never received (seq jumps).
    pub lost: u64,
    /// Same seq again.
    pub duplicate: u64,
    /// Older than the newest taken (arrived out of order).
    pub stale: u64,
    /// Another session's.
    pub wrong_session: u64,
    /// Wrong size.
    pub truncated: u64,
    /// Bad magic.
    pub bad_magic: u64,
    /// Bad version.
    pub bad_version: u64,
    /// Wrong kind or count.
    pub wrong_kind: u64,
    /// CRC mismatch.
    pub bad_crc: u64,
    /// From another address than the peer's (not counted as received).
    pub foreign: u64,
    /// A seq beyond anything the link can have lost (more than [`SampleReceiver`]'s bound
    /// past the newest): a protocol error, never a gap.
    pub jumped: u64,
}

impl LinkStats {
    fn count(&mut self, e: FrameError) {
        match e {
            FrameError::Truncated => self.truncated += 1,
            FrameError::BadMagic => self.bad_magic += 1,
            FrameError::BadVersion => self.bad_version += 1,
            FrameError::WrongKind => self.wrong_kind += 1,
            FrameError::BadCrc => self.bad_crc += 1,
        }
    }

    /// Frames refused for their bytes (size, magic, version, kind, CRC).
    pub fn malformed(&self) -> u64 {
        self.truncated + self.bad_magic + self.bad_version + self.wrong_kind + self.bad_crc
    }

    /// These counters plus `o`'s (a closed session's added to the totals).
    pub fn plus(&self, o: &LinkStats) -> LinkStats {
        LinkStats {
            accepted: self.accepted + o.accepted,
            lost: self.lost + o.lost,
            duplicate: self.duplicate + o.duplicate,
            stale: self.stale + o.stale,
            wrong_session: self.wrong_session + o.wrong_session,
            truncated: self.truncated + o.truncated,
            bad_magic: self.bad_magic + o.bad_magic,
            bad_version: self.bad_version + o.bad_version,
            wrong_kind: self.wrong_kind + o.wrong_kind,
            bad_crc: self.bad_crc + o.bad_crc,
            foreign: self.foreign + o.foreign,
            jumped: self.jumped + o.jumped,
        }
    }
}

/// Maps each session's sample seq (from 0) onto the client's one continuing sequence (§ 8):
/// the first session as it is; each later one after the last seq taken, `skip` seqs on, so
/// that the outage between sessions is one gap of that length downstream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqMap {
    base: u64,
    last: Option<u64>,
    /// Seqs skipped at reconnects so far.
    pub outage: u64,
}

impl SeqMap {
    /// A new session begins; the outage before it cost `skip` samples (at least 1, so every
    /// session change is a gap).
    pub fn new_session(&mut self, skip: u64) {
        let skip = skip.max(1);
        if let Some(l) = self.last {
            self.base = l.saturating_add(1).saturating_add(skip);
            self.outage += skip;
        }
    }

    /// Whether a seq has been mapped yet.
    pub fn started(&self) -> bool {
        self.last.is_some()
    }

    /// The client's seq of this session's `seq`, without taking it.
    pub fn peek(&self, seq: u64) -> u64 {
        self.base.saturating_add(seq)
    }

    /// The client's seq of this session's `seq` (never below one already returned).
    pub fn map(&mut self, seq: u64) -> u64 {
        let s = self.base.saturating_add(seq);
        self.last = Some(self.last.map_or(s, |l| l.max(s)));
        s
    }
}

/// What became of one received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Taken; `gap` frames before it were lost.
    Accepted {
        /// Frames skipped since the previous one.
        gap: u64,
    },
    /// The same seq as one taken.
    Duplicate,
    /// A seq further ahead of the newest than the link can have lost: refused.
    Jump {
        /// The newest seq taken (none: the session's first frame was expected).
        newest: Option<u64>,
        /// The frame's seq.
        seq: u64,
    },
    /// Older than the newest taken.
    Stale,
    /// Another session's frame.
    WrongSession,
    /// Refused for its bytes.
    Malformed(FrameError),
}

/// Seq ordering of one session's frames: the newest seq taken so far.
#[derive(Debug, Clone, Copy, Default)]
struct Order {
    newest: Option<u64>,
}

impl Order {
    fn judge(&mut self, seq: u64, max_gap: u64, stats: &mut LinkStats) -> Verdict {
        let gap = self
            .newest
            .map_or(Some(seq), |n| seq.checked_sub(n)?.checked_sub(1));
        if gap.is_some_and(|g| g > max_gap) {
            stats.jumped += 1;
            return Verdict::Jump {
                newest: self.newest,
                seq,
            };
        }
        match self.newest {
            Some(n) if seq == n => {
                stats.duplicate += 1;
                Verdict::Duplicate
            }
            Some(n) if seq < n => {
                stats.stale += 1;
                Verdict::Stale
            }
            prev => {
                // the first frame of a session is seq 0; frames before it count as lost
                let gap = prev.map_or(seq, |n| seq - n - 1);
                self.newest = Some(seq);
                stats.accepted += 1;
                stats.lost += gap;
                Verdict::Accepted { gap }
            }
        }
    }
}

/// The client's receiver of sample frames for one session.
#[derive(Debug, Clone)]
pub struct SampleReceiver {
    session: u64,
    n: usize,
    max_gap: u64,
    order: Order,
    /// Counters.
    pub stats: LinkStats,
}

impl SampleReceiver {
    /// Frames of `session` carrying `n` inputs; a seq more than `max_gap` past the newest is
    /// refused as [`Verdict::Jump`] (the link is declared lost after [`LOST_AFTER_MS`] without
    /// a frame, so no real gap is longer than that many ticks: use a second's worth).
    pub fn new(session: u64, n: usize, max_gap: u64) -> Self {
        SampleReceiver {
            session,
            n,
            max_gap,
            order: Order::default(),
            stats: LinkStats::default(),
        }
    }

    /// Judges one datagram; the frame comes back only when accepted.
    pub fn receive(&mut self, bytes: &[u8]) -> (Verdict, Option<SampleFrame>) {
        let f = match SampleFrame::decode(bytes, self.n) {
            Ok(f) => f,
            Err(e) => {
                self.stats.count(e);
                return (Verdict::Malformed(e), None);
            }
        };
        if f.session != self.session {
            self.stats.wrong_session += 1;
            return (Verdict::WrongSession, None);
        }
        let v = self.order.judge(f.seq, self.max_gap, &mut self.stats);
        (v, matches!(v, Verdict::Accepted { .. }).then_some(f))
    }
}

/// The box's choice of command per tick: the newest valid one received since the last tick
/// (highest `ack_seq`, ties by `seq`), never one older than a command already applied.
#[derive(Debug, Clone)]
pub struct CommandSelector {
    session: u64,
    n: usize,
    /// The newest sample seq the box has sent: no command can answer a later one.
    sent: Option<u64>,
    applied: Option<(u64, u64)>,
    pending: Option<CommandFrame>,
    /// Counters.
    pub stats: LinkStats,
}

impl CommandSelector {
    /// Commands of `session` carrying `n` outputs.
    pub fn new(session: u64, n: usize) -> Self {
        CommandSelector {
            session,
            n,
            sent: None,
            applied: None,
            pending: None,
            stats: LinkStats::default(),
        }
    }

    /// Offers one datagram.
    pub fn receive(&mut self, bytes: &[u8]) -> Verdict {
        let c = match CommandFrame::decode(bytes, self.n) {
            Ok(c) => c,
            Err(e) => {
                self.stats.count(e);
                return Verdict::Malformed(e);
            }
        };
        if c.session != self.session {
            self.stats.wrong_session += 1;
            return Verdict::WrongSession;
        }
        if self.sent.is_none_or(|s| c.ack_seq > s) {
            // it answers a sample not sent yet: taking it would block every real one after it
            self.stats.jumped += 1;
            return Verdict::Jump {
                newest: self.sent,
                seq: c.ack_seq,
            };
        }
        let key = (c.ack_seq, c.seq);
        let newest = self.pending.map(|p| (p.ack_seq, p.seq)).max(self.applied);
        match newest {
            Some(k) if key == k => {
                self.stats.duplicate += 1;
                Verdict::Duplicate
            }
            Some(k) if key < k => {
                self.stats.stale += 1;
                Verdict::Stale
            }
            _ => {
                self.stats.accepted += 1;
                self.pending = Some(c);
                Verdict::Accepted { gap: 0 }
            }
        }
    }

    /// The box sent the frame of sample `seq`: commands may answer it from now on.
    pub fn sent(&mut self, seq: u64) {
        self.sent = Some(seq);
    }

    /// The `ack_seq` of the command waiting for the next tick, if any.
    pub fn peek_ack(&self) -> Option<u64> {
        self.pending.map(|c| c.ack_seq)
    }

    /// At a tick: the command to apply now, if a newer one arrived since the last tick.
    pub fn take(&mut self) -> Option<CommandFrame> {
        let c = self.pending.take()?;
        self.applied = Some((c.ack_seq, c.seq));
        Some(c)
    }
}

/// The client's view of the session (§ 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClientState {
    /// Opening the control connection.
    Connecting,
    /// `HELLO` sent, waiting for `ACCEPT` or `REJECT`.
    HelloSent,
    /// Accepted as this session; `START` not yet sent.
    Accepted {
        /// Session id.
        session: u64,
    },
    /// Sample frames flow.
    Started {
        /// Session id.
        session: u64,
    },
    /// Link lost or refused: close, report, reconnect.
    Lost,
}

/// What happened on the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClientEvent {
    /// The TCP connection is open and `HELLO` went out.
    HelloSent,
    /// `ACCEPT` with this session id.
    Accept(u64),
    /// `REJECT`.
    Reject,
    /// `START` went out.
    StartSent,
    /// No sample frame for this long while started [ms].
    Silence(u64),
    /// A protocol error or the connection closed.
    Closed,
}

/// Silence after which a started link counts as lost [ms].
pub const LOST_AFTER_MS: u64 = 1000;

impl ClientState {
    /// The state after `ev`; anything unexpected in a state is a protocol error → `Lost`.
    pub fn on(self, ev: ClientEvent) -> ClientState {
        use ClientEvent as E;
        use ClientState as S;
        match (self, ev) {
            (_, E::Closed) | (_, E::Reject) => S::Lost,
            (S::Connecting, E::HelloSent) => S::HelloSent,
            (S::HelloSent, E::Accept(s)) if s != 0 => S::Accepted { session: s },
            (S::Accepted { session }, E::StartSent) => S::Started { session },
            (S::Started { .. }, E::Silence(ms)) if ms >= LOST_AFTER_MS => S::Lost,
            (s @ S::Started { .. }, E::Silence(_)) => s,
            (S::Lost, E::HelloSent) => S::HelloSent, // reconnected
            _ => S::Lost,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::frame::{MAX_FRAME, SampleFrame};
    use super::*;

    fn frame(session: u64, seq: u64, buf: &mut [u8]) -> usize {
        let mut f = SampleFrame::new(session, 5);
        f.seq = seq;
        f.encode(buf)
    }

    #[test]
    fn sample_order_gaps_duplicates_and_stale_frames_are_counted_exactly() {
        let mut r = SampleReceiver::new(7, 5, 10_000);
        let mut b = [0u8; MAX_FRAME];
        let mut feed = |r: &mut SampleReceiver, s: u64, seq: u64| {
            let n = frame(s, seq, &mut b);
            r.receive(&b[..n]).0
        };
        assert_eq!(feed(&mut r, 7, 0), Verdict::Accepted { gap: 0 });
        assert_eq!(feed(&mut r, 7, 1), Verdict::Accepted { gap: 0 });
        assert_eq!(feed(&mut r, 7, 4), Verdict::Accepted { gap: 2 });
        assert_eq!(feed(&mut r, 7, 3), Verdict::Stale, "reordered: 3 after 4");
        assert_eq!(feed(&mut r, 7, 4), Verdict::Duplicate);
        assert_eq!(
            feed(&mut r, 6, 5),
            Verdict::WrongSession,
            "the previous session's frame"
        );
        let n = frame(7, 5, &mut b);
        b[20] ^= 0x10;
        assert_eq!(r.receive(&b[..n]).0, Verdict::Malformed(FrameError::BadCrc));
        assert_eq!(
            r.receive(&b[..n - 2]).0,
            Verdict::Malformed(FrameError::Truncated)
        );
        let s = r.stats;
        assert_eq!(
            (s.accepted, s.lost, s.stale, s.duplicate, s.wrong_session),
            (3, 2, 1, 1, 1)
        );
        assert_eq!((s.bad_crc, s.truncated, s.malformed()), (1, 1, 2));
        // accounting: taken + lost = the seq range seen
        assert_eq!(s.accepted + s.lost, 4 + 1);
    }

    #[test]
    fn a_seq_jump_beyond_a_second_of_frames_is_refused_never_a_gap() {
        let mut r = SampleReceiver::new(7, 5, 10_000);
        let mut b = [0u8; MAX_FRAME];
        let mut feed = |r: &mut SampleReceiver, seq: u64| {
            let n = frame(7, seq, &mut b);
            r.receive(&b[..n]).0
        };
        assert_eq!(feed(&mut r, 0), Verdict::Accepted { gap: 0 });
        assert_eq!(
            feed(&mut r, 10_001),
            Verdict::Accepted { gap: 10_000 },
            "a second: a gap"
        );
        assert_eq!(
            feed(&mut r, u64::MAX - 9),
            Verdict::Jump {
                newest: Some(10_001),
                seq: u64::MAX - 9
            }
        );
        assert_eq!(
            feed(&mut r, 10_002),
            Verdict::Accepted { gap: 0 },
            "the order is kept"
        );
        assert_eq!(
            (r.stats.jumped, r.stats.lost, r.stats.accepted),
            (1, 10_000, 3)
        );
        let mut r2 = SampleReceiver::new(7, 5, 100);
        assert!(
            matches!(feed(&mut r2, 101), Verdict::Jump { newest: None, .. }),
            "a first frame far from 0"
        );
        assert_eq!(feed(&mut r2, 100), Verdict::Accepted { gap: 100 });
    }

    fn command(session: u64, seq: u64, ack: u64, buf: &mut [u8]) -> usize {
        let mut c = CommandFrame::new(session, 5);
        c.seq = seq;
        c.ack_seq = ack;
        c.counts[0] = ack as i16;
        c.encode(buf)
    }

    #[test]
    fn the_box_applies_the_newest_command_and_never_an_older_one_after_it() {
        let mut sel = CommandSelector::new(3, 5);
        let mut b = [0u8; MAX_FRAME];
        let mut offer = |sel: &mut CommandSelector, seq, ack| {
            let n = command(3, seq, ack, &mut b);
            sel.receive(&b[..n])
        };
        assert!(
            matches!(offer(&mut sel, 0, 0), Verdict::Jump { newest: None, .. }),
            "no sample sent yet: nothing to answer"
        );
        sel.sent(13);
        assert!(
            matches!(offer(&mut sel, 9, u64::MAX), Verdict::Jump { .. }),
            "an answer to a sample never sent would block every later command"
        );
        assert_eq!(sel.take(), None, "nothing yet");
        offer(&mut sel, 0, 10);
        offer(&mut sel, 2, 12);
        assert_eq!(
            offer(&mut sel, 1, 11),
            Verdict::Stale,
            "older than the pending one"
        );
        assert_eq!(sel.take().map(|c| c.ack_seq), Some(12));
        assert_eq!(
            sel.take(),
            None,
            "no newer command since the last tick: hold"
        );
        assert_eq!(
            offer(&mut sel, 1, 11),
            Verdict::Stale,
            "older than the applied one"
        );
        assert_eq!(offer(&mut sel, 2, 12), Verdict::Duplicate);
        offer(&mut sel, 3, 13);
        assert_eq!(sel.take().map(|c| c.counts[0]), Some(13));
        assert_eq!((sel.stats.accepted, sel.stats.jumped), (3, 2));
    }

    #[test]
    fn sessions_continue_one_sequence_with_each_outage_one_gap() {
        let mut m = SeqMap::default();
        m.new_session(500); // the first session: no outage before it
        assert_eq!((m.map(0), m.map(1), m.map(7)), (0, 1, 7));
        m.new_session(300);
        assert_eq!(m.map(0), 7 + 1 + 300, "seqs 8 … 307 are the outage");
        assert_eq!(
            m.map(2),
            310,
            "a frame lost in the new session is a gap of its own"
        );
        m.new_session(0);
        assert_eq!(m.map(0), 312, "even an instant reconnect leaves one seq");
        assert_eq!(m.outage, 301);
    }

    #[test]
    fn client_states_follow_the_documented_transitions() {
        use ClientEvent as E;
        use ClientState as S;
        let s = S::Connecting
            .on(E::HelloSent)
            .on(E::Accept(9))
            .on(E::StartSent);
        assert_eq!(s, S::Started { session: 9 });
        assert_eq!(s.on(E::Silence(200)), s, "a short silence is no loss");
        assert_eq!(s.on(E::Silence(LOST_AFTER_MS)), S::Lost);
        assert_eq!(s.on(E::Closed), S::Lost);
        assert_eq!(S::HelloSent.on(E::Reject), S::Lost);
        assert_eq!(
            S::HelloSent.on(E::Accept(0)),
            S::Lost,
            "session 0 is invalid"
        );
        assert_eq!(
            S::Connecting.on(E::StartSent),
            S::Lost,
            "START before ACCEPT"
        );
        assert_eq!(S::Lost.on(E::HelloSent), S::HelloSent, "reconnect");
    }
}

#[cfg(test)]
mod random_input {
    use super::super::control::Control;
    use super::super::frame::{MAX_FRAME, SampleFrame};
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn random_and_mutated_bytes_never_panic_and_are_all_classified() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
        let mut good = [0u8; MAX_FRAME];
        let mut f = SampleFrame::new(1, 5);
        f.seq = 3;
        let len = f.encode(&mut good);
        let mut r = SampleReceiver::new(1, 5, 10_000);
        let mut sel = CommandSelector::new(1, 5);
        sel.sent(u64::MAX - 1);
        let mut seen = 0u64;
        for i in 0..200_000 {
            let mut b = [0u8; MAX_FRAME + 8];
            let n = if i % 2 == 0 {
                // a valid frame with 1–4 random byte changes and a random length
                b[..len].copy_from_slice(&good[..len]);
                for _ in 0..rng.random_range(1..5) {
                    let at = rng.random_range(0..len);
                    b[at] = rng.random();
                }
                rng.random_range(len - 2..len + 2)
            } else {
                let n = rng.random_range(0..b.len());
                rng.fill(&mut b[..n]);
                n
            };
            r.receive(&b[..n]);
            sel.receive(&b[..n]);
            let _ = Control::read(&mut &b[..n]);
            seen += 1;
        }
        let s = r.stats;
        let classified =
            s.accepted + s.duplicate + s.stale + s.wrong_session + s.jumped + s.malformed();
        assert_eq!(
            classified, seen,
            "every datagram lands in exactly one class"
        );
        assert!(s.bad_crc > 10_000 && s.truncated > 10_000, "{s:?}");
        assert!(
            s.accepted <= 1,
            "a mutated frame passing the CRC is a 1-in-4-billion event"
        );
    }
}
