//! [`modalrt::checks::beam_toml`] on arbitrary bytes.

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| modalrt::checks::beam_toml(data));
