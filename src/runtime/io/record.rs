//! Optional in-memory capture of every sample, written as CSV on exit (`--record`). For tests
//! and quick looks; the logger is the lossless recorder.

use crate::ipc::Sample;
use std::io::Write;
use std::path::Path;

/// Preallocated sample capture; `push` never reallocates (it stops at capacity and counts).
pub struct Recorder {
    rows: Vec<Sample>,
    /// Samples not kept because the capacity was reached.
    pub overflow: u64,
}

impl Recorder {
    /// Room for `capacity` samples.
    pub fn new(capacity: usize) -> Self {
        Recorder {
            rows: Vec::with_capacity(capacity),
            overflow: 0,
        }
    }

    /// Keeps one sample.
    #[inline]
    pub fn push(&mut self, s: &Sample) {
        if self.rows.len() < self.rows.capacity() {
            self.rows.push(*s);
        } else {
            self.overflow += 1;
        }
    }

    /// Writes `seq,t_sample_ns,flags,param_version,act1..,stack,sensor1..,acc`.
    pub fn write(&self, path: &Path, n_act: usize, n_sens: usize) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        write!(f, "seq,t_sample_ns,flags,param_version")?;
        for a in 1..=n_act {
            write!(f, ",act{a}")?;
        }
        write!(f, ",stack")?;
        for s in 1..=n_sens {
            write!(f, ",sensor{s}")?;
        }
        writeln!(f, ",acc")?;
        for r in &self.rows {
            write!(
                f,
                "{},{},{},{}",
                r.seq, r.t_sample_ns, r.flags, r.applied_param_version
            )?;
            for a in &r.actuators[..n_act] {
                write!(f, ",{a}")?;
            }
            write!(f, ",{}", r.stack)?;
            for s in &r.sensors[..n_sens] {
                write!(f, ",{s}")?;
            }
            writeln!(f, ",{}", r.acc)?;
        }
        f.flush()
    }
}
