//! One session of the cRIO link, client side: connect, `HELLO` → `ACCEPT` → `START`
//! (`docs/crio-protocol.md` §§ 3, 8) with a deadline on every step and the stop flag looked
//! at while waiting, the `ACCEPT` compared with what io asked for, the session's receiver,
//! command frame and mirror of the box's outputs, and the control connection watched for
//! `FAULT`, for protocol errors and for the box closing it — without ever blocking.

use crate::crio::applied::BoxOutputs;
use crate::crio::calibration::Calibration;
use crate::crio::control::{
    Control, ControlError, ControlReader, Hello, Polled, channel_map, check_accept, layout_hash,
};
use crate::crio::frame::CommandFrame;
use crate::crio::session::SampleReceiver;
use crate::rig::Channels;
use std::net::{IpAddr, SocketAddr, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// `HELLO` → `ACCEPT`/`REJECT`, and a TCP connect (§ 9).
pub(super) const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(2);

/// What a session needs to know of the rig.
pub(super) struct Spec<'a> {
    pub address: SocketAddr,
    pub ch: Channels,
    /// The inputs' converter (bits, range; the map carries no calibration).
    pub ai: &'a Calibration,
    /// The outputs' converter.
    pub ao: &'a Calibration,
    pub rate_hz: f64,
    pub lockstep: bool,
    /// io's own wait for the loop's command in lockstep [ms].
    pub lockstep_timeout_ms: u64,
    pub stop: &'a AtomicBool,
}

/// A live session with one box.
pub(super) struct Link {
    pub tcp: TcpStream,
    pub udp: UdpSocket,
    /// Sample frames from any other address are not the box's.
    pub box_ip: IpAddr,
    /// Where commands go: the box's address and the port its `ACCEPT` named.
    pub cmd_to: SocketAddr,
    pub rx: SampleReceiver,
    pub cmd: CommandFrame,
    /// What the box applies, rebuilt from its frames.
    pub outputs: BoxOutputs,
    /// The UDP read timeout in force (set again only when it changes: a syscall).
    pub timeout: Option<Duration>,
    /// Silence after which the link is lost [ns]: 1 s, and in lockstep the box's own wait
    /// for a command (`late_after_ns`) on top (§§ 7, 9).
    pub lost_after_ns: u64,
    control: ControlReader,
    lockstep: bool,
}

/// Why a handshake did not give a session.
#[derive(Debug)]
pub(super) enum Refusal {
    /// The box is not what the rig describes: trying again cannot help.
    Permanent(String),
    /// Busy, silent, closed, malformed: another attempt may succeed.
    Retry(String),
    /// io is stopping.
    Stopped,
}

/// What the control connection said.
pub(super) enum ControlNews {
    /// Nothing (or not a whole message yet).
    Quiet,
    /// The box reported a fault (code, its seq, text); `START` was sent again to clear it.
    Fault(u16, u64, String),
    /// The connection closed, broke or carried something that is not the protocol.
    Lost(String),
}

/// Room for ~0.1 s of sample frames, so that a stall of io does not overflow the socket
/// (as root beyond `net.core.rmem_max`).
fn set_receive_buffer(udp: &UdpSocket, bytes: i32) {
    use std::os::fd::AsRawFd;
    let set = |opt| {
        // SAFETY: setsockopt on a live socket with a valid int option value.
        unsafe {
            libc::setsockopt(
                udp.as_raw_fd(),
                libc::SOL_SOCKET,
                opt,
                (&bytes as *const i32).cast(),
                std::mem::size_of::<i32>() as libc::socklen_t,
            )
        }
    };
    if set(libc::SO_RCVBUFFORCE) != 0 && set(libc::SO_RCVBUF) != 0 {
        tracing::warn!("cRIO link: could not enlarge the UDP receive buffer");
    }
}

/// One attempt to open the control connection.
pub(super) fn connect(address: &SocketAddr, timeout: Duration) -> Result<TcpStream, String> {
    TcpStream::connect_timeout(address, timeout)
        .map_err(|e| format!("cannot reach the box at {address}: {e}"))
}

fn retry(address: SocketAddr) -> impl Fn(std::io::Error) -> Refusal {
    move |e| Refusal::Retry(format!("the box at {address}: {e}"))
}

/// The reason of a `REJECT`: codes 1–3 (version, rate, layout) are permanent.
fn rejected(address: SocketAddr, code: u16, why: &str) -> Refusal {
    let what = match code {
        1 => "protocol version",
        2 => "rate",
        3 => "channel layout",
        4 => "busy: another session is live",
        _ => "other",
    };
    let text = format!("the box at {address} refused the session (code {code}, {what}): {why}");
    if (1..=3).contains(&code) {
        Refusal::Permanent(text)
    } else {
        Refusal::Retry(text)
    }
}

/// The map io asks for, in one line: `sensor1…acc 16 bits ±10 V in; act1…stack 16 bits
/// ±10 V out`.
fn describe_map(map: &[crate::crio::control::ChannelEntry]) -> String {
    use crate::crio::control::Kind;
    let side = |k: Kind, what: &str| {
        let v: Vec<_> = map.iter().filter(|e| e.kind == k).collect();
        match (v.first(), v.last()) {
            (Some(a), Some(b)) => format!(
                "{}…{} {} bits {} … {} V {what}",
                a.name, b.name, a.bits, a.lo, a.hi
            ),
            _ => format!("no {what}puts"),
        }
    };
    format!("{}; {}", side(Kind::Input, "in"), side(Kind::Output, "out"))
}

/// `HELLO` → `ACCEPT` (checked against the request) → `START` on an open control connection.
pub(super) fn handshake(spec: &Spec<'_>, mut tcp: TcpStream) -> Result<Link, Refusal> {
    let addr = spec.address;
    let map = channel_map(spec.ch.actuators, spec.ai, spec.ao);
    tcp.set_write_timeout(Some(HANDSHAKE_TIMEOUT))
        .map_err(retry(addr))?;
    tcp.set_nodelay(true).map_err(retry(addr))?;
    let local = tcp.local_addr().map_err(retry(addr))?.ip();
    let udp = UdpSocket::bind((local, 0)).map_err(retry(addr))?;
    set_receive_buffer(&udp, 1 << 20);
    let n = spec.ch.sensors + 1;
    let hello = Hello {
        protocol: 1,
        lockstep: spec.lockstep,
        rate_hz: spec.rate_hz as u32,
        n_ai: n as u16,
        n_ao: (spec.ch.actuators + 1) as u16,
        udp_port: udp.local_addr().map_err(retry(addr))?.port(),
        layout_hash: layout_hash(&map),
        client: concat!("modalrt-io ", env!("CARGO_PKG_VERSION")).into(),
    };
    Control::Hello(hello.clone())
        .write(&mut tcp)
        .map_err(retry(addr))?;
    let mut reader = ControlReader::default();
    let a = await_accept(spec, &tcp, &mut reader, &hello, &map)?;
    check_accept(&hello, &map, &a)
        .map_err(|why| Refusal::Permanent(format!("the box at {addr}: {why}")))?;
    let box_wait_ms = a.late_after_ns as u64 / 1_000_000;
    if spec.lockstep && spec.lockstep_timeout_ms >= box_wait_ms {
        tracing::warn!(
            "cRIO link: the box waits {box_wait_ms} ms for a lockstep command, io up to {} ms for the loop's (io.lockstep_timeout_ms): a slow loop's answer would reach the box after it moved on",
            spec.lockstep_timeout_ms
        );
    }
    Control::Start(a.session, spec.lockstep)
        .write(&mut tcp)
        .map_err(retry(addr))?;
    tcp.set_nonblocking(true).map_err(retry(addr))?;
    tracing::info!(
        "cRIO link: session {:016x} with {addr} at {} Hz",
        a.session,
        a.rate_hz
    );
    Ok(Link {
        tcp,
        udp,
        box_ip: addr.ip(),
        cmd_to: SocketAddr::new(addr.ip(), a.udp_port),
        // a second of frames: no real gap is longer (the link is lost after 1 s of silence)
        rx: SampleReceiver::new(a.session, n, spec.rate_hz as u64),
        cmd: CommandFrame::new(a.session, spec.ch.actuators + 1),
        outputs: BoxOutputs::new(spec.ch.actuators + 1, a.watchdog_ramp),
        timeout: None,
        lost_after_ns: crate::crio::session::LOST_AFTER_MS * 1_000_000
            + if spec.lockstep {
                a.late_after_ns as u64
            } else {
                0
            },
        control: reader,
        lockstep: spec.lockstep,
    })
}

impl Link {
    /// Looks at the control connection without blocking: one `recv` when it is quiet; a
    /// message's bytes may arrive over many looks.
    pub(super) fn control(&mut self) -> ControlNews {
        let session = self.cmd.session;
        match self.control.poll(&mut &self.tcp) {
            Ok(Polled::Pending) => ControlNews::Quiet,
            Ok(Polled::Closed) => ControlNews::Lost("the box closed the control connection".into()),
            Ok(Polled::Message(Control::Fault(s, code, seq, text))) if s == session => {
                // io is alive and answering: clear the latched fault (§ 6)
                match Control::Start(session, self.lockstep).write(&mut self.tcp) {
                    Ok(()) => ControlNews::Fault(code, seq, text),
                    Err(e) => ControlNews::Lost(format!("cannot send START after a FAULT: {e}")),
                }
            }
            Ok(Polled::Message(m)) => ControlNews::Lost(format!(
                "protocol error on the control connection: an unexpected {}",
                m.name()
            )),
            Err(e) => ControlNews::Lost(format!("protocol error on the control connection: {e}")),
        }
    }
}

/// The box's answer to HELLO: its ACCEPT, or why not (a REJECT of the layout names what io
/// asked for).
fn await_accept(
    spec: &Spec<'_>,
    tcp: &TcpStream,
    reader: &mut ControlReader,
    hello: &Hello,
    map: &[crate::crio::control::ChannelEntry],
) -> Result<crate::crio::control::Accept, Refusal> {
    let addr = spec.address;
    let stop = || spec.stop.load(Ordering::Relaxed);
    match reader.read_within(tcp, HANDSHAKE_TIMEOUT, &stop) {
        Ok(Control::Accept(a)) => Ok(a),
        Ok(Control::Reject(code, why)) => {
            let mut r = rejected(addr, code, &why);
            if let (3, Refusal::Permanent(text)) = (code, &mut r) {
                text.push_str(&format!(
                    " (io asked for {} inputs and {} outputs, layout hash {:016x}: {})",
                    hello.n_ai,
                    hello.n_ao,
                    hello.layout_hash,
                    describe_map(map)
                ));
            }
            Err(r)
        }
        Ok(other) => Err(Refusal::Retry(format!(
            "the box at {addr} answered HELLO with {}, not ACCEPT or REJECT",
            other.name()
        ))),
        Err(ControlError::Stopped) => Err(Refusal::Stopped),
        Err(ControlError::Timeout(ms)) => Err(Refusal::Retry(format!(
            "no ACCEPT or REJECT from the box at {addr} within {ms} ms of HELLO"
        ))),
        Err(e) => Err(Refusal::Retry(format!("the box at {addr}: {e}"))),
    }
}
