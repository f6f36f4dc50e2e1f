//! The IFOC rig: everything around the `rig` command, on top of the theory engine
//! ([`ifoc_theory`], its own crate, pure and I/O-free). Three layers, each a folder, and
//! dependencies point one way, down:
//!
//! - [`cli`]: the command line — typed arguments, the run folder, reports, plots, campaigns and
//!   the `rig can` tools (dispatch is in `main.rs`). It may use both layers below.
//! - [`realtime`]: the node processes, the gateway, supervision of a bus run, telemetry over
//!   iceoryx2, SocketCAN and the benchmarks of the real-time path. It uses the experiment core,
//!   never the command line.
//! - [`experiment`]: the experiment core — scenarios, input ranges, profiles, faults, the nodes
//!   and their loops, the in-process bus and wire model, the simulation engine, traces, analysis,
//!   sweeps, checks and exit codes, and the work sharing they run on. It
//!   uses neither layer above: no sockets, processes, shared memory or terminal.

pub mod cli;
pub mod experiment;
pub mod realtime;
