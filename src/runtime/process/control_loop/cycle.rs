//! The loop's cycle thread: newest sample in, kernel, command out; parameter sets swapped at a
//! cycle boundary. Waits as `[loop] wait` says — blocked on io's sample event, busy-polling,
//! or blocked until a short spin window before the next sample — and polls with back-off in
//! lockstep.

use super::manager::Live;
use crate::control::{Kernel, Prepared};
use crate::ipc::{Command, Endpoints, MAX_CHANNELS, MAX_MODAL, Sample};
use crate::rig::LoopWait;
use crate::rt::latency::{CycleTimes, Probe};
use crate::rt::now_ns;
use crate::runtime::process::{Flow, Task};
use crate::runtime::shared::service::Service;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

type SampleSub = Subscriber<ipc::Service, Sample, ()>;
/// A sample still in shared memory: released (back to io's pool) only after the answer is
/// sent, off the sample → command path.
type Received = iceoryx2::sample::Sample<ipc::Service, Sample, ()>;

/// The cycle's state.
pub(super) struct Cycle<'a> {
    pub svc: &'a Service,
    pub kernel: Kernel,
    pub excitation: super::excite::Runner,
    pub from_manager: rtrb::Consumer<Prepared>,
    pub activated: rtrb::Producer<(u64, u64)>,
    pub probe: Probe,
    pub live: Arc<Live>,
    pub lockstep: bool,
    /// How to wait (real time).
    pub wait: LoopWait,
    /// io's sample event (real time, `event` and `spin_then_event`).
    pub listener: Option<Listener<ipc::Service>>,
    pub samples: SampleSub,
    pub publisher: Publisher<ipc::Service, Command, ()>,
    /// Sample period [ns].
    pub period_ns: u64,
    /// Arrival time of the last sample [ns].
    pub last_rx: u64,
    /// Stamp the kernel for the latency budget (the rig file's `latency_budget`).
    pub budget: bool,
    /// Between cycles.
    pub state: State,
}

/// What one cycle leaves for the next.
#[derive(Default)]
pub(super) struct State {
    pending: Option<Prepared>,
    last_seq: Option<u64>,
    cycles: u64,
    idle: u32,
    /// The kernel's count as last shared with the manager.
    nonfinite: u64,
    /// Event wake-ups in a row that brought no sample.
    empty_wakes: u32,
}

impl<'a> Cycle<'a> {
    /// The cycle of `svc` with the kernel on `start`: its ports opened, its rings and probe.
    pub fn new(
        svc: &'a Service,
        opts: &super::LoopArgs,
        start: Prepared,
        (from_manager, activated): (rtrb::Consumer<Prepared>, rtrb::Producer<(u64, u64)>),
        probe: Probe,
        excitation: super::excite::Runner,
    ) -> Result<Self, super::LoopError> {
        let cfg = &svc.cfg;
        let live = Arc::new(Live::default());
        live.active_version.store(start.version, Ordering::Relaxed);
        let ep = &svc.endpoints;
        let samples = ep.samples().and_then(|f| Endpoints::subscriber(&f, 64))?;
        let publisher = ep.commands().and_then(|f| Endpoints::publisher(&f))?;
        let listener = if opts.lockstep || cfg.control.wait.spins_always() {
            None
        } else {
            Some(ep.sample_event().and_then(|f| Endpoints::listener(&f))?)
        };
        let ramp = (cfg.control.enable_ramp_ms * 1e-3 * cfg.rate_hz).round() as u32;
        let mut kernel = Kernel::new(start, ramp);
        kernel.set_enabled(true);
        Ok(Cycle {
            svc,
            kernel,
            excitation,
            from_manager,
            activated,
            probe,
            live,
            lockstep: opts.lockstep,
            wait: cfg.control.wait,
            listener,
            samples,
            publisher,
            period_ns: (1e9 / cfg.rate_hz) as u64,
            last_rx: now_ns(),
            budget: cfg.latency_budget,
            state: State::default(),
        })
    }
}

/// The real-time CPU time the event-driven loop may use without blocking [µs]: a cycle takes
/// microseconds and then blocks on io's event; a loop that spins instead (a bug) at its
/// priority above io, on io's CPU, is killed after this — io's watchdog then ramps the
/// actuators down and the supervisor restarts the loop — instead of holding off io for ever.
pub const RT_TIME_LIMIT_US: u64 = 50_000;

impl Task for Cycle<'_> {
    type Report = super::LoopReport;
    type Error = super::LoopError;

    fn start(&mut self) -> Result<(), super::LoopError> {
        let rt = &self.svc.cfg.control.rt;
        if !self.lockstep
            && rt.priority > 0
            && self.wait == LoopWait::Event
            && let Err(e) = crate::rt::setup::limit_rt_time(RT_TIME_LIMIT_US)
        {
            tracing::warn!("cannot cap the loop's real-time CPU time (RLIMIT_RTTIME): {e}");
        }
        Ok(())
    }

    #[inline]
    fn step(&mut self, stopping: bool) -> Result<Flow, super::LoopError> {
        if stopping {
            return Ok(Flow::Done);
        }
        let Some((s, t_rx)) = self.next_sample()? else {
            self.state.idle = self.state.idle.saturating_add(1);
            self.back_off(self.state.idle);
            return Ok(Flow::Continue);
        };
        self.state.idle = 0;
        self.answer(&s, t_rx)?;
        drop(s);
        Ok(Flow::Continue)
    }

    fn finish(&mut self) -> Result<super::LoopReport, super::LoopError> {
        Ok(super::LoopReport {
            cycles: self.live.cycles.load(Ordering::Relaxed),
            gaps: self.live.gaps.load(Ordering::Relaxed),
            dropped: self.probe.dropped,
        })
    }
}

impl Cycle<'_> {
    /// Sample `s` (arrived at `t_rx`) through the kernel, its command published.
    #[inline]
    fn answer(&mut self, s: &Sample, t_rx: u64) -> Result<(), super::LoopError> {
        let ch = self.svc.cfg.channels();
        let (na, ns) = (ch.actuators, ch.sensors);
        let (mut y, mut u) = ([0.0f64; MAX_CHANNELS], [0.0f64; MAX_CHANNELS]);
        let mut exc = [0.0f64; MAX_CHANNELS];
        let (mut my, mut mu) = ([0.0f64; MAX_MODAL], [0.0f64; MAX_MODAL]);
        self.last_rx = t_rx;
        if let Some(prev) = self.state.last_seq
            && s.seq > prev.saturating_add(1)
        {
            self.live
                .gaps
                .fetch_add(s.seq - prev - 1, Ordering::Relaxed);
        }
        self.state.last_seq = Some(s.seq);
        self.boundary(s.seq);
        y[..ns].copy_from_slice(&s.sensors[..ns]);
        let exc_id = self.excitation.sample(s.seq, &mut exc);
        let from = self.kernel.state(); // for the replay: what this command is computed from
        self.kernel.step(&y, &exc, &mut u, &mut my, &mut mu);
        let t_kernel = if self.budget { now_ns() } else { 0 };
        if self.kernel.nonfinite() != self.state.nonfinite {
            self.state.nonfinite = self.kernel.nonfinite();
            let mask = u64::from(self.kernel.disabled_mask());
            self.live.disabled.store(mask, Ordering::Relaxed);
            self.live
                .nonfinite
                .store(self.state.nonfinite, Ordering::Relaxed);
        }
        let active = self.kernel.active();
        let mut cmd = Command {
            n_actuators: na as u32,
            n_modal: active.n_channels as u32,
            seq: s.seq,
            t_rx_ns: t_rx,
            t_tx_ns: now_ns(),
            actuators: u,
            modal_y: my,
            modal_u: mu,
            param_version: active.version,
            excitation: exc,
            excitation_id: exc_id,
            t_kernel_ns: t_kernel,
            cycle: self.state.cycles,
            kernel_limit_v: active.limit_v,
            ..Command::zeroed()
        };
        cmd.set_kernel_state(&from);
        self.publisher.send_copy(cmd).map_err(|e| {
            super::LoopError::Transport(format!("publishing command {}: {e:?}", s.seq))
        })?;
        self.probe.push(CycleTimes {
            values: [
                t_rx.saturating_sub(s.t_pub_ns).max(1),
                (cmd.t_tx_ns - t_rx).max(1),
                0,
                0,
            ],
        });
        self.state.cycles += 1;
        self.live.cycles.store(self.state.cycles, Ordering::Relaxed);
        self.live.last_seq.store(s.seq, Ordering::Relaxed);
        Ok(())
    }

    /// Cycle boundary: take a prepared set, swap it in when due.
    #[inline]
    fn boundary(&mut self, seq: u64) {
        let pending = &mut self.state.pending;
        if let Ok(p) = self.from_manager.pop() {
            *pending = Some(p);
        }
        if let Some(p) = pending
            && (p.activate_at_seq == 0 || seq >= p.activate_at_seq)
        {
            self.kernel.swap(p);
            self.live.active_version.store(p.version, Ordering::Relaxed);
            let _ = self.activated.push((p.version, seq));
            *pending = None;
        }
    }

    /// The next sample, waiting as configured; `None` to come round again (stop flag checks).
    #[inline]
    fn next_sample(&mut self) -> Result<Option<(Received, u64)>, super::LoopError> {
        let sub = &self.samples;
        let fresh_ns = self.period_ns / 2;
        if let Some(s) = newest(sub, fresh_ns)? {
            return Ok(Some(s));
        }
        let Some(l) = self.listener.as_ref().filter(|_| !self.lockstep) else {
            return Ok(None); // spin or lockstep: the caller backs off
        };
        const BLOCK: Duration = Duration::from_millis(50);
        if let LoopWait::SpinThenEvent { spin_us } = self.wait {
            let spin_from = (self.last_rx + self.period_ns).saturating_sub(spin_us * 1000);
            let now = now_ns();
            if now < spin_from {
                let _ = l.timed_wait(|_| {}, Duration::from_nanos(spin_from - now));
                if let Some(s) = newest(sub, fresh_ns)? {
                    return Ok(Some(s));
                }
            }
            // a bounded spin: at most twice the window, then block again
            let until = now_ns() + 2 * spin_us * 1000;
            while now_ns() < until {
                if let Some(s) = newest(sub, fresh_ns)? {
                    return Ok(Some(s));
                }
                std::hint::spin_loop();
            }
        }
        let woke = l.timed_wait(|_| {}, BLOCK).is_ok();
        let got = newest(sub, fresh_ns)?;
        // a broken event, or wake-ups without samples (a stray notifier), must not turn the
        // wait into a spin: by default the loop runs above io on io's CPU and would hold off
        // io's clock. One empty wake-up per sample is normal (its event, already taken).
        self.state.empty_wakes = if got.is_some() {
            0
        } else {
            self.state.empty_wakes + 1
        };
        if !woke || self.state.empty_wakes > 16 {
            self.state.empty_wakes = 0;
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(got)
    }

    #[inline]
    fn back_off(&self, idle: u32) {
        if self.listener.is_some() && !self.lockstep {
            return; // the event wait did the waiting
        }
        if self.lockstep && idle > 20_000 {
            std::thread::yield_now();
        }
        if idle > 2_000_000 {
            std::thread::sleep(std::time::Duration::from_micros(100));
        }
        std::hint::spin_loop();
    }
}

/// Asks for every cache line of a sample io has just written on its CPU at once, so that
/// their transfers overlap (the kernel reads the sensors a few instructions later).
#[inline(always)]
fn prefetch(s: &Sample) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let p = (s as *const Sample).cast::<i8>();
        let mut off = 0;
        while off < std::mem::size_of::<Sample>() {
            // SAFETY: a prefetch never faults; `p + off` lies inside the sample.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p.add(off)) };
            off += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = s;
}

/// The newest queued sample with its arrival time (older ones are skipped: the seq check
/// counts them). A sample published less than `fresh_ns` before it arrived is answered at
/// once, without another `receive` (≈ 1 000 instructions) to look behind it: io publishes one
/// per period, so normally nothing newer is queued. Where two are fresh at once — io catching
/// up after a stall, or two frames of a box arriving together — both are answered in order,
/// the older one late for io as it would be anyway. A stale one, or one stamped in the future
/// (not io's clock), makes the loop look for newer ones.
#[inline]
fn newest(sub: &SampleSub, fresh_ns: u64) -> Result<Option<(Received, u64)>, super::LoopError> {
    let mut newest = None;
    loop {
        match sub.receive() {
            Ok(Some(s)) => {
                prefetch(&s);
                let t_rx = now_ns();
                if s.t_pub_ns <= t_rx && t_rx - s.t_pub_ns < fresh_ns {
                    return Ok(Some((s, t_rx)));
                }
                newest = Some((s, t_rx));
            }
            Ok(None) => return Ok(newest),
            Err(e) => {
                return Err(super::LoopError::Transport(format!(
                    "receiving samples: {e:?}"
                )));
            }
        }
    }
}
