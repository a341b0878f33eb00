//! The bridge's wire format (docs/bridge.md is its specification): a **block** is a 72-byte
//! little-endian header followed by `count` records, each the payload struct exactly as it lies
//! in shared memory (`repr(C)`, the field order and offsets of `python/modalrt/layout.json`).
//! Pure: no IPC, no network — the bridge, the remote clients and the tests share it, and a
//! Python client decodes a block with numpy alone.

/// The first four bytes of a block.
pub const BLOCK_MAGIC: [u8; 4] = *b"MRTB";
/// The block format's version.
pub const WIRE_VERSION: u16 = 1;
/// Bytes of a block's header.
pub const HEADER_BYTES: usize = 72;
/// Most records in one block (a sender's `block` setting is at most this).
pub const MAX_RECORDS: usize = crate::rig::BRIDGE_MAX_BLOCK;
/// Largest record (a parameter set, ≈ 18 KB, with room).
pub const MAX_RECORD_BYTES: usize = 32 * 1024;
/// Longest type name in a header.
pub const TYPE_NAME_BYTES: usize = 32;

/// What a block carries; its number is the header's `stream` field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Stream {
    /// Samples (`Sample_v1`), in blocks of `block` records.
    Samples = 1,
    /// Commands (`Command_v4`), in blocks.
    Commands = 2,
    /// Status, one record per block.
    Status = 3,
    /// Published parameter sets (`ParamsMsg_v1`), one per block.
    Params = 4,
    /// Designer replies (`DesignerReply_v1`), one per block.
    DesignerReplies = 5,
    /// Designer requests (`DesignerRequest_v1`): only in a signed write.
    DesignerRequests = 6,
}

impl Stream {
    /// Every stream, in number order.
    pub const ALL: [Stream; 6] = [
        Stream::Samples,
        Stream::Commands,
        Stream::Status,
        Stream::Params,
        Stream::DesignerReplies,
        Stream::DesignerRequests,
    ];

    /// The stream numbered `n`.
    pub fn from_u16(n: u16) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| *s as u16 == n)
    }

    /// The last part of its key expression, `modalrt/<rig>/<this>`.
    pub fn key_suffix(self) -> &'static str {
        match self {
            Stream::Samples => "samples",
            Stream::Commands => "commands",
            Stream::Status => "status",
            Stream::Params => "params",
            Stream::DesignerReplies => "designer_replies",
            Stream::DesignerRequests => "designer_requests",
        }
    }
}

/// The key expression of `stream` of rig `rig` (what the bridge puts to).
pub fn key(rig: &str, stream: Stream) -> String {
    format!("modalrt/{rig}/{}", stream.key_suffix())
}

/// The key a signed write of `stream` is sent to (a Zenoh query the bridge answers).
pub fn write_key(rig: &str, stream: Stream) -> String {
    format!("modalrt/{rig}/in/{}", stream.key_suffix())
}

/// The key a designer's file is fetched from (the file name is the query's payload).
pub fn file_key(rig: &str) -> String {
    format!("modalrt/{rig}/designer_file")
}

/// The key of the rig's stream description (JSON, a Zenoh query the bridge answers).
pub fn info_key(rig: &str) -> String {
    format!("modalrt/{rig}/info")
}

/// A block's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// What the records are.
    pub stream: Stream,
    /// Bytes of one record.
    pub record_size: u32,
    /// Records in the block.
    pub count: u32,
    /// The block's number in its stream since the bridge started (0, 1, …): a gap here is a
    /// lost block.
    pub block_seq: u64,
    /// A random number the bridge draws at its start: a change means a restarted bridge.
    pub session: u64,
    /// Records of this stream the bridge itself missed from the rig since its start (its
    /// iceoryx2 buffer overflowed): cumulative.
    pub missed: u64,
    /// The records' iceoryx2 type name (e.g. `modalrt::Sample_v1`).
    pub type_name: [u8; TYPE_NAME_BYTES],
}

/// Why bytes are not a block.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Shorter than its header says.
    #[error("{got} bytes, a block needs {need}")]
    Short {
        /// Bytes there.
        got: usize,
        /// Bytes needed.
        need: usize,
    },
    /// Not a block.
    #[error("no block magic")]
    Magic,
    /// Another format version.
    #[error("wire version {0}, this build reads {WIRE_VERSION}")]
    Version(u16),
    /// An unknown stream number.
    #[error("unknown stream {0}")]
    Stream(u16),
    /// A record size or count out of range, or not what this stream's type has.
    #[error("{0}")]
    Shape(String),
}

impl Header {
    /// The type name as text.
    pub fn type_name(&self) -> &str {
        let n = self
            .type_name
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(TYPE_NAME_BYTES);
        std::str::from_utf8(&self.type_name[..n]).unwrap_or("?")
    }

    /// Writes the header into `out[..HEADER_BYTES]`.
    pub fn write(&self, out: &mut [u8]) {
        let o = &mut out[..HEADER_BYTES];
        o[0..4].copy_from_slice(&BLOCK_MAGIC);
        o[4..6].copy_from_slice(&WIRE_VERSION.to_le_bytes());
        o[6..8].copy_from_slice(&(self.stream as u16).to_le_bytes());
        o[8..12].copy_from_slice(&self.record_size.to_le_bytes());
        o[12..16].copy_from_slice(&self.count.to_le_bytes());
        o[16..24].copy_from_slice(&self.block_seq.to_le_bytes());
        o[24..32].copy_from_slice(&self.session.to_le_bytes());
        o[32..40].copy_from_slice(&self.missed.to_le_bytes());
        o[40..72].copy_from_slice(&self.type_name);
    }

    /// Reads and checks a header (not yet the records' length: [`decode`] does).
    pub fn read(b: &[u8]) -> Result<Header, WireError> {
        if b.len() < HEADER_BYTES {
            return Err(WireError::Short {
                got: b.len(),
                need: HEADER_BYTES,
            });
        }
        if b[0..4] != BLOCK_MAGIC {
            return Err(WireError::Magic);
        }
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().unwrap_or([0; 4]));
        let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap_or([0; 8]));
        let version = u16_at(4);
        if version != WIRE_VERSION {
            return Err(WireError::Version(version));
        }
        let stream = Stream::from_u16(u16_at(6)).ok_or(WireError::Stream(u16_at(6)))?;
        let mut type_name = [0u8; TYPE_NAME_BYTES];
        type_name.copy_from_slice(&b[40..72]);
        Ok(Header {
            stream,
            record_size: u32_at(8),
            count: u32_at(12),
            block_seq: u64_at(16),
            session: u64_at(24),
            missed: u64_at(32),
            type_name,
        })
    }
}

/// A payload type a block can carry: plain old data, `repr(C)`, every bit pattern a value
/// (integers and floats only), so that bytes of the right length are always one.
///
/// # Safety
/// The implementor is `repr(C)`, `Copy`, has no padding a reader could mistake, and every bit
/// pattern of its size is a valid value.
pub unsafe trait Record: Copy + 'static {
    /// Its stream.
    const STREAM: Stream;
    /// Its iceoryx2 type name.
    const TYPE_NAME: &'static str;
}

/// The fixed type-name field for `name`.
pub fn type_name_field(name: &str) -> [u8; TYPE_NAME_BYTES] {
    let mut f = [0u8; TYPE_NAME_BYTES];
    let b = name.as_bytes();
    let n = b.len().min(TYPE_NAME_BYTES);
    f[..n].copy_from_slice(&b[..n]);
    f
}

/// The bytes of `r`.
pub fn record_bytes<R: Record>(r: &R) -> &[u8] {
    // SAFETY: R is plain old data (the trait's contract); the slice covers exactly *r.
    unsafe { std::slice::from_raw_parts((r as *const R).cast::<u8>(), std::mem::size_of::<R>()) }
}

/// A block of `R` being filled: the header's room, then records appended; a fixed capacity
/// allocated once.
pub struct BlockBuilder<R: Record> {
    buf: Vec<u8>,
    count: usize,
    capacity: usize,
    next_block: u64,
    session: u64,
    _r: std::marker::PhantomData<R>,
}

impl<R: Record> BlockBuilder<R> {
    /// A builder of blocks of up to `capacity` records (1 … [`MAX_RECORDS`]) for a bridge
    /// session `session`.
    pub fn new(capacity: usize, session: u64) -> Self {
        let capacity = capacity.clamp(1, MAX_RECORDS);
        let mut buf = Vec::with_capacity(HEADER_BYTES + capacity * std::mem::size_of::<R>());
        buf.resize(HEADER_BYTES, 0);
        BlockBuilder {
            buf,
            count: 0,
            capacity,
            next_block: 0,
            session,
            _r: std::marker::PhantomData,
        }
    }

    /// Appends `r`; true when the block is full.
    pub fn push(&mut self, r: &R) -> bool {
        self.buf.extend_from_slice(record_bytes(r));
        self.count += 1;
        self.count >= self.capacity
    }

    /// Records in the block so far.
    pub fn len(&self) -> usize {
        self.count
    }

    /// No records yet.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Finishes the block (header written with `missed`), hands its bytes to `send`, and
    /// starts the next one; nothing when empty.
    pub fn flush<E>(
        &mut self,
        missed: u64,
        send: impl FnOnce(&[u8]) -> Result<(), E>,
    ) -> Result<(), E> {
        if self.count == 0 {
            return Ok(());
        }
        let h = Header {
            stream: R::STREAM,
            record_size: std::mem::size_of::<R>() as u32,
            count: self.count as u32,
            block_seq: self.next_block,
            session: self.session,
            missed,
            type_name: type_name_field(R::TYPE_NAME),
        };
        h.write(&mut self.buf);
        self.next_block += 1;
        let r = send(&self.buf);
        self.buf.truncate(HEADER_BYTES);
        self.count = 0;
        r
    }
}

/// One record as a block of its own (status, parameter sets, replies).
pub fn single<R: Record>(r: &R, block_seq: u64, session: u64) -> Vec<u8> {
    let mut b = BlockBuilder::<R>::new(1, session);
    b.next_block = block_seq;
    b.push(r);
    let mut out = Vec::new();
    let _ = b.flush::<()>(0, |bytes| {
        out = bytes.to_vec();
        Ok(())
    });
    out
}

/// A block of `R` read from bytes: the header, and the records copied out (aligned).
pub fn decode<R: Record>(b: &[u8]) -> Result<(Header, Vec<R>), WireError> {
    let h = Header::read(b)?;
    let size = std::mem::size_of::<R>();
    if h.stream != R::STREAM || h.record_size as usize != size || h.type_name() != R::TYPE_NAME {
        return Err(WireError::Shape(format!(
            "a block of {:?} ({}, {} bytes) where {:?} ({}, {size} bytes) was expected",
            h.stream,
            h.type_name(),
            h.record_size,
            R::STREAM,
            R::TYPE_NAME
        )));
    }
    let n = h.count as usize;
    if n == 0 || n > MAX_RECORDS {
        return Err(WireError::Shape(format!("{n} records: 1 … {MAX_RECORDS}")));
    }
    let need = HEADER_BYTES + n * size;
    if b.len() != need {
        return Err(WireError::Short { got: b.len(), need });
    }
    let records = b[HEADER_BYTES..]
        .chunks_exact(size)
        .map(|c| {
            // SAFETY: R is plain old data of exactly `size` bytes (the trait's contract);
            // read_unaligned copies it out of a buffer with any alignment.
            unsafe { std::ptr::read_unaligned(c.as_ptr().cast::<R>()) }
        })
        .collect();
    Ok((h, records))
}

/// Counts lost blocks of one stream from their `block_seq`s: a restarted bridge (another
/// `session`) starts counting anew.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BlockGaps {
    last: Option<(u64, u64)>,
    /// Blocks never received.
    pub lost_blocks: u64,
    /// Bridge restarts seen.
    pub restarts: u64,
}

impl BlockGaps {
    /// Takes the next header; the blocks lost right before it.
    pub fn offer(&mut self, h: &Header) -> u64 {
        let lost = match self.last {
            Some((s, b)) if s == h.session => h.block_seq.saturating_sub(b + 1),
            Some(_) => {
                self.restarts += 1;
                0
            }
            None => 0,
        };
        self.last = Some((h.session, h.block_seq));
        self.lost_blocks += lost;
        lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq)]
    #[repr(C)]
    struct Pair {
        seq: u64,
        x: f64,
    }
    // SAFETY: two 8-byte plain fields, no padding.
    unsafe impl Record for Pair {
        const STREAM: Stream = Stream::Samples;
        const TYPE_NAME: &'static str = "test::Pair";
    }

    #[test]
    fn a_block_round_trips_with_its_header_and_exact_length() {
        let mut b = BlockBuilder::<Pair>::new(3, 77);
        assert!(!b.push(&Pair { seq: 1, x: 0.5 }));
        assert!(!b.push(&Pair { seq: 2, x: -1.25 }));
        assert!(
            b.push(&Pair {
                seq: 3,
                x: f64::MAX
            }),
            "full at 3"
        );
        let mut bytes = Vec::new();
        b.flush::<()>(9, |x| {
            bytes = x.to_vec();
            Ok(())
        })
        .unwrap();
        assert_eq!(bytes.len(), HEADER_BYTES + 3 * 16);
        // the header's bytes, as docs/bridge.md lays them out
        assert_eq!(&bytes[0..4], b"MRTB");
        assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), 1);
        assert_eq!(u32::from_le_bytes(bytes[12..16].try_into().unwrap()), 3);
        assert_eq!(u64::from_le_bytes(bytes[24..32].try_into().unwrap()), 77);
        assert_eq!(u64::from_le_bytes(bytes[32..40].try_into().unwrap()), 9);
        assert_eq!(&bytes[40..50], b"test::Pair");
        // the first record's seq right after the header, little-endian
        assert_eq!(u64::from_le_bytes(bytes[72..80].try_into().unwrap()), 1);
        let (h, recs) = decode::<Pair>(&bytes).unwrap();
        assert_eq!((h.count, h.block_seq, h.missed), (3, 0, 9));
        assert_eq!(
            recs[2],
            Pair {
                seq: 3,
                x: f64::MAX
            }
        );
        // the next block is numbered 1 and starts empty
        b.push(&Pair { seq: 4, x: 0.0 });
        b.flush::<()>(9, |x| {
            bytes = x.to_vec();
            Ok(())
        })
        .unwrap();
        assert_eq!(decode::<Pair>(&bytes).unwrap().0.block_seq, 1);
        assert_eq!(bytes.len(), HEADER_BYTES + 16);
    }

    #[test]
    fn hostile_blocks_are_refused_before_anything_is_allocated_for_them() {
        let bytes = single(&Pair { seq: 1, x: 1.0 }, 0, 1);
        assert!(decode::<Pair>(&bytes[..71]).is_err(), "short header");
        assert!(decode::<Pair>(&bytes[..80]).is_err(), "short records");
        let mut long = bytes.clone();
        long.push(0);
        assert!(decode::<Pair>(&long).is_err(), "trailing bytes");
        let mut huge = bytes.clone();
        huge[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(
            matches!(decode::<Pair>(&huge), Err(WireError::Shape(_))),
            "a count of 2³² − 1 is refused on the count, not allocated"
        );
        let mut size = bytes.clone();
        size[8..12].copy_from_slice(&8u32.to_le_bytes());
        assert!(decode::<Pair>(&size).is_err(), "another record size");
        let mut v = bytes.clone();
        v[4] = 2;
        assert_eq!(decode::<Pair>(&v).unwrap_err(), WireError::Version(2));
        let mut m = bytes.clone();
        m[0] = b'X';
        assert_eq!(decode::<Pair>(&m).unwrap_err(), WireError::Magic);
        let mut s = bytes;
        s[6] = 99;
        assert_eq!(decode::<Pair>(&s).unwrap_err(), WireError::Stream(99));
    }

    #[test]
    fn lost_blocks_and_a_restarted_bridge_are_counted_exactly() {
        let h = |session, block_seq| Header {
            stream: Stream::Samples,
            record_size: 16,
            count: 1,
            block_seq,
            session,
            missed: 0,
            type_name: type_name_field("test::Pair"),
        };
        let mut g = BlockGaps::default();
        assert_eq!(g.offer(&h(5, 0)), 0);
        assert_eq!(g.offer(&h(5, 1)), 0);
        assert_eq!(g.offer(&h(5, 4)), 2, "blocks 2 and 3 lost");
        assert_eq!(g.offer(&h(6, 0)), 0, "a new bridge session counts anew");
        assert_eq!((g.lost_blocks, g.restarts), (2, 1));
    }
}
