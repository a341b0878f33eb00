//! Reading and verifying logs: every chunk's CRC is checked; a damaged chunk is skipped (and
//! counted) and reading resynchronises on the next chunk magic; a truncated tail (a writer
//! killed mid-chunk) is reported, not fatal.

use super::format::{
    self, CHUNK_HEADER_LEN, CHUNK_MAGIC, FILE_HEADER_LEN, KIND_EVENT, KIND_GAP, KIND_SAMPLES,
    Layout, Row,
};
use super::writer::list_files;
use serde::Serialize;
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
}

/// Why a log could not be read at all.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    /// I/O.
    #[error("cannot read {path}: {source}")]
    Io {
        /// Path.
        path: String,
        /// Error.
        source: std::io::Error,
    },
    /// Not a modalrt log.
    #[error("{0}: not a modalrt log (bad file magic)")]
    NotALog(String),
    /// An empty directory.
    #[error("{0}: no log-*.mrtlog files")]
    Empty(String),
}

/// The files of a log with their decoded items and damage report.
#[derive(Debug, Clone)]
pub struct LogReader {
    /// Files read, in order.
    pub files: Vec<PathBuf>,
    /// Items in file order.
    pub items: Vec<Item>,
    /// Chunks whose CRC (or magic) failed.
    pub crc_errors: u64,
    /// Bytes of incomplete trailing chunks.
    pub truncated_bytes: u64,
}

/// The summary `modalrt log verify` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verify {
    /// Sample rows.
    pub samples: u64,
    /// First seq (logged or gap).
    pub first_seq: Option<u64>,
    /// Last seq (logged or gap).
    pub last_seq: Option<u64>,
    /// Explicit gap records [first, len].
    pub gaps: Vec<(u64, u64)>,
    /// Chunks that failed their CRC.
    pub crc_errors: u64,
    /// Seq ranges missing without a gap record (lost with a damaged chunk) [first, len].
    pub unaccounted: Vec<(u64, u64)>,
    /// Rows without their answering command.
    pub rows_without_command: u64,
    /// Event records.
    pub events: u64,
    /// Files.
    pub files: usize,
    /// Bytes of an incomplete trailing chunk (a writer killed mid-write).
    pub truncated_bytes: u64,
    /// (seq, expected at least): rows or gaps that go backwards or repeat a seq, or follow
    /// seq u64::MAX (at most [`MAX_ANOMALIES`] listed; a log written by one run has none).
    pub out_of_order: Vec<(u64, u64)>,
}

/// Most out-of-order places listed by [`LogReader::verify`].
pub const MAX_ANOMALIES: usize = 1000;

impl LogReader {
    /// Opens a log directory (all `log-*.mrtlog` in order) or one file.
    pub fn open(path: &Path) -> Result<Self, LogReadError> {
        let name = path.display().to_string();
        let io = |source| LogReadError::Io {
            path: name.clone(),
            source,
        };
        let files: Vec<PathBuf> = if path.is_dir() {
            list_files(path)
                .map_err(io)?
                .into_iter()
                .map(|(_, p)| p)
                .collect()
        } else {
            vec![path.to_path_buf()]
        };
        if files.is_empty() {
            return Err(LogReadError::Empty(name));
        }
        let mut r = LogReader {
            files: files.clone(),
            items: Vec::new(),
            crc_errors: 0,
            truncated_bytes: 0,
        };
        for f in &files {
            let b = std::fs::read(f).map_err(|source| LogReadError::Io {
                path: f.display().to_string(),
                source,
            })?;
            r.read_file(&b, f)?;
        }
        Ok(r)
    }

    fn read_file(&mut self, b: &[u8], path: &Path) -> Result<(), LogReadError> {
        if b.len() < FILE_HEADER_LEN || &b[..8] != format::FILE_MAGIC {
            if b.is_empty() {
                return Ok(());
            }
            return Err(LogReadError::NotALog(path.display().to_string()));
        }
        let mut p = FILE_HEADER_LEN;
        let find_magic = |from: usize| {
            b[from..]
                .windows(4)
                .position(|w| w == CHUNK_MAGIC)
                .map(|i| from + i)
        };
        while p < b.len() {
            if b.len() - p < CHUNK_HEADER_LEN {
                self.truncated_bytes += (b.len() - p) as u64;
                break;
            }
            let h = &b[p..p + CHUNK_HEADER_LEN];
            if &h[..4] != CHUNK_MAGIC {
                self.crc_errors += 1;
                match find_magic(p + 1) {
                    Some(q) => {
                        p = q;
                        continue;
                    }
                    None => break,
                }
            }
            let kind = h[4];
            let layout = Layout {
                n_act: h[5] as usize,
                n_sens: h[6] as usize,
                n_modal: h[7] as usize,
            };
            let plen = u32::from_le_bytes(h[8..12].try_into().unwrap_or([0; 4])) as usize;
            let first = u64::from_le_bytes(h[12..20].try_into().unwrap_or([0; 8]));
            let count = u32::from_le_bytes(h[20..24].try_into().unwrap_or([0; 4]));
            let crc = u32::from_le_bytes(h[24..28].try_into().unwrap_or([0; 4]));
            let start = p + CHUNK_HEADER_LEN;
            if b.len() - start < plen {
                // an incomplete last chunk, or a corrupted length: resync if another chunk follows
                match find_magic(p + 4) {
                    Some(q) => {
                        self.crc_errors += 1;
                        p = q;
                        continue;
                    }
                    None => {
                        self.truncated_bytes += (b.len() - p) as u64;
                        break;
                    }
                }
            }
            let payload = &b[start..start + plen];
            let mut hasher = crc32fast::Hasher::new();
            hasher.update(&h[..24]);
            hasher.update(payload);
            if hasher.finalize() != crc {
                self.crc_errors += 1;
                p = find_magic(p + 4).unwrap_or(b.len());
                continue;
            }
            match kind {
                // a CRC-valid chunk whose size disagrees with its layout is damaged too
                KIND_SAMPLES if plen == count as usize * layout.row_len() => {
                    let rl = layout.row_len();
                    self.items.push(Item::Rows(
                        (0..count as usize)
                            .map(|i| Row::decode(&payload[i * rl..(i + 1) * rl], layout))
                            .collect(),
                    ));
                }
                KIND_GAP => self.items.push(Item::Gap {
                    first,
                    len: count as u64,
                }),
                KIND_EVENT => self.items.push(Item::Event {
                    seq: first,
                    text: String::from_utf8_lossy(payload).into_owned(),
                }),
                _ => self.crc_errors += 1,
            }
            p = start + plen;
        }
        Ok(())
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
        self.rows().map(Row::layout).reduce(|a, b| Layout {
            n_act: a.n_act.max(b.n_act),
            n_sens: a.n_sens.max(b.n_sens),
            n_modal: a.n_modal.max(b.n_modal),
        })
    }

    /// The last seq logged or covered by a gap.
    pub fn last_seq(&self) -> Option<u64> {
        self.items.iter().rev().find_map(|i| match i {
            Item::Rows(r) => r.last().map(|r| r.seq),
            Item::Gap { first, len } if *len > 0 => Some(first + len - 1),
            _ => None,
        })
    }

    /// The verification summary.
    pub fn verify(&self) -> Verify {
        let mut v = Verify {
            samples: 0,
            first_seq: None,
            last_seq: None,
            gaps: Vec::new(),
            crc_errors: self.crc_errors,
            unaccounted: Vec::new(),
            rows_without_command: 0,
            events: 0,
            files: self.files.len(),
            truncated_bytes: self.truncated_bytes,
            out_of_order: Vec::new(),
        };
        let mut next: Option<u64> = None;
        // `next`: the lowest seq that may come next (u64::MAX + 1 as None after the end)
        let mut ended = false;
        let mut see = |v: &mut Verify, first: u64, last: u64, next: &mut Option<u64>| {
            if v.first_seq.is_none() {
                v.first_seq = Some(first);
            }
            let behind = ended || next.is_some_and(|n| first < n);
            if behind {
                if v.out_of_order.len() < MAX_ANOMALIES {
                    v.out_of_order.push((first, next.unwrap_or(u64::MAX)));
                }
                return;
            }
            if let Some(n) = *next
                && first > n
            {
                v.unaccounted.push((n, first - n));
            }
            *next = last.checked_add(1);
            ended = next.is_none();
            v.last_seq = Some(last);
        };
        for it in &self.items {
            match it {
                Item::Rows(rows) => {
                    for r in rows {
                        see(&mut v, r.seq, r.seq, &mut next);
                        v.samples += 1;
                        if !r.has_command {
                            v.rows_without_command += 1;
                        }
                    }
                }
                Item::Gap { first, len } => {
                    v.gaps.push((*first, *len));
                    match first.checked_add(len.saturating_sub(1)) {
                        Some(last) if *len > 0 => see(&mut v, *first, last, &mut next),
                        Some(_) => {}
                        None if v.out_of_order.len() < MAX_ANOMALIES => {
                            v.out_of_order.push((*first, u64::MAX)); // a gap past u64::MAX
                        }
                        None => {}
                    }
                }
                Item::Event { .. } => v.events += 1,
            }
        }
        v
    }
}
