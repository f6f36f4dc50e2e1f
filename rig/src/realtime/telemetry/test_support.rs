//! What the unit tests of the telemetry folder share: run folders that clean up after
//! themselves, sample makers, a recorder on a thread and an MCAP reader that checks the file.

use super::mcap::sim_time_ns;
use super::{
    cleanup, ControllerSample, PlantSample, Recorder, RecorderOptions, Recording, TelemetryConfig,
    TelemetrySample,
};
use ifoc_protocol::{FaultCode, NodeState};
use std::path::{Path as StdPath, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::thread::{self, JoinHandle};
use std::time::Duration;

/// The motor's c1 in these tests (1/s); the controller runs with κ = 2.
pub(super) const C1: f64 = 3.0;

/// Removes a test run's files when dropped, so that a failing test leaves nothing behind
/// either (declared before the ports, it is dropped after them).
pub(super) struct Leftovers(pub(super) PathBuf);

impl Drop for Leftovers {
    fn drop(&mut self) {
        let _ = cleanup(&self.0);
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A fresh, empty folder for one test's run.
pub(super) fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ifoc-telemetry-{}-{name}", std::process::id()));
    let _ = cleanup(&d);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub(super) fn plant(seq: u64, dt: f64) -> PlantSample {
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

pub(super) fn controller(seq: u64, dt: f64) -> ControllerSample {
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
pub(super) fn spawn_recorder(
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
pub(super) fn mcap_samples(path: &StdPath) -> (Vec<PlantSample>, Vec<ControllerSample>) {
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

pub(super) fn shm_segments(prefix: &str) -> usize {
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
