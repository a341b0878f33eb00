//! The loop's manager thread (SCHED_OTHER, ros2_control's *controller manager*): receives
//! parameter sets on `…/params` and excitation requests on `…/excite`, validates and prepares
//! them off the hot path, hands them to
//! the cycle thread through a wait-free ring (the swap happens at a cycle boundary), records
//! each activation in the active-set file, and publishes status.

use crate::control::Prepared;
use crate::control::params::ParamSet;
use crate::ipc::payload::StageStats;
use crate::ipc::{ParamsMsg, Status};
use crate::rig::RigConfig;
use crate::rt::latency::Collector;
use crate::runtime::shared::service::write_latency;
use crate::runtime::shared::status::StatusPublisher;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Stage names of the loop, in probe order.
pub const STAGES: [&str; 2] = ["sample_transport", "compute"];

/// Counters the cycle thread shares with the manager.
#[derive(Debug, Default)]
pub struct Live {
    /// Commands published.
    pub cycles: AtomicU64,
    /// Last sample seq answered.
    pub last_seq: AtomicU64,
    /// Active parameter version.
    pub active_version: AtomicU64,
    /// Samples skipped (gaps in seq).
    pub gaps: AtomicU64,
    /// Non-finite values the kernel caught (never sent to an actuator).
    pub nonfinite: AtomicU64,
    /// Channels the kernel switched off for a non-finite output (bit i: channel i).
    pub disabled: AtomicU64,
}

/// Everything the manager owns.
pub struct Manager {
    /// Excitation requests and their lease.
    pub excite: super::excite::Keeper,
    /// Rig.
    pub cfg: RigConfig,
    /// Hand-over ring to the cycle thread.
    pub to_cycle: rtrb::Producer<Prepared>,
    /// Activations reported back by the cycle thread: (version, seq).
    pub activated: rtrb::Consumer<(u64, u64)>,
    /// Latency collector.
    pub collector: Collector,
    /// Shared counters.
    pub live: Arc<Live>,
    /// Version of the set running at start (the floor for new ones; 0: open loop).
    pub start_version: u64,
    /// Where to write latency files on exit.
    pub latency_dir: Option<PathBuf>,
    /// Where each activated set is written (the supervisor restarts the loop with it).
    pub active_file: Option<PathBuf>,
    /// Lockstep flag for status.
    pub lockstep: bool,
}

/// The verdicts so far, for status.
#[derive(Debug, Default)]
struct Verdicts {
    accepted: u64,
    last_seen: u64,
    rejected: u64,
    message: String,
    nonfinite: u64,
}

impl Manager {
    /// Runs until the cycle thread is `done`.
    pub fn run(mut self, done: &AtomicBool) {
        if let Some(d) = &self.latency_dir {
            self.collector.log_intervals(d);
        }
        let ep = crate::ipc::Endpoints::new(&self.cfg.rig, "modalrt-loop-manager");
        let params_sub = ep.as_ref().map_err(|e| e.to_string()).and_then(|ep| {
            ep.params()
                .and_then(|f| crate::ipc::Endpoints::subscriber(&f, 4))
                .map_err(|e| e.to_string())
        });
        if let Err(e) = &params_sub {
            tracing::warn!("no parameter subscriber ({e}); sets cannot be changed at run time");
        }
        let excite_sub = ep.as_ref().map_err(|e| e.to_string()).and_then(|ep| {
            ep.excite()
                .and_then(|f| crate::ipc::Endpoints::subscriber(&f, 16))
                .map_err(|e| e.to_string())
        });
        if let Err(e) = &excite_sub {
            tracing::warn!("no excitation subscriber ({e}); no identification through the loop");
        }
        let mut status =
            StatusPublisher::new(&self.cfg.rig, "modalrt-loop-status", self.cfg.status_hz)
                .map_err(|e| tracing::warn!("no status publisher: {e}"))
                .ok();
        let start_version = self.start_version;
        let mut v = Verdicts {
            accepted: start_version,
            last_seen: start_version,
            ..Default::default()
        };
        let mut waiting: Vec<ParamSet> = Vec::new();
        let mut pending: Option<Prepared> = None;
        loop {
            let done = done.load(Ordering::Relaxed);
            if let Ok(sub) = &params_sub {
                while let Ok(Some(msg)) = sub.receive() {
                    if let Some((set, prep)) = self.consider(&msg, &mut v) {
                        waiting.push(set);
                        pending = Some(prep);
                    }
                    if let Some(s) = status.as_mut() {
                        s.hurry();
                    }
                }
            }
            if let Some(p) = pending.take()
                && let Err(rtrb::PushError::Full(p)) = self.to_cycle.push(p)
            {
                pending = Some(p);
            }
            while let Ok((version, at)) = self.activated.pop() {
                v.message = format!("parameter set version {version} active from sample {at}");
                tracing::info!("{}", v.message);
                self.record_active(version, &mut waiting);
                if let Some(s) = status.as_mut() {
                    s.hurry();
                }
            }
            if let Ok(sub) = &excite_sub {
                self.excite.poll(sub, &self.live.last_seq);
            }
            if self.report_nonfinite(&mut v)
                && let Some(s) = status.as_mut()
            {
                s.hurry();
            }
            self.collector.drain();
            if let Some(s) = status.as_mut()
                && (s.due() || done)
            {
                s.publish(self.status(&v));
            }
            if done {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        self.collector.set.cycles = self.live.cycles.load(Ordering::Relaxed);
        write_latency(&mut self.collector, self.latency_dir.as_deref());
    }

    /// Validates and prepares one received set; the verdict goes into `v`.
    fn consider(&self, msg: &ParamsMsg, v: &mut Verdicts) -> Option<(ParamSet, Prepared)> {
        let mut p = msg.to_params();
        // the names and report of the set as published, for the active file (the loop runs
        // the message's fields; the text never changes what it runs)
        if let Some(t) = msg
            .text()
            .and_then(|t| ParamSet::from_toml_str(t, "params").ok())
            .filter(|t| t.version == p.version)
        {
            (p.actuators, p.sensors, p.report) = (t.actuators, t.sensors, t.report);
        }
        // a version no set may carry (refused below) does not move `next` out of range
        if p.version <= crate::control::params::MAX_VERSION {
            v.last_seen = v.last_seen.max(p.version);
        }
        let ch = self.cfg.channels();
        match Prepared::from_params(
            &p,
            ch.actuators,
            ch.sensors,
            self.cfg.rate_hz,
            &self.cfg.control.limits,
            Some(v.accepted),
            msg.activate_at_seq,
        ) {
            Ok(prep) => {
                v.accepted = p.version;
                v.rejected = 0;
                v.message = format!("accepted parameter set version {}", p.version);
                if msg.activate_at_seq > 0 {
                    v.message += &format!(", activates at sample {}", msg.activate_at_seq);
                }
                tracing::info!("{}", v.message);
                Some((p, prep))
            }
            Err(e) => {
                v.rejected = p.version;
                v.message = format!("rejected parameter set version {}: {e}", p.version);
                tracing::warn!(
                    "{}; keeping version {}",
                    v.message,
                    self.live.active_version.load(Ordering::Relaxed)
                );
                None
            }
        }
    }

    /// Writes the set that became active (so a restarted loop resumes with it).
    fn record_active(&self, version: u64, waiting: &mut Vec<ParamSet>) {
        let Some(i) = waiting.iter().position(|p| p.version == version) else {
            return;
        };
        let set = waiting.remove(i);
        waiting.retain(|p| p.version > version);
        if let Some(f) = &self.active_file {
            super::keep_active(&set, f);
        }
    }

    /// Reports (log and status message) what the kernel's last guard caught since last time.
    fn report_nonfinite(&self, v: &mut Verdicts) -> bool {
        let n = self.live.nonfinite.load(Ordering::Relaxed);
        if n == v.nonfinite {
            return false;
        }
        v.nonfinite = n;
        let mask = self.live.disabled.load(Ordering::Relaxed);
        let off: Vec<usize> = (0..64)
            .filter(|i| mask & (1 << i) != 0)
            .map(|i| i + 1)
            .collect();
        v.message = format!(
            "{n} non-finite values caught, never sent to an actuator; modal channels {off:?} off until the next set"
        );
        tracing::error!("{}", v.message);
        true
    }

    fn status(&self, v: &Verdicts) -> Status {
        let mut st = Status::new(Status::LOOP);
        st.cycles = self.live.cycles.load(Ordering::Relaxed);
        st.last_seq = self.live.last_seq.load(Ordering::Relaxed);
        st.active_version = self.live.active_version.load(Ordering::Relaxed);
        st.last_seen_version = v.last_seen;
        st.rejected_version = v.rejected;
        st.gaps = self.live.gaps.load(Ordering::Relaxed);
        st.flags = if self.lockstep { Status::LOCKSTEP } else { 0 };
        st.set_stage_names(&STAGES);
        for (i, s) in self.collector.set.stages.iter().enumerate() {
            st.stages[i] = StageStats::from(&s.summary());
        }
        st.set_message(&v.message);
        st
    }
}
