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

use crate::control::params::{ParamError, ParamSet};
use crate::control::{Kernel, Prepared};
use crate::frf::excite::SignalStream;
use crate::ipc::{Endpoints, IpcError};
use crate::rt::{latency, now_ns};
use crate::runtime::shared::service::Service;
use manager::{Live, Manager, STAGES, write_atomically};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;

/// How the loop runs (its command line).
#[derive(Debug, Clone, Default)]
pub struct LoopOptions {
    /// Parameter set to start with (default: the open loop).
    pub params: Option<PathBuf>,
    /// Where each activated set is written; if it exists at start, the loop resumes with it.
    pub active_file: Option<PathBuf>,
    /// Lockstep (polls with back-off instead of a pure spin).
    pub lockstep: bool,
    /// Latency histograms and summary here on exit.
    pub latency_dir: Option<PathBuf>,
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
fn start_set(opts: &LoopOptions) -> Result<Option<ParamSet>, LoopError> {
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

/// Runs the loop until SIGINT/SIGTERM or an error.
pub fn run(svc: &Service, opts: &LoopOptions) -> Result<LoopReport, LoopError> {
    let cfg = &svc.cfg;
    let ch = cfg.channels();
    let initial = start_set(opts)?;
    let start = match &initial {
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
        })?,
        None => Prepared::open_loop(
            ch.actuators,
            ch.sensors,
            cfg.control.limits.max_actuator_limit_v,
        ),
    };
    if let (Some(p), Some(f)) = (&initial, &opts.active_file)
        && let Err(e) = write_atomically(f, &p.to_toml())
    {
        tracing::warn!("cannot write the active set to {}: {e}", f.display());
    }
    let sub = svc
        .endpoints
        .samples()
        .and_then(|f| Endpoints::subscriber(&f, 64))?;
    let publisher = svc
        .endpoints
        .commands()
        .and_then(|f| Endpoints::publisher(&f))?;
    let live = Arc::new(Live::default());
    live.active_version.store(start.version, Ordering::Relaxed);
    let (to_cycle, from_manager) = rtrb::RingBuffer::<Prepared>::new(4);
    let (activated_tx, activated) = rtrb::RingBuffer::<(u64, u64)>::new(16);
    let (probe, mut collector) = latency::channel("loop", &STAGES, 1 << 16);
    if let Some(d) = &opts.latency_dir {
        collector.log_intervals(d);
    }
    let (keeper, mut runner) = excite::channel(
        ch.actuators,
        cfg.rate_hz,
        cfg.control.limits.max_actuator_limit_v,
    );
    runner.fixed = cfg
        .control
        .excitation
        .map(|e| (e.actuator - 1, SignalStream::new(e.signal, cfg.rate_hz)));
    let manager = Manager {
        excite: keeper,
        cfg: cfg.clone(),
        to_cycle,
        activated,
        collector,
        live: Arc::clone(&live),
        start_version: start.version,
        latency_dir: opts.latency_dir.clone(),
        active_file: opts.active_file.clone(),
        lockstep: opts.lockstep,
    };
    let manager = std::thread::Builder::new()
        .name("loop-manager".into())
        .spawn(move || manager.run())
        .map_err(LoopError::Thread)?;
    // lockstep keeps no clock: no SCHED_FIFO for a thread that polls
    svc.apply_rt(&if opts.lockstep {
        cfg.control.rt.without_priority()
    } else {
        cfg.control.rt.clone()
    });
    let listener = if opts.lockstep || cfg.control.wait.spins_always() {
        None
    } else {
        Some(
            svc.endpoints
                .sample_event()
                .and_then(|f| Endpoints::listener(&f))?,
        )
    };
    let ramp = (cfg.control.enable_ramp_ms * 1e-3 * cfg.rate_hz).round() as u32;
    let mut kernel = Kernel::new(start, ramp);
    kernel.set_enabled(true);
    let mut c = cycle::Cycle {
        svc,
        kernel,
        excitation: runner,
        from_manager,
        activated: activated_tx,
        probe,
        live: &live,
        lockstep: opts.lockstep,
        wait: cfg.control.wait,
        listener,
        period_ns: (1e9 / cfg.rate_hz) as u64,
        last_rx: now_ns(),
    };
    let result = c.run(&sub, &publisher);
    let dropped = c.probe.dropped;
    live.done.store(true, Ordering::Relaxed);
    let _ = manager.join();
    let report = LoopReport {
        cycles: live.cycles.load(Ordering::Relaxed),
        gaps: live.gaps.load(Ordering::Relaxed),
        dropped,
    };
    tracing::info!(
        "{} cycles, {} gaps, {} latency records dropped",
        report.cycles,
        report.gaps,
        report.dropped
    );
    result.map(|()| report)
}
