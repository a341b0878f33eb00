//! The runtime configuration of a rig (`configs/sim.toml`): its name (which scopes every IPC
//! service), the beam model, the sample clock, and the settings of each process.

use crate::control::params::ParamLimits;
use crate::model::config::{BeamConfig, ConfigError};
use crate::rt::{RtSettings, WaitStrategy};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Disturbance driven into the stack by the simulated backend (seeded where random).
pub use crate::frf::excite::StreamSpec as Disturbance;

/// An excitation the loop adds to one actuator (identification through the loop).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Excitation {
    /// Actuator, 1-based.
    pub actuator: usize,
    /// The signal.
    pub signal: Disturbance,
}

/// A workspace binary (`modalrt-io`, `modalrt-loop`, …) next to the running executable (or up
/// to two directories above it, for test and bench binaries under `target/<profile>/deps`).
pub fn service_binary(name: &str) -> Result<PathBuf, String> {
    let me = std::env::current_exe().map_err(|e| e.to_string())?;
    let dir = me.parent().ok_or("no executable directory")?;
    for d in [dir.to_path_buf(), dir.join(".."), dir.join("../..")] {
        let p = d.join(name);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(format!(
        "{name} not found next to {} — build the workspace: cargo build --release --workspace",
        me.display()
    ))
}

/// What io does when the command answering the previous sample has not arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MissPolicy {
    /// Hold the previous output.
    #[default]
    Hold,
    /// Output zero.
    Zero,
}

/// The io process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IoConfig {
    /// `sim` (the simulated beam); `crio` comes with the cRIO link.
    pub backend: String,
    /// RT settings of the clock thread.
    pub rt: RtSettings,
    /// How the sample clock waits.
    pub wait: WaitStrategy,
    /// Output on a missed command.
    pub miss_policy: MissPolicy,
    /// Consecutive misses after which the watchdog ramps the actuators to zero.
    pub watchdog_misses: u32,
    /// Length of that ramp [samples].
    pub watchdog_ramp_samples: u32,
    /// Lockstep: how long to wait for a command before counting a miss [ms].
    pub lockstep_timeout_ms: u64,
    /// Stack disturbance.
    pub disturbance: Disturbance,
}

impl Default for IoConfig {
    fn default() -> Self {
        IoConfig {
            backend: "sim".into(),
            rt: RtSettings::default(),
            wait: WaitStrategy::Spin,
            miss_policy: MissPolicy::Hold,
            watchdog_misses: 20,
            watchdog_ramp_samples: 50,
            lockstep_timeout_ms: 20,
            disturbance: Disturbance::None,
        }
    }
}

/// The loop process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// RT settings of the cycle thread.
    pub rt: RtSettings,
    /// Limits a parameter set must respect.
    pub limits: ParamLimits,
    /// Enable ramp [ms].
    pub enable_ramp_ms: f64,
    /// Optional excitation added to one actuator after the controllers.
    pub excitation: Option<Excitation>,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            rt: RtSettings::default(),
            limits: ParamLimits::default(),
            enable_ramp_ms: 10.0,
            excitation: None,
        }
    }
}

/// A rig's runtime configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// Rig name: services are `modalrt/<rig>/…`.
    pub rig: String,
    /// Beam model file, relative to this file; absent: the built-in thesis rig.
    #[serde(default)]
    pub beam: Option<PathBuf>,
    /// Sample rate [Hz] (overrides the beam file's `sim.rate_hz`).
    pub rate_hz: f64,
    /// Status publication rate [Hz].
    #[serde(default = "default_status_hz")]
    pub status_hz: f64,
    /// io.
    #[serde(default)]
    pub io: IoConfig,
    /// loop.
    #[serde(default, rename = "loop")]
    pub control: LoopConfig,
}

fn default_status_hz() -> f64 {
    10.0
}

impl RigConfig {
    /// Reads and checks a rig file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: name.clone(),
            source,
        })?;
        let mut c: RigConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: name.clone(),
            message: e.to_string(),
        })?;
        if let Some(b) = &c.beam
            && b.is_relative()
        {
            c.beam = Some(path.parent().unwrap_or(Path::new(".")).join(b));
        }
        c.validate()?;
        Ok(c)
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.rig.is_empty()
            || !self
                .rig
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return bad(format!(
                "rig name '{}' must be non-empty [A-Za-z0-9_-]",
                self.rig
            ));
        }
        if !(self.rate_hz > 0.0 && self.rate_hz <= 100_000.0) {
            return bad(format!("rate_hz {} must be in (0, 100000]", self.rate_hz));
        }
        if !(self.status_hz > 0.0 && self.status_hz <= 1000.0) {
            return bad("status_hz must be in (0, 1000]".into());
        }
        if self.io.backend != "sim" {
            return bad(format!(
                "io.backend '{}' is not available (sim)",
                self.io.backend
            ));
        }
        if self.io.watchdog_misses == 0 {
            return bad("io.watchdog_misses must be ≥ 1".into());
        }
        Ok(())
    }

    /// The beam model with `sim.rate_hz` set to the rig rate.
    pub fn beam_config(&self) -> Result<BeamConfig, ConfigError> {
        let mut b = BeamConfig::load(self.beam.as_deref())?;
        b.sim.rate_hz = self.rate_hz;
        b.validate()?;
        Ok(b)
    }

    /// Reads a rig file, optionally under another rig name (the `--rig` of every process).
    pub fn load_as(path: &Path, rig: Option<&str>) -> Result<Self, ConfigError> {
        let c = Self::load(path)?;
        match rig {
            Some(r) => {
                let c = c.with_rig(r);
                c.validate()?;
                Ok(c)
            }
            None => Ok(c),
        }
    }

    /// A copy under another rig name (tests run rigs in parallel).
    pub fn with_rig(&self, rig: &str) -> Self {
        let mut c = self.clone();
        c.rig = rig.to_string();
        c
    }
}
