//! The loop process as a library type (ros2_control's *controller*): a cycle thread that
//! waits for each sample, runs the modal [`Kernel`] (y_m = T_yᵀ y, u = Σ T_u K(z) y_m, plus
//! the [`excite`]ment of a running identification, saturation) and publishes the command;
//! and a [`manager`] thread for parameter sets, excitation requests and status. The cycle thread allocates nothing, takes no lock and prints nothing.
//!
//! The set it starts with is, in order: the active-set file of a previous run of this loop (a
//! restart by the supervisor), the `--params` file, or the open loop (zero output).

mod cycle;
pub mod excite;
pub mod manager;

use crate::control::Prepared;
use crate::control::params::{ParamError, ParamSet};
use crate::files::write_atomic;
use crate::frf::excite::SignalStream;
use crate::ipc::IpcError;
use crate::rt::latency;
use crate::runtime::process::{self, Plan, Side};
use crate::runtime::shared::args::RigArgs;
use crate::runtime::shared::service::Service;
use manager::{Manager, STAGES};
use std::path::PathBuf;
use std::sync::Arc;

/// The loop's command line: the options its main parses and the supervisor writes.
#[derive(Debug, Clone, PartialEq, Default, clap::Args, serde::Serialize)]
pub struct LoopArgs {
    /// The rig file and name.
    #[command(flatten)]
    #[serde(flatten)]
    pub common: RigArgs,
    /// Parameter set to start with (default: the open loop, zero output).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Write each activated set here; if the file exists at start, resume with it instead of
    /// --params (how the supervisor restarts a loop without losing its controller).
    #[arg(long)]
    pub active_file: Option<PathBuf>,
    /// Lockstep (polls with back-off instead of a pure spin).
    #[arg(long)]
    pub lockstep: bool,
    /// Write latency histograms (.hgrm) and a JSON summary here on exit.
    #[arg(long)]
    pub latency_dir: Option<PathBuf>,
}

/// The loop's main: the rig file, then [`run`].
pub fn main(a: &LoopArgs) -> Result<LoopReport, Box<dyn std::error::Error>> {
    let svc = a.common.service("modalrt-loop")?;
    Ok(run(&svc, a)?)
}

/// Why the loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// The start set is unreadable or invalid.
    #[error("{path}: {source}")]
    Params {
        /// The file.
        path: String,
        /// Why.
        source: ParamError,
    },
    /// An endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Receiving or publishing failed.
    #[error("{0}")]
    Transport(String),
    /// The manager thread could not start.
    #[error("cannot start the manager thread: {0}")]
    Thread(std::io::Error),
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopReport {
    /// Commands published.
    pub cycles: u64,
    /// Samples skipped.
    pub gaps: u64,
    /// Latency records the collector missed.
    pub dropped: u64,
}

/// The start set: a previous run's active set, else `--params`, else none.
fn start_set(opts: &LoopArgs) -> Result<Option<ParamSet>, LoopError> {
    let resumed = opts.active_file.as_ref().filter(|f| f.is_file());
    if let Some(f) = resumed {
        tracing::info!(
            "resuming with the active set of the previous run ({})",
            f.display()
        );
    }
    resumed
        .or(opts.params.as_ref())
        .map(|p| {
            ParamSet::load(p).map_err(|source| LoopError::Params {
                path: p.display().to_string(),
                source,
            })
        })
        .transpose()
}

impl std::fmt::Display for LoopReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} cycles, {} gaps, {} latency records dropped",
            self.cycles, self.gaps, self.dropped
        )
    }
}

/// The kernel's first set: the start set prepared, or the open loop.
fn prepare_start(svc: &Service, initial: Option<&ParamSet>) -> Result<Prepared, LoopError> {
    let (cfg, ch) = (&svc.cfg, svc.cfg.channels());
    match initial {
        Some(p) => Prepared::from_params(
            p,
            ch.actuators,
            ch.sensors,
            cfg.rate_hz,
            &cfg.control.limits,
            None,
            0,
        )
        .map_err(|source| LoopError::Params {
            path: "start set".into(),
            source,
        }),
        None => Ok(Prepared::open_loop(
            ch.actuators,
            ch.sensors,
            cfg.control.limits.max_actuator_limit_v,
        )),
    }
}

/// Runs the loop until SIGINT/SIGTERM or an error.
pub fn run(svc: &Service, opts: &LoopArgs) -> Result<LoopReport, LoopError> {
    let initial = start_set(opts)?;
    let start = prepare_start(svc, initial.as_ref())?;
    if let (Some(p), Some(f)) = (&initial, &opts.active_file) {
        keep_active(p, f);
    }
    let (to_cycle, from_manager) = rtrb::RingBuffer::<Prepared>::new(4);
    let (activated_tx, activated) = rtrb::RingBuffer::<(u64, u64)>::new(16);
    let (probe, collector) = latency::channel("loop", &STAGES, 1 << 16);
    let (keeper, runner) = excitation(&svc.cfg);
    let start_version = start.version;
    // the cycle's ports first: a loop that cannot open them starts no manager thread
    let rings = (from_manager, activated_tx);
    let mut c = cycle::Cycle::new(svc, opts, start, rings, probe, runner)?;
    let manager = Manager {
        excite: keeper,
        cfg: svc.cfg.clone(),
        to_cycle,
        activated,
        collector,
        live: Arc::clone(&c.live),
        start_version,
        latency_dir: opts.latency_dir.clone(),
        active_file: opts.active_file.clone(),
        lockstep: opts.lockstep,
    };
    let side =
        Side::spawn("loop-manager", move |done| manager.run(&done)).map_err(LoopError::Thread)?;
    let plan = Plan {
        svc,
        rt: Some(svc.cfg.control.rt.clone()),
        lockstep: opts.lockstep,
        side: Some(side),
    };
    process::run(plan, &mut c)
}

/// Writes `p` into the active-set file (a restarted loop resumes with it): the start set, and
/// each activated one; a failure is a warning.
fn keep_active(p: &ParamSet, f: &std::path::Path) {
    let written = p
        .to_toml()
        .map_err(std::io::Error::other)
        .and_then(|text| write_atomic(f, text.as_bytes()));
    if let Err(e) = written {
        tracing::warn!("cannot write the active set to {}: {e}", f.display());
    }
}

/// The excitation's two ends: the manager's (requests, lease) and the cycle's, with the rig
/// file's fixed excitation.
fn excitation(cfg: &crate::rig::RigConfig) -> (excite::Keeper, excite::Runner) {
    let (keeper, mut runner) = excite::channel(
        cfg.channels().actuators,
        cfg.rate_hz,
        cfg.control.limits.max_actuator_limit_v,
    );
    runner.fixed = cfg
        .control
        .excitation
        .map(|e| (e.actuator - 1, SignalStream::new(e.signal, cfg.rate_hz)));
    (keeper, runner)
}
