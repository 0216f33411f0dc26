#![no_main]
//! `cargo +nightly fuzz run device_frame`: see `cangate_fuzz::device_frame`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| cangate_fuzz::device_frame(data));
