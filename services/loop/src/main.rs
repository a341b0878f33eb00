//! `modalrt-loop`: the 10 kHz blend + PPF loop of a rig — a thin main over
//! [`modalrt::runtime::process::control_loop`].

use clap::Parser;
use modalrt::runtime::exit_code;
use modalrt::runtime::process::control_loop::{self, LoopArgs};
use modalrt::runtime::shared::args;
use std::process::ExitCode;

/// The loop process of a modalrt rig: answers every sample with the modal controllers'
/// command; parameter sets arrive on …/params and are swapped in at a cycle boundary.
#[derive(Debug, Parser)]
#[command(name = "modalrt-loop", version, about)]
struct Cli {
    #[command(flatten)]
    args: LoopArgs,
}

fn main() -> ExitCode {
    let cli: Cli = args::parse();
    exit_code("modalrt-loop", control_loop::main(&cli.args).map(|_| ()))
}
