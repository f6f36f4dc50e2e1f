//! The publishing side: one stream of a run, published from a node's real-time loop. A publish
//! allocates nothing and waits only as [`Backpressure`] allows.

use super::sample::{ControllerSample, PlantSample, TelemetrySample};
use super::service::{Backpressure, OpenError, TelemetryConfig};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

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
#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::telemetry::test_support::*;
    use crate::realtime::telemetry::{cleanup, Recorder, RecorderOptions};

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
}
