//! The I/O box emulator as a process of a rig (`modalrt-crio-emu`; `modalrt up` starts it for
//! an emulated cRIO backend): its command line and its main over [`crate::crio::emulator`].

use crate::crio::calibration::Calibration;
use crate::crio::emulator::{self, EmulatorOptions, Faults, Offer};
use crate::crio::watchdog::WatchdogSpec;
use crate::model::BeamConfig;
use crate::rt::signals;
use crate::runtime::shared::service::init_tracing_as;
use std::path::PathBuf;
use std::time::Duration;

/// The box emulator's command line: the options its main parses and the supervisor writes.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize)]
pub struct EmulatorArgs {
    /// Beam file (default: the built-in thesis rig).
    #[arg(long)]
    pub beam: Option<PathBuf>,
    /// Control address to listen on.
    #[arg(long, default_value = "127.0.0.1:47800")]
    pub listen: String,
    /// The rig this box serves (names the process for `pgrep`; not used otherwise).
    #[arg(long)]
    pub rig: Option<String>,
    /// Analog input bits (NI 9201-like: 12; 16 for NI 9205-like).
    #[arg(long, default_value_t = 16)]
    pub ai_bits: u8,
    /// Probability of dropping a sample frame.
    #[arg(long, default_value_t = 0.0)]
    pub drop: f64,
    /// Probability of sending a frame twice.
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    /// Probability of corrupting a frame.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt: f64,
    /// Probability of swapping a frame with the next.
    #[arg(long, default_value_t = 0.0)]
    pub reorder: f64,
    /// Delay before each frame [µs].
    #[arg(long, default_value_t = 0)]
    pub delay_us: u64,
    /// Close the control connection once, after this many samples since the box started (a
    /// link loss; the box then serves the next session).
    #[arg(long)]
    pub disconnect_at: Option<u64>,
    /// Trip the watchdog once (a latched FAULT, code 5) after this many samples since the box
    /// started; the client's START clears it.
    #[arg(long)]
    pub fault_at: Option<u64>,
    /// From this many samples since the box started, frames carry seqs 2^64 − 10 on (a box
    /// whose counter jumped; a client must refuse it, not record a gap).
    #[arg(long)]
    pub seq_jump_at: Option<u64>,
    /// Seed of the fault draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The box's sample rate [Hz] (default: the beam's [sim] rate_hz).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// ACCEPT any HELLO with the box's own rate and map, without checking it (a defective
    /// box: the client must refuse a mismatch).
    #[arg(long)]
    pub accept_any: bool,
    /// Swap two inputs (1-based, e.g. 3,4) in the box's map and data.
    #[arg(long, value_name = "A,B")]
    pub swap_inputs: Option<String>,
    /// One more input, 'aux' (0 V), after acc.
    #[arg(long)]
    pub extra_input: bool,
    /// Send sample frames from another UDP port than the one commands go to.
    #[arg(long)]
    pub frames_from_other_port: bool,
    /// After START, never send a sample frame.
    #[arg(long)]
    pub silent_after_start: bool,
    /// After this many sessions, answer every HELLO with REJECT code 4 (busy).
    #[arg(long)]
    pub reject_after: Option<u32>,
    /// Pin the box's thread to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of the box's thread (0: SCHED_OTHER).
    #[arg(long, default_value_t = 0)]
    pub priority: u8,
    /// Lockstep: wait this long for a command before counting a miss [ms]; announced in
    /// ACCEPT's late_after_ns (≤ 4000 ms, the u32 ns field; above io's own
    /// lockstep_timeout_ms, 2000 by default).
    #[arg(long, default_value_t = 4000)]
    pub lockstep_timeout_ms: u64,
}

fn probability(name: &str, p: f64) -> Result<f64, String> {
    if (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!("--{name} {p} must be a probability in [0, 1]"))
    }
}

fn pair(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--swap-inputs '{s}': two input numbers, 1…64, as A,B");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let n = |t: &str| {
        t.trim()
            .parse::<usize>()
            .ok()
            .filter(|v| (1..=64).contains(v))
    };
    Ok((n(a).ok_or_else(bad)?, n(b).ok_or_else(bad)?))
}

fn offer(a: &EmulatorArgs) -> Result<Offer, String> {
    if let Some(r) = a.rate_hz
        && !(r.fract() == 0.0 && (1.0..=100_000.0).contains(&r))
    {
        return Err(format!("--rate-hz {r} must be a whole number in 1…100000"));
    }
    Ok(Offer {
        rate_hz: a.rate_hz,
        accept_any: a.accept_any,
        swap_inputs: a.swap_inputs.as_deref().map(pair).transpose()?,
        extra_input: a.extra_input,
        frames_from_other_port: a.frames_from_other_port,
        silent_after_start: a.silent_after_start,
        reject_after: a.reject_after,
    })
}

/// The emulator's main: listens on `--listen` and serves sessions until SIGINT/SIGTERM.
pub fn main(a: &EmulatorArgs) -> Result<(), Box<dyn std::error::Error>> {
    init_tracing_as("modalrt-crio-emu");
    let beam = BeamConfig::load(a.beam.as_deref())?;
    if !(1..=16).contains(&a.ai_bits)
        || a.delay_us > 1_000_000
        || !(1..=4_000).contains(&a.lockstep_timeout_ms)
        || a.priority > 99
    {
        return Err(
            "--ai-bits must be 1…16, --delay-us ≤ 1000000, --lockstep-timeout-ms 1…4000, --priority 0…99".into(),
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
            fault_at: a.fault_at,
            seq_jump_at: a.seq_jump_at,
            seed: a.seed,
        },
        offer: offer(a)?,
        max_sessions: None,
    };
    if let Some(c) = a.cpu
        && let Err(e) = crate::rt::setup::pin_to(c)
    {
        tracing::warn!("--cpu {c}: {e}");
    }
    if a.priority > 0
        && let Err(e) = crate::rt::setup::set_fifo(a.priority)
    {
        tracing::warn!("--priority {}: {e}", a.priority);
    }
    let listener = std::net::TcpListener::bind(&a.listen)
        .map_err(|e| format!("cannot listen on {}: {e}", a.listen))?;
    tracing::info!("listening on {}", listener.local_addr()?);
    let r = emulator::run(listener, &opts, &signals::termination_flag())?;
    tracing::info!(
        "{} sessions ({} rejected, {} turned away busy, {} connections closed before a session), {} samples, {} dropped and {} corrupted on purpose, {} watchdog trips",
        r.sessions,
        r.rejected,
        r.busy,
        r.dropped_connections,
        r.samples,
        r.dropped,
        r.corrupted,
        r.trips
    );
    Ok(())
}
