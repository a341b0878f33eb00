//! Shared helpers of the modalrt benchmarks: timing loops and the machine description.

pub mod machine;
pub mod rig_run;

use std::time::Instant;

/// Timing summary of repeated runs, in nanoseconds per run.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Timing {
    /// Fastest run.
    pub min_ns: f64,
    /// Median run.
    pub median_ns: f64,
    /// Slowest run.
    pub max_ns: f64,
    /// Runs measured.
    pub runs: usize,
}

/// Runs `f` `runs` times (after one warm-up) and summarises the wall time per run divided by
/// `per` (e.g. the steps inside one run).
pub fn time<F: FnMut()>(runs: usize, per: u64, mut f: F) -> Timing {
    f();
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_nanos() as f64 / per as f64
        })
        .collect();
    t.sort_by(f64::total_cmp);
    Timing {
        min_ns: t[0],
        median_ns: t[t.len() / 2],
        max_ns: t[t.len() - 1],
        runs,
    }
}
