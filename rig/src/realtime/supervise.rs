//! `rig run`: a scenario on real processes over a real bus.
//!
//! The rig starts the `plant` and `controller` processes (the binaries next to its own), waits
//! until both announce `Ready` on the bus, sends `Start`, watches their status frames and records
//! the raw bus as a candump log, and stops them at the end or on a signal. A guard kills any child
//! still running when the rig returns, whatever the path out. Then it evaluates the recorded
//! trace exactly as `rig sim` does and adds what only a real run has: the jump loads against the
//! in-process engine on the same scenario, wake-up latency percentiles, deadline misses,
//! receive counters and the bus load.

use crate::experiment::bus::{BusBusy, BusEvent, Transport};
use crate::experiment::scenario::Scenario;
use crate::realtime::bus_monitor::{
    bus_load, monitor, BusLoad, BusLog, QuietPhase, RoundTripMonitor,
};
use crate::realtime::gateway::GatewaySummary;
use crate::realtime::socketcan::SocketCanBus;
use anyhow::{bail, Context, Result};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{Message, MessageKind, NodeState, RigCommand, RigControl};
use serde::Serialize;
use serde_json::json;
use std::io::BufRead;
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
    /// The real-time settings of the node processes and the gateway (the CPU is not passed on:
    /// each process is pinned, if at all, by its own flags).
    pub rt: RtRequest,
    /// Lockstep: the plant integrates one control period per command and answers it at once.
    pub lockstep: bool,
    /// Output folder.
    pub out: PathBuf,
    /// The controller's CAN interface when the scenario's bus faults or bitrate put `rig gateway` between
    /// the plant (on `bus`) and the controller (on this one).
    pub controller_bus: String,
    /// One side is a real device on its own bus (`--external plant|controller`): `rig bridge`
    /// plays that side's node for it.
    pub external: Option<ExternalDevice>,
}

/// A real device as one side of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct ExternalDevice {
    /// The side it plays.
    pub role: crate::experiment::device::DeviceRole,
    /// Its profile.
    pub profile: PathBuf,
    /// Its bus.
    pub device_bus: String,
    /// Whether the rig transmits to it.
    pub arm: bool,
}

/// The trace columns a run against a real plant cannot measure: the rotor fluxes and the
/// electrical torque are the device's inside. Their cells stay empty (CSV) and no check reads
/// them; the load column is the scenario's prescription, not a measurement.
pub const UNMEASURED_WITH_EXTERNAL_PLANT: &[&str] = &["x1_wb", "x2_wb", "t_e_nm"];

/// The trace columns a run against a real controller cannot measure: its PI integral is the
/// device's inside. The speed reference and κ are the scenario's prescriptions for it.
pub const UNMEASURED_WITH_EXTERNAL_CONTROLLER: &[&str] = &["integral_rad"];

/// The columns a run with `external` cannot measure.
pub fn unmeasured(external: Option<&ExternalDevice>) -> &'static [&'static str] {
    use crate::experiment::device::DeviceRole;
    match external.map(|e| e.role) {
        None => &[],
        Some(DeviceRole::Plant) => UNMEASURED_WITH_EXTERNAL_PLANT,
        Some(DeviceRole::Controller) => UNMEASURED_WITH_EXTERNAL_CONTROLLER,
    }
}

/// What a scenario asks that a run against a real device cannot do, checked before anything
/// starts; returns the profile and how many of the frames the rig relays make one of the
/// device's periods (commands to a plant, feedback to a controller).
pub fn check_external(
    s: &Scenario,
    opts: &RunOptions,
    ext: &ExternalDevice,
) -> Result<(crate::experiment::device::DeviceProfile, u64)> {
    use crate::experiment::device::{DeviceProfile, DeviceRole};
    let profile = DeviceProfile::from_file(&ext.profile).map_err(|e| anyhow::anyhow!("{e}"))?;
    let side = match ext.role {
        DeviceRole::Plant => "plant",
        DeviceRole::Controller => "controller",
    };
    if profile.role != ext.role {
        bail!(
            "--external {side}: profile {} ({}) is of a device that plays the {}",
            profile.name,
            ext.profile.display(),
            if profile.role == DeviceRole::Plant {
                "plant"
            } else {
                "controller"
            }
        );
    }
    if ext.device_bus == opts.bus || (needs_gateway(s) && ext.device_bus == opts.controller_bus) {
        bail!(
            "--device-bus {} is one of the rig's own buses: the device speaks its own message set on a bus of its own",
            ext.device_bus
        );
    }
    if opts.lockstep {
        bail!("--lockstep with --external {side}: a real device answers on its own schedule, not once per command");
    }
    for f in &s.faults {
        if f.kind == crate::experiment::scenario::FaultKind::KillProcess
            && f.target
                .as_ref()
                .and_then(crate::experiment::scenario::FaultTarget::process)
                .is_some_and(|n| n.name() == side)
        {
            bail!(
                "fault kill_process at t = {} s targets the {side}, which is a real device with --external {side}: the rig cannot kill it (target the other side, or run without --external)",
                f.at
            );
        }
    }
    crate::experiment::checks::Evaluator::new(s)
        .unmeasured(unmeasured(Some(ext)))
        .map_err(|e| anyhow::anyhow!("with --external {side}: {e}"))?;
    let period_of = |at: usize| profile.message_of(at).map(|m| m.period).unwrap_or(0.0);
    let whole = |rig_wall: f64, device: f64, what: &str, rate: (&str, f64)| -> Result<u64> {
        let every = (device / rig_wall).round();
        if every < 1.0 || (every * rig_wall - device).abs() > 0.01 * device {
            bail!(
                "the {what} period at this time scale is {:.3} ms of wall time ({} {} × time scale {}), the device's is {:.3} ms ({}): the device's period must be a whole number of the rig's; change rates.{} or --time-scale",
                rig_wall * 1e3,
                rate.0,
                rate.1,
                opts.time_scale,
                device * 1e3,
                profile.name,
                rate.0
            );
        }
        Ok(every as u64)
    };
    let control_wall = 1.0 / (s.rates.control_hz * opts.time_scale);
    let commands = period_of(profile.i_q.at.message);
    let every = match ext.role {
        DeviceRole::Plant => whole(
            control_wall,
            commands,
            "controller's",
            ("control_hz", s.rates.control_hz),
        )?,
        DeviceRole::Controller => {
            // Its commands come at the control rate the plant's guard expects.
            if (commands - control_wall).abs() > 0.01 * control_wall {
                bail!(
                    "the device sends a command every {:.3} ms ({}), the scenario's control period at this time scale is {:.3} ms of wall time (control_hz {} × time scale {}): the plant's command guard expects the latter; change rates.control_hz or --time-scale",
                    commands * 1e3,
                    profile.name,
                    control_wall * 1e3,
                    s.rates.control_hz,
                    opts.time_scale
                );
            }
            whole(
                1.0 / (s.rates.feedback_hz * opts.time_scale),
                period_of(profile.speed.at.message),
                "plant's feedback",
                ("feedback_hz", s.rates.feedback_hz),
            )?
        }
    };
    Ok((profile, every))
}

/// The real-time settings `rig run` asks of the processes it starts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// SCHED_FIFO priority (1–99).
    pub fifo_priority: Option<u8>,
    /// Lock the processes' memory.
    pub lock_memory: bool,
}

impl RtRequest {
    /// The flags of the `plant`, `controller` and `rig gateway` processes that ask for these
    /// settings: the one place the typed settings become a child's arguments.
    pub fn flags(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(p) = self.fifo_priority {
            v.extend(["--rt-priority".to_string(), p.to_string()]);
        }
        if self.lock_memory {
            v.push("--lock-memory".into());
        }
        v
    }
}

impl RunOptions {
    /// The node processes' flags for these options: real-time settings and lockstep.
    fn node_flags(&self) -> Vec<String> {
        let mut v = self.rt.flags();
        if self.lockstep {
            v.push("--lockstep".into());
        }
        v
    }
}

/// Whether a run of `s` puts `rig gateway` between the nodes: when it has bus faults or a
/// bitrate (the wire model).
pub fn needs_gateway(s: &Scenario) -> bool {
    crate::realtime::gateway::GatewaySetup::needed(s)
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
    h.write_i64(crate::realtime::rt::realtime_ns());
    let v = h.finish();
    ((v ^ (v >> 32)) as u32).max(1)
}

/// How long `rig run` listens before it starts anything. A node waiting for its Start announces
/// `Ready` every 100 ms of wall time, whatever the time scale, so 300 ms hears at least two of
/// those; a running loop sends a command every 1 ms of simulated time, so it is heard at any time
/// scale above 1/300 (and its status every 100 ms of simulated time on top).
pub const BUSY_LISTEN: Duration = Duration::from_millis(300);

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

/// The signals that stop a run in order: SIGINT (Ctrl-C), SIGTERM and SIGHUP. The first one
/// is recorded and the run stops as at its end (the nodes get `Stop`, the recording and the bus
/// log are closed, the results folder is written, marked incomplete); a second one ends the
/// rig at once (exit 4), and the nodes with it ([`crate::realtime::node_process::die_with_parent`]).
pub struct Interruption {
    caught: Arc<std::sync::atomic::AtomicUsize>,
    any: Arc<AtomicBool>,
    ids: Vec<signal_hook::SigId>,
}

impl Interruption {
    /// Installs the handlers (until dropped).
    pub fn register() -> Result<Self> {
        use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
        let caught = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let any = Arc::new(AtomicBool::new(false));
        let mut ids = Vec::new();
        for sig in [SIGINT, SIGTERM, SIGHUP] {
            // Checked before the flag is set: only a second signal ends the rig at once.
            ids.push(signal_hook::flag::register_conditional_shutdown(
                sig,
                i32::from(crate::experiment::exit::INCOMPLETE),
                Arc::clone(&any),
            )?);
            ids.push(signal_hook::flag::register_usize(
                sig,
                Arc::clone(&caught),
                sig as usize,
            )?);
            ids.push(signal_hook::flag::register(sig, Arc::clone(&any))?);
        }
        Ok(Interruption { caught, any, ids })
    }

    /// The signal that interrupted the run, if one did.
    pub fn caught(&self) -> Option<&'static str> {
        use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
        if !self.any.load(Ordering::SeqCst) {
            return None;
        }
        Some(match self.caught.load(Ordering::SeqCst) as i32 {
            SIGINT => "SIGINT",
            SIGTERM => "SIGTERM",
            SIGHUP => "SIGHUP",
            _ => "a signal",
        })
    }
}

impl Drop for Interruption {
    fn drop(&mut self) {
        for id in self.ids.drain(..) {
            signal_hook::low_level::unregister(id);
        }
    }
}

/// The run's iceoryx2 state folder ([`crate::realtime::telemetry::runs_root`]): removed, with its
/// shared-memory segments, whatever the way out of [`run_processes`].
struct StateDir(PathBuf);

impl StateDir {
    /// Removes the folder and the run's segments; what was removed.
    fn remove(&self) -> std::io::Result<crate::realtime::telemetry::CleanupReport> {
        let r = crate::realtime::telemetry::cleanup(&self.0)?;
        if self.0.exists() {
            std::fs::remove_dir_all(&self.0)?;
        }
        Ok(r)
    }
}

impl Drop for StateDir {
    fn drop(&mut self) {
        let _ = self.remove();
    }
}

/// How long the nodes have to stop by themselves after the rig's `Stop` (wall time) before the
/// rig kills them.
const STOP_GRACE: Duration = Duration::from_secs(5);

/// The outcome of the processes of one run.
#[derive(Debug, Clone)]
pub struct ProcessRun {
    /// Each node's final summary (none if it printed none it could be read as).
    pub plant: Option<crate::realtime::node_process::NodeSummary>,
    /// The controller's.
    pub controller: Option<crate::realtime::node_process::NodeSummary>,
    /// With bus faults or a bitrate: the gateway's interfaces, what the controller-side
    /// monitor saw and the gateway's summary.
    pub gateway: Option<GatewayFigures>,
    /// Exit statuses, as text.
    pub exits: Vec<String>,
    /// What the bus monitor saw.
    pub bus: BusLog,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// The run identity.
    pub run_id: u32,
    /// The clock of the run's files: the UNIX time of the rig's `Start`, and wall seconds per
    /// simulated second.
    pub time_base: crate::experiment::trace::TimeBase,
    /// The signal that interrupted the run (`SIGINT`, `SIGTERM`, `SIGHUP`), if one did.
    pub interrupted: Option<&'static str>,
    /// Why the run did not complete, one line each: a node that died without a `kill_process`
    /// fault scheduling it, an interruption, the wall-time budget. Empty: the processes ran to
    /// the end (the trace's coverage is checked on top, by `experiment::checks::Evaluator`).
    pub incomplete: Vec<String>,
    /// When the scenario's `kill_process` fault killed the plant (simulated s), if it did.
    pub plant_killed_at: Option<f64>,
    /// The telemetry recorded (counts and trace rows).
    pub recording: crate::realtime::telemetry::Recording,
    /// What removing the run's iceoryx2 files did.
    pub cleanup: String,
    /// The run's iceoryx2 state folder (gone after the run) and the prefix of its segments in
    /// `/dev/shm`.
    pub state: (PathBuf, String),
    /// The state of dead runs found at the start and removed.
    pub stale_runs: Vec<crate::realtime::telemetry::StaleRun>,
    /// Command-to-feedback times as the bus monitor saw them.
    pub round_trip: RoundTripMonitor,
    /// The scheduling policy of the rig's own threads (monitor, recorder, supervision), and
    /// the real-time policy it was started with and left, if any.
    pub rig_policy: (String, Option<String>),
    /// With a real plant: the frames seen on the device's bus (`bus-device.log`).
    pub device_bus_frames: Option<u64>,
}

/// Starts both nodes on `opts.bus`, runs the scenario `s` (a file's, a campaign case's or a
/// sweep point's alike: the nodes are given their resolved setups, `plant.json` and
/// `controller.json` in `dir`) and stops them, writing `bus.log` and `telemetry.mcap` into
/// `dir`. A `kill_process` fault of the scenario is carried
/// out by the rig at its simulated time. A signal of [`Interruption`] stops the run in order.
pub fn run_processes(
    s: &Scenario,
    opts: &RunOptions,
    dir: &Path,
    signals: &Interruption,
) -> Result<ProcessRun> {
    // The rig's own threads never compete with the nodes' loops: whatever policy the rig was
    // started with, it and every thread and process it starts from here run SCHED_OTHER (the
    // nodes take their own priority, `--rt-priority`).
    let left = crate::realtime::rt::drop_realtime().map_err(|e| anyhow::anyhow!(e))?;
    if let Some(p) = &left {
        eprintln!("rig run: started under {p}; its own threads run SCHED_OTHER, the nodes take --rt-priority");
    }
    let rig_policy = (crate::realtime::rt::thread_policy(), left);
    // Nothing starts on a bus another run (or a stray node) is using.
    ensure_bus_idle(&opts.bus, BUSY_LISTEN)?;
    // What dead runs left behind (a rig killed before it could clean up) goes first.
    let runs_root = crate::realtime::telemetry::runs_root();
    let stale_runs =
        crate::realtime::telemetry::cleanup_stale_runs(&runs_root).with_context(|| {
            format!(
                "cannot remove the state of dead runs in {}",
                runs_root.display()
            )
        })?;
    for r in &stale_runs {
        eprintln!(
            "rig run: removed what a dead run (rig pid {}) left: {} shared-memory segments, {} iceoryx2 files ({})",
            r.owner.pid,
            r.removed.shm_segments,
            r.removed.files,
            r.dir.display()
        );
    }
    // A real device: what the scenario asks is checked against it before anything starts.
    let external = match &opts.external {
        Some(ext) => {
            let (_, every) = check_external(s, opts, ext)?;
            crate::realtime::device::ListenSocket::open(&ext.device_bus)?;
            Some((ext.clone(), every))
        }
        None => None,
    };
    let gateway = needs_gateway(s);
    if gateway {
        if opts.controller_bus == opts.bus {
            bail!(
                "the scenario has bus faults or a bitrate, which `rig run` applies in `rig gateway` between two interfaces: the controller's (--controller-bus) must differ from the plant's ({})",
                opts.bus
            );
        }
        ensure_bus_idle(&opts.controller_bus, BUSY_LISTEN)?;
    }
    let controller_bus = if gateway {
        &opts.controller_bus
    } else {
        &opts.bus
    };
    let run_id = random_run_identity();
    let mut control = codec().sender(MessageKind::RigControl).for_run(run_id);
    let mut port = SocketCanBus::open(&opts.bus)?;
    // The control port only sends: with no filter the kernel would queue it a copy of every
    // frame on the bus, which nothing reads.
    port.set_filters(&[])?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    let seen = Arc::new(Mutex::new(BusLog::default()));
    let quiet = Arc::new(QuietPhase::new(Duration::from_secs_f64(
        1.0 / s.rates.control_hz / opts.time_scale,
    )));
    let mon = monitor(
        &opts.bus,
        &dir.join("bus.log"),
        Arc::clone(&stop),
        Arc::clone(&seen),
        Arc::clone(&quiet),
    )?;
    // With a gateway, the controller's side is logged too: the two logs show what the faults
    // dropped, altered or delayed.
    let seen_controller_side = Arc::new(Mutex::new(BusLog::default()));
    let mon_controller_side = if gateway {
        Some(monitor(
            controller_bus,
            &dir.join("bus-controller.log"),
            Arc::clone(&stop),
            Arc::clone(&seen_controller_side),
            Arc::clone(&quiet),
        )?)
    } else {
        None
    };
    // The recorder subscribes before the nodes start publishing.
    let run_name = format!("{}-{:08x}", std::process::id(), run_id);
    let owner = crate::realtime::telemetry::RunOwner::current()?;
    let state = StateDir(runs_root.join(owner.folder_name()));
    let iox_dir = state.0.clone();
    let tcfg = crate::realtime::telemetry::TelemetryConfig::new(&iox_dir, &run_name);
    let shm_prefix = tcfg
        .prefix()
        .with_context(|| format!("cannot create {}", iox_dir.display()))?;
    // The device's bus is recorded as it is: every frame, the device's own message set.
    let device_log = match &external {
        Some((ext, _)) => Some(crate::realtime::device::log_bus(
            &ext.device_bus,
            &dir.join("bus-device.log"),
            Arc::clone(&stop),
        )?),
        None => None,
    };
    let clock = crate::realtime::telemetry::McapClock::on_bus(1.0 / opts.time_scale);
    let ropts = crate::realtime::telemetry::RecorderOptions {
        mcap: Some(dir.join("telemetry.mcap")),
        mcap_clock: clock.clone(),
        trace: Some(crate::realtime::telemetry::TraceOptions {
            // A real plant's samples are its speed reports, each one kept.
            decimation: if external
                .as_ref()
                .is_some_and(|(e, _)| e.role == crate::experiment::device::DeviceRole::Plant)
            {
                1
            } else {
                (s.rates.plant_hz / 1000.0).round().max(1.0) as u64
            },
            u2_0: s.drive.u2_0,
            c1: s.motor.c1,
        }),
        ..Default::default()
    };
    let rec_stop = Arc::new(AtomicBool::new(false));
    // iceoryx2 ports live on the thread that made them: the recorder is opened in its thread,
    // and this returns once its subscribers exist.
    let rec_thread = {
        let stop = Arc::clone(&rec_stop);
        let quiet = Arc::clone(&quiet);
        crate::realtime::telemetry::Recorder::spawn(
            std::thread::Builder::new(),
            tcfg,
            ropts,
            move |mut recorder| -> Result<crate::realtime::telemetry::Recording> {
                recorder.run_until_with(&stop, |d| quiet.sleep(d))?;
                Ok(recorder.finish()?)
            },
        )?
    };
    // Started from this thread, which waits for them: a node's parent-death signal comes when
    // the thread that started it ends.
    let mut children = Children(Vec::new());
    // Each node is given its own setup, resolved here once: the controller's holds no motor
    // parameter. Kept in the run folder, so the report shows what each node was told.
    let resolved = crate::experiment::nodes::resolve(s);
    let setups = [
        ("plant", serde_json::to_string_pretty(&resolved.plant)?),
        (
            "controller",
            serde_json::to_string_pretty(&resolved.controller)?,
        ),
    ];
    for (name, text) in &setups {
        let p = dir.join(format!("{name}.json"));
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
    }
    // The gateway first: the nodes' Ready and the rig's Start pass through it.
    let mut gw = Children(Vec::new());
    if gateway {
        let setup = dir.join("gateway.json");
        std::fs::write(
            &setup,
            serde_json::to_string_pretty(&crate::realtime::gateway::GatewaySetup::of(s))?,
        )
        .with_context(|| format!("cannot write {}", setup.display()))?;
        let exe = std::env::current_exe().context("cannot find the rig executable")?;
        let mut cmd = Command::new(exe);
        cmd.arg("gateway")
            .args(["--plant-side", &opts.bus])
            .args(["--controller-side", controller_bus])
            .arg("--setup")
            .arg(&setup)
            .args(["--run-id", &run_id.to_string()])
            .args(["--time-scale", &opts.time_scale.to_string()])
            .args(["--parent-pid", &std::process::id().to_string()])
            .args(opts.rt.flags());
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("cannot start rig gateway")?;
        let mut line = String::new();
        if let Some(out) = child.stdout.as_mut() {
            // One line, read byte by byte: the summary that follows at the end stays unread.
            let mut b = [0u8; 1];
            while std::io::Read::read(out, &mut b).unwrap_or(0) == 1 && b[0] != b'\n' {
                line.push(char::from(b[0]));
            }
        }
        if line.trim() != "ready" {
            let st = child.wait()?;
            bail!("rig gateway did not start ({st}); see its message above");
        }
        tracing::info!(pid = child.id(), plant_side = %opts.bus, controller_side = %controller_bus, "gateway started");
        gw.0.push(("gateway".into(), child));
    }
    for name in ["plant", "controller"] {
        let bus = if name == "controller" {
            controller_bus
        } else {
            &opts.bus
        };
        let bridged = external.as_ref().filter(|(e, _)| {
            (e.role == crate::experiment::device::DeviceRole::Plant) == (name == "plant")
        });
        let mut cmd = match bridged {
            Some((ext, every)) => {
                let exe = std::env::current_exe().context("cannot find the rig executable")?;
                let mut c = Command::new(exe);
                c.arg("bridge")
                    .args(["--role", name])
                    .arg("--profile")
                    .arg(&ext.profile)
                    .args(["--device-bus", &ext.device_bus])
                    .args(["--every", &every.to_string()]);
                if ext.arm {
                    c.arg("--arm");
                }
                c
            }
            None => Command::new(node_binary(name)?),
        };
        cmd.arg("--setup")
            .arg(dir.join(format!("{name}.json")))
            .args(["--bus", bus])
            .args(["--run-id", &run_id.to_string()])
            .args(["--time-scale", &opts.time_scale.to_string()])
            .args(["--parent-pid", &std::process::id().to_string()])
            .args(opts.node_flags());
        cmd.arg("--telemetry-dir")
            .arg(&iox_dir)
            .args(["--run-name", &run_name]);
        // A process group of their own: a Ctrl-C at the terminal reaches the rig alone, which
        // stops the nodes in order.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {name}"))?;
        tracing::info!(node = name, pid = child.id(), bus = %bus, "node started");
        children.0.push((name.to_string(), child));
    }
    // Both announce Ready before anything starts.
    let ready_deadline = Instant::now() + Duration::from_secs(30);
    let mut started = true;
    loop {
        if signals.caught().is_some() {
            started = false;
            break;
        }
        let s = seen.lock().expect("bus log").clone();
        if s.plant_state == Some(NodeState::Ready) && s.controller_state == Some(NodeState::Ready) {
            break;
        }
        for (name, c) in &mut children.0 {
            if let Some(st) = c.try_wait()? {
                // A real plant that never answered: the bridge said which (above), and the
                // environment lacks the device.
                let bridged = external.as_ref().filter(|(e, _)| {
                    (e.role == crate::experiment::device::DeviceRole::Plant) == (name == "plant")
                });
                if let (Some((ext, _)), Some(3)) = (bridged, st.code()) {
                    let profile = crate::experiment::device::DeviceProfile::from_file(&ext.profile)
                        .map_err(|e| anyhow::anyhow!("{e}"))?;
                    return Err(anyhow::Error::new(
                        crate::experiment::device::DeviceSilent {
                            bus: ext.device_bus.clone(),
                            within: crate::realtime::bridge::answer_within(&profile),
                            profile: profile.name,
                        },
                    ));
                }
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
    let sim_now = |start: Instant| start.elapsed().as_secs_f64() * opts.time_scale;
    if started {
        // t = 0 of every file of the run: the MCAP's log times from here, on the clock the
        // kernel stamps the bus logs' frames with.
        clock.start();
        rig_control(&mut port, &mut control, RigCommand::Start, opts.time_scale)?;
        tracing::info!(
            run_id = format_args!("{run_id:08x}"),
            time_scale = opts.time_scale,
            "both nodes Ready; Start sent"
        );
    }
    let wall_budget = Duration::from_secs_f64(s.duration / opts.time_scale * 1.5 + 30.0);
    let kill_at: Vec<(String, f64)> = s
        .faults
        .iter()
        .filter(|f| f.kind == crate::experiment::scenario::FaultKind::KillProcess)
        .filter_map(|f| {
            f.target
                .as_ref()
                .and_then(crate::experiment::scenario::FaultTarget::process)
                .map(|n| (n.name().to_string(), f.at / opts.time_scale))
        })
        .collect();
    let mut exits = Vec::new();
    // Nodes the scenario's faults killed (expected), and nodes that died otherwise (reported).
    let mut scheduled: Vec<(String, f64)> = Vec::new();
    let mut died: Vec<String> = Vec::new();
    let mut stopped: Option<String> = None;
    let note_deaths = |children: &mut Children,
                       scheduled: &[(String, f64)],
                       died: &mut Vec<String>,
                       t_sim: f64| {
        for (name, c) in &mut children.0 {
            let seen_dead = died.iter().any(|d| d.starts_with(name.as_str()));
            let expected = scheduled.iter().any(|(n, _)| n == name);
            if let Ok(Some(st)) = c.try_wait() {
                if !st.success() && !expected && !seen_dead {
                    tracing::error!(node = %name, status = %st, t = t_sim, "died, with no kill_process fault scheduling it");
                    died.push(format!(
                        "{name} died ({st}) at about t = {t_sim:.3} s (simulated), with no kill_process fault scheduling it"
                    ));
                }
            }
        }
    };
    if !started {
        stopped = signals
            .caught()
            .map(|sig| format!("interrupted by {sig} before the start"));
    }
    while started && stopped.is_none() {
        let elapsed = start.elapsed();
        for (who, at) in &kill_at {
            if elapsed.as_secs_f64() >= *at {
                if let Some((_, c)) = children.0.iter_mut().find(|(n, _)| n == who) {
                    if let Ok(None) = c.try_wait() {
                        let _ = c.kill();
                        tracing::warn!(node = %who, t = at * opts.time_scale, "killed by the scenario's kill_process fault");
                        scheduled.push((who.clone(), at * opts.time_scale));
                        exits.push(format!(
                            "{who} killed by the rig at t = {:.3} s (simulated)",
                            at * opts.time_scale
                        ));
                    }
                }
            }
        }
        note_deaths(&mut children, &scheduled, &mut died, sim_now(start));
        note_deaths(&mut gw, &[], &mut died, sim_now(start));
        if let Some(sig) = signals.caught() {
            stopped = Some(format!(
                "interrupted by {sig} at about t = {:.3} s (simulated)",
                sim_now(start)
            ));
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
            stopped = Some(format!(
                "stopped by the wall-time budget ({:.0} s) at about t = {:.3} s (simulated)",
                wall_budget.as_secs_f64(),
                sim_now(start)
            ));
            exits.push("the run overran its wall-time budget and was stopped".into());
            break;
        }
        quiet.sleep(Duration::from_millis(20));
    }
    if stopped.is_some() {
        // The nodes stop at once on `Stop` and print their summaries; what is still running
        // after the grace time is killed below.
        if let Err(e) = rig_control(&mut port, &mut control, RigCommand::Stop, opts.time_scale) {
            eprintln!("rig run: cannot send Stop: {e:#}");
        }
        let grace = Instant::now() + STOP_GRACE;
        while Instant::now() < grace
            && children
                .0
                .iter_mut()
                .any(|(_, c)| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(20));
        }
    } else if started {
        note_deaths(&mut children, &scheduled, &mut died, sim_now(start));
    }
    let wall_s = start.elapsed().as_secs_f64();
    let mut summaries: [Option<crate::realtime::node_process::NodeSummary>; 2] = [None, None];
    for (i, (name, c)) in children.0.iter_mut().enumerate() {
        if let Ok(None) = c.try_wait() {
            let _ = c.kill();
            exits.push(format!(
                "{name} did not stop within {} s of the rig's Stop and was killed",
                STOP_GRACE.as_secs()
            ));
        }
        let status = c.wait()?;
        if status.success() {
            tracing::info!(node = %name, %status, "node ended");
        } else {
            tracing::warn!(node = %name, %status, "node ended");
        }
        exits.push(format!("{name}: {status}"));
        if let Some(out) = c.stdout.take() {
            let lines = std::io::BufReader::new(out).lines().map_while(|l| l.ok());
            summaries[i] = node_summary(name, lines, &mut exits);
        }
    }
    // The gateway ends when its standard input closes, and prints its summary.
    let mut gateway_summary: Option<GatewaySummary> = None;
    for (_, c) in &mut gw.0 {
        drop(c.stdin.take());
        let deadline = Instant::now() + STOP_GRACE;
        while matches!(c.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        if let Ok(None) = c.try_wait() {
            let _ = c.kill();
            exits.push("gateway did not end when told and was killed".into());
        }
        let status = c.wait()?;
        exits.push(format!("gateway: {status}"));
        if let Some(out) = c.stdout.take() {
            // Its summary is its last line; one that looks like one but does not read is noted.
            for line in std::io::BufReader::new(out).lines().map_while(|l| l.ok()) {
                if !line.trim_start().starts_with('{') {
                    continue;
                }
                match serde_json::from_str::<GatewaySummary>(&line) {
                    Ok(v) => gateway_summary = Some(v),
                    Err(e) => exits.push(format!("gateway: its summary does not read: {e}")),
                }
            }
        }
    }
    stop.store(true, Ordering::Release);
    let round_trip = mon
        .join()
        .map_err(|_| anyhow::anyhow!("the bus monitor panicked"))??;
    if let Some(m) = mon_controller_side {
        m.join()
            .map_err(|_| anyhow::anyhow!("the controller-side bus monitor panicked"))??;
    }
    let device_bus_frames = match device_log {
        Some(h) => Some(
            h.join()
                .map_err(|_| anyhow::anyhow!("the device's bus logger panicked"))??,
        ),
        None => None,
    };
    rec_stop.store(true, Ordering::Relaxed);
    let recording = rec_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the telemetry recorder panicked"))??;
    let cleanup = state
        .remove()
        .map(|c| format!("{c:?}"))
        .unwrap_or_else(|e| format!("cleanup failed: {e}"));
    let bus = seen.lock().expect("bus log").clone();
    let [plant, controller] = summaries;
    let mut incomplete = died;
    incomplete.extend(stopped);
    let controller_side = gateway.then(|| {
        let b = seen_controller_side.lock().expect("bus log").clone();
        ControllerSide {
            interface: controller_bus.to_string(),
            by_message: b.frames,
            bus_log_dropped: b.dropped,
        }
    });
    Ok(ProcessRun {
        run_id,
        time_base: clock.time_base(),
        plant,
        controller,
        gateway: gateway.then(|| GatewayFigures {
            plant_side: opts.bus.clone(),
            controller_side,
            summary: gateway_summary,
        }),
        exits,
        bus,
        wall_s,
        interrupted: signals.caught(),
        incomplete,
        plant_killed_at: scheduled
            .iter()
            .find(|(n, _)| n == "plant")
            .map(|(_, t)| *t),
        recording,
        cleanup,
        state: (iox_dir, shm_prefix),
        stale_runs,
        round_trip,
        rig_policy,
        device_bus_frames,
    })
}

/// The start of the line `experiment::checks::Evaluator` gives a trace that ends before the scenario.
const TRACE_ENDS_EARLY: &str = "the trace ends at t = ";

/// Coverage when the scenario's `kill_process` fault killed the plant at `t_kill`: the motor
/// ends there, and so does the trace (one row per plant sample). The run counts as covering
/// its duration when everything that still existed did: the trace reaches the kill, the
/// controller ran to the scenario's end (its `t_end`) and nothing else cut the run short. Then
/// the trace's "ends before the duration" is no reason for incompleteness; expectations whose
/// window lies after the kill still fail, with nothing to measure.
fn judge_plant_kill(
    report: &mut crate::experiment::checks::RunReport,
    s: &Scenario,
    rows: &[crate::experiment::trace::TraceRow],
    t_kill: f64,
    controller_t_end: Option<f64>,
    other_reasons: bool,
) {
    let slack = crate::experiment::checks::coverage_slack(s, rows);
    let reaches_kill = rows.last().is_some_and(|r| r.t >= t_kill - slack);
    let controller_ran = controller_t_end.is_some_and(|t| t >= s.duration - slack);
    let note = format!(
        "the plant was killed by the scenario at t = {t_kill:.3} s: the trace (the motor's) covers up to it ({}), the controller up to t = {} s",
        if reaches_kill { "it does" } else { "it does not" },
        controller_t_end.map_or("(no summary)".into(), |t| format!("{t:.3}"))
    );
    report.extra["coverage"] = json!(note);
    if !controller_ran && !other_reasons {
        // The motor's trace may end at the kill; the rest of the run may not.
        report.mark_incomplete(format!(
            "the controller ran to t = {} s, not to the run's end at {} s",
            controller_t_end.map_or("(no summary)".into(), |t| format!("{t:.3}")),
            s.duration
        ));
        return;
    }
    if !reaches_kill || other_reasons {
        return;
    }
    let v = &mut report.validity;
    v.incomplete.retain(|r| !r.starts_with(TRACE_ENDS_EARLY));
    v.complete = v.incomplete.is_empty();
    report.passed = report.validity.ok() && report.expectations.iter().all(|e| e.pass);
}

/// What only a bus run has, beside the checks every run gets: the report's `extra`.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct BusRunFigures {
    /// The telemetry recorded and the clean-up of its shared memory.
    pub telemetry: TelemetryFigures,
    /// The jumps of this run against those of the same scenario in-process.
    pub hil_vs_sim: HilVsSim,
    /// The plant's summary (none if it printed none that reads).
    pub plant: Option<crate::realtime::node_process::NodeSummary>,
    /// The controller's.
    pub controller: Option<crate::realtime::node_process::NodeSummary>,
    /// Bus faults are applied by `rig gateway` between the plant's and the controller's
    /// interfaces: its interfaces, what the controller-side monitor saw and its summary; none
    /// when the nodes shared one interface and no fault was on the bus.
    pub gateway: Option<GatewayFigures>,
    /// Exit statuses, as text.
    pub exits: Vec<String>,
    /// Frames and the load they put on a bus.
    pub bus: BusLoad,
    /// Frames the bus monitor's queue dropped (missing from the candump log and the counts).
    pub bus_log_dropped: u64,
    /// Wall time from a command on the bus to the first feedback that echoes it, on the
    /// kernel's receive times of the two frames. A free-running plant takes a command at its
    /// next step and reports at its next feedback instant, so this includes up to one plant
    /// period plus one feedback period (wall); in lockstep the plant answers at once, and the
    /// controller's own figure (`controller.round_trip_us`) adds its send and receive.
    pub can_round_trip_us: crate::realtime::node_process::Latency,
    /// Whether the nodes ran in lockstep.
    pub lockstep: bool,
    /// The run identity every frame of the run is protected under (for `rig can … --run-id`).
    pub run_id: u32,
    /// The clock of the run's files: `bus.log` stamps and MCAP log times are
    /// `epoch_unix_ns + t · wall_per_sim_s` for run time t.
    pub time_base: crate::experiment::trace::TimeBase,
    /// The scheduling policy of the rig's own threads.
    pub rig_policy: String,
    /// The real-time policy the rig was started with and left, if any.
    pub rig_started_under: Option<String>,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Whether a signal interrupted the run.
    pub interrupted: bool,
    /// The signal that did.
    pub interrupted_by: Option<&'static str>,
}

/// The gateway of a bus run.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct GatewayFigures {
    /// The plant's interface.
    pub plant_side: String,
    /// What the monitor on the controller's interface saw.
    pub controller_side: Option<ControllerSide>,
    /// The gateway's own summary (none if it printed none that reads).
    pub summary: Option<GatewaySummary>,
}

/// What the bus monitor on the controller's interface saw.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct ControllerSide {
    /// The interface.
    pub interface: String,
    /// Frames by message.
    pub by_message: std::collections::BTreeMap<String, u64>,
    /// Frames its queue dropped.
    pub bus_log_dropped: u64,
}

/// The telemetry of a bus run.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct TelemetryFigures {
    /// Plant samples recorded.
    pub plant_received: u64,
    /// Plant samples lost (gaps in their sequence numbers).
    pub plant_lost: u64,
    /// Controller samples recorded.
    pub controller_received: u64,
    /// Controller samples lost.
    pub controller_lost: u64,
    /// Samples of either stream that came out of order.
    pub out_of_order: u64,
    /// What removing the run's iceoryx2 files did.
    pub cleanup: String,
    /// The run's iceoryx2 state folder (gone after the run).
    pub state_dir: PathBuf,
    /// The prefix of the run's segments in `/dev/shm`.
    pub shm_prefix: String,
    /// The state of dead runs found at the start and removed.
    pub stale_runs_removed: Vec<StaleRunRemoved>,
}

/// A dead run's state removed at the start.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct StaleRunRemoved {
    /// The rig process that owned it.
    pub rig_pid: u32,
    /// Its folder.
    pub dir: PathBuf,
    /// Shared-memory segments removed.
    pub shm_segments: usize,
    /// Files removed.
    pub files: usize,
}

/// The jumps of a bus run against the in-process engine's on the same scenario.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct HilVsSim {
    /// Jumps in the bus run's trace.
    pub hil_jumps: usize,
    /// Jumps in simulation.
    pub sim_jumps: usize,
    /// The jumps pairwise, in order.
    pub jumps: Vec<JumpComparison>,
}

/// One jump over the bus and in simulation.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct JumpComparison {
    /// Up or down (the bus run's).
    pub direction: crate::experiment::analysis::Direction,
    /// The load at the jump over the bus (N·m).
    pub hil_load_nm: f64,
    /// In simulation (N·m).
    pub sim_load_nm: f64,
    /// |hil − sim| / |sim|.
    pub relative_difference: f64,
}

/// Runs the processes with their logs in `dir` and evaluates the recorded trace like `rig sim`:
/// the report and the trace, for the command line to write into the run folder
/// ([`crate::cli::run_folder::run_bus`]). A run that did not complete (see
/// [`ProcessRun::incomplete`]), an interrupted one too, is marked so in its report: it fails,
/// and `rig run` exits 4.
pub fn run_and_evaluate(
    s: &Scenario,
    opts: &RunOptions,
    dir: &std::path::Path,
) -> Result<(
    crate::experiment::checks::RunReport,
    Vec<crate::experiment::trace::TraceRow>,
)> {
    let signals = Interruption::register().context("cannot install the signal handlers")?;
    let mut pr = run_processes(s, opts, dir, &signals)?;
    // The controller publishes its own ĉ1; the recorder, given the true c1, traces κ = ĉ1 / c1.
    let rows = std::mem::take(&mut pr.recording.trace);
    let counts = pr.recording.counts;
    let scale = ifoc_theory::ClosedLoop {
        motor: s.motor,
        drive: s.drive,
        w_ref: s.speed_ref.initial,
        kappa: s.kappa.initial,
    }
    .torque_scale();
    let cfg = crate::experiment::analysis::JumpConfig::default();
    // The same scenario in-process, for the HIL-vs-simulation comparison of the jumps (streamed
    // through the detector: no second trace is held).
    let mut sim_detector = crate::experiment::analysis::StreamingJumps::new(scale, cfg);
    crate::experiment::sim::simulate(
        s,
        &crate::experiment::sim::SimOptions { decimation: 10 },
        |r| sim_detector.push(r),
    );
    let hil_jumps = crate::experiment::analysis::detect_jumps(&rows, scale, &cfg);
    let sim_jumps = sim_detector.finish();
    let jumps = hil_jumps
        .iter()
        .zip(&sim_jumps)
        .map(|(h, m)| JumpComparison {
            direction: h.direction,
            hil_load_nm: h.load_nm,
            sim_load_nm: m.load_nm,
            relative_difference: (h.load_nm - m.load_nm).abs() / m.load_nm.abs(),
        })
        .collect();
    let stale_runs_removed = pr
        .stale_runs
        .iter()
        .map(|r| StaleRunRemoved {
            rig_pid: r.owner.pid,
            dir: r.dir.clone(),
            shm_segments: r.removed.shm_segments,
            files: r.removed.files,
        })
        .collect();
    let figures = BusRunFigures {
        telemetry: TelemetryFigures {
            plant_received: counts.plant_received,
            plant_lost: counts.plant_lost,
            controller_received: counts.controller_received,
            controller_lost: counts.controller_lost,
            out_of_order: counts.plant_out_of_order + counts.controller_out_of_order,
            cleanup: pr.cleanup.clone(),
            state_dir: pr.state.0.clone(),
            shm_prefix: pr.state.1.clone(),
            stale_runs_removed,
        },
        hil_vs_sim: HilVsSim {
            hil_jumps: hil_jumps.len(),
            sim_jumps: sim_jumps.len(),
            jumps,
        },
        plant: pr.plant.clone(),
        controller: pr.controller.clone(),
        gateway: pr.gateway.clone(),
        exits: pr.exits.clone(),
        bus: bus_load(&pr.bus, s.duration),
        bus_log_dropped: pr.bus.dropped,
        can_round_trip_us: crate::realtime::node_process::Latency::of(&pr.round_trip.hist),
        lockstep: opts.lockstep,
        run_id: pr.run_id,
        time_base: pr.time_base,
        rig_policy: pr.rig_policy.0.clone(),
        rig_started_under: pr.rig_policy.1.clone(),
        wall_s: pr.wall_s,
        time_scale: opts.time_scale,
        interrupted: pr.interrupted.is_some(),
        interrupted_by: pr.interrupted,
    };
    let events = [&figures.plant, &figures.controller]
        .into_iter()
        .flatten()
        .flat_map(|n| n.events.iter().map(|e| (e.t, e.what.as_str())));
    let unmeasured = unmeasured(opts.external.as_ref());
    let mut report = crate::experiment::checks::evaluate_measured(
        s,
        crate::experiment::checks::RunMode::Bus,
        &rows,
        events,
        unmeasured,
        serde_json::to_value(&figures).context("cannot write the run's figures")?,
    )
    .map_err(anyhow::Error::msg)?;
    // A real device: a run the rig only listened to is no experiment, and a device trip other
    // than the node's own safe state cut it short.
    if let Some(ext) = &opts.external {
        let node = match ext.role {
            crate::experiment::device::DeviceRole::Plant => &figures.plant,
            crate::experiment::device::DeviceRole::Controller => &figures.controller,
        };
        let device = node.as_ref().and_then(|p| p.device.as_ref());
        if !ext.arm {
            report.mark_incomplete(format!(
                "listen-only: the rig sent nothing to the device ({} frames built, none transmitted); --arm closes the loop",
                device.map_or(0, |d| d.counts.device_frames)
            ));
        }
        match device {
            None => report.mark_incomplete("the bridge to the device reported nothing"),
            Some(d) => {
                if let Some(t) = d.trip.as_ref().filter(|t| {
                    t.cause.is_fault()
                        && t.cause != crate::experiment::device::link::TripCause::CommandLost
                }) {
                    report.mark_incomplete(format!(
                        "the device was put in its safe state at {:.3} s (wall): {:?}, {}",
                        t.at_s, t.cause, t.detail
                    ));
                }
            }
        }
    }
    if let Some(t_kill) = pr.plant_killed_at {
        let controller_t_end = pr.controller.as_ref().map(|c| c.t_end);
        judge_plant_kill(
            &mut report,
            s,
            &rows,
            t_kill,
            controller_t_end,
            !pr.incomplete.is_empty(),
        );
    }
    for why in &pr.incomplete {
        report.mark_incomplete(why.clone());
    }
    // A babbling source on the command id that no fault of the scenario explains (foreign
    // traffic): the plant went to its safe state, and the run did not complete as the
    // experiment it describes. One the scenario's bus faults cause (a babbling fault, a burst
    // of held-back frames after one) is the reaction under test, judged as in simulation.
    let explained = |t: f64| {
        let slack = s.safety.command_timeout.max(0.05) + 10.0 / s.rates.control_hz;
        s.faults
            .iter()
            .filter(|f| crate::experiment::faults::is_bus_fault(f))
            .any(|f| t >= f.at && t <= f.at + f.duration.unwrap_or(0.0) + slack)
    };
    if let Some(t) = figures
        .plant
        .as_ref()
        .and_then(|p| p.command_guard)
        .and_then(|g| g.babbling_at)
        .filter(|&t| !explained(t))
    {
        report.mark_incomplete(format!(
            "the plant detected a babbling source on the command id at t = {t:.4} s (simulated) and went to its safe state"
        ));
    }
    Ok((report, rows))
}

/// A node process's summary: the last line of its standard output that reads as one. A line
/// that looks like one (a JSON object) but does not read is noted in `exits`, with the reason.
fn node_summary(
    name: &str,
    lines: impl Iterator<Item = String>,
    exits: &mut Vec<String>,
) -> Option<crate::realtime::node_process::NodeSummary> {
    let mut summary = None;
    for line in lines {
        match serde_json::from_str::<crate::realtime::node_process::NodeSummary>(&line) {
            Ok(v) => summary = Some(v),
            Err(e) if line.trim_start().starts_with('{') => {
                exits.push(format!("{name}: its summary does not read: {e}"))
            }
            Err(_) => {}
        }
    }
    summary
}

#[cfg(test)]
mod tests {

    #[test]
    fn typed_run_options_become_the_childrens_flags() {
        let rt = RtRequest {
            fifo_priority: Some(80),
            lock_memory: true,
        };
        assert_eq!(rt.flags(), ["--rt-priority", "80", "--lock-memory"]);
        assert!(RtRequest::default().flags().is_empty());
        let mut o = RunOptions {
            bus: "vcan0".into(),
            time_scale: 1.0,
            rt,
            lockstep: true,
            out: PathBuf::new(),
            controller_bus: "vcan1".into(),
            external: None,
        };
        assert_eq!(
            o.node_flags(),
            ["--rt-priority", "80", "--lock-memory", "--lockstep"]
        );
        o.lockstep = false;
        o.rt.fifo_priority = None;
        assert_eq!(o.node_flags(), ["--lock-memory"]);
    }
    #[test]
    fn a_node_summary_that_does_not_read_is_noted_and_not_used() {
        let latency = crate::realtime::node_process::Latency {
            count: 10,
            p50: Some(12.0),
            p99: Some(40.0),
            max: 55.0,
        };
        let good = crate::realtime::node_process::NodeSummary {
            node: "plant".into(),
            steps: 1001,
            t_end: 0.1,
            period_wall_us: 100.0,
            wakeup_latency_us: latency,
            overruns: 0,
            rx: (&ifoc_protocol::RxStats::default()).into(),
            events: vec![crate::realtime::node_process::NodeEventEntry {
                t: 0.05,
                what: "plant: command timeout".into(),
            }],
            events_dropped: 0,
            stopped_by_rig: false,
            policy: "SCHED_OTHER".into(),
            answer_us: None,
            round_trip_us: None,
            round_trip_late: None,
            command_guard: None,
            device: None,
        };
        let line = serde_json::to_string(&good).unwrap();
        let mut exits = Vec::new();
        let got = node_summary(
            "plant",
            ["plant: starting".to_string(), line.clone()].into_iter(),
            &mut exits,
        );
        assert_eq!(got.as_ref(), Some(&good));
        assert!(exits.is_empty(), "{exits:?}");
        // Cut short, or with a field of the wrong type: noted with serde's reason, not used.
        let cut = line[..line.len() / 2].to_string();
        let wrong = line.replacen("\"steps\":", "\"steps\":\"many\",\"x\":", 1);
        for bad in [cut, wrong] {
            let mut exits = Vec::new();
            assert_eq!(
                node_summary("plant", std::iter::once(bad.clone()), &mut exits),
                None,
                "{bad}"
            );
            assert_eq!(exits.len(), 1, "{exits:?}");
            assert!(
                exits[0].starts_with("plant: its summary does not read: "),
                "{exits:?}"
            );
        }
    }

    use super::*;

    /// What a real device cannot take part in is refused before anything starts, saying what:
    /// a profile of the other side, the device's own bus, a kill of the device's side,
    /// lockstep, a period that is no whole number of the rig's, an expectation that reads a
    /// column the device's side cannot measure.
    #[test]
    fn runs_a_real_device_cannot_take_part_in_are_refused_with_the_reason() {
        use crate::experiment::device::DeviceRole;
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let fig4 = Scenario::from_file(&root.join("scenarios/fig4_device.toml")).unwrap();
        let opts = |ts: f64| RunOptions {
            bus: "vcan1".into(),
            time_scale: ts,
            rt: RtRequest::default(),
            lockstep: false,
            out: PathBuf::new(),
            controller_bus: "vcan2".into(),
            external: None,
        };
        let ext = |role, profile: &str, bus: &str| ExternalDevice {
            role,
            profile: root.join(profile),
            device_bus: bus.into(),
            arm: true,
        };
        let plant = ext(DeviceRole::Plant, "profiles/example_inverter.toml", "vcan0");
        let ecu = ext(DeviceRole::Controller, "profiles/example_ecu.toml", "vcan0");
        // 500 Hz at time scale 2 is a command every 1 ms: the example profiles' period.
        let (_, every) = check_external(&fig4, &opts(2.0), &plant).unwrap();
        assert_eq!(every, 1);
        assert_eq!(check_external(&fig4, &opts(4.0), &plant).unwrap().1, 2);
        assert_eq!(check_external(&fig4, &opts(2.0), &ecu).unwrap().1, 1);
        let why = |r: Result<(crate::experiment::device::DeviceProfile, u64)>| {
            format!("{:#}", r.map(|_| ()).expect_err("refused"))
        };
        let wrong_role = ext(DeviceRole::Plant, "profiles/example_ecu.toml", "vcan0");
        assert!(
            why(check_external(&fig4, &opts(2.0), &wrong_role)).contains("plays the controller")
        );
        let own_bus = ext(DeviceRole::Plant, "profiles/example_inverter.toml", "vcan1");
        assert!(why(check_external(&fig4, &opts(2.0), &own_bus)).contains("rig's own buses"));
        let mut lock = opts(2.0);
        lock.lockstep = true;
        assert!(why(check_external(&fig4, &lock, &plant)).contains("--lockstep"));
        // 3 ms of wall time per command against the device's 1 ms.
        let slow = why(check_external(&fig4, &opts(1.0 / 1.5), &plant));
        assert!(
            slow.contains("whole number") && slow.contains("control_hz"),
            "{slow}"
        );
        let ecu_slow = why(check_external(&fig4, &opts(1.0), &ecu));
        assert!(ecu_slow.contains("command guard"), "{ecu_slow}");
        let killed = why(check_external(&scenario(""), &opts(1.0), &plant));
        assert!(
            killed.contains("kill_process") && killed.contains("the plant"),
            "{killed}"
        );
        // No expectation reads the fluxes today; one that read the integral would be refused
        // for an external controller, through the same table.
        let mut e = crate::experiment::checks::Evaluator::new(&fig4);
        assert!(e.unmeasured(UNMEASURED_WITH_EXTERNAL_CONTROLLER).is_ok());
        let mut e = crate::experiment::checks::Evaluator::new(&fig4);
        let refused = e.unmeasured(&["t_m_nm"]).unwrap_err();
        assert!(
            refused.contains("JumpUp") && refused.contains("t_m_nm"),
            "{refused}"
        );
        assert!(e.unmeasured(&["no_such_column"]).is_err());
    }

    fn scenario(expect: &str) -> Scenario {
        let src = format!(
            "name = \"k\"\nduration = 4.0\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n[drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n\n[[fault]]\nkind = \"kill_process\"\ntarget = \"plant\"\nat = 2.0\n{expect}"
        );
        Scenario::from_str_at(&src, Path::new("k.toml")).unwrap()
    }

    /// Rows every 1 ms up to `until` (s), the speed on its reference.
    fn rows_until(until: f64) -> Vec<crate::experiment::trace::TraceRow> {
        (0..=(until * 1000.0).round() as usize)
            .map(|k| crate::experiment::trace::TraceRow {
                t: k as f64 * 1e-3,
                w: 100.0,
                w_ref: 100.0,
                ..Default::default()
            })
            .collect()
    }

    #[test]
    fn a_plant_killed_by_the_scenario_counts_as_covered_only_when_the_rest_ran_to_the_end() {
        let s = scenario("\n[[expect]]\nkind = \"speed_error\"\nmax = 0.5\nafter = 1.0\n");
        let rows = rows_until(2.0);
        let fresh = || {
            crate::experiment::checks::evaluate(
                &s,
                crate::experiment::checks::RunMode::Bus,
                &rows,
                json!({}),
            )
        };
        // The trace stops at the kill the scenario schedules: the evaluator counts it as
        // covering the run's motor part.
        let r = fresh();
        assert!(r.validity.complete, "{:?}", r.validity);
        // The controller ran to the end, nothing else went wrong: complete, and it passes.
        let mut r = fresh();
        judge_plant_kill(&mut r, &s, &rows, 2.0, Some(4.001), false);
        assert!(r.validity.complete, "{:?}", r.validity);
        assert!(r.passed);
        assert!(r.extra["coverage"]
            .as_str()
            .unwrap()
            .contains("killed by the scenario"));
        // The controller stopped early, there was no summary, another reason, or the trace
        // stops before the kill: incomplete.
        for (rows, t_end, other) in [
            (rows.clone(), Some(3.0), false),
            (rows.clone(), None, false),
            (rows.clone(), Some(4.001), true),
            (rows_until(1.5), Some(4.001), false),
        ] {
            let mut r = crate::experiment::checks::evaluate(
                &s,
                crate::experiment::checks::RunMode::Bus,
                &rows,
                json!({}),
            );
            judge_plant_kill(&mut r, &s, &rows, 2.0, t_end, other);
            if other {
                // As `run_and_evaluate` does with the run's other reasons.
                r.mark_incomplete("another reason");
            }
            assert!(!r.validity.complete, "{t_end:?} {other}");
            assert!(!r.passed);
        }
        // An expectation whose window lies after the kill measures nothing and fails.
        let late = scenario("\n[[expect]]\nkind = \"speed_error\"\nmax = 0.5\nafter = 3.0\n");
        let mut r = crate::experiment::checks::evaluate(
            &late,
            crate::experiment::checks::RunMode::Bus,
            &rows,
            json!({}),
        );
        judge_plant_kill(&mut r, &late, &rows, 2.0, Some(4.001), false);
        assert!(r.validity.complete);
        assert!(!r.passed, "{:?}", r.expectations);
    }
}
