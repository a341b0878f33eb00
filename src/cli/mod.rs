//! Command-line interface: argument types and dispatch.

mod beam;
mod design;
mod frd;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// Data-based modal space control of flexible structures.
#[derive(Debug, Parser)]
#[command(name = "modalrt", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The beam model: natural frequencies and modal gains.
    #[command(subcommand)]
    Beam(beam::BeamCmd),
    /// Frequency response data: model, simulated identification, estimation, peaks.
    #[command(subcommand)]
    Frd(frd::FrdCmd),
    /// Blend vectors and PPF from an FRD alone; writes the loop's parameter set.
    Design(design::DesignArgs),
    /// PPF coefficients of C(s) = −g ω_f²/(s² + 2ζ_f ω_f s + ω_f²) by Tustin.
    Ppf(design::PpfArgs),
}

/// Where to read the rig from (the built-in thesis rig when absent).
#[derive(Debug, Clone, clap::Args)]
pub struct ConfigArg {
    /// Rig file (TOML); default: the built-in thesis rig (configs/beam.toml).
    #[arg(long, short = 'c', value_name = "FILE")]
    config: Option<PathBuf>,
}

impl ConfigArg {
    fn load(&self) -> Result<modalrt::model::BeamConfig, Box<dyn std::error::Error>> {
        Ok(modalrt::model::BeamConfig::load(self.config.as_deref())?)
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Beam(c) => beam::run(c),
        Command::Frd(c) => frd::run(c),
        Command::Design(a) => design::run_design(a),
        Command::Ppf(a) => design::run_ppf(a),
    }
}
