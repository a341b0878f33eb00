//! An emulator of the I/O box (`modalrt-crio-emu`): the beam simulator behind the cRIO link,
//! on the box's own 10 kHz clock (the box owns the tick) or in lockstep (one sample per
//! command, bit-reproducible), quantising like the modules, with the box's newest-command rule
//! and watchdog (`docs/crio-protocol.md` §§ 5–7), and faults injected on request.
//!
//! One client at a time; after a session ends (STOP, closed connection, `disconnect_at`) the
//! box listens for the next. The beam keeps its state across sessions, as a real one would.

use super::calibration::Calibration;
use super::control::{Accept, ChannelEntry, Control, Hello, Kind, channel_map, layout_hash};
use super::frame::{MAX_FRAME, SampleFrame, status};
use super::session::CommandSelector;
use super::watchdog::{BoxWatchdog, Trip, WatchdogSpec};
use crate::model::{BeamConfig, Simulator};
use crate::rt::clock::{now_ns, sleep_until};
use rand::{RngExt, SeedableRng};
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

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
    /// Seed of the fault draws.
    pub seed: u64,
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
    /// Stop after this many sessions (tests); none: serve until stopped.
    pub max_sessions: Option<u32>,
}

/// Why the emulator stopped.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    /// The beam could not be simulated.
    #[error("beam: {0}")]
    Beam(String),
    /// A socket failed.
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
    /// Sample frames produced (sent or dropped on purpose).
    pub samples: u64,
    /// Frames dropped on purpose.
    pub dropped: u64,
    /// Frames corrupted on purpose.
    pub corrupted: u64,
    /// Watchdog trips.
    pub trips: u64,
}

/// Serves clients on `listener` until `stop` (or `max_sessions`).
pub fn run(
    listener: TcpListener,
    opts: &EmulatorOptions,
    stop: &AtomicBool,
) -> Result<EmulatorReport, EmulatorError> {
    let mut beam = opts.beam.clone();
    beam.sim.adc_bits = 0; // the modules quantise
    let mut sim = Simulator::from_config(&beam).map_err(|e| EmulatorError::Beam(e.to_string()))?;
    let map = channel_map(beam.patches.len(), &opts.ai, &opts.ao);
    let mut report = EmulatorReport::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.faults.seed);
    // ticks and command stamps to the µs, not to SCHED_OTHER's default 50 µs slack
    crate::rt::setup::set_timer_slack(1);
    listener.set_nonblocking(true)?;
    while !stop.load(Ordering::Relaxed) && opts.max_sessions.is_none_or(|m| report.sessions < m) {
        let stream = match listener.accept() {
            Ok((s, _)) => s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        let mut session = Session::handshake(stream, opts, &map, beam.sim.rate_hz, &mut report)?;
        if let Some(s) = session.as_mut() {
            s.run(&mut sim, opts, &mut rng, &mut report, stop)?;
        }
    }
    Ok(report)
}

/// One accepted client.
struct Session {
    tcp: TcpStream,
    udp: UdpSocket,
    id: u64,
    lockstep: bool,
    period_ns: u64,
    n_ai: usize,
    n_ao: usize,
    commands: CommandSelector,
    /// Box clock when the pending command arrived.
    pending_at: u64,
    watchdog: BoxWatchdog,
}

fn reject(
    mut tcp: TcpStream,
    code: u16,
    why: String,
    report: &mut EmulatorReport,
) -> Result<Option<Session>, EmulatorError> {
    let _ = Control::Reject(code, why).write(&mut tcp);
    report.rejected += 1;
    Ok(None)
}

/// Why a session ends, and whether the outputs ramp to zero first (a client that said STOP or
/// went away, § 6) or the session ends at once (an injected fault, a broken socket).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Ending {
    why: &'static str,
    ramp: bool,
}

impl Ending {
    fn now(why: &'static str) -> Self {
        Ending { why, ramp: false }
    }

    fn ramped(why: &'static str) -> Self {
        Ending { why, ramp: true }
    }
}

impl Session {
    /// `HELLO` → `ACCEPT` (or `REJECT`) → `START`.
    fn handshake(
        mut tcp: TcpStream,
        opts: &EmulatorOptions,
        map: &[ChannelEntry],
        rate_hz: f64,
        report: &mut EmulatorReport,
    ) -> Result<Option<Session>, EmulatorError> {
        tcp.set_nonblocking(false)?;
        tcp.set_read_timeout(Some(Duration::from_secs(2)))?;
        tcp.set_nodelay(true)?;
        let hello: Hello = match Control::read(&mut tcp) {
            Ok(Control::Hello(h)) => h,
            _ => return Ok(None), // not a client of this protocol: drop the connection
        };
        let n_ai = map.iter().filter(|c| c.kind == Kind::Input).count();
        let n_ao = map.len() - n_ai;
        if hello.protocol != 1 {
            return reject(
                tcp,
                1,
                format!("protocol {} (this box speaks 1)", hello.protocol),
                report,
            );
        }
        if hello.rate_hz as f64 != rate_hz {
            return reject(
                tcp,
                2,
                format!("rate {} Hz (this box runs {rate_hz} Hz)", hello.rate_hz),
                report,
            );
        }
        if (hello.n_ai as usize, hello.n_ao as usize) != (n_ai, n_ao)
            || hello.layout_hash != layout_hash(map)
        {
            return reject(
                tcp,
                3,
                format!(
                    "layout differs: this box has {n_ai} inputs and {n_ao} outputs, hash {:016x}",
                    layout_hash(map)
                ),
                report,
            );
        }
        let udp = UdpSocket::bind((tcp.local_addr()?.ip(), 0))?;
        udp.connect((tcp.peer_addr()?.ip(), hello.udp_port))?;
        let id = now_ns() | 1;
        let period_ns = (1e9 / rate_hz) as u64;
        let accept = Accept {
            session: id,
            box_time_ns: now_ns(),
            rate_hz: hello.rate_hz,
            udp_port: udp.local_addr()?.port(),
            watchdog_consecutive: opts.watchdog.consecutive,
            watchdog_late_permille: opts.watchdog.late_permille,
            watchdog_ramp: opts.watchdog.ramp,
            watchdog_window: opts.watchdog.window,
            late_after_ns: period_ns as u32,
            channels: map.to_vec(),
        };
        Control::Accept(accept).write(&mut tcp)?;
        let lockstep = match Control::read(&mut tcp) {
            Ok(Control::Start(s, lockstep)) if s == id => lockstep || hello.lockstep,
            _ => return Ok(None),
        };
        report.sessions += 1;
        udp.set_nonblocking(true)?;
        tcp.set_nonblocking(true)?;
        Ok(Some(Session {
            tcp,
            udp,
            id,
            lockstep,
            period_ns,
            n_ai,
            n_ao,
            commands: CommandSelector::new(id, n_ao),
            pending_at: 0,
            watchdog: BoxWatchdog::new(opts.watchdog),
        }))
    }

    /// Ticks until the session ends.
    fn run(
        &mut self,
        sim: &mut Simulator,
        opts: &EmulatorOptions,
        rng: &mut impl RngExt,
        report: &mut EmulatorReport,
        stop: &AtomicBool,
    ) -> Result<(), EmulatorError> {
        let mut u = vec![0.0; sim.n_inputs()];
        let mut applied = vec![0.0; sim.n_inputs()];
        let mut y = vec![0.0; sim.n_outputs()];
        let mut held: Option<[u8; MAX_FRAME]> = None;
        let mut applied_ack = u64::MAX;
        let t0 = now_ns() + 1_000_000;
        let (mut k, mut last_tick, mut waited_out) = (0u64, 0u64, false);
        let mut closing: Option<&'static str> = None;
        let end = loop {
            if stop.load(Ordering::Relaxed) {
                break "stopped";
            }
            match closing {
                Some(why) if self.watchdog.scale() == 0.0 => break why,
                Some(_) => {}
                None => match self.ended(k, report.samples, waited_out, opts) {
                    // real time: STOP or a vanished client ramps the outputs to zero over
                    // the watchdog's ramp first (§ 6), so an ending session never steps them
                    Some(Ending { why, ramp: true }) if !self.lockstep => {
                        self.watchdog.close();
                        closing = Some(why)
                    }
                    Some(e) => break e.why,
                    None => {}
                },
            }
            if self.lockstep {
                waited_out = !self.wait_for_answer(k, opts.lockstep_timeout, stop);
            } else {
                self.listen_until(t0 + k * self.period_ns);
            }
            self.drain();
            let cmd = self.commands.take();
            let ok = k == 0 || cmd.is_some_and(|c| c.ack_seq + 1 == k);
            if let Some(c) = cmd {
                applied_ack = c.ack_seq;
                for (o, n) in u.iter_mut().zip(&c.counts[..self.n_ao]) {
                    *o = opts.ao.to_volts(*n);
                }
            }
            if let Some(trip) = self.watchdog.tick(ok) {
                report.trips += 1;
                self.fault(trip, k);
            }
            let scale = self.watchdog.scale();
            for (a, v) in applied.iter_mut().zip(&u) {
                *a = v * scale;
            }
            sim.measure(&applied, &mut y);
            let mut f = SampleFrame::new(self.id, self.n_ai);
            f.seq = k;
            f.box_time_ns = now_ns();
            f.applied_ack = applied_ack;
            f.reply_ns = match cmd {
                Some(_) if ok && k > 0 => self
                    .pending_at
                    .saturating_sub(last_tick)
                    .min(u32::MAX as u64 - 1) as u32,
                _ => u32::MAX,
            };
            last_tick = f.box_time_ns;
            f.status = if self.watchdog.tripped().is_some() {
                status::WATCHDOG
            } else {
                0
            } | if self.lockstep { status::LOCKSTEP } else { 0 };
            for (c, v) in f.counts.iter_mut().zip(&y[..self.n_ai]) {
                let (n, sat) = opts.ai.to_counts(*v);
                *c = n;
                f.status |= if sat { status::SATURATION } else { 0 };
            }
            self.send(&f, &opts.faults, rng, &mut held, report);
            sim.advance();
            report.samples += 1;
            k += 1;
        };
        tracing::info!(
            "session {:016x} ended at its sample {k} ({end}); {}",
            self.id,
            if self.watchdog.tripped().is_some() {
                "the watchdog had ramped the outputs to zero"
            } else if closing.is_some() {
                "the outputs ramped to zero"
            } else {
                "outputs to zero"
            }
        );
        if let Some(h) = held {
            let _ = self.udp.send(&h[..super::frame::sample_len(self.n_ai)]); // never keep one back for ever
        }
        Ok(())
    }

    /// Why the session is over, if it is: STOP, a closed connection, or the injected
    /// disconnect (once, at the box's `total`-th sample since it started). The connection is
    /// looked at every 1024 ticks (0.1 s; the watchdog, at 20 ticks, is the fast path) and
    /// after a lockstep wait that timed out.
    fn ended(
        &mut self,
        k: u64,
        total: u64,
        waited_out: bool,
        opts: &EmulatorOptions,
    ) -> Option<Ending> {
        if k > 0 && opts.faults.disconnect_at == Some(total) {
            return Some(Ending::now("injected disconnect"));
        }
        if !k.is_multiple_of(1024) && !waited_out {
            return None;
        }
        let mut b = [0u8; 1];
        match self.tcp.peek(&mut b) {
            Ok(0) => Some(Ending::ramped("connection closed")),
            Ok(_) => {
                let _ = self.tcp.set_nonblocking(false);
                let m = Control::read(&mut self.tcp);
                let _ = self.tcp.set_nonblocking(true);
                match m {
                    Ok(Control::Stop(_)) => Some(Ending::ramped("STOP")),
                    Err(_) => Some(Ending::ramped("protocol error")),
                    Ok(Control::Start(s, _)) if s == self.id => {
                        self.watchdog.reset();
                        None
                    }
                    Ok(_) => None,
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => None,
            Err(_) => Some(Ending::now("connection broken")),
        }
    }

    fn drain(&mut self) {
        let mut b = [0u8; MAX_FRAME];
        while let Ok(n) = self.udp.recv(&mut b) {
            self.offer(&b[..n]);
        }
    }

    /// Real time: takes commands as they arrive (stamping their arrival, as the box's FPGA
    /// would) until the next tick at `deadline` on CLOCK_MONOTONIC.
    fn listen_until(&mut self, deadline: u64) {
        use std::os::fd::AsRawFd;
        loop {
            let left = deadline.saturating_sub(now_ns());
            if left == 0 {
                return;
            }
            let ts = libc::timespec {
                tv_sec: (left / 1_000_000_000) as libc::time_t,
                tv_nsec: (left % 1_000_000_000) as libc::c_long,
            };
            let mut fd = libc::pollfd {
                fd: self.udp.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd and timespec for the duration of the call.
            let r = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
            if r > 0 {
                self.drain();
            } else if r < 0 {
                sleep_until(deadline); // EINTR or worse: keep the tick
                return;
            }
        }
    }

    /// One datagram to the command selector, its arrival time kept when it is taken.
    fn offer(&mut self, bytes: &[u8]) -> super::session::Verdict {
        let v = self.commands.receive(bytes);
        if let super::session::Verdict::Accepted { .. } = v {
            self.pending_at = now_ns();
        }
        v
    }

    /// Lockstep: wait until a command answering sample k − 1 is pending (or the timeout, or
    /// `stop`: it is looked at every 20 ms); whether it is.
    fn wait_for_answer(&mut self, k: u64, timeout: Duration, stop: &AtomicBool) -> bool {
        if k == 0 {
            return true;
        }
        let end = now_ns() + timeout.as_nanos() as u64;
        let mut b = [0u8; MAX_FRAME];
        let _ = self.udp.set_nonblocking(false);
        while now_ns() < end && !stop.load(Ordering::Relaxed) {
            let left = Duration::from_nanos(end.saturating_sub(now_ns()).clamp(1_000, 20_000_000));
            let _ = self.udp.set_read_timeout(Some(left));
            if let Ok(n) = self.udp.recv(&mut b)
                && let super::session::Verdict::Accepted { .. } = self.offer(&b[..n])
                && self.commands.peek_ack() == Some(k - 1)
            {
                break;
            }
        }
        let _ = self.udp.set_nonblocking(true);
        self.commands.peek_ack() == Some(k - 1)
    }

    fn fault(&mut self, trip: Trip, seq: u64) {
        let (code, text) = match trip {
            Trip::Consecutive => (
                1,
                "watchdog: consecutive missing or late commands; outputs ramped to zero",
            ),
            Trip::LateFraction => (
                2,
                "watchdog: too many late commands in the window; outputs ramped to zero",
            ),
        };
        tracing::warn!("session {:016x}, sample {seq}: {text}", self.id);
        let _ = self.tcp.set_nonblocking(false);
        let _ = Control::Fault(self.id, code, seq, text.into()).write(&mut self.tcp);
        let _ = self.tcp.set_nonblocking(true);
    }

    fn send(
        &self,
        f: &SampleFrame,
        faults: &Faults,
        rng: &mut impl RngExt,
        held: &mut Option<[u8; MAX_FRAME]>,
        report: &mut EmulatorReport,
    ) {
        let mut b = [0u8; MAX_FRAME];
        let n = f.encode(&mut b);
        if faults.delay_us > 0 {
            std::thread::sleep(Duration::from_micros(faults.delay_us));
        }
        if faults.drop > 0.0 && rng.random::<f64>() < faults.drop {
            report.dropped += 1;
            return;
        }
        let corrupt = faults.corrupt > 0.0 && rng.random::<f64>() < faults.corrupt;
        if corrupt {
            let at = rng.random_range(8..n);
            b[at] ^= 0x5A;
            report.corrupted += 1;
        }
        if faults.reorder > 0.0 && held.is_none() && rng.random::<f64>() < faults.reorder {
            *held = Some(b);
            return;
        }
        let _ = self.udp.send(&b[..n]);
        if let Some(h) = held.take() {
            let _ = self.udp.send(&h[..n]);
        }
        if !corrupt && faults.duplicate > 0.0 && rng.random::<f64>() < faults.duplicate {
            let _ = self.udp.send(&b[..n]);
        }
    }
}
