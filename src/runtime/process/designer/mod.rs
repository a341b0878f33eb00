//! The designer process (issue 11) as a library type: it identifies the rig through the
//! running loop ([`identify`]), designs with [`crate::design`], publishes through the
//! [`ParamsClient`](crate::runtime::ParamsClient), verifies from live data and rolls back by
//! itself ([`verify`]), and answers the CLI ([`protocol`], [`client`]). Everything it must not
//! forget is in its [`state`] directory, so it can be killed at any moment and restarted by the
//! supervisor: a request it was serving is served again (an identification from its start, an
//! apply from its design, or from verification when the loop already runs the new set), and
//! versions and excitation ids never go backwards. The loop never depends on it: excitation
//! is leased, and the loop validates every set.

pub mod apply;
pub mod client;
pub mod error;
pub mod identify;
pub mod ports;
pub mod protocol;
pub mod record;
pub mod reply;
pub mod state;
pub mod verify;

use crate::ipc::{DesignerReply, Status};
use crate::rig::DesignerConfig;
use crate::runtime::Service;
use crate::runtime::process::{self, Flow, Plan, Task};
use crate::runtime::shared::args::RigArgs;
use error::{ApplyError, IdentifyError, JobError};
use identify::{Action, IdentifyJob, RigView};
use ports::Ports;
use protocol::{ApplyArgs, Identify, Request};
use state::{DesignerState, Job, JobKind};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Why the designer stopped.
#[derive(Debug, thiserror::Error)]
pub enum DesignerError {
    /// The rig file has no `[designer]` table.
    #[error("the rig file has no [designer] table")]
    NotConfigured,
    /// An endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] crate::ipc::IpcError),
    /// The state directory cannot be written.
    #[error("state directory: {0}")]
    State(#[from] state::SaveError),
}

/// The designer's command line: the options its main parses and the supervisor writes.
#[derive(Debug, Clone, PartialEq, Default, clap::Args, serde::Serialize)]
pub struct DesignerArgs {
    /// The rig file (with a [designer] table) and name.
    #[command(flatten)]
    #[serde(flatten)]
    pub common: RigArgs,
    /// State directory (default: the config's designer.state_dir, else
    /// modalrt-run/<rig>/designer).
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
}

/// The designer's state directory when none is given: the rig file's `designer.state_dir`,
/// else `<run dir>/designer` (the one place this is decided: `modalrt up` passes it, and a
/// designer started by hand uses the default run directory).
pub fn state_dir(cfg: &crate::rig::RigConfig, run_dir: &std::path::Path) -> PathBuf {
    cfg.designer
        .as_ref()
        .and_then(|d| d.state_dir.clone())
        .unwrap_or_else(|| run_dir.join("designer"))
}

/// The designer's main: the rig file, then [`run`].
pub fn main(a: &DesignerArgs) -> Result<(), Box<dyn std::error::Error>> {
    let svc = a.common.service("modalrt-designer")?;
    let dir = a.state_dir.clone().unwrap_or_else(|| {
        state_dir(
            &svc.cfg,
            &crate::runtime::supervisor::rig::default_run_dir(&svc.cfg.rig),
        )
    });
    Ok(run(&svc, &dir)?)
}

/// What the designer is doing (the `phase` of its replies and status).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobPhase {
    /// No job.
    Idle,
    /// Exciting the rig through the loop and recording.
    Identifying,
    /// Estimating the FRD from the records.
    Estimating,
    /// Designing a set from the FRD.
    Designing,
    /// Publishing this version to the loop.
    Publishing(u64),
    /// Recording the rig before switching on.
    RecordingBefore,
    /// Recording the rig with this version on.
    Verifying(u64),
    /// Comparing the records with the prediction.
    Judging,
}

impl std::fmt::Display for JobPhase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            JobPhase::Idle => f.write_str("idle"),
            JobPhase::Identifying => f.write_str("identifying"),
            JobPhase::Estimating => f.write_str("estimating"),
            JobPhase::Designing => f.write_str("designing"),
            JobPhase::Publishing(v) => write!(f, "publishing version {v}"),
            JobPhase::RecordingBefore => f.write_str("recording before"),
            JobPhase::Verifying(v) => write!(f, "verifying version {v}"),
            JobPhase::Judging => f.write_str("judging"),
        }
    }
}

impl serde::Serialize for JobPhase {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// Progress replies (and status) this often while a job runs.
const PROGRESS_EVERY: Duration = Duration::from_millis(250);

/// The job in hand.
enum Work {
    Identify(Box<IdentifyJob>),
    Verify(Box<apply::Verifying>),
}

/// The running designer.
pub struct Designer {
    cfg: DesignerConfig,
    dir: PathBuf,
    rig: RigView,
    disturbance: crate::rig::Disturbance,
    acc_unit: String,
    state: DesignerState,
    ports: Ports,
    work: Option<(u64, Work)>,
    last_progress: Instant,
    phase: JobPhase,
    /// Deadline misses per sample above which a record says more of the host than of the
    /// design (the rig's `[verdict] miss_degraded`).
    miss_degraded: f64,
}

impl Designer {
    /// Opens its ports and reads its state (a corrupt state is set aside with one warning).
    pub fn new(svc: &Service, state_dir: &std::path::Path) -> Result<Self, DesignerError> {
        let cfg = svc
            .cfg
            .designer
            .clone()
            .ok_or(DesignerError::NotConfigured)?;
        let (state, warning) = DesignerState::load(state_dir);
        if let Some(w) = warning {
            tracing::warn!("{w}");
        }
        let ch = svc.cfg.channels();
        let acc_unit = svc
            .cfg
            .beam_config()
            .map(|b| b.accelerometer.unit)
            .unwrap_or_default();
        let d = Designer {
            rig: RigView {
                na: ch.actuators,
                ns: ch.sensors,
                fs: svc.cfg.rate_hz,
                limit_v: svc.cfg.control.limits.max_actuator_limit_v,
            },
            disturbance: svc.cfg.io.disturbance,
            cfg,
            dir: state_dir.to_path_buf(),
            acc_unit,
            state,
            ports: Ports::new(&svc.endpoints, svc.cfg.status_hz)?,
            work: None,
            last_progress: Instant::now(),
            phase: JobPhase::Idle,
            miss_degraded: svc.cfg.verdict.miss_degraded,
        };
        d.state.save(&d.dir)?;
        Ok(d)
    }

    fn save(&mut self) {
        if let Err(e) = self.state.save(&self.dir) {
            tracing::error!("{e}");
        }
    }

    /// Sends `body` ([`send`]).
    fn reply<T: serde::Serialize>(
        &mut self,
        request: u64,
        st: u32,
        progress: (u64, u64),
        body: &T,
    ) {
        send(&mut self.ports, request, (st, progress), body);
    }

    fn fail(&mut self, request: u64, why: &str) {
        tracing::warn!("request {request}: {why}");
        self.reply(
            request,
            DesignerReply::FAILED,
            (0, 0),
            &reply::Failed { error: why },
        );
    }

    /// A restarted designer serves the job its state names again.
    fn resume(&mut self) {
        let Some(job) = self.state.job.clone() else {
            return;
        };
        tracing::info!("resuming {:?} for request {}", job.kind, job.request);
        let started = match job.kind {
            JobKind::Identify => serde_json::from_str::<Identify>(&job.args)
                .map_err(|e| JobError::Resume(e.to_string()))
                .map(|spec| self.start_identify(job.request, spec)),
            JobKind::Apply | JobKind::Verify => serde_json::from_str::<ApplyArgs>(&job.args)
                .map_err(|e| JobError::Resume(e.to_string()))
                .and_then(|a| {
                    self.resume_apply(job.request, &a)
                        .map_err(|e| JobError::Resume(e.to_string()))
                }),
        };
        if let Err(e) = started {
            self.state.job = None;
            self.save();
            self.fail(job.request, &e.to_string());
        }
    }

    /// A request from the CLI (its body, or why it could not be read).
    fn take(&mut self, id: u64, body: Result<String, String>) {
        let serving = self.state.job.as_ref().map(|j| j.request);
        if self.state.taken(id) || serving == Some(id) {
            return; // a replay of one taken before
        }
        if id == 0 || id > state::MAX_REQUEST_ID {
            return self.fail(
                id,
                &format!("request id {id} is out of range (1 … 2^63 − 1)"),
            );
        }
        // taken, whatever comes of it: a restarted designer must not serve it from history
        self.state.take_request(id);
        self.save();
        let text = match body {
            Ok(t) => t,
            Err(why) => return self.fail(id, &format!("unreadable request: {why}")),
        };
        let req = match protocol::parse(&text) {
            Ok(r) => r,
            Err(e) => return self.fail(id, &e),
        };
        if let (Some(busy), Request::Identify(_) | Request::Apply(_) | Request::Rollback) =
            (serving, &req)
        {
            return self.fail(id, &format!("busy with request {busy} ({})", self.phase));
        }
        match req {
            Request::Status => self.reply_status(id),
            Request::Identify(a) => {
                match a.resolve(&self.cfg, self.rig.limit_v, self.rig.na, self.rig.fs) {
                    Ok(spec) => match self.set_job(JobKind::Identify, id, &spec) {
                        Ok(()) => self.start_identify(id, spec),
                        Err(e) => self.fail(id, &e),
                    },
                    Err(e) => self.fail(id, &e),
                }
            }
            Request::Apply(a) => match a.check() {
                Ok(()) => {
                    if let Err(e) = self.set_job(JobKind::Apply, id, &a) {
                        return self.fail(id, &e);
                    }
                    if let Err(e) = self.apply(id, &a) {
                        self.end_job(id, Err(e.into()));
                    }
                }
                Err(e) => self.fail(id, &e),
            },
            Request::Rollback => {
                let r = self.rollback().map(reply::Done::RolledBack);
                self.end_job(id, r.map_err(JobError::from));
            }
        }
    }

    /// The job in the state (so a restarted designer serves it again); an error when its
    /// arguments cannot be kept.
    fn set_job<T: serde::Serialize>(
        &mut self,
        kind: JobKind,
        request: u64,
        args: &T,
    ) -> Result<(), String> {
        let args = serde_json::to_string(args)
            .map_err(|e| format!("cannot keep the request in the state: {e}"))?;
        self.state.job = Some(Job {
            kind,
            request,
            segments_done: 0,
            segments: 0,
            args,
        });
        self.save();
        Ok(())
    }

    /// Ends the job with a final reply.
    fn end_job(&mut self, request: u64, r: Result<reply::Done, JobError>) {
        self.work = None;
        self.state.job = None;
        self.save();
        self.phase = JobPhase::Idle;
        match r {
            Ok(v) => self.reply(request, DesignerReply::DONE, (1, 1), &v),
            Err(e) => self.fail(request, &e.to_string()),
        }
    }

    fn start_identify(&mut self, request: u64, spec: Identify) {
        let job = IdentifyJob::new(spec, &self.cfg, &self.disturbance, self.rig.clone());
        if let Some(j) = self.state.job.as_mut() {
            j.segments = job.segments() as u32;
            j.segments_done = 0;
        }
        self.save();
        self.ports.stream.discard();
        self.phase = JobPhase::Identifying;
        self.work = Some((request, Work::Identify(Box::new(job))));
    }

    /// Advances the job in hand by what arrived.
    fn advance(&mut self) {
        let Some((request, mut work)) = self.work.take() else {
            return;
        };
        let result = match &mut work {
            Work::Identify(job) => self.step_identify(job),
            Work::Verify(v) => self.step_verify(request, v),
        };
        match result {
            None => {
                self.work = Some((request, work));
                self.progress(request);
            }
            Some(r) => self.end_job(request, r),
        }
    }

    fn step_identify(&mut self, job: &mut IdentifyJob) -> Option<Result<reply::Done, JobError>> {
        self.ports.stream.poll(|j| job.on(j));
        match job.action() {
            Action::Wait => None,
            Action::NeedId => {
                let id = self.state.next_excite_id();
                if let Some(j) = self.state.job.as_mut() {
                    j.segments_done = job.segments_done() as u32;
                }
                self.save();
                let m = job.begin(id);
                self.ports.excite(m);
                None
            }
            Action::Send(m) => {
                self.ports.excite(m);
                None
            }
            Action::Failed(why, stop) => {
                self.ports.excite(stop);
                Some(Err(IdentifyError::Failed(why.to_string()).into()))
            }
            Action::Finished(stop) => {
                self.ports.excite(stop);
                Some(
                    self.finish_identify(job)
                        .map(reply::Done::Identified)
                        .map_err(JobError::from),
                )
            }
        }
    }

    fn finish_identify(&mut self, job: &IdentifyJob) -> Result<reply::Identified, IdentifyError> {
        self.phase = JobPhase::Estimating;
        let frd = job
            .estimate(&self.acc_unit)
            .map_err(IdentifyError::Estimate)?;
        let request = self.state.job.as_ref().map_or(0, |j| j.request);
        let name = format!("frd-{request}.csv");
        state::write_atomic(&self.dir, &name, &crate::frf::csv_io::to_string(&frd))?;
        self.state.last_frd = Some(name.clone());
        let names = |c: &[crate::frf::Channel]| c.iter().map(|c| c.name.clone()).collect();
        Ok(reply::Identified {
            frd: self.dir.join(&name),
            bins: frd.len(),
            inputs: names(frd.inputs()),
            outputs: names(frd.outputs()),
            coherent_fraction: coherent_fraction(&frd),
            samples: job.progress().1,
        })
    }

    fn step_verify(
        &mut self,
        request: u64,
        v: &mut apply::Verifying,
    ) -> Option<Result<reply::Done, JobError>> {
        self.ports.stream.poll(|j| v.job.on(j));
        let r = match v.job.finished() {
            Ok(false) => None,
            Ok(true) => self.next_phase(request, v),
            Err(e) => Some(Err(ApplyError::Verify(e))),
        };
        r.map(|r| r.map(reply::Done::Verified).map_err(JobError::from))
    }

    /// Sends a progress reply when one is due.
    fn progress(&mut self, request: u64) {
        if self.last_progress.elapsed() < PROGRESS_EVERY {
            return;
        }
        self.last_progress = Instant::now();
        let (p, detail) = match &self.work {
            Some((_, Work::Identify(j))) => (
                j.progress(),
                Some(reply::ProgressDetail::Identify {
                    segment: j.segments_done() + 1,
                    segments: j.segments(),
                    stage: j.stage(),
                }),
            ),
            Some((_, Work::Verify(v))) => (
                v.job.progress(),
                Some(reply::ProgressDetail::Verify {
                    version: v.version,
                    stage: v.job.stage(),
                }),
            ),
            None => ((0, 0), None),
        };
        let body = reply::Progress {
            phase: self.phase,
            detail,
        };
        self.reply(request, DesignerReply::PROGRESS, p, &body);
    }

    fn stop_excitation(&mut self) {
        let id = self.state.last_excite_id.max(1);
        self.ports
            .excite(crate::ipc::Excite::new(crate::ipc::Excite::STOP, id));
    }

    /// The loop's version (active or last seen): the floor of the next version.
    fn loop_version(&mut self) -> u64 {
        self.ports
            .loop_status()
            .map_or(0, |s| s.active_version.max(s.last_seen_version))
    }

    fn reply_status(&mut self, request: u64) {
        let loop_active_version = self.ports.loop_status().map(|s| s.active_version);
        let body = reply::StatusReply {
            phase: self.phase,
            job: &self.state.job,
            last_version: self.state.last_version,
            last_frd: &self.state.last_frd,
            published: &self.state.published,
            loop_active_version,
            state_dir: &self.dir,
        };
        send(
            &mut self.ports,
            request,
            (DesignerReply::DONE, (0, 0)),
            &body,
        );
    }

    fn publish_status(&mut self) {
        if !self.ports.status.due() {
            return;
        }
        let mut st = Status::new(Status::DESIGNER);
        st.active_version = self.state.last_version;
        st.last_seen_version = self.state.last_version;
        let msg = match &self.work {
            Some((_, Work::Identify(j))) => {
                let (d, t) = j.progress();
                format!("identifying {:.0} %", 100.0 * d as f64 / t.max(1) as f64)
            }
            Some((_, Work::Verify(v))) => format!("{} (version {})", self.phase, v.version),
            None => format!("idle; last version {}", self.state.last_version),
        };
        st.set_message(&msg);
        self.ports.status.publish(st);
    }
}

/// Sends `body` as the reply to `request` (status, progress), serialised here and only here; a
/// body that has no JSON form is a failed reply saying so.
fn send<T: serde::Serialize>(
    ports: &mut Ports,
    request: u64,
    (st, progress): (u32, (u64, u64)),
    body: &T,
) {
    match serde_json::to_string(body) {
        Ok(text) => ports.reply(request, st, progress, &text),
        Err(e) => {
            let why = format!("the reply has no JSON form: {e}");
            tracing::error!("request {request}: {why}");
            let text = serde_json::json!({ "error": why }).to_string();
            ports.reply(request, DesignerReply::FAILED, (0, 0), &text);
        }
    }
}

/// Fraction of FRD entries with coherence above 0.9.
fn coherent_fraction(frd: &crate::frf::Frd) -> f64 {
    let mut n = 0usize;
    let mut good = 0usize;
    for k in 0..frd.len() {
        for i in 0..frd.ny() {
            for j in 0..frd.nu() {
                n += 1;
                good += usize::from(frd.coherence(k, i, j).unwrap_or(0.0) > 0.9);
            }
        }
    }
    good as f64 / n.max(1) as f64
}

impl Task for Designer {
    type Report = &'static str;
    type Error = DesignerError;

    fn start(&mut self) -> Result<(), DesignerError> {
        self.resume();
        Ok(())
    }

    /// Requests taken, the job in hand advanced, status published.
    fn step(&mut self, stopping: bool) -> Result<Flow, DesignerError> {
        if stopping {
            return Ok(Flow::Done);
        }
        while let Some((id, body)) = self.ports.request() {
            self.take(id, body);
        }
        self.advance();
        self.publish_status();
        let idle = self.work.is_none();
        std::thread::sleep(Duration::from_millis(if idle { 20 } else { 2 }));
        Ok(Flow::Continue)
    }

    /// An identification in hand gives its excitation back (a restarted designer starts it
    /// again).
    fn stop(&mut self) -> Result<(), DesignerError> {
        if matches!(self.work, Some((_, Work::Identify(_)))) {
            self.stop_excitation();
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<&'static str, DesignerError> {
        Ok("designer stopped")
    }
}

/// Starts the designer of a service's rig with its state in `state_dir` and serves until
/// SIGINT/SIGTERM.
pub fn run(svc: &Service, state_dir: &std::path::Path) -> Result<(), DesignerError> {
    let mut d = Designer::new(svc, state_dir)?;
    tracing::info!(
        "designer of rig '{}': state in {}",
        svc.cfg.rig,
        state_dir.display()
    );
    let plan = Plan {
        svc,
        rt: None,
        lockstep: false,
        side: None,
    };
    process::run(plan, &mut d).map(|_| ())
}
