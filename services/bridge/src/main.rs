//! `modalrt-bridge`: the rig beyond its machine over Zenoh — a thin main over
//! [`modalrt::runtime::bridge::service`].

use clap::Parser;
use modalrt::runtime::bridge::service::{self, BridgeArgs};
use modalrt::runtime::exit_code;
use modalrt::runtime::shared::args;
use std::process::ExitCode;

/// The Zenoh bridge of a modalrt rig: samples and commands in blocks that keep every seq,
/// status, parameter sets and designer replies out under modalrt/<rig>/…; signed parameter
/// sets and designer requests in (docs/bridge.md). Listens where the rig file's [bridge] says
/// (default tcp/127.0.0.1:7447).
#[derive(Debug, Parser)]
#[command(name = "modalrt-bridge", version, about)]
struct Cli {
    #[command(flatten)]
    args: BridgeArgs,
}

fn main() -> ExitCode {
    let cli: Cli = args::parse();
    exit_code("modalrt-bridge", service::main(&cli.args).map(|_| ()))
}
