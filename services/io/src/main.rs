//! `modalrt-io`: the hardware I/O adapter and the sample clock of a rig — a thin main over
//! [`modalrt::runtime::process::io`].

use clap::Parser;
use modalrt::runtime::exit_code;
use modalrt::runtime::process::io::{self, IoArgs};
use modalrt::runtime::shared::args;
use std::process::ExitCode;

/// The io process of a modalrt rig: owns the sample clock (real time or lockstep), applies the
/// loop's commands, steps the backend and publishes every sample.
#[derive(Debug, Parser)]
#[command(name = "modalrt-io", version, about)]
struct Cli {
    #[command(flatten)]
    args: IoArgs,
}

fn main() -> ExitCode {
    let cli: Cli = args::parse();
    exit_code("modalrt-io", io::main(&cli.args).map(|_| ()))
}
