//! An emulator of the I/O box (`modalrt-crio-emu`): the beam simulator behind the cRIO link,
//! on the box's own 10 kHz clock (the box owns the tick) or in lockstep (one sample per
//! command, bit-reproducible), quantising like the modules, with the box's newest-command rule
//! and watchdog (`docs/crio-protocol.md` §§ 5–7), faults injected on request, and — for
//! testing clients — a box that differs from the rig ([`Offer`]: another rate, another map,
//! frames from another port, refusals, silence).
//!
//! One client at a time; a client that connects while a session runs gets `REJECT` (busy).
//! After a session ends (STOP, closed connection, `disconnect_at`) the box listens for the
//! next. Nothing a client does ends the emulator: a handshake has a deadline, a failed
//! connection is dropped with a warning. The beam keeps its state across sessions, as a real
//! one would.

mod handshake;
mod session;

use super::calibration::Calibration;
use super::control::Control;
use super::watchdog::WatchdogSpec;
use crate::model::{BeamConfig, Simulator};
use handshake::Box_;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Faults the emulator injects into its sample frames and its link.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// Probability of dropping a sample frame.
    pub drop: f64,
    /// Probability of sending a frame twice.
    pub duplicate: f64,
    /// Probability of flipping one byte of a frame (the CRC must catch it).
    pub corrupt: f64,
    /// Probability of holding a frame back and sending it after the next one.
    pub reorder: f64,
    /// Delay before sending each frame [µs].
    pub delay_us: u64,
    /// Close the control connection once, after this many samples since the box started (a
    /// link loss; the box then serves the next session).
    pub disconnect_at: Option<u64>,
    /// Trip the watchdog (a `FAULT` of code 5, latched as a trip) at this many samples since
    /// the box started, once.
    pub fault_at: Option<u64>,
    /// From this many samples since the box started, frames carry seqs 2⁶⁴ − 10 on (a box
    /// whose counter jumped).
    pub seq_jump_at: Option<u64>,
    /// Seed of the fault draws.
    pub seed: u64,
}

/// How the box answers a client, where it may differ from an honest box of the rig.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Offer {
    /// The box's rate [Hz] (none: the beam's `[sim] rate_hz`).
    pub rate_hz: Option<f64>,
    /// `ACCEPT` any `HELLO` with the box's own rate and map, without checking the request (a
    /// box that does not implement § 4's check; the client must refuse the mismatch).
    pub accept_any: bool,
    /// The box's inputs `a` and `b` (1-based) swapped, in its map and its data.
    pub swap_inputs: Option<(usize, usize)>,
    /// One more input, `aux`, reading 0 V, after `acc`.
    pub extra_input: bool,
    /// Sample frames from another UDP port than the one commands go to.
    pub frames_from_other_port: bool,
    /// `START` never gives a sample frame.
    pub silent_after_start: bool,
    /// After this many sessions, every `HELLO` gets `REJECT` code 4 (busy).
    pub reject_after: Option<u32>,
}

/// How the box runs.
#[derive(Debug, Clone)]
pub struct EmulatorOptions {
    /// The beam (its `[sim]` table gives rate, noise and seed; its ADC is replaced by the
    /// modules' quantisation).
    pub beam: BeamConfig,
    /// Analog input calibration (all inputs).
    pub ai: Calibration,
    /// Analog output calibration (all outputs).
    pub ao: Calibration,
    /// The watchdog.
    pub watchdog: WatchdogSpec,
    /// Lockstep: how long to wait for a command before counting a miss.
    pub lockstep_timeout: Duration,
    /// Injected faults.
    pub faults: Faults,
    /// How the box differs from the rig.
    pub offer: Offer,
    /// Stop after this many sessions (tests); none: serve until stopped.
    pub max_sessions: Option<u32>,
}

/// Why the emulator stopped.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    /// The beam could not be simulated.
    #[error("beam: {0}")]
    Beam(String),
    /// The listening socket failed.
    #[error("socket: {0}")]
    Io(#[from] std::io::Error),
}

/// What the emulator did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorReport {
    /// Sessions accepted.
    pub sessions: u32,
    /// `HELLO`s refused.
    pub rejected: u32,
    /// Clients turned away as busy while a session ran.
    pub busy: u32,
    /// Connections dropped before a session (no `HELLO` in time, not the protocol, broken).
    pub dropped_connections: u32,
    /// Sample frames produced (sent or dropped on purpose).
    pub samples: u64,
    /// Frames dropped on purpose.
    pub dropped: u64,
    /// Frames corrupted on purpose.
    pub corrupted: u64,
    /// Watchdog trips.
    pub trips: u64,
}

/// Connections turned away, kept open a moment so that the `REJECT` is read before the close.
#[derive(Default)]
struct Turned {
    away: Vec<(TcpStream, Instant)>,
}

impl Turned {
    const MAX: usize = 8;

    /// `REJECT` code 4 to everyone waiting on `listener` now, while a session runs (never
    /// blocks).
    fn refuse_new(&mut self, listener: &TcpListener, report: &mut EmulatorReport) {
        while let Ok((mut s, _)) = listener.accept() {
            report.busy += 1;
            if self.away.len() >= Self::MAX || s.set_nonblocking(true).is_err() {
                continue; // dropped: a flood gets closed connections, not our memory
            }
            let mut sink = [0u8; 256];
            let _ = s.read(&mut sink);
            let busy = Control::Reject(4, "busy: another session is live".into());
            let _ = s.write(&busy.encode());
            let _ = s.shutdown(Shutdown::Write);
            self.away.push((s, Instant::now() + Duration::from_secs(1)));
        }
        self.linger();
    }

    /// Closes the turned-away connections whose client has read the `REJECT` and closed, or
    /// whose second is up.
    fn linger(&mut self) {
        let now = Instant::now();
        self.away.retain_mut(|(s, until)| {
            let mut sink = [0u8; 256];
            now < *until && !matches!(s.read(&mut sink), Ok(0))
        });
    }
}

/// Serves clients on `listener` until `stop` (or `max_sessions`).
pub fn run(
    listener: TcpListener,
    opts: &EmulatorOptions,
    stop: &AtomicBool,
) -> Result<EmulatorReport, EmulatorError> {
    let mut beam = opts.beam.clone();
    beam.sim.adc_bits = 0; // the modules quantise
    if let Some(r) = opts.offer.rate_hz {
        beam.sim.rate_hz = r;
    }
    let mut sim = Simulator::from_config(&beam).map_err(|e| EmulatorError::Beam(e.to_string()))?;
    let box_ = Box_::new(&beam, opts);
    let mut report = EmulatorReport::default();
    let mut turned = Turned::default();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(opts.faults.seed);
    // ticks and command stamps to the µs, not to SCHED_OTHER's default 50 µs slack
    crate::rt::setup::set_timer_slack(1);
    listener.set_nonblocking(true)?;
    while !stop.load(Ordering::Relaxed) && opts.max_sessions.is_none_or(|m| report.sessions < m) {
        let stream = match listener.accept() {
            Ok((s, _)) => s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                turned.linger();
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Err(e) => {
                // out of descriptors and the like: wait, never end the box for it
                tracing::warn!("accept: {e}");
                std::thread::sleep(Duration::from_millis(100));
                continue;
            }
        };
        let mut s = match box_.handshake(stream, &mut report, stop) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(e) => {
                report.dropped_connections += 1;
                tracing::warn!("a client's connection failed before its session: {e}");
                continue;
            }
        };
        let mut ctx = session::Context {
            sim: &mut sim,
            opts,
            rng: &mut rng,
            report: &mut report,
            stop,
            listener: &listener,
            turned: &mut turned,
        };
        if let Err(e) = s.run(&mut ctx) {
            tracing::warn!("session {:016x} ended by a socket error: {e}", s.id());
        }
    }
    Ok(report)
}
