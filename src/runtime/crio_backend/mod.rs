//! The io backend that speaks the cRIO link (`docs/crio-protocol.md`): the box owns the
//! tick. `start` connects (retrying while an emulator comes up), negotiates the channel
//! layout and starts the session; `poll_tick` takes the box's next valid sample frame;
//! `read` converts its counts to volts; `write` sends the command answering it.
//!
//! The link survives the box: a closed control connection, a broken socket or 1 s without a
//! sample frame (§ 8) ends the session, and `poll_tick` reconnects (one attempt per call, so
//! io's stop flag is honoured) into a new session whose seqs continue io's after a gap as
//! long as the outage ([`SeqMap`]). Each sample also completes the link's latency legs
//! ([`crate::crio::timing`]).

mod link;

use super::backend::{Backend, BackendError, BoxTick, Clocking, LinkTimes};
use crate::crio::calibration::Calibration;
use crate::crio::frame::{MAX_FRAME, SampleFrame};
use crate::crio::session::{LOST_AFTER_MS, LinkStats, SeqMap, Verdict};
use crate::crio::timing::{Exchange, OffsetFilter};
use crate::ipc::LinkCounters;
use crate::rig::Channels;
use crate::rt::now_ns;
use link::{ControlNews, Link, Spec};
use std::net::SocketAddr;
use std::time::Duration;

/// How long `start` keeps trying to reach the box.
pub const CONNECT_FOR: Duration = Duration::from_secs(5);
/// Accepted frames between two looks at the control connection.
const CONTROL_EVERY: u64 = 1024;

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

/// The cRIO link as a [`Backend`].
pub struct CrioBackend {
    address: SocketAddr,
    ch: Channels,
    ai: Calibration,
    ao: Calibration,
    rate_hz: f64,
    lockstep: bool,
    link: Option<Link>,
    /// The frame being answered and its io seq.
    current: Option<(SampleFrame, u64)>,
    sent: Option<Sent>,
    seqs: SeqMap,
    sync: OffsetFilter,
    /// Counters of the sessions that ended.
    closed: LinkStats,
    sessions: u64,
    /// io's clock at the last accepted frame.
    last_rx: u64,
    next_attempt: u64,
    silent_since: Option<u64>,
    buf: [u8; MAX_FRAME],
}

impl CrioBackend {
    /// A backend for the box at `address` with the rig's channels (sensors + acc in, actuators
    /// + stack out), inputs of `ai_bits`, ±`range_v` everywhere.
    pub fn new(
        address: &str,
        ch: Channels,
        ai_bits: u8,
        range_v: f64,
        rate_hz: f64,
        lockstep: bool,
    ) -> Result<Self, BackendError> {
        let address = address
            .parse()
            .map_err(|e| BackendError::Config(format!("address '{address}': {e}")))?;
        let ao = Calibration {
            bits: 16,
            lo: -range_v,
            hi: range_v,
            gain: 1.0,
            zero: 0.0,
        };
        let ai = Calibration {
            bits: ai_bits,
            ..ao
        };
        ai.validate().map_err(BackendError::Config)?;
        Ok(CrioBackend {
            address,
            ch,
            ai,
            ao,
            rate_hz,
            lockstep,
            link: None,
            current: None,
            sent: None,
            seqs: SeqMap::default(),
            sync: OffsetFilter::default(),
            closed: LinkStats::default(),
            sessions: 0,
            last_rx: 0,
            next_attempt: 0,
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

    fn spec(&self) -> Spec<'_> {
        Spec {
            address: self.address,
            ch: self.ch,
            ai: &self.ai,
            ao: &self.ao,
            rate_hz: self.rate_hz,
            lockstep: self.lockstep,
        }
    }

    /// A new session on `tcp`; the seqs skip what the outage since the last frame cost.
    fn open(&mut self, tcp: std::net::TcpStream) -> Result<(), BackendError> {
        let l = link::handshake(&self.spec(), tcp)?;
        if self.sessions > 0 {
            // the box's ticks during the outage, less the one the new session starts with
            // (lockstep: its clock stood still); at least one, so the log shows every outage
            let ticks = if self.lockstep {
                0
            } else {
                (now_ns().saturating_sub(self.last_rx) as f64 * self.rate_hz / 1e9).round() as u64
            };
            let skip = ticks.saturating_sub(1).max(1);
            tracing::warn!("cRIO link: reconnected; {skip} samples skipped for the outage");
            self.seqs.new_session(skip);
        }
        self.sessions += 1;
        (self.link, self.current, self.sent) = (Some(l), None, None);
        self.sync = OffsetFilter::default();
        self.silent_since = None;
        Ok(())
    }

    /// Ends the session (its counters kept); `poll_tick` reconnects.
    fn lose(&mut self, why: &str) {
        if let Some(l) = self.link.take() {
            self.closed = self.closed.plus(&l.rx.stats);
            tracing::warn!("cRIO link lost ({why}); reconnecting");
        }
        self.next_attempt = now_ns();
    }

    /// One reconnection attempt, if one is due.
    fn reconnect(&mut self, timeout: Duration) -> Result<(), BackendError> {
        let now = now_ns();
        if now < self.next_attempt {
            std::thread::sleep(Duration::from_nanos(self.next_attempt - now).min(timeout));
            return Ok(());
        }
        let wait = timeout.clamp(Duration::from_millis(1), Duration::from_millis(200));
        match link::connect(&self.address, wait) {
            Ok(tcp) => self.open(tcp).or_else(|e| {
                tracing::warn!("cRIO link: {e}");
                self.next_attempt = now_ns() + 100_000_000;
                Ok(())
            }),
            Err(_) => {
                self.next_attempt = now_ns() + 50_000_000;
                Ok(())
            }
        }
    }

    /// Looks at the control connection; a closed one loses the link.
    fn watch_control(&mut self) {
        let Some(l) = self.link.as_mut() else { return };
        match l.control() {
            ControlNews::Quiet => {}
            ControlNews::Fault(code, seq, text) => {
                tracing::warn!("cRIO box fault {code} at its sample {seq}: {text}; restarted")
            }
            ControlNews::Closed => self.lose("the box closed the control connection"),
        }
    }

    /// A frame taken: its io seq, the latency legs it completes.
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
        (self.current, self.last_rx, self.silent_since) = (Some((f, seq)), t_rx, None);
        if (f.seq + 1).is_multiple_of(CONTROL_EVERY) {
            self.watch_control();
        }
        BoxTick {
            at_ns: t_rx,
            seq,
            link,
        }
    }

    /// A poll without a frame: a long silence loses the link.
    fn silence(&mut self) {
        let now = now_ns();
        let since = *self.silent_since.get_or_insert(now);
        self.watch_control();
        if self.link.is_some() && now - since >= LOST_AFTER_MS * 1_000_000 {
            self.lose("no sample frame for 1 s");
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
            match link::connect(&self.address, Duration::from_secs(1)) {
                Ok(s) => break s,
                Err(e) if std::time::Instant::now() >= end => return Err(e),
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        };
        self.open(tcp)
    }

    fn poll_tick(&mut self, timeout: Duration) -> Result<Option<BoxTick>, BackendError> {
        if self.link.is_none() {
            self.reconnect(timeout)?;
        }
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
            match l.udp.recv(&mut self.buf) {
                Ok(n) => {
                    if let (Verdict::Accepted { .. }, Some(f)) = l.rx.receive(&self.buf[..n]) {
                        return Ok(Some(self.accept(f, now_ns())));
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    break;
                }
                // a connected UDP socket reports the box's port closing (ICMP)
                Err(e) => {
                    self.lose(&e.to_string());
                    return Ok(None);
                }
            }
            if now_ns() >= end {
                break;
            }
        }
        self.silence();
        Ok(None)
    }

    fn write(&mut self, actuators: &[f64], stack: f64) -> Result<(), BackendError> {
        let (Some(l), Some((f, _))) = (self.link.as_mut(), self.current) else {
            return Ok(()); // nothing to answer (yet, or while the link is down)
        };
        let na = self.ch.actuators;
        for (c, v) in l
            .cmd
            .counts
            .iter_mut()
            .zip(actuators[..na].iter().chain([&stack]))
        {
            *c = self.ao.to_counts(*v).0;
        }
        l.cmd.ack_seq = f.seq;
        let t3 = now_ns();
        l.cmd.client_time_ns = t3;
        let n = l.cmd.encode(&mut self.buf);
        l.cmd.seq += 1;
        if let Err(e) = l.udp.send(&self.buf[..n]) {
            self.lose(&e.to_string());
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
        for (s, c) in sensors[..ns].iter_mut().zip(&f.counts) {
            *s = self.ai.to_volts(*c);
        }
        Ok(self.ai.to_volts(f.counts[ns]))
    }

    fn link(&self) -> Option<LinkCounters> {
        let s = self.stats();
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
        })
    }

    fn stop(&mut self) -> Result<(), BackendError> {
        let s = self.stats();
        tracing::info!(
            "cRIO link: {} sessions, {} samples, {} lost, {} skipped for outages, {} stale, {} duplicate, {} malformed ({} CRC), {} of another session",
            self.sessions,
            s.accepted,
            s.lost,
            self.seqs.outage,
            s.stale,
            s.duplicate,
            s.malformed(),
            s.bad_crc,
            s.wrong_session
        );
        if let Some(th) = self.sync.offset() {
            tracing::info!(
                "cRIO link: clock offset io − box {th} ns (the fastest exchange of the last window)"
            );
        }
        if let Some(mut l) = self.link.take() {
            let _ = l.tcp.set_nonblocking(false);
            let _ = crate::crio::control::Control::Stop(l.cmd.session).write(&mut l.tcp);
        }
        Ok(())
    }
}
