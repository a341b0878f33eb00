//! A rig run as `modalrt up` starts it: logger (with a log directory; first, so that it sees
//! sample 0), loop, io, then the designer (when the rig file has `[designer]`), each a separate process under the [`Supervisor`] with the rig's
//! `[supervise]` policies. The run ends when io finishes (`--seconds`), on SIGINT/SIGTERM, or
//! with an error when io fails or a process runs out of restarts.

use super::child::ChildSpec;
use super::policy::RestartTracker;
use super::{RunEnd, Supervisor, SupervisorError};
use crate::control::params::ParamSet;
use crate::ipc::{Status, cleanup_dead_nodes};
use crate::log::RunId;
use crate::log::writer::{UsedDir, resolve_dir};
use crate::rig::{BackendConfig, RestartPolicy, RigConfig, disturbance_kind, service_binary};
use crate::runtime::process::control_loop::LoopArgs;
use crate::runtime::process::crio_emu::EmulatorArgs;
use crate::runtime::process::designer::{self, DesignerArgs};
use crate::runtime::process::io::IoArgs;
use crate::runtime::process::logger::LoggerArgs;
use crate::runtime::shared::args::{RigArgs, ToArgs};
use crate::runtime::shared::status::StatusReader;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// Everything `modalrt up` was asked for.
#[derive(Debug, Clone)]
pub struct RigRun {
    /// The rig file (passed on to every process).
    pub config: PathBuf,
    /// Its contents (rig name already overridden).
    pub cfg: RigConfig,
    /// Run length (lockstep: simulated seconds); none: until a signal.
    pub seconds: Option<f64>,
    /// Lockstep clock.
    pub lockstep: bool,
    /// The loop's first parameter set.
    pub params: Option<PathBuf>,
    /// Disturbance override (none, random, multisine, sweep, impulse).
    pub disturbance: Option<String>,
    /// io's in-memory record, written on exit.
    pub record: Option<PathBuf>,
    /// Latency files (and the loop's active-set file) go here.
    pub run_dir: PathBuf,
    /// Start the logger into this directory.
    pub log_dir: Option<PathBuf>,
    /// When the log directory holds another run's log: refuse, or use `<dir>.2`, ….
    pub log_dir_used: UsedDir,
    /// The logger's file rotation size [MiB] (none: its default).
    pub log_rotate_mb: Option<u64>,
    /// The cRIO box's address instead of the rig file's (`--crio-address`; a port 0 with an
    /// emulated box: a free one).
    pub crio_address: Option<String>,
    /// Measure the machine's floor this long after a real-time run, for the verdict (0: use
    /// `modalrt doctor`'s, if it measured within the hour).
    pub floor_seconds: f64,
}

/// How a run that started went: how it ended, and the verdict on it.
#[derive(Debug)]
pub struct RunReport {
    /// The end, or the error that ended it.
    pub end: Result<RunEnd, SupervisorError>,
    /// The verdict (its line was printed).
    pub verdict: crate::runtime::supervisor::verdict::Verdict,
}

/// Time a process gets between SIGTERM and SIGKILL.
pub const GRACE: Duration = Duration::from_secs(2);
/// The same for io with `--record`, which writes its CSV on exit.
pub const RECORD_GRACE: Duration = Duration::from_secs(60);

/// The run directory of `rig` when none is given (`modalrt up --run-dir`): latency files, the
/// loop's active set, the designer's state.
pub fn default_run_dir(rig: &str) -> PathBuf {
    PathBuf::from("modalrt-run").join(rig)
}

/// The loop's active-set file in a run directory (a restarted loop resumes with it).
pub fn active_file(run_dir: &Path) -> PathBuf {
    run_dir.join("loop_active_params.toml")
}

/// Where io says, on exit, what it published ([`crate::log::end_of_run::EndOfRun`] as JSON).
pub fn io_end_file(run_dir: &Path) -> PathBuf {
    run_dir.join("io_end.json")
}

impl RigRun {
    /// Checks what can be checked before any process starts: the parameter set against the
    /// rig, the disturbance name, the binaries.
    fn preflight(&self) -> Result<(), SupervisorError> {
        let setup = |m: String| SupervisorError::Setup(m);
        if let Some(p) = &self.params {
            let ch = self.cfg.channels();
            let set = ParamSet::load(p).map_err(|e| setup(e.to_string()))?;
            set.validate(
                ch.actuators,
                ch.sensors,
                self.cfg.rate_hz,
                &self.cfg.control.limits,
                None,
            )
            .map_err(|e| setup(format!("{}: {e}", p.display())))?;
        }
        if let Some(d) = &self.disturbance {
            disturbance_kind(d).map_err(setup)?;
        }
        if let Some(s) = self.seconds.filter(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(setup(format!("run length {s} s: want a finite number > 0")));
        }
        self.check_shared_memory()?;
        std::fs::create_dir_all(&self.run_dir)
            .map_err(|e| setup(format!("cannot create {}: {e}", self.run_dir.display())))?;
        for f in [active_file(&self.run_dir), io_end_file(&self.run_dir)] {
            match std::fs::remove_file(&f) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(setup(format!(
                        "cannot remove the previous run's {}: {e}",
                        f.display()
                    )));
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// The emulated box's address settled before anything starts: `--crio-address` or the
    /// file's, a port 0 replaced by a free one, and a port in use refused (another rig's box)
    /// — so io and its box agree and a second rig never fails halfway through its start.
    fn settle_crio_address(&mut self) -> Result<(), SupervisorError> {
        let BackendConfig::Crio {
            address,
            emulator: true,
            ..
        } = &self.cfg.io.backend
        else {
            return Ok(());
        };
        let want = self.crio_address.clone().unwrap_or_else(|| address.clone());
        let setup = |m: String| SupervisorError::Setup(m);
        let probe = std::net::TcpListener::bind(&want).map_err(|e| {
            setup(format!(
                "the emulated box's address {want} is not free ({e}): another rig's box? give `--crio-address 127.0.0.1:0` (a free port) or another io.backend.address"
            ))
        })?;
        let got = probe.local_addr().map_err(|e| setup(e.to_string()))?;
        drop(probe);
        self.cfg
            .set_crio_address(&got.to_string())
            .map_err(|e| setup(e.to_string()))?;
        self.crio_address = Some(got.to_string());
        Ok(())
    }

    /// Refuses to start when /dev/shm cannot hold the rig's services (a process touching a
    /// page past a full tmpfs dies of SIGBUS, which says nothing of shared memory).
    fn check_shared_memory(&self) -> Result<(), SupervisorError> {
        use crate::ipc::services::{rig_publishers, shm_free, shm_needed};
        let mut publishers = rig_publishers(self.log_dir.is_some(), self.cfg.designer.is_some());
        if self.cfg.bridge.is_some() {
            use crate::ipc::ServiceKind as K;
            publishers.extend([(K::Status, 1), (K::Params, 1), (K::DesignerRequests, 1)]);
        }
        let need = shm_needed(&publishers);
        let free = shm_free().map_err(|e| SupervisorError::Setup(format!("/dev/shm: {e}")))?;
        if free < need {
            let mib = |b: u64| b.div_ceil(1 << 20);
            return Err(SupervisorError::Setup(format!(
                "/dev/shm has {} MiB free; this rig's iceoryx2 services need about {} MiB (free some, or remount it larger: mount -o remount,size=256m /dev/shm)",
                free >> 20,
                mib(need)
            )));
        }
        Ok(())
    }

    /// Appends the end-of-run record to the log in `dir` (run `run`), with what io said it
    /// published — or that it did not say. A log without one did not end cleanly.
    fn record_end(&self, dir: &Path, run: RunId) {
        use crate::log::end_of_run::{EndOfRun, text};
        use std::io::Read;
        let mut body = String::new();
        let end: Option<EndOfRun> = std::fs::File::open(io_end_file(&self.run_dir))
            .ok()
            .and_then(|f| f.take(4096).read_to_string(&mut body).ok())
            .and_then(|_| serde_json::from_str(&body).ok());
        let info = crate::log::writer::RunInfo {
            run_id: run,
            rig: self.cfg.rig.clone(),
            fs_hz: self.cfg.rate_hz,
        };
        let r = crate::log::LogWriter::open(dir, info, crate::log::Rotation::default())
            .map_err(|e| e.to_string())
            .and_then(|(mut w, _)| {
                let seq = end.and_then(|e| e.io_last_seq).unwrap_or(0);
                w.write_event(seq, &text(end.as_ref()))
                    .and_then(|()| w.close())
                    .map_err(|e| e.to_string())
            });
        match r {
            Ok(()) => tracing::info!("{}", text(end.as_ref())),
            Err(e) => tracing::warn!(
                "cannot append the end-of-run record to {}: {e}",
                dir.display()
            ),
        }
    }

    /// The process `name` with options `args`, written as its command line.
    fn spec<A: ToArgs>(&self, name: &'static str, args: &A) -> Result<ChildSpec, SupervisorError> {
        let program =
            service_binary(name).map_err(|message| SupervisorError::Spawn { name, message })?;
        let args = args.to_args().map_err(|e| SupervisorError::Spawn {
            name,
            message: e.to_string(),
        })?;
        Ok(ChildSpec {
            name,
            program,
            args,
            grace: GRACE,
        })
    }

    /// The rig file and name every process gets.
    fn common(&self) -> RigArgs {
        RigArgs {
            config: self.config.clone(),
            rig: Some(self.cfg.rig.clone()),
        }
    }

    fn tracker(&self, policy: RestartPolicy) -> RestartTracker {
        let s = &self.cfg.supervise;
        RestartTracker::new(
            policy,
            s.max_restarts,
            Duration::from_millis(s.backoff_ms),
            Duration::from_millis(s.max_backoff_ms),
        )
    }

    /// The box emulator, when the rig's backend is an emulated cRIO (real time: SCHED_FIFO 60
    /// on a CPU other than io's, as the box would be hardware of its own).
    fn emulator_spec(&self) -> Result<Option<ChildSpec>, SupervisorError> {
        let BackendConfig::Crio {
            address,
            emulator: true,
            ai_bits,
            emulator_args,
            ..
        } = &self.cfg.io.backend
        else {
            return Ok(None);
        };
        // the rig file's own options for its box (fault modes), parsed and checked here, the
        // ones the supervisor sets refused
        let mut a = emulator_options(emulator_args)?;
        a.listen = self.crio_address.as_ref().unwrap_or(address).clone();
        a.rig = Some(self.cfg.rig.clone());
        a.ai_bits = *ai_bits;
        a.beam = self.cfg.beam.clone();
        if !self.lockstep {
            // the box is hardware of its own: off io's CPU, above SCHED_OTHER, below io
            a.cpu = emulator_cpu(self.cfg.io.rt.core);
            a.priority = 60;
        }
        self.spec("modalrt-crio-emu", &a).map(Some)
    }

    /// The logger of run `run` into `dir` (resolved: free or this run's, so that a restarted
    /// logger appends to it).
    fn logger_spec(&self, dir: &Path, run: RunId) -> Result<ChildSpec, SupervisorError> {
        let mut a = LoggerArgs::new(self.common(), dir.to_path_buf());
        a.run_id = Some(run);
        if let Some(mb) = self.log_rotate_mb {
            a.rotate_mb = mb;
        }
        a.start_params = self.params.clone();
        self.spec("modalrt-logger", &a)
    }

    fn loop_spec(&self) -> Result<ChildSpec, SupervisorError> {
        let a = LoopArgs {
            common: self.common(),
            params: self.params.clone(),
            active_file: Some(active_file(&self.run_dir)),
            lockstep: self.lockstep,
            latency_dir: Some(self.run_dir.clone()),
        };
        self.spec("modalrt-loop", &a)
    }

    /// The designer, when the rig file has `[designer]`, with its state directory.
    fn designer_spec(&self) -> Result<Option<ChildSpec>, SupervisorError> {
        if self.cfg.designer.is_none() {
            return Ok(None);
        }
        let a = DesignerArgs {
            common: self.common(),
            state_dir: Some(designer::state_dir(&self.cfg, &self.run_dir)),
        };
        self.spec("modalrt-designer", &a).map(Some)
    }

    /// The Zenoh bridge, when the rig file has `[bridge]`.
    fn bridge_spec(&self) -> Result<Option<ChildSpec>, SupervisorError> {
        if self.cfg.bridge.is_none() {
            return Ok(None);
        }
        let a = crate::runtime::bridge::service::BridgeArgs {
            common: self.common(),
            listen: None,
            designer_state: self
                .cfg
                .designer
                .is_some()
                .then(|| designer::state_dir(&self.cfg, &self.run_dir)),
        };
        self.spec("modalrt-bridge", &a).map(Some)
    }

    fn io_spec(&self) -> Result<ChildSpec, SupervisorError> {
        let a = IoArgs {
            common: self.common(),
            seconds: self.seconds,
            lockstep: self.lockstep,
            disturbance: self.disturbance.clone(),
            record: self.record.clone(),
            latency_dir: Some(self.run_dir.clone()),
            crio_address: self.crio_address.clone(),
        };
        let mut spec = self.spec("modalrt-io", &a)?;
        if self.record.is_some() {
            spec.grace = RECORD_GRACE; // writing up to 10 minutes of samples as CSV
        }
        Ok(spec)
    }

    /// What the run's processes counted, for its verdict.
    fn facts(
        &self,
        sup: &Supervisor,
        log: Option<&Path>,
        (error, signalled): (Option<String>, bool),
    ) -> crate::runtime::supervisor::verdict::RunFacts {
        use crate::runtime::supervisor::verdict::{LogFacts, RunFacts};
        let json = |p: PathBuf| -> Option<serde_json::Value> {
            serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
        };
        let end = json(io_end_file(&self.run_dir));
        let io = json(self.run_dir.join("io_summary.json")).unwrap_or_default();
        let log = log
            .and_then(|d| crate::log::LogReader::open(d).ok())
            .map(|r| {
                let v = r.verify();
                LogFacts {
                    gap_samples: v.gap_samples,
                    gap_records: v.gap_records,
                    unaccounted: v.unaccounted_samples,
                    missing_at_end: v.missing_at_end,
                }
            });
        let floor = if self.floor_seconds > 0.0 && !self.lockstep {
            let f = crate::rt::floor::measure(
                crate::rt::floor::FloorSpec {
                    priority: 80,
                    core: None,
                    idle_keeper: false,
                },
                self.floor_seconds,
                self.cfg.rate_hz,
            );
            Some((
                f.miss_fraction(),
                format!("measured {} s after the run", self.floor_seconds),
            ))
        } else if self.lockstep {
            None
        } else {
            crate::runtime::tools::doctor::saved_floor()
        };
        RunFacts {
            lockstep: self.lockstep,
            // a run stopped by a signal ends early by request, not short
            expected: self
                .seconds
                .filter(|_| !signalled)
                .map(|s| (s * self.cfg.rate_hz).round() as u64),
            published: end.as_ref().and_then(|e| e["io_published"].as_u64()),
            misses: io["misses"].as_u64().unwrap_or(0),
            watchdog_trips: io["watchdog_trips"].as_u64().unwrap_or(0),
            late_ticks: io["stages"]
                .as_array()
                .and_then(|a| a.iter().find(|s| s[0] == "tick_jitter"))
                .and_then(|s| s[1]["over_deadline"].as_u64())
                .unwrap_or(0),
            log,
            restarts: sup.restarts(),
            given_up: sup.given_up().to_vec(),
            floor,
            error,
        }
    }

    /// Runs the rig under a supervisor until it ends; every child is reaped on every path.
    /// An error before anything started is the `Err`; afterwards the report carries it.
    pub fn run(mut self, stop: Arc<AtomicBool>) -> Result<RunReport, SupervisorError> {
        let _lock = super::lock::RigLock::take(&self.cfg.rig)
            .map_err(|e| SupervisorError::Setup(e.to_string()))?;
        // stale segments of dead nodes first: they hold shared memory the check counts
        let (ok, failed) = cleanup_dead_nodes().unwrap_or((0, 0));
        if ok + failed > 0 {
            tracing::info!("removed stale resources of {ok} dead iceoryx2 nodes ({failed} failed)");
        }
        self.preflight()?;
        self.settle_crio_address()?;
        let specs = self.specs()?;
        let mut sup = Supervisor::new(&self.cfg.rig, self.cfg.status_hz, stop);
        if !self.start_all(&mut sup, specs.children)? {
            // a signal before io started: a clean stop of a run that took no sample
            sup.shutdown();
            let why = "stopped by a signal during start-up, before the first sample";
            tracing::info!("run: invalid: {why}");
            let verdict = crate::runtime::supervisor::verdict::Verdict {
                grade: crate::runtime::supervisor::verdict::Grade::Invalid,
                reasons: vec![why.into()],
                line: format!("run: invalid: {why}"),
            };
            return Ok(RunReport {
                end: Ok(RunEnd::Signalled),
                verdict,
            });
        }
        let end = sup.run("modalrt-io");
        for why in sup.given_up() {
            tracing::warn!("this run went on without {why}");
        }
        let failed = sup.shutdown();
        if let Some((dir, run)) = &specs.log {
            self.record_end(dir, *run);
        }
        tracing::info!("latency files in {}", self.run_dir.display());
        let end = end.and_then(|e| match failed.is_empty() {
            true => Ok(e),
            false => Err(SupervisorError::Stopped(format!(
                "did not stop cleanly: {}",
                failed.join(", ")
            ))),
        });
        let error = end.as_ref().err().map(|e| e.to_string());
        let signalled = matches!(end, Ok(RunEnd::Signalled));
        let log = specs.log.as_ref().map(|l| l.0.as_path());
        let facts = self.facts(&sup, log, (error, signalled));
        let verdict = crate::runtime::supervisor::verdict::judge(&facts, &self.cfg.verdict);
        tracing::info!("{}", verdict.line);
        Ok(RunReport { end, verdict })
    }

    /// Every process's spec, before anything runs (a missing binary fails here), and the log
    /// directory with its run.
    fn specs(&self) -> Result<Specs, SupervisorError> {
        let log = match &self.log_dir {
            Some(d) => {
                let run = RunId::new();
                let dir = resolve_dir(d, run, self.log_dir_used)
                    .map_err(|e| SupervisorError::Setup(e.to_string()))?;
                tracing::info!("run {run}: log in {}", dir.display());
                Some((dir, run))
            }
            None => None,
        };
        let logger = match &log {
            Some((dir, run)) => Some(self.logger_spec(dir, *run)?),
            None => None,
        };
        let children = Children {
            emulator: self.emulator_spec()?,
            logger,
            control: self.loop_spec()?,
            io: self.io_spec()?,
            designer: self.designer_spec()?,
            bridge: self.bridge_spec()?,
        };
        Ok(Specs { log, children })
    }

    /// Starts the box (io connects to it), the logger (and waits for it to subscribe), the
    /// loop, io and the designer; `false` when a signal came before io started.
    fn start_all(&self, sup: &mut Supervisor, c: Children) -> Result<bool, SupervisorError> {
        let policy = &self.cfg.supervise;
        if let Some(spec) = c.emulator {
            // the box first (io connects to it, retrying); stopped last; it is the hardware
            sup.start(spec, self.tracker(RestartPolicy::Stop))?;
        }
        if let Some(spec) = c.logger {
            sup.start(spec, self.tracker(policy.logger))?;
            wait_for_logger(sup, &self.cfg.rig);
        }
        if sup.stopping() {
            return Ok(false);
        }
        sup.start(c.control, self.tracker(policy.control))?;
        sup.start(c.io, self.tracker(policy.io))?;
        if let Some(spec) = c.designer {
            // the loop never depends on the designer: its failures never stop the rig
            sup.start(spec, self.tracker(policy.designer).optional())?;
        }
        if let Some(spec) = c.bridge {
            // nothing of the rig depends on the bridge either: a remote reader sees one gap
            sup.start(spec, self.tracker(policy.bridge).optional())?;
        }
        tracing::info!(
            "rig '{}': io pid {}, loop pid {}{}{}{}",
            self.cfg.rig,
            sup.pid("modalrt-io").unwrap_or(0),
            sup.pid("modalrt-loop").unwrap_or(0),
            sup.pid("modalrt-logger")
                .map_or(String::new(), |p| format!(", logger pid {p}")),
            sup.pid("modalrt-designer")
                .map_or(String::new(), |p| format!(", designer pid {p}"))
                + &sup
                    .pid("modalrt-bridge")
                    .map_or(String::new(), |p| format!(", bridge pid {p}")),
            if self.lockstep { " (lockstep)" } else { "" }
        );
        Ok(true)
    }
}

/// The processes of a run, specified.
struct Children {
    emulator: Option<ChildSpec>,
    logger: Option<ChildSpec>,
    control: ChildSpec,
    io: ChildSpec,
    designer: Option<ChildSpec>,
    bridge: Option<ChildSpec>,
}

/// A run's processes and its log (directory, run id).
struct Specs {
    log: Option<(PathBuf, RunId)>,
    children: Children,
}

/// The logger subscribes before io publishes sample 0: wait (≤ 1.5 s, or a signal) for its
/// first status.
fn wait_for_logger(sup: &Supervisor, rig: &str) {
    let Ok(mut r) = StatusReader::new(rig, "modalrt-up-wait") else {
        return;
    };
    let end = Instant::now() + Duration::from_millis(1500);
    while Instant::now() < end && !sup.stopping() {
        let _ = r.poll(|_| {});
        if r.board.get(Status::LOGGER).is_some() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if !sup.stopping() {
        tracing::warn!("no status from the logger yet; starting anyway");
    }
}

/// The box emulator's options as the rig file's `io.backend.emulator_args` give them; an
/// option the supervisor sets itself (address, rig, AI bits, beam, CPU, priority) is refused.
fn emulator_options(given: &[String]) -> Result<EmulatorArgs, SupervisorError> {
    use crate::runtime::shared::args::{matches, one_line};
    use clap::{FromArgMatches, parser::ValueSource};
    let setup = |m: String| SupervisorError::Setup(format!("io.backend.emulator_args: {m}"));
    let m = matches::<EmulatorArgs, _>(given).map_err(|e| {
        setup(
            one_line(&e.to_string())
                .trim_start_matches("error: ")
                .into(),
        )
    })?;
    for owned in ["listen", "rig", "ai_bits", "beam", "cpu", "priority"] {
        if m.value_source(owned) == Some(ValueSource::CommandLine) {
            return Err(setup(format!(
                "--{} is set by modalrt up (from io.backend.address, ai_bits, the rig's beam and [io.rt])",
                owned.replace('_', "-")
            )));
        }
    }
    EmulatorArgs::from_arg_matches(&m).map_err(|e| setup(e.to_string()))
}

/// The CPU for the emulated box: the highest one below io's (none on one CPU or unpinned io).
fn emulator_cpu(io_core: Option<usize>) -> Option<usize> {
    io_core.and_then(|c| c.checked_sub(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(a: &[&str]) -> Result<EmulatorArgs, String> {
        let given: Vec<String> = a.iter().map(|s| s.to_string()).collect();
        emulator_options(&given).map_err(|e| e.to_string())
    }

    #[test]
    fn the_rig_files_emulator_options_are_checked_and_the_supervisors_own_refused() {
        let a = opts(&["--drop", "0.01", "--seed", "3", "--extra-input"]).unwrap();
        assert_eq!((a.drop, a.seed, a.extra_input), (0.01, 3, true));
        assert_eq!(a.ai_bits, 16, "the rest at the emulator's defaults");
        for (given, why) in [
            (
                &["--listen", "127.0.0.1:1"][..],
                "--listen is set by modalrt up",
            ),
            (&["--ai-bits", "12"][..], "--ai-bits is set by modalrt up"),
            (&["--priority", "10"][..], "--priority is set by modalrt up"),
            (
                &["--drop", "x"][..],
                "io.backend.emulator_args: invalid value 'x'",
            ),
            (
                &["--no-such"][..],
                "io.backend.emulator_args: unexpected argument",
            ),
        ] {
            let e = opts(given).unwrap_err();
            assert!(e.contains(why), "{given:?}: {e}");
        }
    }
}
