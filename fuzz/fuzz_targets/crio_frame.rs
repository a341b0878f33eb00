//! The cRIO data-frame decoders on arbitrary bytes: [`modalrt::crio::checks::frame`].

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| modalrt::crio::checks::frame(data));
