//! Whether the telemetry recorder keeps up with a real run's streams, and what it costs.
//!
//! Two sides, as in `rig run`:
//!
//! - the publishers ([`run_publishers`]), meant for a separate process: a plant stream at
//!   [`TelemetryBenchOptions::plant_hz`] and a controller stream at
//!   [`TelemetryBenchOptions::controller_hz`], each in its own thread on absolute deadlines
//!   ([`crate::realtime::rt::PeriodicTimer`]), one sample per deadline (those of missed deadlines back to
//!   back after the late wake-up, as the nodes do), with consecutive `seq` numbers and values
//!   shaped like a tuned drive spinning up under a load ramp;
//! - the recorder ([`run_recorder`]), in the calling process, set up as `rig run` sets it up: the
//!   default [`TelemetryConfig`] (queue size and backpressure), an MCAP file of every sample and
//!   trace rows at one per millisecond of plant time, written as `trace.csv` afterwards.
//!
//! The recorder thread's CPU time is read with `clock_gettime(CLOCK_THREAD_CPUTIME_ID)` in that
//! thread (the same total as `getrusage(RUSAGE_THREAD)` user + system time, to the nanosecond),
//! its user/system split and context switches from `/proc/thread-self`, and the process total
//! with `clock_gettime(CLOCK_PROCESS_CPUTIME_ID)`. Both are taken over the streaming window:
//! from the first sample received to the moment the recorder has drained everything after the
//! publishers ended. Losses are the recorder's own proof from `seq` gaps, with the publishers'
//! totals passed in so that a lost tail counts too.
//!
//! [`run`] does both: it spawns the publisher process ([`publisher_command`]), which prints one
//! JSON line ([`PublisherReport`]) on stdout at its end, records, and removes the run's iceoryx2
//! files.

use crate::realtime::rt::{now_ns, PeriodicTimer};
use crate::realtime::telemetry::{
    cleanup, ControllerSample, PlantSample, Recorder, RecorderOptions, TelemetryConfig,
    TelemetryPublisher, TelemetrySample, TraceOptions,
};
use anyhow::{bail, Context, Result};
use ifoc_plant::MotorParams;
use ifoc_protocol::{FaultCode, NodeState};
use nix::time::{clock_gettime, ClockId};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// The subcommand of the `rig` executable that runs [`run_publisher_process`].
pub const PUBLISHER_SUBCOMMAND: [&str; 2] = ["bench", "telemetry-publisher"];

/// How long a publisher waits for the recorder to subscribe.
const SUBSCRIBE_TIMEOUT: Duration = Duration::from_secs(10);

/// Delay from the moment both publishers are ready to their first deadline.
const START_DELAY_NS: i64 = 10_000_000;

/// The flux current of the drive the samples imitate (A).
const U2_0: f64 = 4.0;

/// The speed reference of the drive the samples imitate (rad/s).
const W_REF: f64 = 100.0;

/// What the telemetry benchmark runs.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct TelemetryBenchOptions {
    /// Plant samples per second.
    pub plant_hz: f64,
    /// Controller samples per second.
    pub controller_hz: f64,
    /// Length of the streams (s of wall time).
    pub seconds: f64,
    /// Folder for the MCAP file, the trace CSV and the run's iceoryx2 files.
    pub out_dir: PathBuf,
    /// The MCAP file's chunk compression.
    pub compression: crate::realtime::telemetry::McapCompression,
}

impl Default for TelemetryBenchOptions {
    /// 10 kHz plant, 1 kHz controller, 10 s, into `<temp>/ifoc-bench-telemetry-<pid>`.
    fn default() -> Self {
        TelemetryBenchOptions {
            plant_hz: 10_000.0,
            controller_hz: 1_000.0,
            seconds: 10.0,
            out_dir: std::env::temp_dir()
                .join(format!("ifoc-bench-telemetry-{}", std::process::id())),
            compression: Default::default(),
        }
    }
}

/// What one publisher thread did.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct PublishedCounts {
    /// Deadlines in the stream: rate × seconds.
    pub deadlines: u64,
    /// Samples published: one per deadline, those of missed deadlines sent back to back after
    /// the late wake-up (`seq` runs 0 … published − 1).
    pub published: u64,
    /// Samples the publisher dropped because the recorder's queue stayed full.
    pub discarded: u64,
    /// Samples that reached no recorder.
    pub not_delivered: u64,
    /// Deadlines whose wake-up did not come in time (a wake-up later than one whole period),
    /// their samples sent late.
    pub missed_deadlines: u64,
}

/// What the publisher side reports at its end (one JSON line on stdout of the publisher process).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PublisherReport {
    /// The plant stream.
    pub plant: PublishedCounts,
    /// The controller stream.
    pub controller: PublishedCounts,
    /// From the first deadline to the end of the later stream (s).
    pub wall_s: f64,
}

/// One stream as both sides saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, schemars::JsonSchema)]
pub struct StreamReport {
    /// What the publisher did.
    pub publisher: PublishedCounts,
    /// Samples the recorder received.
    pub received: u64,
    /// Samples the recorder proved lost (`seq` gaps and a missing tail).
    pub lost: u64,
    /// Samples whose `seq` was not above the one before.
    pub out_of_order: u64,
}

/// What the telemetry benchmark measured.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct TelemetryBenchReport {
    /// Plant samples per second asked for.
    pub plant_hz: f64,
    /// Controller samples per second asked for.
    pub controller_hz: f64,
    /// Stream length asked for (s).
    pub seconds: f64,
    /// The plant stream.
    pub plant: StreamReport,
    /// The controller stream.
    pub controller: StreamReport,
    /// Samples lost on both streams together.
    pub lost: u64,
    /// The publishers' own wall time (s).
    pub publisher_wall_s: f64,
    /// The streaming window: first sample received to everything drained (s).
    pub window_s: f64,
    /// CPU time of the recorder thread in the window (s).
    pub recorder_cpu_s: f64,
    /// Its user part (s; 10 ms ticks of `/proc/thread-self/stat`), if readable.
    pub recorder_user_s: Option<f64>,
    /// Its system part (s; as for the user part), if readable.
    pub recorder_sys_s: Option<f64>,
    /// Voluntary context switches of the recorder thread in the window, if readable.
    pub recorder_voluntary_switches: Option<u64>,
    /// Involuntary context switches of the recorder thread in the window, if readable.
    pub recorder_involuntary_switches: Option<u64>,
    /// Share of one core the recorder thread used: CPU time / window.
    pub recorder_cpu_share: f64,
    /// CPU time of the whole recording process in the window (s).
    pub process_cpu_s: f64,
    /// Share of one core the whole recording process used in the window.
    pub process_cpu_share: f64,
    /// How long [`Recorder::finish`] took (s): last drain, trace completion, MCAP summary.
    pub finish_s: f64,
    /// The MCAP file.
    pub mcap_path: PathBuf,
    /// Its size (bytes).
    pub mcap_bytes: u64,
    /// The trace CSV.
    pub trace_path: PathBuf,
    /// Trace rows written.
    pub trace_rows: usize,
    /// Size of the trace CSV (bytes).
    pub trace_bytes: u64,
    /// How long writing the trace CSV took (s).
    pub trace_write_s: f64,
    /// What removing the run's iceoryx2 files did (empty when the caller removes them).
    pub cleanup: String,
}

/// Values shaped like a tuned drive (κ = 1, the paper's 1-cv motor, u2⁰ = 4 A) spinning up to
/// 100 rad/s under a load ramp of 0.4 N·m/s up to 4 N·m, with small ripples so that no two
/// samples are alike.
#[derive(Debug, Clone, Copy)]
struct Drive {
    w: f64,
    x1: f64,
    x2: f64,
    t_m: f64,
    t_e: f64,
    u1: f64,
    u3: f64,
    integral: f64,
}

fn drive_at(t: f64) -> Drive {
    let m = MotorParams::PAPER_1CV;
    let tau = std::f64::consts::TAU;
    let w = W_REF * (1.0 - (-5.0 * t).exp()) + 0.05 * (tau * 11.0 * t).sin();
    let x2 = m.c2 / m.c1 * U2_0 + 1e-4 * (tau * 7.0 * t).sin();
    let x1 = 1e-3 * (tau * 3.0 * t).sin();
    let t_m = (0.4 * t).min(4.0);
    let u3 = t_m / (m.c5 * x2) + 0.02 * (tau * 13.0 * t).sin();
    Drive {
        w,
        x1,
        x2,
        t_m,
        t_e: m.c5 * (x2 * u3 - x1 * U2_0),
        u1: m.c1 * u3 / U2_0,
        u3,
        integral: W_REF / 5.0 * (1.0 - (-5.0 * t).exp()),
    }
}

fn plant_sample(seq: u64, t: f64, overruns: u64) -> PlantSample {
    let d = drive_at(t);
    PlantSample {
        seq,
        t,
        x1: d.x1,
        x2: d.x2,
        w: d.w,
        t_m: d.t_m,
        t_e: d.t_e,
        u1: d.u1,
        u2: U2_0,
        u3: d.u3,
        overruns,
        state: NodeState::Running as u8,
        fault: FaultCode::None as u8,
    }
}

fn controller_sample(seq: u64, t: f64, overruns: u64) -> ControllerSample {
    let d = drive_at(t);
    let c1 = MotorParams::PAPER_1CV.c1;
    ControllerSample {
        seq,
        t,
        w_meas: d.w,
        w_ref: W_REF,
        integral: d.integral,
        u1: d.u1,
        u2: U2_0,
        u3: d.u3,
        c1_hat: c1 * (1.0 + 1e-3 * (std::f64::consts::TAU * 0.5 * t).sin()),
        overruns,
        state: NodeState::Running as u8,
        fault: FaultCode::None as u8,
    }
}

/// One stream in the calling thread: opens the publisher (its ports stay in this thread), waits
/// for the recorder, says it is ready, waits for the common start and publishes one sample per
/// deadline, `rate × seconds` in all; a late wake-up publishes the samples of the deadlines it
/// missed back to back.
fn publish_stream<T: TelemetrySample>(
    cfg: &TelemetryConfig,
    hz: f64,
    seconds: f64,
    make: fn(u64, f64, u64) -> T,
    ready: mpsc::Sender<Result<(), String>>,
    start: mpsc::Receiver<i64>,
) -> Result<PublishedCounts> {
    let opened = TelemetryPublisher::<T>::open(cfg)
        .map_err(|e| e.to_string())
        .and_then(|p| {
            if p.wait_for_subscribers(1, SUBSCRIBE_TIMEOUT) {
                Ok(p)
            } else {
                Err(format!(
                    "no recorder subscribed to {} within {SUBSCRIBE_TIMEOUT:?}",
                    T::STREAM
                ))
            }
        });
    let mut publisher = match opened {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e.clone()));
            bail!(e);
        }
    };
    let Ok(t0) = start.recv() else {
        bail!("the {} stream was not started", T::STREAM);
    };
    let dt = 1.0 / hz;
    let deadlines = (hz * seconds).round() as u64;
    let mut timer = PeriodicTimer::new(Duration::from_secs_f64(dt), t0);
    let mut counts = PublishedCounts {
        deadlines,
        ..PublishedCounts::default()
    };
    let mut seq = 0;
    while seq < deadlines {
        let w = timer.wait();
        counts.missed_deadlines += w.missed;
        // This step and any missed ones back to back, as the nodes run them: one sample per
        // deadline, simulated time never skips.
        for _ in 0..=w.missed {
            if seq >= deadlines {
                break;
            }
            publisher
                .publish(&make(seq, seq as f64 * dt, counts.missed_deadlines))
                .with_context(|| format!("cannot publish on the {} stream", T::STREAM))?;
            seq += 1;
        }
    }
    counts.published = publisher.published();
    counts.discarded = publisher.discarded();
    counts.not_delivered = publisher.not_delivered();
    Ok(counts)
}

/// The publishing side: a plant stream at `opts.plant_hz` and a controller stream at
/// `opts.controller_hz`, `opts.seconds` long, on the run `run_name` whose iceoryx2 files live in
/// `cfg_dir` (the recorder's [`TelemetryConfig`] folder). Each stream runs in a thread of its
/// own that opens its publisher and waits for the recorder to subscribe; both then start on the
/// same first deadline. Meant for a process of its own, as the plant and the controller publish
/// from theirs; see [`run_publisher_process`].
pub fn run_publishers(
    cfg_dir: &Path,
    run_name: &str,
    opts: &TelemetryBenchOptions,
) -> Result<PublisherReport> {
    for (what, v) in [
        ("plant rate", opts.plant_hz),
        ("controller rate", opts.controller_hz),
        ("length", opts.seconds),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("the {what} must be a positive number, not {v}");
        }
    }
    let cfg = TelemetryConfig::new(cfg_dir, run_name);
    let (ready_tx, ready_rx) = mpsc::channel();
    let (plant_start, plant_start_rx) = mpsc::channel();
    let (controller_start, controller_start_rx) = mpsc::channel();
    let plant = {
        let (cfg, ready, hz, s) = (cfg.clone(), ready_tx.clone(), opts.plant_hz, opts.seconds);
        std::thread::Builder::new()
            .name("bench-plant".into())
            .spawn(move || publish_stream(&cfg, hz, s, plant_sample, ready, plant_start_rx))?
    };
    let controller = {
        let (cfg, ready, hz, s) = (cfg, ready_tx, opts.controller_hz, opts.seconds);
        std::thread::Builder::new()
            .name("bench-controller".into())
            .spawn(move || {
                publish_stream(&cfg, hz, s, controller_sample, ready, controller_start_rx)
            })?
    };
    let mut failure = None;
    for _ in 0..2 {
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => failure = Some(e),
            Err(_) => failure = Some("a publisher thread died".into()),
        }
    }
    let t0 = now_ns() + START_DELAY_NS;
    if failure.is_none() {
        let _ = plant_start.send(t0);
        let _ = controller_start.send(t0);
    }
    // Without a start, a waiting thread sees its channel closed and returns.
    drop((plant_start, controller_start));
    let plant = plant
        .join()
        .map_err(|_| anyhow::anyhow!("the plant publisher panicked"))?;
    let controller = controller
        .join()
        .map_err(|_| anyhow::anyhow!("the controller publisher panicked"))?;
    let wall_s = (now_ns() - t0) as f64 * 1e-9;
    if let Some(e) = failure {
        bail!("cannot start the publishers: {e}");
    }
    Ok(PublisherReport {
        plant: plant?,
        controller: controller?,
        wall_s,
    })
}

/// The body of the publisher process: [`run_publishers`], then its [`PublisherReport`] as one
/// JSON line on stdout.
pub fn run_publisher_process(
    cfg_dir: &Path,
    run_name: &str,
    opts: &TelemetryBenchOptions,
) -> Result<()> {
    let report = run_publishers(cfg_dir, run_name, opts)?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{}", serde_json::to_string(&report)?)?;
    out.flush()?;
    Ok(())
}

/// The publisher process's command line: `exe bench telemetry-publisher --dir <cfg_dir>
/// --run-name <run_name> --plant-hz <..> --controller-hz <..> --seconds <..>`.
pub fn publisher_command(
    exe: &Path,
    cfg_dir: &Path,
    run_name: &str,
    opts: &TelemetryBenchOptions,
) -> Command {
    let mut cmd = Command::new(exe);
    cmd.args(PUBLISHER_SUBCOMMAND)
        .arg("--dir")
        .arg(cfg_dir)
        .args(["--run-name", run_name])
        .args(["--plant-hz", &opts.plant_hz.to_string()])
        .args(["--controller-hz", &opts.controller_hz.to_string()])
        .args(["--seconds", &opts.seconds.to_string()]);
    cmd
}

/// A clock's time (s); 0 if it cannot be read.
fn clock_s(clock: ClockId) -> f64 {
    clock_gettime(clock).map_or(0.0, |t| t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9)
}

/// Figures of the calling thread at one instant.
#[derive(Debug, Clone, Copy)]
struct ThreadMark {
    wall_ns: i64,
    cpu_s: f64,
    process_cpu_s: f64,
    /// User and system time (s), from `/proc/thread-self/stat`.
    user_sys_s: Option<(f64, f64)>,
    /// Voluntary and involuntary context switches, from `/proc/thread-self/status`.
    switches: Option<(u64, u64)>,
}

impl ThreadMark {
    fn now() -> Self {
        ThreadMark {
            wall_ns: now_ns(),
            cpu_s: clock_s(ClockId::CLOCK_THREAD_CPUTIME_ID),
            process_cpu_s: clock_s(ClockId::CLOCK_PROCESS_CPUTIME_ID),
            user_sys_s: thread_user_sys_s(),
            switches: thread_switches(),
        }
    }
}

/// User and system time of the calling thread (s): fields 14 and 15 of `/proc/thread-self/stat`,
/// in clock ticks of 1/100 s.
fn thread_user_sys_s() -> Option<(f64, f64)> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // The fields after the command name, which is in parentheses and may hold spaces; the
    // first of them is field 3.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| fields.get(i)?.parse::<u64>().ok();
    Some((tick(11)? as f64 / 100.0, tick(12)? as f64 / 100.0))
}

/// Voluntary and involuntary context switches of the calling thread.
fn thread_switches() -> Option<(u64, u64)> {
    let status = std::fs::read_to_string("/proc/thread-self/status").ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().parse::<u64>().ok())
    };
    Some((
        field("voluntary_ctxt_switches:")?,
        field("nonvoluntary_ctxt_switches:")?,
    ))
}

/// What the recorder thread hands back.
struct RecorderRun {
    recording: crate::realtime::telemetry::Recording,
    first: ThreadMark,
    end: ThreadMark,
    finish_s: f64,
}

/// The recording side: opens a [`Recorder`] for the run `run_name` in `cfg_dir`, set up as
/// `rig run` sets it up (default [`TelemetryConfig`], MCAP file `<out_dir>/telemetry.mcap`,
/// one trace row per `plant_hz / 1000` plant samples), and runs it in a thread of its own with the
/// poll loop of [`Recorder::run_until`]. Once it is subscribed, `publish` runs in the calling
/// thread: it makes the publishers publish (spawns their process and waits for it, or runs
/// [`run_publishers`]) and returns their report. Then the recorder drains what is left and
/// finishes, and the trace rows are written to `<out_dir>/trace.csv`.
pub fn run_recorder(
    cfg_dir: &Path,
    run_name: &str,
    opts: &TelemetryBenchOptions,
    publish: impl FnOnce() -> Result<PublisherReport>,
) -> Result<TelemetryBenchReport> {
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("cannot create {}", opts.out_dir.display()))?;
    let mcap_path = opts.out_dir.join("telemetry.mcap");
    let trace_path = opts.out_dir.join("trace.csv");
    let cfg = TelemetryConfig::new(cfg_dir, run_name);
    let ropts = RecorderOptions {
        mcap: Some(mcap_path.clone()),
        trace: Some(TraceOptions {
            decimation: (opts.plant_hz / 1000.0).round().max(1.0) as u64,
            u2_0: U2_0,
            c1: MotorParams::PAPER_1CV.c1,
        }),
        mcap_compression: opts.compression,
        ..Default::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let (expect_tx, expect_rx) = mpsc::channel::<(u64, u64)>();
    let poll_interval = ropts.poll_interval;
    let recorder = {
        let stop = Arc::clone(&stop);
        Recorder::spawn(
            std::thread::Builder::new().name("bench-recorder".into()),
            cfg,
            ropts,
            move |mut rec| -> Result<RecorderRun> {
                let mut first = None;
                // The loop of `Recorder::run_until`, marking the first sample received.
                loop {
                    let stopping = stop.load(Ordering::Acquire);
                    let n = rec.poll()?;
                    if n > 0 && first.is_none() {
                        first = Some(ThreadMark::now());
                    }
                    if n == 0 {
                        if stopping {
                            break;
                        }
                        std::thread::sleep(poll_interval);
                    }
                }
                let end = ThreadMark::now();
                if let Ok((p, c)) = expect_rx.try_recv() {
                    rec.expect_published(p, c);
                }
                let t = Instant::now();
                let recording = rec.finish()?;
                Ok(RecorderRun {
                    recording,
                    first: first.unwrap_or(end),
                    end,
                    finish_s: t.elapsed().as_secs_f64(),
                })
            },
        )?
    };
    let published = publish();
    if let Ok(p) = &published {
        let _ = expect_tx.send((p.plant.published, p.controller.published));
    }
    stop.store(true, Ordering::Release);
    let run = recorder
        .join()
        .map_err(|_| anyhow::anyhow!("the telemetry recorder panicked"))?;
    let published = published.context("the publishers failed")?;
    let RecorderRun {
        recording,
        first,
        end,
        finish_s,
    } = run?;
    let t = Instant::now();
    let f = std::fs::File::create(&trace_path)
        .with_context(|| format!("cannot write {}", trace_path.display()))?;
    let mut w = BufWriter::new(f);
    crate::experiment::trace::write_csv(&recording.trace, &mut w)
        .and_then(|_| w.flush())
        .with_context(|| format!("cannot write {}", trace_path.display()))?;
    drop(w);
    let trace_write_s = t.elapsed().as_secs_f64();
    let size = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.len());
    let c = recording.counts;
    let window_s = (end.wall_ns - first.wall_ns) as f64 * 1e-9;
    let share = |cpu: f64| if window_s > 0.0 { cpu / window_s } else { 0.0 };
    let recorder_cpu_s = end.cpu_s - first.cpu_s;
    let process_cpu_s = end.process_cpu_s - first.process_cpu_s;
    let user_sys = first.user_sys_s.zip(end.user_sys_s);
    let switches = first.switches.zip(end.switches);
    Ok(TelemetryBenchReport {
        plant_hz: opts.plant_hz,
        controller_hz: opts.controller_hz,
        seconds: opts.seconds,
        plant: StreamReport {
            publisher: published.plant,
            received: c.plant_received,
            lost: c.plant_lost,
            out_of_order: c.plant_out_of_order,
        },
        controller: StreamReport {
            publisher: published.controller,
            received: c.controller_received,
            lost: c.controller_lost,
            out_of_order: c.controller_out_of_order,
        },
        lost: c.plant_lost + c.controller_lost,
        publisher_wall_s: published.wall_s,
        window_s,
        recorder_cpu_s,
        recorder_user_s: user_sys.map(|(a, b)| b.0 - a.0),
        recorder_sys_s: user_sys.map(|(a, b)| b.1 - a.1),
        recorder_voluntary_switches: switches.map(|(a, b)| b.0 - a.0),
        recorder_involuntary_switches: switches.map(|(a, b)| b.1 - a.1),
        recorder_cpu_share: share(recorder_cpu_s),
        process_cpu_s,
        process_cpu_share: share(process_cpu_s),
        finish_s,
        mcap_bytes: size(&mcap_path),
        mcap_path,
        trace_rows: recording.trace.len(),
        trace_bytes: size(&trace_path),
        trace_path,
        trace_write_s,
        cleanup: String::new(),
    })
}

/// Kills the child it holds when dropped, if it still runs.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Runs the benchmark: records (see [`run_recorder`]) while the publisher process,
/// [`publisher_command`] with `publisher_args` appended, publishes; waits for that process and
/// reads its [`PublisherReport`] from its stdout; then removes the run's iceoryx2 files under
/// `<out_dir>/iceoryx2-run` with [`cleanup`]. `exe` is the `rig` executable (or any executable
/// that runs [`run_publisher_process`] for [`PUBLISHER_SUBCOMMAND`]).
pub fn run(
    opts: &TelemetryBenchOptions,
    exe: &Path,
    publisher_args: &[String],
) -> Result<TelemetryBenchReport> {
    static RUNS: AtomicU32 = AtomicU32::new(0);
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("cannot create {}", opts.out_dir.display()))?;
    let cfg_dir = opts.out_dir.join("iceoryx2-run");
    let run_name = format!(
        "bench-{}-{}",
        std::process::id(),
        RUNS.fetch_add(1, Ordering::Relaxed)
    );
    let result = run_recorder(&cfg_dir, &run_name, opts, || {
        let mut cmd = publisher_command(exe, &cfg_dir, &run_name, opts);
        cmd.args(publisher_args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        let mut child = KillOnDrop(
            cmd.spawn()
                .with_context(|| format!("cannot start {}", exe.display()))?,
        );
        let mut report = None;
        if let Some(out) = child.0.stdout.take() {
            for line in BufReader::new(out).lines() {
                if let Ok(r) = serde_json::from_str::<PublisherReport>(&line?) {
                    report = Some(r);
                }
            }
        }
        let status = child.0.wait()?;
        if !status.success() {
            bail!("the publisher process ended with {status}");
        }
        report.context("the publisher process printed no report")
    });
    let removed = cleanup(&cfg_dir)
        .map(|c| format!("{c:?}"))
        .unwrap_or_else(|e| format!("cleanup failed: {e}"));
    let mut report = result?;
    report.cleanup = removed;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Removes the test's folder and iceoryx2 files when dropped, failing test included.
    struct Leftovers(PathBuf, PathBuf);

    impl Drop for Leftovers {
        fn drop(&mut self) {
            let _ = cleanup(&self.1);
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn bench_telemetry_in_process_10khz_loses_nothing() {
        let out_dir =
            std::env::temp_dir().join(format!("ifoc-bench-telemetry-test-{}", std::process::id()));
        let cfg_dir = out_dir.join("iceoryx2-run");
        let _left = Leftovers(out_dir.clone(), cfg_dir.clone());
        let opts = TelemetryBenchOptions {
            plant_hz: 10_000.0,
            controller_hz: 1_000.0,
            seconds: 1.0,
            out_dir: out_dir.clone(),
            compression: Default::default(),
        };
        // The publishers run in threads of this process, each opening its own ports.
        let r = run_recorder(&cfg_dir, "bench-test", &opts, || {
            run_publishers(&cfg_dir, "bench-test", &opts)
        })
        .unwrap();
        for (name, s, deadlines) in [
            ("plant", &r.plant, 10_000),
            ("controller", &r.controller, 1_000),
        ] {
            assert_eq!(s.publisher.deadlines, deadlines, "{name}");
            assert_eq!(s.publisher.published, deadlines, "{name}");
            assert_eq!(s.publisher.discarded, 0, "{name}: {s:?}");
            assert_eq!(s.publisher.not_delivered, 0, "{name}: {s:?}");
            assert_eq!(s.lost, 0, "{name}: {s:?}");
            assert_eq!(s.out_of_order, 0, "{name}: {s:?}");
            assert_eq!(s.received, s.publisher.published, "{name}: {s:?}");
        }
        assert_eq!(r.lost, 0);
        // One trace row per plant sample with seq % 10 == 0, and all of them in the CSV.
        assert_eq!(r.trace_rows as u64, r.plant.received.div_ceil(10));
        let csv = std::fs::read_to_string(&r.trace_path).unwrap();
        assert_eq!(
            crate::experiment::trace::read_csv(&csv).unwrap().len(),
            r.trace_rows
        );
        // Every sample is in the MCAP file.
        let bytes = std::fs::read(&r.mcap_path).unwrap();
        assert_eq!(r.mcap_bytes, bytes.len() as u64);
        let stats = mcap::Summary::read(&bytes)
            .unwrap()
            .expect("a summary")
            .stats
            .expect("statistics");
        assert_eq!(
            stats.message_count,
            r.plant.received + r.controller.received
        );
        cleanup(&cfg_dir).unwrap();
    }
}
