//! Identification through the running loop (issue 11): the designer asks the loop for an
//! excitation with a lease, renews it while it records, and estimates the plant with the
//! excitation as the reference, G = S_yr S_ur⁻¹ ([`frf::closed_loop`](crate::frf::closed_loop)),
//! which stays unbiased with a controller running.
//!
//! Random excitation drives every actuator at once with mutually uncorrelated signals (one
//! segment); a sweep or multisine drives one actuator at a time (one segment per actuator).
//! The segments are concatenated, so each reference is zero outside its own segment; the
//! stack drive (io's disturbance) is a reference and an input of its own. Before the
//! excitation the job records the rig driven by the stack alone (`stack_seconds`, after
//! `quiet_s`), and the stack columns (stack → sensors and acc, which the closed-loop prediction
//! needs) come from that record ([`closed_loop::with_disturbance_column`]): beside the
//! excitation the stack is a weak input, and its columns from the excited record were off by
//! several dB at the lightly damped peaks. Samples the designer lost (it fell behind the
//! stream) are a break in the record: Welch segments never span one
//! ([`closed_loop::from_pieces`]). A lapsed lease (the designer fell behind by a whole lease)
//! is a break too, and the segment goes on under a new excitation id, since the loop never
//! restarts a lapsed one. A restarted designer starts the identification from the beginning
//! (recorded samples are not kept on disk).

use super::protocol::Identify;
use super::record::{Columns, Joined};
use super::verify::{Recording, stack_estimator};
use crate::frf::closed_loop;
use crate::frf::estimate::{Signal, WelchOptions};
use crate::frf::{Channel, Frd};
use crate::ipc::{Excite, MAX_CHANNELS};
use crate::rig::{DesignerConfig, Disturbance, IdentSignal};
use std::time::{Duration, Instant};

/// Lapsed leases or gaps before an identification fails.
pub const MAX_RETRIES: u32 = 200;
/// The loop prepares an excitation's tables off its cycle (≈ 0.1 s): it must start within this.
const START_TIMEOUT: Duration = Duration::from_secs(5);
/// Renew the lease at least this often (wall clock).
const RENEW_EVERY: Duration = Duration::from_millis(20);

/// What the job needs from the designer next.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Nothing.
    Wait,
    /// A fresh excitation id for the next segment (call [`IdentifyJob::begin`]).
    NeedId,
    /// Send this request (a new excitation, or a renewal of the running one).
    Send(Excite),
    /// Every segment recorded: stop the excitation (this request) and estimate.
    Finished(Excite),
    /// Given up (the excitation is stopped with this request).
    Failed(String, Excite),
}

/// The rig as the job sees it.
#[derive(Debug, Clone)]
pub struct RigView {
    /// Actuators.
    pub na: usize,
    /// Sensors.
    pub ns: usize,
    /// Sample rate [Hz].
    pub fs: f64,
    /// Saturation of the active set [V] (0: unknown).
    pub limit_v: f64,
}

/// One identification.
#[derive(Debug)]
pub struct IdentifyJob {
    spec: Identify,
    rig: RigView,
    band: (f64, f64),
    nperseg: usize,
    lease: u64,
    settle: usize,
    per_segment: usize,
    done: Vec<Columns>,
    current: Columns,
    id: u64,
    /// The last excitation id begun (what a stop must name: the loop ignores other ids).
    last_id: u64,
    started: bool,
    began: Instant,
    skip: usize,
    since_renew: u64,
    renewed: Instant,
    retries: u32,
    failure: Option<String>,
    /// The record driven by the stack alone (first), its estimator and band [Hz].
    stack: Option<(Recording, WelchOptions, (f64, f64))>,
}

impl IdentifyJob {
    /// A job for `spec` with the `[designer]` settings, on a rig whose stack is driven with
    /// `disturbance` (none: no stack record).
    pub fn new(
        spec: Identify,
        cfg: &DesignerConfig,
        disturbance: &Disturbance,
        rig: RigView,
    ) -> Self {
        let band = (cfg.f_min_hz, cfg.f_max_hz.min(rig.fs / 2.0));
        let stack = stack_record(cfg, disturbance, &rig, band);
        let segments = segments(spec.signal, rig.na);
        let per_segment = (spec.seconds * rig.fs / segments as f64).round().max(1.0) as usize;
        IdentifyJob {
            spec,
            band,
            nperseg: cfg.nperseg,
            lease: ((cfg.lease_ms * 1e-3 * rig.fs).round() as u64).clamp(1, rig.fs as u64),
            settle: (cfg.settle_s * rig.fs).round() as usize,
            per_segment,
            done: Vec::new(),
            current: Columns::new(rig.na, rig.ns, per_segment),
            rig,
            id: 0,
            last_id: 0,
            started: false,
            began: Instant::now(),
            skip: 0,
            since_renew: 0,
            renewed: Instant::now(),
            retries: 0,
            failure: None,
            stack,
        }
    }

    /// Segments in all.
    pub fn segments(&self) -> usize {
        segments(self.spec.signal, self.rig.na)
    }

    /// Segments complete.
    pub fn segments_done(&self) -> usize {
        self.done.len()
    }

    /// Samples recorded of all that are needed.
    pub fn progress(&self) -> (u64, u64) {
        let (sd, st) = self.stack.as_ref().map_or((0, 0), |(r, ..)| r.progress());
        let total = (self.per_segment * self.segments()) as u64;
        let done = (self.done.len() * self.per_segment + self.current.len()) as u64;
        (done + sd, total + st)
    }

    /// Whether the stack record is still to be completed (it comes first).
    fn recording_stack(&self) -> bool {
        self.stack.as_ref().is_some_and(|(r, ..)| !r.complete())
    }

    /// What the job does now, for a person.
    pub fn stage(&self) -> String {
        match &self.stack {
            Some((r, ..)) if !r.complete() => format!("stack alone: {}", r.stage()),
            _ => format!(
                "excitation, segment {} of {}",
                (self.done.len() + 1).min(self.segments()),
                self.segments()
            ),
        }
    }

    /// Starts the next segment under excitation id `id` (never used before).
    pub fn begin(&mut self, id: u64) -> Excite {
        self.id = id;
        self.last_id = id;
        self.started = false;
        self.began = Instant::now();
        self.current.mark_break();
        self.renewed = Instant::now();
        self.since_renew = 0;
        self.request()
    }

    /// The excitation request of the running segment.
    fn request(&self) -> Excite {
        let s = self.done.len();
        let kind = match self.spec.signal {
            IdentSignal::Random => Excite::RANDOM,
            IdentSignal::Sweep => Excite::SWEEP,
            IdentSignal::Multisine => Excite::MULTISINE,
        };
        let mut m = Excite::new(kind, self.id);
        m.n_actuators = self.rig.na as u32;
        m.lease_samples = self.lease;
        for a in 0..self.rig.na.min(MAX_CHANNELS) {
            if self.spec.signal == IdentSignal::Random || a == s {
                m.amplitude_v[a] = self.spec.amplitude_v;
            }
        }
        (m.f_min_hz, m.f_max_hz) = self.band;
        m.duration_s = match self.spec.signal {
            IdentSignal::Multisine => self.nperseg as f64 / self.rig.fs,
            _ => (self.per_segment + self.settle) as f64 / self.rig.fs,
        };
        m.seed = self.id.wrapping_mul(1000);
        m
    }

    fn stop(&self) -> Excite {
        Excite::new(Excite::STOP, self.last_id)
    }

    /// Takes one joined sample (or gap) from the stream.
    pub fn on(&mut self, j: Joined) {
        if self.recording_stack() {
            if let Some((r, ..)) = self.stack.as_mut() {
                r.on(j);
            }
            return;
        }
        if self.id == 0 || self.failure.is_some() {
            return;
        }
        let (s, c) = match j {
            Joined::Gap => return self.broken("samples lost from the stream"),
            Joined::Pair(s, c) => (s, c),
        };
        self.since_renew += 1;
        if !self.started {
            if c.excitation_id == self.id {
                self.started = true;
                self.skip = self.settle;
            } else {
                if self.began.elapsed() > START_TIMEOUT {
                    self.failure = Some(format!(
                        "the loop did not start excitation {} within {} s (see the loop's log)",
                        self.id,
                        START_TIMEOUT.as_secs()
                    ));
                }
                return;
            }
        }
        if c.excitation_id != self.id {
            self.id = 0; // lapsed: the loop never restarts it, a new id is needed
            return self.broken("the excitation lease lapsed");
        }
        if self.skip > 0 {
            self.skip -= 1;
            return;
        }
        self.current.push(&s, &c, self.rig.limit_v);
        if self.current.len() == self.per_segment {
            let seg = std::mem::take(&mut self.current);
            self.done.push(seg);
            self.id = 0;
        }
    }

    /// The record is discontinuous here; too many breaks and the identification fails.
    fn broken(&mut self, why: &str) {
        self.current.mark_break();
        self.retries += 1;
        tracing::warn!(
            "identification: {why}; a break in the record at sample {}",
            self.current.len()
        );
        if self.retries > MAX_RETRIES {
            self.failure = Some(format!("{why}, {} times: giving up", self.retries));
        }
    }

    /// What to do now.
    pub fn action(&mut self) -> Action {
        if let Some(f) = self.failure.take() {
            return Action::Failed(f, self.stop());
        }
        if let Some((r, ..)) = self.stack.as_mut() {
            match r.finished() {
                Err(e) => return Action::Failed(format!("the stack record: {e}"), self.stop()),
                Ok(false) => return Action::Wait,
                Ok(true) => {}
            }
        }
        if self.done.len() == self.segments() {
            return Action::Finished(self.stop());
        }
        if self.id == 0 {
            return Action::NeedId;
        }
        if self.since_renew >= self.lease / 4 || self.renewed.elapsed() >= RENEW_EVERY {
            self.since_renew = 0;
            self.renewed = Instant::now();
            return Action::Send(self.request());
        }
        Action::Wait
    }

    /// Every segment, concatenated.
    pub fn record(&self) -> Columns {
        let mut all = Columns::new(self.rig.na, self.rig.ns, self.per_segment * self.done.len());
        for s in &self.done {
            all.extend(s);
        }
        all
    }

    /// The FRD of the record (inputs act1…, stack; outputs sensor1…, acc), its stack column
    /// from the stack record where there is one.
    pub fn estimate(&self, acc_unit: &str) -> Result<Frd, String> {
        let g = estimate(
            &self.record(),
            self.rig.fs,
            self.nperseg,
            self.band,
            acc_unit,
        )?;
        let Some((r, opts, band)) = &self.stack else {
            return Ok(g);
        };
        let t = stack_response(r.columns(), self.rig.fs, opts, *band)?;
        closed_loop::with_disturbance_column(&g, self.rig.na, &t).map_err(|e| e.to_string())
    }
}

/// The stack record of an identification: after `quiet_s` without excitation, the set the
/// loop runs, `stack_seconds` (whole periods of a multisine) of every channel; estimated over
/// `band` where the disturbance drives. None without a disturbance or with
/// `stack_seconds = 0`.
fn stack_record(
    cfg: &DesignerConfig,
    disturbance: &Disturbance,
    rig: &RigView,
    band: (f64, f64),
) -> Option<(Recording, WelchOptions, (f64, f64))> {
    if cfg.stack_seconds <= 0.0 || *disturbance == Disturbance::None {
        return None;
    }
    let (n, opts) = stack_estimator(cfg.stack_seconds, cfg.nperseg, disturbance, rig.fs);
    let rec = Recording::new(None, n, (cfg.settle_s, cfg.quiet_s), rig).with_sensors(rig.ns);
    let band = match disturbance_band(disturbance) {
        Some((lo, hi)) => (band.0.max(lo), band.1.min(hi)),
        None => band,
    };
    Some((rec, opts, band))
}

/// The band a disturbance drives [Hz] (none: all of it).
fn disturbance_band(d: &Disturbance) -> Option<(f64, f64)> {
    match *d {
        Disturbance::Random { f_min, f_max, .. } | Disturbance::Multisine { f_min, f_max, .. } => {
            Some((f_min, f_max))
        }
        Disturbance::Sweep {
            f_start, f_stop, ..
        } => Some((f_start.min(f_stop), f_start.max(f_stop))),
        _ => None,
    }
}

/// H1 from the stack to every sensor, acc, then every actuator (what the controllers made of
/// it), over `band` [Hz].
fn stack_response(
    rec: &Columns,
    fs: f64,
    opts: &WelchOptions,
    band: (f64, f64),
) -> Result<Frd, String> {
    let ns = rec.y.len();
    let chans: Vec<Channel> = (0..ns + 1 + rec.u.len())
        .map(|i| Channel::new(format!("o{i}"), ""))
        .collect();
    let data = rec.y.iter().chain([&rec.acc]).chain(rec.u.iter());
    let outputs: Vec<Signal<'_>> = chans
        .iter()
        .zip(data)
        .map(|(channel, data)| Signal { channel, data })
        .collect();
    let stack = Channel::new("stack", "V");
    let input = [Signal {
        channel: &stack,
        data: &rec.stack,
    }];
    let opts = WelchOptions {
        nperseg: opts.nperseg.min(rec.len().max(4)),
        ..*opts
    };
    crate::frf::estimate::h1(fs, &input, &outputs, &opts, band)
        .map_err(|e| format!("the stack record: {e}"))
}

/// Segments an identification with `signal` takes on `na` actuators.
pub fn segments(signal: IdentSignal, na: usize) -> usize {
    match signal {
        IdentSignal::Random => 1,
        _ => na.max(1),
    }
}

/// G = S_yr S_ur⁻¹ with references (r per actuator, stack), inputs (u per actuator, stack),
/// outputs (every sensor, acc).
pub fn estimate(
    rec: &Columns,
    fs: f64,
    nperseg: usize,
    band: (f64, f64),
    acc_unit: &str,
) -> Result<Frd, String> {
    let (na, ns) = (rec.u.len(), rec.y.len());
    let names = |p: &str, n: usize| -> Vec<Channel> {
        (1..=n)
            .map(|i| Channel::new(format!("{p}{i}"), "V"))
            .collect()
    };
    let (mut inputs, mut refs) = (names("act", na), names("r", na));
    inputs.push(Channel::new("stack", "V"));
    refs.push(Channel::new("stack", "V"));
    let mut outputs = names("sensor", ns);
    outputs.push(Channel::new("acc", acc_unit));
    fn sig<'a>(ch: &'a [Channel], cols: Vec<&'a Vec<f64>>) -> Vec<Signal<'a>> {
        ch.iter()
            .zip(cols)
            .map(|(c, d)| Signal {
                channel: c,
                data: d,
            })
            .collect()
    }
    let rr = sig(&refs, rec.r.iter().chain([&rec.stack]).collect());
    let uu = sig(&inputs, rec.u.iter().chain([&rec.stack]).collect());
    let yy = sig(&outputs, rec.y.iter().chain([&rec.acc]).collect());
    let opts = WelchOptions {
        nperseg: nperseg.min(rec.len().max(4)),
        ..Default::default()
    };
    closed_loop::from_pieces(fs, &rr, &uu, &yy, &opts, band, &rec.breaks).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{Command, Sample};

    /// 3 samples of random excitation on a 2 × 2 rig at 1 kHz.
    fn small() -> (Identify, RigView) {
        let spec = Identify {
            seconds: 0.003,
            amplitude_v: 1.0,
            signal: IdentSignal::Random,
        };
        let rig = RigView {
            na: 2,
            ns: 2,
            fs: 1000.0,
            limit_v: 10.0,
        };
        (spec, rig)
    }

    #[test]
    fn the_stop_names_the_excitation_that_runs() {
        let cfg = DesignerConfig {
            settle_s: 0.0,
            ..Default::default()
        };
        let (spec, rig) = small();
        let mut job = IdentifyJob::new(spec, &cfg, &Disturbance::None, rig);
        assert_eq!(job.action(), Action::NeedId);
        job.begin(7);
        for seq in 0..3 {
            let c = Command {
                seq,
                excitation_id: 7,
                ..Command::zeroed()
            };
            job.on(Joined::Pair(
                Sample {
                    seq,
                    ..Sample::zeroed()
                },
                c,
            ));
        }
        assert_eq!(job.progress(), (3, 3));
        match job.action() {
            Action::Finished(stop) => assert_eq!((stop.kind, stop.id), (Excite::STOP, 7)),
            other => panic!("{other:?}"),
        }
    }

    fn pair(seq: u64, excitation: f64, stack: f64) -> Joined {
        let mut c = Command {
            seq,
            ..Command::zeroed()
        };
        c.excitation[0] = excitation;
        let s = Sample {
            seq,
            stack,
            ..Sample::zeroed()
        };
        Joined::Pair(s, c)
    }

    #[test]
    fn the_stack_alone_is_recorded_first_after_the_quiet_time() {
        let cfg = DesignerConfig {
            settle_s: 0.0,
            quiet_s: 0.002,
            stack_seconds: 0.005,
            ..Default::default()
        };
        let (spec, rig) = small();
        let dist = Disturbance::Random {
            rms: 0.1,
            f_min: 1.0,
            f_max: 400.0,
            seed: 1,
        };
        let mut job = IdentifyJob::new(spec, &cfg, &dist, rig.clone());
        assert_eq!(
            job.progress(),
            (0, 10),
            "2 quiet, 5 stack samples, then 3 excited"
        );
        assert_eq!(
            job.action(),
            Action::Wait,
            "no excitation before the stack record"
        );
        // an excitation still running: the quiet time starts after it
        job.on(pair(0, 0.5, 0.1));
        for seq in 1..3 {
            job.on(pair(seq, 0.0, 0.1));
        }
        assert_eq!(
            job.progress(),
            (2, 10),
            "2 quiet samples waited, none recorded"
        );
        assert_eq!(
            job.stage(),
            "stack alone: settling",
            "quiet, the version not yet seen"
        );
        for seq in 3..8 {
            job.on(pair(seq, 0.0, 0.2));
        }
        assert_eq!(job.progress(), (7, 10));
        assert_eq!(job.stage(), "excitation, segment 1 of 1");
        assert_eq!(job.action(), Action::NeedId, "then the excitation");
        let (rec, ..) = job.stack.as_ref().unwrap();
        assert_eq!(rec.columns().stack, vec![0.2; 5]);
        assert_eq!(rec.columns().y.len(), 2, "the sensors are recorded");
        let none = IdentifyJob::new(spec, &cfg, &Disturbance::None, rig);
        assert_eq!(none.progress(), (0, 3), "no disturbance, no stack record");
    }
}
