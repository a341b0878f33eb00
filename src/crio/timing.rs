//! The link's latency legs from the four timestamps of one closed-loop cycle
//! (`docs/crio-protocol.md` § 10), NTP-style: the box stamps its tick t1 and reports, in a
//! later frame, how long after t1 the answering command reached it (`reply_ns`, so t4 = t1 +
//! reply); the client stamps the frame's arrival t2 and the command's departure t3. The round
//! trip on the wire, δ = (t4 − t1) − (t3 − t2), needs no common clock; splitting it into
//! box → client and client → box needs the offset θ between the clocks, which is estimated
//! from the cycle of least δ in each window of [`WINDOW`] cycles (the NTP clock filter: the
//! fastest exchange is the most symmetric). On one host both clocks are CLOCK_MONOTONIC and θ
//! comes out as the path asymmetry of the best exchange, a few hundred ns.

/// Cycles per window of the offset filter.
pub const WINDOW: u32 = 1024;

/// One cycle's timestamps: t1, t4 on the box's clock, t2, t3 on the client's [ns].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// The box's tick of the sample.
    pub t1: u64,
    /// Its arrival at the client.
    pub t2: u64,
    /// The answering command's departure from the client.
    pub t3: u64,
    /// Its arrival at the box.
    pub t4: u64,
}

impl Exchange {
    /// The round trip on the wire, δ = (t4 − t1) − (t3 − t2) [ns] (0 if the stamps disagree).
    pub fn delay(&self) -> u64 {
        (self.t4.saturating_sub(self.t1)).saturating_sub(self.t3.saturating_sub(self.t2))
    }

    /// The offset θ = client clock − box clock this exchange implies (symmetric paths) [ns].
    pub fn offset(&self) -> i64 {
        let up = self.t2 as i128 - self.t1 as i128;
        let down = self.t3 as i128 - self.t4 as i128;
        ((up + down) / 2) as i64
    }
}

/// The legs of one exchange [ns] (each at least 1, so 0 can mean "not measured").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Legs {
    /// Box → client.
    pub down: u64,
    /// Client → box.
    pub up: u64,
}

/// The clock-offset filter of a session.
#[derive(Debug, Clone, Copy, Default)]
pub struct OffsetFilter {
    offset: Option<i64>,
    best: Option<(u64, i64)>,
    n: u32,
}

impl OffsetFilter {
    /// Takes one exchange; returns its legs under the offset in force.
    pub fn take(&mut self, e: &Exchange) -> Legs {
        let (d, th) = (e.delay(), e.offset());
        if self.best.is_none_or(|(bd, _)| d < bd) {
            self.best = Some((d, th));
        }
        self.n += 1;
        if self.offset.is_none() || self.n >= WINDOW {
            self.offset = self.best.map(|b| b.1);
            (self.best, self.n) = (None, 0);
        }
        let th = self.offset.unwrap_or(th) as i128;
        let down = e.t2 as i128 - th - e.t1 as i128;
        let up = e.t4 as i128 + th - e.t3 as i128;
        Legs {
            down: down.clamp(1, u64::MAX as i128) as u64,
            up: up.clamp(1, u64::MAX as i128) as u64,
        }
    }

    /// The offset in force (client − box) [ns].
    pub fn offset(&self) -> Option<i64> {
        self.offset
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box clock `theta` behind the client's, legs `down` and `up`, io residence `r`.
    fn exchange(t1: u64, theta: i64, down: u64, r: u64, up: u64) -> Exchange {
        let t2 = (t1 as i64 + theta) as u64 + down;
        Exchange {
            t1,
            t2,
            t3: t2 + r,
            t4: t1 + down + r + up,
        }
    }

    #[test]
    fn the_round_trip_needs_no_common_clock_and_symmetric_legs_give_the_offset() {
        let e = exchange(1_000_000, -400_000, 30_000, 15_000, 30_000);
        assert_eq!(e.delay(), 60_000);
        assert_eq!(e.offset(), -400_000);
        let mut f = OffsetFilter::default();
        assert_eq!(
            f.take(&e),
            Legs {
                down: 30_000,
                up: 30_000
            }
        );
    }

    #[test]
    fn the_fastest_exchange_of_a_window_sets_the_offset_for_the_next() {
        let mut f = OffsetFilter::default();
        let theta = 5_000_000;
        // first exchange is slow and asymmetric (down 80 µs, up 20 µs): its offset is 30 µs off
        f.take(&exchange(0, theta, 80_000, 10_000, 20_000));
        assert_eq!(f.offset(), Some(theta + 30_000));
        // then a window with one fast symmetric exchange among asymmetric ones
        for k in 1..WINDOW as u64 {
            let (d, u) = if k == 500 {
                (10_000, 10_000)
            } else {
                (60_000, 20_000)
            };
            f.take(&exchange(k * 100_000, theta, d, 10_000, u));
        }
        f.take(&exchange(
            WINDOW as u64 * 100_000,
            theta,
            60_000,
            10_000,
            20_000,
        ));
        assert_eq!(
            f.offset(),
            Some(theta),
            "the fast exchange's offset is exact"
        );
        let legs = f.take(&exchange(u64::MAX / 4, theta, 60_000, 10_000, 20_000));
        assert_eq!((legs.down, legs.up), (60_000, 20_000));
    }
}
