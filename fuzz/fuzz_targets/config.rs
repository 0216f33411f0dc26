#![no_main]
//! `cargo +nightly fuzz run config`: see `cangate_fuzz::config`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| cangate_fuzz::config(data));
