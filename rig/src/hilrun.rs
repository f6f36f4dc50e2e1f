//! `rig run`: a scenario on real processes over a real bus.
//!
//! The rig starts the `plant` and `controller` processes (the binaries next to its own), waits
//! until both announce `Ready` on the bus, sends `Start`, watches their status frames and records
//! the raw bus as a candump log, and stops them at the end or on Ctrl-C. A guard kills any child
//! still running when the rig returns, whatever the path out. Then it evaluates the recorded
//! trace exactly as `rig sim` does and adds what only a real run has: the jump loads against the
//! in-process engine on the same scenario, wake-up latency percentiles, deadline misses,
//! receive counters and the bus load.

use crate::bus::candump::write_frame;
use crate::bus::socketcan::SocketCanBus;
use crate::bus::{BusEvent, Transport};
use crate::nodes::codec;
use crate::scenario::Scenario;
use anyhow::{bail, Context, Result};
use ifoc_protocol::{Message, MessageKind, NodeState, RigCommand, RigControl};
use serde_json::{json, Value};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How `rig run` runs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// CAN interface.
    pub bus: String,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Extra arguments for both node processes (real-time settings).
    pub node_args: Vec<String>,
    /// Output folder.
    pub out: PathBuf,
}

/// Kills the children it holds when dropped.
struct Children(Vec<(String, Child)>);

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// The node binaries: next to the running executable.
fn node_binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find the rig executable")?;
    let p = exe.with_file_name(name);
    if !p.exists() {
        bail!(
            "no {name} binary next to {} (build with `cargo build --release`)",
            exe.display()
        );
    }
    Ok(p)
}

/// What the bus monitor saw.
#[derive(Debug, Default, Clone)]
pub struct BusLog {
    /// Frames seen, by message.
    pub frames: std::collections::BTreeMap<String, u64>,
    /// Last state each node reported.
    pub plant_state: Option<NodeState>,
    /// Last state the controller reported.
    pub controller_state: Option<NodeState>,
    /// Data frames in total and wire bits (standard id, no stuffing: 47 + 8n).
    pub bits: u64,
    /// Frames the kernel dropped from the monitor's queue (a full queue): the candump log and
    /// the counts miss exactly these. Known once a later frame gets through (the nodes' last
    /// status frames come after everything else).
    pub dropped: u64,
}

/// Pairs each `SpeedFeedback` with the `CurrentCommand` it answers (its `CmdEcho` is that
/// command's alive counter) and measures the time between the two as the monitor saw them.
#[derive(Debug, Default, Clone)]
pub struct RoundTripMonitor {
    /// When each alive counter value was last seen on a command (the kernel's receive time,
    /// ns, 0: never).
    sent_ns: [i64; 16],
    last_echo: Option<u8>,
    /// Command-to-feedback times (ns).
    pub hist: crate::rt::LatencyHistogram,
}

impl RoundTripMonitor {
    /// Takes a frame the kernel received at `now_ns`.
    pub fn on_frame(&mut self, f: &ifoc_protocol::Frame, now_ns: i64) {
        let c = codec();
        if f.id == c.id(MessageKind::CurrentCommand) {
            let k = crate::cantool::alive_counter(MessageKind::CurrentCommand, f);
            self.sent_ns[usize::from(k & 0x0F)] = now_ns;
        } else if f.id == c.id(MessageKind::SpeedFeedback) {
            if let Ok(Message::SpeedFeedback(fb)) = c.decode(f) {
                // The first feedback that carries a new echo answers that command.
                if self.last_echo != Some(fb.cmd_echo) {
                    let sent = self.sent_ns[usize::from(fb.cmd_echo & 0x0F)];
                    if sent > 0 && now_ns >= sent {
                        self.hist.record(now_ns - sent);
                    }
                    self.last_echo = Some(fb.cmd_echo);
                }
            }
        }
    }
}

/// Wakes the rig's own threads in the middle of the control period, away from its start, where
/// the controller sends its command and the plant answers: on a machine with few CPUs even the
/// timer interrupt that wakes a housekeeping thread would otherwise land in the middle of the
/// command-to-feedback exchange now and then. The period's phase comes from the commands on the
/// bus (their kernel receive times, as the bus monitor reads them); until the first one, and
/// for a controller that has stopped sending, it is plain sleeping.
#[derive(Debug)]
pub struct QuietPhase {
    /// Kernel receive time of the latest command seen (CLOCK_REALTIME ns; 0: none yet).
    last_command_ns: std::sync::atomic::AtomicI64,
    /// The control period in wall time (ns).
    period_ns: i64,
}

impl QuietPhase {
    /// For a control loop of `period` (wall time).
    pub fn new(period: Duration) -> Self {
        Self {
            last_command_ns: std::sync::atomic::AtomicI64::new(0),
            period_ns: (period.as_nanos() as i64).max(1),
        }
    }

    /// A command was on the bus at `t_ns` (CLOCK_REALTIME ns).
    pub fn command_at(&self, t_ns: i64) {
        self.last_command_ns.store(t_ns, Ordering::Relaxed);
    }

    /// The first mid-period instant at least `at_least` after `now_ns`, given a command at
    /// `last_ns`; `None` without a recent command (none, or none for the last second).
    pub fn next_quiet(&self, last_ns: i64, now_ns: i64, at_least: Duration) -> Option<i64> {
        let p = self.period_ns;
        if last_ns == 0 || now_ns - last_ns > 1_000_000_000 {
            return None;
        }
        let earliest = now_ns + at_least.as_nanos() as i64;
        let k = (earliest - last_ns - p / 2 + p - 1).div_euclid(p).max(0);
        Some(last_ns + p / 2 + k * p)
    }

    /// Sleeps at least `at_least`, until the middle of a control period when the phase is
    /// known.
    pub fn sleep(&self, at_least: Duration) {
        use nix::time::{clock_nanosleep, ClockId, ClockNanosleepFlags};
        let last = self.last_command_ns.load(Ordering::Relaxed);
        match self.next_quiet(last, crate::rt::realtime_ns(), at_least) {
            Some(t) => {
                let ts = nix::sys::time::TimeSpec::new(t / 1_000_000_000, t % 1_000_000_000);
                // An interrupted sleep only wakes early; the callers loop anyway.
                let _ = clock_nanosleep(
                    ClockId::CLOCK_REALTIME,
                    ClockNanosleepFlags::TIMER_ABSTIME,
                    &ts,
                );
            }
            None => std::thread::sleep(at_least),
        }
    }
}

/// How often the bus monitor drains its socket. It sleeps in between instead of waking for
/// every frame (each frame carries the kernel's receive time, so nothing is lost by waiting): a
/// thread woken twice per control period would compete with the nodes for the CPU.
const MONITOR_POLL: Duration = Duration::from_millis(5);
/// The monitor's receive queue (bytes asked of the kernel): over a thousand frames, about
/// 0.5 s of the full-rate 1 kHz loop. Frames the kernel still drops are counted and reported.
const MONITOR_QUEUE_BYTES: usize = 1 << 20;

fn monitor(
    bus: &str,
    log_path: &Path,
    stop: Arc<AtomicBool>,
    seen: Arc<Mutex<BusLog>>,
    quiet: Arc<QuietPhase>,
) -> Result<std::thread::JoinHandle<Result<RoundTripMonitor>>> {
    let mut port = SocketCanBus::open(bus)?;
    port.enable_logging(MONITOR_QUEUE_BYTES)?;
    let file = std::fs::File::create(log_path)
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    let bus = bus.to_string();
    let command_id = codec().id(MessageKind::CurrentCommand);
    Ok(std::thread::spawn(move || {
        let mut w = std::io::BufWriter::new(file);
        let mut rtt = RoundTripMonitor::default();
        loop {
            // Read after the flag: what was on the bus before the stop is drained once more.
            let stopping = stop.load(Ordering::Acquire);
            let mut s = seen.lock().expect("bus log");
            while let Some(st) = port.try_recv_stamped()? {
                if let Some(d) = st.dropped {
                    s.dropped = d;
                }
                let BusEvent::Frame(f) = st.event else {
                    continue;
                };
                write_frame(&mut w, (st.t_ns / 1000) as u64, &bus, &f)?;
                rtt.on_frame(&f, st.t_ns);
                if f.id == command_id {
                    quiet.command_at(st.t_ns);
                }
                let kind = codec().kind_of(f.id);
                let name = kind.map_or("unknown", |k| k.name());
                match s.frames.get_mut(name) {
                    Some(n) => *n += 1,
                    None => {
                        s.frames.insert(name.to_string(), 1);
                    }
                }
                s.bits += 47 + 8 * u64::from(f.len);
                let is_status = matches!(
                    kind,
                    Some(MessageKind::PlantStatus | MessageKind::ControllerStatus)
                );
                if is_status {
                    if let Ok(Message::Status { node, status }) = codec().decode(&f) {
                        match node {
                            ifoc_protocol::Node::Plant => s.plant_state = Some(status.state),
                            ifoc_protocol::Node::Controller => {
                                s.controller_state = Some(status.state)
                            }
                        }
                    }
                }
            }
            drop(s);
            if stopping {
                break;
            }
            quiet.sleep(MONITOR_POLL);
        }
        w.flush()?;
        Ok(rtt)
    }))
}

/// Sends a `RigControl` frame of the run whose sender (and so whose run identity and alive
/// counter) is `sender`: one sender per run, so Start and Stop carry successive counters.
fn rig_control(
    port: &mut SocketCanBus,
    sender: &mut ifoc_protocol::E2eSender,
    command: RigCommand,
    time_scale: f64,
) -> Result<()> {
    let c = codec();
    let mut f = c
        .encode(&Message::RigControl(RigControl {
            command,
            run_id: (sender.run() & 0xFFFF) as u16,
            time_scale,
        }))
        .frame;
    let _ = sender.stamp(&mut f);
    port.send(&f)?;
    Ok(())
}

/// A random run identity, never 0 (the tools' unbound identity): from the standard library's
/// randomly keyed hasher (seeded from the operating system's random source), mixed with the
/// process id and the time, so two rigs started together on one bus do not share one.
pub fn random_run_identity() -> u32 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_i64(crate::rt::realtime_ns());
    let v = h.finish();
    ((v ^ (v >> 32)) as u32).max(1)
}

/// How long `rig run` listens before it starts anything. A node waiting for its Start announces
/// `Ready` every 100 ms of wall time, whatever the time scale, so 300 ms hears at least two of
/// those; a running loop sends a command every 1 ms of simulated time, so it is heard at any time
/// scale above 1/300 (and its status every 100 ms of simulated time on top).
pub const BUSY_LISTEN: Duration = Duration::from_millis(300);

/// The bus is in use: frames of the message set were heard on it before the run started.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bus {bus} is in use: {total} frames of the message set in {window_ms} ms before the start ({seen}); another run or node is on it, so this run starts nothing")]
pub struct BusBusy {
    /// The interface.
    pub bus: String,
    /// Frames heard.
    pub total: u64,
    /// The frames by message, as text (`CurrentCommand 300, PlantStatus 3`).
    pub seen: String,
    /// How long the rig listened (ms).
    pub window_ms: u64,
}

/// Listens on `bus` for `window` for frames of the message set (command, feedback, both
/// statuses, rig control); any heard is an error naming them.
pub fn ensure_bus_idle(bus: &str, window: Duration) -> Result<()> {
    let c = codec();
    let ids: Vec<u32> = MessageKind::ALL.iter().map(|k| c.id(*k)).collect();
    let mut port = SocketCanBus::open(bus)?;
    port.set_filters(&ids)?;
    let mut seen = std::collections::BTreeMap::<&'static str, u64>::new();
    let deadline = Instant::now() + window;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            break;
        }
        if let Some(BusEvent::Frame(f)) = port.recv(left)? {
            if let Some(k) = c.kind_of(f.id) {
                *seen.entry(k.name()).or_default() += 1;
            }
        }
    }
    if seen.is_empty() {
        return Ok(());
    }
    Err(BusBusy {
        bus: bus.to_string(),
        total: seen.values().sum(),
        seen: seen
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", "),
        window_ms: window.as_millis() as u64,
    }
    .into())
}

/// The outcome of the processes of one run.
#[derive(Debug, Clone)]
pub struct ProcessRun {
    /// Each node's final JSON summary (null if it printed none).
    pub plant: Value,
    /// The controller's.
    pub controller: Value,
    /// Exit statuses, as text.
    pub exits: Vec<String>,
    /// What the bus monitor saw.
    pub bus: BusLog,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// Whether Ctrl-C stopped it.
    pub interrupted: bool,
    /// The telemetry recorded (counts and trace rows).
    pub recording: crate::telemetry::Recording,
    /// What removing the run's iceoryx2 files did.
    pub cleanup: String,
    /// Command-to-feedback times as the bus monitor saw them.
    pub round_trip: RoundTripMonitor,
    /// The scheduling policy of the rig's own threads (monitor, recorder, supervision), and
    /// the real-time policy it was started with and left, if any.
    pub rig_policy: (String, Option<String>),
}

/// Starts both nodes on `opts.bus`, runs the scenario file `scenario` and stops them. A
/// `kill_process` fault of the scenario is carried out by the rig at its simulated time.
pub fn run_processes(scenario_path: &Path, s: &Scenario, opts: &RunOptions) -> Result<ProcessRun> {
    // The rig's own threads never compete with the nodes' loops: whatever policy the rig was
    // started with, it and every thread and process it starts from here run SCHED_OTHER (the
    // nodes take their own priority, `--rt-priority`).
    let left = crate::rt::drop_realtime().map_err(|e| anyhow::anyhow!(e))?;
    if let Some(p) = &left {
        eprintln!("rig run: started under {p}; its own threads run SCHED_OTHER, the nodes take --rt-priority");
    }
    let rig_policy = (crate::rt::thread_policy(), left);
    // Nothing starts on a bus another run (or a stray node) is using.
    ensure_bus_idle(&opts.bus, BUSY_LISTEN)?;
    let run_id = random_run_identity();
    let mut control = codec().sender(MessageKind::RigControl).for_run(run_id);
    let mut port = SocketCanBus::open(&opts.bus)?;
    // The control port only sends: with no filter the kernel would queue it a copy of every
    // frame on the bus, which nothing reads.
    port.set_filters(&[])?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("cannot create {}", opts.out.display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    let seen = Arc::new(Mutex::new(BusLog::default()));
    let quiet = Arc::new(QuietPhase::new(Duration::from_secs_f64(
        1.0 / s.rates.control_hz / opts.time_scale,
    )));
    let mon = monitor(
        &opts.bus,
        &opts.out.join("bus.log"),
        Arc::clone(&stop),
        Arc::clone(&seen),
        Arc::clone(&quiet),
    )?;
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let i = Arc::clone(&interrupted);
        // A second handler cannot be installed in the same process (tests run several runs).
        let _ = ctrlc::set_handler(move || i.store(true, Ordering::SeqCst));
    }
    // The recorder subscribes before the nodes start publishing.
    let run_name = format!("{}-{:08x}", std::process::id(), run_id);
    let iox_dir = opts.out.join("iceoryx2-run");
    let tcfg = crate::telemetry::TelemetryConfig::new(&iox_dir, &run_name);
    let ropts = crate::telemetry::RecorderOptions {
        mcap: Some(opts.out.join("telemetry.mcap")),
        trace: Some(crate::telemetry::TraceOptions {
            decimation: (s.rates.plant_hz / 1000.0).round().max(1.0) as u64,
            u2_0: s.drive.u2_0,
            c1: s.motor.c1,
        }),
        ..Default::default()
    };
    let rec_stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    // iceoryx2 ports live on the thread that made them: the recorder is opened in its thread,
    // which says when its subscribers exist.
    let rec_thread = {
        let stop = Arc::clone(&rec_stop);
        let quiet = Arc::clone(&quiet);
        std::thread::spawn(move || -> Result<crate::telemetry::Recording> {
            let mut recorder = match crate::telemetry::Recorder::open(&tcfg, &ropts) {
                Ok(r) => {
                    let _ = ready_tx.send(Ok(()));
                    r
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e.to_string()));
                    return Err(e.into());
                }
            };
            recorder.run_until_with(&stop, |d| quiet.sleep(d))?;
            Ok(recorder.finish()?)
        })
    };
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => bail!("cannot open the telemetry recorder: {e}"),
        Err(_) => bail!("the telemetry recorder thread died"),
    }
    let mut children = Children(Vec::new());
    for name in ["plant", "controller"] {
        let mut cmd = Command::new(node_binary(name)?);
        cmd.arg("--scenario")
            .arg(scenario_path)
            .args(["--bus", &opts.bus])
            .args(["--run-id", &run_id.to_string()])
            .args(["--time-scale", &opts.time_scale.to_string()])
            .args(&opts.node_args);
        cmd.arg("--telemetry-dir")
            .arg(&iox_dir)
            .args(["--run-name", &run_name]);
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {name}"))?;
        children.0.push((name.to_string(), child));
    }
    // Both announce Ready before anything starts.
    let ready_deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let s = seen.lock().expect("bus log").clone();
        if s.plant_state == Some(NodeState::Ready) && s.controller_state == Some(NodeState::Ready) {
            break;
        }
        for (name, c) in &mut children.0 {
            if let Some(st) = c.try_wait()? {
                bail!("{name} exited before the start ({st})");
            }
        }
        if Instant::now() > ready_deadline {
            bail!(
                "the nodes did not report Ready within 30 s (plant {:?}, controller {:?})",
                s.plant_state,
                s.controller_state
            );
        }
        quiet.sleep(Duration::from_millis(20));
    }
    let start = Instant::now();
    rig_control(&mut port, &mut control, RigCommand::Start, opts.time_scale)?;
    let wall_budget = Duration::from_secs_f64(s.duration / opts.time_scale * 1.5 + 30.0);
    let kill_at: Vec<(String, f64)> = s
        .faults
        .iter()
        .filter(|f| f.kind == crate::scenario::FaultKind::KillProcess)
        .filter_map(|f| f.target.clone().map(|t| (t, f.at / opts.time_scale)))
        .collect();
    let mut exits = Vec::new();
    loop {
        let elapsed = start.elapsed();
        for (who, at) in &kill_at {
            if elapsed.as_secs_f64() >= *at {
                if let Some((_, c)) = children.0.iter_mut().find(|(n, _)| n == who) {
                    if let Ok(None) = c.try_wait() {
                        let _ = c.kill();
                        exits.push(format!(
                            "{who} killed by the rig at t = {:.3} s (simulated)",
                            at * opts.time_scale
                        ));
                    }
                }
            }
        }
        if interrupted.load(Ordering::SeqCst) {
            rig_control(&mut port, &mut control, RigCommand::Stop, opts.time_scale)?;
            std::thread::sleep(Duration::from_millis(500));
            break;
        }
        if children
            .0
            .iter_mut()
            .all(|(_, c)| matches!(c.try_wait(), Ok(Some(_))))
        {
            break;
        }
        if elapsed > wall_budget {
            rig_control(&mut port, &mut control, RigCommand::Stop, opts.time_scale)?;
            std::thread::sleep(Duration::from_millis(500));
            exits.push("the run overran its wall-time budget and was stopped".into());
            break;
        }
        quiet.sleep(Duration::from_millis(20));
    }
    let wall_s = start.elapsed().as_secs_f64();
    let mut summaries = [Value::Null, Value::Null];
    for (i, (name, c)) in children.0.iter_mut().enumerate() {
        if let Ok(None) = c.try_wait() {
            let _ = c.kill();
        }
        let status = c.wait()?;
        exits.push(format!("{name}: {status}"));
        if let Some(out) = c.stdout.take() {
            for line in std::io::BufReader::new(out).lines().map_while(|l| l.ok()) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    summaries[i] = v;
                }
            }
        }
    }
    stop.store(true, Ordering::Release);
    let round_trip = mon
        .join()
        .map_err(|_| anyhow::anyhow!("the bus monitor panicked"))??;
    rec_stop.store(true, Ordering::Relaxed);
    let recording = rec_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the telemetry recorder panicked"))??;
    let cleanup = crate::telemetry::cleanup(&iox_dir)
        .map(|c| format!("{c:?}"))
        .unwrap_or_else(|e| format!("cleanup failed: {e}"));
    let bus = seen.lock().expect("bus log").clone();
    let [plant, controller] = summaries;
    Ok(ProcessRun {
        plant,
        controller,
        exits,
        bus,
        wall_s,
        interrupted: interrupted.load(Ordering::SeqCst),
        recording,
        cleanup,
        round_trip,
        rig_policy,
    })
}

/// Bus load figures of a run: frames per simulated second and the share of a 500 kbit/s and a
/// 1 Mbit/s bus at full rate (time scale 1), without and with worst-case bit stuffing.
pub fn bus_load(log: &BusLog, sim_s: f64) -> Value {
    let frames: u64 = log.frames.values().sum();
    let per_s = frames as f64 / sim_s.max(1e-9);
    let typical_bits = log.bits as f64 / sim_s.max(1e-9);
    let worst_bits = per_s * 135.0;
    json!({
        "frames": frames,
        "frames_per_sim_s": per_s,
        "by_message": log.frames,
        "load_500k_typical": typical_bits / 500e3,
        "load_500k_worst": worst_bits / 500e3,
        "load_1m_typical": typical_bits / 1e6,
        "load_1m_worst": worst_bits / 1e6,
    })
}

/// Runs the processes, evaluates the recorded trace like `rig sim` and writes the run folder.
pub fn run_and_report(
    scenario_path: &Path,
    s: &Scenario,
    opts: &RunOptions,
) -> Result<crate::experiment::RunReport> {
    let mut pr = run_processes(scenario_path, s, opts)?;
    // The controller publishes its own ĉ1; the recorder, given the true c1, traces κ = ĉ1 / c1.
    let rows = std::mem::take(&mut pr.recording.trace);
    let counts = pr.recording.counts;
    // The same scenario in-process, for the HIL-vs-simulation comparison of the jumps.
    let mut sim_rows = Vec::new();
    crate::sim::simulate(s, &crate::sim::SimOptions { decimation: 10 }, |r| {
        sim_rows.push(*r)
    });
    let scale = crate::theory::ClosedLoop {
        motor: s.motor,
        drive: s.drive,
        w_ref: s.speed_ref.initial,
        kappa: s.kappa.initial,
    }
    .torque_scale();
    let cfg = crate::analysis::JumpConfig::default();
    let hil_jumps = crate::analysis::detect_jumps(&rows, scale, &cfg);
    let sim_jumps = crate::analysis::detect_jumps(&sim_rows, scale, &cfg);
    let jump_compare: Vec<Value> = hil_jumps
        .iter()
        .zip(&sim_jumps)
        .map(|(h, m)| json!({"direction": h.direction, "hil_load_nm": h.load_nm, "sim_load_nm": m.load_nm, "relative_difference": (h.load_nm - m.load_nm).abs() / m.load_nm.abs()}))
        .collect();
    let extra = json!({
        "telemetry": {
            "plant_received": counts.plant_received, "plant_lost": counts.plant_lost,
            "controller_received": counts.controller_received, "controller_lost": counts.controller_lost,
            "out_of_order": counts.plant_out_of_order + counts.controller_out_of_order,
            "cleanup": pr.cleanup,
        },
        "hil_vs_sim": {"hil_jumps": hil_jumps.len(), "sim_jumps": sim_jumps.len(), "jumps": jump_compare},
        "plant": pr.plant,
        "controller": pr.controller,
        "exits": pr.exits,
        "bus": bus_load(&pr.bus, s.duration),
        "bus_log_dropped": pr.bus.dropped,
        // Wall time from a command on the bus to the first feedback that echoes it, on the kernel's
        // receive times of the two frames. A free-running
        // plant takes a command at its next step and reports at its next feedback instant, so
        // this includes up to one plant period plus one feedback period (wall); in lockstep the
        // plant answers at once, and the controller's own figure (`controller.round_trip_us`)
        // adds its send and receive.
        "can_round_trip_us": pr.round_trip.hist.to_json(),
        "lockstep": opts.node_args.iter().any(|a| a == "--lockstep"),
        "rig_policy": pr.rig_policy.0,
        "rig_started_under": pr.rig_policy.1,
        "wall_s": pr.wall_s,
        "time_scale": opts.time_scale,
        "interrupted": pr.interrupted,
    });
    let mut report = crate::experiment::evaluate(s, "bus", &rows, extra);
    // A babbling source on the command id is no part of the scenario: the plant went to its
    // safe state, and the run did not complete as the experiment it describes.
    if let Some(t) = report.extra["plant"]["command_guard"]["babbling_at"].as_f64() {
        report.mark_incomplete(format!(
            "the plant detected a babbling source on the command id at t = {t:.4} s (simulated) and went to its safe state"
        ));
    }
    crate::output::write_run(&opts.out, &report, &rows)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ifoc_protocol::{CurrentCommand, SpeedFeedback};

    fn command(sender: &mut ifoc_protocol::E2eSender) -> ifoc_protocol::Frame {
        let mut f = codec()
            .encode(&Message::CurrentCommand(CurrentCommand {
                slip: 1.0,
                id: 4.0,
                iq: 1.0,
            }))
            .frame;
        sender.stamp(&mut f).unwrap();
        f
    }

    fn feedback(echo: u8) -> ifoc_protocol::Frame {
        codec()
            .encode(&Message::SpeedFeedback(SpeedFeedback {
                speed: 100.0,
                plant_time: 0.0,
                cmd_echo: echo,
            }))
            .frame
    }

    #[test]
    fn housekeeping_wakes_in_the_middle_of_a_control_period() {
        let ms = 1_000_000i64;
        let q = QuietPhase::new(Duration::from_millis(10));
        let last = 1_000_000 * ms;
        let at = |now_after: i64, at_least_ms: u64| {
            q.next_quiet(last, last + now_after, Duration::from_millis(at_least_ms))
        };
        // The next mid-period instant that is far enough away.
        assert_eq!(at(ms / 10, 1), Some(last + 5 * ms));
        assert_eq!(at(2 * ms, 5), Some(last + 15 * ms));
        assert_eq!(at(0, 5), Some(last + 5 * ms));
        assert_eq!(at(0, 20), Some(last + 25 * ms));
        assert_eq!(at(33 * ms, 5), Some(last + 45 * ms));
        for now_after in (0..500).map(|i| i * 337_000) {
            for at_least in [1, 5, 20] {
                let t = at(now_after, at_least).unwrap();
                assert!(t >= last + now_after + at_least as i64 * ms);
                assert!(t < last + now_after + at_least as i64 * ms + 10 * ms);
                assert_eq!((t - last).rem_euclid(10 * ms), 5 * ms);
            }
        }
        // No command yet, or none for a second: plain sleeping.
        assert_eq!(q.next_quiet(0, last, Duration::from_millis(5)), None);
        assert_eq!(at(1_001 * ms, 5), None);
    }

    #[test]
    fn the_monitor_pairs_each_command_with_the_first_feedback_that_echoes_it() {
        let mut m = RoundTripMonitor::default();
        let mut tx = codec().sender(MessageKind::CurrentCommand);
        // 40 commands (the counter wraps twice), each answered 250 µs later, then a repeat of
        // the same echo 10 ms later that answers nothing new.
        for k in 0..40i64 {
            let c = command(&mut tx);
            let echo = crate::cantool::alive_counter(MessageKind::CurrentCommand, &c);
            let t = 1_000_000 + k * 20_000_000;
            m.on_frame(&c, t);
            m.on_frame(&feedback(echo), t + 250_000);
            m.on_frame(&feedback(echo), t + 10_250_000);
        }
        assert_eq!(m.hist.count(), 40);
        assert_eq!(m.hist.quantile_us(0.5), Some(251.0));
        assert_eq!(m.hist.max_ns(), 250_000);
    }

    #[test]
    fn a_feedback_before_any_command_measures_nothing() {
        let mut m = RoundTripMonitor::default();
        m.on_frame(&feedback(3), 5_000);
        assert_eq!(m.hist.count(), 0);
    }
}
