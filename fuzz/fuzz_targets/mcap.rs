#![no_main]
//! `cargo +nightly fuzz run mcap`: see `cangate_fuzz::mcap`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| cangate_fuzz::mcap(data));
