//! `modalrt-crio-emu`: an emulator of the I/O box — a thin main over
//! [`modalrt::crio::emulator`].

use clap::Parser;
use modalrt::crio::calibration::Calibration;
use modalrt::crio::emulator::{self, EmulatorOptions, Faults};
use modalrt::crio::watchdog::WatchdogSpec;
use modalrt::model::BeamConfig;
use modalrt::rt::signals;
use modalrt::runtime::args;
use modalrt::runtime::service::{exit_code, init_tracing_as};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// The I/O box of the thesis rig, emulated: the beam on the box's own clock (or in lockstep)
/// behind the cRIO link protocol (docs/crio-protocol.md), with injected faults.
#[derive(Debug, Parser)]
#[command(name = "modalrt-crio-emu", version, about)]
struct Args {
    /// Beam file (default: the built-in thesis rig).
    #[arg(long)]
    beam: Option<PathBuf>,
    /// Control address to listen on.
    #[arg(long, default_value = "127.0.0.1:47800")]
    listen: String,
    /// The rig this box serves (names the process for `pgrep`; not used otherwise).
    #[arg(long)]
    rig: Option<String>,
    /// Analog input bits (NI 9201-like: 12; 16 for NI 9205-like).
    #[arg(long, default_value_t = 16)]
    ai_bits: u8,
    /// Probability of dropping a sample frame.
    #[arg(long, default_value_t = 0.0)]
    drop: f64,
    /// Probability of sending a frame twice.
    #[arg(long, default_value_t = 0.0)]
    duplicate: f64,
    /// Probability of corrupting a frame.
    #[arg(long, default_value_t = 0.0)]
    corrupt: f64,
    /// Probability of swapping a frame with the next.
    #[arg(long, default_value_t = 0.0)]
    reorder: f64,
    /// Delay before each frame [µs].
    #[arg(long, default_value_t = 0)]
    delay_us: u64,
    /// Close the control connection once, after this many samples since the box started (a
    /// link loss; the box then serves the next session).
    #[arg(long)]
    disconnect_at: Option<u64>,
    /// Seed of the fault draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Pin the box's thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// SCHED_FIFO priority of the box's thread (0: SCHED_OTHER).
    #[arg(long, default_value_t = 0)]
    priority: u8,
    /// Lockstep: wait this long for a command before counting a miss [ms].
    #[arg(long, default_value_t = 2000)]
    lockstep_timeout_ms: u64,
}

fn probability(name: &str, p: f64) -> Result<f64, String> {
    if (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!("--{name} {p} must be a probability in [0, 1]"))
    }
}

fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    init_tracing_as("modalrt-crio-emu");
    let beam = BeamConfig::load(a.beam.as_deref())?;
    if !(1..=16).contains(&a.ai_bits)
        || a.delay_us > 1_000_000
        || !(1..=60_000).contains(&a.lockstep_timeout_ms)
        || a.priority > 99
    {
        return Err(
            "--ai-bits must be 1…16, --delay-us ≤ 1000000, --lockstep-timeout-ms 1…60000, --priority 0…99".into(),
        );
    }
    let opts = EmulatorOptions {
        beam,
        ai: Calibration {
            bits: a.ai_bits,
            ..Calibration::ai_12bit_10v()
        },
        ao: Calibration::ao_16bit_10v(),
        watchdog: WatchdogSpec::default(),
        lockstep_timeout: Duration::from_millis(a.lockstep_timeout_ms),
        faults: Faults {
            drop: probability("drop", a.drop)?,
            duplicate: probability("duplicate", a.duplicate)?,
            corrupt: probability("corrupt", a.corrupt)?,
            reorder: probability("reorder", a.reorder)?,
            delay_us: a.delay_us,
            disconnect_at: a.disconnect_at,
            seed: a.seed,
        },
        max_sessions: None,
    };
    if let Some(c) = a.cpu
        && let Err(e) = modalrt::rt::setup::pin_to(c)
    {
        tracing::warn!("--cpu {c}: {e}");
    }
    if a.priority > 0
        && let Err(e) = modalrt::rt::setup::set_fifo(a.priority)
    {
        tracing::warn!("--priority {}: {e}", a.priority);
    }
    let listener = std::net::TcpListener::bind(&a.listen)
        .map_err(|e| format!("cannot listen on {}: {e}", a.listen))?;
    tracing::info!("listening on {}", listener.local_addr()?);
    let r = emulator::run(listener, &opts, &signals::termination_flag())?;
    tracing::info!(
        "{} sessions ({} rejected), {} samples, {} dropped and {} corrupted on purpose, {} watchdog trips",
        r.sessions,
        r.rejected,
        r.samples,
        r.dropped,
        r.corrupted,
        r.trips
    );
    Ok(())
}

fn main() -> ExitCode {
    exit_code("modalrt-crio-emu", run(args::parse()))
}
