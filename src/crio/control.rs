//! The TCP control messages of the cRIO link (`docs/crio-protocol.md` § 3): a 12-byte
//! header (magic, version, type, payload length), a fixed-size payload per type, a CRC32C.
//! Lengths are checked against the type before anything is allocated; a bad message ends the
//! connection (a byte stream has no resync point).

use super::calibration::Calibration;
use super::crc::crc32c;
use super::frame::MAX_IO;
use std::io::{Read, Write};

/// Control message magic.
pub const MAGIC: [u8; 4] = *b"MRTC";
/// Protocol version.
pub const VERSION: u16 = 1;
/// Size of one channel-map entry.
pub const ENTRY_LEN: usize = 48;

/// Analog input or output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Analog input (box → client).
    Input,
    /// Analog output (client → box).
    Output,
}

/// One entry of the channel map (§ 3.2).
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelEntry {
    /// Channel name (≤ 16 bytes).
    pub name: String,
    /// Unit (≤ 8 bytes).
    pub unit: String,
    /// Input or output.
    pub kind: Kind,
    /// Converter bits.
    pub bits: u8,
    /// Volts at the most negative count.
    pub lo: f64,
    /// Volts one count past the most positive.
    pub hi: f64,
}

fn text<const N: usize>(s: &str) -> [u8; N] {
    let mut b = [0u8; N];
    let mut n = 0;
    for ch in s.chars() {
        let l = ch.len_utf8();
        if n + l > N {
            break;
        }
        ch.encode_utf8(&mut b[n..n + l]);
        n += l;
    }
    b
}

/// A zero-padded UTF-8 text field; invalid UTF-8 makes the message malformed (a lossy
/// decoding would not survive being written back into the same field).
fn untext(b: &[u8]) -> Result<String, ControlError> {
    let end = b.iter().position(|c| *c == 0).unwrap_or(b.len());
    String::from_utf8(b[..end].to_vec())
        .map_err(|_| ControlError::Invalid("a text field is not UTF-8".into()))
}

impl ChannelEntry {
    /// The 48 wire bytes.
    pub fn encode(&self) -> [u8; ENTRY_LEN] {
        let mut b = [0u8; ENTRY_LEN];
        b[0..16].copy_from_slice(&text::<16>(&self.name));
        b[16..24].copy_from_slice(&text::<8>(&self.unit));
        b[24] = matches!(self.kind, Kind::Output) as u8;
        b[25] = self.bits;
        b[32..40].copy_from_slice(&self.lo.to_le_bytes());
        b[40..48].copy_from_slice(&self.hi.to_le_bytes());
        b
    }

    fn decode(b: &[u8]) -> Result<Self, ControlError> {
        let f = |o: usize| f64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]));
        let e = ChannelEntry {
            name: untext(&b[0..16])?,
            unit: untext(&b[16..24])?,
            kind: match b[24] {
                0 => Kind::Input,
                1 => Kind::Output,
                k => return Err(ControlError::Invalid(format!("channel kind {k}"))),
            },
            bits: b[25],
            lo: f(32),
            hi: f(40),
        };
        if !((1..=16).contains(&e.bits) && e.lo.is_finite() && e.hi.is_finite() && e.hi > e.lo) {
            return Err(ControlError::Invalid(format!(
                "channel '{}': bits 1…16 and finite lo < hi",
                e.name
            )));
        }
        Ok(e)
    }
}

/// FNV-1a 64 over the map entries' wire bytes, inputs then outputs (§ 4).
pub fn layout_hash(entries: &[ChannelEntry]) -> u64 {
    let mut h = 0xCBF2_9CE4_8422_2325u64;
    for e in entries {
        for b in e.encode() {
            h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3);
        }
    }
    h
}

/// The link's channel names for `patches` collocated pairs, in map order: `sensor1…`, `acc`,
/// then `act1…`, `stack`.
pub fn channel_names(patches: usize) -> Vec<String> {
    let mut v: Vec<String> = (1..=patches).map(|i| format!("sensor{i}")).collect();
    v.push("acc".into());
    v.extend((1..=patches).map(|i| format!("act{i}")));
    v.push("stack".into());
    v
}

/// The thesis rig's channel map for `patches` collocated pairs: `sensor1…`, `acc`; `act1…`,
/// `stack` — what the box offers and a client must ask for.
pub fn channel_map(patches: usize, ai: &Calibration, ao: &Calibration) -> Vec<ChannelEntry> {
    let e = |name: String, kind, c: &Calibration| ChannelEntry {
        name,
        unit: "V".into(),
        kind,
        bits: c.bits,
        lo: c.lo,
        hi: c.hi,
    };
    let mut m: Vec<ChannelEntry> = (1..=patches)
        .map(|i| e(format!("sensor{i}"), Kind::Input, ai))
        .collect();
    m.push(e("acc".into(), Kind::Input, ai));
    m.extend((1..=patches).map(|i| e(format!("act{i}"), Kind::Output, ao)));
    m.push(e("stack".into(), Kind::Output, ao));
    m
}

/// `HELLO` (§ 3.1).
#[derive(Debug, Clone, PartialEq)]
pub struct Hello {
    /// Highest protocol version spoken.
    pub protocol: u16,
    /// Lockstep requested.
    pub lockstep: bool,
    /// Requested rate [Hz].
    pub rate_hz: u32,
    /// Inputs expected.
    pub n_ai: u16,
    /// Outputs expected.
    pub n_ao: u16,
    /// The client's UDP port for samples.
    pub udp_port: u16,
    /// The client's layout hash.
    pub layout_hash: u64,
    /// Client name.
    pub client: String,
}

/// `ACCEPT` (§ 3.2).
#[derive(Debug, Clone, PartialEq)]
pub struct Accept {
    /// Session id (≠ 0).
    pub session: u64,
    /// The box's clock [ns].
    pub box_time_ns: u64,
    /// Rate [Hz].
    pub rate_hz: u32,
    /// The box's UDP port for commands.
    pub udp_port: u16,
    /// Watchdog K.
    pub watchdog_consecutive: u16,
    /// Watchdog P [‰].
    pub watchdog_late_permille: u16,
    /// Ramp [ticks].
    pub watchdog_ramp: u16,
    /// Window W [ticks].
    pub watchdog_window: u32,
    /// Lateness bound [ns].
    pub late_after_ns: u32,
    /// The channel map: inputs, then outputs.
    pub channels: Vec<ChannelEntry>,
}

/// A control message.
#[derive(Debug, Clone, PartialEq)]
pub enum Control {
    /// Client → box.
    Hello(Hello),
    /// Box → client.
    Accept(Accept),
    /// Box → client, then close: (code, reason).
    Reject(u16, String),
    /// Client → box: (session, lockstep).
    Start(u64, bool),
    /// Client → box.
    Stop(u64),
    /// Box → client: (session, code, seq, text).
    Fault(u64, u16, u64, String),
}

/// Why a control message could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The connection failed or closed.
    #[error("control connection: {}", crate::rt::resources::explain(.0))]
    Io(#[from] std::io::Error),
    /// Not `MRTC`.
    #[error("bad magic")]
    BadMagic,
    /// Another protocol version.
    #[error("protocol version {0} (this side speaks {VERSION})")]
    Version(u16),
    /// Unknown type, or a length that does not fit it.
    #[error("message type {ty} with payload length {len}")]
    Length {
        /// Type.
        ty: u16,
        /// Payload length given.
        len: u32,
    },
    /// CRC mismatch.
    #[error("CRC32C mismatch")]
    BadCrc,
    /// A field out of range.
    #[error("{0}")]
    Invalid(String),
    /// The peer closed the connection.
    #[error("the peer closed the control connection")]
    Closed,
    /// No whole message arrived by the deadline.
    #[error("no message within {0} ms")]
    Timeout(u64),
    /// The stop flag was set while waiting.
    #[error("stopped while waiting for a control message")]
    Stopped,
}

/// Largest `ACCEPT` payload.
const MAX_ACCEPT: usize = 48 + ENTRY_LEN * 2 * MAX_IO;
/// Largest control message on the wire (header, the largest payload, CRC).
pub const MAX_MESSAGE: usize = 12 + MAX_ACCEPT + 4;

/// Whether `len` is a valid payload length for type `ty`.
fn fits(ty: u16, len: usize) -> bool {
    match ty {
        1 => len == 56,
        2 => (48..=MAX_ACCEPT).contains(&len) && (len - 48).is_multiple_of(ENTRY_LEN),
        3 => len == 132,
        4 => len == 16,
        5 => len == 8,
        6 => len == 136,
        _ => false,
    }
}

fn le16(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}

fn le32(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

fn le64(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]))
}

impl Control {
    /// The message's name as § 3 gives it (`HELLO`, `ACCEPT`, …).
    pub fn name(&self) -> &'static str {
        match self {
            Control::Hello(_) => "HELLO",
            Control::Accept(_) => "ACCEPT",
            Control::Reject(..) => "REJECT",
            Control::Start(..) => "START",
            Control::Stop(_) => "STOP",
            Control::Fault(..) => "FAULT",
        }
    }

    fn ty(&self) -> u16 {
        match self {
            Control::Hello(_) => 1,
            Control::Accept(_) => 2,
            Control::Reject(..) => 3,
            Control::Start(..) => 4,
            Control::Stop(_) => 5,
            Control::Fault(..) => 6,
        }
    }

    fn payload(&self) -> Vec<u8> {
        let mut p = Vec::new();
        match self {
            Control::Hello(h) => {
                p.extend(h.protocol.to_le_bytes());
                p.extend((h.lockstep as u16).to_le_bytes());
                p.extend(h.rate_hz.to_le_bytes());
                p.extend(h.n_ai.to_le_bytes());
                p.extend(h.n_ao.to_le_bytes());
                p.extend(h.udp_port.to_le_bytes());
                p.extend([0u8; 2]);
                p.extend(h.layout_hash.to_le_bytes());
                p.extend(text::<32>(&h.client));
            }
            Control::Accept(a) => {
                let n_ai = a.channels.iter().filter(|c| c.kind == Kind::Input).count() as u16;
                let n_ao = a.channels.len() as u16 - n_ai;
                p.extend(a.session.to_le_bytes());
                p.extend(a.box_time_ns.to_le_bytes());
                p.extend(a.rate_hz.to_le_bytes());
                p.extend(n_ai.to_le_bytes());
                p.extend(n_ao.to_le_bytes());
                p.extend(a.udp_port.to_le_bytes());
                p.extend(a.watchdog_consecutive.to_le_bytes());
                p.extend(a.watchdog_late_permille.to_le_bytes());
                p.extend(a.watchdog_ramp.to_le_bytes());
                p.extend(a.watchdog_window.to_le_bytes());
                p.extend(a.late_after_ns.to_le_bytes());
                p.extend(layout_hash(&a.channels).to_le_bytes());
                for c in &a.channels {
                    p.extend(c.encode());
                }
            }
            Control::Reject(code, why) => {
                p.extend(code.to_le_bytes());
                p.extend([0u8; 2]);
                p.extend(text::<128>(why));
            }
            Control::Start(s, lockstep) => {
                p.extend(s.to_le_bytes());
                p.push(*lockstep as u8);
                p.extend([0u8; 7]);
            }
            Control::Stop(s) => p.extend(s.to_le_bytes()),
            Control::Fault(s, code, seq, why) => {
                p.extend(s.to_le_bytes());
                p.extend(code.to_le_bytes());
                p.extend([0u8; 6]);
                p.extend(seq.to_le_bytes());
                p.extend(text::<112>(why));
            }
        }
        p
    }

    /// The message's wire bytes.
    pub fn encode(&self) -> Vec<u8> {
        let payload = self.payload();
        let mut m = Vec::with_capacity(16 + payload.len());
        m.extend(MAGIC);
        m.extend(VERSION.to_le_bytes());
        m.extend(self.ty().to_le_bytes());
        m.extend((payload.len() as u32).to_le_bytes());
        m.extend(payload);
        let crc = crc32c(&m);
        m.extend(crc.to_le_bytes());
        m
    }

    /// Writes the message.
    pub fn write(&self, w: &mut impl Write) -> std::io::Result<()> {
        w.write_all(&self.encode())
    }

    /// Reads one message from a blocking stream (header checked before the payload is
    /// allocated). Network peers are read with [`ControlReader`] instead, which never blocks
    /// past a deadline.
    pub fn read(r: &mut impl Read) -> Result<Control, ControlError> {
        let mut head = [0u8; 12];
        r.read_exact(&mut head)?;
        let len = header_payload_len(&head)?;
        let mut all = head.to_vec();
        all.resize(12 + len + 4, 0);
        r.read_exact(&mut all[12..])?;
        Self::decode(&all)
    }

    /// One whole message's bytes (header, payload, CRC) → the message.
    fn decode(all: &[u8]) -> Result<Control, ControlError> {
        let len = header_payload_len(&all[..12])?;
        let (body, crc) = all.split_at(12 + len);
        if crc32c(body) != le32(crc, 0) {
            return Err(ControlError::BadCrc);
        }
        Self::parse(le16(all, 6), &body[12..])
    }

    fn parse(ty: u16, p: &[u8]) -> Result<Control, ControlError> {
        Ok(match ty {
            1 => Control::Hello(Hello {
                protocol: le16(p, 0),
                lockstep: le16(p, 2) & 1 != 0,
                rate_hz: le32(p, 4),
                n_ai: le16(p, 8),
                n_ao: le16(p, 10),
                udp_port: le16(p, 12),
                layout_hash: le64(p, 16),
                client: untext(&p[24..56])?,
            }),
            2 => parse_accept(p)?,
            3 => Control::Reject(le16(p, 0), untext(&p[4..132])?),
            4 => Control::Start(le64(p, 0), p[8] & 1 != 0),
            5 => Control::Stop(le64(p, 0)),
            _ => Control::Fault(le64(p, 0), le16(p, 8), le64(p, 16), untext(&p[24..136])?),
        })
    }
}

/// The payload length a 12-byte header announces, once magic, version, type and length are
/// checked.
fn header_payload_len(head: &[u8]) -> Result<usize, ControlError> {
    if head[0..4] != MAGIC {
        return Err(ControlError::BadMagic);
    }
    let (version, ty, len) = (le16(head, 4), le16(head, 6), le32(head, 8));
    if version != VERSION {
        return Err(ControlError::Version(version));
    }
    if !fits(ty, len as usize) {
        return Err(ControlError::Length { ty, len });
    }
    Ok(len as usize)
}

/// What one look at a control connection found.
#[derive(Debug, Clone, PartialEq)]
pub enum Polled {
    /// A whole message.
    Message(Control),
    /// Not a whole message yet (its bytes so far are kept).
    Pending,
    /// The peer closed the connection.
    Closed,
}

/// Reads control messages from a byte stream piece by piece, so that a reader never waits for
/// the rest of a message: a stray byte or a peer that sends one byte a second cannot hold a
/// cycle or a handshake. It reads at most to the end of the current message (never into the
/// next), keeps the bytes in one buffer of [`MAX_MESSAGE`] allocated at creation, and refuses
/// a bad magic, version, type or length as soon as the header's bytes show it.
#[derive(Debug, Clone)]
pub struct ControlReader {
    buf: Vec<u8>,
    have: usize,
}

impl Default for ControlReader {
    fn default() -> Self {
        ControlReader {
            buf: vec![0; MAX_MESSAGE],
            have: 0,
        }
    }
}

impl ControlReader {
    /// Bytes of the message so far.
    pub fn buffered(&self) -> usize {
        self.have
    }

    /// How far the buffer must fill for the current message (its header, then all of it).
    fn wanted(&self) -> Result<usize, ControlError> {
        let m = self.have.min(4);
        if self.buf[..m] != MAGIC[..m] {
            return Err(ControlError::BadMagic);
        }
        if self.have < 12 {
            return Ok(12);
        }
        Ok(12 + header_payload_len(&self.buf[..12])? + 4)
    }

    /// One look at `r` (non-blocking, or blocking with a timeout): reads what is there, up to
    /// the end of the current message, and returns it when it is whole. An error ends the
    /// connection (a byte stream has no resync point); `WouldBlock`, `TimedOut` and
    /// `Interrupted` are [`Polled::Pending`].
    pub fn poll(&mut self, r: &mut impl Read) -> Result<Polled, ControlError> {
        loop {
            let want = self.wanted()?;
            if self.have == want && want > 12 {
                self.have = 0;
                return Control::decode(&self.buf[..want]).map(Polled::Message);
            }
            match r.read(&mut self.buf[self.have..want]) {
                Ok(0) => return Ok(Polled::Closed),
                Ok(n) => self.have += n,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    return Ok(Polled::Pending);
                }
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// One whole message from `tcp` within `within`, looking at `stop` at least every 50 ms.
    /// Leaves the socket blocking with a read timeout.
    pub fn read_within(
        &mut self,
        tcp: &std::net::TcpStream,
        within: std::time::Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Control, ControlError> {
        let deadline = std::time::Instant::now() + within;
        tcp.set_nonblocking(false)?;
        loop {
            if stop() {
                return Err(ControlError::Stopped);
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Err(ControlError::Timeout(within.as_millis() as u64));
            }
            tcp.set_read_timeout(Some(left.min(std::time::Duration::from_millis(50))))?;
            match self.poll(&mut &*tcp)? {
                Polled::Message(m) => return Ok(m),
                Polled::Closed => return Err(ControlError::Closed),
                Polled::Pending => {}
            }
        }
    }
}

/// What an `ACCEPT` must be to answer `hello` for the channel map `map` (io's side of § 4):
/// the same rate, the same counts and every map entry equal, in order — otherwise the first
/// difference, named. Also checks the watchdog fields are usable.
pub fn check_accept(hello: &Hello, map: &[ChannelEntry], a: &Accept) -> Result<(), String> {
    if a.rate_hz != hello.rate_hz {
        return Err(format!(
            "the box runs at {} Hz, the rig at {} Hz (a controller designed for one rate \
             must not run at another)",
            a.rate_hz, hello.rate_hz
        ));
    }
    if let Some(why) = first_difference(map, &a.channels) {
        return Err(format!("channel layout differs: {why}"));
    }
    if layout_hash(&a.channels) != hello.layout_hash {
        return Err("the ACCEPT's layout hash differs from the HELLO's".into());
    }
    let w = (a.watchdog_consecutive, a.watchdog_ramp, a.watchdog_window);
    if w.0 == 0 || w.1 == 0 || !(1..=super::watchdog::MAX_WINDOW).contains(&w.2) {
        return Err(format!(
            "watchdog K {}, ramp {}, window {}: each must be ≥ 1 (window ≤ {})",
            w.0,
            w.1,
            w.2,
            super::watchdog::MAX_WINDOW
        ));
    }
    if a.watchdog_late_permille > 1000 || a.late_after_ns == 0 {
        return Err(format!(
            "watchdog P {} ‰ (≤ 1000) and late_after_ns {} (≥ 1)",
            a.watchdog_late_permille, a.late_after_ns
        ));
    }
    Ok(())
}

fn describe(e: &ChannelEntry) -> String {
    format!(
        "'{}' [{}] {} bits {} … {}",
        e.name, e.unit, e.bits, e.lo, e.hi
    )
}

/// The first entry where the box's map (`got`) differs from the rig's (`want`), named.
fn first_difference(want: &[ChannelEntry], got: &[ChannelEntry]) -> Option<String> {
    let side = |k: Kind| match k {
        Kind::Input => "input",
        Kind::Output => "output",
    };
    for kind in [Kind::Input, Kind::Output] {
        let w: Vec<_> = want.iter().filter(|e| e.kind == kind).collect();
        let g: Vec<_> = got.iter().filter(|e| e.kind == kind).collect();
        for (i, (a, b)) in w.iter().zip(&g).enumerate() {
            if a != b {
                return Some(format!(
                    "{} {}: the box has {}, the rig {}",
                    side(kind),
                    i + 1,
                    describe(b),
                    describe(a)
                ));
            }
        }
        if w.len() != g.len() {
            let extra = |v: &[&ChannelEntry]| {
                v.iter()
                    .skip(w.len().min(g.len()))
                    .map(|e| format!("'{}'", e.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let (who, names) = if g.len() > w.len() {
                ("the box also has", extra(&g))
            } else {
                ("the box lacks", extra(&w))
            };
            return Some(format!(
                "the box has {} {}s, the rig {} ({who} {names})",
                g.len(),
                side(kind),
                w.len()
            ));
        }
    }
    None
}

fn parse_accept(p: &[u8]) -> Result<Control, ControlError> {
    let (n_ai, n_ao) = (le16(p, 20) as usize, le16(p, 22) as usize);
    if n_ai > MAX_IO || n_ao > MAX_IO || p.len() != 48 + ENTRY_LEN * (n_ai + n_ao) {
        return Err(ControlError::Invalid(format!(
            "ACCEPT: {n_ai} inputs + {n_ao} outputs do not fit its {} bytes (≤ {MAX_IO} each)",
            p.len()
        )));
    }
    let channels = p[48..]
        .chunks_exact(ENTRY_LEN)
        .map(ChannelEntry::decode)
        .collect::<Result<Vec<_>, _>>()?;
    let kinds_ok = channels.iter().take(n_ai).all(|c| c.kind == Kind::Input)
        && channels.iter().skip(n_ai).all(|c| c.kind == Kind::Output);
    if !kinds_ok {
        return Err(ControlError::Invalid(
            "ACCEPT: the map must list inputs, then outputs".into(),
        ));
    }
    if layout_hash(&channels) != le64(p, 40) {
        return Err(ControlError::Invalid(
            "ACCEPT: layout hash does not match its channel map".into(),
        ));
    }
    let session = le64(p, 0);
    if session == 0 {
        return Err(ControlError::Invalid("ACCEPT: session id 0".into()));
    }
    Ok(Control::Accept(Accept {
        session,
        box_time_ns: le64(p, 8),
        rate_hz: le32(p, 16),
        udp_port: le16(p, 24),
        watchdog_consecutive: le16(p, 26),
        watchdog_late_permille: le16(p, 28),
        watchdog_ramp: le16(p, 30),
        watchdog_window: le32(p, 32),
        late_after_ns: le32(p, 36),
        channels,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thesis_map() -> Vec<ChannelEntry> {
        let ch = |name: &str, kind, bits| ChannelEntry {
            name: name.into(),
            unit: "V".into(),
            kind,
            bits,
            lo: -10.0,
            hi: 10.0,
        };
        let mut v: Vec<ChannelEntry> = (1..=4)
            .map(|i| ch(&format!("sensor{i}"), Kind::Input, 12))
            .collect();
        v.push(ch("acc", Kind::Input, 12));
        v.extend((1..=4).map(|i| ch(&format!("act{i}"), Kind::Output, 16)));
        v.push(ch("stack", Kind::Output, 16));
        v
    }

    fn accept() -> Accept {
        Accept {
            session: 77,
            box_time_ns: 5,
            rate_hz: 10_000,
            udp_port: 47_801,
            watchdog_consecutive: 20,
            watchdog_late_permille: 50,
            watchdog_ramp: 50,
            watchdog_window: 1000,
            late_after_ns: 100_000,
            channels: thesis_map(),
        }
    }

    #[test]
    fn every_message_round_trips_at_its_documented_size() {
        let hello = Control::Hello(Hello {
            protocol: 1,
            lockstep: true,
            rate_hz: 10_000,
            n_ai: 5,
            n_ao: 5,
            udp_port: 40_000,
            layout_hash: layout_hash(&thesis_map()),
            client: "modalrt-io 0.1.0".into(),
        });
        let msgs = [
            (hello, 56),
            (Control::Accept(accept()), 48 + 48 * 10),
            (Control::Reject(3, "layout hash differs".into()), 132),
            (Control::Start(77, false), 16),
            (Control::Stop(77), 8),
            (
                Control::Fault(77, 1, 123_456, "20 consecutive late commands".into()),
                136,
            ),
        ];
        for (m, payload) in msgs {
            let b = m.encode();
            assert_eq!(b.len(), 12 + payload + 4, "{m:?}");
            assert_eq!(Control::read(&mut &b[..]).unwrap(), m);
        }
    }

    #[test]
    fn bad_headers_lengths_crcs_and_maps_are_refused_before_allocating() {
        let good = Control::Accept(accept()).encode();
        let err = |b: &[u8]| Control::read(&mut &b[..]).unwrap_err().to_string();
        let mut b = good.clone();
        b[0] = b'X';
        assert!(err(&b).contains("magic"));
        let mut b = good.clone();
        b[4] = 9;
        assert!(err(&b).contains("version 9"));
        // a claimed 4 GB payload is refused from the header alone
        let mut b = good.clone();
        b[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(err(&b).contains("payload length"));
        let mut b = good.clone();
        b[6] = 42;
        assert!(err(&b).contains("type 42"));
        let mut b = good.clone();
        let n = b.len();
        b[n - 10] ^= 1;
        assert!(err(&b).contains("CRC"));
        assert!(
            err(&good[..good.len() - 1]).contains("control connection"),
            "truncated"
        );
        // a map that lies about its counts, or whose hash differs
        let mut a = accept();
        a.channels[0].kind = Kind::Output;
        assert!(err(&Control::Accept(a).encode()).contains("inputs, then outputs"));
        let mut b = Control::Accept(accept()).encode();
        b[12 + 40] ^= 1; // the hash
        let n = b.len();
        let crc = crc32c(&b[..n - 4]);
        b[n - 4..].copy_from_slice(&crc.to_le_bytes());
        assert!(err(&b).contains("layout hash"));
        let mut a = accept();
        a.session = 0;
        assert!(err(&Control::Accept(a).encode()).contains("session id 0"));
        // the layout hash tells channel orders apart
        let mut swapped = thesis_map();
        swapped.swap(0, 1);
        assert_ne!(layout_hash(&swapped), layout_hash(&thesis_map()));
    }

    /// A reader that hands out `step` bytes per read, then "would block" once, in turn.
    struct Trickle<'a> {
        b: &'a [u8],
        step: usize,
        block: bool,
    }

    impl Read for Trickle<'_> {
        fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
            self.block = !self.block;
            if self.block {
                return Err(std::io::ErrorKind::WouldBlock.into());
            }
            let n = self.step.min(out.len()).min(self.b.len());
            out[..n].copy_from_slice(&self.b[..n]);
            self.b = &self.b[n..];
            Ok(n)
        }
    }

    #[test]
    fn the_incremental_reader_gives_the_same_messages_however_the_bytes_arrive() {
        let mut stream = Control::Accept(accept()).encode();
        stream.extend(Control::Fault(77, 1, 9, "watchdog".into()).encode());
        stream.extend(Control::Stop(77).encode());
        for step in [1, 3, 12, 500, 10_000] {
            let mut r = ControlReader::default();
            let mut src = Trickle {
                b: &stream,
                step,
                block: false,
            };
            let mut got = Vec::new();
            for _ in 0..100_000 {
                match r.poll(&mut src).unwrap() {
                    Polled::Message(m) => got.push(m),
                    Polled::Pending => {}
                    Polled::Closed => break,
                }
            }
            assert_eq!(got.len(), 3, "step {step}");
            assert_eq!(got[0], Control::Accept(accept()));
            assert_eq!(got[2], Control::Stop(77));
        }
        // one stray byte that could start a message is pending, not an error and not a stall
        let mut r = ControlReader::default();
        assert_eq!(r.poll(&mut &b"M"[..]).unwrap(), Polled::Closed);
        assert_eq!(r.buffered(), 1);
        // a byte that cannot is refused at once
        let mut r = ControlReader::default();
        assert!(matches!(
            r.poll(&mut &b"X"[..]),
            Err(ControlError::BadMagic)
        ));
        let mut r = ControlReader::default();
        assert!(matches!(
            r.poll(&mut &b"MRX"[..]),
            Err(ControlError::BadMagic)
        ));
    }

    fn hello_for(map: &[ChannelEntry]) -> Hello {
        Hello {
            protocol: 1,
            lockstep: false,
            rate_hz: 10_000,
            n_ai: 5,
            n_ao: 5,
            udp_port: 1,
            layout_hash: layout_hash(map),
            client: String::new(),
        }
    }

    #[test]
    fn an_accept_that_is_not_the_rigs_names_the_first_difference() {
        let rig = thesis_map();
        let h = hello_for(&rig);
        assert_eq!(check_accept(&h, &rig, &accept()), Ok(()));
        let mut a = accept();
        a.channels.swap(2, 3);
        let e = check_accept(&h, &rig, &a).unwrap_err();
        assert!(e.contains("input 3: the box has 'sensor4'"), "{e}");
        let mut a = accept();
        a.channels.iter_mut().take(5).for_each(|c| c.bits = 16);
        let e = check_accept(&h, &rig, &a).unwrap_err();
        assert!(
            e.contains(
                "input 1: the box has 'sensor1' [V] 16 bits -10 … 10, the rig 'sensor1' [V] 12 bits"
            ),
            "{e}"
        );
        let mut a = accept();
        a.channels.remove(4);
        let e = check_accept(&h, &rig, &a).unwrap_err();
        assert!(
            e.contains("the box has 4 inputs, the rig 5 (the box lacks 'acc')"),
            "{e}"
        );
        let mut a = accept();
        a.channels[7].hi = 5.0;
        let e = check_accept(&h, &rig, &a).unwrap_err();
        assert!(
            e.contains("output 3: the box has 'act3' [V] 16 bits -10 … 5"),
            "{e}"
        );
        let mut a = accept();
        a.rate_hz = 5000;
        assert!(check_accept(&h, &rig, &a).unwrap_err().contains("5000 Hz"));
        let mut a = accept();
        a.watchdog_ramp = 0;
        assert!(check_accept(&h, &rig, &a).unwrap_err().contains("ramp 0"));
        let mut a = accept();
        a.late_after_ns = 0;
        assert!(
            check_accept(&h, &rig, &a)
                .unwrap_err()
                .contains("late_after_ns 0")
        );
    }
}
