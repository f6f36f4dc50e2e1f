//! Measurements of the real-time path, each against a baseline run beside it.
pub mod rt;
pub mod telemetry;
