//! Fuzz targets of the rig's parsers and decoders. Each entry function takes arbitrary bytes and
//! panics only if the code under test does (or breaks one of the invariants checked here); the
//! binaries in `fuzz_targets/` hand them to libFuzzer, and the integration test
//! `fuzz_corpus` replays the committed corpus through the same functions.

mod targets;
pub use targets::*;
