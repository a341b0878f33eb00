//! Reading logs: [`LogFiles`] lists a log's files and checks that their headers belong to one
//! run; [`LogStream`] yields their items in constant memory ([`super::scan`] checks every
//! chunk's CRCs and survives damage); [`LogReader`] collects them for small logs and tests.

use super::format::{FILE_HEADER_LEN, FileHeader, HeaderError, Layout, Row, RunId};
use super::scan::Scan;
use super::verify::{Verifier, Verify};
use super::writer::list_files;
use std::io::Read;
use std::path::{Path, PathBuf};

/// One record of a log.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// Consecutive sample rows.
    Rows(Vec<Row>),
    /// `len` samples from `first` never received.
    Gap {
        /// First missing seq.
        first: u64,
        /// Number missing.
        len: u64,
    },
    /// An event.
    Event {
        /// Sample it refers to.
        seq: u64,
        /// Text.
        text: String,
    },
    /// The kernel state the command of sample `seq` was computed from (format version 3).
    Kernel {
        /// The sample.
        seq: u64,
        /// The state.
        record: super::format::KernelRecord,
    },
}

/// Why a log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    /// I/O.
    #[error("{path}: {source}")]
    Io {
        /// Path.
        path: String,
        /// Error.
        source: std::io::Error,
    },
    /// A file header was refused.
    #[error("{path}: {source}")]
    Header {
        /// The file.
        path: String,
        /// Why.
        source: HeaderError,
    },
    /// An empty directory.
    #[error("{0}: no log-*.mrtlog files")]
    Empty(String),
    /// Files of two runs in one directory.
    #[error(
        "{second}: belongs to run {second_run}, {first} to run {first_run}: a log directory holds one run"
    )]
    MixedRuns {
        /// The first file.
        first: String,
        /// Its run.
        first_run: RunId,
        /// A file of another run.
        second: String,
        /// That run.
        second_run: RunId,
    },
    /// A file's header names another index than its file name.
    #[error("{path}: its header says it is file {index} of its run")]
    Misnumbered {
        /// The file.
        path: String,
        /// The index in its header.
        index: u32,
    },
}

/// The files of one log run, their headers checked.
#[derive(Debug, Clone)]
pub struct LogFiles {
    /// Files with a header, in order, with it.
    pub files: Vec<(PathBuf, FileHeader)>,
    /// Files too short for a header (a logger killed as it created them) [bytes they hold].
    pub headerless_bytes: u64,
    /// File indices missing between the first and the last (deleted or never written).
    pub missing_files: Vec<u32>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> LogReadError + '_ {
    move |source| LogReadError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Reads a file's header: `Ok(None)` for a file shorter than a header.
fn read_header(path: &Path) -> Result<(Option<FileHeader>, u64), LogReadError> {
    let mut f = std::fs::File::open(path).map_err(io_err(path))?;
    let mut b = Vec::with_capacity(FILE_HEADER_LEN);
    (&mut f)
        .take(FILE_HEADER_LEN as u64)
        .read_to_end(&mut b)
        .map_err(io_err(path))?;
    let header = |source| LogReadError::Header {
        path: path.display().to_string(),
        source,
    };
    match FileHeader::decode(&b) {
        Ok(h) => Ok((Some(h), 0)),
        Err(HeaderError::Damaged("short")) => Ok((None, b.len() as u64)),
        Err(HeaderError::NotALog) if b.len() < 8 && super::format::FILE_MAGIC.starts_with(&b) => {
            Ok((None, b.len() as u64))
        }
        Err(e) => Err(header(e)),
    }
}

impl LogFiles {
    /// A log directory (all `log-*.mrtlog` in order) or one file.
    pub fn open(path: &Path) -> Result<LogFiles, LogReadError> {
        let name = path.display().to_string();
        let dir = path.is_dir();
        let listed: Vec<(Option<u32>, PathBuf)> = if dir {
            let l = list_files(path).map_err(io_err(path))?;
            l.into_iter().map(|(i, p)| (Some(i), p)).collect()
        } else {
            vec![(None, path.to_path_buf())]
        };
        if listed.is_empty() {
            return Err(LogReadError::Empty(name));
        }
        let mut out = LogFiles {
            files: Vec::new(),
            headerless_bytes: 0,
            missing_files: Vec::new(),
        };
        for (index, p) in listed {
            let (h, short) = read_header(&p)?;
            out.headerless_bytes += short;
            let Some(h) = h else { continue };
            out.check(index, &p, &h)?;
            out.files.push((p, h));
        }
        Ok(out)
    }

    fn check(&mut self, index: Option<u32>, p: &Path, h: &FileHeader) -> Result<(), LogReadError> {
        if let Some(i) = index
            && i != h.file_index
        {
            return Err(LogReadError::Misnumbered {
                path: p.display().to_string(),
                index: h.file_index,
            });
        }
        if let Some((p0, h0)) = self.files.first()
            && h0.run_id != h.run_id
        {
            return Err(LogReadError::MixedRuns {
                first: p0.display().to_string(),
                first_run: h0.run_id,
                second: p.display().to_string(),
                second_run: h.run_id,
            });
        }
        if index.is_some() {
            let prev = self.files.last().map_or(0, |(_, h)| h.file_index + 1);
            let room = super::verify::MAX_ANOMALIES.saturating_sub(self.missing_files.len());
            self.missing_files.extend((prev..h.file_index).take(room));
        }
        Ok(())
    }

    /// The run's header (of its first file), if any file has one.
    pub fn header(&self) -> Option<&FileHeader> {
        self.files.first().map(|(_, h)| h)
    }

    /// Every item of every file, in order.
    pub fn stream(&self) -> LogStream<'_> {
        LogStream {
            files: self,
            next_file: 0,
            scan: None,
            damaged: 0,
            truncated_bytes: self.headerless_bytes,
            work_bytes: 0,
        }
    }

    /// The last seq logged or covered by a gap (reading files from the last one back until one
    /// has a sample or a gap).
    pub fn last_seq(&self) -> Result<Option<u64>, LogReadError> {
        for i in (0..self.files.len()).rev() {
            let mut s = self.stream();
            s.next_file = i;
            let mut last = None;
            while let Some(item) = s.next_in_file()? {
                last = item_last_seq(&item).or(last);
            }
            if last.is_some() {
                return Ok(last);
            }
        }
        Ok(None)
    }

    /// The summary `modalrt log verify` prints, reading the log once in constant memory.
    pub fn verify(&self) -> Result<Verify, LogReadError> {
        let mut v = Verifier::default();
        let mut s = self.stream();
        while let Some(item) = s.next_item()? {
            v.push(&item);
        }
        Ok(v.finish(self, s.damaged, s.truncated_bytes))
    }
}

/// The last seq an item covers.
fn item_last_seq(i: &Item) -> Option<u64> {
    match i {
        Item::Rows(r) => r.last().map(|r| r.seq),
        Item::Gap { first, len } if *len > 0 => first.checked_add(len - 1),
        _ => None,
    }
}

/// The items of a log's files, one chunk in memory at a time.
pub struct LogStream<'a> {
    files: &'a LogFiles,
    next_file: usize,
    scan: Option<(usize, Scan<std::fs::File>)>,
    /// Damaged places so far.
    pub damaged: u64,
    /// Bytes of incomplete chunks (and headerless files) so far.
    pub truncated_bytes: u64,
    /// Bytes the scans examined so far (see [`Scan::work_bytes`]).
    pub work_bytes: u64,
}

impl LogStream<'_> {
    /// The next item of the current file only (`None` at its end).
    fn next_in_file(&mut self) -> Result<Option<Item>, LogReadError> {
        if self.scan.is_none() {
            let Some((p, _)) = self.files.files.get(self.next_file) else {
                return Ok(None);
            };
            let mut f = std::fs::File::open(p).map_err(io_err(p))?;
            let mut skip = [0u8; FILE_HEADER_LEN];
            f.read_exact(&mut skip).map_err(io_err(p))?;
            let version = self.files.files[self.next_file].1.version;
            self.scan = Some((self.next_file, Scan::of_version(f, version)));
            self.next_file += 1;
        }
        let Some((i, scan)) = self.scan.as_mut() else {
            return Ok(None);
        };
        let item = scan.next_item().map_err(io_err(&self.files.files[*i].0))?;
        if item.is_none() {
            self.damaged += scan.damaged;
            self.truncated_bytes += scan.truncated_bytes;
            self.work_bytes += scan.work_bytes;
            self.scan = None;
        }
        Ok(item)
    }

    /// The next item of the log, `None` at its end.
    pub fn next_item(&mut self) -> Result<Option<Item>, LogReadError> {
        while self.next_file < self.files.files.len() || self.scan.is_some() {
            if let Some(i) = self.next_in_file()? {
                return Ok(Some(i));
            }
        }
        Ok(None)
    }
}

/// A whole log in memory: for logs that fit (tests, the demo, H1 over a run).
#[derive(Debug, Clone)]
pub struct LogReader {
    /// The files and their headers.
    pub log: LogFiles,
    /// Files read, in order.
    pub files: Vec<PathBuf>,
    /// Items in file order.
    pub items: Vec<Item>,
    /// Damaged places (chunks whose CRC failed, bytes that were not a chunk).
    pub crc_errors: u64,
    /// Bytes of incomplete trailing chunks.
    pub truncated_bytes: u64,
}

impl LogReader {
    /// Opens and reads a log directory (all `log-*.mrtlog` in order) or one file.
    pub fn open(path: &Path) -> Result<Self, LogReadError> {
        let log = LogFiles::open(path)?;
        let mut s = log.stream();
        let mut items = Vec::new();
        while let Some(i) = s.next_item()? {
            items.push(i);
        }
        let (crc_errors, truncated_bytes) = (s.damaged, s.truncated_bytes);
        Ok(LogReader {
            files: log.files.iter().map(|(p, _)| p.clone()).collect(),
            log,
            items,
            crc_errors,
            truncated_bytes,
        })
    }

    /// The sample rate the log was recorded at [Hz].
    pub fn fs_hz(&self) -> Option<f64> {
        self.log.header().map(|h| h.fs_hz)
    }

    /// Every sample row, in order.
    pub fn rows(&self) -> impl Iterator<Item = &Row> {
        self.items.iter().flat_map(|i| match i {
            Item::Rows(r) => r.as_slice(),
            _ => &[],
        })
    }

    /// The widest layout of all rows (the channel counts are fixed per rig; only the number of
    /// modal channels can change with the parameter set).
    pub fn layout(&self) -> Option<Layout> {
        self.rows().map(Row::layout).reduce(Layout::widest)
    }

    /// The last seq logged or covered by a gap.
    pub fn last_seq(&self) -> Option<u64> {
        self.items.iter().rev().find_map(item_last_seq)
    }

    /// The verification summary.
    pub fn verify(&self) -> Verify {
        let mut v = Verifier::default();
        self.items.iter().for_each(|i| v.push(i));
        v.finish(&self.log, self.crc_errors, self.truncated_bytes)
    }
}
