//! The on-disk format (version 3; version 2 is still read), little-endian throughout.
//!
//! ```text
//! file   = header chunk*
//! header = "MRTLOG01" (8) | version u32 = 3 | header_len u32 = 88 | created_ns u64
//!          | run_id [u8; 16] | rig [u8; 32] | fs_hz f64 | file_index u32 | crc32 u32
//! chunk  = "CHNK" (4) | kind u8 | n_act u8 | n_sens u8 | n_modal u8 | payload_len u32
//!          | first_seq u64 | count u32 | header_crc u32 | payload_crc u32 | payload
//! ```
//!
//! The file header's `crc32` covers its 84 bytes before it. Every file of a log directory
//! carries the same `run_id` (one run of the logger, kept across its restarts by `modalrt up`):
//! a log never mixes runs. `header_crc` covers the chunk header's first 24 bytes and
//! `payload_crc` the payload (crc32fast, IEEE), so a damaged payload is skipped by the length of
//! its intact header and a reader resynchronises on the next chunk magic only after a damaged
//! header: reading is linear in the file size whatever the damage. A payload is at most
//! [`MAX_CHUNK_PAYLOAD`] bytes. Kinds: 1 = samples (`count` rows, see [`Row`]), 2 = gap
//! (`count` samples starting at `first_seq` were never received; no payload), 3 = event (UTF-8
//! text, `first_seq` = the sample it refers to), 4 = kernel state (version 3: the state the
//! loop's kernel computed the command of sample `first_seq` from, see [`KernelRecord`]). A
//! sample row is, in order: seq u64, t_sample_ns u64, flags u32, has_command u32,
//! param_version u64, t_cmd_rx_ns u64, t_cmd_tx_ns u64, then f64: act[n_act], stack,
//! sensor[n_sens], acc, modal_y[n_modal], modal_u[n_modal]; version 3 rows then hold the
//! command's loop_cycle u64, cmd[n_act] f64 (the actuator commands the loop sent) and
//! exc[n_act] f64 (the excitation they include). `act` is what io applied during the sample
//! (what reached the structure), `cmd` what the loop answered it with.
//!
//! A version-3 writer puts a kernel state before every sample chunk's first row with a
//! command, and starts a new chunk where the loop's cycle count does not follow on (a loop
//! restart, commands the logger lost): the replay resumes exactly there
//! ([`super::replay`]).

use crate::control::kernel::{KernelState, MAX_MODAL};

/// File magic.
pub const FILE_MAGIC: &[u8; 8] = b"MRTLOG01";
/// Format version written.
pub const VERSION: u32 = 3;
/// The oldest format version read.
pub const OLDEST_VERSION: u32 = 2;
/// Chunk magic.
pub const CHUNK_MAGIC: &[u8; 4] = b"CHNK";
/// File header length.
pub const FILE_HEADER_LEN: usize = 88;
/// Chunk header length.
pub const CHUNK_HEADER_LEN: usize = 32;
/// Largest chunk payload written or accepted [bytes].
pub const MAX_CHUNK_PAYLOAD: usize = 8 << 20;
/// Longest event text [bytes].
pub const MAX_EVENT_LEN: usize = 64 << 10;
/// Chunk kind: sample rows.
pub const KIND_SAMPLES: u8 = 1;
/// Chunk kind: a gap.
pub const KIND_GAP: u8 = 2;
/// Chunk kind: an event text.
pub const KIND_EVENT: u8 = 3;
/// Chunk kind: a kernel state (version 3).
pub const KIND_KERNEL: u8 = 4;

/// The identity of one run of a logger: every file of a log directory carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RunId(pub [u8; 16]);

impl RunId {
    /// A fresh random id (from the OS's random source; time and pid if that fails).
    pub fn new() -> RunId {
        let mut b = [0u8; 16];
        if std::fs::File::open("/dev/urandom")
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b))
            .is_err()
        {
            b[..8].copy_from_slice(&crate::rt::now_ns().to_le_bytes());
            b[8..12].copy_from_slice(&std::process::id().to_le_bytes());
        }
        RunId(b)
    }

    /// Parses the 32 hex digits of [`RunId`]'s `Display`.
    pub fn parse(s: &str) -> Result<RunId, String> {
        let bad = || format!("run id '{s}': want 32 hex digits");
        if s.len() != 32 || !s.is_ascii() {
            return Err(bad());
        }
        let mut b = [0u8; 16];
        for (i, o) in b.iter_mut().enumerate() {
            *o = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
        }
        Ok(RunId(b))
    }
}

impl Default for RunId {
    fn default() -> Self {
        RunId::new()
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

/// A log file's header.
#[derive(Debug, Clone, PartialEq)]
pub struct FileHeader {
    /// When the file was created [ns, CLOCK_REALTIME].
    pub created_ns: u64,
    /// The run it belongs to.
    pub run_id: RunId,
    /// The rig's name (at most 32 bytes kept).
    pub rig: String,
    /// The rig's sample rate [Hz].
    pub fs_hz: f64,
    /// The file's index in its directory (`log-<index>.mrtlog`).
    pub file_index: u32,
    /// Its format version ([`OLDEST_VERSION`] … [`VERSION`]).
    pub version: u32,
}

/// Why a file header was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeaderError {
    /// Too short, or not our magic.
    #[error("not a modalrt log (bad file magic)")]
    NotALog,
    /// Another format version.
    #[error("format version {0}; this build reads versions {OLDEST_VERSION} to {VERSION}")]
    Version(u32),
    /// The CRC or a field failed.
    #[error("damaged file header ({0})")]
    Damaged(&'static str),
}

impl FileHeader {
    /// Encodes the header ([`FILE_HEADER_LEN`] bytes).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(FILE_HEADER_LEN);
        out.extend_from_slice(FILE_MAGIC);
        out.extend_from_slice(&self.version.to_le_bytes());
        out.extend_from_slice(&(FILE_HEADER_LEN as u32).to_le_bytes());
        out.extend_from_slice(&self.created_ns.to_le_bytes());
        out.extend_from_slice(&self.run_id.0);
        let mut name = [0u8; 32];
        let b = truncate_utf8(&self.rig, 32).as_bytes();
        name[..b.len()].copy_from_slice(b);
        out.extend_from_slice(&name);
        out.extend_from_slice(&self.fs_hz.to_le_bytes());
        out.extend_from_slice(&self.file_index.to_le_bytes());
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Decodes and checks a header from the first [`FILE_HEADER_LEN`] bytes of `b`.
    pub fn decode(b: &[u8]) -> Result<FileHeader, HeaderError> {
        if b.len() < 12 || &b[..8] != FILE_MAGIC {
            return Err(HeaderError::NotALog);
        }
        let version = u32_at(b, 8);
        if !(OLDEST_VERSION..=VERSION).contains(&version) {
            return Err(HeaderError::Version(version));
        }
        if b.len() < FILE_HEADER_LEN {
            return Err(HeaderError::Damaged("short"));
        }
        if crc32fast::hash(&b[..84]) != u32_at(b, 84) {
            return Err(HeaderError::Damaged("CRC"));
        }
        if u32_at(b, 12) as usize != FILE_HEADER_LEN {
            return Err(HeaderError::Damaged("length"));
        }
        let name = &b[40..72];
        let end = name.iter().position(|&c| c == 0).unwrap_or(32);
        // the name is NUL-padded: anything after its end would not survive a re-encoding
        if name[end..].iter().any(|&c| c != 0) {
            return Err(HeaderError::Damaged("rig"));
        }
        let rig = std::str::from_utf8(&name[..end]).map_err(|_| HeaderError::Damaged("rig"))?;
        let fs_hz = f64::from_le_bytes(b[72..80].try_into().unwrap_or([0; 8]));
        if !(fs_hz > 0.0 && fs_hz <= 1e7) {
            return Err(HeaderError::Damaged("sample rate"));
        }
        let mut run = [0u8; 16];
        run.copy_from_slice(&b[24..40]);
        Ok(FileHeader {
            created_ns: u64_at(b, 16),
            run_id: RunId(run),
            rig: rig.to_string(),
            fs_hz,
            file_index: u32_at(b, 80),
            version,
        })
    }
}

/// The longest prefix of `s` of at most `n` bytes that ends on a character boundary.
fn truncate_utf8(s: &str, n: usize) -> &str {
    let mut end = s.len().min(n);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().unwrap_or([0; 4]))
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]))
}

/// A chunk header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkHeader {
    /// Kind ([`KIND_SAMPLES`], [`KIND_GAP`], [`KIND_EVENT`]).
    pub kind: u8,
    /// Row layout (samples; zero otherwise).
    pub layout: Layout,
    /// Payload bytes.
    pub payload_len: usize,
    /// First seq (rows, gap) or the seq referred to (event).
    pub first_seq: u64,
    /// Rows, or samples a gap covers.
    pub count: u32,
    /// CRC of the payload.
    pub payload_crc: u32,
}

impl ChunkHeader {
    /// Decodes a chunk header from the first [`CHUNK_HEADER_LEN`] bytes of `h`: `None` when
    /// the magic, the header CRC or the payload length's bound fails.
    pub fn decode(h: &[u8]) -> Option<ChunkHeader> {
        if h.len() < CHUNK_HEADER_LEN
            || &h[..4] != CHUNK_MAGIC
            || crc32fast::hash(&h[..24]) != u32_at(h, 24)
        {
            return None;
        }
        let payload_len = u32_at(h, 8) as usize;
        (payload_len <= MAX_CHUNK_PAYLOAD).then_some(ChunkHeader {
            kind: h[4],
            layout: Layout {
                n_act: h[5] as usize,
                n_sens: h[6] as usize,
                n_modal: h[7] as usize,
                commands: false,
            },
            payload_len,
            first_seq: u64_at(h, 12),
            count: u32_at(h, 20),
            payload_crc: u32_at(h, 28),
        })
    }
}

/// Channel counts of the rows of a chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Layout {
    /// Actuators.
    pub n_act: usize,
    /// Sensors.
    pub n_sens: usize,
    /// Modal channels.
    pub n_modal: usize,
    /// The rows hold the loop's cycle, commands and excitation (format version 3).
    pub commands: bool,
}

impl Layout {
    /// No channels (gap and event chunks).
    pub const NONE: Layout = Layout {
        n_act: 0,
        n_sens: 0,
        n_modal: 0,
        commands: false,
    };

    /// The larger count of each channel kind.
    pub fn widest(self, o: Layout) -> Layout {
        Layout {
            n_act: self.n_act.max(o.n_act),
            n_sens: self.n_sens.max(o.n_sens),
            n_modal: self.n_modal.max(o.n_modal),
            commands: self.commands || o.commands,
        }
    }

    /// Bytes per row.
    pub fn row_len(&self) -> usize {
        let commands = if self.commands {
            8 + 16 * self.n_act
        } else {
            0
        };
        48 + 8 * (self.n_act + 1 + self.n_sens + 1 + 2 * self.n_modal) + commands
    }

    /// Column names, as exported (`seq, t_sample_ns, act1…, stack, sensor1…, acc, modal_y1…,
    /// modal_u1…`, with commands `cmd1…, exc1…`, then `param_version, t_cmd_rx_ns,
    /// t_cmd_tx_ns, flags, has_command`, with commands `loop_cycle`).
    pub fn columns(&self) -> Vec<String> {
        let mut c = vec!["seq".to_string(), "t_sample_ns".to_string()];
        c.extend((1..=self.n_act).map(|i| format!("act{i}")));
        c.push("stack".into());
        c.extend((1..=self.n_sens).map(|i| format!("sensor{i}")));
        c.push("acc".into());
        c.extend((1..=self.n_modal).map(|i| format!("modal_y{i}")));
        c.extend((1..=self.n_modal).map(|i| format!("modal_u{i}")));
        if self.commands {
            c.extend((1..=self.n_act).map(|i| format!("cmd{i}")));
            c.extend((1..=self.n_act).map(|i| format!("exc{i}")));
        }
        c.extend(
            [
                "param_version",
                "t_cmd_rx_ns",
                "t_cmd_tx_ns",
                "flags",
                "has_command",
            ]
            .map(String::from),
        );
        if self.commands {
            c.push("loop_cycle".into());
        }
        c
    }

    /// The f64 signal columns of [`Layout::columns`] (between `t_sample_ns` and
    /// `param_version`).
    pub fn n_signals(&self) -> usize {
        let commands = if self.commands { 2 * self.n_act } else { 0 };
        self.n_act + 1 + self.n_sens + 1 + 2 * self.n_modal + commands
    }
}

/// One logged sample with the command that answered it.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Sample seq.
    pub seq: u64,
    /// Tick time [ns, CLOCK_MONOTONIC].
    pub t_sample_ns: u64,
    /// io's sample flags (watchdog, miss, lockstep).
    pub flags: u32,
    /// Whether the answering command was seen.
    pub has_command: bool,
    /// Parameter version of that command.
    pub param_version: u64,
    /// When the loop received the sample.
    pub t_cmd_rx_ns: u64,
    /// When the loop published the command.
    pub t_cmd_tx_ns: u64,
    /// Actuator values applied during the sample.
    pub act: Vec<f64>,
    /// Stack drive.
    pub stack: f64,
    /// Sensors.
    pub sensors: Vec<f64>,
    /// Accelerometer.
    pub acc: f64,
    /// Modal sensor signals of the answering command.
    pub modal_y: Vec<f64>,
    /// Modal outputs of the answering command.
    pub modal_u: Vec<f64>,
    /// The row holds the command's cycle, actuators and excitation (format version 3; zero
    /// without a command).
    pub commands: bool,
    /// Commands the loop process had sent before this one ([`crate::ipc::Command::cycle`]).
    pub loop_cycle: u64,
    /// The actuator commands the loop sent for this sample [V] (`act` of a later sample is
    /// what io applied).
    pub cmd: Vec<f64>,
    /// The excitation those commands include [V].
    pub exc: Vec<f64>,
    /// The kernel state the command was computed from: written as a [`KIND_KERNEL`] record
    /// before the row where the replay needs one (never read back into the row).
    pub kernel: Option<KernelRecord>,
}

/// A kernel state in the log: the state the loop's kernel computed the command of one sample
/// from, with the parameter version it ran and its cycle count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelRecord {
    /// Parameter version of the command.
    pub version: u64,
    /// The command's [`Row::loop_cycle`].
    pub cycle: u64,
    /// Modal channels of that version (filter states beyond them are not stored).
    pub n_modal: usize,
    /// The active set's per-actuator saturation [V] (the open loop's, version 0, is the
    /// loop's setting and in no set).
    pub limit_v: f64,
    /// The state.
    pub state: KernelState,
}

impl KernelRecord {
    /// The record's payload: version u64, cycle u64, enable f64, target f64, ramp_step f64,
    /// disabled u64, n_modal u64, limit_v f64, then s₁, s₂ f64 per channel.
    pub fn encode(&self) -> Vec<u8> {
        let n = self.n_modal.min(MAX_MODAL);
        let mut out = Vec::with_capacity(64 + 16 * n);
        for w in [self.version, self.cycle] {
            out.extend_from_slice(&w.to_le_bytes());
        }
        let st = &self.state;
        for x in [st.enable, st.target, st.ramp_step] {
            out.extend_from_slice(&x.to_le_bytes());
        }
        for w in [u64::from(st.disabled), n as u64] {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out.extend_from_slice(&self.limit_v.to_le_bytes());
        for x in st.filters[..n].iter().flatten() {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out
    }

    /// Decodes a payload: `None` unless its length, channel count and every number are valid.
    pub fn decode(b: &[u8]) -> Option<KernelRecord> {
        let f = |o: usize| f64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]));
        if b.len() < 64 {
            return None;
        }
        let n = u64_at(b, 48);
        let disabled = u32::try_from(u64_at(b, 40)).ok()?;
        let limit_v = f(56);
        if n > MAX_MODAL as u64
            || b.len() != 64 + 16 * n as usize
            || !(0.0..=1000.0).contains(&limit_v)
        {
            return None;
        }
        let mut filters = [[0.0; 2]; MAX_MODAL];
        for (i, s) in filters[..n as usize].iter_mut().enumerate() {
            *s = [f(64 + 16 * i), f(72 + 16 * i)];
        }
        let state = KernelState {
            enable: f(16),
            target: f(24),
            ramp_step: f(32),
            disabled,
            filters,
        };
        state.is_valid().then_some(KernelRecord {
            version: u64_at(b, 0),
            cycle: u64_at(b, 8),
            n_modal: n as usize,
            limit_v,
            state,
        })
    }
}

impl Row {
    /// The row's layout.
    pub fn layout(&self) -> Layout {
        Layout {
            n_act: self.act.len(),
            n_sens: self.sensors.len(),
            n_modal: self.modal_y.len(),
            commands: self.commands,
        }
    }

    /// Appends the encoded row.
    pub fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.t_sample_ns.to_le_bytes());
        out.extend_from_slice(&self.flags.to_le_bytes());
        out.extend_from_slice(&u32::from(self.has_command).to_le_bytes());
        out.extend_from_slice(&self.param_version.to_le_bytes());
        out.extend_from_slice(&self.t_cmd_rx_ns.to_le_bytes());
        out.extend_from_slice(&self.t_cmd_tx_ns.to_le_bytes());
        for v in self
            .act
            .iter()
            .chain(std::iter::once(&self.stack))
            .chain(&self.sensors)
            .chain(std::iter::once(&self.acc))
            .chain(&self.modal_y)
            .chain(&self.modal_u)
        {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if self.commands {
            out.extend_from_slice(&self.loop_cycle.to_le_bytes());
            let n = self.act.len();
            let pad = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(0.0);
            for v in (0..n)
                .map(|i| pad(&self.cmd, i))
                .chain((0..n).map(|i| pad(&self.exc, i)))
            {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }

    /// Decodes one row of `layout` from `b` (exactly `layout.row_len()` bytes).
    pub fn decode(b: &[u8], l: Layout) -> Row {
        let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]));
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap_or([0; 4]));
        let f =
            |i: usize| f64::from_le_bytes(b[48 + 8 * i..56 + 8 * i].try_into().unwrap_or([0; 8]));
        let mut i = 0;
        let mut take = |n: usize| {
            let v: Vec<f64> = (i..i + n).map(f).collect();
            i += n;
            v
        };
        let act = take(l.n_act);
        let stack = take(1)[0];
        let sensors = take(l.n_sens);
        let acc = take(1)[0];
        let modal_y = take(l.n_modal);
        let modal_u = take(l.n_modal);
        // version 3: the cycle (a u64 in the f64 slot after modal_u), cmd, exc
        let cycle_at = 48 + 8 * (l.n_act + l.n_sens + 2 + 2 * l.n_modal);
        let (loop_cycle, cmd, exc) = if l.commands {
            take(1);
            (u64_at(cycle_at), take(l.n_act), take(l.n_act))
        } else {
            (0, Vec::new(), Vec::new())
        };
        Row {
            seq: u64_at(0),
            t_sample_ns: u64_at(8),
            flags: u32_at(16),
            has_command: u32_at(20) != 0,
            param_version: u64_at(24),
            t_cmd_rx_ns: u64_at(32),
            t_cmd_tx_ns: u64_at(40),
            act,
            stack,
            sensors,
            acc,
            modal_y,
            modal_u,
            commands: l.commands,
            loop_cycle,
            cmd,
            exc,
            kernel: None,
        }
    }
}

/// Encodes a whole chunk (header + payload; the payload at most [`MAX_CHUNK_PAYLOAD`] bytes).
pub fn chunk(kind: u8, layout: Layout, first_seq: u64, count: u32, payload: &[u8]) -> Vec<u8> {
    debug_assert!(payload.len() <= MAX_CHUNK_PAYLOAD);
    let mut out = Vec::with_capacity(CHUNK_HEADER_LEN + payload.len());
    out.extend_from_slice(CHUNK_MAGIC);
    out.push(kind);
    out.push(layout.n_act as u8);
    out.push(layout.n_sens as u8);
    out.push(layout.n_modal as u8);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&first_seq.to_le_bytes());
    out.extend_from_slice(&count.to_le_bytes());
    let header_crc = crc32fast::hash(&out);
    out.extend_from_slice(&header_crc.to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rig_name_padded_with_anything_but_nul_is_refused_even_with_a_valid_crc() {
        let h = FileHeader {
            created_ns: 7,
            run_id: RunId([3; 16]),
            rig: "seed".into(),
            fs_hz: 10_000.0,
            file_index: 0,
            version: VERSION,
        };
        let good = h.encode();
        assert_eq!(FileHeader::decode(&good).unwrap().encode(), good);
        let mut bad = good.clone();
        bad[64] = 93; // after the name's NUL (found by the log_file fuzz target)
        let crc = crc32fast::hash(&bad[..84]);
        bad[84..88].copy_from_slice(&crc.to_le_bytes());
        assert!(matches!(
            FileHeader::decode(&bad),
            Err(HeaderError::Damaged("rig"))
        ));
    }
}
