//! Replay: the loop's own kernel ([`Kernel`], the same code, swap rule, enable ramp, limits and
//! non-finite guard) over a log's sensor samples, in constant memory.
//!
//! - **Audit**: the parameter sets the log recorded, swapped in at the samples whose command
//!   first carries their version (the loop swaps at a cycle boundary, before the step), every
//!   computed command (actuators, modal signals) compared bit for bit with the logged one.
//! - **What-if**: another set over the same samples (open loop: the structure would have
//!   responded differently), its commands handed to a sink.
//!
//! The kernel's state is known where the log holds a kernel-state record (format version 3:
//! before every sample chunk's first command, and wherever the loop's cycle count does not
//! follow on — a loop restart, commands the logger lost), and from there on as long as the
//! cycle count follows on. Rows between a break in the cycle count and the next record are
//! *unreplayable*, and said so; rows without a command (the loop did not answer them, or its
//! answer was lost) are counted, and the kernel did not step for them.

use super::format::{KernelRecord, Row};
use super::reader::Item;
use crate::control::kernel::{KernelState, MAX_CHANNELS, MAX_MODAL};
use crate::control::{Kernel, ParamLimits, ParamSet, Prepared};
use serde::Serialize;
use std::collections::BTreeMap;

/// Most parameter sets a replay keeps (each a fixed-size [`Prepared`], ≈ 1.7 kB).
pub const MAX_SETS: usize = 10_000;
/// Most differences, spans, starts and events a report lists (the counts go on).
pub const MAX_LISTED: usize = 1_000;

/// What a replay runs.
#[derive(Debug, Clone)]
pub enum Mode {
    /// The log's own sets.
    Audit,
    /// Another set throughout.
    WhatIf(Box<ParamSet>),
}

/// A computed command that is not bit-equal to the logged one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    /// Sample seq.
    pub seq: u64,
    /// `cmd`, `modal_y`, `modal_u`, `channels` (the number of modal channels), `actuators`
    /// (their number), or the field of a kernel-state record the replayed kernel disagrees
    /// with (`kernel_enable`, `kernel_s1` of channel n, `kernel_limit_v`, …).
    pub signal: &'static str,
    /// 1-based channel (actuator or modal channel).
    pub channel: usize,
    /// Logged value.
    pub logged: f64,
    /// Replayed value.
    pub replayed: f64,
}

/// Samples the replay could not compute, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Span {
    /// First sample seq.
    pub first: u64,
    /// Last sample seq.
    pub last: u64,
    /// Rows with a command in it (not replayed).
    pub rows: u64,
    /// Why.
    pub reason: String,
}

/// What a replay found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    /// `audit` or `what-if`.
    pub mode: &'static str,
    /// Rows read (within `--from`/`--to`).
    pub rows: u64,
    /// Rows with a command, computed by the kernel.
    pub replayed: u64,
    /// Of those, bit-equal to the logged command.
    pub bit_equal: u64,
    /// Of those, not.
    pub differing: u64,
    /// The first differences (one per row), at most [`MAX_LISTED`].
    pub differences: Vec<Difference>,
    /// Rows without a command (the kernel did not step for them).
    pub without_command: u64,
    /// Rows with a command that could not be replayed.
    pub unreplayable: u64,
    /// Where, and why (at most [`MAX_LISTED`]).
    pub unreplayable_spans: Vec<Span>,
    /// Samples from which another loop process answered (its cycle count started again): the
    /// log's first command, and each loop restart.
    pub loop_starts: Vec<u64>,
    /// Kernel-state records the replay resumed from.
    pub resumed: u64,
    /// Gap records (first seq, samples), at most [`MAX_LISTED`].
    pub gaps: Vec<(u64, u64)>,
    /// Samples in gaps.
    pub gap_samples: u64,
    /// Parameter versions run, with the first sample each answered.
    pub versions: Vec<(u64, u64)>,
    /// The log's events about restarts and the loop's versions (seq, text), at most
    /// [`MAX_LISTED`].
    pub events: Vec<(u64, String)>,
    /// Notes (sets refused, sets recorded twice, a format without commands).
    pub notes: Vec<String>,
    /// Damaged places the reader skipped.
    pub damaged: u64,
    /// Bytes of incomplete chunks.
    pub truncated_bytes: u64,
}

impl Report {
    /// Every replayed command bit-equal (true of a replay that computed none: see `replayed`;
    /// what could not be replayed is in `unreplayable`, what the reader skipped in `damaged`).
    pub fn all_equal(&self) -> bool {
        self.differing == 0 && self.replayed == self.bit_equal
    }
}

/// One computed command, for a what-if's sink.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Replayed {
    /// Sample seq.
    pub seq: u64,
    /// Its tick time [ns].
    pub t_sample_ns: u64,
    /// The logged command's parameter version.
    pub logged_version: u64,
    /// Actuators.
    pub n_act: usize,
    /// Modal channels.
    pub n_modal: usize,
    /// Actuator commands [V].
    pub cmd: [f64; MAX_CHANNELS],
    /// Modal sensor signals.
    pub modal_y: [f64; MAX_MODAL],
    /// Modal outputs.
    pub modal_u: [f64; MAX_MODAL],
    /// Bit-equal to the logged command.
    pub equal: bool,
}

/// The replay as a state machine: items in, report out.
pub struct Replayer {
    mode: Mode,
    what_if: Option<Prepared>,
    from: u64,
    to: u64,
    sets: BTreeMap<u64, Result<Prepared, String>>,
    kernel: Option<Kernel>,
    record: Option<(u64, KernelRecord)>,
    last_cycle: Option<u64>,
    /// Why the kernel is unknown (while it is).
    why: String,
    open_span: Option<Span>,
    /// A kernel state that differed from the recorded one (reported with the row).
    state_differs: Option<Difference>,
    report: Report,
}

impl Replayer {
    /// A replay in `mode` of the samples `from ..= to`; the kernel runs from the log's start
    /// (or its first record after it) either way. Err: a what-if set the kernel refuses.
    pub fn new(mode: Mode, from: u64, to: u64) -> Result<Self, String> {
        let what_if = match &mode {
            // a set the loop would refuse with its default limits is no what-if
            Mode::WhatIf(p) => Some(prepare_within(p, &ParamLimits::default())?),
            Mode::Audit => None,
        };
        let report = Report {
            mode: if what_if.is_some() {
                "what-if"
            } else {
                "audit"
            },
            ..Default::default()
        };
        Ok(Replayer {
            mode,
            what_if,
            from,
            to,
            sets: BTreeMap::new(),
            kernel: None,
            record: None,
            last_cycle: None,
            why: "no kernel state recorded before this row".into(),
            open_span: None,
            state_differs: None,
            report,
        })
    }

    /// Whether rows after `seq` can still matter.
    pub fn wants_more(&self, seq: u64) -> bool {
        seq < self.to
    }

    /// One item of the log; each computed command of a row in range goes to `sink`.
    pub fn push(&mut self, item: &Item, sink: &mut dyn FnMut(&Replayed)) {
        match item {
            Item::Rows(rows) => rows.iter().for_each(|r| self.row(r, sink)),
            Item::Gap { first, len } => {
                if *first <= self.to && first.saturating_add(*len) > self.from {
                    self.report.gap_samples += len;
                    push_bounded(&mut self.report.gaps, (*first, *len));
                }
            }
            Item::Event { seq, text } => self.event(*seq, text),
            Item::Kernel { seq, record } => self.record = Some((*seq, *record)),
        }
    }

    /// The report, with what the reader counted.
    pub fn finish(mut self, damaged: u64, truncated_bytes: u64) -> Report {
        self.close_span();
        (self.report.damaged, self.report.truncated_bytes) = (damaged, truncated_bytes);
        self.report
    }

    fn event(&mut self, seq: u64, text: &str) {
        if let Some((v, toml)) = set_in(text) {
            self.keep_set(v, toml);
        } else if text.starts_with("up: ") || text.starts_with("loop: ") {
            push_bounded(&mut self.report.events, (seq, text.to_string()));
        }
    }

    fn keep_set(&mut self, v: u64, toml: &str) {
        let origin = format!("the log's set version {v}");
        let set = ParamSet::from_toml_str(toml, &origin)
            .map_err(|e| e.to_string())
            .and_then(|p| match p.version == v {
                true => prepare(&p),
                false => Err(format!("{origin} says it is version {}", p.version)),
            });
        match self.sets.get(&v) {
            Some(old) if old.as_ref().ok() != set.as_ref().ok() => {
                let note =
                    format!("version {v} is recorded twice with different sets; the first is used");
                self.note(note);
            }
            Some(_) => {}
            None if self.sets.len() >= MAX_SETS => {
                self.note(format!(
                    "more than {MAX_SETS} sets: version {v} and later not kept"
                ));
            }
            None => {
                if let Err(e) = &set {
                    self.note(format!("version {v}: {e}"));
                }
                self.sets.insert(v, set);
            }
        }
    }

    fn note(&mut self, n: String) {
        if self.report.notes.len() < MAX_LISTED && !self.report.notes.contains(&n) {
            self.report.notes.push(n);
        }
    }

    fn row(&mut self, r: &Row, sink: &mut dyn FnMut(&Replayed)) {
        let in_range = (self.from..=self.to).contains(&r.seq);
        self.report.rows += u64::from(in_range);
        if !r.has_command {
            self.report.without_command += u64::from(in_range);
            return;
        }
        if !r.commands {
            self.note(
                "format version 2 rows hold neither the loop's commands nor its kernel state"
                    .into(),
            );
            self.unknown(r, in_range, "format version 2 (no commands logged)");
            return;
        }
        let record = self.record.take().filter(|(s, _)| *s == r.seq);
        let follows = self
            .last_cycle
            .is_some_and(|c| r.loop_cycle == c.wrapping_add(1));
        // a cycle count that starts again: another loop process (it may first have answered
        // a few samples its predecessor had answered, from iceoryx2's history: its record says
        // where its kernel is)
        if self.last_cycle.is_none_or(|c| r.loop_cycle <= c) && in_range {
            push_bounded(&mut self.report.loop_starts, r.seq);
        }
        self.last_cycle = Some(r.loop_cycle);
        let running = follows && self.kernel.is_some();
        if !running && let Some((_, k)) = record {
            self.kernel = self.resume(r, &k).map_err(|e| self.why = e).ok();
        } else if !follows && self.kernel.take().is_some() {
            self.why = "the loop's cycle count jumps here and no kernel state is recorded".into();
        }
        if let Err(why) = self.follow_version(r) {
            (self.kernel, self.why) = (None, why);
        }
        if running && let Some((_, k)) = record {
            self.check_state(r, &k);
        }
        if let Some(k) = &self.kernel
            && (k.active().n_actuators, k.active().n_sensors) != (r.act.len(), r.sensors.len())
        {
            self.why = format!(
                "the row has {} actuators and {} sensors, version {}'s set {} and {}",
                r.act.len(),
                r.sensors.len(),
                k.active().version,
                k.active().n_actuators,
                k.active().n_sensors
            );
            self.kernel = None;
        }
        if self.kernel.is_none() {
            let why = std::mem::take(&mut self.why);
            self.unknown(r, in_range, &why);
            self.why = why;
            return;
        }
        self.step(r, in_range, sink);
    }

    /// The kernel from a record (audit: the log's set; what-if: the what-if set with the states
    /// of the channels it shares with the log's).
    fn resume(&mut self, r: &Row, k: &KernelRecord) -> Result<Kernel, String> {
        if k.version != r.param_version || k.cycle != r.loop_cycle {
            return Err(format!(
                "a kernel state of version {} cycle {} for a command of version {} cycle {}",
                k.version, k.cycle, r.param_version, r.loop_cycle
            ));
        }
        let logged = match self.sets.get(&k.version) {
            Some(Ok(p)) => Ok(*p),
            _ if k.version == 0 => Ok(Prepared::open_loop(r.act.len(), r.sensors.len(), k.limit_v)),
            Some(Err(e)) => Err(format!("version {}: {e}", k.version)),
            None => Err(format!("version {}'s set is not in the log", k.version)),
        };
        let kernel = match (&self.what_if, logged) {
            (None, logged) => Kernel::resume(logged?, &k.state),
            (Some(w), logged) => Kernel::resume(*w, &carried(w, logged.ok().as_ref(), &k.state)),
        };
        self.report.resumed += 1;
        self.close_span();
        Ok(kernel)
    }

    /// Audit, at a record the replay did not need: the replayed kernel's state must be the
    /// recorded one, bit for bit (a difference is reported, and the replay goes on from the
    /// record, as the loop did).
    fn check_state(&mut self, r: &Row, k: &KernelRecord) {
        let Some(kernel) = self.kernel.as_mut() else {
            return;
        };
        if self.what_if.is_some() {
            return;
        }
        if let Some(d) = state_difference(r, k, kernel) {
            self.state_differs = Some(d);
            *kernel = Kernel::resume(*kernel.active(), &k.state);
        }
    }

    /// Audit: swaps in the version the logged command carries, as the loop did.
    fn follow_version(&mut self, r: &Row) -> Result<(), String> {
        let Some(k) = self.kernel.as_mut() else {
            return Ok(());
        };
        if self.what_if.is_some() || k.active().version == r.param_version {
            return Ok(());
        }
        match self.sets.get(&r.param_version) {
            Some(Ok(p)) => {
                k.swap(p);
                Ok(())
            }
            Some(Err(e)) => Err(format!("version {}: {e}", r.param_version)),
            None => Err(format!(
                "version {}'s set is not in the log",
                r.param_version
            )),
        }
    }

    fn step(&mut self, r: &Row, in_range: bool, sink: &mut dyn FnMut(&Replayed)) {
        let state_differs = self.state_differs.take();
        let Some(k) = self.kernel.as_mut() else {
            return;
        };
        let (mut y, mut exc) = ([0.0; MAX_CHANNELS], [0.0; MAX_CHANNELS]);
        let ns = r.sensors.len().min(MAX_CHANNELS);
        y[..ns].copy_from_slice(&r.sensors[..ns]);
        let na = r.exc.len().min(MAX_CHANNELS);
        exc[..na].copy_from_slice(&r.exc[..na]);
        let mut out = Replayed {
            seq: r.seq,
            t_sample_ns: r.t_sample_ns,
            logged_version: r.param_version,
            n_act: na,
            n_modal: k.active().n_channels,
            cmd: [0.0; MAX_CHANNELS],
            modal_y: [0.0; MAX_MODAL],
            modal_u: [0.0; MAX_MODAL],
            equal: false,
        };
        k.step(&y, &exc, &mut out.cmd, &mut out.modal_y, &mut out.modal_u);
        if !in_range {
            return;
        }
        let v = self.report.versions.last().map(|v| v.0);
        if v != Some(k.active().version) {
            push_bounded(&mut self.report.versions, (k.active().version, r.seq));
        }
        let diff = state_differs.or_else(|| compare(r, &out));
        out.equal = diff.is_none();
        self.report.replayed += 1;
        match diff {
            None => self.report.bit_equal += 1,
            Some(d) => {
                self.report.differing += 1;
                push_bounded(&mut self.report.differences, d);
            }
        }
        sink(&out);
    }

    /// A row with a command that cannot be computed: into the open span (or a new one).
    fn unknown(&mut self, r: &Row, in_range: bool, why: &str) {
        if !in_range {
            return;
        }
        self.report.unreplayable += 1;
        match &mut self.open_span {
            Some(s) if s.reason == why => (s.last, s.rows) = (r.seq, s.rows + 1),
            _ => {
                self.close_span();
                self.open_span = Some(Span {
                    first: r.seq,
                    last: r.seq,
                    rows: 1,
                    reason: why.to_string(),
                });
            }
        }
    }

    fn close_span(&mut self) {
        if let Some(s) = self.open_span.take() {
            push_bounded(&mut self.report.unreplayable_spans, s);
        }
    }

    /// The mode.
    pub fn mode(&self) -> &Mode {
        &self.mode
    }
}

/// The first field of record `k` (at row `r`) that is not the replayed kernel's, bit for bit.
fn state_difference(r: &Row, k: &KernelRecord, kernel: &Kernel) -> Option<Difference> {
    let mine = kernel.state();
    let p = kernel.active();
    let d = |signal, channel: usize, logged: f64, replayed: f64| {
        Some(Difference {
            seq: r.seq,
            signal,
            channel,
            logged,
            replayed,
        })
    };
    let scalars = [
        ("kernel_enable", k.state.enable, mine.enable),
        ("kernel_target", k.state.target, mine.target),
        ("kernel_ramp_step", k.state.ramp_step, mine.ramp_step),
        ("kernel_limit_v", k.limit_v, p.limit_v),
        (
            "kernel_disabled",
            f64::from(k.state.disabled),
            f64::from(mine.disabled),
        ),
        ("kernel_channels", k.n_modal as f64, p.n_channels as f64),
        ("kernel_version", k.version as f64, p.version as f64),
        ("kernel_cycle", k.cycle as f64, r.loop_cycle as f64),
    ];
    for (name, a, b) in scalars {
        if a.to_bits() != b.to_bits() {
            return d(name, 0, a, b);
        }
    }
    for i in 0..p.n_channels {
        for (j, name) in ["kernel_s1", "kernel_s2"].into_iter().enumerate() {
            let (a, b) = (k.state.filters[i][j], mine.filters[i][j]);
            if a.to_bits() != b.to_bits() {
                return d(name, i + 1, a, b);
            }
        }
    }
    None
}

/// A set as the loop prepares it (any limits the loop had, it passed them: its version ran).
pub fn prepare(p: &ParamSet) -> Result<Prepared, String> {
    prepare_within(p, &ParamLimits::widest())
}

/// A set as the loop prepares it under `limits`.
fn prepare_within(p: &ParamSet, limits: &ParamLimits) -> Result<Prepared, String> {
    Prepared::from_params(p, p.n_actuators, p.n_sensors, p.rate_hz, limits, None, 0)
        .map_err(|e| e.to_string())
}

/// The what-if kernel's state at a record: the loop's enable ramp, and the filter state of
/// each channel the loop ran identically (name, vectors, coefficients; zero for the others).
fn carried(w: &Prepared, logged: Option<&Prepared>, s: &KernelState) -> KernelState {
    let mut out = KernelState {
        disabled: 0,
        filters: [[0.0; 2]; MAX_MODAL],
        ..*s
    };
    let Some(l) = logged else {
        return out;
    };
    for (i, c) in w.channels[..w.n_channels].iter().enumerate() {
        let same = |o: &crate::control::kernel::PreparedChannel| {
            o.name == c.name
                && o.tu == c.tu
                && o.ty == c.ty
                && o.filter.b == c.filter.b
                && o.filter.a == c.filter.a
        };
        if let Some(j) = l.channels[..l.n_channels].iter().position(same) {
            out.filters[i] = s.filters[j];
            out.disabled |= (s.disabled >> j & 1) << i;
        }
    }
    out
}

/// The first signal of `out` that is not bit-equal to the logged row's.
fn compare(r: &Row, out: &Replayed) -> Option<Difference> {
    let d = |signal, channel: usize, logged: f64, replayed: f64| Difference {
        seq: r.seq,
        signal,
        channel: channel + 1,
        logged,
        replayed,
    };
    if r.modal_y.len() != out.n_modal {
        return Some(d("channels", 0, r.modal_y.len() as f64, out.n_modal as f64));
    }
    if r.cmd.len() != out.n_act {
        return Some(d("actuators", 0, r.cmd.len() as f64, out.n_act as f64));
    }
    let groups: [(&'static str, &[f64], &[f64]); 3] = [
        ("cmd", &r.cmd, &out.cmd[..out.n_act]),
        ("modal_y", &r.modal_y, &out.modal_y[..out.n_modal]),
        ("modal_u", &r.modal_u, &out.modal_u[..out.n_modal]),
    ];
    for (name, logged, mine) in groups {
        if let Some(i) = (0..logged.len()).find(|&i| logged[i].to_bits() != mine[i].to_bits()) {
            return Some(d(name, i, logged[i], mine[i]));
        }
    }
    None
}

/// (version, TOML) of an event that carries a parameter set.
pub fn set_in(text: &str) -> Option<(u64, &str)> {
    let rest = text.strip_prefix("parameter set version ")?;
    let v: u64 = rest.split(' ').next()?.parse().ok()?;
    super::param_events::set_toml(text, v).map(|t| (v, t))
}

fn push_bounded<T>(v: &mut Vec<T>, x: T) {
    if v.len() < MAX_LISTED {
        v.push(x);
    }
}

/// Replays `log` (see the module's text): streamed, one chunk in memory at a time; stops
/// reading after `to`.
pub fn replay(
    log: &super::LogFiles,
    mode: Mode,
    (from, to): (u64, u64),
    sink: &mut dyn FnMut(&Replayed),
) -> Result<Report, ReplayError> {
    let mut r = Replayer::new(mode, from, to).map_err(ReplayError::Set)?;
    let mut s = log.stream();
    while let Some(item) = s.next_item()? {
        r.push(&item, sink);
        if let Item::Rows(rows) = &item
            && rows.last().is_some_and(|l| !r.wants_more(l.seq))
        {
            break;
        }
    }
    Ok(r.finish(s.damaged, s.truncated_bytes))
}

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read.
    #[error(transparent)]
    Read(#[from] super::reader::LogReadError),
    /// The what-if set is one the kernel refuses.
    #[error("the what-if set: {0}")]
    Set(String),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ModalChannel;
    use crate::log::format::{self, FileHeader, Layout};
    use crate::log::writer::{LogWriter, Rotation, RunInfo};

    fn set(version: u64, channels: usize) -> ParamSet {
        let ch = |i: usize| ModalChannel {
            name: format!("mode{i}"),
            target_hz: 100.0 * i as f64,
            tu: vec![0.6, 0.8],
            ty: if i == 1 {
                vec![1.0, 0.0]
            } else {
                vec![0.0, 1.0]
            },
            b: [1e-2 * i as f64, 0.0, -1e-2 * i as f64],
            a: [1.0, -1.9, 0.95],
        };
        ParamSet {
            format: 1,
            version,
            rate_hz: 10_000.0,
            n_actuators: 2,
            n_sensors: 2,
            actuators: vec![],
            sensors: vec![],
            actuator_limit_v: 0.3,
            channels: (1..=channels).map(ch).collect(),
            report: None,
        }
    }

    /// A run as the loop and logger make it: v1 (one channel) from 0, v2 (two) from 3000,
    /// the logger's samples 5000 … 5399 lost (the loop ran on), a loop restart at 7000 (fresh
    /// kernel, cycle 0), rows written 500 at a time; 9000 samples.
    fn fake_run(dir: &std::path::Path) {
        let (mut w, _) = LogWriter::open(dir, RunInfo::new("t", 1e4), Rotation::default()).unwrap();
        let (s1, s2) = (set(1, 1), set(2, 2));
        w.write_event(0, &published(&s1)).unwrap();
        let prep = |p: &ParamSet| prepare(p).unwrap();
        let mut k = Kernel::new(prep(&s1), 30);
        k.set_enabled(true);
        let mut cycle = 0;
        let mut rows = Vec::new();
        for seq in 0..9000u64 {
            if seq == 2990 {
                w.write_event(seq, &published(&s2)).unwrap();
            }
            if seq == 3000 {
                k.swap(&prep(&s2));
            }
            if seq == 7000 {
                (k, cycle) = (Kernel::new(prep(&s2), 30), 0);
                k.set_enabled(true);
            }
            let t = seq as f64;
            let mut y = [0.0; MAX_CHANNELS];
            y[..2].copy_from_slice(&[(t * 0.05).sin(), (t * 0.013).cos()]);
            let mut exc = [0.0; MAX_CHANNELS];
            exc[0] = if (4000..4100).contains(&seq) {
                0.05
            } else {
                0.0
            };
            let from = k.state();
            let (mut u, mut my, mut mu) = ([0.0; MAX_CHANNELS], [0.0; MAX_MODAL], [0.0; MAX_MODAL]);
            k.step(&y, &exc, &mut u, &mut my, &mut mu);
            let nm = k.active().n_channels;
            let row = Row {
                seq,
                t_sample_ns: seq * 100_000,
                flags: 0,
                has_command: seq % 1000 != 999, // one command in a thousand lost by the logger
                param_version: k.active().version,
                t_cmd_rx_ns: 0,
                t_cmd_tx_ns: 0,
                act: vec![0.0; 2],
                stack: 0.0,
                sensors: y[..2].to_vec(),
                acc: 0.0,
                modal_y: my[..nm].to_vec(),
                modal_u: mu[..nm].to_vec(),
                commands: true,
                loop_cycle: cycle,
                cmd: u[..2].to_vec(),
                exc: exc[..2].to_vec(),
                kernel: Some(KernelRecord {
                    version: k.active().version,
                    cycle,
                    n_modal: nm,
                    limit_v: 0.3,
                    state: from,
                }),
            };
            cycle += 1;
            if !(5000..5400).contains(&seq) {
                rows.push(row);
            } else if seq == 5000 {
                w.write_rows(&std::mem::take(&mut rows)).unwrap();
                w.write_gap(5000, 400).unwrap();
            }
            if rows.len() == 500 {
                w.write_rows(&std::mem::take(&mut rows)).unwrap();
            }
        }
        w.write_rows(&rows).unwrap();
        w.close().unwrap();
    }

    fn published(s: &ParamSet) -> String {
        crate::log::param_events::published(s.version, 0, &s.to_toml().unwrap())
    }

    fn audit(dir: &std::path::Path) -> Report {
        replay(
            &crate::log::LogFiles::open(dir).unwrap(),
            Mode::Audit,
            (0, u64::MAX),
            &mut |_| {},
        )
        .unwrap()
    }

    #[test]
    fn a_log_with_a_switch_of_layout_lost_commands_a_gap_and_a_restart_replays_bit_equal() {
        let d = tempfile::tempdir().unwrap();
        fake_run(d.path());
        let r = audit(d.path());
        assert!(r.all_equal(), "{:?}", r.differences);
        assert_eq!(
            (r.rows, r.without_command, r.unreplayable),
            (8600, 9, 0),
            "{r:?}"
        );
        assert_eq!(r.replayed, 8591);
        assert_eq!(r.loop_starts, [0, 7000]);
        assert_eq!(r.versions, [(1, 0), (2, 3000)]);
        assert_eq!((r.gaps.clone(), r.gap_samples), (vec![(5000, 400)], 400));
        // one record per chunk of 500 rows and per break in the cycle count
        assert!(r.resumed >= 3, "{r:?}");
    }

    #[test]
    fn damaged_chunks_are_skipped_and_what_cannot_be_replayed_is_said() {
        let (d, path, mut b) = fake_file();
        // the kernel record before the restart's chunk, and a sample chunk later on
        let rec = chunk(&b, format::KIND_KERNEL, |s| s == 7000);
        b[rec + format::CHUNK_HEADER_LEN + 3] ^= 0xff;
        let rows = chunk(&b, format::KIND_SAMPLES, |s| s > 7400);
        let lost = format::ChunkHeader::decode(&b[rows..]).unwrap().count as u64;
        b[rows + format::CHUNK_HEADER_LEN + 100] ^= 0xff;
        std::fs::write(&path, b).unwrap();
        let r = audit(d.path());
        assert_eq!(r.damaged, 2);
        assert!(r.all_equal(), "{:?}", r.differences);
        // the chunk from 7000 (the writer starts one at the restart) follows a restart whose
        // record is gone: said, not guessed, until the next chunk's record at 7400
        let s = &r.unreplayable_spans;
        assert_eq!(s.len(), 1, "{s:?}");
        assert_eq!((s[0].first, s[0].last, s[0].rows), (7000, 7399, 400));
        assert!(s[0].reason.contains("cycle count jumps"), "{}", s[0].reason);
        // a lost sample chunk: the replay resumes from the next chunk's record
        assert_eq!(r.rows, 8600 - lost);
        assert_eq!(r.replayed + r.without_command + r.unreplayable, r.rows);
    }

    #[test]
    fn a_record_that_disagrees_with_the_replayed_kernel_is_named_by_its_field() {
        let (d, path, mut b) = fake_file();
        // the record of the chunk from 1500 (one the replay does not need): its limit_v
        let rec = chunk(&b, format::KIND_KERNEL, |s| s == 1500);
        let at = rec + format::CHUNK_HEADER_LEN;
        let len = format::ChunkHeader::decode(&b[rec..]).unwrap().payload_len;
        b[at + 56..at + 64].copy_from_slice(&0.25f64.to_le_bytes());
        let crc = crc32fast::hash(&b[at..at + len]);
        b[rec + 28..rec + 32].copy_from_slice(&crc.to_le_bytes());
        std::fs::write(&path, b).unwrap();
        let r = audit(d.path());
        assert_eq!(r.differing, 1, "{r:?}");
        let x = &r.differences[0];
        assert_eq!(
            (x.seq, x.signal, x.logged, x.replayed),
            (1500, "kernel_limit_v", 0.25, 0.3)
        );
    }

    /// [`fake_run`]'s log: its directory, its file and the file's bytes.
    fn fake_file() -> (tempfile::TempDir, std::path::PathBuf, Vec<u8>) {
        let d = tempfile::tempdir().unwrap();
        fake_run(d.path());
        let path = d.path().join("log-00000.mrtlog");
        let b = std::fs::read(&path).unwrap();
        (d, path, b)
    }

    /// The offset of the first chunk of `kind` whose first seq passes `first`.
    fn chunk(b: &[u8], kind: u8, first: impl Fn(u64) -> bool) -> usize {
        let c = chunk_offsets(b)
            .into_iter()
            .find(|c| c.1 == kind && first(c.2));
        c.unwrap().0
    }

    /// (offset, kind, first_seq) of every chunk of an intact file.
    fn chunk_offsets(b: &[u8]) -> Vec<(usize, u8, u64)> {
        let mut out = Vec::new();
        let mut pos = format::FILE_HEADER_LEN;
        while let Some(h) = b.get(pos..).and_then(format::ChunkHeader::decode) {
            out.push((pos, h.kind, h.first_seq));
            pos += format::CHUNK_HEADER_LEN + h.payload_len;
        }
        out
    }

    #[test]
    fn a_version_2_log_is_read_and_said_to_hold_no_commands() {
        let d = tempfile::tempdir().unwrap();
        let h = FileHeader {
            created_ns: 0,
            run_id: crate::log::RunId::new(),
            rig: "old".into(),
            fs_hz: 1e4,
            file_index: 0,
            version: 2,
        };
        let mut b = h.encode();
        let l = Layout {
            n_act: 2,
            n_sens: 2,
            n_modal: 1,
            commands: false,
        };
        let mut payload = Vec::new();
        for seq in 0..10 {
            let r = Row {
                seq,
                t_sample_ns: 0,
                flags: 0,
                has_command: true,
                param_version: 1,
                t_cmd_rx_ns: 0,
                t_cmd_tx_ns: 0,
                act: vec![0.1; 2],
                stack: 0.0,
                sensors: vec![0.2; 2],
                acc: 0.0,
                modal_y: vec![0.3],
                modal_u: vec![0.4],
                commands: false,
                loop_cycle: 0,
                cmd: vec![],
                exc: vec![],
                kernel: None,
            };
            r.encode(&mut payload);
        }
        assert_eq!(payload.len(), 10 * l.row_len());
        b.extend(format::chunk(format::KIND_SAMPLES, l, 0, 10, &payload));
        std::fs::write(d.path().join("log-00000.mrtlog"), b).unwrap();
        let log = crate::log::LogReader::open(d.path()).unwrap();
        assert_eq!(log.rows().count(), 10, "version 2 is still read");
        assert_eq!(log.rows().next().unwrap().modal_u, [0.4]);
        let r = audit(d.path());
        assert_eq!((r.rows, r.replayed, r.unreplayable), (10, 0, 10));
        assert!(r.notes[0].contains("format version 2"), "{:?}", r.notes);
    }
}
