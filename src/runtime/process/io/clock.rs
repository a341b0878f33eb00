//! io's own clock for a ticked backend: real time (absolute deadlines) or lockstep (the next
//! sample only once the command for the previous one arrived, or after a timeout). A backend
//! that owns the tick clocks io instead (`io::boxed`).

use crate::rt::clock::{WaitStrategy, poll_until, wait_until};
use crate::rt::now_ns;

/// A tick: when it happened and when it was due (the same for lockstep and backend ticks).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// CLOCK_MONOTONIC [ns] of the tick.
    pub at_ns: u64,
    /// Its deadline [ns].
    pub deadline_ns: u64,
}

/// io's tick source.
#[derive(Debug, Clone, Copy)]
pub enum TickSource {
    /// Absolute deadlines `t0 + k·period`.
    Realtime {
        /// First deadline [ns].
        t0: u64,
        /// Period [ns].
        period: u64,
        /// How to wait.
        wait: WaitStrategy,
    },
    /// Sample k + 1 once the command for k arrived (no wall clock).
    Lockstep {
        /// How long to wait for a command once the loop has answered once [ns].
        timeout_ns: u64,
        /// Whether a command has arrived yet (before: wait for ever).
        started: bool,
    },
}

impl TickSource {
    /// io's own clock for a ticked backend (a backend that owns the tick needs none).
    pub fn new(lockstep: bool, rate_hz: f64, wait: WaitStrategy, lockstep_timeout_ms: u64) -> Self {
        if lockstep {
            TickSource::Lockstep {
                timeout_ns: lockstep_timeout_ms.saturating_mul(1_000_000),
                started: false,
            }
        } else {
            TickSource::Realtime {
                t0: 0,
                period: (1e9 / rate_hz).round() as u64,
                wait,
            }
        }
    }

    /// Anchors a real-time schedule: the first tick is 2 ms from now. Call it when everything
    /// else is ready — a schedule anchored earlier starts behind and bursts to catch up.
    pub fn anchor(&mut self) {
        if let TickSource::Realtime { t0, .. } = self {
            *t0 = now_ns() + 2_000_000;
        }
    }

    /// Waits for tick `k`. `poll` receives commands and says whether the answer to sample
    /// k − 1 is in; `idle` runs every few ms of a lockstep wait (keep-alive work); `stopping`
    /// ends a lockstep wait (then `None`).
    pub fn wait(
        &mut self,
        k: u64,
        poll: &mut dyn FnMut() -> bool,
        idle: &mut dyn FnMut(),
        stopping: &dyn Fn() -> bool,
    ) -> Option<Tick> {
        match self {
            TickSource::Realtime { t0, period, wait } => {
                let deadline_ns = *t0 + k * *period;
                let at_ns = wait_until(deadline_ns, *wait, || {
                    poll();
                });
                Some(Tick { at_ns, deadline_ns })
            }
            TickSource::Lockstep {
                timeout_ns,
                started,
            } => {
                if k > 0 {
                    let timeout = if *started { *timeout_ns } else { u64::MAX };
                    let mut last_idle = now_ns();
                    let answered = poll_until(
                        || {
                            if now_ns() - last_idle > 5_000_000 {
                                idle();
                                last_idle = now_ns();
                            }
                            poll() || stopping()
                        },
                        timeout,
                        2000,
                        50,
                    );
                    if stopping() {
                        return None;
                    }
                    *started |= answered;
                }
                let at_ns = now_ns();
                Some(Tick {
                    at_ns,
                    deadline_ns: at_ns,
                })
            }
        }
    }
}
