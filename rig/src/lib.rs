//! The IFOC rig: everything around the `rig` command, on top of the theory engine
//! ([`ifoc_theory`], its own crate, pure and I/O-free): scenario files, the nodes and their
//! loops, the simulation engine, the node processes, the gateway, supervision, telemetry,
//! plots, reports and the command line.

pub mod analysis;
pub mod bench;
pub mod bus;
pub mod campaign;
pub mod cantool;
pub mod cli;
pub mod domain;
pub mod exit;
pub mod experiment;
pub mod faults;
pub mod gateway;
pub mod hil;
pub mod hilrun;
pub mod node_loop;
pub mod nodes;
pub mod output;
pub mod parallel;
pub mod plot;
pub mod report;
pub mod rt;
pub mod scenario;
pub mod sim;
pub mod stdout;
pub mod sweep;
pub mod telemetry;
pub mod trace;
pub mod wire;
