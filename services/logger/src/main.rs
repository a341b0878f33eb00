//! `modalrt-logger`: the lossless recorder of a rig — a thin main over
//! [`modalrt::runtime::process::logger`].

use clap::Parser;
use modalrt::control::params::ParamSet;
use modalrt::log::writer::UsedDir;
use modalrt::log::{Rotation, RunId};
use modalrt::runtime::process::logger::{self, LoggerOptions};
use modalrt::runtime::shared::args;
use modalrt::runtime::{Service, exit_code};
use std::path::PathBuf;
use std::process::ExitCode;

/// The logger process of a modalrt rig: every sample joined with its command, parameter-set
/// and status events, explicit gap records, into a chunked CRC-checked log.
#[derive(Debug, Parser)]
#[command(name = "modalrt-logger", version, about)]
struct Args {
    /// Rig runtime configuration (e.g. configs/sim.toml).
    config: PathBuf,
    /// Override the rig name.
    #[arg(long)]
    rig: Option<String>,
    /// Log directory (files log-00000.mrtlog, …; a restart appends a new file).
    #[arg(long)]
    log_dir: PathBuf,
    /// Rotate after this many MiB.
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    rotate_mb: u64,
    /// Rotate after this many seconds.
    #[arg(long, default_value_t = 3600.0, value_parser = args::positive)]
    rotate_s: f64,
    /// Rows per chunk (1 … 65536).
    #[arg(long, default_value_t = 2048, value_parser = clap::value_parser!(u32).range(1..=65536))]
    chunk_rows: u32,
    /// Poll period [ms] (1 … 1000).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=1000))]
    poll_ms: u64,
    /// The run this logger belongs to (32 hex digits; `modalrt up` passes one, kept across
    /// restarts; default: a new run).
    #[arg(long, value_parser = RunId::parse)]
    run_id: Option<RunId>,
    /// When the log directory holds another run's log: refuse, or log into <dir>.2, <dir>.3, …
    #[arg(long, value_enum, default_value_t = UsedDir::Refuse)]
    on_used_log_dir: UsedDir,
    /// The parameter set the loop starts with (`modalrt up --params`): recorded at the start
    /// of a new log, as published sets are.
    #[arg(long)]
    start_params: Option<PathBuf>,
}

fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let svc = Service::start("modalrt-logger", &a.config, a.rig.as_deref())?;
    let start_params = match &a.start_params {
        Some(p) => ParamSet::load(p).map(|s| Some((s.version, s.to_toml())))?,
        None => None,
    };
    let opts = LoggerOptions {
        log_dir: a.log_dir,
        rotation: Rotation {
            max_bytes: a.rotate_mb << 20,
            max_secs: a.rotate_s,
        },
        chunk_rows: a.chunk_rows as usize,
        poll_ms: a.poll_ms,
        run_id: a.run_id.unwrap_or_default(),
        if_used: a.on_used_log_dir,
        start_params,
    };
    logger::run(&svc, &opts)?;
    Ok(())
}

fn main() -> ExitCode {
    exit_code("modalrt-logger", run(args::parse()))
}
