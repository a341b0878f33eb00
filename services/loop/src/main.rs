//! `modalrt-loop`: the 10 kHz blend + PPF loop of a rig — a thin main over
//! [`modalrt::runtime::process::control_loop`].

use clap::Parser;
use modalrt::runtime::process::control_loop::{self, LoopOptions};
use modalrt::runtime::shared::args;
use modalrt::runtime::{Service, exit_code};
use std::path::PathBuf;
use std::process::ExitCode;

/// The loop process of a modalrt rig: answers every sample with the modal controllers'
/// command; parameter sets arrive on …/params and are swapped in at a cycle boundary.
#[derive(Debug, Parser)]
#[command(name = "modalrt-loop", version, about)]
struct Args {
    /// Rig runtime configuration (e.g. configs/sim.toml).
    config: PathBuf,
    /// Override the rig name.
    #[arg(long)]
    rig: Option<String>,
    /// Parameter set to start with (default: the open loop, zero output).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Write each activated set here; if the file exists at start, resume with it instead of
    /// --params (how the supervisor restarts a loop without losing its controller).
    #[arg(long)]
    active_file: Option<PathBuf>,
    /// Lockstep (polls with back-off instead of a pure spin).
    #[arg(long)]
    lockstep: bool,
    /// Write latency histograms (.hgrm) and a JSON summary here on exit.
    #[arg(long)]
    latency_dir: Option<PathBuf>,
}

fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let svc = Service::start("modalrt-loop", &a.config, a.rig.as_deref())?;
    let opts = LoopOptions {
        params: a.params,
        active_file: a.active_file,
        lockstep: a.lockstep,
        latency_dir: a.latency_dir,
    };
    control_loop::run(&svc, &opts)?;
    Ok(())
}

fn main() -> ExitCode {
    exit_code("modalrt-loop", run(args::parse()))
}
