//! Telemetry: what the plant and the controller did at every step, carried over shared memory
//! (iceoryx2 publish–subscribe) to a recorder that writes an MCAP file and the rig's trace rows.
//!
//! Every step of a node publishes one fixed-size sample, [`PlantSample`] at the plant rate and
//! [`ControllerSample`] at the control rate. Each carries a `seq` that grows by exactly one per
//! step, so the [`Recorder`] proves by the gaps alone whether anything was lost, and counts it.
//!
//! A run's services are named `ifoc/<run_id>/plant` and `ifoc/<run_id>/controller`, and every
//! file iceoryx2 makes for the run is kept apart from other runs: its management files under
//! `<run_dir>/iceoryx2/`, its shared-memory segments as `/dev/shm/<prefix>*`, the prefix being a
//! hash of the run folder (see [`TelemetryConfig::prefix`]). [`cleanup()`] removes both.
//!
//! `rig run` keeps each run's folder in [`runs_root`] (on `/dev/shm`, so it lives and dies with
//! the machine's shared memory), named after the rig's process ([`RunOwner`]): a run whose rig
//! died without cleaning up (`kill -9`, a crash) is found by the next `rig run`, which removes
//! its segments and files ([`cleanup_stale_runs`]).
//!
//! The MCAP file is written in chunks, each closed and flushed to the file at least every
//! [`RecorderOptions::mcap_flush`]: a recording cut short (the rig killed before it wrote the
//! summary and footer) still holds every chunk closed before the cut, which a reader that
//! tolerates a missing footer reads (the Rust `mcap` crate's `MessageStream` with
//! `IgnoreEndMagic`, the Python `mcap` library's `make_reader`).
//!
//! Conventions: SI units, simulated time in seconds; the MCAP log time of a message is the
//! sample's simulated time in nanoseconds; messages are CDR (little-endian) under `ros2msg`
//! schemas named `ifoc_msgs/msg/PlantSample` and `ifoc_msgs/msg/ControllerSample`.
//!
//! # What this folder owns, and what it must not touch
//!
//! It owns the telemetry path from a node's step to the files of a run, one file per job:
//! `sample.rs` (the sample types), `service.rs` (the run's iceoryx2 node and services, where
//! their files live), `publisher.rs` (the publisher and its backpressure), `recorder.rs` (the
//! recorder, its `seq` checks and loss counts), `mcap.rs` (the MCAP file and its tolerant
//! reader), `pairing.rs` (trace rows from the two streams) and `cleanup.rs` (removing a run's
//! state, and that of runs whose rig died).
//!
//! - The publish path runs inside the nodes' real-time loops: [`TelemetryPublisher::publish`]
//!   allocates nothing on the heap (checked by `tests/no_alloc`) and waits only as
//!   [`Backpressure`] allows. Anything that allocates, encodes, writes files or sleeps for its
//!   own sake belongs to the recorder.
//! - The recorder runs on a non-real-time thread of the rig's own process, never in a node; it
//!   may allocate, encode and write files, and a recorder that is slow or dead stalls a
//!   publisher no longer than the [`Backpressure`] bound.
//! - It knows nothing of CAN frames, the protocol's bytes, the supervisor's lifecycle or the
//!   experiment's scenarios: samples go in; counts, an MCAP file and
//!   [`TraceRow`](crate::experiment::trace::TraceRow)s come out.

mod cleanup;
mod mcap;
mod pairing;
mod publisher;
mod recorder;
mod sample;
mod service;
mod sim_recording;
#[cfg(test)]
mod test_support;

pub use self::cleanup::{
    cleanup, cleanup_stale_runs, parse_proc_stat, proc_stat, runs_root, CleanupReport, ProcStat,
    RunOwner, StaleRun,
};
pub use self::mcap::{
    read_mcap_tolerant, McapClock, McapCompression, McapContents, McapWriteError,
};
pub use self::pairing::{to_trace_rows, TraceOptions};
pub use self::publisher::{ControllerPublisher, PlantPublisher, PublishError, TelemetryPublisher};
pub use self::recorder::{
    RecordCounts, RecordError, Recorder, RecorderOptions, RecorderThread, Recording, StartError,
};
pub use self::sample::{ControllerSample, PlantSample, TelemetrySample};
pub use self::service::{Backpressure, OpenError, TelemetryConfig, DEFAULT_BUFFER_SIZE};
pub use self::sim_recording::{SimRecorded, SimRecording, SIM_IFACE};
