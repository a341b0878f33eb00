//! [`modalrt::checks::uff58`] on arbitrary bytes.

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| modalrt::checks::uff58(data));
