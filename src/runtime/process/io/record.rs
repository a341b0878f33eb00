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

    /// Writes `seq,t_sample_ns,act1..,stack,sensor1..,acc,applied_param_version,flags`.
    pub fn write(&self, path: &Path, n_act: usize, n_sens: usize) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        // the export's columns by name and order (`log export --csv`), then what io knows
        // of the command: the version applied during the sample (the export's
        // `param_version` is the answering command's, one sample later) and the flags
        write!(f, "seq,t_sample_ns")?;
        for a in 1..=n_act {
            write!(f, ",act{a}")?;
        }
        write!(f, ",stack")?;
        for s in 1..=n_sens {
            write!(f, ",sensor{s}")?;
        }
        writeln!(f, ",acc,applied_param_version,flags")?;
        for r in &self.rows {
            write!(f, "{},{}", r.seq, r.t_sample_ns)?;
            for a in &r.actuators[..n_act] {
                write!(f, ",{a}")?;
            }
            write!(f, ",{}", r.stack)?;
            for s in &r.sensors[..n_sens] {
                write!(f, ",{s}")?;
            }
            writeln!(f, ",{},{},{}", r.acc, r.applied_param_version, r.flags)?;
        }
        f.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_columns_are_the_exports_in_its_order() {
        let mut r = Recorder::new(2);
        let mut s = Sample::zeroed();
        (s.seq, s.flags, s.applied_param_version, s.acc) = (7, 8, 3, 0.5);
        r.push(&s);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.csv");
        r.write(&path, 4, 4).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines = text.lines();
        let head: Vec<&str> = lines.next().unwrap().split(',').collect();
        let export = crate::log::format::Layout {
            n_act: 4,
            n_sens: 4,
            n_modal: 0,
            commands: true,
        }
        .columns();
        assert_eq!(
            head[..12],
            export[..12],
            "seq … acc: the export's names, in its order"
        );
        assert!(
            export.contains(&"flags".to_string()),
            "flags: the export's too"
        );
        assert_eq!(&head[12..], ["applied_param_version", "flags"]);
        let row: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!((row[0], row[11], row[12], row[13]), ("7", "0.5", "3", "8"));
    }
}
