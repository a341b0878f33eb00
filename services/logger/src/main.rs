//! `modalrt-logger`: the lossless recorder of a rig — a thin main over
//! [`modalrt::runtime::process::logger`].

use clap::Parser;
use modalrt::runtime::exit_code;
use modalrt::runtime::process::logger::{self, LoggerArgs};
use modalrt::runtime::shared::args;
use std::process::ExitCode;

/// The logger process of a modalrt rig: every sample joined with its command, parameter-set
/// and status events, explicit gap records, into a chunked CRC-checked log.
#[derive(Debug, Parser)]
#[command(name = "modalrt-logger", version, about)]
struct Cli {
    #[command(flatten)]
    args: LoggerArgs,
}

fn main() -> ExitCode {
    let cli: Cli = args::parse();
    exit_code("modalrt-logger", logger::main(&cli.args).map(|_| ()))
}
