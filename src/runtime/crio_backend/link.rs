//! One session of the cRIO link, client side: connect, `HELLO` → `ACCEPT` → `START`
//! (`docs/crio-protocol.md` §§ 3, 8), the session's receiver and command frame, and the
//! control connection watched for `FAULT` and for the box closing it.

use super::hw;
use crate::crio::calibration::Calibration;
use crate::crio::control::{Control, Hello, channel_map, layout_hash};
use crate::crio::frame::CommandFrame;
use crate::crio::session::SampleReceiver;
use crate::rig::Channels;
use crate::runtime::backend::BackendError;
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::time::Duration;

/// What a session needs to know of the rig.
pub(super) struct Spec<'a> {
    pub address: SocketAddr,
    pub ch: Channels,
    pub ai: &'a Calibration,
    pub ao: &'a Calibration,
    pub rate_hz: f64,
    pub lockstep: bool,
}

/// A live session with one box.
pub(super) struct Link {
    pub tcp: TcpStream,
    pub udp: UdpSocket,
    pub rx: SampleReceiver,
    pub cmd: CommandFrame,
    /// The UDP read timeout in force (set again only when it changes: a syscall).
    pub timeout: Option<Duration>,
    lockstep: bool,
}

/// What the control connection said.
pub(super) enum ControlNews {
    /// Nothing.
    Quiet,
    /// The box reported a fault (code, seq, text); `START` was sent again to clear it.
    Fault(u16, u64, String),
    /// The box closed the connection, or it broke.
    Closed,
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
pub(super) fn connect(address: &SocketAddr, timeout: Duration) -> Result<TcpStream, BackendError> {
    TcpStream::connect_timeout(address, timeout)
        .map_err(|e| hw(format!("cannot reach the box at {address}: {e}")))
}

/// `HELLO` → `ACCEPT` (or `REJECT`) → `START` on an open control connection.
pub(super) fn handshake(spec: &Spec<'_>, mut tcp: TcpStream) -> Result<Link, BackendError> {
    let map = channel_map(spec.ch.actuators, spec.ai, spec.ao);
    tcp.set_read_timeout(Some(Duration::from_secs(2)))
        .map_err(hw)?;
    tcp.set_nodelay(true).map_err(hw)?;
    let udp = UdpSocket::bind((tcp.local_addr().map_err(hw)?.ip(), 0)).map_err(hw)?;
    set_receive_buffer(&udp, 1 << 20);
    let n = spec.ch.sensors + 1;
    Control::Hello(Hello {
        protocol: 1,
        lockstep: spec.lockstep,
        rate_hz: spec.rate_hz as u32,
        n_ai: n as u16,
        n_ao: (spec.ch.actuators + 1) as u16,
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
    udp.connect((spec.address.ip(), a.udp_port)).map_err(hw)?;
    Control::Start(a.session, spec.lockstep)
        .write(&mut tcp)
        .map_err(hw)?;
    tcp.set_nonblocking(true).map_err(hw)?;
    tracing::info!(
        "cRIO link: session {:016x} with {} at {} Hz",
        a.session,
        spec.address,
        a.rate_hz
    );
    Ok(Link {
        tcp,
        udp,
        rx: SampleReceiver::new(a.session, n),
        cmd: CommandFrame::new(a.session, spec.ch.actuators + 1),
        timeout: None,
        lockstep: spec.lockstep,
    })
}

impl Link {
    /// Looks at the control connection without blocking (one `recv` when it is quiet).
    pub(super) fn control(&mut self) -> ControlNews {
        let mut b = [0u8; 1];
        match self.tcp.peek(&mut b) {
            Ok(0) => ControlNews::Closed,
            Ok(_) => {
                let _ = self.tcp.set_nonblocking(false);
                let m = Control::read(&mut self.tcp);
                let _ = self.tcp.set_nonblocking(true);
                match m {
                    Ok(Control::Fault(_, code, seq, text)) => {
                        // io is alive and answering: clear the latched fault (§ 6)
                        let s =
                            Control::Start(self.cmd.session, self.lockstep).write(&mut self.tcp);
                        if s.is_err() {
                            return ControlNews::Closed;
                        }
                        ControlNews::Fault(code, seq, text)
                    }
                    Ok(_) => ControlNews::Quiet,
                    Err(_) => ControlNews::Closed,
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => ControlNews::Quiet,
            Err(_) => ControlNews::Closed,
        }
    }
}
