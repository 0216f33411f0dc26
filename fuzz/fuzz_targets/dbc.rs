#![no_main]
//! `cargo +nightly fuzz run dbc`: see `cangate_fuzz::dbc`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| cangate_fuzz::dbc(data));
