//! The service skeleton every modalrt process shares: logging (`tracing`, `RUST_LOG`), the rig
//! configuration with its `--rig` override, the termination flag, dead-node cleanup, the
//! process's iceoryx2 node, RT setup with its warnings, the latency dump on exit and the exit
//! code. A service's `main` is then: parse arguments, [`Service::start`], run, [`exit_code`].

use crate::ipc::{Endpoints, IpcError, cleanup_dead_nodes};
use crate::model::config::ConfigError;
use crate::rig::RigConfig;
use crate::rt::latency::Collector;
use crate::rt::{RtSettings, setup, signals};
use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Why a process could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The rig file is unreadable or invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// iceoryx2 refused a node or a service.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// A started process: its name, rig, stop flag and iceoryx2 node.
pub struct Service {
    /// Process name, e.g. `modalrt-io` (also its iceoryx2 node name).
    pub name: &'static str,
    /// The rig configuration (rig name already overridden).
    pub cfg: RigConfig,
    /// Set on SIGINT/SIGTERM.
    pub stop: Arc<AtomicBool>,
    /// The process's node and the rig's services.
    pub endpoints: Endpoints,
}

impl Service {
    /// Logging, configuration (`rig` overrides its name), signals, dead-node cleanup, node.
    pub fn start(
        name: &'static str,
        config: &Path,
        rig: Option<&str>,
    ) -> Result<Self, ServiceError> {
        init_tracing_as(name);
        let cfg = RigConfig::load_as(config, rig)?;
        Self::with_config(name, cfg)
    }

    /// As [`Service::start`] with a configuration already loaded.
    pub fn with_config(name: &'static str, cfg: RigConfig) -> Result<Self, ServiceError> {
        init_tracing_as(name);
        let stop = signals::termination_flag();
        if let Ok((removed, failed)) = cleanup_dead_nodes()
            && removed + failed > 0
        {
            tracing::debug!(
                "removed stale resources of {removed} dead iceoryx2 nodes ({failed} failed)"
            );
        }
        let endpoints = Endpoints::new(&cfg.rig, name)?;
        Ok(Service {
            name,
            cfg,
            stop,
            endpoints,
        })
    }

    /// Whether SIGINT/SIGTERM arrived.
    #[inline]
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Applies RT settings to the calling thread; every refusal is one warning.
    pub fn apply_rt(&self, settings: &RtSettings) {
        for w in setup::apply(settings) {
            tracing::warn!("{w}");
        }
    }
}

/// Installs the stderr logger of the `modalrt` CLI (see [`init_tracing_as`]).
pub fn init_tracing() {
    init_tracing_as("modalrt");
}

/// Installs the stderr logger once per process: `<process>: <LEVEL> <message>` lines (level
/// `info`, or as `RUST_LOG` says; `info` lines without the level).
pub fn init_tracing_as(process: &'static str) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let filter = tracing_subscriber::EnvFilter::try_from_default_env()
            // Zenoh's own chatter (its id, its endpoints, gossip notes) only when it is an error
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=error"));
        let _ = tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(|| QuietStderr)
            .event_format(Prefixed(process))
            .try_init();
    });
}

/// stderr that drops what it cannot write (a full disk, a closed pipe): tracing would report
/// the failure with `eprintln!`, which panics there.
struct QuietStderr;

impl std::io::Write for QuietStderr {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let _ = std::io::stderr().write_all(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        let _ = std::io::stderr().flush();
        Ok(())
    }
}

/// One line per event, prefixed with the process name.
struct Prefixed(&'static str);

impl<S, N> tracing_subscriber::fmt::FormatEvent<S, N> for Prefixed
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    N: for<'a> tracing_subscriber::fmt::FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &tracing_subscriber::fmt::FmtContext<'_, S, N>,
        mut w: tracing_subscriber::fmt::format::Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> std::fmt::Result {
        let level = *event.metadata().level();
        match level {
            tracing::Level::INFO => write!(w, "{}: ", self.0)?,
            tracing::Level::WARN => write!(w, "{}: warning: ", self.0)?,
            tracing::Level::ERROR => write!(w, "{}: error: ", self.0)?,
            l => write!(w, "{}: {}: ", self.0, l.as_str().to_lowercase())?,
        }
        ctx.field_format().format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

/// Writes a process's latency histograms and the last latency interval into `dir` (if given);
/// a failure is a warning.
pub fn write_latency<const N: usize>(collector: &mut Collector<N>, dir: Option<&Path>) {
    if let Err(e) = collector.finish(dir) {
        let d = dir.map_or("the latency directory".into(), |d| d.display().to_string());
        tracing::warn!("cannot write latency files to {d}: {e}");
    }
}

/// The exit code of a process's run: 0, or 1 with the error on one line.
pub fn exit_code<E: std::fmt::Display>(name: &'static str, result: Result<(), E>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            init_tracing_as(name);
            tracing::error!("{e}");
            ExitCode::FAILURE
        }
    }
}
