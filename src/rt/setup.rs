//! Per-process RT setup from configuration: pin to a core, SCHED_FIFO when permitted, lock
//! memory and pre-fault the stack. Anything that is not permitted gives a clear warning and the
//! process carries on.
//!
//! Note: a SCHED_FIFO thread that spins 100 % is throttled for ~50 ms of every second by
//! `kernel.sched_rt_runtime_us` (950000 of 1000000 by default). A spinning loop should therefore
//! stay SCHED_OTHER (the default, priority 0) or run on an isolated core with RT throttling
//! relaxed; modalrt's spinners keep SCHED_OTHER unless told otherwise.

use serde::{Deserialize, Serialize};

/// RT settings of one thread (the `[io.rt]` / `[loop.rt]` tables).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// Core to pin to (none: leave to the scheduler).
    pub core: Option<usize>,
    /// SCHED_FIFO priority 1–99; 0 keeps SCHED_OTHER.
    pub priority: u8,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` and pre-fault the stack.
    pub lock_memory: bool,
}

/// Applies the settings to the calling thread; returns a warning per thing that failed.
pub fn apply(s: &RtSettings) -> Vec<String> {
    let mut warnings = Vec::new();
    if let Some(core) = s.core {
        let ids = core_affinity::get_core_ids().unwrap_or_default();
        match ids.into_iter().find(|c| c.id == core) {
            Some(id) => {
                if !core_affinity::set_for_current(id) {
                    warnings.push(format!("could not pin to core {core}"));
                }
            }
            None => warnings.push(format!("core {core} does not exist; not pinned")),
        }
    }
    if s.priority > 0 {
        use thread_priority::unix::{
            RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
            thread_native_id,
        };
        let prio = thread_priority::ThreadPriority::Crossplatform(
            s.priority.min(99).try_into().unwrap_or_default(),
        );
        if let Err(e) = set_thread_priority_and_policy(
            thread_native_id(),
            prio,
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        ) {
            warnings.push(format!(
                "SCHED_FIFO priority {} not permitted ({e:?}); running SCHED_OTHER",
                s.priority
            ));
        }
    }
    if s.lock_memory {
        // SAFETY: plain libc call with constant flags.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if r != 0 {
            warnings.push(format!(
                "mlockall failed ({}); memory may page",
                std::io::Error::last_os_error()
            ));
        }
        prefault_stack();
    }
    warnings
}

/// Touches 256 KiB of stack so that its pages are resident before the cycle starts.
#[inline(never)]
pub fn prefault_stack() {
    let mut buf = [0u8; 256 * 1024];
    for i in (0..buf.len()).step_by(4096) {
        buf[i] = 1;
    }
    std::hint::black_box(&buf);
}
