//! The command line: what a person or a CI job types and reads.
//!
//! It owns the typed arguments ([`args`]), the run folder ([`run_folder`]), human-readable
//! reports ([`report`]), the HTML pages of run and campaign folders ([`html`]) and plots
//! ([`plot`]), campaigns ([`campaign`]), the `rig can` tools ([`cantool`], log conversion in
//! [`canconvert`]), the JSON Schemas ([`schema`]) and standard output that never panics
//! ([`stdout`]). Dispatch from a parsed
//! command to the layers below is in `main.rs`.
//!
//! It may use the real-time side ([`crate::realtime`]) and the experiment core
//! ([`crate::experiment`]); neither uses it.

pub mod args;
pub mod campaign;
pub mod canconvert;
pub mod cantool;
pub mod html;
pub mod plot;
pub mod report;
pub mod run_folder;
pub mod schema;
pub mod stdout;
