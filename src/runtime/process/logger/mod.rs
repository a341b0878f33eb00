//! The logger process as a library type: records every sample of `…/samples`, joined with the
//! command that answered it from `…/commands` ([`Joiner`]), plus parameter-set and status
//! events ([`events`]), into the chunked, CRC-checked log. Sequence numbers are checked on
//! arrival: a gap (logger down or overwhelmed) is written as an explicit gap record and counted
//! on status — never silent. After every poll it tells io how far it has read (`…/logged`): in
//! lockstep io waits for a logger that fell behind, so a starved logger loses nothing. Runs off
//! every RT path: it polls every few milliseconds and writes in batches. A restarted logger
//! appends a new file after the last sample on disk.

pub mod events;

use crate::ipc::services::STREAM_BUFFER;
use crate::ipc::{Endpoints, IpcError, Logged, Status};
use crate::log::writer::{LogOpenError, RunInfo, UsedDir, resolve_dir};
use crate::log::{LogWriter, Rotation, Row, RunId};
use crate::rt::now_ns;
use crate::runtime::shared::joiner::{Arrival, Joiner};
use crate::runtime::shared::service::Service;
use crate::runtime::shared::status::StatusPublisher;
use events::{StatusEvents, params_event};
use std::path::PathBuf;

/// Rows waiting this many samples for their command are written without it.
pub const JOIN_WINDOW: u64 = 2000;
/// The longest gap one record holds (its count is a u32: 5 days at 10 kHz); a longer jump of
/// the sample seq is no outage of this run, and is one event instead.
pub const MAX_GAP: u64 = u32::MAX as u64;

/// How the logger runs (its command line).
#[derive(Debug, Clone)]
pub struct LoggerOptions {
    /// Log directory.
    pub log_dir: PathBuf,
    /// Rotation by size and age.
    pub rotation: Rotation,
    /// Rows per chunk.
    pub chunk_rows: usize,
    /// Poll period [ms].
    pub poll_ms: u64,
    /// The run (`modalrt up` keeps one across the logger's restarts).
    pub run_id: RunId,
    /// What to do when the log directory holds another run's log.
    pub if_used: UsedDir,
    /// The set the loop starts with (version, TOML): recorded as an event at the start of a
    /// new log, so the log's parameter history has it (a restarted logger does not repeat it).
    pub start_params: Option<(u64, String)>,
}

/// Why the logger stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LoggerError {
    /// An endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The log directory could not be opened.
    #[error("cannot open the log: {0}")]
    Open(#[from] LogOpenError),
    /// Writing failed.
    #[error("writing the log: {0}")]
    Write(#[from] std::io::Error),
}

/// What a run recorded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoggerReport {
    /// Rows written.
    pub rows: u64,
    /// Gap records written.
    pub gaps: u64,
    /// Samples the gaps cover.
    pub gap_samples: u64,
}

/// Runs the logger until SIGINT/SIGTERM or an error.
pub fn run(svc: &Service, opts: &LoggerOptions) -> Result<LoggerReport, LoggerError> {
    let ep = &svc.endpoints;
    let samples = Endpoints::subscriber(&ep.samples()?, STREAM_BUFFER)?;
    let commands = Endpoints::subscriber(&ep.commands()?, STREAM_BUFFER)?;
    let params = Endpoints::subscriber(&ep.params()?, 4)?;
    let status_sub = Endpoints::subscriber(&ep.status()?, 64)?;
    let progress = Endpoints::publisher(&ep.logged()?)?;
    let mut taken = Logged::NONE;
    let mut status =
        StatusPublisher::new(&svc.cfg.rig, "modalrt-logger-status", svc.cfg.status_hz)?;
    let dir = resolve_dir(&opts.log_dir, opts.run_id, opts.if_used)?;
    let run = RunInfo {
        run_id: opts.run_id,
        rig: svc.cfg.rig.clone(),
        fs_hz: svc.cfg.rate_hz,
    };
    let (mut w, last_on_disk) = LogWriter::open(&dir, run, opts.rotation)?;
    tracing::info!("run {} logging into {}", opts.run_id, dir.display());
    match (last_on_disk, &opts.start_params) {
        (Some(s), _) => tracing::info!("appending to {} after sample {s}", dir.display()),
        (None, Some((v, toml))) => {
            w.write_event(0, &crate::log::param_events::loaded_at_start(*v, toml))?
        }
        (None, None) => {}
    }
    let mut join = Joiner::new(last_on_disk.map(|s| s + 1), JOIN_WINDOW);
    let mut events = StatusEvents::default();
    let mut out: Vec<Row> = Vec::with_capacity(opts.chunk_rows);
    let mut report = LoggerReport::default();
    let mut last_flush = now_ns();
    loop {
        let stopping = svc.stopping();
        // at most a buffer's worth of each per poll: no stream can keep the logger from the
        // others, from writing or from its status
        for s in std::iter::from_fn(|| samples.receive().ok().flatten()).take(STREAM_BUFFER) {
            taken = s.seq;
            if let Arrival::Gap { first, len } = join.push_sample(*s, &mut out) {
                report.rows += out.len() as u64;
                w.write_rows(&out)?;
                out.clear();
                if len > MAX_GAP {
                    // not a gap any link or outage can make: one event, never 2³² records
                    let text = format!(
                        "logger: sample seq jumped from {} to {}: not a gap of this run ({len} samples); the log goes on from there",
                        first.saturating_sub(1),
                        s.seq
                    );
                    tracing::error!("{text}");
                    w.write_event(s.seq, &text)?;
                } else {
                    w.write_gap(first, len)?;
                    report.gaps += 1;
                    report.gap_samples += len;
                    tracing::warn!(
                        "gap: samples {first}…{} ({len}) were not received",
                        first + len - 1
                    );
                }
            }
        }
        for c in std::iter::from_fn(|| commands.receive().ok().flatten()).take(STREAM_BUFFER) {
            join.push_command(*c);
        }
        join.pop_ready(stopping, &mut out);
        let _ = progress.send_copy(Logged { taken });
        while let Ok(Some(m)) = params.receive() {
            w.write_event(join.newest(), &params_event(&m))?;
        }
        while let Ok(Some(st)) = status_sub.receive() {
            if let Some((seq, text)) = events.on_status(&st) {
                w.write_event(seq, &text)?;
            }
        }
        if out.len() >= opts.chunk_rows
            || (now_ns() - last_flush > 100_000_000 && !out.is_empty())
            || stopping
        {
            report.rows += out.len() as u64;
            w.write_rows(&out)?;
            out.clear();
            last_flush = now_ns();
        }
        if status.due() || stopping {
            status.publish(logger_status(&report, join.newest(), &w));
        }
        if stopping {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(opts.poll_ms));
    }
    w.close()?;
    tracing::info!(
        "{} samples, {} gaps ({} samples missed), {} MB",
        report.rows,
        report.gaps,
        report.gap_samples,
        w.total_bytes >> 20
    );
    Ok(report)
}

fn logger_status(r: &LoggerReport, newest: u64, w: &LogWriter) -> Status {
    let mut st = Status::new(Status::LOGGER);
    st.cycles = r.rows;
    st.last_seq = newest;
    st.gaps = r.gap_samples;
    st.misses = r.gaps;
    st.set_message(&format!(
        "logging to {} ({} MB)",
        w.current_path().display(),
        w.total_bytes >> 20
    ));
    st
}
