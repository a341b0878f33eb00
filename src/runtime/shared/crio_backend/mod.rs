//! The io backend that speaks the cRIO link (`docs/crio-protocol.md`): the box owns the
//! tick. `start` connects (retrying while an emulator comes up), negotiates the channel
//! layout — refusing a box whose rate or channel map is not the rig's — and starts the
//! session; `poll_tick` takes the box's next valid sample frame; `read` converts its counts to
//! volts; `write` sends the command answering it; `applied` says what the box actually drove
//! during the sample (its `applied_ack` and status bits, quantised as it quantises).
//!
//! The link survives the box: a closed control connection, a protocol error or 1 s without a
//! sample frame (§ 8) ends the session, and `poll_tick` reconnects (one attempt per call, so
//! io's stop flag is honoured) into a new session whose seqs continue io's after a gap as
//! long as the outage ([`SeqMap`]). Failed attempts back off and are bounded ([`Reconnect`]):
//! past `max_reconnects` in a row io gives up with the last reason. Each sample also
//! completes the link's latency legs ([`crate::crio::timing`]).

mod link;
mod reconnect;

use super::backend::{Applied, Backend, BackendError, BoxTick, Clocking, LinkTimes};
use crate::crio::calibration::Calibration;
use crate::crio::control::channel_names;
use crate::crio::frame::{MAX_FRAME, SampleFrame};
use crate::crio::session::{LinkStats, SeqMap, Verdict};
use crate::crio::timing::{Exchange, OffsetFilter};
use crate::ipc::{LinkCounters, MAX_CHANNELS, Sample};
use crate::rig::{BackendConfig, Channels, RigConfig};
use crate::rt::now_ns;
use link::{ControlNews, Link, Refusal, Spec};
use reconnect::Reconnect;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How long `start` keeps trying to reach the box.
pub const CONNECT_FOR: Duration = Duration::from_secs(5);
/// One TCP connect attempt.
const CONNECT_TIMEOUT: Duration = Duration::from_millis(500);
/// A session that delivered this many frames (0.1 s at 10 kHz) was healthy: its loss is retried
/// at once and resets the count of failed attempts.
pub const HEALTHY_FRAMES: u64 = 1000;

fn hw(e: impl std::fmt::Display) -> BackendError {
    BackendError::Hardware(e.to_string())
}

/// The command last sent: what the box's report of it is matched against.
#[derive(Debug, Clone, Copy)]
struct Sent {
    ack: u64,
    t1_box: u64,
    t2_rx: u64,
    t3_tx: u64,
}

/// What the box said of itself.
#[derive(Debug, Clone, Copy, Default)]
struct BoxNews {
    faults: u64,
    last_fault_code: u64,
    last_fault_seq: u64,
    late_at_box: u64,
    unknown_applied: u64,
}

/// The cRIO link as a [`Backend`].
pub struct CrioBackend {
    address: SocketAddr,
    ch: Channels,
    ai: Calibration,
    ao: Calibration,
    /// Per input, in map order: the converter with the channel's zero point and gain.
    cal_in: Vec<Calibration>,
    /// Per output, in map order.
    cal_out: Vec<Calibration>,
    rate_hz: f64,
    lockstep: bool,
    lockstep_timeout_ms: u64,
    stop: Arc<AtomicBool>,
    link: Option<Link>,
    /// The frame being answered and its io seq.
    current: Option<(SampleFrame, u64)>,
    /// What the box applied during the current frame's tick.
    applied: Option<Applied>,
    sent: Option<Sent>,
    seqs: SeqMap,
    sync: OffsetFilter,
    /// Counters of the sessions that ended.
    closed: LinkStats,
    sessions: u64,
    news: BoxNews,
    /// io's clock at the last accepted frame.
    last_rx: u64,
    retry: Reconnect,
    /// Why the link cannot go on (a mismatched box, or too many failed attempts).
    gave_up: Option<BackendError>,
    silent_since: Option<u64>,
    buf: [u8; MAX_FRAME],
}

impl CrioBackend {
    /// The backend of a rig whose `[io] backend` is a cRIO link: the rig's channels (sensors
    /// and acc in, actuators and stack out), inputs of `ai_bits`, ±`range_v` everywhere,
    /// each channel's calibration, the reconnection policy.
    pub fn from_rig(
        cfg: &RigConfig,
        lockstep: bool,
        stop: Arc<AtomicBool>,
    ) -> Result<Self, BackendError> {
        let BackendConfig::Crio {
            address,
            ai_bits,
            range_v,
            calibration,
            max_reconnects,
            reconnect_backoff_ms,
            ..
        } = &cfg.io.backend
        else {
            return Err(BackendError::Config("not a cRIO backend".into()));
        };
        let address = address
            .parse()
            .map_err(|e| BackendError::Config(format!("address '{address}': {e}")))?;
        let ao = Calibration {
            bits: 16,
            lo: -range_v,
            hi: *range_v,
            gain: 1.0,
            zero: 0.0,
        };
        let ai = Calibration {
            bits: *ai_bits,
            ..ao
        };
        let ch = cfg.channels();
        let names = channel_names(ch.actuators);
        let cal = |name: &String, base: Calibration| {
            calibration.get(name).map_or(base, |c| Calibration {
                gain: c.gain,
                zero: c.zero,
                ..base
            })
        };
        let n_ai = ch.sensors + 1;
        let cal_in: Vec<Calibration> = names[..n_ai].iter().map(|n| cal(n, ai)).collect();
        let cal_out: Vec<Calibration> = names[n_ai..].iter().map(|n| cal(n, ao)).collect();
        for c in cal_in.iter().chain(&cal_out) {
            c.validate().map_err(BackendError::Config)?;
        }
        Ok(CrioBackend {
            address,
            ch,
            ai,
            ao,
            cal_in,
            cal_out,
            rate_hz: cfg.rate_hz,
            lockstep,
            lockstep_timeout_ms: cfg.io.lockstep_timeout_ms,
            stop,
            link: None,
            current: None,
            applied: None,
            sent: None,
            seqs: SeqMap::default(),
            sync: OffsetFilter::default(),
            closed: LinkStats::default(),
            sessions: 0,
            news: BoxNews::default(),
            last_rx: 0,
            retry: Reconnect::new(*max_reconnects, *reconnect_backoff_ms),
            gave_up: None,
            silent_since: None,
            buf: [0; MAX_FRAME],
        })
    }

    /// The link's counters over every session so far.
    pub fn stats(&self) -> LinkStats {
        self.link
            .as_ref()
            .map_or(self.closed, |l| self.closed.plus(&l.rx.stats))
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn spec(&self) -> Spec<'_> {
        Spec {
            address: self.address,
            ch: self.ch,
            ai: &self.ai,
            ao: &self.ao,
            rate_hz: self.rate_hz,
            lockstep: self.lockstep,
            lockstep_timeout_ms: self.lockstep_timeout_ms,
            stop: &self.stop,
        }
    }

    /// A new session; the seqs skip what the outage since the last frame cost.
    fn begin(&mut self, l: Link) {
        if self.sessions > 0 && self.seqs.started() {
            // the box's ticks during the outage, less the one the new session starts with
            // (lockstep: its clock stood still); at least one, so the log shows every outage
            let ticks = if self.lockstep {
                0
            } else {
                (now_ns().saturating_sub(self.last_rx) as f64 * self.rate_hz / 1e9).round() as u64
            };
            let skip = ticks.saturating_sub(1).max(1);
            tracing::warn!(
                "cRIO link: reconnected (session {}); {skip} samples skipped for the outage",
                self.sessions + 1
            );
            self.seqs.new_session(skip);
        } else if self.sessions > 0 {
            tracing::warn!(
                "cRIO link: reconnected (session {}); no sample was taken before",
                self.sessions + 1
            );
        }
        self.sessions += 1;
        (self.link, self.current, self.sent, self.applied) = (Some(l), None, None, None);
        self.sync = OffsetFilter::default();
        self.silent_since = None;
    }

    /// Ends the session (its counters kept; the frame in hand stays readable); `poll_tick`
    /// reconnects. A session lost before it delivered [`HEALTHY_FRAMES`] is a failed attempt.
    fn lose(&mut self, why: &str) {
        let Some(l) = self.link.take() else {
            return;
        };
        self.closed = self.closed.plus(&l.rx.stats);
        self.news.unknown_applied += l.outputs.unknown;
        if l.rx.stats.accepted >= HEALTHY_FRAMES {
            tracing::warn!("cRIO link lost ({why}); reconnecting");
            self.retry.healthy(now_ns());
        } else {
            self.failed(why);
        }
    }

    /// One more failed attempt: back off, or give up past the limit.
    fn failed(&mut self, why: &str) {
        match self.retry.failed(now_ns()) {
            Some(ms) => tracing::warn!(
                "cRIO link: {why}; {} failed in a row, next attempt in {ms} ms",
                self.retry.failures()
            ),
            None => {
                self.gave_up = Some(hw(format!(
                    "cRIO link to {}: gave up after {} failed attempts in a row (io.backend.max_reconnects = {}); the last: {why}",
                    self.address,
                    self.retry.failures(),
                    self.retry.max()
                )))
            }
        }
    }

    /// One reconnection attempt, if one is due.
    fn reconnect(&mut self, timeout: Duration) {
        let now = now_ns();
        if let Some(wait) = self.retry.wait(now) {
            std::thread::sleep(Duration::from_nanos(wait).min(timeout));
            return;
        }
        let r = link::connect(&self.address, CONNECT_TIMEOUT)
            .map_err(Refusal::Retry)
            .and_then(|tcp| link::handshake(&self.spec(), tcp));
        match r {
            Ok(l) => self.begin(l),
            Err(Refusal::Permanent(why)) => self.gave_up = Some(BackendError::Refused(why)),
            Err(Refusal::Retry(why)) => self.failed(&why),
            Err(Refusal::Stopped) => {}
        }
    }

    /// Looks at the control connection; a closed one or a protocol error loses the link.
    fn watch_control(&mut self) {
        let Some(l) = self.link.as_mut() else { return };
        match l.control() {
            ControlNews::Quiet => {}
            ControlNews::Fault(code, seq, text) => {
                l.outputs.tripped_at(seq);
                self.news.faults += 1;
                self.news.last_fault_code = code as u64;
                self.news.last_fault_seq = self.seqs.peek(seq);
                tracing::warn!(
                    "cRIO box fault {code} at its sample {seq} (io sample {}): {text}; START sent to clear it",
                    self.news.last_fault_seq
                );
            }
            ControlNews::Lost(why) => self.lose(&why),
        }
    }

    /// A frame taken: its io seq, the latency legs it completes, what the box applied.
    fn accept(&mut self, f: SampleFrame, t_rx: u64) -> BoxTick {
        let seq = self.seqs.map(f.seq);
        let mut link = LinkTimes::default();
        if f.reply_ns != u32::MAX && f.seq > 0 {
            link.box_reply = f.reply_ns.max(1) as u64;
        }
        if let Some(s) = self
            .sent
            .filter(|s| s.ack == f.applied_ack && link.box_reply > 0)
        {
            let legs = self.sync.take(&Exchange {
                t1: s.t1_box,
                t2: s.t2_rx,
                t3: s.t3_tx,
                t4: s.t1_box + f.reply_ns as u64,
            });
            link.io_to_box = legs.up;
        }
        if let Some(th) = self.sync.offset() {
            let down = t_rx as i128 - th as i128 - f.box_time_ns as i128;
            link.box_to_io = down.clamp(1, u64::MAX as i128) as u64;
        }
        self.applied = Some(self.applied_during(&f));
        (self.current, self.last_rx, self.silent_since) = (Some((f, seq)), t_rx, None);
        // a look at the control connection every 0.1 s of frames (at most 1024)
        if (f.seq + 1).is_multiple_of(((self.rate_hz / 10.0) as u64).clamp(1, 1024)) {
            self.watch_control();
        }
        BoxTick {
            at_ns: t_rx,
            seq,
            link,
        }
    }

    /// The outputs the box drove during `f`'s tick, in volts, and the flags that say why they
    /// are not io's command.
    fn applied_during(&mut self, f: &SampleFrame) -> Applied {
        let na = self.ch.actuators;
        let Some(l) = self.link.as_mut() else {
            return Applied {
                actuators: [0.0; MAX_CHANNELS],
                stack: 0.0,
                flags: Sample::MISS,
            };
        };
        let a = l.outputs.on_frame(f);
        let sent_answer = self
            .sent
            .is_some_and(|s| s.ack.checked_add(1) == Some(f.seq));
        let mut flags = 0;
        if a.not_the_answer {
            flags |= Sample::MISS;
        }
        if a.watchdog {
            flags |= Sample::WATCHDOG | Sample::BOX_WATCHDOG;
        }
        if a.estop {
            flags |= Sample::BOX_ESTOP;
        }
        if a.not_the_answer && sent_answer && !a.watchdog && !a.estop {
            flags |= Sample::BOX_LATE;
            self.news.late_at_box += 1;
        }
        let mut actuators = [0.0; MAX_CHANNELS];
        for (i, v) in actuators.iter_mut().enumerate().take(na) {
            *v = self.cal_out[i].to_volts(a.counts[i]);
        }
        Applied {
            actuators,
            stack: self.cal_out[na].to_volts(a.counts[na]),
            flags,
        }
    }

    /// A poll without a frame: a long silence loses the link.
    fn silence(&mut self) {
        let now = now_ns();
        let since = *self.silent_since.get_or_insert(now);
        self.watch_control();
        let Some(l) = self.link.as_ref() else { return };
        if now - since < l.lost_after_ns {
            return;
        }
        let s = l.rx.stats;
        let why = format!(
            "no valid sample frame for {} ms{} ({} malformed, {} of another session, {} from another address than {})",
            l.lost_after_ns / 1_000_000,
            if s.accepted == 0 { " after START" } else { "" },
            s.malformed(),
            s.wrong_session,
            s.foreign,
            l.box_ip
        );
        self.lose(&why);
    }

    /// Takes datagrams until an accepted frame or `timeout`.
    fn receive(&mut self, timeout: Duration) -> Result<Option<BoxTick>, BackendError> {
        let Some(l) = self.link.as_mut() else {
            return Ok(None);
        };
        let timeout = timeout.max(Duration::from_micros(1));
        if l.timeout != Some(timeout) {
            l.udp.set_read_timeout(Some(timeout)).map_err(hw)?;
            l.timeout = Some(timeout);
        }
        let end = now_ns() + timeout.as_nanos() as u64;
        loop {
            match l.udp.recv_from(&mut self.buf) {
                Ok((_, from)) if from.ip() != l.box_ip => l.rx.stats.foreign += 1,
                Ok((n, _)) => match l.rx.receive(&self.buf[..n]) {
                    (Verdict::Accepted { .. }, Some(f)) => {
                        return Ok(Some(self.accept(f, now_ns())));
                    }
                    (Verdict::Jump { newest, seq }, _) => {
                        let after = newest.map_or("as the session's first frame".into(), |n| {
                            format!("after {n}")
                        });
                        self.lose(&format!(
                            "protocol error: sample seq {seq} {after} is further than a second of frames"
                        ));
                        return Ok(None);
                    }
                    _ => {}
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    return Ok(None);
                }
                Err(e) => {
                    self.lose(&format!("sample socket: {e}"));
                    return Ok(None);
                }
            }
            if now_ns() >= end {
                return Ok(None);
            }
        }
    }
}

impl Backend for CrioBackend {
    fn channels(&self) -> Channels {
        self.ch
    }

    fn clocking(&self) -> Clocking {
        Clocking::OwnsTick
    }

    fn start(&mut self) -> Result<(), BackendError> {
        let end = std::time::Instant::now() + CONNECT_FOR;
        let tcp = loop {
            if self.stopping() {
                return Ok(());
            }
            match link::connect(&self.address, CONNECT_TIMEOUT) {
                Ok(s) => break s,
                Err(e) if std::time::Instant::now() >= end => return Err(hw(e)),
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        };
        match link::handshake(&self.spec(), tcp) {
            Ok(l) => {
                self.begin(l);
                Ok(())
            }
            Err(Refusal::Permanent(why)) => Err(BackendError::Refused(why)),
            Err(Refusal::Retry(why)) => Err(hw(why)),
            Err(Refusal::Stopped) => Ok(()),
        }
    }

    fn poll_tick(&mut self, timeout: Duration) -> Result<Option<BoxTick>, BackendError> {
        if self.link.is_none() && self.gave_up.is_none() {
            self.reconnect(timeout);
        }
        if let Some(e) = self.gave_up.take() {
            return Err(e);
        }
        if let Some(t) = self.receive(timeout)? {
            return Ok(Some(t));
        }
        self.silence();
        match self.gave_up.take() {
            Some(e) => Err(e),
            None => Ok(None),
        }
    }

    fn write(&mut self, actuators: &[f64], stack: f64) -> Result<(), BackendError> {
        let (Some(l), Some((f, _))) = (self.link.as_mut(), self.current) else {
            return Ok(()); // nothing to answer (yet, or while the link is down)
        };
        let na = self.ch.actuators;
        for ((c, v), cal) in l
            .cmd
            .counts
            .iter_mut()
            .zip(actuators[..na].iter().chain([&stack]))
            .zip(&self.cal_out)
        {
            *c = cal.to_counts(*v).0;
        }
        l.cmd.ack_seq = f.seq;
        let t3 = now_ns();
        l.cmd.client_time_ns = t3;
        let n = l.cmd.encode(&mut self.buf);
        l.cmd.seq += 1;
        l.outputs.sent(f.seq, &l.cmd.counts[..na + 1]);
        if let Err(e) = l.udp.send_to(&self.buf[..n], l.cmd_to) {
            self.lose(&format!("command socket: {e}"));
            return Ok(());
        }
        self.sent = Some(Sent {
            ack: f.seq,
            t1_box: f.box_time_ns,
            t2_rx: self.last_rx,
            t3_tx: t3,
        });
        Ok(())
    }

    fn read(&mut self, sensors: &mut [f64]) -> Result<f64, BackendError> {
        let (f, _) = self.current.ok_or(BackendError::NotStarted)?;
        let ns = self.ch.sensors;
        for ((s, c), cal) in sensors[..ns].iter_mut().zip(&f.counts).zip(&self.cal_in) {
            *s = cal.to_volts(*c);
        }
        Ok(self.cal_in[ns].to_volts(f.counts[ns]))
    }

    fn applied(&self) -> Option<Applied> {
        self.applied
    }

    fn link(&self) -> Option<LinkCounters> {
        let s = self.stats();
        let n = &self.news;
        Some(LinkCounters {
            sessions: self.sessions,
            accepted: s.accepted,
            lost: s.lost,
            outage: self.seqs.outage,
            stale: s.stale,
            duplicate: s.duplicate,
            malformed: s.malformed(),
            bad_crc: s.bad_crc,
            wrong_session: s.wrong_session,
            foreign: s.foreign,
            jumped: s.jumped,
            faults: n.faults,
            last_fault_code: n.last_fault_code,
            last_fault_seq: n.last_fault_seq,
            late_at_box: n.late_at_box,
            failed_attempts: self.retry.failures() as u64,
        })
    }

    fn stop(&mut self) -> Result<(), BackendError> {
        let s = self.stats();
        tracing::info!(
            "cRIO link: {} sessions, {} samples, {} lost, {} skipped for outages, {} stale, {} duplicate, {} malformed ({} CRC), {} of another session, {} from another address, {} seq jumps",
            self.sessions,
            s.accepted,
            s.lost,
            self.seqs.outage,
            s.stale,
            s.duplicate,
            s.malformed(),
            s.bad_crc,
            s.wrong_session,
            s.foreign,
            s.jumped
        );
        let n = &self.news;
        let unknown = n.unknown_applied + self.link.as_ref().map_or(0, |l| l.outputs.unknown);
        tracing::info!(
            "cRIO link: {} commands late at the box, {} box faults, {unknown} frames naming a command io never sent",
            n.late_at_box,
            n.faults
        );
        if let Some(th) = self.sync.offset().filter(|_| !self.lockstep) {
            tracing::info!(
                "cRIO link: clock offset io − box {th} ns (the fastest exchange of the last window)"
            );
        }
        if let Some(mut l) = self.link.take() {
            let _ = l.tcp.set_nonblocking(false);
            let _ = l.tcp.set_write_timeout(Some(Duration::from_millis(500)));
            let _ = crate::crio::control::Control::Stop(l.cmd.session).write(&mut l.tcp);
        }
        Ok(())
    }
}
