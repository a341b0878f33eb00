//! The rotating log writer: files `log-00000.mrtlog`, `log-00001.mrtlog`, … in one directory.
//! Every chunk goes to the OS in one write (a SIGKILL leaves every complete chunk readable);
//! files are fsynced on rotation and on close.

use super::format::{self, KIND_EVENT, KIND_GAP, KIND_SAMPLES, Layout, Row};
use super::reader::LogReader;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// When to start a new file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotation {
    /// Maximum file size [bytes].
    pub max_bytes: u64,
    /// Maximum file age [s].
    pub max_secs: f64,
}

impl Default for Rotation {
    fn default() -> Self {
        Rotation {
            max_bytes: 256 << 20,
            max_secs: 3600.0,
        }
    }
}

/// Appends chunks to a log directory.
pub struct LogWriter {
    dir: PathBuf,
    rig: String,
    rotation: Rotation,
    file: File,
    index: u32,
    bytes: u64,
    opened: std::time::Instant,
    buf: Vec<u8>,
    /// Bytes written since open (all files).
    pub total_bytes: u64,
}

/// File name of log file `i`.
pub fn file_name(i: u32) -> String {
    format!("log-{i:05}.mrtlog")
}

/// Existing log files of a directory, in order, with their index.
pub fn list_files(dir: &Path) -> std::io::Result<Vec<(u32, PathBuf)>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let p = e?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if let Some(i) = name
            .strip_prefix("log-")
            .and_then(|r| r.strip_suffix(".mrtlog"))
            .and_then(|n| n.parse::<u32>().ok())
        {
            v.push((i, p));
        }
    }
    v.sort();
    Ok(v)
}

impl LogWriter {
    /// Opens a new file after any existing ones in `dir` (created if needed). Returns the writer
    /// and the last sample seq already on disk (logged or covered by a gap), so that a restarted
    /// logger can record the gap since.
    pub fn open(dir: &Path, rig: &str, rotation: Rotation) -> std::io::Result<(Self, Option<u64>)> {
        std::fs::create_dir_all(dir)?;
        let files = list_files(dir)?;
        let last = if files.is_empty() {
            None
        } else {
            LogReader::open(dir).ok().and_then(|r| r.last_seq())
        };
        let index = files.last().map_or(0, |(i, _)| i + 1);
        let file = Self::create(dir, index, rig)?;
        Ok((
            LogWriter {
                dir: dir.to_path_buf(),
                rig: rig.to_string(),
                rotation,
                file,
                index,
                bytes: format::FILE_HEADER_LEN as u64,
                opened: std::time::Instant::now(),
                buf: Vec::with_capacity(1 << 20),
                total_bytes: format::FILE_HEADER_LEN as u64,
            },
            last,
        ))
    }

    fn create(dir: &Path, index: u32, rig: &str) -> std::io::Result<File> {
        let mut f = OpenOptions::new()
            .create_new(true)
            .write(true)
            .open(dir.join(file_name(index)))?;
        f.write_all(&format::file_header(rig, crate::rt::now_ns()))?;
        Ok(f)
    }

    /// The file being written.
    pub fn current_path(&self) -> PathBuf {
        self.dir.join(file_name(self.index))
    }

    fn put(&mut self, chunk: Vec<u8>) -> std::io::Result<()> {
        self.file.write_all(&chunk)?;
        self.bytes += chunk.len() as u64;
        self.total_bytes += chunk.len() as u64;
        if self.bytes >= self.rotation.max_bytes
            || self.opened.elapsed().as_secs_f64() >= self.rotation.max_secs
        {
            self.file.sync_all()?;
            self.index += 1;
            self.file = Self::create(&self.dir, self.index, &self.rig)?;
            self.bytes = format::FILE_HEADER_LEN as u64;
            self.total_bytes += format::FILE_HEADER_LEN as u64;
            self.opened = std::time::Instant::now();
        }
        Ok(())
    }

    /// Writes rows as chunks, one per run of rows with the same layout.
    pub fn write_rows(&mut self, rows: &[Row]) -> std::io::Result<()> {
        let mut start = 0;
        for i in 1..=rows.len() {
            if i == rows.len() || rows[i].layout() != rows[start].layout() {
                let layout = rows[start].layout();
                self.buf.clear();
                for r in &rows[start..i] {
                    r.encode(&mut self.buf);
                }
                let c = format::chunk(
                    KIND_SAMPLES,
                    layout,
                    rows[start].seq,
                    (i - start) as u32,
                    &self.buf,
                );
                self.put(c)?;
                start = i;
            }
        }
        Ok(())
    }

    /// Records that `len` samples from `first_seq` were never received.
    pub fn write_gap(&mut self, first_seq: u64, len: u64) -> std::io::Result<()> {
        let l = Layout {
            n_act: 0,
            n_sens: 0,
            n_modal: 0,
        };
        let c = format::chunk(KIND_GAP, l, first_seq, len.min(u32::MAX as u64) as u32, &[]);
        self.put(c)
    }

    /// Records an event text at sample `seq`.
    pub fn write_event(&mut self, seq: u64, text: &str) -> std::io::Result<()> {
        let l = Layout {
            n_act: 0,
            n_sens: 0,
            n_modal: 0,
        };
        let c = format::chunk(KIND_EVENT, l, seq, 1, text.as_bytes());
        self.put(c)
    }

    /// Flushes and fsyncs.
    pub fn close(&mut self) -> std::io::Result<()> {
        self.file.flush()?;
        self.file.sync_all()
    }
}
