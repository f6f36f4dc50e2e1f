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
//! hash of the run folder (see [`TelemetryConfig::prefix`]). [`cleanup`] removes both.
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

use crate::experiment::trace::TraceRow;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{self, BufWriter};
use std::path::{Path as StdPath, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What the plant did in one step, as it publishes it. SI units.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ZeroCopySend)]
#[type_name("ifoc::PlantSample")]
pub struct PlantSample {
    /// Step counter: 0 for the first sample of a run, then one more per step.
    pub seq: u64,
    /// Simulated time (s).
    pub t: f64,
    /// q-axis rotor flux x1 (Wb).
    pub x1: f64,
    /// d-axis rotor flux x2 (Wb).
    pub x2: f64,
    /// Rotor speed w (rad/s).
    pub w: f64,
    /// Load torque T_m (N·m).
    pub t_m: f64,
    /// Electrical torque T_e (N·m).
    pub t_e: f64,
    /// Slip frequency applied (rad/s).
    pub u1: f64,
    /// d-axis current applied (A).
    pub u2: f64,
    /// q-axis current applied (A).
    pub u3: f64,
    /// Steps that missed their real-time deadline so far.
    pub overruns: u64,
    /// [`ifoc_protocol::NodeState`] as `u8` (`NodeState::try_from` reads it back).
    pub state: u8,
    /// [`ifoc_protocol::FaultCode`] as `u8` (`FaultCode::try_from` reads it back).
    pub fault: u8,
}

/// What the controller did in one step, as it publishes it. SI units.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ZeroCopySend)]
#[type_name("ifoc::ControllerSample")]
pub struct ControllerSample {
    /// Step counter: 0 for the first sample of a run, then one more per step.
    pub seq: u64,
    /// Simulated time (s).
    pub t: f64,
    /// Speed the controller measured, from the last feedback (rad/s).
    pub w_meas: f64,
    /// Speed reference w_ref (rad/s).
    pub w_ref: f64,
    /// PI integral state ∫(w_ref − w) dt (rad).
    pub integral: f64,
    /// Slip frequency sent (rad/s).
    pub u1: f64,
    /// d-axis current sent (A).
    pub u2: f64,
    /// q-axis current sent (A).
    pub u3: f64,
    /// The controller's estimate ĉ1 of the inverse rotor time constant c1 (1/s). The controller
    /// never knows c1 itself; the rig turns this into κ = ĉ1 / c1 ([`TraceOptions::c1`]).
    pub c1_hat: f64,
    /// Steps that missed their real-time deadline so far.
    pub overruns: u64,
    /// [`ifoc_protocol::NodeState`] as `u8` (`NodeState::try_from` reads it back).
    pub state: u8,
    /// [`ifoc_protocol::FaultCode`] as `u8` (`FaultCode::try_from` reads it back).
    pub fault: u8,
}

/// A sample type that travels as telemetry: one stream per type.
pub trait TelemetrySample: Copy + core::fmt::Debug + ZeroCopySend + Serialize + 'static {
    /// The stream's name: the last part of the service name and the MCAP topic.
    const STREAM: &'static str;
    /// The MCAP schema name.
    const SCHEMA_NAME: &'static str;
    /// The sample as a ROS 2 message definition (the MCAP schema, encoding `ros2msg`): the
    /// struct's fields in order, which is how CDR lays them out.
    const MSG_SCHEMA: &'static str;
    /// The step counter.
    fn seq(&self) -> u64;
    /// Simulated time (s).
    fn t(&self) -> f64;
}

impl TelemetrySample for PlantSample {
    const STREAM: &'static str = "plant";
    const SCHEMA_NAME: &'static str = "ifoc_msgs/msg/PlantSample";
    const MSG_SCHEMA: &'static str = "\
# What the plant emulator did in one step. SI units.
uint64 seq      # step counter
float64 t       # simulated time (s)
float64 x1      # q-axis rotor flux (Wb)
float64 x2      # d-axis rotor flux (Wb)
float64 w       # rotor speed (rad/s)
float64 t_m     # load torque (N m)
float64 t_e     # electrical torque (N m)
float64 u1      # slip frequency applied (rad/s)
float64 u2      # d-axis current applied (A)
float64 u3      # q-axis current applied (A)
uint64 overruns # missed deadlines so far
uint8 state     # 0 init, 1 ready, 2 running, 3 fault, 4 safe stop
uint8 fault     # 0 none, 1 command timeout, 2 feedback timeout, 3 E2E, 4 overrun, 5 stopped by rig
";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn t(&self) -> f64 {
        self.t
    }
}

impl TelemetrySample for ControllerSample {
    const STREAM: &'static str = "controller";
    const SCHEMA_NAME: &'static str = "ifoc_msgs/msg/ControllerSample";
    const MSG_SCHEMA: &'static str = "\
# What the controller did in one step. SI units.
uint64 seq      # step counter
float64 t       # simulated time (s)
float64 w_meas  # measured speed (rad/s)
float64 w_ref   # speed reference (rad/s)
float64 integral # PI integral state (rad)
float64 u1      # slip frequency sent (rad/s)
float64 u2      # d-axis current sent (A)
float64 u3      # q-axis current sent (A)
float64 c1_hat  # estimate of c1 (1/s)
uint64 overruns # missed deadlines so far
uint8 state     # 0 init, 1 ready, 2 running, 3 fault, 4 safe stop
uint8 fault     # 0 none, 1 command timeout, 2 feedback timeout, 3 E2E, 4 overrun, 5 stopped by rig
";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn t(&self) -> f64 {
        self.t
    }
}

/// What a publisher does when the recorder's queue is full.
///
/// The service never overwrites (safe overflow is off), so a full queue means the recorder has
/// fallen a whole queue ([`TelemetryConfig::buffer_size`] samples, 0.4 s at 10 kHz by default)
/// behind. Then a sample is either waited for or dropped; a drop is always counted
/// ([`TelemetryPublisher::discarded`]) and shows as a `seq` gap at the recorder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backpressure {
    /// Never wait: a sample that finds the queue full is dropped. For real-time loops that must
    /// keep their period whatever the recorder does.
    Drop,
    /// Wait for room up to this long, then drop the sample. After a drop the publisher counts the
    /// recorder as stuck and drops at once, without waiting, until a sample finds room again: a
    /// recorder that dies or hangs costs one wait, not one per step. A live recorder that drains
    /// slower than the publisher fills makes the publisher wait for it instead (lossless), each
    /// wait lasting until its next poll. For runs not tied to wall time, a long bound (seconds).
    WaitUpTo(Duration),
}

impl Default for Backpressure {
    /// `WaitUpTo(10 ms)`: lossless while the recorder, once its queue is full, polls at least
    /// every 10 ms (it polls every 5 ms by default); a stall of at most 10 ms when it dies.
    fn default() -> Self {
        Backpressure::WaitUpTo(Duration::from_millis(10))
    }
}

/// Where a run's telemetry lives and how its services are set up. Publishers and the recorder
/// of one run must use equal configurations.
#[derive(Debug, Clone)]
pub struct TelemetryConfig {
    run_dir: PathBuf,
    run_id: String,
    /// Samples the recorder's queue holds per stream (`subscriber_max_buffer_size`).
    pub buffer_size: usize,
    /// What a publisher does when that queue is full.
    pub backpressure: Backpressure,
}

/// Default [`TelemetryConfig::buffer_size`].
pub const DEFAULT_BUFFER_SIZE: usize = 4096;

impl TelemetryConfig {
    /// A configuration for run `run_id` whose iceoryx2 state lives under `run_dir`, with the
    /// default queue size and backpressure.
    pub fn new(run_dir: impl Into<PathBuf>, run_id: &str) -> Self {
        TelemetryConfig {
            run_dir: run_dir.into(),
            run_id: run_id.to_owned(),
            buffer_size: DEFAULT_BUFFER_SIZE,
            backpressure: Backpressure::default(),
        }
    }

    /// The run folder.
    pub fn run_dir(&self) -> &StdPath {
        &self.run_dir
    }

    /// The run id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The service name of a stream: `ifoc/<run_id>/<stream>`.
    pub fn service_name(&self, stream: &str) -> String {
        format!("ifoc/{}/{stream}", self.run_id)
    }

    /// The folder iceoryx2 keeps its management files in: `<run_dir>/iceoryx2`.
    pub fn iceoryx_root(&self) -> PathBuf {
        iceoryx_root(&self.run_dir)
    }

    /// The prefix of every file iceoryx2 makes for this run, in [`Self::iceoryx_root`] and in
    /// `/dev/shm`: `ifoc_<16 hex digits>_`, a hash of the run folder's canonical path, so that
    /// [`cleanup`] finds the segments from the folder alone. Creates the run folder.
    pub fn prefix(&self) -> io::Result<String> {
        std::fs::create_dir_all(&self.run_dir)?;
        prefix_of(&self.run_dir)
    }

    fn iceoryx_config(&self) -> Result<Config, OpenError> {
        let prefix = self.prefix().map_err(OpenError::RunDir)?;
        let root = self.iceoryx_root();
        std::fs::create_dir_all(&root).map_err(OpenError::RunDir)?;
        let root = std::fs::canonicalize(&root).map_err(OpenError::RunDir)?;
        let mut root = root.to_string_lossy().into_owned();
        root.push('/');
        let mut cfg = Config::default();
        cfg.global
            .set_root_path(&Path::new(root.as_bytes()).map_err(|_| OpenError::Name(root.clone()))?);
        cfg.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|_| OpenError::Name(prefix.clone()))?;
        Ok(cfg)
    }

    fn node<S: Service>(&self, name: &str) -> Result<Node<S>, OpenError> {
        let cfg = self.iceoryx_config()?;
        let node_name = NodeName::new(name).map_err(|_| OpenError::Name(name.into()))?;
        NodeBuilder::new()
            .config(&cfg)
            .name(&node_name)
            // The rig handles SIGINT and SIGTERM itself.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(OpenError::Node)
    }

    fn service<S: Service, T: TelemetrySample>(
        &self,
        node: &Node<S>,
    ) -> Result<PubSubFactory<S, T, ()>, OpenError> {
        let name = self.service_name(T::STREAM);
        let service_name = ServiceName::new(&name).map_err(|_| OpenError::Name(name.clone()))?;
        node.service_builder(&service_name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(self.buffer_size)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(4)
            .open_or_create()
            .map_err(OpenError::Service)
    }
}

fn iceoryx_root(run_dir: &StdPath) -> PathBuf {
    run_dir.join("iceoryx2")
}

fn prefix_of(run_dir: &StdPath) -> io::Result<String> {
    let canonical = std::fs::canonicalize(run_dir)?;
    // FNV-1a, 64 bit: stable across processes and builds.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in canonical.as_os_str().as_encoded_bytes() {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    Ok(format!("ifoc_{h:016x}_"))
}

/// Why a publisher or a recorder could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The run folder or the iceoryx2 folder in it could not be made.
    #[error("cannot prepare the run folder: {0}")]
    RunDir(#[source] io::Error),
    /// A path, prefix, node or service name is not valid for iceoryx2 (too long, bad characters).
    #[error("not a valid iceoryx2 name or path: {0:?}")]
    Name(String),
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node: {0:?}")]
    Node(NodeCreationFailure),
    /// The publish–subscribe service could not be opened or created (for instance, it exists
    /// with other settings).
    #[error("cannot open the telemetry service: {0:?}")]
    Service(PublishSubscribeOpenOrCreateError),
    /// The publisher could not be created (for instance, the stream has a publisher already).
    #[error("cannot create the telemetry publisher: {0:?}")]
    Publisher(PublisherCreateError),
    /// A subscriber could not be created.
    #[error("cannot create the telemetry subscriber: {0:?}")]
    Subscriber(SubscriberCreateError),
    /// The MCAP file could not be created.
    #[error("cannot create the MCAP file: {0}")]
    Mcap(#[source] mcap::McapError),
}

/// Why a sample could not be published.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// No shared-memory slot could be loaned for the sample.
    #[error("cannot loan a telemetry sample: {0:?}")]
    Loan(LoanError),
    /// The sample could not be handed over.
    #[error("cannot send a telemetry sample: {0:?}")]
    Send(SendError),
}

/// Publishes one stream of samples of a run (plant or controller).
///
/// A publish copies the sample once, into shared memory, and allocates nothing on the heap
/// (checked by `tests/no_alloc`). That is why the workspace pins iceoryx2 0.9.3: from
/// 0.10.0 on, every loan allocates, and the send frees, a 48-byte reference-counted block
/// (`ChunkMutSharedState`, built in `SampleMutUninit::new`), whichever loan or send method is
/// used.
///
/// # Lossless while the recorder keeps up, never blocked for long when it does not
///
/// The service does not overwrite old samples (`enable_safe_overflow(false)`) and the recorder's
/// queue holds [`TelemetryConfig::buffer_size`] samples, so nothing is lost while the recorder
/// drains faster on average than the publisher fills, hiccups included up to a whole queue.
/// iceoryx2's `RetryUntilDelivered` would make a full queue block the publisher until room
/// appears: forever if the recorder hangs, or dies without its connection being closed (a killed
/// process). So the publisher installs a backpressure handler instead. It retries only within
/// the [`Backpressure`] bound, then discards the sample for that recorder and counts it in
/// [`Self::discarded`]; the recorder sees the gap in `seq` as well. After such a drop further
/// samples are dropped at once until one finds room, so a dead recorder costs one bounded wait,
/// and a live but slower one paces the publisher without loss.
///
/// Ports of iceoryx2's `ipc` service stay in the thread that opened them.
#[derive(Debug)]
pub struct TelemetryPublisher<T: TelemetrySample> {
    // Field order is drop order: the port, then its service, then the node.
    publisher: Publisher<ipc::Service, T, ()>,
    service: PubSubFactory<ipc::Service, T, ()>,
    _node: Node<ipc::Service>,
    discarded: Arc<AtomicU64>,
    stuck: Arc<AtomicBool>,
    max_wait: Duration,
    published: u64,
    not_delivered: u64,
}

/// The plant's publisher.
pub type PlantPublisher = TelemetryPublisher<PlantSample>;
/// The controller's publisher.
pub type ControllerPublisher = TelemetryPublisher<ControllerSample>;

impl<T: TelemetrySample> TelemetryPublisher<T> {
    /// Opens (creates, or opens when the recorder made it first) the run's service for `T` and
    /// the one publisher it allows.
    pub fn open(cfg: &TelemetryConfig) -> Result<Self, OpenError> {
        let node = cfg.node::<ipc::Service>(&format!("ifoc-{}", T::STREAM))?;
        let service = cfg.service(&node)?;
        let discarded = Arc::new(AtomicU64::new(0));
        let stuck = Arc::new(AtomicBool::new(false));
        let max_wait = match cfg.backpressure {
            Backpressure::Drop => Duration::ZERO,
            Backpressure::WaitUpTo(d) => d,
        };
        let (d, s) = (Arc::clone(&discarded), Arc::clone(&stuck));
        // Called only while a recorder's queue is full, once per retry.
        let handler = move |info: &BackpressureInfo| {
            if info.elapsed_time < max_wait && !s.load(Ordering::Relaxed) {
                BackpressureAction::Retry
            } else {
                s.store(true, Ordering::Relaxed);
                d.fetch_add(1, Ordering::Relaxed);
                BackpressureAction::DiscardData
            }
        };
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .set_backpressure_handler(handler)
            .create()
            .map_err(OpenError::Publisher)?;
        Ok(TelemetryPublisher {
            publisher,
            service,
            _node: node,
            discarded,
            stuck,
            max_wait,
            published: 0,
            not_delivered: 0,
        })
    }

    /// Publishes one sample: loans a shared-memory slot, writes the sample into it and hands it
    /// to every connected recorder; waits only as [`Backpressure`] allows. No allocation of its
    /// own (see the type's documentation for the one iceoryx2 makes).
    pub fn publish(&mut self, sample: &T) -> Result<(), PublishError> {
        let mut waiting_since: Option<Instant> = None;
        loop {
            let discarded_before = self.discarded.load(Ordering::Relaxed);
            let slot = self.publisher.loan_uninit().map_err(PublishError::Loan)?;
            let recipients = slot
                .write_payload(*sample)
                .send()
                .map_err(PublishError::Send)?;
            let dropped = self.discarded.load(Ordering::Relaxed) != discarded_before;
            if recipients == 0 && !dropped && self.subscribers() > 0 {
                // A recorder exists but has not attached to the connection yet (it does on its
                // next poll) and its queue is full: iceoryx2 then drops without asking the
                // handler. Wait for it within the same bound, then drop and count.
                let since = *waiting_since.get_or_insert_with(Instant::now);
                if !self.stuck.load(Ordering::Relaxed) && since.elapsed() < self.max_wait {
                    std::thread::sleep(Duration::from_micros(50));
                    continue;
                }
                self.stuck.store(true, Ordering::Relaxed);
                self.discarded.fetch_add(1, Ordering::Relaxed);
            } else if !dropped {
                // Delivered without a drop: the recorder has room again.
                self.stuck.store(false, Ordering::Relaxed);
            }
            self.published += 1;
            if recipients == 0 {
                self.not_delivered += 1;
            }
            return Ok(());
        }
    }

    /// Samples passed to [`Self::publish`] so far.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// Samples dropped for a recorder whose queue stayed full (counted once per recorder).
    pub fn discarded(&self) -> u64 {
        self.discarded.load(Ordering::Relaxed)
    }

    /// Samples that reached no recorder at all: none was connected, or every one was full.
    /// With one recorder this is the publisher's view of what that recorder lost.
    pub fn not_delivered(&self) -> u64 {
        self.not_delivered
    }

    /// Recorders (subscribers) currently attached to the stream.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Waits until at least `n` recorders are attached, polling every millisecond; false when
    /// `timeout` passed first. Samples published before a recorder attaches never reach it.
    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        let start = Instant::now();
        loop {
            if self.subscribers() >= n {
                return true;
            }
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// How the recorder builds trace rows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceOptions {
    /// One row per this many plant steps: rows at the plant samples with `seq % decimation == 0`
    /// (0 counts as 1).
    pub decimation: u64,
    /// The drive's flux current u2⁰ (A), for `r = u3 / u2⁰`.
    pub u2_0: f64,
    /// The motor's true c1 (1/s), for `kappa = ĉ1 / c1`.
    pub c1: f64,
}

/// What the recorder writes besides counting.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// Writes every sample to this MCAP file: one channel per stream, topics `/plant` and
    /// `/controller`, each message the sample in CDR under its `ros2msg` schema
    /// ([`TelemetrySample::MSG_SCHEMA`]), the format ROS 2 records in, which Foxglove and
    /// PlotJuggler read without ROS: 94 bytes of message a sample, and a file about half
    /// the size of the same samples in JSON.
    pub mcap: Option<PathBuf>,
    /// Builds trace rows from the plant samples and the controller's latest values.
    pub trace: Option<TraceOptions>,
    /// How long [`Recorder::run_until`] sleeps when both queues are empty.
    pub poll_interval: Duration,
    /// The longest an MCAP chunk stays open: at the first poll after this much wall time the
    /// chunk is closed and everything written so far is flushed to the file, so a crash loses
    /// at most this much of the recording.
    pub mcap_flush: Duration,
}

impl Default for RecorderOptions {
    /// No MCAP, no trace, 5 ms polls: the queue holds 0.4 s of a 10 kHz stream, and each idle
    /// wake-up of the recorder is a timer interrupt the real-time loops on the same CPU feel.
    /// MCAP chunks closed and flushed every 0.5 s.
    fn default() -> Self {
        RecorderOptions {
            mcap: None,
            trace: None,
            poll_interval: Duration::from_millis(5),
            mcap_flush: Duration::from_millis(500),
        }
    }
}

/// What a recorder received and what it proved lost, per stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordCounts {
    /// Plant samples received.
    pub plant_received: u64,
    /// Plant samples missing: gaps in `seq`, and the tail a publisher reported but never
    /// delivered (see [`Recorder::expect_published`]).
    pub plant_lost: u64,
    /// Plant samples whose `seq` was not above the one before (a restarted publisher).
    pub plant_out_of_order: u64,
    /// Controller samples received.
    pub controller_received: u64,
    /// Controller samples missing, as for the plant.
    pub controller_lost: u64,
    /// Controller samples out of order, as for the plant.
    pub controller_out_of_order: u64,
}

impl RecordCounts {
    /// Nothing lost and nothing out of order on either stream.
    pub fn is_complete(&self) -> bool {
        self.plant_lost == 0
            && self.controller_lost == 0
            && self.plant_out_of_order == 0
            && self.controller_out_of_order == 0
    }
}

/// What [`Recorder::finish`] hands back.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Received and lost samples.
    pub counts: RecordCounts,
    /// Trace rows not yet taken with [`Recorder::take_trace_rows`] (empty without
    /// [`RecorderOptions::trace`]).
    pub trace: Vec<TraceRow>,
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A sample could not be received.
    #[error("cannot receive telemetry: {0:?}")]
    Receive(ReceiveError),
    /// A sample could not be encoded as CDR.
    #[error("cannot encode a telemetry sample: {0}")]
    Encode(#[source] cdr::Error),
    /// The MCAP file could not be written.
    #[error("cannot write the MCAP file: {0}")]
    Mcap(#[source] mcap::McapError),
}

/// `seq` continuity of one stream.
#[derive(Debug, Clone, Copy, Default)]
struct SeqCheck {
    next: u64,
    received: u64,
    lost: u64,
    out_of_order: u64,
}

impl SeqCheck {
    fn see(&mut self, seq: u64) {
        self.received += 1;
        if seq >= self.next {
            self.lost += seq - self.next;
            self.next = seq + 1;
        } else {
            self.out_of_order += 1;
        }
    }

    fn tail_lost(&self, published: Option<u64>) -> u64 {
        published.map_or(0, |p| p.saturating_sub(self.next))
    }
}

struct McapSink {
    writer: mcap::Writer<BufWriter<File>>,
    plant: u16,
    controller: u16,
    buf: Vec<u8>,
    flush_every: Duration,
    last_flush: Instant,
}

impl McapSink {
    fn create(
        path: &StdPath,
        run_id: &str,
        flush_every: Duration,
    ) -> Result<Self, mcap::McapError> {
        let file = BufWriter::new(File::create(path)?);
        let mut writer = mcap::WriteOptions::new().profile("").create(file)?;
        let meta = BTreeMap::from([("run_id".to_string(), run_id.to_string())]);
        let mut channel = |name: &str, schema: &str, topic: &str| {
            let id = writer.add_schema(name, "ros2msg", schema.as_bytes())?;
            writer.add_channel(id, topic, "cdr", &meta)
        };
        let plant = channel(PlantSample::SCHEMA_NAME, PlantSample::MSG_SCHEMA, "/plant")?;
        let controller = channel(
            ControllerSample::SCHEMA_NAME,
            ControllerSample::MSG_SCHEMA,
            "/controller",
        )?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "ifoc_run".into(),
            metadata: meta.clone(),
        })?;
        // The header, schemas and channels reach the file at once: a recording cut at any
        // later point still starts with them.
        writer.flush()?;
        Ok(McapSink {
            writer,
            plant,
            controller,
            buf: Vec::with_capacity(512),
            flush_every,
            last_flush: Instant::now(),
        })
    }

    /// Closes the open chunk and flushes the file once [`Self::flush_every`] has passed since
    /// the last time.
    fn flush_if_due(&mut self) -> Result<(), RecordError> {
        if self.last_flush.elapsed() >= self.flush_every {
            self.writer.flush().map_err(RecordError::Mcap)?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    fn write<T: TelemetrySample>(&mut self, channel_id: u16, s: &T) -> Result<(), RecordError> {
        self.buf.clear();
        cdr::serialize_into::<_, _, _, cdr::CdrLe>(&mut self.buf, s, cdr::Infinite)
            .map_err(RecordError::Encode)?;
        let log_time = sim_time_ns(s.t());
        let header = mcap::records::MessageHeader {
            channel_id,
            // MCAP sequences are 32 bits; the full seq is in the message.
            sequence: s.seq() as u32,
            log_time,
            publish_time: log_time,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(RecordError::Mcap)
    }
}

/// What a recording holds, read as far as it goes: [`read_mcap_tolerant`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct McapContents {
    /// Messages on `/plant`.
    pub plant: u64,
    /// Messages on `/controller`.
    pub controller: u64,
    /// Whether the file stops before its end (no footer: the recorder was killed). The counts
    /// are then those of every message before the cut.
    pub cut: bool,
}

/// Reads an MCAP recording from its start as far as it can: every message of every chunk
/// before a cut, without needing the summary or the footer (what a crash of the rig leaves).
pub fn read_mcap_tolerant(bytes: &[u8]) -> McapContents {
    let mut c = McapContents::default();
    let opts = mcap::read::Options::IgnoreEndMagic.into();
    let Ok(stream) = mcap::MessageStream::new_with_options(bytes, opts) else {
        c.cut = true;
        return c;
    };
    for m in stream {
        match m {
            Ok(m) if m.channel.topic == "/plant" => c.plant += 1,
            Ok(m) if m.channel.topic == "/controller" => c.controller += 1,
            Ok(_) => {}
            Err(_) => {
                c.cut = true;
                break;
            }
        }
    }
    // A whole file ends with the magic after its footer.
    c.cut |= !bytes.ends_with(mcap::MAGIC);
    c
}

/// Simulated time (s) as MCAP nanoseconds; negative and non-finite times as 0.
fn sim_time_ns(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

/// Subscribes to both streams of a run and drains them: counts, checks `seq`, writes MCAP and
/// trace rows.
///
/// Open it before the publishers start: a sample published while no recorder is attached
/// reaches none (and then shows as lost at the start of the stream). Unlike a publisher it can be
/// opened in one thread and run in another (its ports use iceoryx2's thread-safe `ipc` variant,
/// which shares the memory layout of the plain one and costs a mutex per call).
pub struct Recorder {
    // Field order is drop order: the ports, then the services, then the node.
    plant_sub: Subscriber<Rs, PlantSample, ()>,
    controller_sub: Subscriber<Rs, ControllerSample, ()>,
    _plant_service: PubSubFactory<Rs, PlantSample, ()>,
    _controller_service: PubSubFactory<Rs, ControllerSample, ()>,
    _node: Node<Rs>,
    mcap: Option<McapSink>,
    pairer: Option<TracePairer>,
    rows: Vec<TraceRow>,
    plant: SeqCheck,
    controller: SeqCheck,
    expected: (Option<u64>, Option<u64>),
    batch: usize,
    poll_interval: Duration,
}

impl core::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Recorder")
            .field("counts", &self.counts())
            .field("mcap", &self.mcap.is_some())
            .field("trace", &self.pairer.as_ref().map(|p| p.opts))
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Opens (or creates) both services of the run, attaches a subscriber to each and creates the
    /// MCAP file if asked for.
    pub fn open(cfg: &TelemetryConfig, opts: &RecorderOptions) -> Result<Self, OpenError> {
        let node = cfg.node::<Rs>("ifoc-recorder")?;
        let plant_service = cfg.service::<Rs, PlantSample>(&node)?;
        let controller_service = cfg.service::<Rs, ControllerSample>(&node)?;
        let plant_sub = plant_service
            .subscriber_builder()
            .buffer_size(cfg.buffer_size)
            .create()
            .map_err(OpenError::Subscriber)?;
        let controller_sub = controller_service
            .subscriber_builder()
            .buffer_size(cfg.buffer_size)
            .create()
            .map_err(OpenError::Subscriber)?;
        let mcap = match &opts.mcap {
            Some(p) => {
                Some(McapSink::create(p, cfg.run_id(), opts.mcap_flush).map_err(OpenError::Mcap)?)
            }
            None => None,
        };
        Ok(Recorder {
            plant_sub,
            controller_sub,
            _plant_service: plant_service,
            _controller_service: controller_service,
            _node: node,
            mcap,
            pairer: opts.trace.map(TracePairer::new),
            rows: Vec::new(),
            plant: SeqCheck::default(),
            controller: SeqCheck::default(),
            expected: (None, None),
            batch: cfg.buffer_size.max(1),
            poll_interval: opts.poll_interval,
        })
    }

    /// Takes what is waiting on both streams (at most one queue's worth from each, so neither
    /// starves the other) and returns how many samples that was.
    pub fn poll(&mut self) -> Result<usize, RecordError> {
        let mut n = 0;
        for _ in 0..self.batch {
            let Some(s) = self.plant_sub.receive().map_err(RecordError::Receive)? else {
                break;
            };
            let p = *s.payload();
            drop(s);
            self.plant.see(p.seq);
            if let Some(m) = &mut self.mcap {
                m.write(m.plant, &p)?;
            }
            if let Some(pr) = &mut self.pairer {
                pr.push_plant(p);
            }
            n += 1;
        }
        for _ in 0..self.batch {
            let Some(s) = self
                .controller_sub
                .receive()
                .map_err(RecordError::Receive)?
            else {
                break;
            };
            let c = *s.payload();
            drop(s);
            self.controller.see(c.seq);
            if let Some(m) = &mut self.mcap {
                m.write(m.controller, &c)?;
            }
            if let Some(pr) = &mut self.pairer {
                pr.push_controller(c);
            }
            n += 1;
        }
        if let Some(pr) = &mut self.pairer {
            pr.drain(&mut self.rows, false);
        }
        if let Some(m) = &mut self.mcap {
            m.flush_if_due()?;
        }
        Ok(n)
    }

    /// Polls until `stop` is set and then until both queues are empty, sleeping
    /// [`RecorderOptions::poll_interval`] whenever there was nothing. Set `stop` after the last
    /// publish: everything published before it is recorded.
    pub fn run_until(&mut self, stop: &AtomicBool) -> Result<(), RecordError> {
        self.run_until_with(stop, std::thread::sleep)
    }

    /// As [`Recorder::run_until`], with `wait(poll_interval)` doing the waiting: a caller that
    /// knows when the real-time loops are busy can wake the recorder away from those times.
    pub fn run_until_with(
        &mut self,
        stop: &AtomicBool,
        mut wait: impl FnMut(Duration),
    ) -> Result<(), RecordError> {
        loop {
            let stopping = stop.load(Ordering::Acquire);
            let n = self.poll()?;
            if n == 0 {
                if stopping {
                    return Ok(());
                }
                wait(self.poll_interval);
            }
        }
    }

    /// Tells the recorder how many samples each publisher published in all (their
    /// [`TelemetryPublisher::published`]), so that samples lost after the last one received count
    /// as lost too.
    pub fn expect_published(&mut self, plant: u64, controller: u64) {
        self.expected = (Some(plant), Some(controller));
    }

    /// Counts so far (without the tail of [`Self::expect_published`], which [`Self::finish`]
    /// adds).
    pub fn counts(&self) -> RecordCounts {
        RecordCounts {
            plant_received: self.plant.received,
            plant_lost: self.plant.lost,
            plant_out_of_order: self.plant.out_of_order,
            controller_received: self.controller.received,
            controller_lost: self.controller.lost,
            controller_out_of_order: self.controller.out_of_order,
        }
    }

    /// The trace rows completed so far (a row waits until the controller's value for its time is
    /// known), taken out of the recorder.
    pub fn take_trace_rows(&mut self) -> Vec<TraceRow> {
        std::mem::take(&mut self.rows)
    }

    /// Drains what is left, completes the trace, finishes the MCAP file (summary and index) and
    /// returns the counts.
    pub fn finish(mut self) -> Result<Recording, RecordError> {
        while self.poll()? > 0 {}
        if let Some(pr) = &mut self.pairer {
            pr.drain(&mut self.rows, true);
        }
        if let Some(m) = &mut self.mcap {
            m.writer.finish().map_err(RecordError::Mcap)?;
        }
        let mut counts = self.counts();
        counts.plant_lost += self.plant.tail_lost(self.expected.0);
        counts.controller_lost += self.controller.tail_lost(self.expected.1);
        Ok(Recording {
            counts,
            trace: std::mem::take(&mut self.rows),
        })
    }
}

/// The recorder's iceoryx2 service variant: `ipc` with thread-safe ports, so a [`Recorder`] is
/// `Send`.
type Rs = ipc_threadsafe::Service;

/// A cap on samples held back while pairing: a stream that stops makes the other's samples go
/// out with what is known instead of piling up.
const MAX_PENDING: usize = 1 << 16;

/// Pairs each (decimated) plant sample with the latest controller sample at or before its time.
#[derive(Debug)]
struct TracePairer {
    opts: TraceOptions,
    plant: VecDeque<PlantSample>,
    controller: VecDeque<ControllerSample>,
    current: Option<ControllerSample>,
}

impl TracePairer {
    fn new(opts: TraceOptions) -> Self {
        TracePairer {
            opts,
            plant: VecDeque::new(),
            controller: VecDeque::new(),
            current: None,
        }
    }

    fn push_plant(&mut self, p: PlantSample) {
        if p.seq.is_multiple_of(self.opts.decimation.max(1)) {
            self.plant.push_back(p);
        }
    }

    fn push_controller(&mut self, c: ControllerSample) {
        self.controller.push_back(c);
    }

    /// Moves out every row whose controller value is known: one controller sample later than
    /// the row has arrived, or `all` (the streams have ended).
    fn drain(&mut self, out: &mut Vec<TraceRow>, all: bool) {
        while let Some(p) = self.plant.front().copied() {
            while self.controller.front().is_some_and(|c| c.t <= p.t) {
                self.current = self.controller.pop_front();
            }
            if self.controller.is_empty() && !all && self.plant.len() <= MAX_PENDING {
                break;
            }
            out.push(trace_row(&p, self.current.as_ref(), &self.opts));
            self.plant.pop_front();
        }
        while self.controller.len() > MAX_PENDING {
            self.current = self.controller.pop_front();
        }
    }
}

/// One trace row from a plant sample and the controller's latest sample at or before it
/// (`None`: the controller had not run yet, and its columns are 0).
fn trace_row(p: &PlantSample, c: Option<&ControllerSample>, opts: &TraceOptions) -> TraceRow {
    let c = c.copied().unwrap_or_default();
    TraceRow {
        t: p.t,
        x1: p.x1,
        x2: p.x2,
        w: p.w,
        w_ref: c.w_ref,
        speed_error: c.w_ref - c.w_meas,
        integral: c.integral,
        u1: p.u1,
        u2: p.u2,
        u3: p.u3,
        t_m: p.t_m,
        t_e: p.t_e,
        kappa: c.c1_hat / opts.c1,
        r: p.u3 / opts.u2_0,
    }
}

/// The trace rows of a run from its samples (each stream in `seq` order, as recorded): a row for
/// each plant sample with `seq % decimation == 0`, with the values of the latest controller
/// sample at or before its time (0 before the first one).
pub fn to_trace_rows(
    plant: &[PlantSample],
    controller: &[ControllerSample],
    opts: TraceOptions,
) -> Vec<TraceRow> {
    let mut pairer = TracePairer::new(opts);
    let mut rows = Vec::new();
    for c in controller {
        pairer.push_controller(*c);
    }
    for p in plant {
        pairer.push_plant(*p);
        pairer.drain(&mut rows, false);
    }
    pairer.drain(&mut rows, true);
    rows
}

/// What [`cleanup`] removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CleanupReport {
    /// Files removed under `<run_dir>/iceoryx2`.
    pub files: usize,
    /// Shared-memory segments removed from `/dev/shm`.
    pub shm_segments: usize,
}

/// Removes everything iceoryx2 left for the run in `run_dir`: the folder `<run_dir>/iceoryx2`
/// (node and service management files) and the segments `/dev/shm/<prefix>*` (sample memory,
/// connections, service state; see [`TelemetryConfig::prefix`]). A run whose ports and nodes
/// were all dropped leaves the empty folders `services/` and `nodes/` and one 16-byte segment
/// (`…_node.<iceoryx2 version>.global_mgmt`, `0_9_3` as pinned); a killed process also leaves its node and service files and
/// the segments of its ports.
/// Call it once no publisher or recorder of the run is open. A missing `run_dir` is nothing to do.
pub fn cleanup(run_dir: &StdPath) -> io::Result<CleanupReport> {
    let mut report = CleanupReport::default();
    if !run_dir.exists() {
        return Ok(report);
    }
    let prefix = prefix_of(run_dir)?;
    match std::fs::read_dir("/dev/shm") {
        Ok(entries) => {
            for e in entries {
                let e = e?;
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    std::fs::remove_file(e.path())?;
                    report.shm_segments += 1;
                }
            }
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    let root = iceoryx_root(run_dir);
    if root.exists() {
        report.files = count_files(&root)?;
        std::fs::remove_dir_all(&root)?;
    }
    Ok(report)
}

/// Where `rig run` keeps the iceoryx2 state of its runs: `/dev/shm/ifoc-rig-<uid>/`, one
/// folder per run named after the rig's process ([`RunOwner::folder_name`]). On `/dev/shm`, not
/// `/tmp`: the folders belong to the machine whose shared memory holds the segments (a VM that
/// shares the host's `/tmp` has a `/dev/shm` of its own), and vanish with it at a reboot.
pub fn runs_root() -> PathBuf {
    PathBuf::from(format!("/dev/shm/ifoc-rig-{}", nix::unistd::getuid()))
}

/// The process that owns a run's folder: its pid and its start time, which tells it from a
/// later process that got the same pid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunOwner {
    /// Process id.
    pub pid: u32,
    /// Start time in clock ticks after boot (field 22 of `/proc/<pid>/stat`).
    pub start_ticks: u64,
}

/// A process as `/proc/<pid>/stat` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcStat {
    /// The state letter (`R`, `S`, `Z`, …).
    pub state: char,
    /// Start time in clock ticks after boot.
    pub start_ticks: u64,
}

/// Parses the state and the start time out of a `/proc/<pid>/stat` line. The command name (in
/// parentheses) may hold spaces and parentheses itself: the fields are counted after the last
/// `)`.
pub fn parse_proc_stat(stat: &str) -> Option<ProcStat> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    // Field 3 is the state; the start time is field 22.
    let state = fields.next()?.chars().next()?;
    let start_ticks = fields.nth(18)?.parse().ok()?;
    Some(ProcStat { state, start_ticks })
}

/// `/proc/<pid>/stat` of a running process, `None` if there is none.
pub fn proc_stat(pid: u32) -> Option<ProcStat> {
    parse_proc_stat(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

impl RunOwner {
    /// This process.
    pub fn current() -> io::Result<Self> {
        let pid = std::process::id();
        let st = proc_stat(pid).ok_or_else(|| {
            io::Error::new(io::ErrorKind::NotFound, "cannot read /proc/self/stat")
        })?;
        Ok(RunOwner {
            pid,
            start_ticks: st.start_ticks,
        })
    }

    /// The name of the owner's run folder in [`runs_root`]: `run-<pid>-<start ticks>`.
    pub fn folder_name(&self) -> String {
        format!("run-{}-{}", self.pid, self.start_ticks)
    }

    /// The owner a run folder's name stands for; `None` for a name [`Self::folder_name`] did
    /// not make (that folder is not a run's, and is left alone).
    pub fn parse(name: &str) -> Option<Self> {
        let (pid, start) = name.strip_prefix("run-")?.split_once('-')?;
        let owner = RunOwner {
            pid: pid.parse().ok()?,
            start_ticks: start.parse().ok()?,
        };
        (owner.folder_name() == name).then_some(owner)
    }

    /// Whether the owner is gone, given what `/proc/<pid>/stat` shows now: no such process, a
    /// process that started at another time (the pid was reused), or a zombie (dead, not yet
    /// reaped).
    pub fn is_dead(&self, now: Option<ProcStat>) -> bool {
        match now {
            None => true,
            Some(st) => st.start_ticks != self.start_ticks || matches!(st.state, 'Z' | 'X' | 'x'),
        }
    }
}

/// A dead run whose state [`cleanup_stale_runs`] removed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StaleRun {
    /// The run's folder.
    pub dir: PathBuf,
    /// The rig process that owned it.
    pub owner: RunOwner,
    /// What was removed.
    pub removed: CleanupReport,
}

/// Removes the state of every run in `root` (see [`runs_root`]) whose rig process is dead: its
/// shared-memory segments, its iceoryx2 files and its folder. Folders of live runs, and
/// anything not named like a run's folder, are left alone. A missing `root` is nothing to do.
pub fn cleanup_stale_runs(root: &StdPath) -> io::Result<Vec<StaleRun>> {
    let entries = match std::fs::read_dir(root) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut removed = Vec::new();
    for e in entries {
        let e = e?;
        let Some(owner) = e.file_name().to_str().and_then(RunOwner::parse) else {
            continue;
        };
        if !owner.is_dead(proc_stat(owner.pid)) {
            continue;
        }
        let dir = e.path();
        let report = cleanup(&dir)?;
        std::fs::remove_dir_all(&dir)?;
        removed.push(StaleRun {
            dir,
            owner,
            removed: report,
        });
    }
    Ok(removed)
}

fn count_files(dir: &StdPath) -> io::Result<usize> {
    let mut n = 0;
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        if e.file_type()?.is_dir() {
            n += count_files(&e.path())?;
        } else {
            n += 1;
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ifoc_protocol::{FaultCode, NodeState};
    use std::thread::{self, JoinHandle};

    /// The motor's c1 in these tests (1/s); the controller runs with κ = 2.
    const C1: f64 = 3.0;

    /// Removes a test run's files when dropped, so that a failing test leaves nothing behind
    /// either (declared before the ports, it is dropped after them).
    struct Leftovers(PathBuf);

    impl Drop for Leftovers {
        fn drop(&mut self) {
            let _ = cleanup(&self.0);
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// A fresh, empty folder for one test's run.
    fn run_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ifoc-telemetry-{}-{name}", std::process::id()));
        let _ = cleanup(&d);
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn plant(seq: u64, dt: f64) -> PlantSample {
        let t = seq as f64 * dt;
        PlantSample {
            seq,
            t,
            x1: 0.1 * t,
            x2: 1.0,
            w: -t,
            t_m: 2.0,
            t_e: 2.5,
            u1: 3.0,
            u2: 4.0,
            u3: 8.0,
            overruns: 0,
            state: NodeState::Running as u8,
            fault: FaultCode::None as u8,
        }
    }

    fn controller(seq: u64, dt: f64) -> ControllerSample {
        let t = seq as f64 * dt;
        ControllerSample {
            seq,
            t,
            w_meas: 1.0,
            // The reference carries the controller's own time, to check the pairing.
            w_ref: t,
            integral: 0.5,
            u1: 3.0,
            u2: 4.0,
            u3: 8.0,
            c1_hat: 2.0 * C1,
            overruns: 0,
            state: NodeState::Running as u8,
            fault: FaultCode::None as u8,
        }
    }

    /// A recorder in its own thread, subscribed once this returns and polling after
    /// `first_poll_after`; set the flag to stop it.
    fn spawn_recorder(
        cfg: &TelemetryConfig,
        opts: RecorderOptions,
        expected: Option<(u64, u64)>,
        first_poll_after: Duration,
    ) -> (JoinHandle<Recording>, Arc<AtomicBool>) {
        let stop = Arc::new(AtomicBool::new(false));
        // Opened here and moved: subscribed before this returns.
        let mut rec = Recorder::open(cfg, &opts).unwrap();
        let flag = Arc::clone(&stop);
        let h = thread::spawn(move || {
            thread::sleep(first_poll_after);
            rec.run_until(&flag).unwrap();
            if let Some((p, c)) = expected {
                rec.expect_published(p, c);
            }
            rec.finish().unwrap()
        });
        (h, stop)
    }

    /// Every message of the file, decoded from CDR, per topic in file order; checks the
    /// schemas, the encodings and that the log time is the simulated time.
    fn mcap_samples(path: &StdPath) -> (Vec<PlantSample>, Vec<ControllerSample>) {
        let bytes = std::fs::read(path).unwrap();
        let (mut plants, mut controllers) = (Vec::new(), Vec::new());
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            assert_eq!(m.channel.message_encoding, "cdr");
            let schema = m.channel.schema.as_ref().expect("a schema");
            assert_eq!(schema.encoding, "ros2msg");
            let t = match m.channel.topic.as_str() {
                "/plant" => {
                    assert_eq!(schema.name, PlantSample::SCHEMA_NAME);
                    let s: PlantSample = cdr::deserialize(&m.data).unwrap();
                    plants.push(s);
                    s.t
                }
                "/controller" => {
                    assert_eq!(schema.name, ControllerSample::SCHEMA_NAME);
                    let s: ControllerSample = cdr::deserialize(&m.data).unwrap();
                    controllers.push(s);
                    s.t
                }
                other => panic!("unexpected topic {other}"),
            };
            assert_eq!(m.log_time, sim_time_ns(t), "log time is the simulated time");
        }
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let stats = summary.stats.expect("statistics");
        assert_eq!(
            stats.message_count,
            (plants.len() + controllers.len()) as u64
        );
        (plants, controllers)
    }

    #[test]
    fn telemetry_fast_publisher_loses_nothing_and_mcap_reads_back() {
        const N: u64 = 50_000;
        let dir = run_dir("fast");
        let _dir_left = Leftovers(dir.clone());
        let mut cfg = TelemetryConfig::new(&dir, "fast");
        // As fast as possible: the publisher is paced by the recorder.
        cfg.backpressure = Backpressure::WaitUpTo(Duration::from_secs(10));
        let mcap_path = dir.join("telemetry.mcap");
        let opts = RecorderOptions {
            mcap: Some(mcap_path.clone()),
            ..RecorderOptions::default()
        };
        let (h, stop) = spawn_recorder(&cfg, opts, Some((N, 0)), Duration::ZERO);
        let mut publisher = PlantPublisher::open(&cfg).unwrap();
        assert!(publisher.wait_for_subscribers(1, Duration::from_secs(10)));
        for seq in 0..N {
            publisher.publish(&plant(seq, 1e-4)).unwrap();
        }
        stop.store(true, Ordering::Release);
        let rec = h.join().unwrap();
        assert_eq!(publisher.published(), N);
        assert_eq!(publisher.discarded(), 0);
        assert_eq!(publisher.not_delivered(), 0);
        assert_eq!(rec.counts.plant_received, N);
        assert_eq!(rec.counts.plant_lost, 0);
        assert!(rec.counts.is_complete(), "{:?}", rec.counts);
        let (plants, controllers) = mcap_samples(&mcap_path);
        assert_eq!(plants, (0..N).map(|k| plant(k, 1e-4)).collect::<Vec<_>>());
        assert!(controllers.is_empty());
        drop(publisher);
        cleanup(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn telemetry_paced_10khz_plant_and_1khz_controller_lose_nothing() {
        // 1 s of a 10 kHz plant and a 1 kHz controller at their real rates.
        const STEPS: u64 = 10_000;
        let dir = run_dir("paced");
        let _dir_left = Leftovers(dir.clone());
        let cfg = TelemetryConfig::new(&dir, "paced");
        let mcap_path = dir.join("telemetry.mcap");
        let opts = RecorderOptions {
            mcap: Some(mcap_path.clone()),
            trace: Some(TraceOptions {
                decimation: 10,
                u2_0: 4.0,
                c1: C1,
            }),
            ..RecorderOptions::default()
        };
        let (h, stop) = spawn_recorder(&cfg, opts, Some((STEPS, STEPS / 10)), Duration::ZERO);
        let mut p = PlantPublisher::open(&cfg).unwrap();
        let mut c = ControllerPublisher::open(&cfg).unwrap();
        assert!(p.wait_for_subscribers(1, Duration::from_secs(10)));
        assert!(c.wait_for_subscribers(1, Duration::from_secs(10)));
        let start = Instant::now();
        for k in 0..STEPS {
            let due = start + Duration::from_micros(100 * k);
            let now = Instant::now();
            if due > now {
                thread::sleep(due - now);
            }
            if k % 10 == 0 {
                c.publish(&controller(k / 10, 1e-3)).unwrap();
            }
            p.publish(&plant(k, 1e-4)).unwrap();
        }
        stop.store(true, Ordering::Release);
        let rec = h.join().unwrap();
        assert_eq!((p.discarded(), c.discarded()), (0, 0));
        assert_eq!(rec.counts.plant_received, STEPS);
        assert_eq!(rec.counts.controller_received, STEPS / 10);
        assert!(rec.counts.is_complete(), "{:?}", rec.counts);
        let (plants, controllers) = mcap_samples(&mcap_path);
        assert_eq!(
            plants,
            (0..STEPS).map(|k| plant(k, 1e-4)).collect::<Vec<_>>()
        );
        assert_eq!(
            controllers,
            (0..STEPS / 10)
                .map(|k| controller(k, 1e-3))
                .collect::<Vec<_>>()
        );
        // One row per 10 plant steps, each with the controller sample of the same instant.
        assert_eq!(rec.trace.len(), (STEPS / 10) as usize);
        for (i, row) in rec.trace.iter().enumerate() {
            assert_eq!(row.t, plant(10 * i as u64, 1e-4).t);
            assert_eq!(row.w_ref, controller(i as u64, 1e-3).t, "row {i}");
            assert_eq!(row.speed_error, row.w_ref - 1.0);
            assert_eq!((row.kappa, row.r), (2.0, 2.0));
        }
        drop((p, c));
        cleanup(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn telemetry_gaps_in_seq_count_as_lost() {
        let dir = run_dir("gaps");
        let _dir_left = Leftovers(dir.clone());
        let cfg = TelemetryConfig::new(&dir, "gaps");
        let mut rec = Recorder::open(&cfg, &RecorderOptions::default()).unwrap();
        let mut p = PlantPublisher::open(&cfg).unwrap();
        let mut c = ControllerPublisher::open(&cfg).unwrap();
        // Plant: 0..100 without 50, and the last 3 never sent. Controller: 0..10 without 0.
        for seq in (0..97).filter(|s| *s != 50) {
            p.publish(&plant(seq, 1e-4)).unwrap();
        }
        for seq in 1..10 {
            c.publish(&controller(seq, 1e-3)).unwrap();
        }
        while rec.poll().unwrap() > 0 {}
        let so_far = rec.counts();
        assert_eq!((so_far.plant_received, so_far.plant_lost), (96, 1));
        assert_eq!((so_far.controller_received, so_far.controller_lost), (9, 1));
        rec.expect_published(100, 10);
        let done = rec.finish().unwrap();
        assert_eq!(
            (done.counts.plant_received, done.counts.plant_lost),
            (96, 4)
        );
        assert_eq!(done.counts.controller_lost, 1);
        assert!(!done.counts.is_complete());
        drop((p, c));
        cleanup(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn telemetry_full_queue_drops_counted_and_does_not_block() {
        // A recorder that stops polling: the publisher goes on and counts every sample that
        // found the queue full; the recorder then proves the same number lost. Whether the
        // recorder attached to the connection before (`attached`, by one poll) or never polled.
        let dir = run_dir("full");
        let _dir_left = Leftovers(dir.clone());
        let mut cfg = TelemetryConfig::new(&dir, "full");
        cfg.buffer_size = 64;
        for backpressure in [
            Backpressure::Drop,
            Backpressure::WaitUpTo(Duration::from_millis(5)),
        ] {
            for attached in [true, false] {
                let case = format!("{backpressure:?}, attached: {attached}");
                cfg.backpressure = backpressure;
                let mut rec = Recorder::open(&cfg, &RecorderOptions::default()).unwrap();
                let mut p = PlantPublisher::open(&cfg).unwrap();
                if attached {
                    assert_eq!(rec.poll().unwrap(), 0);
                }
                for seq in 0..164 {
                    p.publish(&plant(seq, 1e-4)).unwrap();
                }
                assert_eq!(p.discarded(), 100, "{case}");
                assert_eq!(p.not_delivered(), 100, "{case}");
                // Room again: delivered.
                while rec.poll().unwrap() > 0 {}
                p.publish(&plant(164, 1e-4)).unwrap();
                assert_eq!(p.discarded(), 100, "{case}");
                rec.expect_published(p.published(), 0);
                let done = rec.finish().unwrap();
                assert_eq!(done.counts.plant_received, 65, "{case}");
                assert_eq!(done.counts.plant_lost, 100, "{case}");
            }
        }
        cleanup(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn telemetry_late_recorder_is_waited_for() {
        // The recorder exists but polls for the first time 100 ms later, after the publisher
        // has filled its queue three times over: the publisher waits (within its bound).
        let dir = run_dir("late");
        let _dir_left = Leftovers(dir.clone());
        let mut cfg = TelemetryConfig::new(&dir, "late");
        cfg.buffer_size = 64;
        cfg.backpressure = Backpressure::WaitUpTo(Duration::from_secs(10));
        let (h, stop) = spawn_recorder(
            &cfg,
            RecorderOptions::default(),
            Some((192, 0)),
            Duration::from_millis(100),
        );
        let mut p = PlantPublisher::open(&cfg).unwrap();
        for seq in 0..192 {
            p.publish(&plant(seq, 1e-4)).unwrap();
        }
        stop.store(true, Ordering::Release);
        let rec = h.join().unwrap();
        assert_eq!((p.discarded(), p.not_delivered()), (0, 0));
        assert_eq!(rec.counts.plant_received, 192);
        assert!(rec.counts.is_complete(), "{:?}", rec.counts);
        drop(p);
        cleanup(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn telemetry_runs_with_different_ids_are_apart() {
        // Same folder, different run ids: each recorder gets its own run's samples only.
        let dir = run_dir("apart");
        let _dir_left = Leftovers(dir.clone());
        let (a, b) = (
            TelemetryConfig::new(&dir, "run-a"),
            TelemetryConfig::new(&dir, "run-b"),
        );
        let mut rec_a = Recorder::open(&a, &RecorderOptions::default()).unwrap();
        let mut rec_b = Recorder::open(&b, &RecorderOptions::default()).unwrap();
        let mut pa = PlantPublisher::open(&a).unwrap();
        let mut pb = PlantPublisher::open(&b).unwrap();
        assert_eq!((pa.subscribers(), pb.subscribers()), (1, 1));
        for seq in 0..100 {
            pa.publish(&plant(seq, 1e-4)).unwrap();
        }
        for seq in 0..250 {
            pb.publish(&plant(seq, 1e-4)).unwrap();
        }
        while rec_a.poll().unwrap() + rec_b.poll().unwrap() > 0 {}
        assert_eq!(rec_a.counts().plant_received, 100);
        assert_eq!(rec_b.counts().plant_received, 250);
        assert!(rec_a.counts().is_complete() && rec_b.counts().is_complete());
        // Another run folder with the same run id is apart too.
        let other = run_dir("apart-other");
        let _other_left = Leftovers(other.clone());
        let c = TelemetryConfig::new(&other, "run-a");
        let mut pc = PlantPublisher::open(&c).unwrap();
        assert_eq!(pc.subscribers(), 0);
        pc.publish(&plant(0, 1e-4)).unwrap();
        assert_eq!(pc.not_delivered(), 1);
        assert_eq!(rec_a.poll().unwrap(), 0);
        drop((pa, pb, pc, rec_a, rec_b));
        for d in [dir, other] {
            cleanup(&d).unwrap();
            std::fs::remove_dir_all(&d).unwrap();
        }
    }

    fn shm_segments(prefix: &str) -> usize {
        std::fs::read_dir("/dev/shm")
            .map(|rd| {
                rd.filter(|e| {
                    e.as_ref()
                        .is_ok_and(|e| e.file_name().to_string_lossy().starts_with(prefix))
                })
                .count()
            })
            .unwrap_or(0)
    }

    #[test]
    fn telemetry_cleanup_removes_the_runs_files() {
        // Twice: after ports and nodes were dropped, and as if the process had been killed
        // (nothing released).
        for killed in [false, true] {
            let dir = run_dir(&format!("cleanup-{killed}"));
            let _dir_left = Leftovers(dir.clone());
            let cfg = TelemetryConfig::new(&dir, "cleanup");
            let prefix = cfg.prefix().unwrap();
            let rec = Recorder::open(&cfg, &RecorderOptions::default()).unwrap();
            let mut p = PlantPublisher::open(&cfg).unwrap();
            p.publish(&plant(0, 1e-4)).unwrap();
            assert!(shm_segments(&prefix) > 0, "segments live in /dev/shm");
            assert!(count_files(&cfg.iceoryx_root()).unwrap() > 0);
            if killed {
                std::mem::forget(p);
                std::mem::forget(rec);
            } else {
                drop((p, rec));
            }
            let removed = cleanup(&dir).unwrap();
            if killed {
                assert!(removed.shm_segments > 0 && removed.files > 0, "{removed:?}");
            }
            assert_eq!(shm_segments(&prefix), 0, "killed: {killed}");
            assert!(!cfg.iceoryx_root().exists());
            // Nothing else was touched, and a second cleanup finds nothing.
            assert!(dir.exists());
            assert_eq!(cleanup(&dir).unwrap(), CleanupReport::default());
            std::fs::remove_dir_all(&dir).unwrap();
            assert_eq!(
                cleanup(&dir).unwrap(),
                CleanupReport::default(),
                "a missing folder is nothing to do"
            );
        }
    }

    #[test]
    fn telemetry_trace_rows_pair_plant_with_latest_controller() {
        let plant: Vec<_> = (0..100).map(|k| plant(k, 1e-4)).collect();
        // The controller starts at 0.5 ms: rows before have zeros for its columns.
        let controller: Vec<_> = (0..10)
            .map(|k| ControllerSample {
                t: 5e-4 + k as f64 * 1e-3,
                ..controller(k, 1e-3)
            })
            .collect();
        let opts = TraceOptions {
            decimation: 2,
            u2_0: 4.0,
            c1: C1,
        };
        let rows = to_trace_rows(&plant, &controller, opts);
        assert_eq!(rows.len(), 50);
        for row in &rows {
            let latest = controller.iter().rev().find(|c| c.t <= row.t);
            assert_eq!(row.w_ref, latest.map_or(0.0, |c| c.w_ref), "t = {}", row.t);
            assert_eq!(row.kappa, latest.map_or(0.0, |c| c.c1_hat / C1));
            assert_eq!(row.w, -row.t);
        }
        assert!(rows.iter().any(|r| r.kappa == 0.0) && rows.iter().any(|r| r.kappa == 2.0));
    }

    fn tolerant_message_count(bytes: &[u8]) -> usize {
        let c = read_mcap_tolerant(bytes);
        (c.plant + c.controller) as usize
    }

    #[test]
    fn a_recording_cut_short_keeps_every_chunk_closed_before_the_cut() {
        let dir = run_dir("cut");
        let _dir_left = Leftovers(dir.clone());
        let cfg = TelemetryConfig::new(&dir, "cut");
        let mcap_path = dir.join("telemetry.mcap");
        let opts = RecorderOptions {
            mcap: Some(mcap_path.clone()),
            // Every poll closes its chunk.
            mcap_flush: Duration::ZERO,
            ..RecorderOptions::default()
        };
        let mut rec = Recorder::open(&cfg, &opts).unwrap();
        let mut p = PlantPublisher::open(&cfg).unwrap();
        let mut seq = 0;
        let mut sizes = Vec::new();
        for _ in 0..3 {
            for _ in 0..100 {
                p.publish(&plant(seq, 1e-4)).unwrap();
                seq += 1;
            }
            while rec.poll().unwrap() > 0 {}
            sizes.push(std::fs::metadata(&mcap_path).unwrap().len() as usize);
        }
        // The rig killed here: no summary, no footer. Everything polled is in closed chunks.
        let cut = std::fs::read(&mcap_path).unwrap();
        assert!(
            !matches!(mcap::Summary::read(&cut), Ok(Some(_))),
            "no summary yet"
        );
        assert_eq!(tolerant_message_count(&cut), 300);
        // A cut in the middle of the last chunk loses at most that chunk (the reader streams a
        // chunk's messages, so it yields the whole ones before the cut).
        let half = tolerant_message_count(&cut[..(sizes[1] + sizes[2]) / 2]);
        assert!((200..300).contains(&half), "{half} messages");
        assert_eq!(tolerant_message_count(&cut[..sizes[0]]), 100);
        // Without the periodic flush nothing would be on disk yet: the flush is what makes it.
        let lazy_path = dir.join("lazy.mcap");
        let lazy = RecorderOptions {
            mcap: Some(lazy_path.clone()),
            mcap_flush: Duration::from_secs(3600),
            ..RecorderOptions::default()
        };
        let lazy_cfg = TelemetryConfig::new(&dir, "cut-lazy");
        let mut lazy_rec = Recorder::open(&lazy_cfg, &lazy).unwrap();
        let mut lp = PlantPublisher::open(&lazy_cfg).unwrap();
        for k in 0..100 {
            lp.publish(&plant(k, 1e-4)).unwrap();
        }
        while lazy_rec.poll().unwrap() > 0 {}
        assert_eq!(
            tolerant_message_count(&std::fs::read(&lazy_path).unwrap()),
            0
        );
        // Finished, the file has its summary and every message.
        let done = lazy_rec.finish().unwrap();
        assert_eq!(done.counts.plant_received, 100);
        assert_eq!(mcap_samples(&lazy_path).0.len(), 100);
        let whole = read_mcap_tolerant(&std::fs::read(&lazy_path).unwrap());
        assert_eq!((whole.plant, whole.cut), (100, false));
        assert!(read_mcap_tolerant(&cut).cut);
        drop((p, lp, rec));
        cleanup(&dir).unwrap();
    }

    #[test]
    fn proc_stat_fields_are_counted_after_the_command_name() {
        let line =
            "4242 (a (b) c) S 1 4242 4242 0 -1 4194560 100 0 0 0 1 2 0 0 20 0 1 0 987654 1000 100";
        assert_eq!(
            parse_proc_stat(line),
            Some(ProcStat {
                state: 'S',
                start_ticks: 987_654
            })
        );
        assert_eq!(parse_proc_stat("4242 (short) S 1 2"), None);
        assert_eq!(parse_proc_stat("no parenthesis"), None);
        // This process, read for real.
        let me = RunOwner::current().unwrap();
        assert_eq!(me.pid, std::process::id());
        assert!(!me.is_dead(proc_stat(me.pid)));
    }

    #[test]
    fn run_folder_names_stand_for_their_owner_and_nothing_else() {
        let o = RunOwner {
            pid: 31337,
            start_ticks: 12_345_678,
        };
        assert_eq!(o.folder_name(), "run-31337-12345678");
        assert_eq!(RunOwner::parse(&o.folder_name()), Some(o));
        for other in [
            "run-31337",
            "run-x-1",
            "run-1-2-3",
            "run-01-2",
            "iceoryx2",
            "run--1",
            "ifoc_0123456789abcdef_x",
        ] {
            assert_eq!(RunOwner::parse(other), None, "{other}");
        }
        let alive = |state| {
            Some(ProcStat {
                state,
                start_ticks: 12_345_678,
            })
        };
        assert!(!o.is_dead(alive('S')));
        assert!(!o.is_dead(alive('R')));
        assert!(o.is_dead(alive('Z')), "a zombie is dead");
        assert!(o.is_dead(None), "no such process");
        assert!(
            o.is_dead(Some(ProcStat {
                state: 'S',
                start_ticks: 99
            })),
            "the pid was reused by a later process"
        );
    }

    #[test]
    fn stale_runs_are_removed_and_live_ones_left_alone() {
        let root = run_dir("stale-root");
        let _root_left = Leftovers(root.clone());
        let me = RunOwner::current().unwrap();
        // A dead run: this pid at another start time, its ports never released (as if killed).
        let dead = RunOwner {
            pid: me.pid,
            start_ticks: me.start_ticks + 1,
        };
        let dead_dir = root.join(dead.folder_name());
        let cfg = TelemetryConfig::new(&dead_dir, "stale");
        let prefix = cfg.prefix().unwrap();
        let rec = Recorder::open(&cfg, &RecorderOptions::default()).unwrap();
        let mut p = PlantPublisher::open(&cfg).unwrap();
        p.publish(&plant(0, 1e-4)).unwrap();
        std::mem::forget(p);
        std::mem::forget(rec);
        assert!(shm_segments(&prefix) > 0);
        // A live run (this process) and a folder that is no run's.
        let live_dir = root.join(me.folder_name());
        std::fs::create_dir_all(live_dir.join("iceoryx2")).unwrap();
        std::fs::create_dir_all(root.join("not-a-run")).unwrap();
        let removed = cleanup_stale_runs(&root).unwrap();
        assert_eq!(removed.len(), 1, "{removed:?}");
        assert_eq!(removed[0].owner, dead);
        assert!(removed[0].removed.shm_segments > 0, "{removed:?}");
        assert!(removed[0].removed.files > 0, "{removed:?}");
        assert_eq!(shm_segments(&prefix), 0);
        assert!(!dead_dir.exists());
        assert!(live_dir.join("iceoryx2").exists());
        assert!(root.join("not-a-run").exists());
        assert!(cleanup_stale_runs(&root).unwrap().is_empty());
        assert!(cleanup_stale_runs(&root.join("missing"))
            .unwrap()
            .is_empty());
    }
}
