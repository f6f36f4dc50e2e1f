//! Measurements of the real-time path: `rt` against baselines run beside it (cyclictest, a raw
//! socket echo), `telemetry` the recorder's loss and cost.
pub mod rt;
pub mod telemetry;
