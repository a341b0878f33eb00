//! The client side the conformance checks drive: one session with the box under test, with
//! frames taken through the same receiver io uses, commands built by hand (so that malformed
//! ones can be sent too) and the control connection read without blocking.

use crate::crio::control::{
    Accept, ChannelEntry, Control, ControlError, ControlReader, Hello, Polled, layout_hash,
};
use crate::crio::frame::{CommandFrame, MAX_FRAME, SampleFrame};
use crate::crio::session::{LOST_AFTER_MS, SampleReceiver, Verdict};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

/// What the box is expected to be.
#[derive(Debug, Clone)]
pub struct Expected {
    /// The rig's channel map (inputs, then outputs).
    pub map: Vec<ChannelEntry>,
    /// The rig's rate [Hz].
    pub rate_hz: u32,
    /// Ask for lockstep.
    pub lockstep: bool,
    /// Samples of the closed-loop check.
    pub samples: u64,
}

impl Expected {
    /// Inputs and outputs of the map.
    pub fn counts(&self) -> (usize, usize) {
        let n_ai = self
            .map
            .iter()
            .filter(|c| c.kind == crate::crio::control::Kind::Input)
            .count();
        (n_ai, self.map.len() - n_ai)
    }

    /// A `HELLO` for this rig with the client's sample port `udp_port`.
    pub fn hello(&self, udp_port: u16) -> Hello {
        let (n_ai, n_ao) = self.counts();
        Hello {
            protocol: 1,
            lockstep: self.lockstep,
            rate_hz: self.rate_hz,
            n_ai: n_ai as u16,
            n_ao: n_ao as u16,
            udp_port,
            layout_hash: layout_hash(&self.map),
            client: concat!("modalrt conformance ", env!("CARGO_PKG_VERSION")).into(),
        }
    }
}

/// Sends `hello` on a new connection to `addr` and reads the answer within `within`.
pub fn ask(
    addr: SocketAddr,
    hello: &Hello,
    within: Duration,
) -> Result<(TcpStream, Control), String> {
    let mut tcp = TcpStream::connect_timeout(&addr, within)
        .map_err(|e| format!("cannot connect to {addr}: {e}"))?;
    tcp.set_nodelay(true).map_err(|e| e.to_string())?;
    Control::Hello(hello.clone())
        .write(&mut tcp)
        .map_err(|e| format!("HELLO: {e}"))?;
    let mut r = ControlReader::default();
    let m = r
        .read_within(&tcp, within, &|| false)
        .map_err(|e| format!("no answer to HELLO: {e}"))?;
    Ok((tcp, m))
}

/// A live session with the box.
pub struct Probe {
    pub tcp: TcpStream,
    pub udp: UdpSocket,
    pub accept: Accept,
    pub rx: SampleReceiver,
    pub cmd: CommandFrame,
    cmd_to: SocketAddr,
    box_addr: SocketAddr,
    reader: ControlReader,
    /// `FAULT`s read so far: (code, seq).
    pub faults: Vec<(u16, u64)>,
    /// The control connection was closed by the box.
    pub closed: bool,
    /// Frames from another address than the box's.
    pub foreign: u64,
    buf: [u8; MAX_FRAME],
}

impl Probe {
    /// `HELLO` → `ACCEPT`, judged as io judges it (an `ACCEPT` that is not the rig's ends the
    /// connection without `START`) → `START`.
    pub fn open(addr: SocketAddr, exp: &Expected) -> Result<Probe, String> {
        let udp = UdpSocket::bind(("0.0.0.0", 0)).map_err(|e| e.to_string())?;
        let hello = exp.hello(udp.local_addr().map_err(|e| e.to_string())?.port());
        let (mut tcp, m) = ask(addr, &hello, Duration::from_secs(2))?;
        let accept = match m {
            Control::Accept(a) => a,
            Control::Reject(code, why) => return Err(format!("REJECT code {code}: {why}")),
            other => return Err(format!("answered HELLO with {}", other.name())),
        };
        crate::crio::control::check_accept(&hello, &exp.map, &accept)?;
        Control::Start(accept.session, exp.lockstep)
            .write(&mut tcp)
            .map_err(|e| format!("START: {e}"))?;
        tcp.set_nonblocking(true).map_err(|e| e.to_string())?;
        let n_ai = accept
            .channels
            .iter()
            .filter(|c| c.kind == crate::crio::control::Kind::Input)
            .count();
        let n_ao = accept.channels.len() - n_ai;
        Ok(Probe {
            cmd_to: SocketAddr::new(addr.ip(), accept.udp_port),
            box_addr: addr,
            rx: SampleReceiver::new(accept.session, n_ai, exp.rate_hz as u64),
            cmd: CommandFrame::new(accept.session, n_ao),
            tcp,
            udp,
            accept,
            reader: ControlReader::default(),
            faults: Vec::new(),
            closed: false,
            foreign: 0,
            buf: [0; MAX_FRAME],
        })
    }

    /// How long to wait for a frame before calling the box silent: 1 s, and in lockstep the
    /// box's own wait for a command on top (§ 7).
    pub fn patience(&self, lockstep: bool) -> Duration {
        let extra = if lockstep {
            self.accept.late_after_ns as u64
        } else {
            0
        };
        Duration::from_millis(LOST_AFTER_MS) + Duration::from_nanos(extra)
    }

    /// The next accepted frame within `within` (the control connection looked at too).
    pub fn frame(&mut self, within: Duration) -> Option<SampleFrame> {
        let end = Instant::now() + within;
        loop {
            self.control();
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return None;
            }
            let _ = self
                .udp
                .set_read_timeout(Some(left.min(Duration::from_millis(50))));
            match self.udp.recv_from(&mut self.buf) {
                Ok((_, from)) if from.ip() != self.box_addr.ip() => self.foreign += 1,
                Ok((n, _)) => {
                    if let (Verdict::Accepted { .. }, Some(f)) = self.rx.receive(&self.buf[..n]) {
                        return Some(f);
                    }
                }
                Err(_) => {}
            }
        }
    }

    /// The newest frame, fresh: the frames queued are read (each answered, so that the box
    /// sees a live client), then the next one to arrive is returned unanswered — the box has
    /// just ticked, and a command sent now reaches it before its next tick.
    pub fn fresh(&mut self, within: Duration) -> Option<SampleFrame> {
        let _ = self.udp.set_nonblocking(true);
        let mut queued = None;
        for _ in 0..1_000_000 {
            match self.udp.recv_from(&mut self.buf) {
                Ok((_, from)) if from.ip() != self.box_addr.ip() => self.foreign += 1,
                Ok((n, _)) => {
                    if let (Verdict::Accepted { .. }, Some(f)) = self.rx.receive(&self.buf[..n]) {
                        queued = Some(f);
                    }
                }
                Err(_) => break,
            }
        }
        let _ = self.udp.set_nonblocking(false);
        if let Some(f) = queued {
            self.answer(&f);
        }
        self.frame(within)
    }

    /// Reads what the control connection holds: `FAULT`s are kept, a close is noted.
    pub fn control(&mut self) {
        for _ in 0..8 {
            match self.reader.poll(&mut &self.tcp) {
                Ok(Polled::Message(Control::Fault(_, code, seq, _))) => {
                    self.faults.push((code, seq))
                }
                Ok(Polled::Message(_)) => {}
                Ok(Polled::Pending) => return,
                Ok(Polled::Closed) | Err(_) => {
                    self.closed = true;
                    return;
                }
            }
        }
    }

    /// A zero command answering `ack`, with the next command seq, after `mutate` has had its
    /// way with the bytes.
    pub fn command(&mut self, ack: u64, mutate: impl FnOnce(&mut [u8]) -> usize) {
        self.cmd.ack_seq = ack;
        self.cmd.client_time_ns = crate::rt::now_ns();
        let mut b = [0u8; MAX_FRAME];
        let n = self.cmd.encode(&mut b);
        self.cmd.seq += 1;
        let n = mutate(&mut b[..n]);
        let _ = self.udp.send_to(&b[..n], self.cmd_to);
    }

    /// The zero command answering `f`.
    pub fn answer(&mut self, f: &SampleFrame) {
        self.command(f.seq, |b| b.len());
    }

    /// A control message to the box.
    pub fn send(&mut self, m: Control) -> Result<(), ControlError> {
        self.tcp.set_nonblocking(false)?;
        let r = m.write(&mut self.tcp);
        self.tcp.set_nonblocking(true)?;
        r.map_err(ControlError::from)
    }
}
