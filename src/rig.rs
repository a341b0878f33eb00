//! The runtime configuration of a rig (`configs/sim.toml`): its name (which scopes every IPC
//! service), the beam model, the sample clock, and the settings of each process.

use crate::control::kernel::MAX_CHANNELS;
use crate::control::params::ParamLimits;
use crate::model::config::{BeamConfig, ConfigError};
use crate::rt::{RtSettings, WaitStrategy};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Disturbance driven into the stack by the simulated backend (seeded where random).
pub use crate::frf::excite::StreamSpec as Disturbance;
pub use bridge::{BridgeConfig, MAX_BLOCK as BRIDGE_MAX_BLOCK, check_endpoint};
pub use designer::{DesignerConfig, IdentSignal};
pub use verdict::VerdictConfig;

mod bridge;
mod designer;
mod verdict;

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

/// The default parameters of each disturbance kind (`none`, `random`, `sweep`, `impulse`): the
/// `--disturbance` override of `modalrt up` and `modalrt-io`.
pub fn disturbance_kind(kind: &str) -> Result<Disturbance, String> {
    Ok(match kind {
        "none" => Disturbance::None,
        "random" => Disturbance::Random {
            rms: 0.2,
            f_min: 1.0,
            f_max: 1000.0,
            seed: 7,
        },
        "sweep" => Disturbance::Sweep {
            f_start: 1.0,
            f_stop: 1000.0,
            duration_s: 20.0,
            amplitude: 0.5,
        },
        "multisine" => Disturbance::Multisine {
            rms: 0.2,
            f_min: 1.0,
            f_max: 1000.0,
            period_s: 3.2768,
        },
        "impulse" => Disturbance::Impulse {
            amplitude: 5.0,
            period_s: 2.0,
            width: 5,
        },
        other => {
            return Err(format!(
                "unknown disturbance '{other}' (none, random, multisine, sweep, impulse)"
            ));
        }
    })
}

/// How the loop waits for each sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum LoopWait {
    /// Block on the iceoryx2 event io notifies after publishing each sample (default).
    #[default]
    Event,
    /// Busy-poll the sample subscriber (isolated cores only with SCHED_FIFO).
    Spin,
    /// Block on the event until `spin_us` before the next sample is due, then busy-poll for at
    /// most `spin_us` (a bounded duty cycle: never 100 %).
    SpinThenEvent {
        /// Spin window before each expected sample [µs].
        spin_us: u64,
    },
}

impl LoopWait {
    /// Whether the thread runs 100 % of the time.
    pub fn spins_always(&self) -> bool {
        matches!(self, LoopWait::Spin)
    }
}

/// The RT settings io and the loop get by default: SCHED_FIFO, memory locked, timer slack
/// 1 ns; io keeps its CPU awake with a SCHED_IDLE keeper (cores come from [`Placement`]).
/// Where SCHED_FIFO is not permitted the process warns once and runs SCHED_OTHER. Priorities:
/// io 80; the loop [`LOOP_PRIORITY_EVENT`] above io when it waits on io's event (it then runs
/// the moment io notifies, instead of after io has gone back to sleep: measured in
/// bench/README.md, *Latency budget*), [`LOOP_PRIORITY_SPIN`] below io when it spins (a spinner
/// above io on io's CPU would hold off io's clock).
fn default_rt(priority: u8, idle_keeper: bool) -> RtSettings {
    RtSettings {
        priority,
        lock_memory: true,
        idle_keeper,
        ..RtSettings::default()
    }
}

/// Where io and the loop run when their `rt.core` is not given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Placement {
    /// Both on the last CPU: io's wake-up of the loop is local, not a (virtualised)
    /// inter-processor interrupt (default; measured best in bench/README.md).
    #[default]
    SharedCpu,
    /// io on the last CPU, the loop on the one before.
    SeparateCpus,
    /// No pinning (the scheduler decides).
    Any,
}

impl Placement {
    /// (io core, loop core) on a machine whose highest CPU id is `last`.
    pub fn cores(self, last: usize) -> (Option<usize>, Option<usize>) {
        match self {
            Placement::SharedCpu => (Some(last), Some(last)),
            Placement::SeparateCpus => (Some(last), Some(last.saturating_sub(1))),
            Placement::Any => (None, None),
        }
    }
}

/// The highest CPU id this process may run on.
pub fn last_cpu() -> usize {
    core_affinity::get_core_ids()
        .unwrap_or_default()
        .iter()
        .map(|c| c.id)
        .max()
        .unwrap_or(0)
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

/// The hardware behind io, chosen by `kind` (`[io] backend = { kind = "sim" }`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum BackendConfig {
    /// The simulated beam of the rig's beam file, ticked by io's clock (real time or lockstep).
    #[default]
    Sim,
    /// An I/O box over the cRIO link (`docs/crio-protocol.md`); the box owns the tick.
    Crio {
        /// The box's control address.
        #[serde(default = "default_crio_address")]
        address: String,
        /// `modalrt up` starts `modalrt-crio-emu` (the rig's beam behind the link) there;
        /// false: a real box.
        #[serde(default = "default_true")]
        emulator: bool,
        /// Analog input resolution of the box [bits].
        #[serde(default = "default_ai_bits")]
        ai_bits: u8,
        /// Input and output range ± [V].
        #[serde(default = "default_range_v")]
        range_v: f64,
        /// Extra arguments for `modalrt-crio-emu` (faults: `["--drop", "0.01"]`, …).
        #[serde(default)]
        emulator_args: Vec<String>,
        /// Per-channel calibration on top of the converter's volts (protocol § 4), by channel
        /// name: `{ acc = { gain = 0.1, zero = 0.002 } }` (v = gain · (raw − zero); default 1
        /// and 0 V).
        #[serde(default)]
        calibration: std::collections::BTreeMap<String, ChannelCalibration>,
        /// Failed reconnection attempts in a row (connect, handshake, or a session lost before
        /// it delivered 1000 frames) after which io gives up and exits 1.
        #[serde(default = "default_max_reconnects")]
        max_reconnects: u32,
        /// Wait before the second attempt in a row [ms]; doubles with each, at most 2 s.
        #[serde(default = "default_reconnect_backoff_ms")]
        reconnect_backoff_ms: u64,
    },
}

/// One channel's calibration over the cRIO link: v = gain · (raw − zero).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelCalibration {
    /// Zero point [V], subtracted from the converter's value.
    #[serde(default)]
    pub zero: f64,
    /// Gain after the zero point (≠ 0).
    #[serde(default = "default_gain")]
    pub gain: f64,
}

fn default_gain() -> f64 {
    1.0
}

fn default_max_reconnects() -> u32 {
    10
}

fn default_reconnect_backoff_ms() -> u64 {
    100
}

fn default_crio_address() -> String {
    "127.0.0.1:47800".into()
}

fn default_true() -> bool {
    true
}

fn default_ai_bits() -> u8 {
    16
}

fn default_range_v() -> f64 {
    10.0
}

/// Channel counts of a rig: what every process sizes its buffers and checks parameter sets by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Channels {
    /// Piezo actuators driven by the loop.
    pub actuators: usize,
    /// Piezo sensors read by the loop.
    pub sensors: usize,
}

/// What the supervisor (`modalrt up`) does when a process exits before the run ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RestartPolicy {
    /// Start it again (after a back-off, up to `max_restarts`).
    Restart,
    /// Stop the whole rig.
    Stop,
}

/// The `[supervise]` table: a restart policy per process, a restart limit and a back-off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuperviseConfig {
    /// io owns the sample clock and the actuators' safe state: only `stop`.
    pub io: RestartPolicy,
    /// The loop: `restart` (default) comes back with the last active parameter set.
    #[serde(rename = "loop")]
    pub control: RestartPolicy,
    /// The logger: `restart` (default) appends to the same log, with one explicit gap.
    pub logger: RestartPolicy,
    /// The designer: `restart` (default) goes on from its state directory.
    pub designer: RestartPolicy,
    /// The Zenoh bridge: `restart` (default); remote readers see one gap.
    pub bridge: RestartPolicy,
    /// Restarts allowed per process in one run; one more stops the rig with an error.
    pub max_restarts: u32,
    /// Back-off before the first restart [ms]; doubles with each restart of the same process.
    pub backoff_ms: u64,
    /// Longest back-off [ms].
    pub max_backoff_ms: u64,
}

impl Default for SuperviseConfig {
    fn default() -> Self {
        SuperviseConfig {
            io: RestartPolicy::Stop,
            control: RestartPolicy::Restart,
            logger: RestartPolicy::Restart,
            designer: RestartPolicy::Restart,
            bridge: RestartPolicy::Restart,
            max_restarts: 5,
            backoff_ms: 100,
            max_backoff_ms: 2000,
        }
    }
}

impl SuperviseConfig {
    fn validate(&self) -> Result<(), String> {
        if self.io != RestartPolicy::Stop {
            return Err("supervise.io must be \"stop\": io owns the sample clock (a new io would restart seq at 0) and the actuators' safe state".into());
        }
        if self.max_restarts > 1000 {
            return Err(format!(
                "supervise.max_restarts {} must be ≤ 1000",
                self.max_restarts
            ));
        }
        if self.backoff_ms > 60_000
            || self.max_backoff_ms > 60_000
            || self.backoff_ms > self.max_backoff_ms
        {
            return Err("supervise: backoff_ms ≤ max_backoff_ms ≤ 60000 required".into());
        }
        Ok(())
    }
}

/// The io process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IoConfig {
    /// The hardware: `{ kind = "sim" }` (the simulated beam); the cRIO link comes next.
    pub backend: BackendConfig,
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
    /// Lockstep: how long to wait for a command before counting a miss [ms]. Generous: a
    /// lockstep miss must mean a loop that is gone or hung, never a loaded host (a restarted
    /// loop answers the sample io waits on, so a kill costs no miss).
    pub lockstep_timeout_ms: u64,
    /// Stack disturbance.
    pub disturbance: Disturbance,
}

impl Default for IoConfig {
    fn default() -> Self {
        IoConfig {
            backend: BackendConfig::Sim,
            rt: default_rt(80, true),
            wait: WaitStrategy::Sleep,
            miss_policy: MissPolicy::Hold,
            watchdog_misses: 20,
            watchdog_ramp_samples: 50,
            lockstep_timeout_ms: 2000,
            disturbance: Disturbance::None,
        }
    }
}

/// The loop's default SCHED_FIFO priority when it waits on io's event: above io's 80.
pub const LOOP_PRIORITY_EVENT: u8 = 85;
/// The loop's default SCHED_FIFO priority when it spins (`spin_then_event`): below io's 80.
pub const LOOP_PRIORITY_SPIN: u8 = 70;

/// The loop process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "LoopToml")]
pub struct LoopConfig {
    /// RT settings of the cycle thread.
    pub rt: RtSettings,
    /// How the cycle thread waits for samples.
    pub wait: LoopWait,
    /// Limits a parameter set must respect.
    pub limits: ParamLimits,
    /// Enable ramp [ms].
    pub enable_ramp_ms: f64,
    /// Optional excitation added to one actuator after the controllers.
    pub excitation: Option<Excitation>,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopToml::default().into()
    }
}

/// `[loop]` as written: without an `rt` table, the loop's priority follows its wait.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct LoopToml {
    rt: Option<RtSettings>,
    wait: LoopWait,
    limits: ParamLimits,
    enable_ramp_ms: f64,
    excitation: Option<Excitation>,
}

impl Default for LoopToml {
    fn default() -> Self {
        LoopToml {
            rt: None,
            wait: LoopWait::Event,
            limits: ParamLimits::default(),
            enable_ramp_ms: 10.0,
            excitation: None,
        }
    }
}

impl From<LoopToml> for LoopConfig {
    fn from(t: LoopToml) -> Self {
        let priority = match t.wait {
            LoopWait::Event => LOOP_PRIORITY_EVENT,
            LoopWait::Spin | LoopWait::SpinThenEvent { .. } => LOOP_PRIORITY_SPIN,
        };
        LoopConfig {
            rt: t.rt.unwrap_or_else(|| default_rt(priority, false)),
            wait: t.wait,
            limits: t.limits,
            enable_ramp_ms: t.enable_ramp_ms,
            excitation: t.excitation,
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
    /// Restart policies of `modalrt up`.
    #[serde(default)]
    pub supervise: SuperviseConfig,
    /// Channel counts; for the simulated backend they are read from the beam file at load
    /// (and must match it when given).
    #[serde(default)]
    pub channels: Option<Channels>,
    /// Where io and the loop run unless their `rt.core` says otherwise.
    #[serde(default)]
    pub placement: Placement,
    /// The designer process (`modalrt up` starts it when present).
    #[serde(default)]
    pub designer: Option<DesignerConfig>,
    /// The Zenoh bridge to other machines (`modalrt up` starts it when present).
    #[serde(default)]
    pub bridge: Option<BridgeConfig>,
    /// The thresholds of a run's verdict (`up`, `demo`).
    #[serde(default)]
    pub verdict: VerdictConfig,
    /// Stamp every stage of the round trip for the latency budget ([`crate::rt::budget`]);
    /// false: only the round trip itself (tick → command in io, two stamps io takes anyway),
    /// which saves three clock reads on the path (≈ 80 ns here, bench/README.md).
    #[serde(default = "yes")]
    pub latency_budget: bool,
}

fn default_status_hz() -> f64 {
    10.0
}

fn yes() -> bool {
    true
}

impl RigConfig {
    /// Reads and checks a rig file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = crate::model::config::read_text(path, crate::model::config::MAX_TOML_BYTES)
            .map_err(|source| ConfigError::Io {
                path: name.clone(),
                source,
            })?;
        Self::from_toml_str(&text, &name, path.parent().unwrap_or(Path::new(".")))
    }

    /// Parses and checks rig TOML; `origin` names it in errors, relative paths in it are
    /// relative to `base`.
    pub fn from_toml_str(text: &str, origin: &str, base: &Path) -> Result<Self, ConfigError> {
        let mut c: RigConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            message: crate::model::config::toml_error(&e, text),
        })?;
        if let Some(b) = &c.beam
            && b.is_relative()
        {
            c.beam = Some(base.join(b));
        }
        if let Some(d) = c.designer.as_mut()
            && let Some(s) = d.state_dir.as_ref().filter(|s| s.is_relative())
        {
            d.state_dir = Some(base.join(s));
        }
        if let Some(b) = c.bridge.as_mut()
            && let Some(p) = b.credentials.as_ref().filter(|p| p.is_relative())
        {
            b.credentials = Some(base.join(p));
        }
        c.resolve_channels().map_err(|e| e.in_file(origin))?;
        c.resolve_placement(last_cpu());
        c.validate().map_err(|e| e.in_file(origin))?;
        Ok(c)
    }

    /// Gives io and the loop the cores of the placement where their `rt.core` is unset.
    pub fn resolve_placement(&mut self, last: usize) {
        let (io, lp) = self.placement.cores(last);
        self.io.rt.core = self.io.rt.core.or(io);
        self.control.rt.core = self.control.rt.core.or(lp);
        if self.placement == Placement::Any && self.io.rt.core.is_none() {
            self.io.rt.idle_keeper = false; // the default keeper has no core to keep
        }
    }

    /// Fills in (or checks) the channel counts from the backend's description of the rig.
    fn resolve_channels(&mut self) -> Result<(), ConfigError> {
        let from_backend = match self.io.backend {
            // the beam file describes the structure behind either backend
            BackendConfig::Sim | BackendConfig::Crio { .. } => {
                let b = BeamConfig::load(self.beam.as_deref())?;
                Channels {
                    actuators: b.patches.len(),
                    sensors: b.patches.len(),
                }
            }
        };
        match self.channels {
            Some(c) if c != from_backend => Err(ConfigError::Invalid(format!(
                "channels = {c:?} but the beam file has {} patch pairs",
                from_backend.actuators
            ))),
            _ => {
                self.channels = Some(from_backend);
                Ok(())
            }
        }
    }

    /// The rig's channel counts (resolved by [`RigConfig::load`]).
    pub fn channels(&self) -> Channels {
        self.channels.unwrap_or(Channels {
            actuators: 0,
            sensors: 0,
        })
    }

    /// Points a cRIO backend at `address` (`--crio-address`), checked as the file's would be.
    pub fn set_crio_address(&mut self, address: &str) -> Result<(), ConfigError> {
        let BackendConfig::Crio { address: a, .. } = &mut self.io.backend else {
            return Err(ConfigError::Invalid(
                "--crio-address: the rig's io.backend is not a cRIO link".into(),
            ));
        };
        *a = address.to_string();
        self.validate_crio()
    }

    /// A loop that spins may not run above io's priority where it can share io's CPU: it
    /// would hold off io's clock (and io's watchdog) for as long as it spins.
    fn check_priorities(&self) -> Result<(), ConfigError> {
        let (io, lp) = (&self.io.rt, &self.control.rt);
        let apart = matches!((io.core, lp.core), (Some(a), Some(b)) if a != b);
        if self.control.wait != LoopWait::Event && lp.priority > io.priority && !apart {
            return Err(ConfigError::Invalid(format!(
                "loop.rt.priority {} is above io.rt.priority {} while the loop spins ({:?}) and may share io's CPU: it would hold off io's clock; give the loop a priority below io's, the event wait, or a core of its own",
                lp.priority, io.priority, self.control.wait
            )));
        }
        Ok(())
    }

    /// The cRIO backend's values: address, converter, calibration names and values, the
    /// reconnection policy, an integer rate (the link carries it as one).
    fn validate_crio(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let BackendConfig::Crio {
            address,
            emulator,
            ai_bits,
            range_v,
            calibration,
            max_reconnects,
            reconnect_backoff_ms,
            ..
        } = &self.io.backend
        else {
            return Ok(());
        };
        match address.parse::<std::net::SocketAddr>() {
            Err(_) => return bad(format!("io.backend.address '{address}' is not ip:port")),
            Ok(a) if a.port() == 0 && !emulator => {
                return bad(format!(
                    "io.backend.address '{address}': port 0 (a free one) is for an emulated box; a real box has its port"
                ));
            }
            Ok(_) => {}
        }
        if !((1..=16).contains(ai_bits) && range_v.is_finite() && *range_v > 0.0) {
            return bad("io.backend: ai_bits must be 1…16 and range_v > 0".into());
        }
        if self.rate_hz.fract() != 0.0 {
            return bad(format!(
                "rate_hz {} must be a whole number of Hz with a cRIO backend (HELLO carries it as an integer)",
                crate::num::Num(self.rate_hz)
            ));
        }
        if *max_reconnects > 1000 || !(1..=60_000).contains(reconnect_backoff_ms) {
            return bad(format!(
                "io.backend: max_reconnects {max_reconnects} must be ≤ 1000 and reconnect_backoff_ms {reconnect_backoff_ms} 1…60000"
            ));
        }
        let names = crate::crio::control::channel_names(self.channels().actuators);
        for (name, c) in calibration {
            if !names.iter().any(|n| n == name) {
                return bad(format!(
                    "io.backend.calibration.{name}: no such channel (the link's are {})",
                    names.join(", ")
                ));
            }
            if !(c.zero.is_finite() && c.gain.is_finite() && c.gain != 0.0 && c.zero.abs() <= 1e3) {
                return bad(format!(
                    "io.backend.calibration.{name}: zero {} must be finite (|zero| ≤ 1000 V) and gain {} finite and ≠ 0",
                    crate::num::Num(c.zero),
                    crate::num::Num(c.gain)
                ));
            }
        }
        Ok(())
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
            return bad(format!(
                "rate_hz {} must be in (0, 100000]",
                crate::num::Num(self.rate_hz)
            ));
        }
        if !(self.status_hz >= 0.5 && self.status_hz <= 1000.0) {
            // slower, and a process would not notice SIGTERM for seconds
            return bad(format!(
                "status_hz {} must be in [0.5, 1000]",
                crate::num::Num(self.status_hz)
            ));
        }
        self.control
            .limits
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("loop.limits: {e}")))?;
        if !(self.control.enable_ramp_ms.is_finite()
            && (0.0..=10_000.0).contains(&self.control.enable_ramp_ms))
        {
            return bad(format!(
                "loop.enable_ramp_ms {} must be in [0, 10000]",
                crate::num::Num(self.control.enable_ramp_ms)
            ));
        }
        let ch = self.channels();
        if ch.actuators > MAX_CHANNELS || ch.sensors > MAX_CHANNELS {
            return bad(format!(
                "the rig has {} actuators / {} sensors; the runtime carries at most {MAX_CHANNELS}",
                ch.actuators, ch.sensors
            ));
        }
        if let Some(e) = &self.control.excitation
            && !(1..=ch.actuators).contains(&e.actuator)
        {
            return bad(format!(
                "loop.excitation.actuator {} does not exist (1…{})",
                e.actuator, ch.actuators
            ));
        }
        self.supervise.validate().map_err(ConfigError::Invalid)?;
        self.verdict.validate().map_err(ConfigError::Invalid)?;
        self.validate_crio()?;
        self.io
            .rt
            .validate("io.rt", self.io.wait.spins_always())
            .map_err(ConfigError::Invalid)?;
        self.control
            .rt
            .validate("loop.rt", self.control.wait.spins_always())
            .map_err(ConfigError::Invalid)?;
        self.check_priorities()?;
        if let LoopWait::SpinThenEvent { spin_us } = self.control.wait
            && !(1..(1e6 / self.rate_hz) as u64).contains(&spin_us)
        {
            return bad(format!(
                "loop.wait.spin_us {spin_us} must be ≥ 1 and below the sample period ({} µs)",
                (1e6 / self.rate_hz) as u64
            ));
        }
        if let WaitStrategy::SleepSpin { margin_us } = self.io.wait
            && margin_us >= (1e6 / self.rate_hz) as u64
        {
            return bad(format!(
                "io.wait.margin_us {margin_us} must be below the sample period ({} µs)",
                (1e6 / self.rate_hz) as u64
            ));
        }
        self.io
            .disturbance
            .validate(self.rate_hz)
            .map_err(|e| ConfigError::Invalid(format!("io.disturbance {e}")))?;
        if let Some(e) = &self.control.excitation {
            e.signal
                .validate(self.rate_hz)
                .map_err(|e| ConfigError::Invalid(format!("loop.excitation {e}")))?;
        }
        if self.io.watchdog_misses == 0 {
            return bad("io.watchdog_misses must be ≥ 1".into());
        }
        if let Some(d) = &self.designer {
            d.validate(self.rate_hz, self.control.limits.max_actuator_limit_v)
                .map_err(ConfigError::Invalid)?;
        }
        if let Some(b) = &self.bridge {
            b.validate().map_err(ConfigError::Invalid)?;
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
