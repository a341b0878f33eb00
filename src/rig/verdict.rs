//! The thresholds of a run's verdict (`[verdict]` in the rig file; the verdict itself is
//! [`crate::runtime::supervisor::verdict`]).

use serde::{Deserialize, Serialize};

/// Thresholds (`[verdict]` in the rig file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerdictConfig {
    /// Deadline misses per sample above which a real-time run is degraded.
    pub miss_degraded: f64,
    /// … and above which it is invalid (the loop did not run as designed).
    pub miss_invalid: f64,
}

impl Default for VerdictConfig {
    fn default() -> Self {
        VerdictConfig {
            miss_degraded: 1e-4,
            miss_invalid: 1e-2,
        }
    }
}

impl VerdictConfig {
    /// Both fractions in [0, 1], degraded ≤ invalid.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
        if !(ok(self.miss_degraded) && ok(self.miss_invalid))
            || self.miss_degraded > self.miss_invalid
        {
            return Err(format!(
                "verdict: miss_degraded {} ≤ miss_invalid {}, both in [0, 1]",
                self.miss_degraded, self.miss_invalid
            ));
        }
        Ok(())
    }
}
