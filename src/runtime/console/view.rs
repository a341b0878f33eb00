//! What the console shows, as pure state fed with the rig's joined rows: the strip charts'
//! decimated points (on the samples' own seq, lost stretches kept as gaps, parameter-version
//! switches as marks), the live spectra (accelerometer PSD and stack → acc H1 with coherence,
//! restarted at each switch, excitation excluded, the first version's kept as the reference)
//! and the loop's end-to-end latency histogram. Everything is bounded by the window it keeps.

use crate::frf::estimate::Window;
use crate::frf::live::{LiveEstimate, LiveFrf};
use crate::log::Row;
use serde_json::{Value, json};
use std::collections::VecDeque;

/// Sample rate of the rig [Hz].
pub const FS: f64 = 10_000.0;
/// Highest frequency the spectra show [Hz].
pub const SPECTRA_FMAX: f64 = 2_000.0;
/// Latency histogram: bin width [µs] and bins (the last holds everything above).
pub const HIST_BIN_US: f64 = 2.0;
/// Bins of the latency histogram.
pub const HIST_BINS: usize = 100;
/// Gaps and version marks kept at most (whatever the window holds).
pub const MAX_EVENTS: usize = 1000;

/// The console's view settings.
#[derive(Debug, Clone, Copy)]
pub struct ViewConfig {
    /// Strip charts keep the samples whose seq is a multiple of this (1: every sample).
    pub decimate: u64,
    /// Seconds of strip chart kept for a page that connects.
    pub keep_s: f64,
    /// Spectra segment [samples].
    pub nperseg: usize,
    /// Spectra window.
    pub window: Window,
    /// Samples the spectra wait after a switch or the end of an excitation (the structure's
    /// transient: a mode of 9 Hz at 0.5 % damping takes 3.5 s per e-fold).
    pub settle: u64,
}

/// One strip-chart point: a sample's seq and its channel values (NaN: no command seen).
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// Sample seq.
    pub seq: u64,
    /// Values in [`View::channels`] order.
    pub values: Vec<f64>,
}

/// The live spectra of one parameter version.
#[derive(Debug, Clone)]
pub struct Spectra {
    /// Parameter version they were measured under.
    pub version: u64,
    /// The estimate.
    pub estimate: LiveEstimate,
}

/// The console's state.
pub struct View {
    cfg: ViewConfig,
    channels: Vec<String>,
    points: VecDeque<Point>,
    gaps: VecDeque<(u64, u64)>,
    marks: VecDeque<(u64, u64)>,
    fresh: (usize, usize, usize),
    version: Option<u64>,
    live: LiveFrf,
    reference: Option<Spectra>,
    excited: VecDeque<(u64, u64)>,
    quiet_from: u64,
    hist: [u64; HIST_BINS],
    /// Rows seen.
    pub rows: u64,
    /// Samples lost to this console (gaps in seq).
    pub lost: u64,
    /// The newest seq seen.
    pub newest: Option<u64>,
}

impl View {
    /// An empty view.
    pub fn new(cfg: ViewConfig) -> Result<View, String> {
        if cfg.decimate == 0 || cfg.decimate > 10_000 {
            return Err(format!("decimation {} must be in 1 … 10000", cfg.decimate));
        }
        Ok(View {
            live: LiveFrf::new(FS, cfg.nperseg, cfg.window)?,
            cfg,
            channels: Vec::new(),
            points: VecDeque::new(),
            gaps: VecDeque::new(),
            marks: VecDeque::new(),
            fresh: (0, 0, 0),
            version: None,
            reference: None,
            excited: VecDeque::new(),
            quiet_from: 0,
            hist: [0; HIST_BINS],
            rows: 0,
            lost: 0,
            newest: None,
        })
    }

    /// The strip charts' decimation.
    pub fn decimate(&self) -> u64 {
        self.cfg.decimate
    }

    /// Channel names, in the order of each point's values.
    pub fn channels(&self) -> &[String] {
        &self.channels
    }

    fn name_channels(&mut self, r: &Row) {
        fn n(p: &'static str, k: usize) -> impl Iterator<Item = String> {
            (1..=k).map(move |i| format!("{p}{i}"))
        }
        let mut c: Vec<String> = n("sensor", r.sensors.len()).collect();
        c.push("acc".into());
        c.push("stack".into());
        c.extend(n("act", r.act.len()));
        // every modal channel the loop can run: a set with fewer leaves the rest empty
        c.extend(n("y", crate::ipc::MAX_MODAL));
        c.extend(n("u", crate::ipc::MAX_MODAL));
        self.channels = c;
    }

    fn values(r: &Row, n_modal: usize) -> Vec<f64> {
        let mut v = r.sensors.clone();
        v.push(r.acc);
        v.push(r.stack);
        v.extend_from_slice(&r.act);
        for m in [&r.modal_y, &r.modal_u] {
            v.extend((0..n_modal).map(|i| m.get(i).copied().unwrap_or(f64::NAN)));
        }
        v
    }

    /// Samples `first … first + len − 1` never reached the console.
    pub fn gap(&mut self, first: u64, len: u64) {
        self.lost += len;
        self.gaps.push_back((first, len));
        self.fresh.1 += 1;
        self.live.interrupt();
    }

    /// The command answering `seq` carried excitation (identification through the loop):
    /// the spectra leave that sample out.
    pub fn excited(&mut self, seq: u64) {
        match self.excited.back_mut() {
            Some((_, end)) if seq <= *end + 1 && seq + 1 >= *end => *end = (*end).max(seq),
            _ => self.excited.push_back((seq, seq)),
        }
        while self.excited.len() > 1024 {
            self.excited.pop_front();
        }
    }

    fn is_excited(&self, seq: u64) -> bool {
        self.excited.iter().any(|(a, b)| (*a..=*b).contains(&seq))
    }

    /// One joined row, in seq order.
    pub fn push(&mut self, r: &Row) {
        if self.channels.is_empty() {
            self.name_channels(r);
        }
        self.rows += 1;
        self.newest = Some(r.seq);
        if r.has_command {
            let us = r.t_cmd_tx_ns.saturating_sub(r.t_sample_ns) as f64 / 1e3;
            self.hist[((us / HIST_BIN_US) as usize).min(HIST_BINS - 1)] += 1;
            if self.version != Some(r.param_version) {
                self.switch(r.seq, r.param_version);
            }
        }
        if self.is_excited(r.seq) {
            self.quiet_from = r.seq + 1 + self.cfg.settle;
        }
        if r.seq < self.quiet_from {
            self.live.interrupt();
        } else {
            self.live.push(r.stack, r.acc);
        }
        if r.seq.is_multiple_of(self.cfg.decimate) {
            let n_modal = self.channels.iter().filter(|c| c.starts_with('y')).count();
            self.points.push_back(Point {
                seq: r.seq,
                values: Self::values(r, n_modal),
            });
            self.fresh.0 += 1;
        }
        self.trim();
    }

    fn switch(&mut self, seq: u64, version: u64) {
        if let Some(old) = self.version {
            let keep = self.reference.is_none() || old == 0;
            if let (true, Some(e)) = (keep, self.live.estimate(SPECTRA_FMAX)) {
                self.reference = Some(Spectra {
                    version: old,
                    estimate: e,
                });
            }
            self.live.reset();
        }
        self.version = Some(version);
        self.quiet_from = self.quiet_from.max(seq + self.cfg.settle);
        self.marks.push_back((seq, version));
        self.fresh.2 += 1;
    }

    fn trim(&mut self) {
        let keep = (self.cfg.keep_s * FS) as u64;
        let Some(oldest) = self.newest.map(|n| n.saturating_sub(keep)) else {
            return;
        };
        while self.points.front().is_some_and(|p| p.seq < oldest) {
            self.points.pop_front();
            self.fresh.0 = self.fresh.0.min(self.points.len());
        }
        for (q, i) in [(&mut self.gaps, 1), (&mut self.marks, 2)] {
            while q.len() > MAX_EVENTS
                || (q.len() > 1 && q.front().is_some_and(|g| g.0 + g.1.min(keep) < oldest))
            {
                q.pop_front();
                let f = if i == 1 {
                    &mut self.fresh.1
                } else {
                    &mut self.fresh.2
                };
                *f = (*f).min(q.len());
            }
        }
    }

    /// The strip chart since the last call (`all`: the whole window kept, for a new page):
    /// `{"type":"strip", "decimate", "channels", "points": [[seq, v…]…], "gaps": [[first,
    /// len]…], "marks": [[seq, version]…], "newest"}`.
    pub fn strip(&mut self, all: bool) -> Value {
        let (np, ng, nm) = if all {
            (self.points.len(), self.gaps.len(), self.marks.len())
        } else {
            self.fresh
        };
        let tail = |n: usize, len: usize| len - n.min(len);
        let points: Vec<Value> = self
            .points
            .range(tail(np, self.points.len())..)
            .map(|p| {
                let mut row = vec![json!(p.seq)];
                row.extend(p.values.iter().map(|v| json!(v)));
                Value::Array(row)
            })
            .collect();
        let pairs = |q: &VecDeque<(u64, u64)>, n: usize| -> Vec<Value> {
            q.range(tail(n, q.len())..)
                .map(|(a, b)| json!([a, b]))
                .collect()
        };
        let v = json!({"type": "strip", "decimate": self.cfg.decimate,
            "channels": self.channels, "points": points, "gaps": pairs(&self.gaps, ng),
            "marks": pairs(&self.marks, nm), "newest": self.newest, "lost": self.lost});
        if !all {
            self.fresh = (0, 0, 0);
        }
        v
    }

    /// The live spectra and the reference (NaN, sent as null: no estimate at that bin):
    /// `{"type":"spectra", "version", "segments", "nperseg", "freqs", "psd", "frf_db", "coherence",
    /// "reference": {…} | null}`.
    pub fn spectra(&self) -> Value {
        let one = |v: u64, e: &LiveEstimate| {
            json!({"version": v, "segments": e.segments, "freqs": e.freqs,
                "psd": e.psd_y,
                "frf_db": e.h.iter().map(|h| db(h.norm())).collect::<Vec<_>>(),
                "coherence": e.coherence})
        };
        let now = self.live.estimate(SPECTRA_FMAX);
        json!({"type": "spectra", "nperseg": self.live.nperseg(),
            "segments": self.live.segments(),
            "current": now.as_ref().map(|e| one(self.version.unwrap_or(0), e)),
            "reference": self.reference.as_ref().map(|r| one(r.version, &r.estimate))})
    }

    /// The latency histogram since the last call: `{"bin_us", "counts"}` (the last bin holds
    /// everything above).
    pub fn take_histogram(&mut self) -> Value {
        let v = json!({"bin_us": HIST_BIN_US, "counts": self.hist.to_vec()});
        self.hist = [0; HIST_BINS];
        v
    }
}

/// 20 log₁₀ of a magnitude; NaN stays NaN.
fn db(m: f64) -> f64 {
    if m.is_finite() {
        20.0 * m.max(1e-300).log10()
    } else {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(seq: u64, version: u64, stack: f64) -> Row {
        Row {
            seq,
            t_sample_ns: seq * 100_000,
            flags: 0,
            has_command: true,
            param_version: version,
            t_cmd_rx_ns: seq * 100_000 + 3_000,
            t_cmd_tx_ns: seq * 100_000 + 7_000,
            act: vec![0.1; 4],
            stack,
            sensors: vec![seq as f64, 0.0, 0.0, 0.0],
            acc: 2.0 * stack,
            modal_y: vec![0.5],
            modal_u: vec![-0.5],
            commands: true,
            loop_cycle: seq,
            cmd: vec![0.1; 4],
            exc: vec![0.0; 4],
            kernel: None,
        }
    }

    fn view(decimate: u64) -> View {
        View::new(ViewConfig {
            decimate,
            keep_s: 1.0,
            nperseg: 64,
            window: Window::Hann,
            settle: 0,
        })
        .unwrap()
    }

    #[test]
    fn points_are_the_samples_at_multiples_of_the_decimation_with_gaps_and_marks() {
        let mut v = view(20);
        for s in 0..100 {
            v.push(&row(s, 0, 1.0));
        }
        v.gap(100, 50);
        for s in 150..300 {
            v.push(&row(s, u64::from(s >= 200), 1.0));
        }
        let m = v.strip(false);
        let seqs: Vec<u64> = m["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p[0].as_u64().unwrap())
            .collect();
        assert_eq!(
            seqs,
            (0..300)
                .step_by(20)
                .filter(|s| !(100..150).contains(s))
                .collect::<Vec<_>>()
        );
        // the point's values are the row's: sensor1 = seq, acc, stack, act, y, u
        let mut want = json!([20, 20.0, 0.0, 0.0, 0.0, 2.0, 1.0, 0.1, 0.1, 0.1, 0.1]);
        let none = vec![Value::Null; crate::ipc::MAX_MODAL - 1];
        for x in [0.5, -0.5] {
            want.as_array_mut().unwrap().push(json!(x));
            want.as_array_mut().unwrap().extend(none.clone());
        }
        assert_eq!(m["points"][1], want);
        assert_eq!(m["gaps"], json!([[100, 50]]));
        assert_eq!(m["marks"], json!([[0, 0], [200, 1]]));
        assert_eq!(v.lost, 50);
        // taken: the next call has only what came since; a new page gets everything kept
        assert_eq!(v.strip(false)["points"], json!([]));
        assert_eq!(
            v.strip(true)["points"].as_array().unwrap().len(),
            seqs.len()
        );
        // latency 7 µs: bin 3 of 2 µs
        let h = v.take_histogram();
        assert_eq!(h["counts"][3], 300 - 50);
    }

    #[test]
    fn spectra_restart_at_a_switch_keep_the_first_version_and_skip_excitation() {
        let mut v = view(1);
        let x = |s: u64| ((s * 7919) % 101) as f64 / 101.0 - 0.5;
        for s in 0..640 {
            v.push(&row(s, 0, x(s)));
        }
        // 640 samples: 19 half-overlapping segments of 64
        assert_eq!(v.spectra()["segments"], 19);
        for s in 640..700 {
            v.excited(s);
        }
        for s in 640..1000 {
            v.push(&row(s, 1, x(s)));
        }
        let sp = v.spectra();
        assert_eq!(sp["reference"]["version"], 0);
        assert_eq!(sp["reference"]["segments"], 19);
        // 300 unexcited samples after the switch: 8 segments
        assert_eq!(sp["segments"], 8);
        // acc = 2·stack: 6.02 dB, coherence 1
        let db = sp["current"]["frf_db"][5].as_f64().unwrap();
        assert!((db - 6.0206).abs() < 1e-6, "{db}");
        assert!(sp["current"]["coherence"][5].as_f64().unwrap() > 0.999_999);
    }

    #[test]
    fn spectra_wait_for_the_transient_after_a_switch_and_after_excitation() {
        let mut v = view(1);
        v.cfg.settle = 100;
        for s in 0..1000 {
            v.push(&row(s, u64::from(s >= 200), 1.0));
        }
        // v0: samples 100 … 199 after the first version's settle (0 … 99 wait): 100 → 2
        // segments of 64 at hop 32; v1 from 300 on: 700 samples → 20
        assert_eq!(v.spectra()["reference"]["segments"], 2);
        assert_eq!(v.spectra()["segments"], 20);
        v.excited(1000);
        for s in 1000..1200 {
            v.push(&row(s, 1, 1.0));
        }
        // the excited sample and 100 after it left out: 1101 … 1199, 99 samples → 2 more
        assert_eq!(v.spectra()["segments"], 22);
    }

    #[test]
    fn the_window_is_bounded() {
        let mut v = view(1);
        for s in 0..30_000 {
            v.push(&row(s, s / 1000, 0.0));
            if s % 100 == 0 {
                v.gap(s, 0);
            }
        }
        let all = v.strip(true);
        assert_eq!(all["points"].as_array().unwrap().len(), 10_001);
        assert!(all["gaps"].as_array().unwrap().len() <= 101);
        assert!(all["marks"].as_array().unwrap().len() <= 11);
        assert!(
            View::new(ViewConfig {
                decimate: 0,
                keep_s: 1.0,
                nperseg: 64,
                window: Window::Hann,
                settle: 0,
            })
            .is_err()
        );
    }
}
