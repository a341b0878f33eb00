//! The supervisor (`modalrt up`): spawns the processes of a rig, watches them, restarts them
//! by their [`RestartPolicy`](crate::rig::RestartPolicy) with a back-off and a limit, and stops
//! them — on the end of the run, a signal, an error or the exit of a process whose policy is
//! `stop` (io: it owns the clock). Every child is reaped on every path, [`Drop`] included, and
//! each child dies with the supervisor's process (`PR_SET_PDEATHSIG`). Restarts are logged,
//! counted on `…/status` (source [`Status::SUPERVISOR`]) and thereby recorded in the log.

pub mod child;
pub mod lock;
pub mod policy;
pub mod rig;
pub mod verdict;

use crate::ipc::Status;
use crate::runtime::shared::status::StatusPublisher;
use child::{ChildSpec, describe, reap_by, terminate};
use policy::{Decision, RestartTracker};
use std::process::Child;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why a supervised run failed.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// A binary could not be found or started.
    #[error("cannot start {name}: {message}")]
    Spawn {
        /// The process.
        name: &'static str,
        /// Why.
        message: String,
    },
    /// A process under `stop` failed, or one ran out of restarts.
    #[error("{0}")]
    Stopped(String),
    /// The rig could not be prepared (configuration, parameter set, directories).
    #[error("{0}")]
    Setup(String),
    /// Waiting for a child failed.
    #[error("waiting for a child: {0}")]
    Wait(#[from] std::io::Error),
}

/// How a supervised run ended (when it did not fail).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunEnd {
    /// The process the run waits for (io) finished successfully.
    Finished,
    /// SIGINT/SIGTERM.
    Signalled,
}

struct Managed {
    spec: ChildSpec,
    tracker: RestartTracker,
    child: Option<Child>,
    restart_at: Option<Instant>,
}

/// The processes of one rig.
pub struct Supervisor {
    children: Vec<Managed>,
    stop: Arc<AtomicBool>,
    status: Option<StatusPublisher>,
    restarts: u64,
    message: String,
    /// Optional processes given up on, with why.
    gave_up: Vec<String>,
}

impl Supervisor {
    /// A supervisor for rig `rig` that stops when `stop` is set; status at `status_hz`.
    pub fn new(rig: &str, status_hz: f64, stop: Arc<AtomicBool>) -> Self {
        let status = StatusPublisher::new(rig, "modalrt-up", status_hz)
            .map_err(|e| tracing::warn!("no supervisor status: {e}"))
            .ok();
        Supervisor {
            children: Vec::new(),
            stop,
            status,
            restarts: 0,
            message: String::new(),
            gave_up: Vec::new(),
        }
    }

    /// Process restarts so far.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// The optional processes given up on so far, each with why.
    pub fn given_up(&self) -> &[String] {
        &self.gave_up
    }

    /// Starts a process now; it is stopped in the reverse order of starting.
    pub fn start(
        &mut self,
        spec: ChildSpec,
        tracker: RestartTracker,
    ) -> Result<u32, SupervisorError> {
        let child = spec.spawn().map_err(|e| SupervisorError::Spawn {
            name: spec.name,
            message: e.to_string(),
        })?;
        let pid = child.id();
        tracing::debug!("started {} (pid {pid})", spec.name);
        self.children.push(Managed {
            spec,
            tracker,
            child: Some(child),
            restart_at: None,
        });
        Ok(pid)
    }

    /// The pid of a running process.
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.children
            .iter()
            .find(|m| m.spec.name == name)
            .and_then(|m| m.child.as_ref().map(Child::id))
    }

    /// Whether SIGINT/SIGTERM arrived.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Supervises until `main` (a started process's name) exits, a signal, or a failure.
    pub fn run(&mut self, main: &str) -> Result<RunEnd, SupervisorError> {
        loop {
            if self.stopping() {
                return Ok(RunEnd::Signalled);
            }
            for i in 0..self.children.len() {
                if let Some(end) = self.check(i, main)? {
                    return Ok(end);
                }
            }
            self.publish_status();
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// One child: reap it if it exited and decide; restart it when its back-off is over.
    fn check(&mut self, i: usize, main: &str) -> Result<Option<RunEnd>, SupervisorError> {
        let m = &mut self.children[i];
        if let Some(at) = m.restart_at
            && Instant::now() >= at
        {
            m.restart_at = None;
            let child = m.spec.spawn().map_err(|e| SupervisorError::Spawn {
                name: m.spec.name,
                message: e.to_string(),
            })?;
            self.message = format!(
                "restarted {} (pid {}), restart {} of {}",
                m.spec.name,
                child.id(),
                m.tracker.restarts(),
                m.tracker.max_restarts()
            );
            tracing::warn!("{}", self.message);
            m.child = Some(child);
            self.restarts += 1;
            self.hurry_status();
            return Ok(None);
        }
        let Some(c) = m.child.as_mut() else {
            return Ok(None);
        };
        let Some(status) = c.try_wait()? else {
            return Ok(None);
        };
        m.child = None;
        if m.spec.name == main && status.success() {
            return Ok(Some(RunEnd::Finished));
        }
        if self.stop.load(Ordering::Relaxed) {
            // Ctrl-C reaches the whole process group: a child that stopped on it is no crash
            return Ok(Some(RunEnd::Signalled));
        }
        let how = describe(&status);
        match m.tracker.on_exit(m.spec.name, &how) {
            Decision::Restart { after, count } => {
                tracing::warn!(
                    "{} exited ({how}); restart {count} of {} in {} ms",
                    m.spec.name,
                    m.tracker.max_restarts(),
                    after.as_millis()
                );
                m.restart_at = Some(Instant::now() + after);
                Ok(None)
            }
            Decision::StopRig(why) => Err(SupervisorError::Stopped(why)),
            Decision::GiveUp(why) => {
                tracing::error!("gave up on {why}");
                self.message = format!("gave up on {why}");
                self.gave_up.push(why);
                self.hurry_status();
                Ok(None)
            }
        }
    }

    fn hurry_status(&mut self) {
        if let Some(s) = self.status.as_mut() {
            s.hurry();
        }
        self.publish_status();
    }

    fn publish_status(&mut self) {
        let Some(s) = self.status.as_mut() else {
            return;
        };
        if !s.due() {
            return;
        }
        let mut st = Status::new(Status::SUPERVISOR);
        st.restarts = self.restarts;
        st.cycles = self.children.iter().filter(|m| m.child.is_some()).count() as u64;
        match self.gave_up.first() {
            // the account of what the rig runs without stays on status
            Some(why) => {
                st.flags |= Status::GAVE_UP;
                st.set_message(&format!("gave up on {why}"));
            }
            None => st.set_message(&self.message),
        }
        s.publish(st);
    }

    /// Stops every process, last started first: SIGTERM, then SIGKILL after its grace; each
    /// is reaped. Returns the rig's processes that did not exit successfully (an optional one
    /// that did not is a warning).
    pub fn shutdown(&mut self) -> Vec<String> {
        let mut failed = Vec::new();
        for m in self.children.iter_mut().rev() {
            m.restart_at = None;
            if let Some(mut c) = m.child.take() {
                terminate(&c);
                let why = match reap_by(&mut c, Instant::now() + m.spec.grace) {
                    Ok(s) if s.success() => continue,
                    Ok(s) => format!("{} ({})", m.spec.name, describe(&s)),
                    Err(e) => format!("{} ({e})", m.spec.name),
                };
                if m.tracker.is_optional() {
                    // the rig's run does not depend on it (the designer, the bridge)
                    tracing::warn!("{why} did not stop cleanly; the rig's run is not affected");
                } else {
                    failed.push(why);
                }
            }
        }
        failed
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}
