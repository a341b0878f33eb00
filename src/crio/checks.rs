//! The properties the fuzz targets in `fuzz/` check on arbitrary bytes, kept in the library
//! so that every crash input they ever found replays as a test (`tests/fuzz_regressions.rs`).
//! Each panics when a property fails; that is the point.

use super::control::{Control, ControlReader, Polled};
use super::crc::crc32c;
use super::frame::{CommandFrame, MAX_FRAME, MAX_IO, SampleFrame};
use super::session::{CommandSelector, SampleReceiver};

/// Data frames: the first byte picks the channel count (0 … `MAX_IO` + 1, the last refused)
/// and, with its top bit, fixes up the CRC first, so that the fields behind it are reached.
/// Every datagram is classified exactly once; an accepted frame re-encodes to the same values.
pub fn frame(data: &[u8]) {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let n = (sel as usize & 0x7f) % (MAX_IO + 2);
    let mut b = rest.to_vec();
    if sel & 0x80 != 0 && b.len() >= 4 {
        let body = b.len() - 4;
        let crc = crc32c(&b[..body]);
        b[body..].copy_from_slice(&crc.to_le_bytes());
    }
    let mut out = [0u8; MAX_FRAME];
    if let Ok(f) = SampleFrame::decode(&b, n) {
        let len = f.encode(&mut out);
        assert_eq!(SampleFrame::decode(&out[..len], n), Ok(f));
    }
    if let Ok(c) = CommandFrame::decode(&b, n) {
        let len = c.encode(&mut out);
        assert_eq!(CommandFrame::decode(&out[..len], n), Ok(c));
    }
    let mut r = SampleReceiver::new(1, n, 10_000);
    r.receive(&b);
    let s = r.stats;
    let classes = s.accepted + s.duplicate + s.stale + s.wrong_session + s.jumped + s.malformed();
    assert_eq!(classes, 1, "one datagram, one class: {s:?}");
    let mut c = CommandSelector::new(1, n);
    c.sent(u64::MAX - 1);
    c.receive(&b);
    c.take();
}

/// Control messages: a stream of up to 8; with the first byte's top bit the first message's
/// CRC is fixed up. A message read writes back and re-reads to the same value.
pub fn control(data: &[u8]) {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let mut b = rest.to_vec();
    if sel & 0x80 != 0 && b.len() >= 16 {
        // header: magic, version, type, payload length (u32 at 8); payload; CRC
        let len = u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize;
        if let Some(end) = (12 + len).checked_add(4).filter(|e| *e <= b.len()) {
            let crc = crc32c(&b[..12 + len]);
            b[end - 4..end].copy_from_slice(&crc.to_le_bytes());
        }
    }
    let mut r = &b[..];
    let mut read = Vec::new();
    for _ in 0..8 {
        let Ok(m) = Control::read(&mut r) else {
            break;
        };
        let mut w = Vec::new();
        m.write(&mut w).expect("a message read can be written");
        assert_eq!(Control::read(&mut &w[..]).ok(), Some(m.clone()));
        read.push(m);
    }
    // the incremental reader, fed in pieces of 1…8 bytes, gives the same messages
    let mut inc = ControlReader::default();
    let mut got = Vec::new();
    let mut rest = &b[..];
    let step = (sel as usize & 7) + 1;
    'pieces: while !rest.is_empty() && got.len() < read.len() {
        let (piece, tail) = rest.split_at(step.min(rest.len()));
        rest = tail;
        let mut src = piece;
        loop {
            match inc.poll(&mut src) {
                Ok(Polled::Message(m)) => got.push(m),
                Ok(Polled::Pending | Polled::Closed) => break,
                Err(_) => break 'pieces,
            }
            if got.len() == read.len() {
                break 'pieces;
            }
        }
    }
    assert_eq!(
        got, read,
        "the incremental reader agrees with the blocking one"
    );
}
