//! The `[designer]` table of a rig file: present, `modalrt up` starts `modalrt-designer` (under
//! `supervise.designer`, `restart` by default) and these are its defaults.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The excitation signal of an identification through the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IdentSignal {
    /// Band-limited random on every actuator at once, mutually uncorrelated (one segment).
    #[default]
    Random,
    /// A logarithmic sweep on one actuator at a time (one segment per actuator).
    Sweep,
    /// A Schroeder multisine on one actuator at a time (one segment per actuator).
    Multisine,
}

impl std::str::FromStr for IdentSignal {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "random" => Ok(IdentSignal::Random),
            "sweep" => Ok(IdentSignal::Sweep),
            "multisine" => Ok(IdentSignal::Multisine),
            o => Err(format!("signal '{o}' is not random, sweep or multisine")),
        }
    }
}

/// The designer process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DesignerConfig {
    /// State directory; relative to the rig file's directory; default: `<run dir>/designer`.
    pub state_dir: Option<PathBuf>,
    /// Total excitation time of an identification [s].
    pub identify_seconds: f64,
    /// Identification signal.
    pub signal: IdentSignal,
    /// Excitation per actuator: RMS (random, multisine) or peak (sweep) [V].
    pub amplitude_v: f64,
    /// Excitation band [Hz].
    pub f_min_hz: f64,
    /// Excitation band [Hz].
    pub f_max_hz: f64,
    /// Samples discarded after each start of an excitation or a parameter switch [s].
    pub settle_s: f64,
    /// Welch segment length [samples] (a power of two).
    pub nperseg: usize,
    /// After an excitation ends, wait this long before recording without one [s] (about five
    /// decay times of the slowest mode).
    pub quiet_s: f64,
    /// An identification first records the rig driven by the stack alone this long, for the
    /// stack → output columns (whole periods of a multisine disturbance) [s]; 0: those columns
    /// come from the excited record, where the stack is a weak input beside the excitation.
    pub stack_seconds: f64,
    /// Live data recorded before and again after a switch to verify it [s].
    pub verify_seconds: f64,
    /// Welch segment of the verification's stack → acc estimate [samples] (a power of two;
    /// long, for the lightly damped first mode).
    pub verify_nperseg: usize,
    /// Roll back when a target mode's measured peak change is worse than predicted by more
    /// than this [dB].
    pub margin_db: f64,
    /// Roll back when more than this fraction of samples saturates an actuator.
    pub max_saturated: f64,
    /// Excitation lease [ms of samples]: the loop stops exciting this long after the last
    /// renewal (≤ 1000).
    pub lease_ms: f64,
}

impl Default for DesignerConfig {
    fn default() -> Self {
        DesignerConfig {
            state_dir: None,
            identify_seconds: 30.0,
            signal: IdentSignal::Random,
            amplitude_v: 1.0,
            f_min_hz: 2.0,
            f_max_hz: 1000.0,
            settle_s: 0.5,
            nperseg: 16384,
            quiet_s: 8.0,
            stack_seconds: 13.2,
            verify_seconds: 20.0,
            verify_nperseg: 32768,
            margin_db: 3.0,
            max_saturated: 1e-3,
            lease_ms: 200.0,
        }
    }
}

fn within(what: &str, v: f64, lo: f64, hi: f64) -> Result<(), String> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(format!(
            "designer.{what} = {} must be in [{lo}, {hi}]",
            crate::num::Num(v)
        ))
    }
}

impl DesignerConfig {
    /// Checks every value against the rig rate and actuator limit.
    pub fn validate(&self, rate_hz: f64, max_actuator_v: f64) -> Result<(), String> {
        within("identify_seconds", self.identify_seconds, 1.0, 3600.0)?;
        within("amplitude_v", self.amplitude_v, 1e-6, max_actuator_v)?;
        within("f_min_hz", self.f_min_hz, 1e-3, rate_hz / 2.0)?;
        within("f_max_hz", self.f_max_hz, self.f_min_hz, rate_hz / 2.0)?;
        within("settle_s", self.settle_s, 0.0, 60.0)?;
        within("quiet_s", self.quiet_s, 0.0, 600.0)?;
        within("stack_seconds", self.stack_seconds, 0.0, 3600.0)?;
        within("verify_seconds", self.verify_seconds, 1.0, 3600.0)?;
        within("margin_db", self.margin_db, 0.0, 60.0)?;
        within("max_saturated", self.max_saturated, 0.0, 1.0)?;
        within("lease_ms", self.lease_ms, 10.0, 1000.0)?;
        for (what, n) in [
            ("nperseg", self.nperseg),
            ("verify_nperseg", self.verify_nperseg),
        ] {
            if !(n.is_power_of_two() && (256..=1 << 20).contains(&n)) {
                return Err(format!(
                    "designer.{what} = {n} must be a power of two in [256, 2^20]"
                ));
            }
        }
        Ok(())
    }
}
