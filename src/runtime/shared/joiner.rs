//! The logger's join of samples with the commands that answered them, as a pure state
//! machine: samples arrive in seq order (a jump is a gap, reported before anything after it),
//! commands arrive a little later (or, rarely, earlier: they wait as orphans); a row is ready
//! when its command is there, when `window` newer samples have arrived without it, or on
//! shutdown. Every message costs O(log n) whatever the backlog: orphans are kept in seq order
//! and at most [`Joiner::max_orphans`] of them, the oldest dropped (and counted) first — a
//! logger that fell far behind its commands writes rows without them, it never livelocks.

use crate::ipc::{Command, MAX_CHANNELS, MAX_MODAL, Sample};
use crate::log::Row;
use crate::log::format::KernelRecord;
use std::collections::{BTreeMap, VecDeque};

/// A sample waiting for its command.
#[derive(Debug, Clone, Copy)]
struct Pending {
    s: Sample,
    c: Option<Command>,
}

/// What a received sample was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// The next sample (or the first).
    Next,
    /// Older than expected: a history replay or a duplicate, ignored.
    Stale,
    /// Samples `first … first + len − 1` never arrived; every pending row was moved out first.
    Gap {
        /// First missing seq.
        first: u64,
        /// Missing samples.
        len: u64,
    },
}

/// Samples joined with commands, in seq order.
#[derive(Debug)]
pub struct Joiner {
    window: u64,
    expected: Option<u64>,
    newest: u64,
    pending: VecDeque<Pending>,
    orphans: BTreeMap<u64, Command>,
    /// Orphans dropped: their sample never came within reach.
    pub dropped_orphans: u64,
}

impl Joiner {
    /// `expected`: the seq the log continues with (its last sample on disk + 1), if any;
    /// rows wait at most `window` samples for their command.
    pub fn new(expected: Option<u64>, window: u64) -> Self {
        Joiner {
            window: window.max(1),
            expected,
            newest: 0,
            pending: VecDeque::new(),
            orphans: BTreeMap::new(),
            dropped_orphans: 0,
        }
    }

    /// The most commands kept ahead of their samples.
    pub fn max_orphans(&self) -> usize {
        4 * self.window as usize
    }

    /// Newest sample seq received.
    pub fn newest(&self) -> u64 {
        self.newest
    }

    /// A sample. On a gap, every row pending before it is moved into `out` first (write them,
    /// then the gap record).
    pub fn push_sample(&mut self, s: Sample, out: &mut Vec<Row>) -> Arrival {
        let mut arrival = Arrival::Next;
        if let Some(e) = self.expected {
            if s.seq < e {
                return Arrival::Stale;
            }
            if s.seq > e {
                out.extend(self.pending.drain(..).map(|p| row(&p)));
                arrival = Arrival::Gap {
                    first: e,
                    len: s.seq - e,
                };
            }
        }
        self.expected = Some(s.seq.saturating_add(1));
        self.newest = s.seq;
        // orphans of samples before this one can never be joined: each leaves once
        while let Some(e) = self.orphans.first_entry() {
            if *e.key() >= s.seq {
                break;
            }
            e.remove();
            self.dropped_orphans += 1;
        }
        let c = self.orphans.remove(&s.seq);
        self.pending.push_back(Pending { s, c });
        arrival
    }

    /// A command: joined with its pending sample, or kept for a sample still to come.
    pub fn push_command(&mut self, c: Command) {
        let front = self.pending.front().map_or(u64::MAX, |p| p.s.seq);
        let none_pending = self.pending.is_empty();
        match c
            .seq
            .checked_sub(front)
            .and_then(|i| self.pending.get_mut(i as usize))
        {
            Some(p) if p.s.seq == c.seq => p.c = Some(c),
            _ if c.seq > self.newest || none_pending => {
                self.orphans.insert(c.seq, c);
                if self.orphans.len() > self.max_orphans() {
                    self.orphans.pop_first();
                    self.dropped_orphans += 1;
                }
            }
            _ => {}
        }
    }

    /// Moves the ready rows (all of them when `all`) into `out`, in seq order; returns how many.
    pub fn pop_ready(&mut self, all: bool, out: &mut Vec<Row>) -> u64 {
        let mut n = 0;
        while let Some(p) = self.pending.front() {
            if !(all || p.c.is_some() || p.s.seq + self.window <= self.newest) {
                break;
            }
            if let Some(p) = self.pending.pop_front() {
                out.push(row(&p));
                n += 1;
            }
        }
        n
    }

    /// Rows still waiting.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}

fn row(p: &Pending) -> Row {
    // counts from a peer, bounded by what the payloads hold
    let (na, ns) = (p.s.n_actuators as usize, p.s.n_sensors as usize);
    let (na, ns) = (na.min(MAX_CHANNELS), ns.min(MAX_CHANNELS));
    let nm = p.c.map_or(0, |c| (c.n_modal as usize).min(MAX_MODAL));
    Row {
        seq: p.s.seq,
        t_sample_ns: p.s.t_sample_ns,
        flags: p.s.flags,
        has_command: p.c.is_some(),
        param_version: p.c.map_or(0, |c| c.param_version),
        t_cmd_rx_ns: p.c.map_or(0, |c| c.t_rx_ns),
        t_cmd_tx_ns: p.c.map_or(0, |c| c.t_tx_ns),
        act: p.s.actuators[..na].to_vec(),
        stack: p.s.stack,
        sensors: p.s.sensors[..ns].to_vec(),
        acc: p.s.acc,
        modal_y: p.c.map_or(Vec::new(), |c| c.modal_y[..nm].to_vec()),
        modal_u: p.c.map_or(Vec::new(), |c| c.modal_u[..nm].to_vec()),
        commands: true,
        loop_cycle: p.c.map_or(0, |c| c.cycle),
        cmd: p.c.map_or(vec![0.0; na], |c| c.actuators[..na].to_vec()),
        exc: p.c.map_or(vec![0.0; na], |c| c.excitation[..na].to_vec()),
        kernel: p.c.map(|c| KernelRecord {
            version: c.param_version,
            cycle: c.cycle,
            n_modal: nm,
            limit_v: c.kernel_limit_v,
            state: c.kernel_state(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seq: u64) -> Sample {
        Sample {
            seq,
            n_actuators: 2,
            n_sensors: 2,
            acc: seq as f64,
            ..Sample::zeroed()
        }
    }

    fn command(seq: u64, version: u64) -> Command {
        Command {
            seq,
            param_version: version,
            n_actuators: 2,
            ..Command::zeroed()
        }
    }

    #[test]
    fn rows_wait_for_their_command_in_seq_order() {
        let mut j = Joiner::new(None, 4);
        let mut out = Vec::new();
        for k in 0..3 {
            assert_eq!(j.push_sample(sample(k), &mut out), Arrival::Next);
        }
        j.push_command(command(1, 7));
        assert_eq!(
            j.pop_ready(false, &mut out),
            0,
            "0 waits, 1 must not overtake it"
        );
        j.push_command(command(0, 7));
        assert_eq!(j.pop_ready(false, &mut out), 2);
        assert_eq!(out.iter().map(|r| r.seq).collect::<Vec<_>>(), vec![0, 1]);
        assert!(out.iter().all(|r| r.has_command && r.param_version == 7));
        // a command before its sample is kept and joined on arrival
        j.push_command(command(3, 8));
        j.push_sample(sample(3), &mut out);
        j.push_command(command(2, 8));
        out.clear();
        assert_eq!(j.pop_ready(false, &mut out), 2);
        assert!(out.iter().all(|r| r.has_command));
    }

    #[test]
    fn a_row_without_command_is_written_after_the_window_and_gaps_come_in_order() {
        let mut j = Joiner::new(Some(10), 3);
        let mut out = Vec::new();
        assert_eq!(
            j.push_sample(sample(9), &mut out),
            Arrival::Stale,
            "on disk already"
        );
        assert_eq!(j.push_sample(sample(10), &mut out), Arrival::Next);
        for k in 11..13 {
            j.push_sample(sample(k), &mut out);
        }
        assert_eq!(
            j.pop_ready(false, &mut out),
            0,
            "10 still within the window"
        );
        j.push_sample(sample(13), &mut out);
        assert_eq!(j.pop_ready(false, &mut out), 1);
        assert!(!out[0].has_command && out[0].seq == 10);
        out.clear();
        // a jump: pending rows first, then the gap
        assert_eq!(
            j.push_sample(sample(20), &mut out),
            Arrival::Gap { first: 14, len: 6 }
        );
        assert_eq!(
            out.iter().map(|r| r.seq).collect::<Vec<_>>(),
            vec![11, 12, 13]
        );
        out.clear();
        assert_eq!(j.pop_ready(true, &mut out), 1, "shutdown flushes");
        assert_eq!(j.pending(), 0);
    }

    #[test]
    fn a_backlog_of_commands_costs_bounded_work_and_memory() {
        // the logger descheduled between its sample and command loops: a million commands
        // ahead of the newest sample (this took minutes with a rescan per command)
        let mut j = Joiner::new(None, 2000);
        let mut out = Vec::new();
        j.push_sample(sample(0), &mut out);
        let t = std::time::Instant::now();
        for k in 1..=1_000_000 {
            j.push_command(command(k, 1));
        }
        eprintln!("1e6 commands in {:?}", t.elapsed());
        assert_eq!(j.orphans.len(), j.max_orphans());
        assert_eq!(j.dropped_orphans, 1_000_000 - 8000);
        // the newest 8000 are kept: their samples still join
        j.push_sample(sample(1), &mut out);
        for k in 992_001..=992_003 {
            j.push_sample(sample(k), &mut out);
        }
        j.pop_ready(true, &mut out);
        let joined: Vec<_> = out.iter().map(|r| (r.seq, r.has_command)).collect();
        assert_eq!(
            joined,
            [
                (0, false),
                (1, false),
                (992_001, true),
                (992_002, true),
                (992_003, true)
            ]
        );
    }
}
