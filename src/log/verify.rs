//! `modalrt log verify`'s accounting, fed one item at a time ([`Verifier`]), so a log of any
//! length is verified in constant memory: every sample seq is either logged, inside an explicit
//! gap, or listed as unaccounted (lost with a damaged chunk); seq that goes backwards, repeats
//! or passes u64::MAX is listed as out of order.

use super::end_of_run::EndOfRun;
use super::format::{Layout, Row};
use super::reader::{Item, LogFiles};
use serde::Serialize;

/// Most places listed per kind of anomaly (the counts go on).
pub const MAX_ANOMALIES: usize = 1000;

/// The summary `modalrt log verify` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verify {
    /// The run every file belongs to (32 hex digits).
    pub run_id: Option<String>,
    /// The rig's name.
    pub rig: Option<String>,
    /// The sample rate recorded [Hz].
    pub fs_hz: Option<f64>,
    /// Sample rows.
    pub samples: u64,
    /// First seq (logged or gap).
    pub first_seq: Option<u64>,
    /// Last seq (logged or gap).
    pub last_seq: Option<u64>,
    /// The widest row layout.
    pub channels: Option<Layout>,
    /// Explicit gap records [first, len] (at most [`MAX_ANOMALIES`] listed).
    pub gaps: Vec<(u64, u64)>,
    /// Gap records.
    pub gap_records: u64,
    /// Samples the gap records cover.
    pub gap_samples: u64,
    /// Damaged places (chunks whose CRC failed, bytes that were not a chunk).
    pub crc_errors: u64,
    /// Seq ranges missing without a gap record (lost with a damaged chunk) [first, len] (at
    /// most [`MAX_ANOMALIES`] listed).
    pub unaccounted: Vec<(u64, u64)>,
    /// Samples missing without a gap record.
    pub unaccounted_samples: u64,
    /// Rows without their answering command.
    pub rows_without_command: u64,
    /// Event records.
    pub events: u64,
    /// Kernel-state records (format version 3: where a replay resumes).
    pub kernel_states: u64,
    /// Files.
    pub files: usize,
    /// File indices missing between the first file and the last.
    pub missing_files: Vec<u32>,
    /// Bytes of an incomplete trailing chunk (a writer killed mid-write).
    pub truncated_bytes: u64,
    /// (seq, expected at least): rows or gaps that go backwards or repeat a seq, or follow
    /// seq u64::MAX (at most [`MAX_ANOMALIES`] listed; a log written by one run has none).
    pub out_of_order: Vec<(u64, u64)>,
    /// Places out of order.
    pub out_of_order_count: u64,
    /// Whether the log has an end-of-run record (`modalrt up` writes one when a run ends;
    /// none: `up` was killed, or the run is still going).
    pub ended: bool,
    /// What io reported in it (none: no record, or io was killed before it could say).
    pub end_of_run: Option<EndOfRun>,
    /// An end-of-run record in which io reported its last sample.
    pub clean_end: bool,
    /// Samples io published after the last one the log accounts for (by a row or a gap):
    /// a tail the logger never wrote.
    pub missing_at_end: u64,
    /// Samples io published before the first one the log accounts for (a head the logger
    /// never wrote, or a damaged first chunk): io's first seq is its last + 1 − what it
    /// published (its seqs are consecutive; where a box skipped some, this is a lower bound).
    pub missing_at_start: u64,
}

/// Accumulates a [`Verify`] over a log's items.
#[derive(Debug, Default)]
pub struct Verifier {
    v: Option<Verify>,
    /// The lowest seq that may come next.
    next: Option<u64>,
    /// Seq u64::MAX was seen: nothing may follow.
    ended: bool,
}

fn push_bounded<T>(v: &mut Vec<T>, x: T) {
    if v.len() < MAX_ANOMALIES {
        v.push(x);
    }
}

impl Verifier {
    fn v(&mut self) -> &mut Verify {
        self.v.get_or_insert_with(|| Verify {
            run_id: None,
            rig: None,
            fs_hz: None,
            samples: 0,
            first_seq: None,
            last_seq: None,
            channels: None,
            gaps: Vec::new(),
            gap_records: 0,
            gap_samples: 0,
            crc_errors: 0,
            unaccounted: Vec::new(),
            unaccounted_samples: 0,
            rows_without_command: 0,
            events: 0,
            kernel_states: 0,
            files: 0,
            missing_files: Vec::new(),
            truncated_bytes: 0,
            out_of_order: Vec::new(),
            out_of_order_count: 0,
            ended: false,
            end_of_run: None,
            clean_end: false,
            missing_at_end: 0,
            missing_at_start: 0,
        })
    }

    /// Seq `first..=last` is covered (by rows or a gap).
    fn see(&mut self, first: u64, last: u64) {
        let (next, ended) = (self.next, self.ended);
        let v = self.v();
        v.first_seq.get_or_insert(first);
        if ended || next.is_some_and(|n| first < n) {
            v.out_of_order_count += 1;
            push_bounded(&mut v.out_of_order, (first, next.unwrap_or(u64::MAX)));
            return;
        }
        if let Some(n) = next
            && first > n
        {
            v.unaccounted_samples += first - n;
            push_bounded(&mut v.unaccounted, (n, first - n));
        }
        v.last_seq = Some(last);
        self.next = last.checked_add(1);
        self.ended = self.next.is_none();
    }

    fn row(&mut self, r: &Row) {
        self.see(r.seq, r.seq);
        let v = self.v();
        v.samples += 1;
        v.rows_without_command += u64::from(!r.has_command);
        let l = r.layout();
        v.channels = Some(v.channels.map_or(l, |c| c.widest(l)));
    }

    fn gap(&mut self, first: u64, len: u64) {
        let v = self.v();
        v.gap_records += 1;
        v.gap_samples = v.gap_samples.saturating_add(len);
        push_bounded(&mut v.gaps, (first, len));
        match first.checked_add(len.saturating_sub(1)) {
            Some(last) if len > 0 => self.see(first, last),
            Some(_) => {}
            None => {
                v.out_of_order_count += 1;
                push_bounded(&mut v.out_of_order, (first, u64::MAX)); // a gap past u64::MAX
            }
        }
    }

    /// Accounts for one item.
    pub fn push(&mut self, item: &Item) {
        match item {
            Item::Rows(rows) => rows.iter().for_each(|r| self.row(r)),
            Item::Gap { first, len } => self.gap(*first, *len),
            Item::Event { text, .. } => {
                let v = self.v();
                v.events += 1;
                if let Some(end) = super::end_of_run::parse(text) {
                    (v.ended, v.end_of_run, v.clean_end) = (true, end, end.is_some());
                }
            }
            Item::Kernel { .. } => self.v().kernel_states += 1,
        }
    }

    /// The summary, with what the reader counted.
    pub fn finish(mut self, files: &LogFiles, crc_errors: u64, truncated_bytes: u64) -> Verify {
        let mut v = self.v().clone();
        if let Some(h) = files.header() {
            v.run_id = Some(h.run_id.to_string());
            v.rig = Some(h.rig.clone());
            v.fs_hz = Some(h.fs_hz);
        }
        v.files = files.files.len();
        v.missing_files = files.missing_files.clone();
        v.crc_errors = crc_errors;
        v.truncated_bytes = truncated_bytes;
        v.missing_at_start = match (v.end_of_run, v.first_seq) {
            (
                Some(EndOfRun {
                    io_published: n,
                    io_last_seq: Some(l),
                }),
                Some(f),
            ) => f.saturating_sub((l + 1).saturating_sub(n)),
            _ => 0,
        };
        v.missing_at_end = match (v.end_of_run.and_then(|e| e.io_last_seq), v.last_seq) {
            (Some(s), Some(l)) => s.saturating_sub(l),
            (Some(s), None) => s + 1,
            _ => 0,
        };
        v
    }
}
