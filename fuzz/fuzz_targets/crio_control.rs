//! The cRIO control-message reader (`docs/crio-protocol.md` § 3) on arbitrary bytes, read as
//! a stream of messages; with the first byte's top bit set the CRC of the first message is
//! fixed up, so that the parsers behind it are reached. Never a panic, never an allocation
//! larger than the protocol's largest message; a message read must write back and re-read
//! to the same value.

#![no_main]

use libfuzzer_sys::fuzz_target;
use modalrt::crio::control::Control;
use modalrt::crio::crc::crc32c;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let mut b = rest.to_vec();
    if sel & 0x80 != 0 && b.len() >= 16 {
        // header: magic, version, type, len (u32 at 8); then len bytes, then the CRC
        let len = u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize;
        if let Some(end) = (12 + len).checked_add(4).filter(|e| *e <= b.len()) {
            let crc = crc32c(&b[..12 + len]);
            b[end - 4..end].copy_from_slice(&crc.to_le_bytes());
        }
    }
    let mut r = &b[..];
    for _ in 0..8 {
        let Ok(m) = Control::read(&mut r) else {
            break;
        };
        let mut w = Vec::new();
        m.write(&mut w).expect("a message read can be written");
        assert_eq!(Control::read(&mut &w[..]).ok(), Some(m));
    }
});
