//! When io tries the box again, and when it stops trying: a pure state machine. A failed
//! attempt (no connection, no handshake, a refusal that may pass — busy —, or a session lost
//! before it delivered 1000 frames) waits `backoff_ms`, doubling with each failure in
//! a row up to [`MAX_BACKOFF_MS`]; past `max` failures in a row io gives up. A healthy
//! session's loss is retried at once.

/// The longest wait between two attempts [ms].
pub const MAX_BACKOFF_MS: u64 = 2000;

/// The reconnection policy and its state.
#[derive(Debug, Clone, Copy)]
pub(super) struct Reconnect {
    max: u32,
    backoff_ms: u64,
    failures: u32,
    next_at: u64,
}

impl Reconnect {
    /// At most `max` failed attempts in a row; the first wait `backoff_ms`.
    pub fn new(max: u32, backoff_ms: u64) -> Self {
        Reconnect {
            max,
            backoff_ms,
            failures: 0,
            next_at: 0,
        }
    }

    /// Failed attempts in a row now.
    pub fn failures(&self) -> u32 {
        self.failures
    }

    /// The limit.
    pub fn max(&self) -> u32 {
        self.max
    }

    /// A session that had delivered samples was lost: the next attempt is due now.
    pub fn healthy(&mut self, now_ns: u64) {
        self.failures = 0;
        self.next_at = now_ns;
    }

    /// An attempt failed at `now_ns`: the wait before the next [ms], or none when that was one
    /// too many.
    pub fn failed(&mut self, now_ns: u64) -> Option<u64> {
        self.failures = self.failures.saturating_add(1);
        if self.failures > self.max {
            return None;
        }
        let ms = self
            .backoff_ms
            .saturating_mul(1 << (self.failures - 1).min(20))
            .min(MAX_BACKOFF_MS);
        self.next_at = now_ns.saturating_add(ms * 1_000_000);
        Some(ms)
    }

    /// How long to wait still before the next attempt [ns], if at all.
    pub fn wait(&self, now_ns: u64) -> Option<u64> {
        (now_ns < self.next_at).then(|| self.next_at - now_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failures_back_off_doubling_and_end_after_the_limit() {
        let mut r = Reconnect::new(6, 100);
        let waits: Vec<Option<u64>> = (0..7).map(|_| r.failed(0)).collect();
        assert_eq!(
            waits,
            [
                Some(100),
                Some(200),
                Some(400),
                Some(800),
                Some(1600),
                Some(2000),
                None
            ]
        );
        assert_eq!(r.failures(), 7);
    }

    #[test]
    fn a_healthy_session_resets_the_count_and_retries_at_once() {
        let mut r = Reconnect::new(2, 100);
        assert_eq!(r.failed(1_000), Some(100));
        assert_eq!(r.wait(1_000), Some(100_000_000));
        assert_eq!(r.wait(100_001_000), None, "due");
        r.healthy(5);
        assert_eq!((r.failures(), r.wait(5)), (0, None));
        assert_eq!(
            (r.failed(0), r.failed(0), r.failed(0)),
            (Some(100), Some(200), None)
        );
        assert_eq!(
            Reconnect::new(0, 100).failed(0),
            None,
            "0: the first failure ends it"
        );
    }
}
