//! Latency histograms (HdrHistogram, ns) per stage, their percentiles, and the files written on
//! exit: one HdrHistogram percentile-distribution text file (`.hgrm`) per stage and a JSON
//! summary; with a latency directory also an interval log per stage
//! ([`super::interval_log`]).

use super::interval_log::IntervalLog;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One stage's histogram. `record` never allocates (values are clamped into [1 ns, 10 s]).
#[derive(Debug, Clone)]
pub struct Stage {
    /// Stage name, e.g. `e2e`.
    pub name: String,
    hist: Histogram<u64>,
    over: u64,
}

/// Summary of one stage [ns].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Values recorded.
    pub count: u64,
    /// Minimum.
    pub min_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// 99.99th percentile.
    pub p9999_ns: u64,
    /// Maximum.
    pub max_ns: u64,
    /// Mean.
    pub mean_ns: f64,
    /// Values above a stage's deadline, if it has one.
    pub over_deadline: u64,
}

const HIGHEST: u64 = 10_000_000_000;

impl Stage {
    /// An empty stage with 3 significant digits over 1 ns … 10 s.
    pub fn new(name: &str) -> Self {
        Stage {
            name: name.to_string(),
            hist: Histogram::new_with_bounds(1, HIGHEST, 3).expect("valid histogram bounds"),
            over: 0,
        }
    }

    /// Records one value [ns].
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.hist.saturating_record(ns.clamp(1, HIGHEST));
    }

    /// Records one value and counts it if above `deadline_ns`.
    #[inline]
    pub fn record_with_deadline(&mut self, ns: u64, deadline_ns: u64) {
        self.record(ns);
        if ns > deadline_ns {
            self.over += 1;
        }
    }

    /// Number of values.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// The summary.
    pub fn summary(&self) -> Summary {
        let h = &self.hist;
        let q = |x: f64| {
            if h.is_empty() {
                0
            } else {
                h.value_at_quantile(x)
            }
        };
        Summary {
            count: h.len(),
            min_ns: if h.is_empty() { 0 } else { h.min() },
            p50_ns: q(0.5),
            p90_ns: q(0.9),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            p9999_ns: q(0.9999),
            max_ns: if h.is_empty() { 0 } else { h.max() },
            mean_ns: if h.is_empty() { 0.0 } else { h.mean() },
            over_deadline: self.over,
        }
    }

    /// HdrHistogram's percentile-distribution text (`outputPercentileDistribution`, the
    /// `.hgrm` format), values in µs: `Value Percentile TotalCount 1/(1-Percentile)` rows, the
    /// last (percentile 1) without the fourth column, and the footer with the histogram's
    /// bucket and sub-bucket counts.
    pub fn hgrm(&self) -> String {
        let h = &self.hist;
        let mut s = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
        if !h.is_empty() {
            let mut total = 0u64;
            for v in h.iter_quantiles(5) {
                total += v.count_since_last_iteration();
                let p = v.quantile_iterated_to();
                let value = v.value_iterated_to() as f64 / 1000.0;
                if p < 1.0 {
                    s.push_str(&format!(
                        "{value:12.3} {p:14.12} {total:10} {:14.2}\n",
                        1.0 / (1.0 - p)
                    ));
                } else {
                    s.push_str(&format!("{value:12.3} {p:14.12} {total:10}\n"));
                }
            }
        }
        let sm = self.summary();
        s.push_str(&format!(
            "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]\n#[Max     = {:12.3}, Total count    = {:12}]\n#[Buckets = {:12}, SubBuckets     = {:12}]\n",
            sm.mean_ns / 1000.0,
            if h.is_empty() { 0.0 } else { h.stdev() / 1000.0 },
            sm.max_ns as f64 / 1000.0,
            sm.count,
            h.buckets(),
            sub_bucket_count(h.sigfig()),
        ));
        s
    }

    /// Merges another stage's values into this one.
    pub fn merge(&mut self, other: &Stage) {
        let _ = self.hist.add(&other.hist);
        self.over += other.over;
    }
}

/// HdrHistogram's sub-bucket count for `sigfig` significant digits: the power of two that
/// resolves 2·10^sigfig (2048 for 3 digits).
pub fn sub_bucket_count(sigfig: u8) -> u64 {
    (2 * 10u64.pow(sigfig as u32)).next_power_of_two()
}

/// One row of a `.hgrm` file: value [µs], percentile, total count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HgrmRow {
    /// Value [µs].
    pub value_us: f64,
    /// Percentile (0…1).
    pub percentile: f64,
    /// Values up to here.
    pub total: u64,
}

/// Reads the rows of a `.hgrm` percentile distribution (header and footer skipped; the last,
/// three-column row at percentile 1 — the maximum — included).
pub fn read_hgrm(text: &str) -> Vec<HgrmRow> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let t: Vec<&str> = l.split_whitespace().collect();
            if !(3..=4).contains(&t.len()) {
                return None;
            }
            let row = HgrmRow {
                value_us: t[0].parse().ok()?,
                percentile: t[1].parse().ok()?,
                total: t[2].parse().ok()?,
            };
            (row.value_us.is_finite() && (0.0..=1.0).contains(&row.percentile)).then_some(row)
        })
        .collect()
}

/// The stages of one process.
#[derive(Debug, Clone)]
pub struct StageSet {
    /// Process name (`io`, `loop`, …).
    pub process: String,
    /// Its stages.
    pub stages: Vec<Stage>,
    /// Deadline misses counted by the process.
    pub misses: u64,
    /// Cycles run.
    pub cycles: u64,
    /// Watchdog trips (io).
    pub watchdog_trips: u64,
}

/// The JSON summary written on exit.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// Process name.
    pub process: String,
    /// Cycles run.
    pub cycles: u64,
    /// Deadline misses.
    pub misses: u64,
    /// Watchdog trips (io; 0 for the other processes).
    #[serde(default)]
    pub watchdog_trips: u64,
    /// Per stage.
    pub stages: Vec<(String, Summary)>,
}

impl StageSet {
    /// A set of named, empty stages.
    pub fn new(process: &str, names: &[&str]) -> Self {
        StageSet {
            process: process.to_string(),
            stages: names.iter().map(|n| Stage::new(n)).collect(),
            misses: 0,
            cycles: 0,
            watchdog_trips: 0,
        }
    }

    /// The JSON summary.
    pub fn summary(&self) -> RunSummary {
        RunSummary {
            process: self.process.clone(),
            cycles: self.cycles,
            misses: self.misses,
            watchdog_trips: self.watchdog_trips,
            stages: self
                .stages
                .iter()
                .map(|s| (s.name.clone(), s.summary()))
                .collect(),
        }
    }

    /// Writes `<process>_<stage>.hgrm` per stage and `<process>_summary.json` into `dir`.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        for s in &self.stages {
            std::fs::write(
                dir.join(format!("{}_{}.hgrm", self.process, s.name)),
                s.hgrm(),
            )?;
        }
        let json = serde_json::to_string_pretty(&self.summary()).map_err(std::io::Error::other)?;
        std::fs::write(dir.join(format!("{}_summary.json", self.process)), json)
    }
}

/// Up to `N` stage values of one cycle [ns]; 0 means "not measured this cycle".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleTimes<const N: usize = 4> {
    /// Values per stage, in the order of the [`StageSet`].
    pub values: [u64; N],
}

impl<const N: usize> Default for CycleTimes<N> {
    fn default() -> Self {
        CycleTimes { values: [0; N] }
    }
}

/// The RT side of a latency channel: [`Probe::push`] is wait-free and never allocates.
pub struct Probe<const N: usize = 4> {
    tx: rtrb::Producer<CycleTimes<N>>,
    /// Records dropped because the collector fell behind.
    pub dropped: u64,
}

impl<const N: usize> Probe<N> {
    /// Hands one cycle's values to the collector.
    #[inline]
    pub fn push(&mut self, t: CycleTimes<N>) {
        if self.tx.push(t).is_err() {
            self.dropped += 1;
        }
    }
}

/// The non-RT side: drains the probe into histograms (and, when asked, interval logs).
pub struct Collector<const N: usize = 4> {
    rx: rtrb::Consumer<CycleTimes<N>>,
    /// The histograms.
    pub set: StageSet,
    /// Per-stage deadline [ns] (`u64::MAX`: none).
    pub deadlines: [u64; N],
    /// The `.hlog` files, when a latency directory was given ([`Collector::log_intervals`]).
    pub intervals: Option<IntervalLog>,
}

impl<const N: usize> Collector<N> {
    /// Records everything pushed so far; returns how many cycles.
    pub fn drain(&mut self) -> usize {
        let mut n = 0;
        while let Ok(t) = self.rx.pop() {
            for (i, st) in self.set.stages.iter_mut().enumerate().take(N) {
                if t.values[i] > 0 {
                    st.record_with_deadline(t.values[i], self.deadlines[i]);
                    if let Some(l) = self.intervals.as_mut() {
                        l.record(i, t.values[i]);
                    }
                }
            }
            n += 1;
        }
        if let Some(l) = self.intervals.as_mut()
            && let Err(e) = l.roll(std::time::Instant::now())
        {
            tracing::warn!("latency interval log: {e}; no more intervals");
            self.intervals = None;
        }
        n
    }

    /// Starts an interval log (`<process>_<stage>.hlog`) per stage in `dir`.
    pub fn log_intervals(&mut self, dir: &Path) {
        let names: Vec<&str> = self.set.stages.iter().map(|s| s.name.as_str()).collect();
        match IntervalLog::create(dir, &self.set.process, &names) {
            Ok(l) => self.intervals = Some(l),
            Err(e) => tracing::warn!("cannot write latency intervals to {}: {e}", dir.display()),
        }
    }

    /// Writes the last interval and the `.hgrm` files and summary (if `dir`).
    pub fn finish(&mut self, dir: Option<&Path>) -> std::io::Result<()> {
        if let Some(l) = self.intervals.as_mut() {
            l.finish(std::time::Instant::now())?;
        }
        dir.map_or(Ok(()), |d| self.set.write(d))
    }
}

/// A probe/collector pair for the named stages (at most `N`), buffering `capacity` cycles.
pub fn channel<const N: usize>(
    process: &str,
    names: &[&str],
    capacity: usize,
) -> (Probe<N>, Collector<N>) {
    let (tx, rx) = rtrb::RingBuffer::new(capacity);
    (
        Probe { tx, dropped: 0 },
        Collector {
            rx,
            set: StageSet::new(process, &names[..names.len().min(N)]),
            deadlines: [u64::MAX; N],
            intervals: None,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hgrm_is_hdrhistograms_format_and_reads_back_with_its_maximum() {
        let mut st = Stage::new("e2e");
        for v in 1..=1000u64 {
            st.record(v * 1000); // 1 … 1000 µs
        }
        let text = st.hgrm();
        assert!(
            text.lines().all(|l| !l.ends_with(' ')),
            "no trailing spaces"
        );
        assert!(text.contains("SubBuckets     =         2048]"), "{text}");
        assert_eq!(sub_bucket_count(3), 2048);
        assert_eq!(sub_bucket_count(2), 256);
        let rows = read_hgrm(&text);
        let last = rows.last().unwrap();
        assert_eq!(
            (last.percentile, last.total),
            (1.0, 1000),
            "the max row is read"
        );
        assert!(
            (last.value_us - 1000.0).abs() <= 1.0,
            "max {} µs",
            last.value_us
        );
        let median = rows.iter().find(|r| r.percentile >= 0.5).unwrap();
        assert!(
            (median.value_us - 500.0).abs() <= 1.0,
            "p50 {} µs",
            median.value_us
        );
        assert!(rows.windows(2).all(|w| w[0].total <= w[1].total));
    }
}
