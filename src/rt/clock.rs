//! CLOCK_MONOTONIC in nanoseconds and the sample clock's wait.
//!
//! On this class of VM `clock_nanosleep` overshoots by 30–130 µs, far more than a 100 µs
//! period allows, so the default wait is a spin on the monotonic clock. `SleepSpin` sleeps until
//! `margin` before the deadline and spins the rest, for machines with good timers.

use serde::{Deserialize, Serialize};

/// CLOCK_MONOTONIC [ns] (vDSO: no system call on Linux).
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// How to wait for a deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum WaitStrategy {
    /// Busy-spin on the clock (default).
    #[default]
    Spin,
    /// Sleep until `margin_us` before the deadline, then spin.
    SleepSpin {
        /// Spin margin [µs].
        margin_us: u64,
    },
}

/// Waits until `deadline_ns`, calling `poll` on every spin iteration (e.g. to timestamp a
/// message the moment it arrives). Returns the wake-up time.
#[inline]
pub fn wait_until(deadline_ns: u64, strategy: WaitStrategy, mut poll: impl FnMut()) -> u64 {
    if let WaitStrategy::SleepSpin { margin_us } = strategy {
        let wake = deadline_ns.saturating_sub(margin_us * 1000);
        let now = now_ns();
        if wake > now {
            let ts = libc::timespec {
                tv_sec: (wake / 1_000_000_000) as libc::time_t,
                tv_nsec: (wake % 1_000_000_000) as libc::c_long,
            };
            // SAFETY: valid timespec; absolute CLOCK_MONOTONIC sleep, remaining time unused.
            unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
        }
    }
    loop {
        poll();
        let now = now_ns();
        if now >= deadline_ns {
            return now;
        }
        std::hint::spin_loop();
    }
}

/// Polling with back-off for waits of unknown length (lockstep, non-RT): spins `spins` times,
/// then yields, then sleeps `sleep_us` between polls. Returns when `ready()` is true or the
/// `timeout_ns` (from the first call) has passed; the result is whether it became ready.
pub fn poll_until(
    mut ready: impl FnMut() -> bool,
    timeout_ns: u64,
    spins: u32,
    sleep_us: u64,
) -> bool {
    let start = now_ns();
    let mut n: u32 = 0;
    loop {
        if ready() {
            return true;
        }
        if now_ns().saturating_sub(start) >= timeout_ns {
            return false;
        }
        n = n.saturating_add(1);
        if n < spins {
            std::hint::spin_loop();
        } else if n < spins.saturating_add(2000) {
            std::thread::yield_now();
        } else {
            std::thread::sleep(std::time::Duration::from_micros(sleep_us));
        }
    }
}
