//! `modalrt-loop`: the 10 kHz blend + PPF loop. The cycle thread busy-polls samples, runs the
//! kernel and publishes the command; the manager thread validates parameter sets, prepares them
//! off the hot path and hands them over for a swap at a cycle boundary; it also publishes status.

mod cycle;
mod manager;

use clap::Parser;
use modalrt::control::params::ParamSet;
use modalrt::rig::RigConfig;
use std::path::PathBuf;
use std::process::ExitCode;

/// The loop process of a modalrt rig.
#[derive(Debug, Parser)]
#[command(name = "modalrt-loop", version, about)]
pub struct Args {
    /// Rig runtime configuration (e.g. configs/sim.toml).
    pub config: PathBuf,
    /// Override the rig name.
    #[arg(long)]
    pub rig: Option<String>,
    /// Parameter set to start with (default: the open loop, zero output).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Lockstep (polls with back-off instead of a pure spin).
    #[arg(long)]
    pub lockstep: bool,
    /// Write latency histograms (.hgrm) and a JSON summary here on exit.
    #[arg(long)]
    pub latency_dir: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let run = || -> Result<(), String> {
        let cfg =
            RigConfig::load_as(&args.config, args.rig.as_deref()).map_err(|e| e.to_string())?;
        let initial = args
            .params
            .as_ref()
            .map(|p| ParamSet::load(p))
            .transpose()
            .map_err(|e| e.to_string())?;
        cycle::run(&cfg, &args, initial)
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("modalrt-loop: error: {e}");
            ExitCode::FAILURE
        }
    }
}
