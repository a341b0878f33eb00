//! The io process as a library type: owns the sample clock (or follows the backend's), applies
//! at tick k the command answering sample k − 1 (one sample of delay, as on the rig), steps
//! the [`Backend`], drives the stack with the configured disturbance and publishes sample k.
//!
//! The RT thread does no allocation and prints nothing; its counters go through atomics to the
//! status thread ([`status`]), its latencies through a wait-free ring.

mod boxed;
pub mod clock;
pub mod output;
pub mod pace;
pub mod record;
pub mod status;

use crate::frf::excite::SignalStream;
use crate::ipc::{Command, IpcError, MAX_CHANNELS, Sample};
use crate::rt::budget::{self, IoStamps, LoopStamps, Stamps};
use crate::rt::latency::{self, CycleTimes, Probe};
use crate::rt::now_ns;
use crate::runtime::process::{self, Flow, Plan, Side, Task};
use crate::runtime::shared::args::{self, RigArgs};
use crate::runtime::shared::backend::{self, Backend, BackendError, Clocking};
use crate::runtime::shared::service::Service;
use crate::runtime::shared::watchdog::{Watchdog, WatchdogEvent};
use clock::TickSource;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use output::Outputs;
use pace::{Hold, Pacer};
use record::Recorder;
use status::{LINK_STAGES, Live, STAGES, StatusTask};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;

/// io's command line: the options its main parses and the supervisor writes.
#[derive(Debug, Clone, PartialEq, Default, clap::Args, serde::Serialize)]
pub struct IoArgs {
    /// The rig file and name.
    #[command(flatten)]
    #[serde(flatten)]
    pub common: RigArgs,
    /// Stop after this many seconds (lockstep: simulated seconds, i.e. N × rate samples).
    #[arg(long, value_parser = args::positive)]
    pub seconds: Option<f64>,
    /// Lockstep: sample k + 1 only after the command for k.
    #[arg(long)]
    pub lockstep: bool,
    /// Override the disturbance kind (none, random, multisine, sweep, impulse) with default
    /// parameters.
    #[arg(long)]
    pub disturbance: Option<String>,
    /// Write every sample (and the command applied) to this CSV on exit.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Write latency histograms (.hgrm) and a JSON summary here on exit.
    #[arg(long)]
    pub latency_dir: Option<PathBuf>,
    /// The cRIO box's control address (ip:port), instead of the rig file's io.backend.address.
    #[arg(long)]
    pub crio_address: Option<String>,
}

/// io's main: the rig file with this command line's overrides, then [`run`].
pub fn main(a: &IoArgs) -> Result<IoReport, Box<dyn std::error::Error>> {
    let mut svc = a.common.service("modalrt-io")?;
    if let Some(d) = &a.disturbance {
        svc.cfg.io.disturbance = crate::rig::disturbance_kind(d)?;
    }
    if let Some(addr) = &a.crio_address {
        svc.cfg.set_crio_address(addr)?;
    }
    Ok(run(&svc, a)?)
}

/// Why io stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The hardware failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// An endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Publishing a sample failed.
    #[error("publishing sample {seq}: {message}")]
    Publish {
        /// The sample.
        seq: u64,
        /// iceoryx2's error.
        message: String,
    },
    /// The status thread could not start.
    #[error("cannot start the status thread: {0}")]
    Thread(std::io::Error),
    /// `--record` could not be written.
    #[error("cannot write {path}: {source}")]
    Record {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IoReport {
    /// Samples published.
    pub samples: u64,
    /// Ticks without their command.
    pub misses: u64,
    /// Commands late or answering another sample.
    pub late: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Lockstep samples held until the logger caught up.
    pub logger_holds: u64,
    /// Latency records the collector missed.
    pub dropped: u64,
}

type Pub = Publisher<ipc::Service, Sample, ()>;
type Sub = Subscriber<ipc::Service, Command, ()>;

/// io's ports.
struct Ports {
    publisher: Pub,
    commands: Sub,
    notifier: Option<Notifier<ipc::Service>>,
}

/// Runs io until SIGINT/SIGTERM, the sample budget, or an error.
pub fn run(svc: &Service, opts: &IoArgs) -> Result<IoReport, IoError> {
    let cfg = &svc.cfg;
    let backend = backend::open(cfg, opts.lockstep, Arc::clone(&svc.stop))?;
    let ports = open_ports(svc, opts.lockstep)?;
    let live = Arc::new(Live::default());
    let stages = match backend.clocking() {
        Clocking::Ticked => STAGES,
        Clocking::OwnsTick => LINK_STAGES,
    };
    let (probes, side) = spawn_status(svc, opts, &live, stages)?;
    let mut cycle = Cycle::new(svc, opts, backend, ports, (live, probes))?;
    let plan = Plan {
        svc,
        rt: Some(cfg.io.rt.clone()),
        lockstep: opts.lockstep,
        side: Some(side),
    };
    process::run(plan, &mut cycle)
}

/// The sample publisher, the command subscriber and (real time) the loop's wake-up event,
/// already notified once: the first notify connects to the listener, not on tick 0.
fn open_ports(svc: &Service, lockstep: bool) -> Result<Ports, IoError> {
    use crate::ipc::Endpoints;
    let ep = &svc.endpoints;
    let publisher = ep.samples().and_then(|f| Endpoints::publisher(&f))?;
    let commands = ep.commands().and_then(|f| Endpoints::subscriber(&f, 64))?;
    let notifier = if lockstep {
        None
    } else {
        Some(ep.sample_event().and_then(|f| Endpoints::notifier(&f))?)
    };
    if let Some(n) = &notifier {
        let _ = n.notify();
    }
    Ok(Ports {
        publisher,
        commands,
        notifier,
    })
}

/// What io published, for the end-of-run record `modalrt up` appends to the log
/// ([`crate::runtime::supervisor::rig::io_end_file`]).
fn write_end(dir: Option<&std::path::Path>, report: &IoReport, live: &Live) {
    let Some(dir) = dir else { return };
    let end = crate::log::end_of_run::EndOfRun {
        io_published: report.samples,
        io_last_seq: (report.samples > 0).then(|| live.last_seq.load(Ordering::Relaxed)),
    };
    let path = crate::runtime::supervisor::rig::io_end_file(dir);
    let written = serde_json::to_string(&end)
        .map_err(std::io::Error::other)
        .and_then(|body| std::fs::write(&path, body));
    if let Err(e) = written {
        tracing::warn!("cannot write {}: {e}", path.display());
    }
}

/// At most 10 minutes of samples in memory; the rest is counted and reported, never allocated.
fn record_capacity(budget: Option<u64>, rate_hz: f64) -> usize {
    let ten_minutes = (600.0 * rate_hz) as u64;
    budget.unwrap_or(ten_minutes).min(ten_minutes) as usize
}

/// The latency probes of the RT thread (io's stages, the round trip's budget) and the status
/// thread that drains them.
fn spawn_status(
    svc: &Service,
    opts: &IoArgs,
    live: &Arc<Live>,
    stages: [&'static str; 4],
) -> Result<(Probes, Side), IoError> {
    let cfg = &svc.cfg;
    let (probe, mut collector) = latency::channel("io", &stages, 1 << 16);
    let (budget, budget_collector) = latency::channel(budget::PROCESS, &budget::STAGES, 1 << 16);
    if let Some(d) = &opts.latency_dir {
        collector.log_intervals(d);
    }
    let period = (1e9 / cfg.rate_hz) as u64;
    if stages == STAGES {
        collector.deadlines[0] = period; // a tick more than a period late: io was held off
    }
    collector.deadlines[1] = period;
    if stages == LINK_STAGES {
        collector.deadlines[3] = period; // the box applies a reply only before its next tick
    }
    let task = StatusTask {
        rig: cfg.rig.clone(),
        hz: cfg.status_hz,
        lockstep: opts.lockstep,
        stages,
        live: Arc::clone(live),
        collector,
        budget: budget_collector,
        latency_dir: opts.latency_dir.clone(),
    };
    let side = Side::spawn("io-status", move |done| task.run(&done)).map_err(IoError::Thread)?;
    Ok((Probes { probe, budget }, side))
}

/// The RT thread's latency probes.
struct Probes {
    /// io's own stages.
    probe: Probe,
    /// The round trip's budget ([`budget`]).
    budget: Probe<{ budget::N }>,
}

fn write_record(
    r: &Recorder,
    path: &std::path::Path,
    ch: crate::rig::Channels,
) -> Result<(), IoError> {
    r.write(path, ch.actuators, ch.sensors)
        .map_err(|source| IoError::Record {
            path: path.display().to_string(),
            source,
        })?;
    if r.overflow > 0 {
        tracing::warn!(
            "the in-memory record kept the first 10 minutes; {} samples not recorded",
            r.overflow
        );
    }
    Ok(())
}

/// The RT cycle's state.
struct Cycle<'a> {
    svc: &'a Service,
    opts: &'a IoArgs,
    clock: TickSource,
    outputs: Outputs,
    dist: SignalStream,
    /// The disturbance of the next tick (drawn after the last one, off the path).
    stack: f64,
    live: Arc<Live>,
    probe: Probe,
    /// The round trip's budget, and io's stamps of the sample whose answer is awaited.
    round_trip: (Probe<{ budget::N }>, Option<IoStamps>),
    recorder: Option<Recorder>,
    /// Lockstep with io's own clock: the logger's backpressure.
    pacer: Option<Pacer>,
    ports: Ports,
    backend: Box<dyn Backend>,
    clocking: Clocking,
    /// Samples to publish (none: until a signal).
    budget: Option<u64>,
    /// Samples published so far.
    k: u64,
    y: [f64; MAX_CHANNELS],
    /// Tick time of the previous sample [ns] (io's own clock).
    prev_t_sample: u64,
    /// The cycle's state when the box owns the tick ([`boxed`]).
    boxed: boxed::BoxState,
}

impl<'a> Cycle<'a> {
    fn new(
        svc: &'a Service,
        opts: &'a IoArgs,
        backend: Box<dyn Backend>,
        ports: Ports,
        (live, probes): (Arc<Live>, Probes),
    ) -> Result<Self, IoError> {
        let cfg = &svc.cfg;
        let budget = opts.seconds.map(|s| (s * cfg.rate_hz).round() as u64);
        let clocking = backend.clocking();
        Ok(Cycle {
            svc,
            opts,
            clock: TickSource::new(
                opts.lockstep,
                cfg.rate_hz,
                cfg.io.wait,
                cfg.io.lockstep_timeout_ms,
            ),
            outputs: Outputs::new(
                cfg.channels().actuators,
                cfg.io.miss_policy,
                Watchdog::new(cfg.io.watchdog_misses, cfg.io.watchdog_ramp_samples),
            ),
            dist: SignalStream::new(cfg.io.disturbance, cfg.rate_hz),
            stack: 0.0,
            live,
            probe: probes.probe,
            round_trip: (probes.budget, None),
            recorder: opts
                .record
                .as_ref()
                .map(|_| Recorder::new(record_capacity(budget, cfg.rate_hz))),
            pacer: match (opts.lockstep, clocking) {
                (true, Clocking::Ticked) => Some(Pacer::new(&svc.endpoints)?),
                _ => None,
            },
            ports,
            backend,
            clocking,
            budget,
            k: 0,
            y: [0.0; MAX_CHANNELS],
            prev_t_sample: 0,
            boxed: boxed::BoxState::default(),
        })
    }
}

impl Task for Cycle<'_> {
    type Report = IoReport;
    type Error = IoError;

    fn start(&mut self) -> Result<(), IoError> {
        self.backend.start()?;
        // subscribers' segments mapped before tick 0
        let _ = self.ports.publisher.update_connections();
        match self.clocking {
            Clocking::Ticked => {
                self.stack = self.dist.sample();
                self.clock.anchor()
            }
            Clocking::OwnsTick => {
                self.boxed = boxed::BoxState::new(self.svc, self.opts, self.budget)
            }
        }
        Ok(())
    }

    #[inline]
    fn step(&mut self, stopping: bool) -> Result<Flow, IoError> {
        if stopping || self.budget.is_some_and(|b| self.k >= b) {
            return Ok(Flow::Done);
        }
        match self.clocking {
            Clocking::Ticked => self.tick(),
            Clocking::OwnsTick => self.box_step(),
        }
    }

    fn stop(&mut self) -> Result<(), IoError> {
        if let Some(c) = self.backend.link() {
            self.live.link.store(&c);
        }
        Ok(self.backend.stop()?)
    }

    fn finish(&mut self) -> Result<IoReport, IoError> {
        let live = &self.live;
        let report = IoReport {
            samples: live.cycles.load(Ordering::Relaxed),
            misses: live.misses.load(Ordering::Relaxed),
            late: live.late.load(Ordering::Relaxed),
            watchdog_trips: live.trips.load(Ordering::Relaxed),
            logger_holds: live.logger_holds.load(Ordering::Relaxed),
            dropped: self.probe.dropped + self.round_trip.0.dropped,
        };
        write_end(self.opts.latency_dir.as_deref(), &report, live);
        if let (Some(r), Some(path)) = (&self.recorder, &self.opts.record) {
            write_record(r, path, self.svc.cfg.channels())?;
        }
        Ok(report)
    }
}

impl std::fmt::Display for IoReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} samples, {} misses, {} late commands, {} watchdog trips, {} held for the logger, \
             {} latency records dropped",
            self.samples,
            self.misses,
            self.late,
            self.watchdog_trips,
            self.logger_holds,
            self.dropped
        )
    }
}

impl Cycle<'_> {
    /// One tick of io's own clock: wait for it, apply the answer to sample k − 1, step the
    /// backend, publish sample k.
    #[inline]
    fn tick(&mut self) -> Result<Flow, IoError> {
        let k = self.k;
        let ch = self.svc.cfg.channels();
        let (na, ns) = (ch.actuators, ch.sensors);
        // the command answering the previous sample, with its io arrival time
        let mut answer: Option<(Command, u64)> = None;
        let (publisher, commands, live) =
            (&self.ports.publisher, &self.ports.commands, &*self.live);
        // every queued command is taken; the one answering sample k − 1 is applied, any
        // other (an older sample's, arriving late) is counted
        let mut poll = || take_answer(commands, k.checked_sub(1), live, &mut answer);
        let mut idle = || {
            // a late subscriber gets the history sample
            let _ = publisher.update_connections();
        };
        let svc = self.svc;
        let stopping = || svc.stopping();
        let Some(tick) = self.clock.wait(k, &mut poll, &mut idle, &stopping) else {
            return Ok(Flow::Done);
        };
        if answer.is_none() {
            // a sleeping clock does not poll while it waits
            take_answer(commands, k.checked_sub(1), live, &mut answer);
        }
        self.hold_for_logger(k);
        let (mut flags, event) = self.outputs.tick(answer.as_ref().map(|a| &a.0));
        self.note(event, flags);
        if self.opts.lockstep {
            flags |= Sample::LOCKSTEP;
        }
        // e2e from the loop's own send stamp (same CLOCK_MONOTONIC): a sleeping io only
        // sees the command at its next tick
        let (e2e, transport) = answer.map_or((0, 0), |(c, t_rx)| {
            let e2e = c.t_tx_ns.saturating_sub(self.prev_t_sample).max(1);
            (e2e, t_rx.saturating_sub(c.t_tx_ns).max(1))
        });
        let stack = self.stack;
        let full = self.svc.cfg.latency_budget;
        self.backend.write(&self.outputs.values()[..na], stack)?;
        let written = if full { now_ns() } else { 0 };
        let acc = self.backend.read(&mut self.y[..ns])?;
        let read = if full { now_ns() } else { 0 };
        let sample = self.sample(k, tick.at_ns, flags, acc, stack);
        let published = self.emit(&sample)?;
        let stamps = IoStamps {
            tick: tick.at_ns,
            written,
            read,
            built: sample.t_pub_ns,
            published,
        };
        self.account(answer.as_ref(), stamps);
        // off the path until the next tick: the simulator's state update, the next disturbance
        self.backend.settle();
        self.stack = self.dist.sample();
        let jitter = match self.clock {
            TickSource::Realtime { .. } => tick.at_ns.saturating_sub(tick.deadline_ns).max(1),
            _ => 0, // no deadline of io's own
        };
        self.probe.push(CycleTimes {
            values: [
                jitter,
                e2e,
                transport,
                if full { (read - written).max(1) } else { 0 },
            ],
        });
        self.prev_t_sample = tick.at_ns;
        self.k += 1;
        Ok(Flow::Continue)
    }

    /// Lockstep: holds sample `k` while the logger is too far behind ([`pace`]).
    fn hold_for_logger(&mut self, k: u64) {
        let Some(p) = self.pacer.as_mut() else {
            return;
        };
        let (svc, publisher) = (self.svc, &self.ports.publisher);
        let mut idle = || {
            let _ = publisher.update_connections();
        };
        let l = &self.live;
        match p.hold(k, &mut idle, &|| svc.stopping()) {
            Hold::Free | Hold::Stopping => {}
            Hold::Waited => {
                l.logger_holds.fetch_add(1, Ordering::Relaxed);
            }
            Hold::GaveUp => {
                l.logger_holds.fetch_add(1, Ordering::Relaxed);
                l.logger_lost.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Counters for the status thread (which does the reporting).
    #[inline]
    fn note(&self, event: WatchdogEvent, flags: u32) {
        let l = &self.live;
        if flags & Sample::MISS != 0 {
            l.misses.fetch_add(1, Ordering::Relaxed);
        }
        match event {
            WatchdogEvent::Tripped => {
                l.trips.fetch_add(1, Ordering::Relaxed);
                l.watchdog.store(true, Ordering::Relaxed);
            }
            WatchdogEvent::Released => l.watchdog.store(false, Ordering::Relaxed),
            WatchdogEvent::None => {}
        }
    }
}

impl Cycle<'_> {
    /// Sample `seq` as io publishes it: these inputs, with the outputs applied during it.
    #[inline]
    fn sample(&self, seq: u64, t_sample_ns: u64, flags: u32, acc: f64, stack: f64) -> Sample {
        let ch = self.svc.cfg.channels();
        Sample {
            n_sensors: ch.sensors as u32,
            n_actuators: ch.actuators as u32,
            flags,
            seq,
            t_sample_ns,
            t_pub_ns: now_ns(),
            sensors: self.y,
            acc,
            stack,
            actuators: *self.outputs.values(),
            applied_param_version: self.outputs.applied_version(),
            ..Sample::zeroed()
        }
    }

    /// Completes the budget of the previous sample with its `answer` (applied at this tick's
    /// write) and keeps this sample's stamps for the next tick.
    #[inline]
    fn account(&mut self, answer: Option<&(Command, u64)>, now: IoStamps) {
        let (probe, pending) = &mut self.round_trip;
        if let (Some(io), Some((c, cmd_rx))) = (pending.take(), answer) {
            let lp = LoopStamps {
                rx: c.t_rx_ns,
                kernel: c.t_kernel_ns,
                tx: c.t_tx_ns,
            };
            let whole = Stamps {
                io,
                lp,
                cmd_rx: *cmd_rx,
                applied: now.written,
            };
            // `latency_budget = false`, or a loop that does not stamp: the round trip alone
            let times = whole.times().or_else(|| whole.round_trip_only());
            if let Some(t) = times {
                probe.push(t);
            }
        }
        *pending = Some(now);
    }

    /// Publishes a sample, wakes the loop, keeps it for `--record`, counts it for status; when
    /// `send` returned (0 without the budget's stages).
    #[inline]
    fn emit(&mut self, sample: &Sample) -> Result<u64, IoError> {
        publish(&self.ports.publisher, *sample)?;
        let published = if self.svc.cfg.latency_budget {
            now_ns()
        } else {
            0
        };
        if let Some(n) = &self.ports.notifier {
            let _ = n.notify();
        }
        if let Some(r) = self.recorder.as_mut() {
            r.push(sample);
        }
        let l = &self.live;
        l.cycles.fetch_add(1, Ordering::Relaxed);
        l.last_seq.store(sample.seq, Ordering::Relaxed);
        l.applied_version
            .store(sample.applied_param_version, Ordering::Relaxed);
        Ok(published)
    }
}

/// Takes every queued command: the one answering sample `expect` (the first one only) into
/// `answer`, every other — an older sample's, arriving late — counted. Whether it is in.
#[inline]
fn take_answer(
    commands: &Sub,
    expect: Option<u64>,
    live: &Live,
    answer: &mut Option<(Command, u64)>,
) -> bool {
    while let Ok(Some(c)) = commands.receive() {
        if Some(c.seq) == expect && answer.is_none() {
            // received: stamped before the rest of the payload is read (the copy is io's
            // work for the next tick, as the bare round trip reads only the seq)
            let t_rx = now_ns();
            *answer = Some((*c, t_rx));
        } else {
            live.late.fetch_add(1, Ordering::Relaxed);
        }
    }
    answer.is_some()
}

#[inline]
fn publish(publisher: &Pub, sample: Sample) -> Result<(), IoError> {
    let err = |e: String| IoError::Publish {
        seq: sample.seq,
        message: e,
    };
    let s = publisher.loan_uninit().map_err(|e| err(format!("{e:?}")))?;
    s.write_payload(sample)
        .send()
        .map_err(|e| err(format!("{e:?}")))?;
    Ok(())
}
