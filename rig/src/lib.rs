//! The IFOC rig: the theory engine and everything around the `rig` command.
//!
//! [`theory`] is pure and I/O-free; the other modules are the rig's edges (scenario files, plots,
//! reports, the command line).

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
pub mod theory;
pub mod trace;
pub mod wire;
