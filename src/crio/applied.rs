//! What the box applied (`docs/crio-protocol.md` §§ 5.1, 6): the client's mirror of the box's
//! outputs, rebuilt from each sample frame's `applied_ack` and status bits and the commands
//! the client sent, so that a log records what reached the structure — the command the box
//! applied (not the one the client meant), quantised as the box quantises it, zero before the
//! session's first command, and the watchdog's ramp to zero while the box is latched.
//! Pure: frames and sent commands in, counts out; no allocation.

use super::frame::{MAX_IO, SampleFrame, status};

/// Commands remembered by `ack_seq`, direct-mapped (`ack % REMEMBERED`). A box names a
/// command it applied before the client reads the frame that says so; a client catching up
/// after a stall (its socket holding up to ~16 000 frames) sends that many commands in the
/// meantime, so the memory spans a socket's worth of frames.
pub const REMEMBERED: usize = 16_384;

/// The outputs during one tick, as the box drove them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AppliedCounts {
    /// Output counts, in map order.
    pub counts: [i16; MAX_IO],
    /// The box applied something other than the command answering the previous sample (it
    /// held an older one, had none yet, or its watchdog held the outputs).
    pub not_the_answer: bool,
    /// Status bit 2: the watchdog (or a closing session) ramps or holds the outputs at zero.
    pub watchdog: bool,
    /// Status bit 3: emergency stop; the outputs are zero.
    pub estop: bool,
    /// `applied_ack` named a command this mirror does not remember (a box that broke the
    /// newest-command rule): the outputs are those of the last command it knew.
    pub unknown: bool,
}

/// The mirror of one session's outputs.
#[derive(Debug, Clone)]
pub struct BoxOutputs {
    n: usize,
    ramp: u16,
    /// Per slot: the `ack_seq` held there (u64::MAX: none).
    acks: Vec<u64>,
    /// Per slot: its `n` counts.
    counts: Vec<i16>,
    /// The counts of the command the box applies now (before any ramp).
    held: [i16; MAX_IO],
    applied_ack: u64,
    /// The session seq of the first tick of the running ramp.
    ramp_from: Option<u64>,
    /// Frames whose `applied_ack` was not remembered.
    pub unknown: u64,
}

/// The count at the `i`-th tick of a ramp of `r` ticks from `c` (§ 6): c·(r − i)/r, rounded
/// toward zero; 0 from the r-th tick on.
pub fn ramp_count(c: i16, i: u64, r: u16) -> i16 {
    let r = r.max(1) as i64;
    let left = (r - (i.min(r as u64) as i64)).max(0);
    ((c as i64 * left) / r) as i16
}

impl BoxOutputs {
    /// A session with `n` outputs and a watchdog ramp of `ramp` ticks: every output at 0.
    /// Allocates its memory here, once.
    pub fn new(n: usize, ramp: u16) -> Self {
        let n = n.min(MAX_IO);
        BoxOutputs {
            n,
            ramp,
            acks: vec![u64::MAX; REMEMBERED],
            counts: vec![0; REMEMBERED * n],
            held: [0; MAX_IO],
            applied_ack: u64::MAX,
            ramp_from: None,
            unknown: 0,
        }
    }

    /// A command went out answering sample `ack` (session seq) with these counts.
    pub fn sent(&mut self, ack: u64, counts: &[i16]) {
        let slot = (ack % REMEMBERED as u64) as usize;
        self.acks[slot] = ack;
        let n = self.n.min(counts.len());
        self.counts[slot * self.n..slot * self.n + n].copy_from_slice(&counts[..n]);
    }

    /// The box's `FAULT` named the tick at which it tripped: a ramp seen from a later frame
    /// (the trip's own frame lost) is counted from there.
    pub fn tripped_at(&mut self, seq: u64) {
        if let Some(from) = self.ramp_from.as_mut() {
            *from = (*from).min(seq);
        }
    }

    fn remembered(&self, ack: u64) -> Option<[i16; MAX_IO]> {
        let slot = (ack % REMEMBERED as u64) as usize;
        (ack != u64::MAX && self.acks[slot] == ack).then(|| {
            let mut c = [0; MAX_IO];
            c[..self.n].copy_from_slice(&self.counts[slot * self.n..(slot + 1) * self.n]);
            c
        })
    }

    /// The outputs during the tick of `f` (an accepted frame of this session).
    pub fn on_frame(&mut self, f: &SampleFrame) -> AppliedCounts {
        let mut unknown = false;
        if f.applied_ack != self.applied_ack {
            match self.remembered(f.applied_ack) {
                Some(c) => self.held = c,
                None if f.applied_ack == u64::MAX => self.held = [0; MAX_IO],
                None => {
                    unknown = true;
                    self.unknown += 1;
                }
            }
            self.applied_ack = f.applied_ack;
        }
        let watchdog = f.status & status::WATCHDOG != 0;
        let estop = f.status & status::ESTOP != 0;
        let mut counts = self.held;
        if watchdog {
            let from = *self.ramp_from.get_or_insert(f.seq);
            let i = f.seq.saturating_sub(from) + 1;
            for c in &mut counts[..self.n] {
                *c = ramp_count(*c, i, self.ramp);
            }
        } else {
            self.ramp_from = None;
        }
        if estop {
            counts = [0; MAX_IO];
        }
        let answered = f.seq > 0 && f.applied_ack.checked_add(1) == Some(f.seq);
        AppliedCounts {
            counts,
            not_the_answer: f.seq > 0 && (!answered || watchdog || estop),
            watchdog,
            estop,
            unknown,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two(a: &AppliedCounts) -> [i16; 2] {
        [a.counts[0], a.counts[1]]
    }

    fn frame(seq: u64, ack: u64, st: u32) -> SampleFrame {
        let mut f = SampleFrame::new(1, 5);
        (f.seq, f.applied_ack, f.status) = (seq, ack, st);
        f
    }

    #[test]
    fn the_mirror_follows_the_box_command_by_command_and_through_a_ramp() {
        let mut m = BoxOutputs::new(2, 4);
        let a = m.on_frame(&frame(0, u64::MAX, 0));
        assert_eq!((two(&a), a.not_the_answer), ([0, 0], false), "nothing yet");
        m.sent(0, &[1000, -1000]);
        let a = m.on_frame(&frame(1, 0, 0));
        assert_eq!((two(&a), a.not_the_answer), ([1000, -1000], false));
        // the command answering 1 arrived late: the box held the one answering 0
        m.sent(1, &[2000, -2000]);
        let a = m.on_frame(&frame(2, 0, 0));
        assert_eq!((two(&a), a.not_the_answer), ([1000, -1000], true));
        let a = m.on_frame(&frame(3, 1, 0));
        assert_eq!(two(&a), [2000, -2000], "applied one tick late");
        // a trip at tick 4 with the outputs of ack 1: c·(4 − i)/4 toward zero, then 0
        m.sent(3, &[7, 7]);
        let ramp: Vec<[i16; 2]> = (4..10)
            .map(|s| {
                let a = m.on_frame(&frame(s, 1, status::WATCHDOG));
                assert!(a.watchdog && a.not_the_answer);
                [a.counts[0], a.counts[1]]
            })
            .collect();
        assert_eq!(
            ramp,
            [
                [1500, -1500],
                [1000, -1000],
                [500, -500],
                [0, 0],
                [0, 0],
                [0, 0]
            ]
        );
        // START cleared the latch: the newest command again
        let a = m.on_frame(&frame(10, 3, 0));
        assert_eq!((two(&a), a.watchdog), ([7, 7], false));
        assert_eq!(m.unknown, 0);
        let a = m.on_frame(&frame(11, 999, 0));
        assert!(a.unknown && two(&a) == [7, 7], "an ack never sent");
        // a client catching up after a stall: 10 000 commands out before the frame naming
        // the first of them is read
        for k in 100..10_100 {
            m.sent(k, &[k as i16, 0]);
        }
        assert_eq!(two(&m.on_frame(&frame(10_100, 100, 0))), [100, 0]);
        assert_eq!(m.unknown, 1);
    }

    #[test]
    fn a_ramp_whose_first_frame_was_lost_counts_from_the_faults_seq() {
        let mut m = BoxOutputs::new(1, 10);
        m.sent(0, &[1000]);
        m.on_frame(&frame(1, 0, 0));
        // the trip was at 2, its frame lost; frame 3 is the first seen with the bit
        m.tripped_at(2); // no ramp yet: ignored
        let a = m.on_frame(&frame(3, 0, status::WATCHDOG));
        assert_eq!(a.counts[0], 900, "counted from 3 until the FAULT says 2");
        m.tripped_at(2);
        assert_eq!(m.on_frame(&frame(4, 0, status::WATCHDOG)).counts[0], 700);
        assert_eq!(ramp_count(-32768, 1, 3), -21845, "toward zero");
        assert_eq!(ramp_count(5, 0, 0), 5, "a ramp of 0 ticks is one tick");
    }
}
