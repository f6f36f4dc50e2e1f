//! Fuzz target `asc`: see [`ifoc_fuzz::vector_log`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| ifoc_fuzz::vector_log(ifoc_rig::realtime::canlog::Format::Asc, data));
