//! Fuzz target `scenario`: see [`ifoc_fuzz::scenario`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| ifoc_fuzz::scenario(data));
