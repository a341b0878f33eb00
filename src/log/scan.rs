//! Reading the chunks of one log file in constant memory, linear in its size whatever the
//! damage: a chunk whose header fails (magic, header CRC, length bound) is skipped by
//! resynchronising on the next chunk magic; one whose payload fails its CRC is skipped by the
//! length of its intact header; an incomplete last chunk (a writer killed mid-write) is
//! counted as truncated bytes. The buffer holds at most one chunk and one read-ahead.

use super::format::{
    CHUNK_HEADER_LEN, CHUNK_MAGIC, ChunkHeader, KIND_EVENT, KIND_GAP, KIND_KERNEL, KIND_SAMPLES,
    KernelRecord, MAX_EVENT_LEN, Row, VERSION,
};
use super::reader::Item;
use std::io::Read;

/// Bytes read from the file at a time.
const READ_AHEAD: usize = 64 << 10;

/// The chunks of one file after its header.
pub struct Scan<R: Read> {
    src: R,
    buf: Vec<u8>,
    pos: usize,
    eof: bool,
    in_damage: bool,
    version: u32,
    /// Damaged places (chunks or runs of bytes that were not a chunk).
    pub damaged: u64,
    /// Bytes of an incomplete last chunk.
    pub truncated_bytes: u64,
    /// Bytes examined (hashed or searched for a magic): at most 10 × the file size whatever
    /// its content (magics are ≥ 4 bytes apart and each costs one 32-byte header check; every
    /// other byte is searched or hashed once).
    pub work_bytes: u64,
}

impl<R: Read> Scan<R> {
    /// Scans `src`, positioned after the header of a file of the current format version.
    pub fn new(src: R) -> Self {
        Self::of_version(src, VERSION)
    }

    /// Scans `src`, positioned after the header of a file of format `version`.
    pub fn of_version(src: R, version: u32) -> Self {
        Scan {
            version,
            src,
            buf: Vec::new(),
            pos: 0,
            eof: false,
            in_damage: false,
            damaged: 0,
            truncated_bytes: 0,
            work_bytes: 0,
        }
    }

    fn avail(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// Reads until `n` bytes are buffered or the file ends; whether they are.
    fn fill(&mut self, n: usize) -> std::io::Result<bool> {
        while self.avail() < n && !self.eof {
            if self.pos > 0 {
                self.buf.drain(..self.pos);
                self.pos = 0;
            }
            let old = self.buf.len();
            self.buf.resize(old + (n - old).max(READ_AHEAD), 0);
            let got = loop {
                match self.src.read(&mut self.buf[old..]) {
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                    r => break r,
                }
            };
            let k = got.inspect_err(|_| self.buf.truncate(old))?;
            self.buf.truncate(old + k);
            self.eof = k == 0;
        }
        Ok(self.avail() >= n)
    }

    fn mark_damage(&mut self) {
        if !self.in_damage {
            self.damaged += 1;
        }
        self.in_damage = true;
    }

    /// Moves to the next chunk magic at or after `from` bytes ahead (false: the file ended).
    fn seek_magic(&mut self, from: usize) -> std::io::Result<bool> {
        self.pos += from.min(self.avail());
        loop {
            let found = self.buf[self.pos..]
                .windows(CHUNK_MAGIC.len())
                .position(|w| w == CHUNK_MAGIC);
            self.work_bytes += found.map_or(self.avail(), |i| i + CHUNK_MAGIC.len()) as u64;
            if let Some(i) = found {
                self.pos += i;
                return Ok(true);
            }
            // keep the last 3 bytes: a magic may straddle the read
            self.pos += self.avail().saturating_sub(CHUNK_MAGIC.len() - 1);
            if self.eof {
                self.pos = self.buf.len();
                return Ok(false);
            }
            let need = self.avail() + 1;
            self.fill(need)?;
        }
    }

    /// The next intact item, `None` at the end of the file.
    pub fn next_item(&mut self) -> std::io::Result<Option<Item>> {
        loop {
            if !self.fill(CHUNK_HEADER_LEN)? {
                self.truncated_bytes += self.avail() as u64;
                self.pos = self.buf.len();
                return Ok(None);
            }
            self.work_bytes += CHUNK_HEADER_LEN as u64;
            let Some(h) = ChunkHeader::decode(&self.buf[self.pos..]) else {
                self.mark_damage();
                if !self.seek_magic(1)? {
                    return Ok(None);
                }
                continue;
            };
            let len = CHUNK_HEADER_LEN + h.payload_len;
            if !self.fill(len)? {
                // an incomplete last chunk, unless another chunk follows its header
                let rest = self.avail() as u64;
                if self.seek_magic(CHUNK_MAGIC.len())? {
                    self.mark_damage();
                    continue;
                }
                self.truncated_bytes += rest;
                return Ok(None);
            }
            let payload = &self.buf[self.pos + CHUNK_HEADER_LEN..self.pos + len];
            self.work_bytes += payload.len() as u64;
            let item = (crc32fast::hash(payload) == h.payload_crc)
                .then(|| decode(&h, payload, self.version))
                .flatten();
            self.pos += len;
            match item {
                Some(i) => {
                    self.in_damage = false;
                    return Ok(Some(i));
                }
                None => {
                    // one damaged chunk, skipped by its intact header's length
                    self.damaged += 1;
                    self.in_damage = false;
                }
            }
        }
    }
}

/// The item of an intact chunk; `None` when its sizes disagree with its kind.
fn decode(h: &ChunkHeader, payload: &[u8], version: u32) -> Option<Item> {
    match h.kind {
        KIND_SAMPLES => {
            let mut layout = h.layout;
            layout.commands = version >= 3;
            let rl = layout.row_len();
            (h.count > 0 && (h.count as usize).checked_mul(rl) == Some(payload.len())).then(|| {
                Item::Rows(
                    payload
                        .chunks_exact(rl)
                        .map(|r| Row::decode(r, layout))
                        .collect(),
                )
            })
        }
        KIND_GAP if payload.is_empty() => Some(Item::Gap {
            first: h.first_seq,
            len: h.count as u64,
        }),
        KIND_EVENT if payload.len() <= MAX_EVENT_LEN => Some(Item::Event {
            seq: h.first_seq,
            text: String::from_utf8_lossy(payload).into_owned(),
        }),
        KIND_KERNEL if version >= 3 && h.count == 1 => {
            KernelRecord::decode(payload).map(|k| Item::Kernel {
                seq: h.first_seq,
                record: k,
            })
        }
        _ => None,
    }
}
