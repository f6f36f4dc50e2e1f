//! Fuzz target `frame`: see [`ifoc_fuzz::frame`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| ifoc_fuzz::frame(data));
