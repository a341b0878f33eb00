//! One accepted client: the box's tick loop (§§ 5–7). At each tick the box takes the newest
//! valid command since the last tick — unless its watchdog is latched, when commands no longer
//! reach the outputs —, drives the outputs (ramped to zero by the watchdog as § 6 says, in
//! counts), samples the beam, quantises and sends the frame. The control connection is looked
//! at without blocking every 1024 ticks (and after a lockstep wait that timed out), and so is
//! the listener, whose newcomers get `REJECT` (busy).

use super::handshake::Box_;
use super::{EmulatorOptions, EmulatorReport, Faults, Turned};
use crate::crio::control::{Control, ControlError, ControlReader, Polled};
use crate::crio::frame::{MAX_FRAME, MAX_IO, SampleFrame, sample_len, status};
use crate::crio::session::{CommandSelector, Verdict};
use crate::crio::watchdog::{BoxWatchdog, Trip};
use crate::model::Simulator;
use crate::rt::clock::{now_ns, sleep_until};
use rand::RngExt;
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What a session works with besides itself.
pub(super) struct Context<'a> {
    pub sim: &'a mut Simulator,
    pub opts: &'a EmulatorOptions,
    pub rng: &'a mut rand_chacha::ChaCha8Rng,
    pub report: &'a mut EmulatorReport,
    pub stop: &'a AtomicBool,
    pub listener: &'a TcpListener,
    pub turned: &'a mut Turned,
}

/// One accepted client.
pub(super) struct Session {
    tcp: TcpStream,
    udp: UdpSocket,
    /// Sample frames go out of this one when the box sends them from another port.
    frames_from: Option<UdpSocket>,
    client: SocketAddr,
    id: u64,
    lockstep: bool,
    period_ns: u64,
    n_ai: usize,
    n_ao: usize,
    inputs: Vec<Option<usize>>,
    silent: bool,
    commands: CommandSelector,
    /// Box clock when the pending command arrived.
    pending_at: u64,
    watchdog: BoxWatchdog,
    control: ControlReader,
    /// Added to every seq from the injected jump on.
    seq_offset: u64,
    /// A `START` arrived while latched: the first command after it clears the latch.
    cleared: bool,
    /// Ticks between two looks at the control connection (0.1 s, at most 1024).
    look_every: u64,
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

/// The outputs as the box holds them: the counts of the command applied last and its ack.
struct Held {
    counts: [i16; MAX_IO],
    ack: u64,
}

impl Session {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        tcp: TcpStream,
        udp: UdpSocket,
        frames_from: Option<UdpSocket>,
        client: SocketAddr,
        id: u64,
        lockstep: bool,
        period_ns: u64,
        b: &Box_,
        control: ControlReader,
    ) -> Self {
        Session {
            tcp,
            udp,
            frames_from,
            client,
            id,
            lockstep,
            period_ns,
            n_ai: b.n_ai(),
            n_ao: b.n_ao,
            inputs: b.inputs.clone(),
            silent: b.silent(),
            commands: CommandSelector::new(id, b.n_ao),
            pending_at: 0,
            watchdog: BoxWatchdog::new(b.watchdog()),
            control,
            seq_offset: 0,
            cleared: false,
            look_every: (100_000_000 / period_ns.max(1)).clamp(1, 1024),
        }
    }

    /// The session id.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Ticks until the session ends.
    pub fn run(&mut self, ctx: &mut Context<'_>) -> std::io::Result<()> {
        let mut volts = vec![0.0; ctx.sim.n_inputs()];
        let mut y = vec![0.0; ctx.sim.n_outputs()];
        let mut reordered: Option<[u8; MAX_FRAME]> = None;
        let mut held = Held {
            counts: [0; MAX_IO],
            ack: u64::MAX,
        };
        let t0 = now_ns() + 1_000_000;
        let (mut k, mut last_tick, mut waited_out) = (0u64, 0u64, false);
        let mut closing: Option<&'static str> = None;
        let end = loop {
            if ctx.stop.load(Ordering::Relaxed) {
                break "stopped";
            }
            match closing {
                Some(why) if self.watchdog.scale() == 0.0 => break why,
                Some(_) => {}
                None => match self.ended(k, waited_out, ctx) {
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
                waited_out = !self.wait_for_answer(k, ctx.opts.lockstep_timeout, ctx.stop);
            } else {
                self.listen_until(t0 + k * self.period_ns);
            }
            self.drain();
            let f = self.tick(k, &mut held, &mut volts, &mut y, last_tick, ctx);
            self.commands.sent(f.seq);
            last_tick = f.box_time_ns;
            if !self.silent {
                self.send(&f, ctx, &mut reordered)?;
            }
            ctx.sim.advance();
            ctx.report.samples += 1;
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
        if let Some(h) = reordered {
            let _ = self.out().send_to(&h[..sample_len(self.n_ai)], self.client); // never keep one back for ever
        }
        Ok(())
    }

    /// Tick `k`: the command to apply (unless latched), the watchdog, the outputs, the beam's
    /// sample as a frame.
    fn tick(
        &mut self,
        k: u64,
        held: &mut Held,
        volts: &mut [f64],
        y: &mut [f64],
        last_tick: u64,
        ctx: &mut Context<'_>,
    ) -> SampleFrame {
        let cmd = self.commands.take();
        let ok = k == 0 || cmd.is_some_and(|c| c.ack_seq.checked_add(1) == Some(k));
        if self.cleared && cmd.is_some() && self.watchdog.tripped().is_some() {
            // the first command after the client's START ends the latch (§ 6)
            self.watchdog.reset();
            self.cleared = false;
        }
        let latched = self.watchdog.holding();
        if let Some(c) = cmd.filter(|_| !latched) {
            (held.counts, held.ack) = (c.counts, c.ack_seq);
        }
        if let Some(trip) = self.watchdog.tick(ok) {
            ctx.report.trips += 1;
            self.fault(trip, k);
        }
        let total = ctx.report.samples;
        if ctx.opts.faults.fault_at == Some(total) && self.watchdog.tripped().is_none() {
            self.watchdog.force(Trip::Injected);
            ctx.report.trips += 1;
            self.fault(Trip::Injected, k);
        }
        if ctx.opts.faults.seq_jump_at == Some(total) {
            self.seq_offset = (u64::MAX - 9).wrapping_sub(k);
        }
        for (v, c) in volts.iter_mut().zip(&held.counts[..self.n_ao]) {
            *v = ctx.opts.ao.to_volts(self.watchdog.output(*c));
        }
        ctx.sim.measure(volts, y);
        let mut f = SampleFrame::new(self.id, self.n_ai);
        f.seq = k.wrapping_add(self.seq_offset);
        f.box_time_ns = now_ns();
        f.applied_ack = held.ack;
        f.reply_ns = match cmd {
            Some(_) if ok && k > 0 && !latched => self
                .pending_at
                .saturating_sub(last_tick)
                .min(u32::MAX as u64 - 1) as u32,
            _ => u32::MAX,
        };
        f.status = if self.watchdog.holding() {
            status::WATCHDOG
        } else {
            0
        } | if self.lockstep { status::LOCKSTEP } else { 0 };
        for (c, src) in f.counts.iter_mut().zip(&self.inputs) {
            let (n, sat) = ctx.opts.ai.to_counts(src.map_or(0.0, |j| y[j]));
            *c = n;
            f.status |= if sat { status::SATURATION } else { 0 };
        }
        f
    }

    /// Why the session is over, if it is: STOP, a closed connection, a protocol error, or the
    /// injected disconnect (once, at the box's `total`-th sample since it started). The
    /// connection — and the listener, for newcomers — is looked at every 0.1 s of ticks (at
    /// most 1024; the watchdog, at 20 ticks, is the fast path) and after a lockstep wait that
    /// timed out, never blocking: a message may arrive over many looks.
    fn ended(&mut self, k: u64, waited_out: bool, ctx: &mut Context<'_>) -> Option<Ending> {
        if k > 0 && ctx.opts.faults.disconnect_at == Some(ctx.report.samples) {
            return Some(Ending::now("injected disconnect"));
        }
        if !k.is_multiple_of(self.look_every) && !waited_out {
            return None;
        }
        ctx.turned.refuse_new(ctx.listener, ctx.report);
        for _ in 0..16 {
            match self.control.poll(&mut &self.tcp) {
                Ok(Polled::Pending) => return None,
                Ok(Polled::Closed) => return Some(Ending::ramped("connection closed")),
                Ok(Polled::Message(Control::Stop(s))) if s == self.id => {
                    return Some(Ending::ramped("STOP"));
                }
                // clears a latched fault at the next command; commands before it are dropped;
                // the session's seq goes on (§ 3.4)
                Ok(Polled::Message(Control::Start(s, _))) if s == self.id => {
                    if self.watchdog.tripped().is_some() {
                        self.cleared = true;
                        let _ = self.commands.take();
                    }
                }
                Ok(Polled::Message(_)) => {}
                Err(ControlError::Io(_)) => return Some(Ending::now("connection broken")),
                Err(_) => return Some(Ending::ramped("protocol error")),
            }
        }
        None
    }

    /// The socket sample frames leave by.
    fn out(&self) -> &UdpSocket {
        self.frames_from.as_ref().unwrap_or(&self.udp)
    }

    fn drain(&mut self) {
        let mut b = [0u8; MAX_FRAME];
        while let Ok((n, from)) = self.udp.recv_from(&mut b) {
            if from.ip() == self.client.ip() {
                self.offer(&b[..n]);
            }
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
    fn offer(&mut self, bytes: &[u8]) -> Verdict {
        let v = self.commands.receive(bytes);
        if let Verdict::Accepted { .. } = v {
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
            if let Ok((n, from)) = self.udp.recv_from(&mut b)
                && from.ip() == self.client.ip()
                && let Verdict::Accepted { .. } = self.offer(&b[..n])
                && self.commands.peek_ack() == Some(k - 1)
            {
                break;
            }
        }
        let _ = self.udp.set_nonblocking(true);
        self.commands.peek_ack() == Some(k - 1)
    }

    fn fault(&mut self, trip: Trip, seq: u64) {
        let text = match trip {
            Trip::Consecutive => {
                "watchdog: consecutive missing or late commands; outputs ramped to zero"
            }
            Trip::LateFraction => {
                "watchdog: too many late commands in the window; outputs ramped to zero"
            }
            Trip::Injected => "injected fault (--fault-at); outputs ramped to zero",
        };
        tracing::warn!("session {:016x}, sample {seq}: {text}", self.id);
        // a short blocking write: a client that never reads its control connection loses
        // the report, it cannot stall the box's clock
        let _ = self.tcp.set_nonblocking(false);
        let _ = self.tcp.set_write_timeout(Some(Duration::from_millis(10)));
        let m = Control::Fault(
            self.id,
            trip.code(),
            seq.wrapping_add(self.seq_offset),
            text.into(),
        );
        let _ = m.write(&mut self.tcp);
        let _ = self.tcp.set_nonblocking(true);
    }

    fn send(
        &self,
        f: &SampleFrame,
        ctx: &mut Context<'_>,
        reordered: &mut Option<[u8; MAX_FRAME]>,
    ) -> std::io::Result<()> {
        let faults: &Faults = &ctx.opts.faults;
        let (rng, report) = (&mut *ctx.rng, &mut *ctx.report);
        let mut b = [0u8; MAX_FRAME];
        let n = f.encode(&mut b);
        if faults.delay_us > 0 {
            std::thread::sleep(Duration::from_micros(faults.delay_us));
        }
        if faults.drop > 0.0 && rng.random::<f64>() < faults.drop {
            report.dropped += 1;
            return Ok(());
        }
        let corrupt = faults.corrupt > 0.0 && rng.random::<f64>() < faults.corrupt;
        if corrupt {
            let at = rng.random_range(8..n);
            b[at] ^= 0x5A;
            report.corrupted += 1;
        }
        if faults.reorder > 0.0 && reordered.is_none() && rng.random::<f64>() < faults.reorder {
            *reordered = Some(b);
            return Ok(());
        }
        let out = self.out();
        let _ = out.send_to(&b[..n], self.client);
        if let Some(h) = reordered.take() {
            let _ = out.send_to(&h[..n], self.client);
        }
        if !corrupt && faults.duplicate > 0.0 && rng.random::<f64>() < faults.duplicate {
            let _ = out.send_to(&b[..n], self.client);
        }
        Ok(())
    }
}
