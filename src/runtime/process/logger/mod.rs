//! The logger process as a library type: records every sample of `…/samples`, joined with the
//! command that answered it from `…/commands` ([`Joiner`]), plus parameter-set and status
//! events ([`events`]), into the chunked, CRC-checked log. Sequence numbers are checked on
//! arrival: a gap (logger down or overwhelmed) is written as an explicit gap record and counted
//! on status — never silent. After every poll it tells io how far it has read (`…/logged`): in
//! lockstep io waits for a logger that fell behind, so a starved logger loses nothing. Runs off
//! every RT path: it polls every few milliseconds and writes in batches. A restarted logger
//! appends a new file after the last sample on disk.

pub mod events;

use crate::control::params::ParamSet;
use crate::ipc::services::STREAM_BUFFER;
use crate::ipc::{Command, Endpoints, IpcError, Logged, ParamsMsg, Sample, Status};
use crate::log::writer::{LogOpenError, RunInfo, UsedDir, resolve_dir};
use crate::log::{LogWriter, Rotation, Row, RunId};
use crate::rt::now_ns;
use crate::runtime::process::{self, Flow, Plan, Task};
use crate::runtime::shared::args::{self, RigArgs};
use crate::runtime::shared::joiner::{Arrival, Joiner};
use crate::runtime::shared::service::Service;
use crate::runtime::shared::status::StatusPublisher;
use events::{StatusEvents, params_event};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use std::path::PathBuf;

/// Rows waiting this many samples for their command are written without it.
pub const JOIN_WINDOW: u64 = 2000;
/// The longest gap one record holds (its count is a u32: 5 days at 10 kHz); a longer jump of
/// the sample seq is no outage of this run, and is one event instead.
pub const MAX_GAP: u64 = u32::MAX as u64;

/// The logger's defaults (its command line's and [`LoggerArgs::new`]'s): rotation size [MiB]
/// and age [s], rows per chunk, poll period [ms].
const DEFAULT_ROTATE_MB: u64 = 256;
const DEFAULT_ROTATE_S: f64 = 3600.0;
const DEFAULT_CHUNK_ROWS: u32 = 2048;
const DEFAULT_POLL_MS: u64 = 2;

/// The logger's command line: the options its main parses and the supervisor writes.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize)]
pub struct LoggerArgs {
    /// The rig file and name.
    #[command(flatten)]
    #[serde(flatten)]
    pub common: RigArgs,
    /// Log directory (files log-00000.mrtlog, …; a restart appends a new file).
    #[arg(long)]
    pub log_dir: PathBuf,
    /// Rotate after this many MiB.
    #[arg(long, default_value_t = DEFAULT_ROTATE_MB, value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    pub rotate_mb: u64,
    /// Rotate after this many seconds.
    #[arg(long, default_value_t = DEFAULT_ROTATE_S, value_parser = args::positive)]
    pub rotate_s: f64,
    /// Rows per chunk (1 … 65536).
    #[arg(long, default_value_t = DEFAULT_CHUNK_ROWS, value_parser = clap::value_parser!(u32).range(1..=65536))]
    pub chunk_rows: u32,
    /// Poll period [ms] (1 … 1000).
    #[arg(long, default_value_t = DEFAULT_POLL_MS, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub poll_ms: u64,
    /// The run this logger belongs to (32 hex digits; `modalrt up` passes one, kept across
    /// restarts; default: a new run).
    #[arg(long, value_parser = RunId::parse)]
    #[serde(serialize_with = "args::display_opt")]
    pub run_id: Option<RunId>,
    /// When the log directory holds another run's log: refuse, or log into <dir>.2, <dir>.3, …
    #[arg(long, value_enum, default_value_t = UsedDir::Refuse)]
    #[serde(serialize_with = "args::value_enum")]
    pub on_used_log_dir: UsedDir,
    /// The parameter set the loop starts with (`modalrt up --params`): recorded at the start
    /// of a new log, as published sets are.
    #[arg(long)]
    pub start_params: Option<PathBuf>,
}

impl LoggerArgs {
    /// The defaults into `log_dir` (what `modalrt up` changes it from).
    pub fn new(common: RigArgs, log_dir: PathBuf) -> LoggerArgs {
        LoggerArgs {
            common,
            log_dir,
            rotate_mb: DEFAULT_ROTATE_MB,
            rotate_s: DEFAULT_ROTATE_S,
            chunk_rows: DEFAULT_CHUNK_ROWS,
            poll_ms: DEFAULT_POLL_MS,
            run_id: None,
            on_used_log_dir: UsedDir::Refuse,
            start_params: None,
        }
    }

    fn rotation(&self) -> Rotation {
        Rotation {
            max_bytes: self.rotate_mb << 20,
            max_secs: self.rotate_s,
        }
    }
}

/// The logger's main: the rig file and the start set, then [`run`].
pub fn main(a: &LoggerArgs) -> Result<LoggerReport, Box<dyn std::error::Error>> {
    let svc = a.common.service("modalrt-logger")?;
    let start = match &a.start_params {
        Some(p) => {
            let set = ParamSet::load(p)?;
            let text = set.to_toml().map_err(|e| format!("{}: {e}", p.display()))?;
            Some((set.version, text))
        }
        None => None,
    };
    Ok(run(&svc, a, start)?)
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
    /// Bytes written.
    pub bytes: u64,
}

impl std::fmt::Display for LoggerReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} samples, {} gaps ({} samples missed), {} MB",
            self.rows,
            self.gaps,
            self.gap_samples,
            self.bytes >> 20
        )
    }
}

/// Where the logger's records come from: the rig's shared memory ([`RigFeed`]) or, for a
/// logger on another machine, the rig's bridge
/// ([`crate::runtime::bridge::remote::RemoteFeed`]). Each call appends what has arrived (a
/// bounded amount) to `out`.
pub trait Feed {
    /// Samples, in arrival order.
    fn samples(&mut self, out: &mut Vec<Sample>);
    /// Commands.
    fn commands(&mut self, out: &mut Vec<Command>);
    /// Published parameter sets.
    fn params(&mut self, out: &mut Vec<ParamsMsg>);
    /// Status of every process.
    fn status(&mut self, out: &mut Vec<Status>);
    /// The newest sample taken (io's lockstep back-pressure; nothing for a remote feed).
    fn taken(&mut self, _seq: u64) {}
}

/// The rig's records on this host, read like the logger reads them (a subscriber io and the
/// loop never wait for): what the logger and the console read. The logger's also tells io
/// the newest sample it took (lockstep back-pressure); a watcher's does not.
pub struct RigFeed {
    samples: Subscriber<ipc::Service, Sample, ()>,
    commands: Subscriber<ipc::Service, Command, ()>,
    params: Subscriber<ipc::Service, ParamsMsg, ()>,
    status: Subscriber<ipc::Service, Status, ()>,
    progress: Option<Publisher<ipc::Service, Logged, ()>>,
}

impl RigFeed {
    /// Subscribes through `ep` (buffers of [`STREAM_BUFFER`] samples and commands); `logger`:
    /// also publishes what it took.
    pub fn open(ep: &Endpoints, logger: bool) -> Result<RigFeed, IpcError> {
        Ok(RigFeed {
            samples: Endpoints::subscriber(&ep.samples()?, STREAM_BUFFER)?,
            commands: Endpoints::subscriber(&ep.commands()?, STREAM_BUFFER)?,
            params: Endpoints::subscriber(&ep.params()?, 4)?,
            status: Endpoints::subscriber(&ep.status()?, 64)?,
            progress: logger
                .then(|| Endpoints::publisher(&ep.logged()?))
                .transpose()?,
        })
    }
}

impl Feed for RigFeed {
    fn samples(&mut self, out: &mut Vec<Sample>) {
        out.extend(
            std::iter::from_fn(|| self.samples.receive().ok().flatten().map(|s| *s))
                .take(STREAM_BUFFER),
        );
    }
    fn commands(&mut self, out: &mut Vec<Command>) {
        out.extend(
            std::iter::from_fn(|| self.commands.receive().ok().flatten().map(|c| *c))
                .take(STREAM_BUFFER),
        );
    }
    fn params(&mut self, out: &mut Vec<ParamsMsg>) {
        out.extend(
            std::iter::from_fn(|| self.params.receive().ok().flatten().map(|m| *m)).take(16),
        );
    }
    fn status(&mut self, out: &mut Vec<Status>) {
        out.extend(
            std::iter::from_fn(|| self.status.receive().ok().flatten().map(|m| *m)).take(256),
        );
    }
    fn taken(&mut self, seq: u64) {
        if let Some(p) = &self.progress {
            let _ = p.send_copy(Logged { taken: seq });
        }
    }
}

/// Runs the logger until SIGINT/SIGTERM or an error; `start_params` (version, TOML) is the
/// set the loop starts with, recorded as an event at the start of a new log so that the log's
/// parameter history has it (a restarted logger does not repeat it).
pub fn run(
    svc: &Service,
    opts: &LoggerArgs,
    start_params: Option<(u64, String)>,
) -> Result<LoggerReport, LoggerError> {
    let ports = RigFeed::open(&svc.endpoints, true)?;
    let status = StatusPublisher::new(&svc.cfg.rig, "modalrt-logger-status", svc.cfg.status_hz)?;
    let run = RunInfo {
        run_id: opts.run_id.unwrap_or_default(),
        rig: svc.cfg.rig.clone(),
        fs_hz: svc.cfg.rate_hz,
    };
    let mut task = Recorder::new(Box::new(ports), Some(status), opts, run, start_params)?;
    let plan = Plan {
        svc,
        rt: None,
        lockstep: false,
        side: None,
    };
    process::run(plan, &mut task)
}

/// A logger fed by `feed` (a rig on another machine, through its bridge) until `stop`: the
/// same log as the rig's own logger, gaps explicit where the network lost blocks.
pub fn run_feed(
    feed: Box<dyn Feed>,
    opts: &LoggerArgs,
    run: RunInfo,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<LoggerReport, LoggerError> {
    let mut task = Recorder::new(feed, None, opts, run, None)?;
    let r = process::runner::run_until(stop, &mut task, None)?;
    tracing::info!("{r}");
    Ok(r)
}

/// The log directory resolved and opened (appending after the last sample on disk, or a new
/// log that starts with the start set's event).
fn open_log(
    opts: &LoggerArgs,
    run: RunInfo,
    start_params: Option<(u64, String)>,
) -> Result<(LogWriter, Option<u64>), LoggerError> {
    let dir = resolve_dir(&opts.log_dir, run.run_id, opts.on_used_log_dir)?;
    let run_id = run.run_id;
    let (mut w, last_on_disk) = LogWriter::open(&dir, run, opts.rotation())?;
    tracing::info!("run {run_id} logging into {}", dir.display());
    match (last_on_disk, start_params) {
        (Some(s), _) => tracing::info!("appending to {} after sample {s}", dir.display()),
        (None, Some((v, toml))) => {
            w.write_event(0, &crate::log::param_events::loaded_at_start(v, &toml))?
        }
        (None, None) => {}
    }
    Ok((w, last_on_disk))
}

/// The logger's work between polls.
struct Recorder {
    feed: Box<dyn Feed>,
    status: Option<StatusPublisher>,
    samples: Vec<Sample>,
    commands: Vec<Command>,
    params: Vec<ParamsMsg>,
    statuses: Vec<Status>,
    w: LogWriter,
    join: Joiner,
    events: StatusEvents,
    out: Vec<Row>,
    report: LoggerReport,
    last_flush: u64,
    /// The newest sample taken (told to io).
    taken: u64,
    chunk_rows: usize,
    poll: std::time::Duration,
}

impl Recorder {
    fn new(
        feed: Box<dyn Feed>,
        status: Option<StatusPublisher>,
        opts: &LoggerArgs,
        run: RunInfo,
        start_params: Option<(u64, String)>,
    ) -> Result<Recorder, LoggerError> {
        let (w, last_on_disk) = open_log(opts, run, start_params)?;
        Ok(Recorder {
            feed,
            status,
            samples: Vec::with_capacity(STREAM_BUFFER),
            commands: Vec::with_capacity(STREAM_BUFFER),
            params: Vec::new(),
            statuses: Vec::new(),
            w,
            join: Joiner::new(last_on_disk.map(|s| s + 1), JOIN_WINDOW),
            events: StatusEvents::default(),
            out: Vec::with_capacity(opts.chunk_rows as usize),
            report: LoggerReport::default(),
            last_flush: now_ns(),
            taken: Logged::NONE,
            chunk_rows: opts.chunk_rows as usize,
            poll: std::time::Duration::from_millis(opts.poll_ms),
        })
    }
}

impl Task for Recorder {
    type Report = LoggerReport;
    type Error = LoggerError;

    /// One poll: at most a buffer's worth of each stream (no stream can keep the logger from
    /// the others, from writing or from its status), the joined rows written in batches.
    fn step(&mut self, stopping: bool) -> Result<Flow, LoggerError> {
        self.take_samples()?;
        self.feed.commands(&mut self.commands);
        for c in self.commands.drain(..) {
            self.join.push_command(c);
        }
        self.join.pop_ready(stopping, &mut self.out);
        self.feed.taken(self.taken);
        self.feed.params(&mut self.params);
        for m in std::mem::take(&mut self.params) {
            self.w.write_event(self.join.newest(), &params_event(&m))?;
        }
        self.feed.status(&mut self.statuses);
        for st in std::mem::take(&mut self.statuses) {
            if let Some((seq, text)) = self.events.on_status(&st) {
                // the supervisor and the bridge count no samples: their events are where the
                // log is when they come
                let seq = if seq == 0 { self.join.newest() } else { seq };
                self.w.write_event(seq, &text)?;
            }
        }
        if self.out.len() >= self.chunk_rows
            || (now_ns() - self.last_flush > 100_000_000 && !self.out.is_empty())
            || stopping
        {
            self.flush()?;
            self.last_flush = now_ns();
        }
        if let Some(status) = self.status.as_mut()
            && (status.due() || stopping)
        {
            self.report.bytes = self.w.total_bytes;
            status.publish(logger_status(&self.report, self.join.newest(), &self.w));
        }
        if stopping {
            return Ok(Flow::Done);
        }
        std::thread::sleep(self.poll);
        Ok(Flow::Continue)
    }

    fn stop(&mut self) -> Result<(), LoggerError> {
        Ok(self.w.close()?)
    }

    fn finish(&mut self) -> Result<LoggerReport, LoggerError> {
        self.report.bytes = self.w.total_bytes;
        Ok(self.report)
    }
}

impl Recorder {
    /// The samples queued, joined; a gap in their seqs written as a gap record.
    fn take_samples(&mut self) -> Result<(), LoggerError> {
        self.feed.samples(&mut self.samples);
        let mut batch = std::mem::take(&mut self.samples);
        for s in batch.drain(..) {
            self.taken = s.seq;
            if let Arrival::Gap { first, len } = self.join.push_sample(s, &mut self.out) {
                self.flush()?;
                self.gap(first, len, s.seq)?;
            }
        }
        self.samples = batch;
        Ok(())
    }

    fn flush(&mut self) -> Result<(), LoggerError> {
        self.report.rows += self.out.len() as u64;
        self.w.write_rows(&self.out)?;
        self.out.clear();
        Ok(())
    }

    /// Samples `first … first + len − 1` were not received (the next is `seq`).
    fn gap(&mut self, first: u64, len: u64, seq: u64) -> Result<(), LoggerError> {
        if len > MAX_GAP {
            // not a gap any link or outage can make: one event, never 2³² records
            let text = format!(
                "logger: sample seq jumped from {} to {seq}: not a gap of this run ({len} samples); the log goes on from there",
                first.saturating_sub(1),
            );
            tracing::error!("{text}");
            self.w.write_event(seq, &text)?;
        } else {
            self.w.write_gap(first, len)?;
            self.report.gaps += 1;
            self.report.gap_samples += len;
            tracing::warn!(
                "gap: samples {first}…{} ({len}) were not received",
                first + len - 1
            );
        }
        Ok(())
    }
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
