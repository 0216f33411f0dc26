#![no_main]
//! `cargo +nightly fuzz run urdf`: see `cangate_fuzz::urdf`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| cangate_fuzz::urdf(data));
