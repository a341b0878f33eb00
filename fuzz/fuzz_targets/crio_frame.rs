//! The cRIO data-frame decoders (`docs/crio-protocol.md` § 5) on arbitrary bytes: the first
//! byte picks the channel count and whether the CRC is fixed up first (so that the fields
//! behind the CRC are reached too). Every datagram must be classified exactly once, never
//! panic; an accepted frame must re-encode to a frame that decodes to the same values.

#![no_main]

use libfuzzer_sys::fuzz_target;
use modalrt::crio::crc::crc32c;
use modalrt::crio::frame::{CommandFrame, MAX_FRAME, MAX_IO, SampleFrame};
use modalrt::crio::session::{CommandSelector, SampleReceiver};

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let n = (sel as usize & 0x7f) % (MAX_IO + 2); // MAX_IO + 1 must be refused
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
    let mut r = SampleReceiver::new(1, n);
    r.receive(&b);
    let s = r.stats;
    assert_eq!(
        s.accepted + s.duplicate + s.stale + s.wrong_session + s.malformed(),
        1
    );
    let mut c = CommandSelector::new(1, n);
    c.receive(&b);
    c.take();
});
