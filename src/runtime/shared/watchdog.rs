//! io's command watchdog as a pure state machine: consecutive misses are counted; at
//! `limit` misses it trips and the held outputs ramp linearly to zero over `ramp_samples`
//! samples (the tripping sample already one step down); the first command that arrives
//! releases it at full scale. No clock, no I/O: io feeds it one event per tick.

/// What a tick did to the watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogEvent {
    /// Nothing changed state.
    None,
    /// This miss was the `limit`-th in a row: the ramp to zero starts.
    Tripped,
    /// A command arrived while tripped: outputs follow commands again.
    Released,
}

/// Miss counting, ramp and release.
#[derive(Debug, Clone)]
pub struct Watchdog {
    limit: u32,
    step: f64,
    consecutive: u32,
    tripped: bool,
    scale: f64,
    trips: u64,
}

impl Watchdog {
    /// Trips after `limit` (≥ 1) consecutive misses; ramps over `ramp_samples` (≥ 1).
    pub fn new(limit: u32, ramp_samples: u32) -> Self {
        Watchdog {
            limit: limit.max(1),
            step: 1.0 / ramp_samples.max(1) as f64,
            consecutive: 0,
            tripped: false,
            scale: 1.0,
            trips: 0,
        }
    }

    /// A command answered the previous sample.
    #[inline]
    pub fn on_command(&mut self) -> WatchdogEvent {
        self.consecutive = 0;
        self.scale = 1.0;
        if std::mem::replace(&mut self.tripped, false) {
            WatchdogEvent::Released
        } else {
            WatchdogEvent::None
        }
    }

    /// The command for the previous sample did not arrive.
    #[inline]
    pub fn on_miss(&mut self) -> WatchdogEvent {
        self.consecutive = self.consecutive.saturating_add(1);
        let mut ev = WatchdogEvent::None;
        if self.consecutive >= self.limit && !self.tripped {
            self.tripped = true;
            self.trips += 1;
            ev = WatchdogEvent::Tripped;
        }
        if self.tripped {
            self.scale = (self.scale - self.step).max(0.0);
        }
        ev
    }

    /// The factor on the held outputs this sample (1 unless tripped).
    #[inline]
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// Whether the watchdog is tripped.
    #[inline]
    pub fn tripped(&self) -> bool {
        self.tripped
    }

    /// Consecutive misses so far.
    pub fn consecutive(&self) -> u32 {
        self.consecutive
    }

    /// Trips since start.
    pub fn trips(&self) -> u64 {
        self.trips
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_at_the_limit_ramps_to_zero_and_releases_on_a_command() {
        let mut w = Watchdog::new(10, 20);
        for _ in 0..9 {
            assert_eq!(w.on_miss(), WatchdogEvent::None);
            assert_eq!(w.scale(), 1.0, "held at full scale before the limit");
        }
        assert_eq!(w.on_miss(), WatchdogEvent::Tripped, "10th miss");
        assert!(
            (w.scale() - 0.95).abs() < 1e-12,
            "tripping sample one step down"
        );
        for _ in 0..18 {
            w.on_miss();
        }
        assert!(w.scale() > 0.0, "not zero before the 20th ramp sample");
        w.on_miss();
        assert_eq!(w.scale(), 0.0, "zero at the 20th ramp sample");
        w.on_miss();
        assert_eq!(w.scale(), 0.0, "stays zero");
        assert_eq!(w.on_command(), WatchdogEvent::Released);
        assert_eq!((w.scale(), w.tripped(), w.consecutive()), (1.0, false, 0));
        assert_eq!(w.trips(), 1);
    }

    #[test]
    fn a_command_resets_the_count_of_consecutive_misses() {
        let mut w = Watchdog::new(3, 5);
        w.on_miss();
        w.on_miss();
        assert_eq!(w.on_command(), WatchdogEvent::None);
        w.on_miss();
        w.on_miss();
        assert!(!w.tripped(), "2 in a row, not 4");
        assert_eq!(w.on_miss(), WatchdogEvent::Tripped);
        assert_eq!(w.trips(), 1);
        w.on_command();
        for _ in 0..3 {
            w.on_miss();
        }
        assert_eq!(w.trips(), 2);
    }
}
