//! [`modalrt::checks::param_set`] on arbitrary bytes.

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| modalrt::checks::param_set(data));
