//! The box's side of `HELLO` → `ACCEPT` (or `REJECT`) → `START` (§§ 3, 4), each step by a
//! deadline, and what the box offers: its rate, its channel map and which simulator output
//! feeds each input.

use super::session::Session;
use super::{EmulatorOptions, EmulatorReport};
use crate::crio::control::{
    Accept, ChannelEntry, Control, ControlError, ControlReader, Hello, Kind, channel_map,
    layout_hash,
};
use crate::model::BeamConfig;
use crate::rt::clock::now_ns;
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// `HELLO` after the connection, and `START` after `ACCEPT`, within this (§ 9).
const STEP: Duration = Duration::from_secs(2);

/// What the box is: its rate, map, and the simulator output behind each input.
pub(super) struct Box_ {
    pub rate_hz: f64,
    pub map: Vec<ChannelEntry>,
    /// Per input in map order: the simulator output it reads (none: 0 V).
    pub inputs: Vec<Option<usize>>,
    pub n_ao: usize,
    offer: super::Offer,
    watchdog: crate::crio::watchdog::WatchdogSpec,
    lockstep_wait: Duration,
}

/// After a `REJECT`: the write side shut down, then whatever the client still sends read
/// (at most 200 ms) before the close, so that the close is never a reset that loses the
/// `REJECT` (§ 3.3).
fn close_after_reject(tcp: &TcpStream) {
    use std::io::Read;
    let _ = tcp.shutdown(std::net::Shutdown::Write);
    let _ = tcp.set_read_timeout(Some(Duration::from_millis(200)));
    let mut sink = [0u8; 512];
    for _ in 0..16 {
        if !matches!((&*tcp).read(&mut sink), Ok(n) if n > 0) {
            break;
        }
    }
}

impl Box_ {
    /// The box of `beam` as `opts` describe it.
    pub fn new(beam: &BeamConfig, opts: &EmulatorOptions) -> Self {
        let patches = beam.patches.len();
        let mut map = channel_map(patches, &opts.ai, &opts.ao);
        let mut inputs: Vec<Option<usize>> = (0..=patches).map(Some).collect();
        if let Some((a, b)) = opts.offer.swap_inputs {
            let (a, b) = (a.clamp(1, patches + 1) - 1, b.clamp(1, patches + 1) - 1);
            map.swap(a, b);
            inputs.swap(a, b);
        }
        if opts.offer.extra_input {
            let mut aux = map[0].clone();
            aux.name = "aux".into();
            map.insert(patches + 1, aux);
            inputs.push(None);
        }
        Box_ {
            rate_hz: beam.sim.rate_hz,
            n_ao: map.len() - inputs.len(),
            map,
            inputs,
            offer: opts.offer,
            watchdog: opts.watchdog,
            lockstep_wait: opts.lockstep_timeout,
        }
    }

    /// Why the box refuses `h` (code, reason), if it does.
    fn refusal(&self, h: &Hello, sessions: u32) -> Option<(u16, String)> {
        let n_ai = self.inputs.len();
        if self.offer.reject_after.is_some_and(|n| sessions >= n) {
            return Some((4, "busy (injected: --reject-after)".into()));
        }
        if self.offer.accept_any {
            return None;
        }
        if h.protocol != 1 {
            return Some((1, format!("protocol {} (this box speaks 1)", h.protocol)));
        }
        if h.udp_port == 0 {
            return Some((5, "udp_port 0: no port to send sample frames to".into()));
        }
        if h.rate_hz as f64 != self.rate_hz {
            return Some((
                2,
                format!("rate {} Hz (this box runs {} Hz)", h.rate_hz, self.rate_hz),
            ));
        }
        if (h.n_ai as usize, h.n_ao as usize) != (n_ai, self.n_ao)
            || h.layout_hash != layout_hash(&self.map)
        {
            return Some((
                3,
                format!(
                    "layout differs: this box has {n_ai} inputs and {} outputs, hash {:016x}",
                    self.n_ao,
                    layout_hash(&self.map)
                ),
            ));
        }
        None
    }

    /// `HELLO` → `ACCEPT` (or `REJECT`) → `START`: the session, or none when the client was
    /// refused or went away. Errors are the connection's, never the box's.
    pub fn handshake(
        &self,
        tcp: TcpStream,
        report: &mut EmulatorReport,
        stop: &AtomicBool,
    ) -> Result<Option<Session>, ControlError> {
        let stopping = || stop.load(Ordering::Relaxed);
        tcp.set_nodelay(true)?;
        tcp.set_write_timeout(Some(STEP))?;
        let mut reader = ControlReader::default();
        let hello = match reader.read_within(&tcp, STEP, &stopping) {
            Ok(Control::Hello(h)) => h,
            Ok(other) => {
                return Err(ControlError::Invalid(format!(
                    "expected HELLO, got {}",
                    other.name()
                )));
            }
            Err(e) => return Err(e),
        };
        if let Some((code, why)) = self.refusal(&hello, report.sessions) {
            Control::Reject(code, why).write(&mut &tcp)?;
            report.rejected += 1;
            close_after_reject(&tcp);
            return Ok(None);
        }
        let peer = tcp.peer_addr()?;
        let udp = UdpSocket::bind((tcp.local_addr()?.ip(), 0))?;
        let frames_from = if self.offer.frames_from_other_port {
            Some(UdpSocket::bind((tcp.local_addr()?.ip(), 0))?)
        } else {
            None
        };
        let id = now_ns() | 1;
        let period_ns = (1e9 / self.rate_hz) as u64;
        let accept = Accept {
            session: id,
            box_time_ns: now_ns(),
            rate_hz: self.rate_hz as u32,
            udp_port: udp.local_addr()?.port(),
            watchdog_consecutive: self.watchdog.consecutive,
            watchdog_late_permille: self.watchdog.late_permille,
            watchdog_ramp: self.watchdog.ramp,
            watchdog_window: self.watchdog.window,
            // lockstep: how long the box waits for the command answering a sample (§ 7)
            late_after_ns: if hello.lockstep {
                self.lockstep_wait.as_nanos().min(u32::MAX as u128) as u32
            } else {
                period_ns as u32
            },
            channels: self.map.clone(),
        };
        Control::Accept(accept).write(&mut &tcp)?;
        let lockstep = match reader.read_within(&tcp, STEP, &stopping)? {
            Control::Start(s, lockstep) if s == id => lockstep || hello.lockstep,
            other => {
                return Err(ControlError::Invalid(format!(
                    "expected START of session {id:016x}, got {}",
                    other.name()
                )));
            }
        };
        report.sessions += 1;
        udp.set_nonblocking(true)?;
        tcp.set_nonblocking(true)?;
        let client = SocketAddr::new(peer.ip(), hello.udp_port);
        Ok(Some(Session::new(
            tcp,
            udp,
            frames_from,
            client,
            id,
            lockstep,
            period_ns,
            self,
            reader,
        )))
    }

    /// Whether the box sends frames at all after `START`.
    pub fn silent(&self) -> bool {
        self.offer.silent_after_start
    }

    /// Inputs in the map.
    pub fn n_ai(&self) -> usize {
        self.map.iter().filter(|c| c.kind == Kind::Input).count()
    }

    /// The watchdog settings.
    pub fn watchdog(&self) -> crate::crio::watchdog::WatchdogSpec {
        self.watchdog
    }
}
