//! The rotating log writer: files `log-00000.mrtlog`, `log-00001.mrtlog`, … in one directory,
//! all of one run ([`RunId`] in every header). Every chunk goes to the OS in one write (a
//! SIGKILL leaves every complete chunk readable); a finished file is fsynced off the writing
//! thread (a rotation never stalls the logger), every file on close.

use super::format::{
    self, FileHeader, KIND_EVENT, KIND_GAP, KIND_KERNEL, KIND_SAMPLES, Layout, MAX_CHUNK_PAYLOAD,
    MAX_EVENT_LEN, Row, RunId,
};
use super::reader::{LogFiles, LogReadError};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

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

/// What a run does with a log directory that holds another run's files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum UsedDir {
    /// Refuse to start.
    #[default]
    Refuse,
    /// Log into `<dir>.2`, `<dir>.3`, … (the first that is free or already this run's).
    New,
}

/// Why a log directory could not be opened for writing.
#[derive(Debug, thiserror::Error)]
pub enum LogOpenError {
    /// I/O.
    #[error("{path}: {source}")]
    Io {
        /// The directory or file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The directory holds another run's log.
    #[error(
        "{dir}: holds the log of another run ({run}, rig '{rig}'); choose another --log-dir or ask for a new directory (--on-used-log-dir new)"
    )]
    InUse {
        /// The directory.
        dir: String,
        /// Its run.
        run: RunId,
        /// Its rig.
        rig: String,
    },
    /// The directory's log is unreadable (mixed, damaged headers, another version).
    #[error("cannot append: {0}")]
    Unreadable(#[from] LogReadError),
    /// No free directory among `<dir>.2` … `<dir>.999`.
    #[error("{0}: no free directory from {0}.2 to {0}.999")]
    NoFreeDir(String),
}

/// The run a directory's log belongs to (`None`: no log files, or only headerless ones).
pub fn dir_run(dir: &Path) -> Result<Option<FileHeader>, LogOpenError> {
    let has_files = dir.is_dir()
        && !list_files(dir)
            .map_err(|source| LogOpenError::Io {
                path: dir.display().to_string(),
                source,
            })?
            .is_empty();
    if !has_files {
        return Ok(None);
    }
    Ok(LogFiles::open(dir)?.header().cloned())
}

/// The directory a run logs into: `dir` itself when it is free or already this run's;
/// otherwise an error ([`UsedDir::Refuse`]) or the first such `<dir>.N` ([`UsedDir::New`]).
pub fn resolve_dir(dir: &Path, run: RunId, policy: UsedDir) -> Result<PathBuf, LogOpenError> {
    let mine = |d: &Path| -> Result<Result<(), FileHeader>, LogOpenError> {
        Ok(match dir_run(d)? {
            Some(h) if h.run_id != run => Err(h),
            _ => Ok(()),
        })
    };
    match (mine(dir)?, policy) {
        (Ok(()), _) => return Ok(dir.to_path_buf()),
        (Err(h), UsedDir::Refuse) => {
            return Err(LogOpenError::InUse {
                dir: dir.display().to_string(),
                run: h.run_id,
                rig: h.rig,
            });
        }
        (Err(_), UsedDir::New) => {}
    }
    for n in 2..1000 {
        let mut name = dir.as_os_str().to_owned();
        name.push(format!(".{n}"));
        let d = PathBuf::from(name);
        if mine(&d)?.is_ok() {
            return Ok(d);
        }
    }
    Err(LogOpenError::NoFreeDir(dir.display().to_string()))
}

/// What a writer stamps into every file header.
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// The run.
    pub run_id: RunId,
    /// The rig's name.
    pub rig: String,
    /// Sample rate [Hz].
    pub fs_hz: f64,
}

impl RunInfo {
    /// A new run of rig `rig` at `fs_hz`.
    pub fn new(rig: &str, fs_hz: f64) -> RunInfo {
        RunInfo {
            run_id: RunId::new(),
            rig: rig.to_string(),
            fs_hz,
        }
    }
}

/// Appends chunks to a log directory.
pub struct LogWriter {
    dir: PathBuf,
    run: RunInfo,
    rotation: Rotation,
    file: File,
    index: u32,
    bytes: u64,
    opened: std::time::Instant,
    buf: Vec<u8>,
    syncs: Vec<JoinHandle<std::io::Result<()>>>,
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
            .filter(|i| name == file_name(*i))
        // log-0000.mrtlog is no file of the log
        {
            v.push((i, p));
        }
    }
    v.sort();
    Ok(v)
}

impl LogWriter {
    /// Opens a new file after any existing ones in `dir` (created if needed), which must be
    /// free or hold this run's log. Returns the writer and the last sample seq already on disk
    /// (logged or covered by a gap), so that a restarted logger can record the gap since.
    pub fn open(
        dir: &Path,
        run: RunInfo,
        rotation: Rotation,
    ) -> Result<(Self, Option<u64>), LogOpenError> {
        let io = |source| LogOpenError::Io {
            path: dir.display().to_string(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        resolve_dir(dir, run.run_id, UsedDir::Refuse)?;
        let files = list_files(dir).map_err(io)?;
        let last = match files.is_empty() {
            true => None,
            false => LogFiles::open(dir)?.last_seq()?,
        };
        let index = files.last().map_or(0, |(i, _)| i + 1);
        let file = Self::create(dir, index, &run).map_err(|source| LogOpenError::Io {
            path: dir.join(file_name(index)).display().to_string(),
            source,
        })?;
        let header = format::FILE_HEADER_LEN as u64;
        let w = LogWriter {
            dir: dir.to_path_buf(),
            run,
            rotation,
            file,
            index,
            bytes: header,
            opened: std::time::Instant::now(),
            buf: Vec::with_capacity(1 << 20),
            syncs: Vec::new(),
            total_bytes: header,
        };
        Ok((w, last))
    }

    fn create(dir: &Path, index: u32, run: &RunInfo) -> std::io::Result<File> {
        let mut f = OpenOptions::new()
            .create_new(true)
            .write(true)
            .open(dir.join(file_name(index)))?;
        let created_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let h = FileHeader {
            created_ns,
            run_id: run.run_id,
            rig: run.rig.clone(),
            fs_hz: run.fs_hz,
            file_index: index,
            version: format::VERSION,
        };
        f.write_all(&h.encode())?;
        Ok(f)
    }

    /// The file being written.
    pub fn current_path(&self) -> PathBuf {
        self.dir.join(file_name(self.index))
    }

    /// `e`, naming the file being written.
    fn named(&self, e: std::io::Error) -> std::io::Error {
        std::io::Error::new(e.kind(), format!("{}: {e}", self.current_path().display()))
    }

    fn put(&mut self, chunk: Vec<u8>) -> std::io::Result<()> {
        self.file.write_all(&chunk).map_err(|e| self.named(e))?;
        self.bytes += chunk.len() as u64;
        self.total_bytes += chunk.len() as u64;
        if self.bytes >= self.rotation.max_bytes
            || self.opened.elapsed().as_secs_f64() >= self.rotation.max_secs
        {
            self.rotate()?;
        }
        Ok(())
    }

    /// Starts the next file; the finished one is fsynced on a thread of its own.
    fn rotate(&mut self) -> std::io::Result<()> {
        let path = self.dir.join(file_name(self.index + 1));
        let next = Self::create(&self.dir, self.index + 1, &self.run)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        let done = std::mem::replace(&mut self.file, next);
        self.index += 1;
        self.bytes = format::FILE_HEADER_LEN as u64;
        self.total_bytes += format::FILE_HEADER_LEN as u64;
        self.opened = std::time::Instant::now();
        self.reap_syncs(false)?;
        self.syncs.push(std::thread::spawn(move || done.sync_all()));
        Ok(())
    }

    /// Joins the finished fsync threads (all of them with `all`), returning the first error.
    fn reap_syncs(&mut self, all: bool) -> std::io::Result<()> {
        let mut first_err = Ok(());
        let mut keep = Vec::new();
        for h in self.syncs.drain(..) {
            if !all && !h.is_finished() {
                keep.push(h);
                continue;
            }
            let r = h
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("fsync thread panicked")));
            if first_err.is_ok() {
                first_err = r;
            }
        }
        self.syncs = keep;
        first_err
    }

    /// Writes rows as chunks, one per run of rows with the same layout (split to stay within
    /// [`MAX_CHUNK_PAYLOAD`], and where the loop's cycle count does not follow on), each
    /// chunk's first row with a kernel state preceded by that state ([`format::KIND_KERNEL`]).
    pub fn write_rows(&mut self, rows: &[Row]) -> std::io::Result<()> {
        let mut start = 0;
        let mut last_cycle = None;
        for i in 1..=rows.len() {
            let fits = |n: usize| (n + 1) * rows[start].layout().row_len() <= MAX_CHUNK_PAYLOAD;
            let r = &rows[i - 1];
            if r.has_command {
                last_cycle = Some(r.loop_cycle);
            }
            let breaks = rows.get(i).is_some_and(|n| {
                n.has_command
                    && n.commands
                    && last_cycle.is_some_and(|c| n.loop_cycle != c.wrapping_add(1))
            });
            if i == rows.len()
                || rows[i].layout() != rows[start].layout()
                || !fits(i - start)
                || breaks
            {
                self.write_chunk(&rows[start..i])?;
                start = i;
            }
        }
        Ok(())
    }

    /// One chunk of rows of one layout, after the kernel state of its first row with one.
    fn write_chunk(&mut self, rows: &[Row]) -> std::io::Result<()> {
        let Some(first) = rows.first() else {
            return Ok(());
        };
        if let Some((seq, k)) = rows.iter().find_map(|r| r.kernel.map(|k| (r.seq, k))) {
            let c = format::chunk(KIND_KERNEL, Layout::NONE, seq, 1, &k.encode());
            self.put(c)?;
        }
        self.buf.clear();
        for r in rows {
            r.encode(&mut self.buf);
        }
        let c = format::chunk(
            KIND_SAMPLES,
            first.layout(),
            first.seq,
            rows.len() as u32,
            &self.buf,
        );
        self.put(c)
    }

    /// Records that `len` samples from `first_seq` were never received: one record, so a gap
    /// holds at most u32::MAX samples (longer: an error, nothing written).
    pub fn write_gap(&mut self, first_seq: u64, len: u64) -> std::io::Result<()> {
        // one record whatever happens: a longer gap is refused, never split into millions
        let n = u32::try_from(len).map_err(|_| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("a gap of {len} samples does not fit one record"),
            )
        })?;
        if n == 0 {
            return Ok(());
        }
        self.put(format::chunk(KIND_GAP, Layout::NONE, first_seq, n, &[]))
    }

    /// Records an event text at sample `seq` (cut to [`MAX_EVENT_LEN`] bytes).
    pub fn write_event(&mut self, seq: u64, text: &str) -> std::io::Result<()> {
        let mut end = text.len().min(MAX_EVENT_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let c = format::chunk(KIND_EVENT, Layout::NONE, seq, 1, &text.as_bytes()[..end]);
        self.put(c)
    }

    /// Flushes and fsyncs every file.
    pub fn close(&mut self) -> std::io::Result<()> {
        self.file.flush().map_err(|e| self.named(e))?;
        self.file.sync_all().map_err(|e| self.named(e))?;
        self.reap_syncs(true)
    }
}
