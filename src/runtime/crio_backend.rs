//! The io backend that speaks the cRIO link (`docs/crio-protocol.md`): the box owns the
//! tick. `start` connects (retrying while an emulator comes up), negotiates the channel
//! layout and starts the session; `poll_tick` takes the box's next valid sample frame;
//! `read` converts its counts to volts; `write` sends the command answering it.

use super::backend::{Backend, BackendError, BoxTick, Clocking};
use crate::crio::calibration::Calibration;
use crate::crio::control::{Control, Hello, channel_map, layout_hash};
use crate::crio::frame::{CommandFrame, MAX_FRAME, SampleFrame};
use crate::crio::session::{LinkStats, SampleReceiver, Verdict};
use crate::rig::Channels;
use crate::rt::now_ns;
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::time::Duration;

/// How long `start` keeps trying to reach the box.
pub const CONNECT_FOR: Duration = Duration::from_secs(5);

/// Room for ~0.1 s of sample frames, so that a stall of io does not overflow the socket.
fn set_receive_buffer(udp: &UdpSocket, bytes: i32) {
    use std::os::fd::AsRawFd;
    // SAFETY: setsockopt on a live socket with a valid int option value.
    let r = unsafe {
        libc::setsockopt(
            udp.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&bytes as *const i32).cast(),
            std::mem::size_of::<i32>() as libc::socklen_t,
        )
    };
    if r != 0 {
        tracing::warn!("cRIO link: could not enlarge the UDP receive buffer");
    }
}

/// A live link to one box.
struct Link {
    tcp: TcpStream,
    udp: UdpSocket,
    rx: SampleReceiver,
    cmd: CommandFrame,
    /// The UDP read timeout in force (set again only when it changes: a syscall).
    timeout: Option<Duration>,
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
    current: Option<SampleFrame>,
    buf: [u8; MAX_FRAME],
}

fn hw(e: impl std::fmt::Display) -> BackendError {
    BackendError::Hardware(e.to_string())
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
            buf: [0; MAX_FRAME],
        })
    }

    /// The link's counters (none before `start`).
    pub fn stats(&self) -> Option<LinkStats> {
        self.link.as_ref().map(|l| l.rx.stats)
    }

    fn connect(&self) -> Result<TcpStream, BackendError> {
        let end = std::time::Instant::now() + CONNECT_FOR;
        loop {
            match TcpStream::connect_timeout(&self.address, Duration::from_secs(1)) {
                Ok(s) => return Ok(s),
                Err(e) if std::time::Instant::now() >= end => {
                    return Err(hw(format!("cannot reach the box at {}: {e}", self.address)));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }

    fn handshake(&self, mut tcp: TcpStream) -> Result<Link, BackendError> {
        let map = channel_map(self.ch.actuators, &self.ai, &self.ao);
        tcp.set_read_timeout(Some(Duration::from_secs(2)))
            .map_err(hw)?;
        tcp.set_nodelay(true).map_err(hw)?;
        let udp = UdpSocket::bind((tcp.local_addr().map_err(hw)?.ip(), 0)).map_err(hw)?;
        set_receive_buffer(&udp, 1 << 20);
        let n = self.ch.sensors + 1;
        Control::Hello(Hello {
            protocol: 1,
            lockstep: self.lockstep,
            rate_hz: self.rate_hz as u32,
            n_ai: n as u16,
            n_ao: (self.ch.actuators + 1) as u16,
            udp_port: udp.local_addr().map_err(hw)?.port(),
            layout_hash: layout_hash(&map),
            client: concat!("modalrt-io ", env!("CARGO_PKG_VERSION")).into(),
        })
        .write(&mut tcp)
        .map_err(hw)?;
        let a = match Control::read(&mut tcp).map_err(hw)? {
            Control::Accept(a) => a,
            Control::Reject(code, why) => {
                return Err(hw(format!(
                    "the box refused the session (code {code}): {why}"
                )));
            }
            other => return Err(hw(format!("expected ACCEPT, got {other:?}"))),
        };
        udp.connect((self.address.ip(), a.udp_port)).map_err(hw)?;
        Control::Start(a.session, self.lockstep)
            .write(&mut tcp)
            .map_err(hw)?;
        tracing::info!(
            "cRIO link: session {:016x} with {} at {} Hz",
            a.session,
            self.address,
            a.rate_hz
        );
        Ok(Link {
            tcp,
            udp,
            rx: SampleReceiver::new(a.session, n),
            cmd: CommandFrame::new(a.session, self.ch.actuators + 1),
            timeout: None,
        })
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
        let tcp = self.connect()?;
        self.link = Some(self.handshake(tcp)?);
        Ok(())
    }

    fn poll_tick(&mut self, timeout: Duration) -> Result<Option<BoxTick>, BackendError> {
        let l = self.link.as_mut().ok_or(BackendError::NotStarted)?;
        let timeout = timeout.max(Duration::from_micros(1));
        if l.timeout != Some(timeout) {
            l.udp.set_read_timeout(Some(timeout)).map_err(hw)?;
            l.timeout = Some(timeout);
        }
        let end = now_ns() + timeout.as_nanos() as u64;
        loop {
            match l.udp.recv(&mut self.buf) {
                Ok(n) => {
                    if let (Verdict::Accepted { gap }, Some(f)) = l.rx.receive(&self.buf[..n]) {
                        if gap > 0 {
                            tracing::debug!("cRIO link: {gap} sample frames lost before {}", f.seq);
                        }
                        self.current = Some(f);
                        return Ok(Some(BoxTick {
                            at_ns: now_ns(),
                            seq: f.seq,
                        }));
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None);
                }
                Err(e) => return Err(hw(format!("cRIO link: {e}"))),
            }
            if now_ns() >= end {
                return Ok(None);
            }
        }
    }

    fn write(&mut self, actuators: &[f64], stack: f64) -> Result<(), BackendError> {
        let l = self.link.as_mut().ok_or(BackendError::NotStarted)?;
        let Some(f) = self.current else {
            return Ok(()); // nothing to answer yet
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
        l.cmd.client_time_ns = now_ns();
        let n = l.cmd.encode(&mut self.buf);
        l.cmd.seq += 1;
        l.udp
            .send(&self.buf[..n])
            .map_err(|e| hw(format!("cRIO link: {e}")))?;
        Ok(())
    }

    fn read(&mut self, sensors: &mut [f64]) -> Result<f64, BackendError> {
        let f = self.current.ok_or(BackendError::NotStarted)?;
        let ns = self.ch.sensors;
        for (s, c) in sensors[..ns].iter_mut().zip(&f.counts) {
            *s = self.ai.to_volts(*c);
        }
        Ok(self.ai.to_volts(f.counts[ns]))
    }

    fn stop(&mut self) -> Result<(), BackendError> {
        if let Some(mut l) = self.link.take() {
            let s = l.rx.stats;
            tracing::info!(
                "cRIO link: {} samples, {} lost, {} stale, {} duplicate, {} malformed, {} of another session",
                s.accepted,
                s.lost,
                s.stale,
                s.duplicate,
                s.malformed(),
                s.wrong_session
            );
            let _ = Control::Stop(l.cmd.session).write(&mut l.tcp);
        }
        Ok(())
    }
}
