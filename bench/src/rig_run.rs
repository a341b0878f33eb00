//! Helpers of the benchmarks that run a whole rig (`deadline`, `link`, `designer`): io's
//! latency summary, its stages, the machine floor measured right after a run, the CPU share
//! of each process of a rig, command-line options.

use modalrt::rt::floor::{self, FloorSpec, FloorStats};
use serde_json::{Value, json};
use std::path::Path;
use std::time::Duration;

/// io's `io_summary.json` in `lat` (null if the run wrote none).
pub fn io_summary(lat: &Path) -> Value {
    std::fs::read_to_string(lat.join("io_summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null)
}

/// (cycles, misses) of a summary.
pub fn cycles_and_misses(summary: &Value) -> (u64, u64) {
    (
        summary["cycles"].as_u64().unwrap_or(0),
        summary["misses"].as_u64().unwrap_or(0),
    )
}

/// What a round of a rig-against-rig comparison reports of io, from its summary in `lat`:
/// cycles, misses, tick jitter p99 and e2e p50 [µs].
pub fn io_round(lat: &Path) -> Value {
    let summary = io_summary(lat);
    let (cycles, misses) = cycles_and_misses(&summary);
    json!({"cycles": cycles, "misses": misses,
           "tick_jitter_p99_us": us(&stage(&summary, "tick_jitter")["p99_ns"]),
           "e2e_p50_us": us(&stage(&summary, "e2e")["p50_ns"])})
}

/// The stage `name` of a summary (null if absent).
pub fn stage(summary: &Value, name: &str) -> Value {
    summary["stages"]
        .as_array()
        .and_then(|a| a.iter().find(|s| s[0] == name))
        .map(|s| s[1].clone())
        .unwrap_or(Value::Null)
}

/// The machine's own floor for `seconds`: a bare SCHED_FIFO 80 thread at 10 kHz, unpinned.
pub fn floor_for(seconds: f64) -> FloorStats {
    floor::measure(
        FloorSpec {
            priority: 80,
            core: None,
            idle_keeper: false,
        },
        seconds,
        10_000.0,
    )
}

/// A 10 kHz rig file of the thesis beam with a seeded random stack disturbance, named `rig`,
/// in `dir`: `top` after the rig's first lines, `io` in `[io]`, `lp` in `[loop]`.
pub fn rig_file(dir: &Path, rig: &str, (top, io, lp): (&str, &str, &str)) -> std::path::PathBuf {
    let beam = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/beam.toml");
    let text = format!(
        "rig = \"{rig}\"\nbeam = \"{}\"\nrate_hz = 10000.0\n{top}\n[io]\n{io}\ndisturbance = {{ kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 7 }}\n[loop]\n{lp}\n",
        beam.display()
    );
    let p = dir.join(format!("{rig}.toml"));
    std::fs::write(&p, text).expect("write the rig file");
    p
}

/// The number after `key` on the command line, `default` if absent or unreadable, clamped.
pub fn num_arg<T: std::str::FromStr + PartialOrd + Copy>(
    args: &[String],
    key: &str,
    default: T,
    (lo, hi): (T, T),
) -> T {
    let v = arg(args, key)
        .and_then(|s| s.parse().ok())
        .unwrap_or(default);
    if v < lo {
        lo
    } else if v > hi {
        hi
    } else {
        v
    }
}

/// The median of some numbers (NaN if none).
pub fn median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The value after `key` on the command line.
pub fn arg<'a>(args: &'a [String], key: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == key)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

/// A JSON number of nanoseconds in µs (0 if absent).
pub fn us(v: &Value) -> f64 {
    v.as_f64().unwrap_or(0.0) / 1e3
}

/// Pids of the rig's `modalrt-*` processes by program name.
pub fn rig_processes(rig: &str) -> Vec<(String, u32)> {
    let mut p = modalrt::runtime::shared::procs::rig_processes(rig);
    p.retain(|(name, _)| name.starts_with("modalrt-"));
    p
}

/// utime + stime of `pid` [clock ticks].
pub fn cpu_ticks(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// CPU share of each rig process over `window` (1.0 = one core).
pub fn cpu_over(rig: &str, window: Duration) -> Value {
    let procs = rig_processes(rig);
    let before: Vec<_> = procs.iter().map(|(_, p)| cpu_ticks(*p)).collect();
    std::thread::sleep(window);
    // SAFETY: sysconf has no preconditions
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let mut m = serde_json::Map::new();
    for ((name, pid), b) in procs.iter().zip(before) {
        if let (Some(b), Some(a)) = (b, cpu_ticks(*pid)) {
            m.insert(
                name.clone(),
                json!((a - b) as f64 / hz / window.as_secs_f64()),
            );
        }
    }
    Value::Object(m)
}
