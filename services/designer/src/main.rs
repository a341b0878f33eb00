//! `modalrt-designer`: identifies a rig through its running loop, designs, switches on and
//! verifies — a thin main over [`modalrt::runtime::process::designer`]. `modalrt up` starts it
//! when the rig file has a `[designer]` table; `modalrt designer …` talks to it.

use clap::Parser;
use modalrt::runtime::exit_code;
use modalrt::runtime::process::designer::{self, DesignerArgs};
use modalrt::runtime::shared::args;
use std::process::ExitCode;

/// The designer process of a modalrt rig: killable at any moment; a restarted one goes on
/// from its state directory while the loop keeps its active set.
#[derive(Debug, Parser)]
#[command(name = "modalrt-designer", version, about)]
struct Cli {
    #[command(flatten)]
    args: DesignerArgs,
}

fn main() -> ExitCode {
    let cli: Cli = args::parse();
    exit_code("modalrt-designer", designer::main(&cli.args))
}
