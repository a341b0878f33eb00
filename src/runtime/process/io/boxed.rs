//! io's cycle when the backend owns the tick (the cRIO box): take the box's sample, publish
//! it, then forward the loop's answer to the box as soon as it arrives — before the box's
//! next tick, so the delay is one sample as with the simulator — or, when it has not arrived
//! in time, hold / zero and ramp exactly as with io's own clock. In lockstep the box waits for
//! the answer, and io waits for it (for ever before the first one, then `lockstep_timeout_ms`).
//!
//! Its latency stages are the link's legs around the loop ([`super::status::LINK_STAGES`]):
//! box → io, io → loop → io (e2e), io → box, and the box's own reply time; the link's
//! counters go to status every 1024 samples and at every seq jump.

use super::{Cycle, IoArgs, IoError, take_answer};
use crate::ipc::{Command, Sample};
use crate::rt::clock::{poll_until, sleep_until};
use crate::rt::latency::CycleTimes;
use crate::rt::now_ns;
use crate::runtime::process::Flow;
use crate::runtime::shared::service::Service;
use iceoryx2::port::update_connections::UpdateConnections;
use std::time::Duration;

/// The cycle's state between steps.
#[derive(Debug, Default)]
pub(super) struct BoxState {
    /// The previous sample (seq, tick time), whose answer goes to the box next.
    prev: Option<(u64, u64)>,
    stack: f64,
    flags: u32,
    /// The loop has answered once (lockstep waits for ever before that).
    started: bool,
    /// How long an answer may take [ns]: before the box's next tick (10 µs for the way
    /// there), or lockstep's timeout.
    within: u64,
    /// Real time: `--seconds` of the wall clock end the run whatever the link does (2 s more
    /// for a reconnection in flight).
    wall_end: Option<u64>,
    /// Real time: the box's seq that ends the run.
    seq_end: Option<u64>,
}

impl BoxState {
    pub(super) fn new(svc: &Service, opts: &IoArgs, budget: Option<u64>) -> BoxState {
        let cfg = &svc.cfg;
        let lockstep = opts.lockstep;
        let period = (1e9 / cfg.rate_hz) as u64;
        BoxState {
            within: if lockstep {
                cfg.io.lockstep_timeout_ms.saturating_mul(1_000_000)
            } else {
                period.saturating_sub(10_000)
            },
            wall_end: match (lockstep, budget) {
                (false, Some(b)) => {
                    Some(now_ns() + (b as f64 / cfg.rate_hz * 1e9) as u64 + 2_000_000_000)
                }
                _ => None,
            },
            seq_end: if lockstep { None } else { budget },
            ..BoxState::default()
        }
    }
}

impl Cycle<'_> {
    /// One sample of the box: its answer to the previous one forwarded, this one taken and
    /// published.
    pub(super) fn box_step(&mut self) -> Result<Flow, IoError> {
        let st = &self.boxed;
        if st
            .seq_end
            .is_some_and(|b| st.prev.is_some_and(|p| p.0 + 1 >= b))
        {
            return Ok(Flow::Done);
        }
        let cfg = &self.svc.cfg;
        let (na, ns) = (cfg.channels().actuators, cfg.channels().sensors);
        let lockstep = self.opts.lockstep;
        let mut times = [0u64; 4];
        if let Some((seq, t_sample)) = self.boxed.prev {
            let timeout = if lockstep && !self.boxed.started {
                u64::MAX
            } else {
                (self.boxed.within).saturating_sub(now_ns().saturating_sub(t_sample))
            };
            let answer = self.await_answer(seq, timeout, lockstep);
            self.boxed.started |= answer.is_some();
            let (f, event) = self.outputs.tick(answer.as_ref().map(|a| &a.0));
            self.note(event, f);
            self.boxed.flags = f;
            self.boxed.stack = self.dist.sample();
            self.backend
                .write(&self.outputs.values()[..na], self.boxed.stack)?;
            if let Some((c, _)) = answer {
                times[1] = c.t_tx_ns.saturating_sub(t_sample).max(1);
            }
        }
        let Some(tick) = self.next_box_sample()? else {
            return Ok(Flow::Done);
        };
        let link = tick.link;
        (times[0], times[2], times[3]) = (link.box_to_io, link.io_to_box, link.box_reply);
        let prev = self.boxed.prev;
        if (self.k.is_multiple_of(1024) || tick.seq != prev.map_or(0, |p| p.0 + 1))
            && let Some(c) = self.backend.link()
        {
            self.live.link.store(&c); // the status thread reports the gap
        }
        let acc = self.backend.read(&mut self.y[..ns])?;
        let lock = if lockstep { Sample::LOCKSTEP } else { 0 };
        let (flags, stack) = (self.boxed.flags, self.boxed.stack);
        let mut sample = self.sample(tick.seq, tick.at_ns, flags | lock, acc, stack);
        if let Some(a) = self.backend.applied() {
            // what reached the structure, as the box reports it
            (sample.actuators, sample.stack) = (a.actuators, a.stack);
            sample.flags |= a.flags;
        }
        self.emit(&sample)?;
        self.probe.push(CycleTimes { values: times });
        self.boxed.prev = Some((tick.seq, tick.at_ns));
        self.k += 1;
        Ok(Flow::Continue)
    }

    /// The loop's command answering sample `seq`, waited for at most `timeout_ns`. In real
    /// time io sleeps between polls (15 µs, then 10 µs; timer slack 1 ns): it runs above the
    /// loop, often on the same CPU, so a spinning io would keep the loop from answering.
    fn await_answer(&self, seq: u64, timeout_ns: u64, lockstep: bool) -> Option<(Command, u64)> {
        let ports = &self.ports;
        let mut answer = None;
        let mut last_update = now_ns();
        let mut ready = || {
            if now_ns() - last_update > 5_000_000 {
                // a loop that subscribed late gets the history sample only after this
                let _ = ports.publisher.update_connections();
                last_update = now_ns();
            }
            take_answer(&ports.commands, Some(seq), &self.live, &mut answer) || self.svc.stopping()
        };
        if lockstep {
            poll_until(ready, timeout_ns, 2000, 20);
        } else {
            // first long enough for the loop's wake-up and cycle, then in 10 µs steps
            let end = now_ns().saturating_add(timeout_ns);
            let mut step = 15_000;
            while !ready() && now_ns() < end {
                sleep_until((now_ns() + step).min(end));
                step = 10_000;
            }
        }
        answer
    }

    /// Blocks for the box's next sample, checking the stop flag and `wall_end` every 100 ms
    /// and passing the link's counters to status while none comes.
    fn next_box_sample(
        &mut self,
    ) -> Result<Option<crate::runtime::shared::backend::BoxTick>, IoError> {
        let wall_end = self.boxed.wall_end;
        loop {
            if let Some(t) = self.backend.poll_tick(Duration::from_millis(100))? {
                return Ok(Some(t));
            }
            if let Some(c) = self.backend.link() {
                self.live.link.store(&c);
            }
            if self.svc.stopping() {
                return Ok(None);
            }
            if wall_end.is_some_and(|e| now_ns() >= e) {
                tracing::warn!("--seconds ran out while no sample came from the box");
                return Ok(None);
            }
        }
    }
}
