//! `modalrt-crio-emu`: an emulator of the I/O box — a thin main over
//! [`modalrt::runtime::process::crio_emu`] and [`modalrt::crio::emulator`].

use clap::Parser;
use modalrt::runtime::process::crio_emu::{self, EmulatorArgs};
use modalrt::runtime::shared::args;
use modalrt::runtime::shared::service::exit_code;
use std::process::ExitCode;

/// The I/O box of the thesis rig, emulated: the beam on the box's own clock (or in lockstep)
/// behind the cRIO link protocol (docs/crio-protocol.md), with injected faults.
#[derive(Debug, Parser)]
#[command(name = "modalrt-crio-emu", version, about)]
struct Cli {
    #[command(flatten)]
    args: EmulatorArgs,
}

fn main() -> ExitCode {
    let cli: Cli = args::parse();
    exit_code("modalrt-crio-emu", crio_emu::main(&cli.args))
}
