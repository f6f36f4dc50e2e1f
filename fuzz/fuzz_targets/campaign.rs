//! Fuzz target `campaign`: see [`ifoc_fuzz::campaign`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| ifoc_fuzz::campaign(data));
