//! Fuzz target `trace_csv`: see [`ifoc_fuzz::trace_csv`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| ifoc_fuzz::trace_csv(data));
