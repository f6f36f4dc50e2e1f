//! End-to-end tests of the rig: one test binary made of modules.

mod crosscheck;
mod faults;
mod fuzz_corpus;
mod predict_cli;
mod scenarios;
