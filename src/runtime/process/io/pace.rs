//! Lockstep backpressure from the logger. In lockstep nothing paces io but the loop's answer,
//! so a simulated second can take a few milliseconds; a logger the host does not schedule for
//! a moment falls more than its subscriber buffer ([`STREAM_BUFFER`]) behind, and iceoryx2's
//! safe overflow drops the oldest samples (the log then shows a gap: explicit, but a loss a
//! lockstep run has no reason for). So the logger says after every poll which sample it has
//! taken (`…/logged`), and io holds sample k while the logger is more than [`LOCKSTEP_LAG`]
//! behind: the run slows to the logger's pace instead.
//!
//! A logger silent for [`SILENT_NS`] is taken as gone (killed, or not started): io goes on
//! without it, and waits for it again from its next message (a restarted logger's first
//! message, before it has taken anything, releases io at once). In real time io never waits
//! for anyone; with the cRIO link the box owns the tick and is not held either.
//!
//! [`STREAM_BUFFER`]: crate::ipc::services::STREAM_BUFFER

use crate::ipc::services::LOCKSTEP_LAG;
use crate::ipc::{Endpoints, IpcError, Logged};
use crate::rt::clock::poll_until;
use crate::rt::now_ns;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;

/// A logger not heard from for this long is taken as gone [ns].
pub const SILENT_NS: u64 = 2_000_000_000;

/// The logger as io's lockstep sees it (pure: fed with its messages and the clock).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoggerPace {
    /// The first sample the logger has not taken, while it is heard from.
    next: Option<u64>,
    /// When it was last heard from [ns].
    heard_ns: u64,
}

impl LoggerPace {
    /// The logger's message `taken`, received at `now_ns` while io is about to publish sample
    /// `k`. [`Logged::NONE`] (nothing taken yet) counts as having everything before `k`.
    pub fn heard(&mut self, taken: u64, k: u64, now_ns: u64) {
        self.next = Some(if taken == Logged::NONE {
            k
        } else {
            taken.saturating_add(1)
        });
        self.heard_ns = now_ns;
    }

    /// Whether sample `k` may be published: no logger, or one less than the lag behind.
    pub fn may_publish(&self, k: u64) -> bool {
        self.next.is_none_or(|n| k.saturating_sub(n) < LOCKSTEP_LAG)
    }

    /// Forgets a logger silent for [`SILENT_NS`] at `now_ns`; whether it did so now.
    pub fn forget_if_silent(&mut self, now_ns: u64) -> bool {
        let silent = self.next.is_some() && now_ns.saturating_sub(self.heard_ns) >= SILENT_NS;
        if silent {
            self.next = None;
        }
        silent
    }
}

/// io's end of `…/logged`: the logger's messages and the hold they call for.
pub struct Pacer {
    sub: Subscriber<ipc::Service, Logged, ()>,
    pace: LoggerPace,
}

/// What a hold ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hold {
    /// No wait was needed.
    Free,
    /// io waited for the logger, which caught up.
    Waited,
    /// io waited [`SILENT_NS`] and goes on without the logger.
    GaveUp,
    /// Stopping.
    Stopping,
}

impl Pacer {
    /// Subscribes to `…/logged`.
    pub fn new(ep: &Endpoints) -> Result<Self, IpcError> {
        Ok(Pacer {
            sub: Endpoints::subscriber(&ep.logged()?, 16)?,
            pace: LoggerPace::default(),
        })
    }

    /// Takes every message that arrived (io is about to publish sample `k`).
    fn take(&mut self, k: u64) {
        while let Ok(Some(m)) = self.sub.receive() {
            self.pace.heard(m.taken, k, now_ns());
        }
    }

    /// Waits until sample `k` may be published; `idle` runs every few ms of a wait.
    pub fn hold(&mut self, k: u64, idle: &mut dyn FnMut(), stopping: &dyn Fn() -> bool) -> Hold {
        self.take(k);
        if self.pace.may_publish(k) {
            return Hold::Free;
        }
        let (mut gave_up, mut last_idle) = (false, now_ns());
        poll_until(
            || {
                if now_ns() - last_idle > 5_000_000 {
                    idle();
                    last_idle = now_ns();
                }
                self.take(k);
                gave_up = self.pace.forget_if_silent(now_ns());
                self.pace.may_publish(k) || stopping()
            },
            u64::MAX,
            2000,
            50,
        );
        match (stopping(), gave_up) {
            (true, _) => Hold::Stopping,
            (false, true) => Hold::GaveUp,
            (false, false) => Hold::Waited,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn io_holds_exactly_at_the_lag_and_a_fresh_logger_releases_it() {
        let mut p = LoggerPace::default();
        assert!(p.may_publish(1_000_000), "no logger heard: never held");
        p.heard(99, 5000, 0); // has taken 0 … 99
        assert!(p.may_publish(100 + LOCKSTEP_LAG - 1));
        assert!(!p.may_publish(100 + LOCKSTEP_LAG));
        // a restarted logger that has taken nothing yet has everything before k
        p.heard(Logged::NONE, 20_000, 1);
        assert!(p.may_publish(20_000 + LOCKSTEP_LAG - 1));
        assert!(!p.may_publish(20_000 + LOCKSTEP_LAG));
    }

    #[test]
    fn a_silent_logger_is_forgotten_after_the_silence_and_heard_again() {
        let mut p = LoggerPace::default();
        assert!(!p.forget_if_silent(u64::MAX), "nothing to forget");
        p.heard(10, 11, 1_000);
        assert!(!p.forget_if_silent(1_000 + SILENT_NS - 1));
        assert!(!p.may_publish(11 + LOCKSTEP_LAG));
        assert!(p.forget_if_silent(1_000 + SILENT_NS));
        assert!(p.may_publish(u64::MAX), "gone: io goes on");
        assert!(!p.forget_if_silent(u64::MAX), "forgotten once");
        p.heard(40_000, 40_001, 5 * SILENT_NS);
        assert!(
            !p.may_publish(40_001 + LOCKSTEP_LAG),
            "held again once heard"
        );
    }
}
