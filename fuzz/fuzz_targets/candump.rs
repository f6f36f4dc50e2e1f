//! Fuzz target `candump`: see [`ifoc_fuzz::candump`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| ifoc_fuzz::candump(data));
