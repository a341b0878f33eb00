//! The latency budget of one sample's round trip: every stage of the path, stamped on
//! CLOCK_MONOTONIC in the process that runs it, and the stage times between the stamps.
//!
//! ```text
//! io   tick ─ io_write ─ written ─ io_read ─ read ─ io_build ─ built ─ io_publish ─ published
//! loop          ─ sample_transport ─ rx ─ loop_kernel ─ kernel ─ loop_build ─ tx
//! io            ─ cmd_transport ─ cmd_rx ─ held ─ applied (the next tick's write)
//! ```
//!
//! io stamps its five, the loop its three (carried back in the command: `t_rx_ns`,
//! `t_kernel_ns`, `t_tx_ns`), and io, once it has applied the command at the next tick, hands
//! the whole record to its status thread through a wait-free ring ([`super::latency`]). The
//! **round trip** is tick → command received in io: what the bare iceoryx2 round trip
//! (`modalrt latency floor`) is the floor of. `held` — received → applied at the next tick —
//! is the designed one-sample delay (the rig applies the answer to sample k at tick k + 1), not
//! part of the round trip. A sleeping io (the default) does not poll between ticks: it sees
//! the command at its next tick, so its round trip is one period and `held` ≈ 0; its e2e (tick
//! → the loop's send, io's `e2e` stage) is the figure that moves.
//!
//! All processes read the same clock (one host), so the loop's stamps fall between io's. One
//! exception is expected: the loop may receive the sample before io's `send` has returned;
//! then `io_publish` ends at the loop's arrival and `sample_transport` is 0 (recorded as 1 ns:
//! every stage is at least 1 ns, the only way the stages can sum to more than the round trip).
//! A record whose loop stamps are out of order or outside io's window (a peer not of this
//! build, a clock step) keeps only its round trip.

use super::latency::CycleTimes;

/// Stages of the budget, in path order; the last is the round trip (the sum of the first eight).
pub const STAGES: [&str; N] = [
    "io_write",
    "io_read",
    "io_build",
    "io_publish",
    "sample_transport",
    "loop_kernel",
    "loop_build",
    "cmd_transport",
    "held",
    "round_trip",
];

/// Number of stages.
pub const N: usize = 10;

/// Index of `held` in [`STAGES`] (not part of the round trip).
pub const HELD: usize = 8;

/// Index of `round_trip` in [`STAGES`].
pub const ROUND_TRIP: usize = 9;

/// The process name the budget's files carry (`budget_summary.json`, `budget_<stage>.hgrm`).
pub const PROCESS: &str = "budget";

/// What each stage holds, for reports (same order as [`STAGES`]).
pub const MEANING: [&str; N] = [
    "io: tick → backend written (wake-up, command check, outputs)",
    "io: backend write → read (the beam's feedthrough and ADC / the I/O)",
    "io: read → sample built",
    "io: built → published (loan, copy, send)",
    "published → the loop has it (transport, the loop's wake-up or poll)",
    "loop: received → kernel done (seq check, set swap, blend + PPF)",
    "loop: kernel → command built, just before send",
    "loop's send → io has it (send, transport, io's poll; a sleeping io: at its next tick)",
    "io: received → applied at the next tick (the one-sample delay; ≈ 0 for a sleeping io)",
    "tick → command received in io",
];

/// io's stamps of one sample [ns].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IoStamps {
    /// The tick (io's clock returned).
    pub tick: u64,
    /// The backend had the outputs.
    pub written: u64,
    /// The backend's inputs were read.
    pub read: u64,
    /// The sample was built (its `t_pub_ns`).
    pub built: u64,
    /// `send` returned.
    pub published: u64,
}

/// The loop's stamps of its answer [ns], as the command carries them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopStamps {
    /// The sample was received.
    pub rx: u64,
    /// The kernel had computed the command.
    pub kernel: u64,
    /// Just before `send`.
    pub tx: u64,
}

/// One whole round trip.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stamps {
    /// io's, for the sample.
    pub io: IoStamps,
    /// The loop's, for its answer.
    pub lp: LoopStamps,
    /// io received the answer.
    pub cmd_rx: u64,
    /// io applied it (the next tick's backend write).
    pub applied: u64,
}

impl Stamps {
    /// The stage times [ns] (each ≥ 1), or `None` if the stamps are not in path order.
    pub fn times(&self) -> Option<CycleTimes<N>> {
        let (io, lp) = (&self.io, &self.lp);
        let io_ordered = 0 < io.tick
            && io.tick <= io.written
            && io.written <= io.read
            && io.read <= io.built
            && io.built <= io.published;
        let loop_ordered = io.built <= lp.rx
            && lp.rx <= lp.kernel
            && lp.kernel <= lp.tx
            && lp.tx <= self.cmd_rx
            && self.cmd_rx <= self.applied;
        if !(io_ordered && loop_ordered) {
            return None;
        }
        let d = |a: u64, b: u64| b.saturating_sub(a).max(1);
        // the loop may have the sample before io's send returned: the overlap is io's send
        let sent = io.published.min(lp.rx);
        Some(CycleTimes {
            values: [
                d(io.tick, io.written),
                d(io.written, io.read),
                d(io.read, io.built),
                d(io.built, sent),
                d(sent, lp.rx),
                d(lp.rx, lp.kernel),
                d(lp.kernel, lp.tx),
                d(lp.tx, self.cmd_rx),
                d(self.cmd_rx, self.applied),
                d(io.tick, self.cmd_rx),
            ],
        })
    }
}

impl Stamps {
    /// Only the round trip (tick → command received in io), for a rig that stamps no stage
    /// in between (`latency_budget = false`); `None` if the command came before the tick.
    pub fn round_trip_only(&self) -> Option<CycleTimes<N>> {
        let (t0, t1) = (self.io.tick, self.cmd_rx);
        if !(0 < t0 && t0 <= t1) {
            return None;
        }
        let mut values = [0; N];
        values[ROUND_TRIP] = (t1 - t0).max(1);
        Some(CycleTimes { values })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> Stamps {
        Stamps {
            io: IoStamps {
                tick: 1_000,
                written: 1_090,
                read: 1_250,
                built: 1_300,
                published: 1_480,
            },
            lp: LoopStamps {
                rx: 2_100,
                kernel: 2_160,
                tx: 2_200,
            },
            cmd_rx: 2_900,
            applied: 101_090,
        }
    }

    #[test]
    fn stages_are_the_differences_and_the_round_trip_their_sum() {
        let t = example().times().expect("ordered");
        assert_eq!(
            t.values,
            [90, 160, 50, 180, 620, 60, 40, 700, 98_190, 1_900]
        );
        let sum: u64 = t.values[..HELD].iter().sum();
        assert_eq!(sum, t.values[ROUND_TRIP]);
        assert_eq!(STAGES[HELD], "held");
        assert_eq!(STAGES[ROUND_TRIP], "round_trip");
    }

    #[test]
    fn a_loop_faster_than_ios_send_counts_one_ns_not_a_wrap() {
        let mut s = example();
        s.lp.rx = 1_400; // the loop had the sample before io's send returned
        let t = s.times().expect("still in order");
        assert_eq!(
            (t.values[3], t.values[4]),
            (100, 1),
            "the send ends at the arrival"
        );
        assert_eq!(t.values[5], 760);
        assert_eq!(t.values[ROUND_TRIP], 1_900);
        let sum: u64 = t.values[..HELD].iter().sum();
        assert_eq!(sum, 1_901, "one 1 ns floor over");
    }

    #[test]
    fn without_the_stages_only_the_round_trip_is_recorded() {
        let mut s = example();
        s.io.written = 0;
        s.io.read = 0;
        s.lp.kernel = 0;
        assert_eq!(s.times(), None);
        let t = s.round_trip_only().expect("tick and arrival are io's");
        assert_eq!(t.values[ROUND_TRIP], 1_900);
        assert_eq!(t.values.iter().filter(|v| **v > 0).count(), 1);
        s.cmd_rx = 999;
        assert_eq!(s.round_trip_only(), None);
    }

    #[test]
    fn stamps_out_of_order_are_not_recorded() {
        let mut s = example();
        s.lp.kernel = 0; // a peer that does not stamp its kernel
        assert_eq!(s.times(), None);
        let mut s = example();
        s.lp.tx = 3_000; // sent after io says it received it
        assert_eq!(s.times(), None);
        let mut s = example();
        s.lp.rx = 900; // before the tick
        assert_eq!(s.times(), None);
        assert_eq!(Stamps::default().times(), None);
    }
}
