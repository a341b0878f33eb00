//! The loop's manager thread: parameter sets in (validate, prepare, hand over), status out.

use modalrt::control::Prepared;
use modalrt::ipc::payload::StageStats;
use modalrt::ipc::{Endpoints, Status};
use modalrt::rig::RigConfig;
use modalrt::rt::latency::Collector;
use modalrt::rt::now_ns;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Stage names of the loop, in probe order.
pub const STAGES: [&str; 2] = ["sample_transport", "compute"];

/// Counters the cycle thread shares with the manager.
#[derive(Default)]
pub struct Live {
    /// Commands published.
    pub cycles: AtomicU64,
    /// Last sample seq answered.
    pub last_seq: AtomicU64,
    /// Active parameter version.
    pub active_version: AtomicU64,
    /// Samples skipped (gaps in seq).
    pub gaps: AtomicU64,
    /// Set by the cycle thread on exit.
    pub done: AtomicBool,
}

/// Everything the manager owns.
pub struct Manager {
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
    /// Highest version accepted so far (the start set included).
    pub accepted: u64,
    /// Where to write latency files on exit.
    pub latency_dir: Option<PathBuf>,
    /// Rig dimensions.
    pub n_actuators: usize,
    /// Rig dimensions.
    pub n_sensors: usize,
    /// Lockstep flag for status.
    pub lockstep: bool,
}

impl Manager {
    /// Runs until the cycle thread is done.
    pub fn run(mut self) {
        let ep = match Endpoints::new(&self.cfg.rig, "modalrt-loop-manager") {
            Ok(e) => e,
            Err(e) => {
                eprintln!("modalrt-loop: manager: {e}");
                return;
            }
        };
        let params_sub = ep.params().and_then(|f| Endpoints::subscriber(&f, 4));
        let status_pub = ep.status().and_then(|f| Endpoints::publisher(&f));
        if let Err(e) = &params_sub {
            eprintln!(
                "modalrt-loop: warning: no parameter subscriber ({e}); sets cannot be changed at run time"
            );
        }
        let period_ns = (1e9 / self.cfg.status_hz) as u64;
        let mut next_status = now_ns();
        let mut last_seen = self.accepted;
        let mut rejected = 0u64;
        let mut message = String::new();
        let mut pending: Option<Prepared> = None;
        let mut seq = 0u64;
        loop {
            let done = self.live.done.load(Ordering::Relaxed);
            if let Ok(sub) = &params_sub {
                while let Ok(Some(msg)) = sub.receive() {
                    let p = msg.to_params();
                    last_seen = last_seen.max(p.version);
                    match Prepared::from_params(
                        &p,
                        self.n_actuators,
                        self.n_sensors,
                        self.cfg.rate_hz,
                        &self.cfg.control.limits,
                        Some(self.accepted),
                        msg.activate_at_seq,
                    ) {
                        Ok(prep) => {
                            self.accepted = p.version;
                            rejected = 0;
                            next_status = 0;
                            message = format!(
                                "accepted parameter set version {}{}",
                                p.version,
                                if msg.activate_at_seq > 0 {
                                    format!(", activates at sample {}", msg.activate_at_seq)
                                } else {
                                    String::new()
                                }
                            );
                            eprintln!("modalrt-loop: {message}");
                            pending = Some(prep);
                        }
                        Err(e) => {
                            rejected = p.version;
                            message = format!("rejected parameter set version {}: {e}", p.version);
                            eprintln!(
                                "modalrt-loop: {message}; keeping version {}",
                                self.live.active_version.load(Ordering::Relaxed)
                            );
                            next_status = 0;
                        }
                    }
                }
            }
            if let Some(p) = pending.take()
                && let Err(rtrb::PushError::Full(p)) = self.to_cycle.push(p)
            {
                pending = Some(p);
            }
            while let Ok((v, at)) = self.activated.pop() {
                message = format!("parameter set version {v} active from sample {at}");
                eprintln!("modalrt-loop: {message}");
                next_status = 0;
            }
            self.collector.drain();
            if now_ns() >= next_status || done {
                next_status = now_ns() + period_ns;
                if let Ok(p) = &status_pub {
                    let mut st = Status::new(Status::LOOP);
                    st.seq = seq;
                    st.t_ns = now_ns();
                    st.cycles = self.live.cycles.load(Ordering::Relaxed);
                    st.last_seq = self.live.last_seq.load(Ordering::Relaxed);
                    st.active_version = self.live.active_version.load(Ordering::Relaxed);
                    st.last_seen_version = last_seen;
                    st.rejected_version = rejected;
                    st.gaps = self.live.gaps.load(Ordering::Relaxed);
                    st.flags = if self.lockstep { Status::LOCKSTEP } else { 0 };
                    st.set_stage_names(&STAGES);
                    for (i, s) in self.collector.set.stages.iter().enumerate() {
                        st.stages[i] = StageStats::from(&s.summary());
                    }
                    st.set_message(&message);
                    let _ = p.send_copy(st);
                    seq += 1;
                }
            }
            if done {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        self.collector.set.cycles = self.live.cycles.load(Ordering::Relaxed);
        if let Some(d) = &self.latency_dir
            && let Err(e) = self.collector.set.write(d)
        {
            eprintln!(
                "modalrt-loop: cannot write latency files to {}: {e}",
                d.display()
            );
        }
    }
}
