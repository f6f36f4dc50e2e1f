//! A run's iceoryx2 set-up: where its files live (root folder, `/dev/shm` prefix), its node and
//! its publish–subscribe services.

use super::sample::TelemetrySample;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::io;
use std::path::{Path as StdPath, PathBuf};
use std::time::Duration;

/// What a publisher does when the recorder's queue is full.
///
/// The service never overwrites (safe overflow is off), so a full queue means the recorder has
/// fallen a whole queue ([`TelemetryConfig::buffer_size`] samples, 0.4 s at 10 kHz by default)
/// behind. Then a sample is either waited for or dropped; a drop is always counted
/// ([`TelemetryPublisher::discarded`](super::TelemetryPublisher::discarded)) and shows as a `seq` gap at the recorder.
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
    /// [`cleanup`](fn@super::cleanup) finds the segments from the folder alone. Creates the run
    /// folder.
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

    pub(super) fn node<S: Service>(&self, name: &str) -> Result<Node<S>, OpenError> {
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

    pub(super) fn service<S: Service, T: TelemetrySample>(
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

pub(super) fn iceoryx_root(run_dir: &StdPath) -> PathBuf {
    run_dir.join("iceoryx2")
}

pub(super) fn prefix_of(run_dir: &StdPath) -> io::Result<String> {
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
#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::telemetry::test_support::*;
    use crate::realtime::telemetry::{cleanup, PlantPublisher, Recorder, RecorderOptions};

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
}
