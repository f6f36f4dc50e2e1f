//! The IFOC rig: the theory engine and everything around the `rig` command.
//!
//! [`theory`] is pure and I/O-free; the other modules are the rig's edges (scenario files, plots,
//! the command line).

pub mod theory;
