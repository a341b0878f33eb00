//! Command-line interface: argument types and dispatch.

mod beam;
mod console;
mod crio;
mod demo;
mod design;
mod designer;
mod frd;
mod logcmd;
mod remote;
mod replay;
mod runtime;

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
    /// Start a rig's processes under the supervisor (io, loop, and the logger, designer and
    /// Zenoh bridge when configured); a status line each second on a terminal, the run's
    /// verdict at the end; Ctrl-C stops them cleanly.
    Up(runtime::UpArgs),
    /// Live status of a running rig, per process what it counts: io's samples, deadline
    /// misses and watchdog trips, the loop's commands and versions, the logger's rows and gaps,
    /// the designer's phase, the supervisor's restarts; latency stages, the cRIO link.
    Status {
        /// Rig name.
        #[arg(long, default_value = "sim")]
        rig: String,
        /// JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Refresh in place every half second until Ctrl-C.
        #[arg(long)]
        watch: bool,
        #[command(flatten)]
        remote: remote::RemoteArgs,
    },
    /// The lab console: a web page (served by this binary, nothing from the internet) with
    /// live signals, spectra, processes, parameter sets, the designer and the log; actions
    /// need the token it prints.
    Console(console::ConsoleCmd),
    /// Parameter sets.
    #[command(subcommand)]
    Params(runtime::ParamsCmd),
    /// Latency reports.
    #[command(subcommand)]
    Latency(runtime::LatencyCmd),
    /// The whole cycle on the simulated rig in real time: identify through the running loop,
    /// design, switch on, verify; a table and a Bode plot (the README's main job).
    Demo(demo::DemoArgs),
    /// Talk to a rig's running designer: identify through the loop, apply, status, rollback.
    #[command(subcommand)]
    Designer(designer::DesignerCmd),
    /// Logs: verify, export (CSV, .npy, HDF5), FRD from a logged run, plot channels and PSDs.
    #[command(subcommand)]
    Log(logcmd::LogCmd),
    /// The cRIO link: a conformance test of an I/O box against the protocol document.
    #[command(subcommand)]
    Crio(crio::CrioCmd),
    /// This machine's real-time readiness: kernel, limits, CPUs, and the measured timer floor.
    Doctor {
        /// Seconds of timer measurement (split over SCHED_OTHER, SCHED_FIFO, FIFO + keeper).
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// JSON instead of the screen.
        #[arg(long)]
        json: bool,
    },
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
        Command::Up(a) => runtime::run_up(a),
        Command::Status {
            rig,
            json,
            watch,
            remote,
        } => runtime::run_status(&rig, json, watch, &remote),
        Command::Console(c) => console::run(c),
        Command::Params(c) => runtime::run_params(c),
        Command::Latency(c) => runtime::run_latency(c),
        Command::Log(c) => logcmd::run(c),
        Command::Designer(c) => designer::run(c),
        Command::Demo(a) => demo::run(a),
        Command::Crio(c) => crio::run(c),
        Command::Doctor { seconds, json } => runtime::run_doctor(seconds, json),
    }
}
