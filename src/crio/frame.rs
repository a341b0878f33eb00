//! The UDP data frames of the cRIO link (`docs/crio-protocol.md` § 5): one sample per frame
//! box → client, one command per frame client → box, fixed size per session, CRC32C last.
//! Encoding and decoding work on caller-provided buffers and fixed-size structs: no
//! allocation per frame; every malformed frame is classified, never a panic.

use super::crc::crc32c;

/// Most analog inputs or outputs in a session.
pub const MAX_IO: usize = 64;
/// Protocol version carried by every frame.
pub const VERSION: u8 = 1;
/// Sample frame magic.
pub const SAMPLE_MAGIC: [u8; 4] = *b"MRTS";
/// Command frame magic.
pub const COMMAND_MAGIC: [u8; 4] = *b"MRTK";
/// Largest frame of either kind [bytes].
pub const MAX_FRAME: usize = 48 + 2 * MAX_IO + 4;

/// Status bits of a sample frame.
pub mod status {
    /// The box missed a tick.
    pub const OVERRUN: u32 = 1;
    /// An output was clipped.
    pub const SATURATION: u32 = 2;
    /// The watchdog ramps or holds the outputs at zero.
    pub const WATCHDOG: u32 = 4;
    /// Emergency stop.
    pub const ESTOP: u32 = 8;
    /// Lockstep session.
    pub const LOCKSTEP: u32 = 16;
}

/// Why a frame was refused (§ 5.3, checks 1–3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Shorter than the prefix, or not the session's exact size.
    #[error("truncated or wrong-size frame")]
    Truncated,
    /// Not `MRTS` / `MRTK`.
    #[error("bad magic")]
    BadMagic,
    /// Another protocol version.
    #[error("unsupported version")]
    BadVersion,
    /// A frame of the other kind, or a channel count other than the session's.
    #[error("wrong frame kind or channel count")]
    WrongKind,
    /// The CRC32C does not match.
    #[error("CRC32C mismatch")]
    BadCrc,
}

/// Size of a frame with a `head`-byte header and `n` counts.
const fn frame_len(head: usize, n: usize) -> usize {
    (head + 2 * n).div_ceil(4) * 4 + 4
}

/// Size of a sample frame with `n` inputs.
pub const fn sample_len(n: usize) -> usize {
    frame_len(48, n)
}

/// Size of a command frame with `n` outputs.
pub const fn command_len(n: usize) -> usize {
    frame_len(40, n)
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    u64::from_le_bytes(a)
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[o..o + 4]);
    u32::from_le_bytes(a)
}

/// Checks size, magic, version, kind, count and CRC of a frame expected to carry `n` counts.
fn check(b: &[u8], magic: [u8; 4], kind: u8, n: usize, len: usize) -> Result<(), FrameError> {
    if n > MAX_IO || b.len() != len || b.len() < 12 {
        return Err(FrameError::Truncated);
    }
    if b[0..4] != magic {
        return Err(FrameError::BadMagic);
    }
    if b[4] != VERSION {
        return Err(FrameError::BadVersion);
    }
    if b[5] != kind || u16::from_le_bytes([b[6], b[7]]) as usize != n {
        return Err(FrameError::WrongKind);
    }
    let body = len - 4;
    if crc32c(&b[..body]) != u32_at(b, body) {
        return Err(FrameError::BadCrc);
    }
    Ok(())
}

fn put_counts(out: &mut [u8], at: usize, counts: &[i16]) {
    for (i, c) in counts.iter().enumerate() {
        out[at + 2 * i..at + 2 * i + 2].copy_from_slice(&c.to_le_bytes());
    }
}

fn get_counts(b: &[u8], at: usize, n: usize, counts: &mut [i16; MAX_IO]) {
    for (i, c) in counts.iter_mut().enumerate().take(n) {
        *c = i16::from_le_bytes([b[at + 2 * i], b[at + 2 * i + 1]]);
    }
}

fn seal(out: &mut [u8], len: usize) -> usize {
    let crc = crc32c(&out[..len - 4]);
    out[len - 4..len].copy_from_slice(&crc.to_le_bytes());
    len
}

/// One sample, box → client (§ 5.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleFrame {
    /// Session id.
    pub session: u64,
    /// Sample index of the session.
    pub seq: u64,
    /// The tick on the box's clock [ns].
    pub box_time_ns: u64,
    /// [`status`] bits.
    pub status: u32,
    /// The box's view of the loop: from the tick of the sample answered by the command
    /// applied now to that command's arrival at the box [ns] (`u32::MAX`: no command
    /// answering the previous sample arrived in time).
    pub reply_ns: u32,
    /// `ack_seq` of the command applied (`u64::MAX`: none yet).
    pub applied_ack: u64,
    /// Inputs used in `counts`.
    pub n: u16,
    /// Input counts.
    pub counts: [i16; MAX_IO],
}

impl SampleFrame {
    /// An empty frame of `n` inputs.
    pub fn new(session: u64, n: usize) -> Self {
        SampleFrame {
            session,
            seq: 0,
            box_time_ns: 0,
            status: 0,
            reply_ns: u32::MAX,
            applied_ack: u64::MAX,
            n: n.min(MAX_IO) as u16,
            counts: [0; MAX_IO],
        }
    }

    /// Writes the frame into `out` (at least [`sample_len`] bytes); returns its length.
    pub fn encode(&self, out: &mut [u8]) -> usize {
        let n = self.n as usize;
        let len = sample_len(n);
        let out = &mut out[..len];
        out.fill(0);
        out[0..4].copy_from_slice(&SAMPLE_MAGIC);
        out[4] = VERSION;
        out[5] = 1;
        out[6..8].copy_from_slice(&self.n.to_le_bytes());
        out[8..16].copy_from_slice(&self.session.to_le_bytes());
        out[16..24].copy_from_slice(&self.seq.to_le_bytes());
        out[24..32].copy_from_slice(&self.box_time_ns.to_le_bytes());
        out[32..36].copy_from_slice(&self.status.to_le_bytes());
        out[36..40].copy_from_slice(&self.reply_ns.to_le_bytes());
        out[40..48].copy_from_slice(&self.applied_ack.to_le_bytes());
        put_counts(out, 48, &self.counts[..n]);
        seal(out, len)
    }

    /// Reads a frame expected to carry `n` inputs.
    pub fn decode(b: &[u8], n: usize) -> Result<Self, FrameError> {
        check(b, SAMPLE_MAGIC, 1, n, sample_len(n))?;
        let mut f = SampleFrame::new(u64_at(b, 8), n);
        f.seq = u64_at(b, 16);
        f.box_time_ns = u64_at(b, 24);
        f.status = u32_at(b, 32);
        f.reply_ns = u32_at(b, 36);
        f.applied_ack = u64_at(b, 40);
        get_counts(b, 48, n, &mut f.counts);
        Ok(f)
    }
}

/// One command, client → box (§ 5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandFrame {
    /// Session id.
    pub session: u64,
    /// Command counter of the client.
    pub seq: u64,
    /// The sample seq this command answers.
    pub ack_seq: u64,
    /// The client's clock when sending [ns].
    pub client_time_ns: u64,
    /// Outputs used in `counts`.
    pub n: u16,
    /// Output counts.
    pub counts: [i16; MAX_IO],
}

impl CommandFrame {
    /// A zero command of `n` outputs.
    pub fn new(session: u64, n: usize) -> Self {
        CommandFrame {
            session,
            seq: 0,
            ack_seq: 0,
            client_time_ns: 0,
            n: n.min(MAX_IO) as u16,
            counts: [0; MAX_IO],
        }
    }

    /// Writes the frame into `out` (at least [`command_len`] bytes); returns its length.
    pub fn encode(&self, out: &mut [u8]) -> usize {
        let n = self.n as usize;
        let len = command_len(n);
        let out = &mut out[..len];
        out.fill(0);
        out[0..4].copy_from_slice(&COMMAND_MAGIC);
        out[4] = VERSION;
        out[5] = 2;
        out[6..8].copy_from_slice(&self.n.to_le_bytes());
        out[8..16].copy_from_slice(&self.session.to_le_bytes());
        out[16..24].copy_from_slice(&self.seq.to_le_bytes());
        out[24..32].copy_from_slice(&self.ack_seq.to_le_bytes());
        out[32..40].copy_from_slice(&self.client_time_ns.to_le_bytes());
        put_counts(out, 40, &self.counts[..n]);
        seal(out, len)
    }

    /// Reads a frame expected to carry `n` outputs.
    pub fn decode(b: &[u8], n: usize) -> Result<Self, FrameError> {
        check(b, COMMAND_MAGIC, 2, n, command_len(n))?;
        let mut f = CommandFrame::new(u64_at(b, 8), n);
        f.seq = u64_at(b, 16);
        f.ack_seq = u64_at(b, 24);
        f.client_time_ns = u64_at(b, 32);
        get_counts(b, 40, n, &mut f.counts);
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> SampleFrame {
        let mut f = SampleFrame::new(0xABCD, n);
        f.seq = 42;
        f.box_time_ns = 123_456_789;
        f.status = status::SATURATION | status::LOCKSTEP;
        f.reply_ns = 7;
        f.applied_ack = 41;
        for (i, c) in f.counts.iter_mut().enumerate().take(n) {
            *c = (i as i16 - 3) * 1000;
        }
        f
    }

    #[test]
    fn frames_round_trip_at_their_documented_sizes() {
        let mut buf = [0u8; MAX_FRAME];
        for n in [0, 1, 5, MAX_IO] {
            let f = sample(n);
            let len = f.encode(&mut buf);
            assert_eq!(len, sample_len(n));
            assert_eq!(len % 4, 0);
            assert_eq!(SampleFrame::decode(&buf[..len], n), Ok(f));
            let mut c = CommandFrame::new(9, n);
            c.seq = 3;
            c.ack_seq = 41;
            c.client_time_ns = 5;
            c.counts[..n].iter_mut().for_each(|v| *v = -32768);
            let len = c.encode(&mut buf);
            assert_eq!(len, command_len(n));
            assert_eq!(CommandFrame::decode(&buf[..len], n), Ok(c));
        }
        // the thesis rig: 5 inputs → 48 + 10 → 60 + 4 = 64 bytes; 5 outputs → 52 + 4 = 56
        assert_eq!((sample_len(5), command_len(5)), (64, 56));
        // byte layout: little-endian seq at offset 16
        let len = sample(5).encode(&mut buf);
        assert_eq!(&buf[16..24], &42u64.to_le_bytes());
        assert_eq!(&buf[0..4], b"MRTS");
        assert_eq!(len, 64);
    }

    #[test]
    fn every_malformed_frame_is_classified() {
        let mut buf = [0u8; MAX_FRAME];
        let len = sample(5).encode(&mut buf);
        let good = buf;
        let dec = |b: &[u8]| SampleFrame::decode(b, 5);
        assert_eq!(dec(&good[..len - 1]), Err(FrameError::Truncated));
        assert_eq!(dec(&good[..3]), Err(FrameError::Truncated));
        assert_eq!(dec(&[]), Err(FrameError::Truncated));
        assert_eq!(
            SampleFrame::decode(&good[..len], 4),
            Err(FrameError::Truncated)
        );
        assert_eq!(
            sample_len(6),
            sample_len(5),
            "padding makes 5 and 6 inputs the same size"
        );
        assert_eq!(
            SampleFrame::decode(&good[..len], 6),
            Err(FrameError::WrongKind),
            "same size, other count"
        );
        let mut b = good;
        b[0] = b'X';
        assert_eq!(dec(&b[..len]), Err(FrameError::BadMagic));
        let mut b = good;
        b[4] = 2;
        assert_eq!(dec(&b[..len]), Err(FrameError::BadVersion));
        let mut b = good;
        b[5] = 2;
        assert_eq!(dec(&b[..len]), Err(FrameError::WrongKind));
        // every single-bit flip past the prefix is caught by the CRC
        for byte in 8..len {
            for bit in 0..8 {
                let mut b = good;
                b[byte] ^= 1 << bit;
                assert!(dec(&b[..len]).is_err(), "flip at {byte}.{bit} not detected");
            }
        }
        // a command frame is not a sample frame
        let len_c = CommandFrame::new(1, 5).encode(&mut buf);
        assert!(SampleFrame::decode(&buf[..len_c], 5).is_err());
        assert_eq!(
            SampleFrame::decode(&buf[..len_c], MAX_IO + 1),
            Err(FrameError::Truncated)
        );
    }
}
