//! Helpers of the benchmarks that run a whole rig (`deadline`, `link`): io's latency summary,
//! its stages, the machine floor measured right after a run, command-line options.

use modalrt::rt::floor::{self, FloorSpec, FloorStats};
use serde_json::Value;
use std::path::Path;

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
