//! CLOCK_MONOTONIC in nanoseconds and the sample clock's wait.
//!
//! The default is an absolute `clock_nanosleep` to the deadline. The 30–130 µs overshoot often
//! quoted for it is the default 50 µs *timer slack* of SCHED_OTHER threads, not the timer: the
//! RT setup sets the slack to 1 ns ([`crate::rt::setup`]), after which a 10 kHz sleep on this
//! VM wakes a few µs late. `SleepSpin` sleeps until `margin` before the deadline and spins the
//! rest; `Spin` burns the CPU and is for isolated cores only (a SCHED_FIFO spinner is throttled
//! by the kernel for 50 ms every second).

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
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum WaitStrategy {
    /// Absolute `clock_nanosleep` to the deadline (default; timer slack 1 ns).
    #[default]
    Sleep,
    /// Sleep until `margin_us` before the deadline, then spin.
    SleepSpin {
        /// Spin margin [µs].
        margin_us: u64,
    },
    /// Busy-spin on the clock (isolated cores only).
    Spin,
}

impl WaitStrategy {
    /// Whether the thread runs 100 % of the time.
    pub fn spins_always(&self) -> bool {
        matches!(self, WaitStrategy::Spin)
    }
}

/// Absolute CLOCK_MONOTONIC sleep until `t_ns` (returns at once if it has passed).
#[inline]
pub fn sleep_until(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: valid timespec; absolute CLOCK_MONOTONIC sleep, remaining time unused. EINTR
    // only shortens the wait, which the callers' clock checks handle.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// Waits until `deadline_ns`, calling `poll` on every spin iteration (e.g. to timestamp a
/// message the moment it arrives). Returns the wake-up time.
#[inline]
pub fn wait_until(deadline_ns: u64, strategy: WaitStrategy, mut poll: impl FnMut()) -> u64 {
    match strategy {
        WaitStrategy::Sleep => {
            // sleep to the deadline itself: EINTR or an early return just loops
            loop {
                let now = now_ns();
                if now >= deadline_ns {
                    return now;
                }
                sleep_until(deadline_ns);
            }
        }
        WaitStrategy::SleepSpin { margin_us } => {
            let wake = deadline_ns.saturating_sub(margin_us.saturating_mul(1000));
            if wake > now_ns() {
                sleep_until(wake);
            }
        }
        WaitStrategy::Spin => {}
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
