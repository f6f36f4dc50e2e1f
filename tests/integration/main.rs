//! End-to-end tests of the rig: one test binary made of modules.

mod auto07p;
mod canlog;
mod crosscheck;
mod dbc_witness;
mod domains;
mod faults;
mod fuzz_corpus;
mod html_report;
mod layering;
mod predict_cli;
mod scenarios;
mod schemas;
mod shards;
mod validity;
