//! The machine's own timing floor: a bare thread sleeping to absolute 10 kHz deadlines
//! (timer slack 1 ns), with no IPC — as SCHED_OTHER or SCHED_FIFO, optionally with a
//! SCHED_IDLE keeper on its core. What a rig's misses are compared against, in the same run
//! (`modalrt doctor`, `bench --bin bench-deadline`): on a shared VM every absolute figure swings
//! 10–100× with the host's load, the ratio to the floor does not.

use super::clock::{now_ns, sleep_until};
use super::latency::{Stage, Summary};
use super::setup::{pin_to, set_fifo, set_timer_slack, spawn_idle_keeper};
use serde::{Deserialize, Serialize};

/// Scheduling of the floor thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FloorSpec {
    /// SCHED_FIFO priority (0: SCHED_OTHER).
    pub priority: u8,
    /// Core to pin to.
    pub core: Option<usize>,
    /// Run a SCHED_IDLE keeper on that core.
    pub idle_keeper: bool,
}

/// What the floor thread measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FloorStats {
    /// The scheduling it ran with.
    pub spec: FloorSpec,
    /// Whether SCHED_FIFO was granted (false: it ran SCHED_OTHER).
    pub fifo_granted: bool,
    /// Wake-ups.
    pub wakeups: u64,
    /// Wake-ups later than 50 µs (half a 10 kHz period).
    pub late_50us: u64,
    /// Wake-ups later than a period (100 µs): a control loop on them would miss.
    pub late_period: u64,
    /// Longest run of consecutive wake-ups later than a period.
    pub longest_late_run: u64,
    /// Lateness percentiles [ns].
    pub lateness: Summary,
}

impl FloorStats {
    /// Fraction of wake-ups later than a period.
    pub fn miss_fraction(&self) -> f64 {
        self.late_period as f64 / self.wakeups.max(1) as f64
    }
}

/// Runs the floor thread for `seconds` at `rate_hz` (blocking).
pub fn measure(spec: FloorSpec, seconds: f64, rate_hz: f64) -> FloorStats {
    let period = (1e9 / rate_hz.clamp(1.0, 100_000.0)) as u64;
    let n = (seconds.clamp(0.01, 3600.0) * rate_hz) as u64;
    std::thread::scope(|s| {
        s.spawn(move || {
            let mut _keeper = None;
            if let Some(c) = spec.core
                && pin_to(c).is_ok()
                && spec.idle_keeper
            {
                _keeper = spawn_idle_keeper(c).ok();
            }
            set_timer_slack(1);
            let fifo_granted = spec.priority > 0 && set_fifo(spec.priority).is_ok();
            let mut stage = Stage::new("lateness");
            let (mut late50, mut late_p, mut run, mut longest) = (0u64, 0u64, 0u64, 0u64);
            let t0 = now_ns() + 1_000_000;
            for k in 0..n {
                let deadline = t0 + k * period;
                sleep_until(deadline);
                let late = now_ns().saturating_sub(deadline);
                stage.record(late.max(1));
                late50 += (late > 50_000) as u64;
                if late > period {
                    late_p += 1;
                    run += 1;
                    longest = longest.max(run);
                } else {
                    run = 0;
                }
            }
            FloorStats {
                spec,
                fifo_granted,
                wakeups: n,
                late_50us: late50,
                late_period: late_p,
                longest_late_run: longest,
                lateness: stage.summary(),
            }
        })
        .join()
        .expect("the floor thread does not panic")
    })
}
