//! Per-process RT setup from configuration: pin to a core, SCHED_FIFO when permitted, lock
//! memory and pre-fault the stack. Anything that is not permitted gives a clear warning and the
//! process carries on.
//!
//! Every RT thread gets a 1 ns timer slack (SCHED_OTHER's default 50 µs is what made sleeping
//! waits overshoot). A SCHED_FIFO thread that spins 100 % is throttled for ~50 ms of every
//! second by `kernel.sched_rt_runtime_us` (950000 of 1000000 by default), so
//! [`RtSettings::validate`] refuses a spinning wait with SCHED_FIFO unless the core is declared
//! isolated. On VMs whose idle vCPUs halt, a SCHED_IDLE keeper thread keeps the core awake.

use serde::{Deserialize, Serialize};

/// RT settings of one thread (the `[io.rt]` / `[loop.rt]` tables).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// Core to pin to (none: leave to the scheduler).
    pub core: Option<usize>,
    /// SCHED_FIFO priority 1–99; 0 keeps SCHED_OTHER.
    pub priority: u8,
    /// Lock the pages mapped now (`mlockall(MCL_CURRENT)`, after the cycle's buffers and ports
    /// exist) and pre-fault the stack. Not `MCL_FUTURE`, which would make every later mapping
    /// of the non-RT threads (status strings, histograms) populate synchronously under the
    /// process's memory-map lock.
    pub lock_memory: bool,
    /// Timer slack of the thread [ns] (`PR_SET_TIMERSLACK`; SCHED_OTHER's default is 50 µs).
    pub timer_slack_ns: u64,
    /// The core is isolated (`isolcpus`/`nohz_full`, RT throttling relaxed): only then may a
    /// SCHED_FIFO thread spin.
    pub isolated: bool,
    /// Keep the pinned core's vCPU awake with a SCHED_IDLE spinner (for VMs whose idle vCPUs
    /// halt; it yields to every other thread, so it costs no latency). Needs `core`.
    pub idle_keeper: bool,
}

impl Default for RtSettings {
    fn default() -> Self {
        RtSettings {
            core: None,
            priority: 0,
            lock_memory: false,
            timer_slack_ns: 1,
            isolated: false,
            idle_keeper: false,
        }
    }
}

impl RtSettings {
    /// Checks the settings for a thread that waits with `spins` (true: it never sleeps);
    /// `what` names the table in the error.
    pub fn validate(&self, what: &str, spins: bool) -> Result<(), String> {
        if self.priority > 99 {
            return Err(format!(
                "{what}.priority {} must be 0 (SCHED_OTHER) or 1…99",
                self.priority
            ));
        }
        if spins && self.priority > 0 && !self.isolated {
            return Err(format!(
                "{what}: a spinning wait with SCHED_FIFO priority {} would be throttled by the kernel for 50 ms each second (sched_rt_runtime_us); use a sleeping wait, priority 0, or isolated = true on an isolated core",
                self.priority
            ));
        }
        if self.idle_keeper && self.core.is_none() {
            return Err(format!(
                "{what}.idle_keeper needs a core to keep awake ({what}.core)"
            ));
        }
        if self.timer_slack_ns > 50_000_000 {
            return Err(format!(
                "{what}.timer_slack_ns {} must be ≤ 50 ms",
                self.timer_slack_ns
            ));
        }
        Ok(())
    }

    /// The same settings without real-time scheduling, pinning or memory locking (lockstep:
    /// no clock to keep; a SCHED_FIFO poller could starve the machine, and parallel lockstep
    /// rigs pinned to one CPU would queue behind each other).
    pub fn without_priority(&self) -> Self {
        RtSettings {
            priority: 0,
            core: None,
            idle_keeper: false,
            lock_memory: false,
            ..self.clone()
        }
    }
}

/// Sets the calling thread's timer slack [ns]; false if refused.
pub fn set_timer_slack(ns: u64) -> bool {
    // SAFETY: prctl with PR_SET_TIMERSLACK and an integer argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns.max(1) as libc::c_ulong, 0, 0, 0) == 0 }
}

/// A SCHED_IDLE thread pinned to a core that spins while it lives: the vCPU never halts, so a
/// wake-up on it is not delayed by the hypervisor, and any other thread preempts it at once.
/// Dropping the handle stops it.
pub struct IdleKeeper(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Drop for IdleKeeper {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// Starts an [`IdleKeeper`] on `core`.
pub fn spawn_idle_keeper(core: usize) -> std::io::Result<IdleKeeper> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    std::thread::Builder::new()
        .name(format!("idle-keeper-{core}"))
        .spawn(move || {
            let _ = pin_to(core);
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: sched_setscheduler on the calling thread (pid 0) with a valid param.
            unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                std::hint::spin_loop();
            }
        })
        .map(|_| IdleKeeper(stop))
}

/// Pins the calling thread to `core`; the error says why not.
pub fn pin_to(core: usize) -> Result<(), String> {
    let ids = core_affinity::get_core_ids().unwrap_or_default();
    match ids.into_iter().find(|c| c.id == core) {
        Some(id) if core_affinity::set_for_current(id) => Ok(()),
        Some(_) => Err(format!("could not pin to core {core}")),
        None => Err(format!("core {core} does not exist; not pinned")),
    }
}

/// Makes the calling thread SCHED_FIFO at `priority` (1…99).
pub fn set_fifo(priority: u8) -> Result<(), String> {
    use thread_priority::unix::{
        RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    let prio = thread_priority::ThreadPriority::Crossplatform(
        priority.min(99).try_into().unwrap_or_default(),
    );
    set_thread_priority_and_policy(
        thread_native_id(),
        prio,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("{e:?}"))
}

/// Applies the settings to the calling thread; returns a warning per thing that failed.
pub fn apply(s: &RtSettings) -> Vec<String> {
    let mut warnings = Vec::new();
    if !set_timer_slack(s.timer_slack_ns) {
        warnings.push(format!(
            "could not set the timer slack to {} ns",
            s.timer_slack_ns
        ));
    }
    if s.idle_keeper
        && let Some(core) = s.core
    {
        match spawn_idle_keeper(core) {
            Ok(k) => std::mem::forget(k), // for the life of the process
            Err(e) => warnings.push(format!("no idle keeper on core {core}: {e}")),
        }
    }
    if let Some(core) = s.core
        && let Err(w) = pin_to(core)
    {
        warnings.push(w);
    }
    if s.priority > 0
        && let Err(e) = set_fifo(s.priority)
    {
        warnings.push(format!(
            "SCHED_FIFO priority {} not permitted ({e}); running SCHED_OTHER",
            s.priority
        ));
    }
    if s.lock_memory {
        // SAFETY: plain libc call with constant flags.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT) };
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

/// Caps the real-time CPU time the process may use without a blocking system call
/// (`RLIMIT_RTTIME`, soft and hard): a SCHED_FIFO thread that should block every cycle but
/// spins instead is killed (SIGXCPU) after `us` µs instead of holding its CPU for ever.
pub fn limit_rt_time(us: u64) -> std::io::Result<()> {
    let lim = libc::rlimit {
        rlim_cur: us as libc::rlim_t,
        rlim_max: us as libc::rlim_t,
    };
    // SAFETY: setrlimit with a valid rlimit struct for this process.
    if unsafe { libc::setrlimit(libc::RLIMIT_RTTIME, &lim) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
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
