//! The cRIO control-message reader on arbitrary bytes: [`modalrt::crio::checks::control`].

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| modalrt::crio::checks::control(data));
