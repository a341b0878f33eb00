//! `modalrt-io`: the hardware I/O adapter. Owns the sample clock: every tick it applies the
//! command answering the previous sample, steps the backend, and publishes the sample.
//!
//! Real time: ticks on absolute deadlines (spin by default). Lockstep: sample k + 1 is produced
//! only after the command for k arrived — no wall clock, bit-reproducible closed loops.

mod backend;
mod cycle;
mod record;

use clap::Parser;
use modalrt::rig::{Disturbance, RigConfig};
use std::path::PathBuf;
use std::process::ExitCode;

/// The io process of a modalrt rig.
#[derive(Debug, Parser)]
#[command(name = "modalrt-io", version, about)]
pub struct Args {
    /// Rig runtime configuration (e.g. configs/sim.toml).
    pub config: PathBuf,
    /// Override the rig name (service prefix modalrt/<rig>/…).
    #[arg(long)]
    pub rig: Option<String>,
    /// Stop after this many seconds (lockstep: simulated seconds, i.e. N × rate samples).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Lockstep: sample k + 1 only after the command for k.
    #[arg(long)]
    pub lockstep: bool,
    /// Override the disturbance kind (none, random, sweep, impulse) with default parameters.
    #[arg(long)]
    pub disturbance: Option<String>,
    /// Write every sample (and the command applied) to this CSV on exit.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Write latency histograms (.hgrm) and a JSON summary here on exit.
    #[arg(long)]
    pub latency_dir: Option<PathBuf>,
}

/// The default parameters of each disturbance kind.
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
        "impulse" => Disturbance::Impulse {
            amplitude: 5.0,
            period_s: 2.0,
            width: 5,
        },
        other => {
            return Err(format!(
                "unknown disturbance '{other}' (none, random, sweep, impulse)"
            ));
        }
    })
}

fn main() -> ExitCode {
    let args = Args::parse();
    let run = || -> Result<(), String> {
        let mut cfg =
            RigConfig::load_as(&args.config, args.rig.as_deref()).map_err(|e| e.to_string())?;
        if let Some(d) = &args.disturbance {
            cfg.io.disturbance = disturbance_kind(d)?;
        }
        cycle::run(&cfg, &args)
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("modalrt-io: error: {e}");
            ExitCode::FAILURE
        }
    }
}
