//! The recording side: subscribes to both streams of a run, checks `seq`, counts what was
//! lost, and hands the samples to the MCAP file and the trace pairing.

use super::mcap::{McapSink, McapWriteError};
use super::pairing::{TraceOptions, TracePairer};
use super::sample::{ControllerSample, PlantSample};
use super::service::{OpenError, TelemetryConfig};
use crate::experiment::trace::TraceRow;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::ReceiveError;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::io;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

/// What the recorder writes besides counting.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// Writes every sample to this MCAP file: one channel per stream, topics `/plant` and
    /// `/controller`, each message the sample in CDR under its `ros2msg` schema
    /// ([`TelemetrySample::MSG_SCHEMA`](super::TelemetrySample::MSG_SCHEMA)), the format ROS 2
    /// records in, which Foxglove and PlotJuggler read without ROS: 94 bytes of message a sample,
    /// and a file about half the size of the same samples in JSON.
    pub mcap: Option<PathBuf>,
    /// Builds trace rows from the plant samples and the controller's latest values.
    pub trace: Option<TraceOptions>,
    /// How long [`Recorder::run_until`] sleeps when both queues are empty.
    pub poll_interval: Duration,
    /// The longest an MCAP chunk stays open: at the first poll after this much wall time the
    /// chunk is closed and everything written so far is flushed to the file, so a crash loses
    /// at most this much of the recording.
    pub mcap_flush: Duration,
    /// How the MCAP file's chunks are compressed (zstd by default).
    pub mcap_compression: super::mcap::McapCompression,
    /// How the MCAP file's log times are stamped (the run's time base).
    pub mcap_clock: super::mcap::McapClock,
}

impl Default for RecorderOptions {
    /// No MCAP, no trace, 5 ms polls: the queue holds 0.4 s of a 10 kHz stream, and each idle
    /// wake-up of the recorder is a timer interrupt the real-time loops on the same CPU feel.
    /// MCAP chunks closed and flushed every 0.5 s, zstd-compressed.
    fn default() -> Self {
        RecorderOptions {
            mcap: None,
            trace: None,
            poll_interval: Duration::from_millis(5),
            mcap_flush: Duration::from_millis(500),
            mcap_compression: super::mcap::McapCompression::Zstd,
            mcap_clock: super::mcap::McapClock::simulated(),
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
    /// The MCAP file could not be written.
    #[error(transparent)]
    Write(#[from] McapWriteError),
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
            Some(p) => Some(
                McapSink::create(
                    p,
                    cfg.run_id(),
                    opts.mcap_flush,
                    opts.mcap_compression,
                    opts.mcap_clock.clone(),
                )
                .map_err(OpenError::Mcap)?,
            ),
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
    /// [`TelemetryPublisher::published`](super::TelemetryPublisher::published)), so that samples
    /// lost after the last one received count as lost too.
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
            m.writer
                .finish()
                .map_err(|e| RecordError::Write(McapWriteError::Mcap(e)))?;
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

/// Why [`Recorder::spawn`] could not start a recorder.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The thread could not be started.
    #[error(transparent)]
    Thread(io::Error),
    /// The recorder could not be opened (in its thread, which has ended).
    #[error("cannot open the telemetry recorder: {0}")]
    Open(OpenError),
    /// The thread ended before it said whether the recorder opened.
    #[error("the telemetry recorder thread died")]
    Died,
}

/// A recorder running in a thread of its own, started by [`Recorder::spawn`].
#[derive(Debug)]
pub struct RecorderThread<R> {
    // `None` only when the recorder did not open, and then no `RecorderThread` is handed out.
    handle: JoinHandle<Option<R>>,
}

impl<R> RecorderThread<R> {
    /// Waits for the thread to end and returns what its body returned; `Err` with the panic's
    /// payload if it panicked.
    pub fn join(self) -> std::thread::Result<R> {
        self.handle
            .join()
            .map(|r| r.expect("a recorder thread is handed out only once its recorder opened"))
    }
}

impl Recorder {
    /// Opens a recorder for `cfg` and `opts` in a new thread made by `thread`, and runs `body`
    /// with it there; returns once the recorder is open (its subscribers exist) or could not be.
    /// [`RecorderThread::join`] gives what `body` returned: typically it polls until told to stop
    /// ([`Recorder::run_until`] or a loop of its own) and returns [`Recorder::finish`]'s result.
    ///
    /// The recorder is opened in its thread, which then owns its iceoryx2 ports, so the thread
    /// of the caller takes no part in recording.
    pub fn spawn<R: Send + 'static>(
        thread: std::thread::Builder,
        cfg: TelemetryConfig,
        opts: RecorderOptions,
        body: impl FnOnce(Recorder) -> R + Send + 'static,
    ) -> Result<RecorderThread<R>, StartError> {
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(), OpenError>>();
        let handle = thread
            .spawn(move || match Recorder::open(&cfg, &opts) {
                Ok(rec) => {
                    let _ = ready_tx.send(Ok(()));
                    Some(body(rec))
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    None
                }
            })
            .map_err(StartError::Thread)?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(RecorderThread { handle }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(StartError::Open(e))
            }
            Err(_) => {
                let _ = handle.join();
                Err(StartError::Died)
            }
        }
    }
}

/// The recorder's iceoryx2 service variant: `ipc` with thread-safe ports, so a [`Recorder`] is
/// `Send`.
type Rs = ipc_threadsafe::Service;
#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::telemetry::test_support::*;
    use crate::realtime::telemetry::{cleanup, ControllerPublisher, PlantPublisher};
    use std::sync::Arc;
    use std::thread;
    use std::time::Instant;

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
    fn a_spawned_recorder_is_subscribed_when_spawn_returns_and_join_gives_its_body() {
        let dir = run_dir("spawn");
        let _dir_left = Leftovers(dir.clone());
        let cfg = TelemetryConfig::new(&dir, "spawn");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let rec = Recorder::spawn(
            thread::Builder::new().name("test-recorder".into()),
            cfg.clone(),
            RecorderOptions::default(),
            move |mut r| {
                r.run_until(&flag).unwrap();
                (
                    thread::current().name().map(String::from),
                    r.finish().unwrap(),
                )
            },
        )
        .unwrap();
        let mut p = PlantPublisher::open(&cfg).unwrap();
        assert_eq!(p.subscribers(), 1, "subscribed before spawn returned");
        for seq in 0..10 {
            p.publish(&plant(seq, 1e-4)).unwrap();
        }
        stop.store(true, Ordering::Release);
        let (name, done) = rec.join().unwrap();
        assert_eq!(name.as_deref(), Some("test-recorder"));
        assert_eq!(done.counts.plant_received, 10);
        assert!(done.counts.is_complete(), "{:?}", done.counts);
        drop(p);
        // A recorder that cannot open is reported, with the reason, and its thread has ended.
        let bad = TelemetryConfig::new("/dev/null/not-a-folder", "spawn");
        let e = Recorder::spawn(
            thread::Builder::new(),
            bad,
            RecorderOptions::default(),
            |_| (),
        )
        .unwrap_err();
        assert!(matches!(e, StartError::Open(OpenError::RunDir(_))), "{e:?}");
        assert!(
            e.to_string()
                .starts_with("cannot open the telemetry recorder: "),
            "{e}"
        );
        cleanup(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
