//! The experiment core: what a run is and how it is judged, the same in every mode.
//!
//! It owns the scenario language and its checks ([`scenario`], [`domain`]), the faults as a
//! model ([`faults`]), the pure nodes and the loops around them ([`nodes`], [`node_loop`]), the
//! transport interface with the in-process bus and the wire model ([`bus`], [`wire`]), the
//! simulation engine ([`sim`]), traces ([`trace`]), analysis of a trace ([`analysis`],
//! [`sweep`]), the checks that make a verdict ([`checks`]), the exit codes outcomes map to
//! ([`exit`]) and the work sharing over threads that sweeps and campaigns run on ([`parallel`]).
//!
//! It must not touch what the layers above own: no sockets, no processes, no shared memory,
//! no terminal. Its only I/O is reading a scenario file and writing a trace to a writer it is
//! given; the real-time side ([`crate::realtime`]) and the command line ([`crate::cli`]) build on
//! it, never the other way round.

pub mod analysis;
pub mod bus;
pub mod checks;
pub mod device;
pub mod domain;
pub mod exit;
pub mod faults;
pub mod node_loop;
pub mod nodes;
pub mod parallel;
pub mod scenario;
pub mod sim;
pub mod sweep;
pub mod trace;
pub mod wire;
