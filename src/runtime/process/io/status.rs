//! io's status thread (SCHED_OTHER): drains the latency probe, publishes status at
//! `status_hz`, reports watchdog trips and releases (the RT thread never prints), and writes
//! the latency files on exit.

use crate::ipc::payload::StageStats;
use crate::ipc::{LinkCounters, Status};
use crate::rt::budget;
use crate::rt::latency::Collector;
use crate::runtime::shared::service::write_latency;
use crate::runtime::shared::status::StatusPublisher;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Stage names of io on its own clock, in probe order.
pub const STAGES: [&str; 4] = ["tick_jitter", "e2e", "cmd_transport", "io_compute"];
/// Stage names of io when the box owns the tick: the link's legs around the loop's e2e.
pub const LINK_STAGES: [&str; 4] = ["box_to_io", "e2e", "io_to_box", "box_reply"];

/// The counters of a hardware link, as the RT thread leaves them for status.
#[derive(Debug, Default)]
pub struct LiveLink {
    fields: [AtomicU64; LinkCounters::FIELDS],
}

impl LiveLink {
    /// Stores `c` (relaxed).
    pub fn store(&self, c: &LinkCounters) {
        for (a, x) in self.fields.iter().zip(c.to_array()) {
            a.store(x, Ordering::Relaxed);
        }
    }

    /// What was stored last.
    pub fn load(&self) -> LinkCounters {
        LinkCounters::from_array(std::array::from_fn(|i| {
            self.fields[i].load(Ordering::Relaxed)
        }))
    }
}

/// Counters the RT thread shares with the status thread (relaxed atomics only).
#[derive(Debug, Default)]
pub struct Live {
    /// Samples published.
    pub cycles: AtomicU64,
    /// Ticks without the answering command.
    pub misses: AtomicU64,
    /// Last sample seq published.
    pub last_seq: AtomicU64,
    /// Watchdog tripped now.
    pub watchdog: AtomicBool,
    /// Watchdog trips so far.
    pub trips: AtomicU64,
    /// Parameter version of the command applied last.
    pub applied_version: AtomicU64,
    /// Commands that came too late or answered another sample.
    pub late: AtomicU64,
    /// Lockstep samples held until the logger caught up.
    pub logger_holds: AtomicU64,
    /// Times a silent logger was given up on (lockstep).
    pub logger_lost: AtomicU64,
    /// The hardware link's counters (all zero without one).
    pub link: LiveLink,
}

/// What the status thread needs.
pub struct StatusTask {
    /// Rig name.
    pub rig: String,
    /// Status rate [Hz].
    pub hz: f64,
    /// Lockstep flag for the status.
    pub lockstep: bool,
    /// Stage names, in probe order.
    pub stages: [&'static str; 4],
    /// Shared counters.
    pub live: Arc<Live>,
    /// Latency histograms.
    pub collector: Collector,
    /// The round trip's budget ([`crate::rt::budget`]).
    pub budget: Collector<{ budget::N }>,
    /// Where to write them on exit.
    pub latency_dir: Option<PathBuf>,
}

impl StatusTask {
    /// Runs until the RT thread is done, then writes the latency files.
    pub fn run(mut self, done: &AtomicBool) {
        let mut publisher = match StatusPublisher::new(&self.rig, "modalrt-io-status", self.hz) {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::warn!("no status publisher: {e}");
                None
            }
        };
        let (mut watchdog, mut sessions, mut lost) = (false, 0, 0);
        loop {
            let done = done.load(Ordering::Relaxed);
            self.collector.drain();
            self.budget.drain();
            let now_on = self.live.watchdog.load(Ordering::Relaxed);
            if now_on != watchdog {
                watchdog = now_on;
                let seq = self.live.last_seq.load(Ordering::Relaxed);
                if watchdog {
                    tracing::warn!(
                        "watchdog: commands missing at sample {seq}; ramping actuators to zero"
                    );
                } else {
                    tracing::info!("commands resumed at sample {seq}; watchdog released");
                }
                if let Some(p) = publisher.as_mut() {
                    p.hurry();
                }
            }
            let now_lost = self.live.logger_lost.load(Ordering::Relaxed);
            if now_lost != lost {
                lost = now_lost;
                tracing::warn!(
                    "the logger has been silent for {} s: lockstep goes on without it \
                     (its log will show the gap)",
                    super::pace::SILENT_NS / 1_000_000_000
                );
            }
            let now_sessions = self.live.link.load().sessions;
            if now_sessions != sessions {
                sessions = now_sessions;
                if let Some(p) = publisher.as_mut() {
                    p.hurry(); // the logger records a reconnect as an event
                }
            }
            if let Some(p) = publisher.as_mut()
                && (p.due() || done)
            {
                p.publish(self.status());
            }
            if done {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let set = &mut self.collector.set;
        set.cycles = self.live.cycles.load(Ordering::Relaxed);
        set.misses = self.live.misses.load(Ordering::Relaxed);
        set.watchdog_trips = self.live.trips.load(Ordering::Relaxed);
        write_latency(&mut self.collector, self.latency_dir.as_deref());
        let b = &mut self.budget.set;
        b.cycles = b.stages[budget::ROUND_TRIP].count();
        if b.cycles > 0 {
            // none when the box owns the tick: the link has its own stages
            write_latency(&mut self.budget, self.latency_dir.as_deref());
        }
    }

    fn status(&self) -> Status {
        let l = &self.live;
        let mut st = Status::new(Status::IO);
        st.cycles = l.cycles.load(Ordering::Relaxed);
        st.misses = l.misses.load(Ordering::Relaxed);
        st.last_seq = l.last_seq.load(Ordering::Relaxed);
        st.active_version = l.applied_version.load(Ordering::Relaxed);
        st.restarts = l.trips.load(Ordering::Relaxed);
        let watchdog = l.watchdog.load(Ordering::Relaxed);
        st.flags = if watchdog { Status::WATCHDOG } else { 0 }
            | if self.lockstep { Status::LOCKSTEP } else { 0 };
        st.link = l.link.load();
        st.set_stage_names(&self.stages);
        for (i, s) in self.collector.set.stages.iter().enumerate().take(4) {
            st.stages[i] = StageStats::from(&s.summary());
        }
        if watchdog {
            st.set_message("watchdog: commands missing, actuators ramped to zero");
        }
        st
    }
}
