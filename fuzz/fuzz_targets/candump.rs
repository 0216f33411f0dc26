#![no_main]
//! `cargo +nightly fuzz run candump`: see `cangate_fuzz::candump`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| cangate_fuzz::candump(data));
