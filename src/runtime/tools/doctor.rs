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

/// A thread's (comm, policy, rt priority, kernel thread) from its `stat`.
fn thread_sched(stat: &str) -> Option<(String, u32, u32, bool)> {
    let (open, close) = (stat.find('(')?, stat.rfind(')')?);
    let comm = stat.get(open + 1..close)?.to_string();
    let f: Vec<&str> = stat.get(close + 2..)?.split_whitespace().collect();
    // after the comm: state is field 3, flags 9, rt_priority 40, policy 41 (1-based)
    let flags: u64 = f.get(6)?.parse().ok()?;
    let prio: u32 = f.get(37)?.parse().ok()?;
    let policy: u32 = f.get(38)?.parse().ok()?;
    Some((comm, policy, prio, flags & 0x0020_0000 != 0))
}

/// The CPUs in a `Cpus_allowed_list` such as `0-3,6`.
fn cpu_list(s: &str) -> Vec<usize> {
    s.trim()
        .split(',')
        .filter_map(|r| match r.split_once('-') {
            Some((a, b)) => Some((a.parse().ok()?..=b.parse().ok()?).collect::<Vec<usize>>()),
            None => Some(vec![r.parse().ok()?]),
        })
        .flatten()
        .collect()
}

/// Other processes' SCHED_FIFO / SCHED_RR threads that may run on `cpu` (where io and the
/// loop go by default): they preempt the rig's real-time threads or share their priority band.
fn fifo_threads(cpu: usize) -> Check {
    let me = std::process::id().to_string();
    let (mut user, mut kernel) = (Vec::new(), 0usize);
    let pids = std::fs::read_dir("/proc").into_iter().flatten().flatten();
    for p in pids.filter(|p| {
        p.file_name()
            .to_string_lossy()
            .bytes()
            .all(|b| b.is_ascii_digit())
    }) {
        let pid = p.file_name().to_string_lossy().into_owned();
        if pid == me {
            continue;
        }
        let tasks = std::fs::read_dir(p.path().join("task"))
            .into_iter()
            .flatten()
            .flatten();
        for t in tasks {
            let Some((comm, policy, prio, kthread)) =
                std::fs::read_to_string(t.path().join("stat"))
                    .ok()
                    .and_then(|s| thread_sched(&s))
            else {
                continue;
            };
            let allowed = std::fs::read_to_string(t.path().join("status"))
                .ok()
                .and_then(|s| {
                    s.lines()
                        .find_map(|l| l.strip_prefix("Cpus_allowed_list:").map(cpu_list))
                })
                .unwrap_or_default();
            if !(policy == 1 || policy == 2) || !allowed.contains(&cpu) {
                continue;
            }
            if kthread {
                kernel += 1;
            } else if user.len() < 20 {
                user.push(format!(
                    "{comm} (pid {pid}, {} {prio})",
                    if policy == 1 { "FIFO" } else { "RR" }
                ));
            }
        }
    }
    let value = if user.is_empty() {
        format!("none on CPU {cpu} ({kernel} kernel threads, such as migration/{cpu})")
    } else {
        format!(
            "on CPU {cpu}: {} (and {kernel} kernel threads)",
            user.join(", ")
        )
    };
    check(
        "other real-time threads",
        value,
        user.is_empty(),
        if user.is_empty() {
            "io and the loop have their priority band to themselves"
        } else {
            "these preempt io (80) and the loop (70) or share their band: stop them, or move the rig ([io.rt] core, placement)"
        },
    )
}

/// Runs every check and `seconds` of timer measurement split over the three floors.
pub fn run(seconds: f64) -> Report {
    let last_cpu = std::thread::available_parallelism().map_or(0, |n| n.get() - 1);
    let mut checks = vec![
        preemption(),
        throttling(),
        shared_memory(),
        fifo_threads(last_cpu),
    ];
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

/// Where `modalrt doctor` keeps the floor it measured (`$XDG_CACHE_HOME` or `~/.cache`).
fn floor_file() -> Option<std::path::PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(std::path::PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".cache")))?;
    Some(base.join("modalrt").join("floor.json"))
}

/// Keeps the SCHED_FIFO floor of a report for the verdicts of the runs after it.
pub fn save_floor(r: &Report) {
    let (Some(f), Some(path)) = (r.floor.get(1), floor_file()) else {
        return;
    };
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let body = serde_json::json!({"miss_fraction": f.miss_fraction(), "unix_s": now});
    if let Some(d) = path.parent() {
        let _ = std::fs::create_dir_all(d);
    }
    let _ = std::fs::write(path, body.to_string());
}

/// The floor `modalrt doctor` measured within the hour: (miss fraction, "doctor, N min ago").
pub fn saved_floor() -> Option<(f64, String)> {
    let v: serde_json::Value =
        serde_json::from_str(&crate::model::config::read_text(&floor_file()?, 4096).ok()?).ok()?;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_secs();
    let age = now.checked_sub(v["unix_s"].as_u64()?)?;
    let f = v["miss_fraction"]
        .as_f64()
        .filter(|f| f.is_finite() && *f >= 0.0)?;
    (age < 3600).then(|| (f, format!("doctor, {} min ago", age / 60)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_threads_policy_priority_and_cpus_are_read_from_proc() {
        // fields 3 … 41 of a SCHED_FIFO 80 user thread whose name has spaces and parentheses
        let mut f = vec!["0"; 39];
        (f[0], f[6], f[37], f[38]) = ("S", "4194560", "80", "1");
        let stat = format!("4242 (modalrt io (x)) {}", f.join(" "));
        assert_eq!(
            thread_sched(&stat),
            Some(("modalrt io (x)".into(), 1, 80, false))
        );
        f[6] = "2097152"; // PF_KTHREAD
        let stat = format!("7 (migration/0) {}", f.join(" "));
        assert!(thread_sched(&stat).unwrap().3, "a kernel thread");
        assert_eq!(cpu_list("0-2,5\n"), vec![0, 1, 2, 5]);
        assert!(fifo_threads(0).value.contains("CPU 0"));
    }
}
