//! What io applies at each tick: the command answering the previous sample, or — when it is
//! missing — the held (or zeroed, `miss_policy`) output scaled by the [`Watchdog`] ramp.
//! Pure: no clock and no I/O.

use crate::ipc::{Command, MAX_CHANNELS, Sample};
use crate::rig::MissPolicy;
use crate::runtime::shared::watchdog::{Watchdog, WatchdogEvent};

/// The actuator outputs and their safety logic.
#[derive(Debug, Clone)]
pub struct Outputs {
    na: usize,
    u: [f64; MAX_CHANNELS],
    hold: [f64; MAX_CHANNELS],
    policy: MissPolicy,
    watchdog: Watchdog,
    applied_version: u64,
    started: bool,
}

impl Outputs {
    /// `na` actuators, all at zero; misses count only after the first command.
    pub fn new(na: usize, policy: MissPolicy, watchdog: Watchdog) -> Self {
        Outputs {
            na: na.min(MAX_CHANNELS),
            u: [0.0; MAX_CHANNELS],
            hold: [0.0; MAX_CHANNELS],
            policy,
            watchdog,
            applied_version: 0,
            started: false,
        }
    }

    /// One tick: `answer` is the command for the previous sample, if it arrived. Returns the
    /// sample's flags ([`Sample::MISS`], [`Sample::WATCHDOG`]) and what the watchdog did.
    #[inline]
    pub fn tick(&mut self, answer: Option<&Command>) -> (u32, WatchdogEvent) {
        let na = self.na;
        let mut flags = 0;
        let event = match answer {
            Some(c) => {
                self.started = true;
                self.u = [0.0; MAX_CHANNELS];
                for (u, c) in self.u[..na].iter_mut().zip(&c.actuators[..na]) {
                    // NaN never reaches an actuator
                    *u = if c.is_finite() { *c } else { 0.0 };
                }
                self.hold = self.u;
                self.applied_version = c.param_version;
                self.watchdog.on_command()
            }
            None if self.started => {
                flags |= Sample::MISS;
                if self.policy == MissPolicy::Zero {
                    self.hold = [0.0; MAX_CHANNELS];
                }
                let ev = self.watchdog.on_miss();
                let scale = self.watchdog.scale();
                for a in 0..na {
                    self.u[a] = self.hold[a] * scale;
                }
                ev
            }
            None => WatchdogEvent::None,
        };
        if self.watchdog.tripped() {
            flags |= Sample::WATCHDOG;
        }
        (flags, event)
    }

    /// The outputs of this tick (full capacity; the first `na` are used).
    #[inline]
    pub fn values(&self) -> &[f64; MAX_CHANNELS] {
        &self.u
    }

    /// Parameter version of the last command applied (0: none yet).
    #[inline]
    pub fn applied_version(&self) -> u64 {
        self.applied_version
    }

    /// The watchdog.
    pub fn watchdog(&self) -> &Watchdog {
        &self.watchdog
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(v: f64) -> Command {
        let mut c = Command::zeroed();
        c.actuators[..2].copy_from_slice(&[v, -v]);
        c.param_version = 3;
        c
    }

    #[test]
    fn holds_then_ramps_and_never_passes_nan() {
        let mut o = Outputs::new(2, MissPolicy::Hold, Watchdog::new(2, 4));
        assert_eq!(o.tick(None).0, 0, "no miss before the first command");
        o.tick(Some(&cmd(2.0)));
        assert_eq!((o.values()[0], o.applied_version()), (2.0, 3));
        let (f, _) = o.tick(None);
        assert_eq!((f, o.values()[0]), (Sample::MISS, 2.0), "held");
        let (f, ev) = o.tick(None);
        assert_eq!(ev, WatchdogEvent::Tripped);
        assert_eq!(f, Sample::MISS | Sample::WATCHDOG);
        assert_eq!(o.values()[..2], [1.5, -1.5], "ramp 1 of 4");
        let (_, ev) = o.tick(Some(&cmd(f64::NAN)));
        assert_eq!(ev, WatchdogEvent::Released);
        assert_eq!(o.values()[..2], [0.0, 0.0], "NaN is output as zero");
    }

    #[test]
    fn the_zero_policy_outputs_zero_on_a_miss() {
        let mut o = Outputs::new(2, MissPolicy::Zero, Watchdog::new(10, 4));
        o.tick(Some(&cmd(2.0)));
        assert_eq!(o.tick(None).0, Sample::MISS);
        assert_eq!(o.values()[..2], [0.0, 0.0]);
    }
}
