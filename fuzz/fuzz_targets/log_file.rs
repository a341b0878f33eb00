//! [`modalrt::checks::log_file`] on arbitrary bytes.

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| modalrt::checks::log_file(data));
