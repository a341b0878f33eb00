//! The on-disk format, little-endian throughout.
//!
//! ```text
//! file   = header chunk*
//! header = "MRTLOG01" (8) | version u32 = 1 | reserved u32 | created_ns u64 | rig [u8; 32]
//! chunk  = "CHNK" (4) | kind u8 | n_act u8 | n_sens u8 | n_modal u8 | payload_len u32
//!          | first_seq u64 | count u32 | crc32 u32 | payload
//! ```
//!
//! `crc32` (crc32fast, IEEE) covers the 24 header bytes before it and the payload. Kinds:
//! 1 = samples (`count` rows, see [`Row`]), 2 = gap (`count` samples starting at `first_seq`
//! were never received; no payload), 3 = event (UTF-8 text, `first_seq` = the sample it refers
//! to). A sample row is, in order: seq u64, t_sample_ns u64, flags u32, has_command u32,
//! param_version u64, t_cmd_rx_ns u64, t_cmd_tx_ns u64, then f64: act[n_act], stack,
//! sensor[n_sens], acc, modal_y[n_modal], modal_u[n_modal].

/// File magic.
pub const FILE_MAGIC: &[u8; 8] = b"MRTLOG01";
/// Chunk magic.
pub const CHUNK_MAGIC: &[u8; 4] = b"CHNK";
/// File header length.
pub const FILE_HEADER_LEN: usize = 56;
/// Chunk header length.
pub const CHUNK_HEADER_LEN: usize = 28;
/// Chunk kind: sample rows.
pub const KIND_SAMPLES: u8 = 1;
/// Chunk kind: a gap.
pub const KIND_GAP: u8 = 2;
/// Chunk kind: an event text.
pub const KIND_EVENT: u8 = 3;

/// Channel counts of the rows of a chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Actuators.
    pub n_act: usize,
    /// Sensors.
    pub n_sens: usize,
    /// Modal channels.
    pub n_modal: usize,
}

impl Layout {
    /// Bytes per row.
    pub fn row_len(&self) -> usize {
        48 + 8 * (self.n_act + 1 + self.n_sens + 1 + 2 * self.n_modal)
    }

    /// Column names, as exported (`seq, t_sample_ns, act1…, stack, sensor1…, acc, modal_y1…,
    /// modal_u1…, param_version, t_cmd_rx_ns, t_cmd_tx_ns, flags, has_command`).
    pub fn columns(&self) -> Vec<String> {
        let mut c = vec!["seq".to_string(), "t_sample_ns".to_string()];
        c.extend((1..=self.n_act).map(|i| format!("act{i}")));
        c.push("stack".into());
        c.extend((1..=self.n_sens).map(|i| format!("sensor{i}")));
        c.push("acc".into());
        c.extend((1..=self.n_modal).map(|i| format!("modal_y{i}")));
        c.extend((1..=self.n_modal).map(|i| format!("modal_u{i}")));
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
        c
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
}

impl Row {
    /// The row's layout.
    pub fn layout(&self) -> Layout {
        Layout {
            n_act: self.act.len(),
            n_sens: self.sensors.len(),
            n_modal: self.modal_y.len(),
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
        }
    }
}

/// Encodes a whole chunk (header + payload).
pub fn chunk(kind: u8, layout: Layout, first_seq: u64, count: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(CHUNK_HEADER_LEN + payload.len());
    out.extend_from_slice(CHUNK_MAGIC);
    out.push(kind);
    out.push(layout.n_act as u8);
    out.push(layout.n_sens as u8);
    out.push(layout.n_modal as u8);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&first_seq.to_le_bytes());
    out.extend_from_slice(&count.to_le_bytes());
    let mut h = crc32fast::Hasher::new();
    h.update(&out[..24]);
    h.update(payload);
    out.extend_from_slice(&h.finalize().to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// The file header.
pub fn file_header(rig: &str, created_ns: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(FILE_HEADER_LEN);
    out.extend_from_slice(FILE_MAGIC);
    out.extend_from_slice(&1u32.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&created_ns.to_le_bytes());
    let mut name = [0u8; 32];
    let b = rig.as_bytes();
    name[..b.len().min(32)].copy_from_slice(&b[..b.len().min(32)]);
    out.extend_from_slice(&name);
    out
}
