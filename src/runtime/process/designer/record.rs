//! What the designer records from the running rig: io's samples joined with the loop's
//! commands by seq ([`Join`], pure), read zero-copy from the sample and command services
//! ([`Stream`]), into the columns an estimate needs ([`Columns`]). A sample seq that never
//! arrived, or a command stream that stopped, is a [`Joined::Gap`]: a recording segment that
//! sees one starts again (a spectrum across a hole would be wrong). A sample the loop did not
//! answer (a deadline miss: io held its last command) is joined with that held command — what
//! io applied is in the sample itself, and the excitation is only the instrument of the
//! estimate, so holding it loses a little correlation, no consistency.

use crate::ipc::services::STREAM_BUFFER as STREAM_BUFFER_LEN;
use crate::ipc::{Command, Endpoints, IpcError, MAX_CHANNELS, Sample};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use std::collections::VecDeque;

/// A joined sample, or a hole.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(clippy::large_enum_variant)] // moved by value, never stored: boxing would allocate per sample
pub enum Joined {
    /// Sample `seq` and the command that answered it.
    Pair(Sample, Command),
    /// Something between the last pair and the next one is missing.
    Gap,
}

/// Samples and commands (each in seq order) joined by seq.
#[derive(Debug, Default)]
pub struct Join {
    samples: VecDeque<Sample>,
    commands: VecDeque<Command>,
    expected: Option<u64>,
    held: Option<Command>,
}

/// Most samples kept waiting for their commands (then the command stream is taken as stopped).
pub const MAX_WAITING: usize = 2 * STREAM_BUFFER_LEN;

impl Join {
    /// A sample from io.
    pub fn push_sample(&mut self, s: Sample) {
        self.samples.push_back(s);
    }

    /// A command from the loop.
    pub fn push_command(&mut self, c: Command) {
        self.commands.push_back(c);
    }

    /// The next joined pair or gap, if one is ready.
    pub fn pop(&mut self) -> Option<Joined> {
        loop {
            let s = *self.samples.front()?;
            if self.expected.is_some_and(|e| s.seq < e) {
                self.samples.pop_front(); // a history replay or a duplicate
                continue;
            }
            if self.expected.is_some_and(|e| s.seq > e) {
                self.expected = Some(s.seq);
                return Some(Joined::Gap);
            }
            let Some(c) = self.commands.front().copied() else {
                if self.samples.len() > MAX_WAITING {
                    self.samples.pop_front();
                    self.expected = None;
                    return Some(Joined::Gap);
                }
                return None;
            };
            if c.seq < s.seq {
                self.commands.pop_front(); // its sample is gone or was never seen
                continue;
            }
            self.samples.pop_front();
            self.expected = Some(s.seq + 1);
            if c.seq > s.seq {
                // not answered (a miss): io held the last command; before the first pair, the
                // two streams are not in step yet (they were read at different moments)
                match self.held {
                    Some(h) => return Some(Joined::Pair(s, h)),
                    None => continue,
                }
            }
            self.commands.pop_front();
            self.held = Some(c);
            return Some(Joined::Pair(s, c));
        }
    }

    /// Forgets everything waiting (after a pause in reading).
    pub fn clear(&mut self) {
        self.samples.clear();
        self.commands.clear();
        self.expected = None;
        self.held = None;
    }
}

/// The rig's sample and command streams, joined.
pub struct Stream {
    samples: Subscriber<ipc::Service, Sample, ()>,
    commands: Subscriber<ipc::Service, Command, ()>,
    join: Join,
}

impl Stream {
    /// Subscribes (zero-copy; the publishers never wait for this reader).
    pub fn new(ep: &Endpoints) -> Result<Self, IpcError> {
        Ok(Stream {
            samples: Endpoints::subscriber(&ep.samples()?, STREAM_BUFFER_LEN)?,
            commands: Endpoints::subscriber(&ep.commands()?, STREAM_BUFFER_LEN)?,
            join: Join::default(),
        })
    }

    /// Reads what arrived and hands every joined pair or gap to `each`; returns the samples
    /// read.
    pub fn poll(&mut self, mut each: impl FnMut(Joined)) -> usize {
        let mut n = 0;
        while let Ok(Some(s)) = self.samples.receive() {
            self.join.push_sample(*s);
            n += 1;
        }
        while let Ok(Some(c)) = self.commands.receive() {
            self.join.push_command(*c);
        }
        while let Some(j) = self.join.pop() {
            each(j);
        }
        n
    }

    /// Throws away everything received so far (before a new recording).
    pub fn discard(&mut self) {
        self.poll(|_| {});
        self.join.clear();
    }
}

/// One recording: per sample the excitation r and actuator signal u of every actuator, every
/// sensor y, the accelerometer and the stack drive.
#[derive(Debug, Clone, Default)]
pub struct Columns {
    /// r per actuator (the command's excitation).
    pub r: Vec<Vec<f64>>,
    /// u per actuator (applied during the sample).
    pub u: Vec<Vec<f64>>,
    /// y per sensor.
    pub y: Vec<Vec<f64>>,
    /// Accelerometer.
    pub acc: Vec<f64>,
    /// Stack drive.
    pub stack: Vec<f64>,
    /// Commands with an actuator at its limit.
    pub saturated: u64,
    /// Indices where the record is discontinuous (a gap, a new excitation, another segment).
    pub breaks: Vec<usize>,
}

impl Columns {
    /// Empty columns for `na` actuators and `ns` sensors, room for `n` samples.
    pub fn new(na: usize, ns: usize, n: usize) -> Self {
        let v = |k: usize| (0..k).map(|_| Vec::with_capacity(n)).collect();
        Columns {
            r: v(na),
            u: v(na),
            y: v(ns),
            acc: Vec::with_capacity(n),
            stack: Vec::with_capacity(n),
            saturated: 0,
            breaks: Vec::new(),
        }
    }

    /// The record is discontinuous here (what follows does not continue what came before).
    pub fn mark_break(&mut self) {
        let n = self.len();
        if n > 0 && self.breaks.last() != Some(&n) {
            self.breaks.push(n);
        }
    }

    /// Samples recorded.
    pub fn len(&self) -> usize {
        self.acc.len()
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.acc.is_empty()
    }

    /// Appends one joined sample; `limit_v`: the active set's saturation (0: none).
    pub fn push(&mut self, s: &Sample, c: &Command, limit_v: f64) {
        let na = self.u.len().min(MAX_CHANNELS);
        for a in 0..na {
            self.r[a].push(c.excitation[a]);
            self.u[a].push(s.actuators[a]);
        }
        for (i, y) in self.y.iter_mut().enumerate() {
            y.push(s.sensors[i]);
        }
        self.acc.push(s.acc);
        self.stack.push(s.stack);
        let at_limit = |v: &f64| limit_v > 0.0 && v.abs() >= limit_v * (1.0 - 1e-9);
        if c.actuators[..na].iter().any(at_limit) {
            self.saturated += 1;
        }
    }

    /// Appends another recording (a break between the two).
    pub fn extend(&mut self, o: &Columns) {
        self.mark_break();
        let at = self.len();
        self.breaks.extend(o.breaks.iter().map(|b| b + at));
        let cat = |a: &mut Vec<Vec<f64>>, b: &[Vec<f64>]| {
            a.iter_mut()
                .zip(b)
                .for_each(|(x, y)| x.extend_from_slice(y))
        };
        cat(&mut self.r, &o.r);
        cat(&mut self.u, &o.u);
        cat(&mut self.y, &o.y);
        self.acc.extend_from_slice(&o.acc);
        self.stack.extend_from_slice(&o.stack);
        self.saturated += o.saturated;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(seq: u64) -> Sample {
        Sample {
            seq,
            ..Sample::zeroed()
        }
    }
    fn c(seq: u64) -> Command {
        Command {
            seq,
            ..Command::zeroed()
        }
    }
    fn drain(j: &mut Join) -> Vec<Option<u64>> {
        std::iter::from_fn(|| j.pop())
            .map(|x| match x {
                Joined::Pair(s, c) if s.seq == c.seq => Some(s.seq),
                Joined::Pair(s, c) => Some(1000 * s.seq + c.seq), // held
                Joined::Gap => None,
            })
            .collect()
    }

    #[test]
    fn pairs_in_order_misses_hold_and_every_lost_sample_is_a_gap() {
        let mut j = Join::default();
        for k in [5, 6, 7, 9, 10] {
            j.push_sample(s(k));
        }
        for k in [3, 5, 6, 7, 9, 10] {
            j.push_command(c(k));
        }
        assert_eq!(
            drain(&mut j),
            [Some(5), Some(6), Some(7), None, Some(9), Some(10)]
        );
        // sample 11 not answered (io held command 10), 12 arrives whole
        j.push_sample(s(11));
        j.push_sample(s(12));
        j.push_command(c(12));
        assert_eq!(drain(&mut j), [Some(11_010), Some(12)]);
        // a command early: waits for its sample
        j.push_command(c(13));
        assert_eq!(drain(&mut j), []);
        j.push_sample(s(13));
        j.push_sample(s(12)); // a replay
        assert_eq!(drain(&mut j), [Some(13)]);
    }

    #[test]
    fn streams_read_at_different_moments_fall_into_step_without_a_gap() {
        let mut j = Join::default();
        for k in 100..110 {
            j.push_sample(s(k));
        }
        for k in 104..112 {
            j.push_command(c(k));
        }
        assert_eq!(drain(&mut j), (104..110).map(Some).collect::<Vec<_>>());
    }

    #[test]
    fn a_command_stream_that_stops_is_a_gap_not_a_growing_queue() {
        let mut j = Join::default();
        for k in 0..=MAX_WAITING as u64 {
            j.push_sample(s(k));
        }
        assert_eq!(drain(&mut j), [None]);
        assert_eq!(j.samples.len(), MAX_WAITING);
    }

    #[test]
    fn columns_count_saturated_commands() {
        let mut col = Columns::new(2, 2, 4);
        let mut cmd = c(1);
        cmd.actuators[1] = -10.0;
        col.push(&s(1), &cmd, 10.0);
        col.push(&s(2), &c(2), 10.0);
        assert_eq!((col.len(), col.saturated), (2, 1));
        col.mark_break();
        col.mark_break();
        let mut other = Columns::new(2, 2, 4);
        other.push(&s(3), &c(3), 10.0);
        other.mark_break();
        other.push(&s(5), &c(5), 10.0);
        col.extend(&other);
        assert_eq!((col.len(), col.breaks.as_slice()), (4, &[2usize, 3][..]));
    }
}
