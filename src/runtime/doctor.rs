//! `modalrt doctor`: the machine's real-time readiness on one screen — kernel preemption
//! model, RT throttling, permission for SCHED_FIFO and memory locking, isolated / nohz_full
//! CPUs, frequency governor, SMT siblings — and a short measurement of the bare timer floor
//! (SCHED_OTHER, SCHED_FIFO, and SCHED_FIFO with a SCHED_IDLE keeper on its core), from which
//! it says whether this machine needs the keeper.

use crate::rt::floor::{self, FloorSpec, FloorStats};
use serde::Serialize;

/// One check: what was found and what it means.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    /// What is checked.
    pub name: &'static str,
    /// What was found.
    pub value: String,
    /// ok, warn or info.
    pub verdict: &'static str,
    /// What it means for a 10 kHz loop.
    pub advice: String,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Static checks.
    pub checks: Vec<Check>,
    /// Timer floor measurements.
    pub floor: Vec<FloorStats>,
    /// Whether to run a SCHED_IDLE keeper: it made SCHED_FIFO wake-ups markedly better here,
    /// or this is a virtual machine (whose idle vCPUs halt; see bench/README.md).
    pub needs_idle_keeper: bool,
    /// The CPU reports a hypervisor.
    pub virtual_machine: bool,
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

fn check(name: &'static str, value: String, ok: bool, advice: &str) -> Check {
    Check {
        name,
        value,
        verdict: if ok { "ok" } else { "warn" },
        advice: advice.to_string(),
    }
}

fn preemption() -> Check {
    let rt = std::path::Path::new("/sys/kernel/realtime").exists();
    let model = read("/sys/kernel/debug/sched/preempt").or_else(|| {
        let v = read("/proc/sys/kernel/version")?;
        Some(format!("uname -v: {v}"))
    });
    let value = model.unwrap_or_else(|| "unknown".into());
    let full = rt || value.contains("(full)") || value.contains("PREEMPT_RT");
    check(
        "kernel preemption",
        if rt {
            format!("PREEMPT_RT; {value}")
        } else {
            value
        },
        full,
        if full {
            "preemptible kernel: wake-ups are bounded by the kernel's own latency"
        } else {
            "not fully preemptible: a long kernel path delays even SCHED_FIFO (boot with preempt=full, or a PREEMPT_RT kernel)"
        },
    )
}

fn throttling() -> Check {
    let rt = read("/proc/sys/kernel/sched_rt_runtime_us").unwrap_or_default();
    let period = read("/proc/sys/kernel/sched_rt_period_us").unwrap_or_default();
    let unlimited = rt == "-1";
    check(
        "RT throttling",
        format!("sched_rt_runtime_us {rt} of {period}"),
        true,
        if unlimited {
            "off: a spinning SCHED_FIFO thread can lock up its CPU"
        } else {
            "on: a SCHED_FIFO thread spinning 100 % is stopped for the rest of each period (modalrt refuses spinning + FIFO unless isolated = true)"
        },
    )
}

fn limits() -> Vec<Check> {
    let lim = |r| {
        let mut l = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit with a valid resource and out pointer.
        unsafe { libc::getrlimit(r, &mut l) };
        if l.rlim_cur == libc::RLIM_INFINITY {
            "unlimited".to_string()
        } else {
            l.rlim_cur.to_string()
        }
    };
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    // on a short-lived thread of its own: the one asking stays as it is
    let fifo = std::thread::spawn(|| crate::rt::setup::set_fifo(1).is_ok())
        .join()
        .unwrap_or(false);
    let buf = vec![0u8; 1 << 20];
    // SAFETY: locks and unlocks a live 1 MiB buffer.
    let locked = unsafe { libc::mlock(buf.as_ptr().cast(), buf.len()) == 0 };
    if locked {
        // SAFETY: as above.
        unsafe { libc::munlock(buf.as_ptr().cast(), buf.len()) };
    }
    vec![
        check(
            "SCHED_FIFO permitted",
            format!(
                "{fifo} (RLIMIT_RTPRIO {}{})",
                lim(libc::RLIMIT_RTPRIO),
                if root { ", root" } else { "" }
            ),
            fifo,
            if fifo {
                "io and loop run SCHED_FIFO by default"
            } else {
                "io and loop fall back to SCHED_OTHER: raise RLIMIT_RTPRIO (limits.conf rtprio) or grant CAP_SYS_NICE"
            },
        ),
        check(
            "memory locking",
            format!("{locked} (RLIMIT_MEMLOCK {})", lim(libc::RLIMIT_MEMLOCK)),
            locked,
            if locked {
                "mlockall works"
            } else {
                "raise RLIMIT_MEMLOCK (limits.conf memlock) or the processes may page"
            },
        ),
    ]
}

fn cpus() -> Vec<Check> {
    let iso = read("/sys/devices/system/cpu/isolated").unwrap_or_default();
    let nohz = read("/sys/devices/system/cpu/nohz_full").unwrap_or_default();
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    let gov: Vec<String> = (0..n)
        .filter_map(|c| {
            read(&format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
        })
        .collect();
    let smt: Vec<String> = (0..n)
        .filter_map(|c| {
            read(&format!(
                "/sys/devices/system/cpu/cpu{c}/topology/thread_siblings_list"
            ))
        })
        .filter(|s| s.contains(',') || s.contains('-'))
        .collect();
    let perf = gov.iter().all(|g| g == "performance");
    vec![
        check(
            "isolated CPUs",
            format!("isolated [{iso}], nohz_full [{nohz}] of {n} CPUs"),
            !iso.is_empty(),
            if iso.is_empty() {
                "none: the RT threads share CPUs with everything else; SCHED_FIFO with sleeping waits is the safe choice"
            } else {
                "pin io and loop there (rt.core) and set rt.isolated = true to allow spinning"
            },
        ),
        check(
            "frequency governor",
            if gov.is_empty() {
                "no cpufreq (virtual machine?)".into()
            } else {
                gov.join(",")
            },
            gov.is_empty() || perf,
            if gov.is_empty() || perf {
                "no frequency ramps to wait for"
            } else {
                "set the governor to performance: ramping up after idle adds wake-up latency"
            },
        ),
        check(
            "SMT siblings",
            if smt.is_empty() {
                "none".into()
            } else {
                smt.join(" ")
            },
            smt.is_empty(),
            if smt.is_empty() {
                "no hyperthread shares a core with an RT thread"
            } else {
                "keep the sibling of an RT core idle (isolate both)"
            },
        ),
    ]
}

/// Free space on /dev/shm against what a rig with logger and designer takes.
fn shared_memory() -> Check {
    use crate::ipc::services::{rig_publishers, shm_free, shm_needed};
    let need = shm_needed(&rig_publishers(true, true));
    let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
    match shm_free() {
        Ok(free) => check(
            "shared memory (/dev/shm)",
            format!(
                "{:.0} MiB free; a rig with logger and designer needs about {:.0} MiB",
                mib(free),
                mib(need)
            ),
            free >= need,
            if free >= need {
                "room for a rig's iceoryx2 services"
            } else {
                "too little: `modalrt up` refuses to start (remount larger: mount -o remount,size=256m /dev/shm)"
            },
        ),
        Err(e) => check(
            "shared memory (/dev/shm)",
            format!("cannot read: {e}"),
            false,
            "iceoryx2 keeps its services in /dev/shm: mount a tmpfs there",
        ),
    }
}

/// Runs every check and `seconds` of timer measurement split over the three floors.
pub fn run(seconds: f64) -> Report {
    let mut checks = vec![preemption(), throttling(), shared_memory()];
    checks.extend(limits());
    checks.extend(cpus());
    let part = seconds.max(0.3) / 3.0;
    let last = std::thread::available_parallelism().map_or(0, |n| n.get() - 1);
    let specs = [
        FloorSpec {
            priority: 0,
            core: None,
            idle_keeper: false,
        },
        FloorSpec {
            priority: 80,
            core: Some(last),
            idle_keeper: false,
        },
        FloorSpec {
            priority: 80,
            core: Some(last),
            idle_keeper: true,
        },
    ];
    let floor: Vec<FloorStats> = specs
        .iter()
        .map(|s| floor::measure(*s, part, 10_000.0))
        .collect();
    let (fifo, kept) = (&floor[1], &floor[2]);
    // the keeper helps if it removes most of the FIFO thread's late wake-ups (or halves p99)
    let helped = (fifo.late_50us > 10 && kept.late_50us * 3 < fifo.late_50us)
        || kept.lateness.p99_ns * 2 < fifo.lateness.p99_ns;
    let virtual_machine = read("/proc/cpuinfo").is_some_and(|c| {
        c.lines()
            .any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor"))
    });
    Report {
        checks,
        floor,
        needs_idle_keeper: helped || virtual_machine,
        virtual_machine,
    }
}

/// The report as text (one screen).
pub fn render(r: &Report) -> String {
    let mut s = String::from("modalrt doctor — real-time readiness of this machine\n\n");
    for c in &r.checks {
        s += &format!(
            "[{:<4}] {:<22} {}\n       {}\n",
            c.verdict, c.name, c.value, c.advice
        );
    }
    s += "\n10 kHz timer floor (absolute sleeps, timer slack 1 ns, no IPC):\n";
    s += "  scheduling                 wake-ups  > 50 µs  > 100 µs  longest run   p50 µs   p99 µs  p99.9 µs   max µs\n";
    for f in &r.floor {
        let name = match (f.spec.priority, f.spec.idle_keeper, f.fifo_granted) {
            (0, _, _) => "SCHED_OTHER".to_string(),
            (_, _, false) => "SCHED_FIFO (refused)".to_string(),
            (p, false, true) => format!("SCHED_FIFO {p}, core {}", f.spec.core.unwrap_or(0)),
            (p, true, true) => format!("FIFO {p} + idle keeper"),
        };
        let l = &f.lateness;
        let us = |v: u64| v as f64 / 1e3;
        s += &format!(
            "  {name:<25} {:>9} {:>8} {:>9} {:>12} {:>8.1} {:>8.1} {:>9.1} {:>8.1}\n",
            f.wakeups,
            f.late_50us,
            f.late_period,
            f.longest_late_run,
            us(l.p50_ns),
            us(l.p99_ns),
            us(l.p999_ns),
            us(l.max_ns)
        );
    }
    s += &format!(
        "\nidle keeper: {}\n",
        match (r.needs_idle_keeper, r.virtual_machine) {
            (true, true) =>
                "keep it (the default) — a virtual machine: its vCPUs halt when idle, and under load the keeper cut the rig's misses 20× in bench/README.md",
            (true, false) =>
                "keep it (the default) — it markedly improved the SCHED_FIFO floor here",
            _ =>
                "not needed here (bare metal, no measured gain): io.rt.idle_keeper = false frees the core's idle time",
        }
    );
    s
}
