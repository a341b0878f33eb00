//! `modalrt-io`: the hardware I/O adapter and the sample clock of a rig — a thin main over
//! [`modalrt::runtime::process::io`].

use clap::Parser;
use modalrt::rig::disturbance_kind;
use modalrt::runtime::process::io::{self, IoOptions};
use modalrt::runtime::shared::args;
use modalrt::runtime::{Service, exit_code};
use std::path::PathBuf;
use std::process::ExitCode;

/// The io process of a modalrt rig: owns the sample clock (real time or lockstep), applies the
/// loop's commands, steps the backend and publishes every sample.
#[derive(Debug, Parser)]
#[command(name = "modalrt-io", version, about)]
struct Args {
    /// Rig runtime configuration (e.g. configs/sim.toml).
    config: PathBuf,
    /// Override the rig name (service prefix modalrt/<rig>/…).
    #[arg(long)]
    rig: Option<String>,
    /// Stop after this many seconds (lockstep: simulated seconds, i.e. N × rate samples).
    #[arg(long)]
    seconds: Option<f64>,
    /// Lockstep: sample k + 1 only after the command for k.
    #[arg(long)]
    lockstep: bool,
    /// Override the disturbance kind (none, random, sweep, impulse) with default parameters.
    #[arg(long)]
    disturbance: Option<String>,
    /// Write every sample (and the command applied) to this CSV on exit.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Write latency histograms (.hgrm) and a JSON summary here on exit.
    #[arg(long)]
    latency_dir: Option<PathBuf>,
    /// The cRIO box's control address (ip:port), instead of the rig file's io.backend.address.
    #[arg(long)]
    crio_address: Option<String>,
}

fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let mut svc = Service::start("modalrt-io", &a.config, a.rig.as_deref())?;
    if let Some(d) = &a.disturbance {
        svc.cfg.io.disturbance = disturbance_kind(d)?;
    }
    if let Some(addr) = &a.crio_address {
        svc.cfg.set_crio_address(addr)?;
    }
    let opts = IoOptions {
        seconds: a.seconds,
        lockstep: a.lockstep,
        record: a.record,
        latency_dir: a.latency_dir,
    };
    io::run(&svc, &opts)?;
    Ok(())
}

fn main() -> ExitCode {
    exit_code("modalrt-io", run(args::parse()))
}
