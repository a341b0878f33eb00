//! The box's command watchdog (`docs/crio-protocol.md` § 6), a pure state machine: one call
//! per tick says whether that tick's command was on time; it trips after K bad ticks in a row
//! or more than P ‰ bad ticks in the last W, ramps the outputs to zero and latches until the
//! next `START`.

/// Why the watchdog tripped (the `FAULT` code).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trip {
    /// K consecutive missing or late commands (code 1).
    Consecutive,
    /// More than P ‰ late in the window (code 2).
    LateFraction,
    /// Injected for a test (code 5, "other").
    Injected,
}

impl Trip {
    /// The `FAULT` code of § 3.5.
    pub fn code(self) -> u16 {
        match self {
            Trip::Consecutive => 1,
            Trip::LateFraction => 2,
            Trip::Injected => 5,
        }
    }
}

/// Watchdog settings (sent to the client in `ACCEPT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogSpec {
    /// K.
    pub consecutive: u16,
    /// P [‰].
    pub late_permille: u16,
    /// W [ticks], at most [`MAX_WINDOW`].
    pub window: u32,
    /// Ramp length [ticks].
    pub ramp: u16,
}

/// Largest window.
pub const MAX_WINDOW: u32 = 1 << 16;

impl Default for WatchdogSpec {
    fn default() -> Self {
        WatchdogSpec {
            consecutive: 20,
            late_permille: 50,
            window: 1000,
            ramp: 50,
        }
    }
}

/// The box's watchdog.
#[derive(Debug, Clone)]
pub struct BoxWatchdog {
    spec: WatchdogSpec,
    run: u32,
    bad_in_window: u32,
    ring: Vec<bool>,
    at: usize,
    filled: u32,
    tripped: Option<Trip>,
    closing: bool,
    /// The tick of the ramp (1 at the tick that tripped or the first after closing), 0: none.
    ramp_i: u64,
}

impl BoxWatchdog {
    /// A watchdog with `spec` (window clamped to 1 … [`MAX_WINDOW`]); allocates once here.
    pub fn new(spec: WatchdogSpec) -> Self {
        let w = spec.window.clamp(1, MAX_WINDOW);
        BoxWatchdog {
            spec: WatchdogSpec { window: w, ..spec },
            run: 0,
            bad_in_window: 0,
            ring: vec![false; w as usize],
            at: 0,
            filled: 0,
            tripped: None,
            closing: false,
            ramp_i: 0,
        }
    }

    /// One tick: `ok` if its command arrived on time. Returns the trip if this tick tripped.
    pub fn tick(&mut self, ok: bool) -> Option<Trip> {
        let bad = !ok;
        if std::mem::replace(&mut self.ring[self.at], bad) && self.filled == self.spec.window {
            self.bad_in_window -= 1;
        }
        self.bad_in_window += bad as u32;
        self.at = (self.at + 1) % self.ring.len();
        self.filled = (self.filled + 1).min(self.spec.window);
        self.run = if bad { self.run + 1 } else { 0 };
        if self.tripped.is_some() || self.closing {
            self.ramp_i += 1;
            return None;
        }
        let trip = if self.run >= self.spec.consecutive.max(1) as u32 {
            Some(Trip::Consecutive)
        } else if self.filled == self.spec.window
            && self.bad_in_window as u64 * 1000
                > self.spec.late_permille as u64 * self.spec.window as u64
        {
            Some(Trip::LateFraction)
        } else {
            None
        };
        if trip.is_some() {
            self.tripped = trip;
            self.ramp_i = 1;
        }
        trip
    }

    /// Forces a trip now (an injected fault, an overrun): as a watchdog trip, from this tick.
    pub fn force(&mut self, trip: Trip) {
        if self.tripped.is_none() {
            self.tripped = Some(trip);
            self.ramp_i = self.ramp_i.max(1);
        }
    }

    /// The factor on the outputs (1 until tripped, then (R − i)/R at the i-th tick of the
    /// ramp, 0 from the R-th on).
    pub fn scale(&self) -> f64 {
        let r = self.spec.ramp.max(1) as u64;
        (r - self.ramp_i.min(r)) as f64 / r as f64
    }

    /// An output count as the box drives it now: `c` until tripped or closing, then the ramp
    /// of § 6 (c·(R − i)/R toward zero, then 0).
    pub fn output(&self, c: i16) -> i16 {
        if self.ramp_i == 0 {
            c
        } else {
            super::applied::ramp_count(c, self.ramp_i, self.spec.ramp)
        }
    }

    /// Whether the outputs are ramping or at zero (status bit 2).
    pub fn holding(&self) -> bool {
        self.ramp_i > 0
    }

    /// The latched trip, if any.
    pub fn tripped(&self) -> Option<Trip> {
        self.tripped
    }

    /// A new `START`: clears the latch and the history.
    pub fn reset(&mut self) {
        *self = BoxWatchdog::new(self.spec);
    }

    /// The session is closing (`STOP` or the control connection closed): from the next tick
    /// the outputs ramp to zero as on a trip, without a trip (§ 6).
    pub fn close(&mut self) {
        self.closing = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_on_k_in_a_row_ramps_to_zero_and_latches_until_start() {
        let spec = WatchdogSpec {
            consecutive: 5,
            late_permille: 1000,
            window: 100,
            ramp: 4,
        };
        let mut w = BoxWatchdog::new(spec);
        for _ in 0..4 {
            assert_eq!(w.tick(false), None);
        }
        assert!(w.tick(true).is_none(), "a good tick resets the run");
        for _ in 0..4 {
            w.tick(false);
        }
        assert_eq!(w.tick(false), Some(Trip::Consecutive));
        assert_eq!(w.scale(), 0.75);
        for _ in 0..3 {
            w.tick(true); // commands back: still latched, still ramping
        }
        assert_eq!((w.scale(), w.tripped()), (0.0, Some(Trip::Consecutive)));
        w.reset();
        assert_eq!((w.scale(), w.tripped()), (1.0, None));
    }

    #[test]
    fn trips_when_more_than_p_permille_of_the_window_are_late() {
        // 5 % of 100: every 10th tick late is 10 % → trips once the window is full
        let spec = WatchdogSpec {
            consecutive: 20,
            late_permille: 50,
            window: 100,
            ramp: 10,
        };
        let mut w = BoxWatchdog::new(spec);
        let mut at = None;
        for k in 0..200 {
            if w.tick(k % 10 != 0).is_some() {
                at = Some(k);
                break;
            }
        }
        assert_eq!(
            at,
            Some(99),
            "trips when the first full window holds 10 % late"
        );
        // exactly 5 % never trips (more than P is needed)
        let mut w = BoxWatchdog::new(spec);
        assert!((0..1000).all(|k| w.tick(k % 20 != 0).is_none()));
    }

    #[test]
    fn closing_ramps_to_zero_over_the_ramp_without_a_trip() {
        let spec = WatchdogSpec {
            ramp: 4,
            ..WatchdogSpec::default()
        };
        let mut w = BoxWatchdog::new(spec);
        assert_eq!(w.tick(true), None);
        w.close();
        let scales: Vec<f64> = (0..6)
            .map(|_| {
                assert_eq!(w.tick(false), None);
                w.scale()
            })
            .collect();
        assert_eq!(scales, [0.75, 0.5, 0.25, 0.0, 0.0, 0.0]);
        assert_eq!(w.tripped(), None);
        w.reset();
        assert_eq!((w.scale(), w.tick(true)), (1.0, None));
    }
}
