//! Latency over time: an HdrHistogram interval log (`.hlog`) per stage beside its `.hgrm`, one
//! histogram per interval (1 s), so the usual HdrHistogram tools (HistogramLogAnalyzer,
//! `hdr-plot`) plot percentiles against time. Values are nanoseconds (the header says so).

use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

/// Interval length.
pub const INTERVAL: Duration = Duration::from_secs(1);

/// One `.hlog` per stage, written interval by interval (never held whole in memory).
pub struct IntervalLog {
    files: Vec<BufWriter<File>>,
    hists: Vec<Histogram<u64>>,
    started: Instant,
    interval_start: Instant,
    serializer: V2DeflateSerializer,
}

fn empty() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid histogram bounds")
}

impl IntervalLog {
    /// Creates `<process>_<stage>.hlog` for each stage in `dir`.
    pub fn create(dir: &Path, process: &str, stages: &[&str]) -> std::io::Result<IntervalLog> {
        std::fs::create_dir_all(dir)?;
        let now = SystemTime::now();
        let mut files = Vec::with_capacity(stages.len());
        let mut serializer = V2DeflateSerializer::new();
        for s in stages {
            let path = dir.join(format!("{process}_{s}.hlog"));
            let mut f = BufWriter::new(File::create(&path)?);
            IntervalLogWriterBuilder::new()
                .add_comment(&format!(
                    "modalrt {process} stage {s}: latency [ns], 1 s intervals"
                ))
                .with_start_time(now)
                .with_base_time(now)
                .begin_log_with(&mut f, &mut serializer)?;
            f.write_all(b"\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"\n")?;
            files.push(f);
        }
        let t = Instant::now();
        Ok(IntervalLog {
            files,
            hists: stages.iter().map(|_| empty()).collect(),
            started: t,
            interval_start: t,
            serializer,
        })
    }

    /// Records a value [ns] of stage `i` into the current interval.
    pub fn record(&mut self, i: usize, ns: u64) {
        if let Some(h) = self.hists.get_mut(i) {
            h.saturating_record(ns.clamp(1, 10_000_000_000));
        }
    }

    /// Writes the current interval when it is [`INTERVAL`] old at `now`.
    pub fn roll(&mut self, now: Instant) -> std::io::Result<()> {
        if now.duration_since(self.interval_start) >= INTERVAL {
            self.write_interval(now)?;
        }
        Ok(())
    }

    /// Writes the interval so far (at exit).
    pub fn finish(&mut self, now: Instant) -> std::io::Result<()> {
        self.write_interval(now)?;
        self.files.iter_mut().try_for_each(|f| f.flush())
    }

    fn write_interval(&mut self, now: Instant) -> std::io::Result<()> {
        let start = self.interval_start.duration_since(self.started);
        let length = now.duration_since(self.interval_start);
        for (f, h) in self.files.iter_mut().zip(&mut self.hists) {
            let mut w = IntervalLogWriterBuilder::new().begin_log_with(f, &mut self.serializer)?;
            w.write_histogram(h, start, length, None)
                .map_err(|e| std::io::Error::other(format!("{e}")))?;
            h.reset();
        }
        self.interval_start = now;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdrhistogram::serialization::Deserializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

    #[test]
    fn intervals_read_back_with_their_counts_and_maxima() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = IntervalLog::create(dir.path(), "io", &["e2e"]).unwrap();
        let t0 = log.started;
        for v in [1_000, 2_000, 30_000] {
            log.record(0, v);
        }
        log.roll(t0 + Duration::from_millis(500)).unwrap(); // not yet a second
        log.roll(t0 + Duration::from_millis(1000)).unwrap();
        log.record(0, 7_000);
        log.finish(t0 + Duration::from_millis(1500)).unwrap();
        let text = std::fs::read(dir.path().join("io_e2e.hlog")).unwrap();
        let mut got = Vec::new();
        for e in IntervalLogIterator::new(&text) {
            if let Ok(LogEntry::Interval(h)) = e {
                let b = base64_decode(h.encoded_histogram());
                let hist: Histogram<u64> =
                    Deserializer::new().deserialize(&mut b.as_slice()).unwrap();
                got.push((
                    h.start_timestamp().as_millis(),
                    h.duration().as_millis(),
                    hist.len(),
                    hist.max(),
                ));
            }
        }
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!((got[0].0, got[0].1, got[0].2), (0, 1000, 3));
        assert!((got[0].3 as f64 / 30_000.0 - 1.0).abs() < 1e-3);
        assert_eq!((got[1].0, got[1].1, got[1].2), (1000, 500, 1));
    }

    fn base64_decode(s: &str) -> Vec<u8> {
        let val = |c: u8| match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            _ => 63,
        };
        let b: Vec<u8> = s.bytes().filter(|&c| c != b'=').map(val).collect();
        b.chunks(4)
            .flat_map(|q| {
                let n = q.iter().fold(0u32, |a, &x| (a << 6) | x as u32) << (6 * (4 - q.len()));
                let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
                bytes.into_iter().take(q.len() * 3 / 4)
            })
            .collect()
    }
}
