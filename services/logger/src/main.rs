//! `modalrt-logger`: the lossless recorder of a rig — a thin main over
//! [`modalrt::runtime::logger`].

use clap::Parser;
use modalrt::log::Rotation;
use modalrt::runtime::logger::{self, LoggerOptions};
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
    #[arg(long, default_value_t = 256)]
    rotate_mb: u64,
    /// Rotate after this many seconds.
    #[arg(long, default_value_t = 3600.0)]
    rotate_s: f64,
    /// Rows per chunk.
    #[arg(long, default_value_t = 2048)]
    chunk_rows: usize,
    /// Poll period [ms].
    #[arg(long, default_value_t = 2)]
    poll_ms: u64,
}

fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let svc = Service::start("modalrt-logger", &a.config, a.rig.as_deref())?;
    let opts = LoggerOptions {
        log_dir: a.log_dir,
        rotation: Rotation {
            max_bytes: a.rotate_mb.max(1) << 20,
            max_secs: a.rotate_s,
        },
        chunk_rows: a.chunk_rows.clamp(1, 1 << 20),
        poll_ms: a.poll_ms.clamp(1, 1000),
    };
    logger::run(&svc, &opts)?;
    Ok(())
}

fn main() -> ExitCode {
    exit_code("modalrt-logger", run(Args::parse()))
}
