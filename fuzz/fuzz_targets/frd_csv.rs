//! [`modalrt::checks::frd_csv`] on arbitrary bytes.

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| modalrt::checks::frd_csv(data));
