//! The restart decision for one supervised process, as a pure state machine: a process under
//! `restart` comes back after a back-off that doubles with each restart (up to a maximum),
//! until its restart limit; a process under `stop` — or one past its limit — stops the rig,
//! unless the process is *optional* to the rig (the designer: the loop never depends on it),
//! which is then given up on while the rig runs on.

use crate::rig::RestartPolicy;
use std::time::Duration;

/// What to do about a process that exited.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    /// Start it again after `after`; this is restart number `count`.
    Restart {
        /// Back-off.
        after: Duration,
        /// Restarts of this process so far, this one included.
        count: u32,
    },
    /// Stop the rig, for this reason.
    StopRig(String),
    /// Leave this optional process stopped, for this reason; the rig runs on.
    GiveUp(String),
}

/// Restart bookkeeping of one process.
#[derive(Debug, Clone)]
pub struct RestartTracker {
    policy: RestartPolicy,
    max_restarts: u32,
    backoff: Duration,
    max_backoff: Duration,
    restarts: u32,
    optional: bool,
}

impl RestartTracker {
    /// A tracker with the rig's `[supervise]` settings for one process.
    pub fn new(
        policy: RestartPolicy,
        max_restarts: u32,
        backoff: Duration,
        max_backoff: Duration,
    ) -> Self {
        RestartTracker {
            policy,
            max_restarts,
            backoff,
            max_backoff: max_backoff.max(backoff),
            restarts: 0,
            optional: false,
        }
    }

    /// The process is optional to the rig: its end is never the rig's.
    pub fn optional(mut self) -> Self {
        self.optional = true;
        self
    }

    /// Whether the process is optional to the rig.
    pub fn is_optional(&self) -> bool {
        self.optional
    }

    /// `name` exited with `how` (e.g. "signal 9") while the rig was running.
    pub fn on_exit(&mut self, name: &str, how: &str) -> Decision {
        match self.decide(name, how) {
            Decision::StopRig(why) if self.optional => {
                Decision::GiveUp(format!("{why}; the rig runs on without it"))
            }
            d => d,
        }
    }

    fn decide(&mut self, name: &str, how: &str) -> Decision {
        match self.policy {
            RestartPolicy::Stop => {
                Decision::StopRig(format!("{name} exited ({how}); its policy is stop"))
            }
            RestartPolicy::Restart if self.restarts >= self.max_restarts => {
                Decision::StopRig(format!(
                    "{name} exited ({how}) after {} restarts: restart limit reached",
                    self.restarts
                ))
            }
            RestartPolicy::Restart => {
                let doubling = 1u32 << self.restarts.min(16);
                self.restarts += 1;
                Decision::Restart {
                    after: self.backoff.saturating_mul(doubling).min(self.max_backoff),
                    count: self.restarts,
                }
            }
        }
    }

    /// Restarts so far.
    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    /// The restart limit.
    pub fn max_restarts(&self) -> u32 {
        self.max_restarts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn restarts_back_off_doubling_up_to_the_limit() {
        let ms = Duration::from_millis;
        let mut t = RestartTracker::new(RestartPolicy::Restart, 4, ms(100), ms(300));
        let after: Vec<Duration> = (0..4)
            .map(|_| match t.on_exit("modalrt-loop", "signal 9") {
                Decision::Restart { after, .. } => after,
                d => panic!("{d:?}"),
            })
            .collect();
        assert_eq!(after, vec![ms(100), ms(200), ms(300), ms(300)]);
        assert_eq!(t.restarts(), 4);
        match t.on_exit("modalrt-loop", "signal 9") {
            Decision::StopRig(why) => assert!(why.contains("restart limit"), "{why}"),
            d => panic!("{d:?}"),
        }
    }

    #[test]
    fn a_stop_policy_stops_the_rig_at_once() {
        let mut t = RestartTracker::new(RestartPolicy::Stop, 5, Duration::ZERO, Duration::ZERO);
        assert_eq!(
            t.on_exit("modalrt-io", "exit status: 1"),
            Decision::StopRig("modalrt-io exited (exit status: 1); its policy is stop".into())
        );
        let mut none =
            RestartTracker::new(RestartPolicy::Restart, 0, Duration::ZERO, Duration::ZERO);
        assert!(matches!(none.on_exit("x", "y"), Decision::StopRig(_)));
    }

    #[test]
    fn an_optional_process_past_its_limit_is_given_up_on_never_the_rig() {
        let ms = Duration::from_millis;
        let mut t = RestartTracker::new(RestartPolicy::Restart, 2, ms(1), ms(1)).optional();
        assert!(matches!(
            t.on_exit("modalrt-designer", "exit status: 1"),
            Decision::Restart { .. }
        ));
        assert!(matches!(
            t.on_exit("modalrt-designer", "exit status: 1"),
            Decision::Restart { .. }
        ));
        match t.on_exit("modalrt-designer", "exit status: 1") {
            Decision::GiveUp(why) => assert!(
                why.contains("restart limit reached; the rig runs on without it"),
                "{why}"
            ),
            d => panic!("{d:?}"),
        }
        let mut stop = RestartTracker::new(RestartPolicy::Stop, 5, ms(1), ms(1)).optional();
        assert!(matches!(
            stop.on_exit("modalrt-designer", "x"),
            Decision::GiveUp(_)
        ));
    }
}
