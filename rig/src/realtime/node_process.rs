//! The node processes of a hardware-in-the-loop run: the plant emulator and the controller,
//! each a periodic real-time loop around its pure node (`crate::experiment::nodes`) on a SocketCAN bus.
//!
//! Each is given its own setup, resolved by the rig from the scenario
//! ([`crate::experiment::nodes::resolve`]): the plant its motor, load, rates and timeouts, the controller
//! its drive settings and estimate ĉ1(t), never the motor. Time scale `s` (simulated seconds per wall second) sets the
//! wall period of each loop: the plant wakes every `h / s`, the controller every `T / s`, so the
//! same scenario runs at full rate on a real machine and slowed down in an emulated VM with the
//! same behaviour in simulated time. Simulated time is the loop's step count times its step,
//! never a wall-clock reading: a late wake-up runs the missed steps back to back (counted as
//! overruns), so no step of the model is ever skipped.
//!
//! In lockstep the plant has no timer: it waits for each command (at most two control periods),
//! integrates one control period and answers at once.
//!
//! Start-up: each node announces `Ready` in its status frame every 100 ms of wall time, whatever
//! the time scale, until the
//! rig's `RigControl` frame says `Start` for its run id; `Stop` ends the loop at once. At the end a
//! node prints one JSON line on stdout with its counters and wake-up latency percentiles.
//!
//! A node never outlives the rig that started it: the first thing a node process does is ask
//! the kernel for SIGKILL when its parent dies ([`die_with_parent`]), and then it checks that
//! its parent is still the rig (`--parent-pid`), which closes the window between the rig's
//! `fork` and that request ([`parent_is_gone`]).

use crate::experiment::bus::{BusEvent, Transport};
use crate::experiment::node_loop::{rig_command, ControllerLoop, EventLog, Flow, PlantLoop};
use crate::experiment::nodes::{ControllerNode, ControllerSetup, PlantNode, PlantSetup, StatusTx};
use crate::experiment::scenario::ProfileCursor;
use crate::realtime::rt::{apply, now_ns, LatencyHistogram, PeriodicTimer, RtSettings};
use crate::realtime::socketcan::SocketCanBus;
use crate::realtime::telemetry::PlantSample;
use anyhow::{Context, Result};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{FaultCode, MessageKind, NodeState, RigCommand, RxStats};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Asks the kernel to SIGKILL this process when its parent dies (`PR_SET_PDEATHSIG`): call it
/// first thing in a node process. The signal comes when the parent *thread* that started the
/// process ends; `rig run` starts the nodes from the thread that waits for them.
pub fn die_with_parent() -> Result<()> {
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGKILL)
        .map_err(|e| anyhow::anyhow!("cannot ask for a signal at the rig's death (prctl): {e}"))
}

/// Whether the parent the node was started by (`expected`, the rig's pid) is already gone:
/// it died before [`die_with_parent`] took effect, and the node was handed to another parent.
/// `None` (no `--parent-pid`): nothing to check.
pub fn parent_is_gone(expected: Option<u32>, parent_now: u32) -> bool {
    expected.is_some_and(|p| p != parent_now)
}

/// The start of a node process, after its command line is parsed: exits (code 4, the run did
/// not complete) if the rig that started it is already gone, so that no node runs on alone.
pub fn exit_if_orphaned(name: &str, parent_pid: Option<u32>) {
    let now = nix::unistd::getppid().as_raw() as u32;
    if parent_is_gone(parent_pid, now) {
        eprintln!(
            "{name}: the rig (pid {}) is gone (parent now {now}); exiting",
            parent_pid.unwrap_or(0)
        );
        std::process::exit(i32::from(crate::experiment::exit::INCOMPLETE));
    }
}

/// What a node process is told on its command line.
#[derive(Debug, Clone)]
pub struct NodeArgs {
    /// The node's setup file (JSON: [`PlantSetup`] or [`ControllerSetup`]).
    pub setup: PathBuf,
    /// CAN interface.
    pub bus: String,
    /// The run identity: every frame of the run is protected under it, and the rig's
    /// `RigControl` frames carry its low 16 bits as `RunId`.
    pub run_id: u32,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Real-time settings.
    pub rt: RtSettings,
    /// Give up waiting for `Start` after this many wall seconds.
    pub start_timeout_s: f64,
    /// Where the run's telemetry services live, and the run's name (`None`: no telemetry).
    pub telemetry: Option<(PathBuf, String)>,
    /// Lockstep: the plant integrates one control period per command and answers it at once;
    /// the controller waits within its period for that answer and measures the round trip.
    pub lockstep: bool,
}

/// Announces `Ready` until `Start` (true) or `Stop` / the timeout (false).
fn wait_for_start(bus: &mut SocketCanBus, status: &mut StatusTx, args: &NodeArgs) -> Result<bool> {
    let deadline = Instant::now() + Duration::from_secs_f64(args.start_timeout_s);
    let mut next_status = Instant::now();
    while Instant::now() < deadline {
        if Instant::now() >= next_status {
            bus.send(&status.frame(NodeState::Ready, FaultCode::None, &RxStats::default(), 0))?;
            next_status += Duration::from_millis(100);
        }
        if let Some(BusEvent::Frame(f)) = bus.recv(Duration::from_millis(20))? {
            match rig_command(&f, args.run_id) {
                Some(RigCommand::Start) => return Ok(true),
                Some(RigCommand::Stop) => return Ok(false),
                _ => {}
            }
        }
    }
    Ok(false)
}

/// What a node's loop did, for its closing summary.
struct LoopOutcome {
    steps: u64,
    t_end: f64,
    hist: LatencyHistogram,
    overruns: u64,
    events: Vec<(f64, &'static str)>,
    /// Events beyond [`MAX_EVENTS`], not listed.
    events_dropped: u64,
    period_ns: i64,
    stopped: bool,
    /// Command-to-feedback round trips (lockstep controller only).
    round_trip: Option<RoundTrips>,
    /// Time from receiving a command to sending its answer (lockstep plant only).
    answer: Option<LatencyHistogram>,
}

/// Events a node's summary lists at most; the rest are counted (a flood of random frames can
/// cause a detection per accepted frame).
const MAX_EVENTS: usize = 256;

impl LoopOutcome {
    fn event(&mut self, t: f64, what: &'static str) {
        if self.events.len() < MAX_EVENTS {
            self.events.push((t, what));
        } else {
            self.events_dropped += 1;
        }
    }

    fn new(period_ns: i64) -> Self {
        Self {
            steps: 0,
            t_end: 0.0,
            hist: LatencyHistogram::default(),
            overruns: 0,
            events: Vec::with_capacity(8),
            events_dropped: 0,
            period_ns,
            stopped: false,
            round_trip: None,
            answer: None,
        }
    }
}

/// Opens the bus for a node that receives `receives` (and the rig's control frames) and applies
/// the real-time settings (reporting each on stderr).
fn open(args: &NodeArgs, name: &str, receives: MessageKind) -> Result<SocketCanBus> {
    let mut bus = SocketCanBus::open(&args.bus)?;
    // The steps a late wake-up makes up read what had arrived by their own deadlines.
    bus.enable_arrival_times()?;
    bus.set_filters(&[codec().id(receives), codec().id(MessageKind::RigControl)])?;
    for line in apply(&args.rt) {
        eprintln!("{name}: {line}");
    }
    Ok(bus)
}

/// Announces `Ready` with the loop's own status sender until the rig's `Start`.
fn start(args: &NodeArgs, name: &str, bus: &mut SocketCanBus, status: &mut StatusTx) -> Result<()> {
    if !wait_for_start(bus, status, args)? {
        anyhow::bail!(
            "{name}: no Start for run {} within {} s",
            args.run_id,
            args.start_timeout_s
        );
    }
    Ok(())
}

impl EventLog for LoopOutcome {
    fn event(&mut self, t: f64, what: &'static str) {
        LoopOutcome::event(self, t, what);
    }
}
/// Command-to-feedback round trips the lockstep controller measured.
struct RoundTrips {
    hist: LatencyHistogram,
    /// Periods whose answer had not come by the next deadline.
    late: u64,
}

/// Percentiles of a latency histogram (µs), as a node reports them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Latency {
    /// Samples.
    pub count: u64,
    /// Median (µs), none when empty.
    pub p50: Option<f64>,
    /// 99th percentile (µs).
    pub p99: Option<f64>,
    /// Largest (µs).
    pub max: f64,
}

impl Latency {
    /// The percentiles of `h`.
    pub fn of(h: &LatencyHistogram) -> Self {
        Latency {
            count: h.count(),
            p50: h.quantile_us(0.5),
            p99: h.quantile_us(0.99),
            max: h.max_ns() as f64 / 1000.0,
        }
    }
}

/// A node's receive counters by E2E class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RxCounts {
    /// Accepted in sequence.
    pub ok: u64,
    /// Wrong CRC.
    pub wrong_crc: u64,
    /// Repeated alive counter.
    pub repeated_counter: u64,
    /// Accepted after a gap.
    pub lost: u64,
    /// Frames the gaps missed.
    pub missed: u64,
    /// Wrong length.
    pub wrong_length: u64,
    /// Transitions into timeout.
    pub timeouts: u64,
    /// Frames of another run.
    pub wrong_run: u64,
    /// Error frames.
    #[serde(default)]
    pub error_frames: u64,
}

impl From<&RxStats> for RxCounts {
    fn from(rx: &RxStats) -> Self {
        RxCounts {
            ok: rx.ok,
            wrong_crc: rx.wrong_crc,
            repeated_counter: rx.repeated_counter,
            lost: rx.lost,
            missed: rx.missed,
            wrong_length: rx.wrong_length,
            timeouts: rx.timeouts,
            wrong_run: rx.wrong_run,
            error_frames: rx.error_frames,
        }
    }
}

/// One event a node reports, on the plant's clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeEventEntry {
    /// When (s, simulated).
    pub t: f64,
    /// What ([`crate::experiment::nodes::NodeEvent::what`]).
    pub what: String,
}

/// What a node process prints as its last line and the rig reads back: the same type on both
/// sides of the pipe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeSummary {
    /// "plant" or "controller".
    pub node: String,
    /// Steps (plant) or control periods (controller) run.
    pub steps: u64,
    /// Simulated time reached (s).
    pub t_end: f64,
    /// The loop's period in wall time (µs).
    pub period_wall_us: f64,
    /// Wake-up latency of the loop.
    pub wakeup_latency_us: Latency,
    /// Periods that overran their deadline.
    pub overruns: u64,
    /// Receive counters.
    pub rx: RxCounts,
    /// Safe states and E2E detections, at most `MAX_EVENTS`.
    pub events: Vec<NodeEventEntry>,
    /// Events beyond those listed.
    pub events_dropped: u64,
    /// Whether the rig's `Stop` ended it.
    pub stopped_by_rig: bool,
    /// Its loop's scheduling (e.g. `SCHED_FIFO 80`).
    pub policy: String,
    /// Lockstep plant: command received to answer sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub answer_us: Option<Latency>,
    /// Lockstep controller: command to the feedback that echoes it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub round_trip_us: Option<Latency>,
    /// Lockstep controller: periods whose answer came after the next deadline.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub round_trip_late: Option<u64>,
    /// The plant's guard on the command id.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_guard: Option<crate::experiment::nodes::GuardStats>,
    /// A plant played by a real device (`rig bridge`): the device's side.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<crate::realtime::bridge::DeviceSide>,
}

/// A node process's end: its summary as its last line of standard output (exit 0), or its
/// error, with the exit code [`crate::experiment::exit::of_error`] gives it (3 when the
/// environment lacks the bus, 2 otherwise).
pub fn finish_process(node: &str, run: Result<NodeSummary>) -> std::process::ExitCode {
    crate::experiment::exit::code(finish_code(node, run))
}

fn finish_code(node: &str, run: Result<NodeSummary>) -> u8 {
    let line =
        run.and_then(|summary| serde_json::to_string(&summary).context("cannot write the summary"));
    match line {
        Ok(line) => {
            println!("{line}");
            crate::experiment::exit::PASSED
        }
        Err(e) => {
            eprintln!("{node}: error: {e:#}");
            crate::experiment::exit::of_error(&e)
        }
    }
}

/// The node's last status frame (a node that ran to the end reports `Ready` again) and its
/// closing summary.
fn finish(
    bus: &mut SocketCanBus,
    status: &mut StatusTx,
    node: &str,
    (st, fault): (NodeState, FaultCode),
    rx: &RxStats,
    out: LoopOutcome,
) -> NodeSummary {
    let st = if st == NodeState::Running {
        NodeState::Ready
    } else {
        st
    };
    let _ = bus.send(&status.frame(st, fault, rx, out.overruns));
    // The run's events, now that the loop has ended (nothing is logged while it runs).
    for (t, what) in &out.events {
        if what.contains("safe") || what.contains("timeout") || what.contains("babbling") {
            tracing::warn!(node, t, "{what}");
        } else {
            tracing::info!(node, t, "{what}");
        }
    }
    if out.events_dropped > 0 {
        tracing::warn!(
            node,
            dropped = out.events_dropped,
            "events beyond the summary's room"
        );
    }
    tracing::info!(
        node,
        steps = out.steps,
        t_end = out.t_end,
        overruns = out.overruns,
        rx_ok = rx.ok,
        rx_wrong_crc = rx.wrong_crc,
        rx_timeouts = rx.timeouts,
        state = ?st,
        "loop ended"
    );
    NodeSummary {
        node: node.into(),
        steps: out.steps,
        t_end: out.t_end,
        period_wall_us: out.period_ns as f64 / 1000.0,
        wakeup_latency_us: Latency::of(&out.hist),
        overruns: out.overruns,
        rx: rx.into(),
        events: out
            .events
            .iter()
            .map(|(t, w)| NodeEventEntry {
                t: *t,
                what: (*w).into(),
            })
            .collect(),
        events_dropped: out.events_dropped,
        stopped_by_rig: out.stopped,
        policy: crate::realtime::rt::thread_policy(),
        answer_us: out.answer.as_ref().map(Latency::of),
        round_trip_us: out.round_trip.as_ref().map(|rt| Latency::of(&rt.hist)),
        round_trip_late: out.round_trip.as_ref().map(|rt| rt.late),
        command_guard: None,
        device: None,
    }
}

/// One step of [`periodic`], as its body sees it.
#[derive(Debug, Clone, Copy)]
struct Tick {
    /// The deadline after this wake-up's steps (monotonic ns).
    next_due_ns: i64,
    /// For a step run late, after the deadline of the step after it had passed (one of those a
    /// late wake-up makes up): its own deadline, by which the frames it reads must have
    /// arrived (see [`SocketCanBus::deliver_arrived_by`]); `None` for a step on time.
    arrived_by_ns: Option<i64>,
}

/// Runs `body(tick, out)` for steps k = 0..=n_steps on `timer`: one wake-up per step, and after
/// a late wake-up the missed steps back to back (counted as overruns), so simulated time never
/// skips; each of those is told its own deadline ([`Tick::arrived_by_ns`]). `body` returns false
/// to stop (the rig's `Stop`), which marks the outcome stopped. Returns the number of steps run.
fn periodic(
    timer: &mut PeriodicTimer,
    out: &mut LoopOutcome,
    n_steps: u64,
    mut body: impl FnMut(Tick, &mut LoopOutcome) -> Result<bool>,
) -> Result<u64> {
    let mut k = 0u64;
    while k <= n_steps {
        let w = timer.wait();
        out.hist.record(w.latency_ns);
        out.overruns += w.missed;
        for _ in 0..=w.missed {
            if k > n_steps {
                break;
            }
            let late = now_ns() > timer.due_ns(k + 1);
            let tick = Tick {
                next_due_ns: timer.next_due_ns(),
                arrived_by_ns: late.then(|| timer.due_ns(k)),
            };
            if !body(tick, out)? {
                out.stopped = true;
                return Ok(k);
            }
            k += 1;
        }
    }
    Ok(k)
}

/// Reads a node's setup (JSON, as `rig run` writes it into the run folder).
pub fn read_setup<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the node setup {}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{}:{}:{}: not a node setup: {e}",
            path.display(),
            e.line(),
            e.column()
        )
    })
}

/// The plant emulator's process body. `publish` gets one sample per step.
pub fn run_plant(
    args: &NodeArgs,
    mut publish: impl FnMut(&mut PlantSample),
) -> Result<NodeSummary> {
    let mut setup: PlantSetup = read_setup(&args.setup)?;
    setup.config.run = args.run_id;
    let h = setup.config.step;
    let bus = open(args, "plant", MessageKind::CurrentCommand)?;
    let mut lp = PlantLoop::new(&setup, bus);
    start(args, "plant", &mut lp.bus, &mut lp.status)?;
    let per_command = setup.schedule.control_every;
    let status_every = setup.schedule.status_every;
    let n_steps = setup.schedule.steps;
    let period = Duration::from_secs_f64(h / args.time_scale);
    let mut out = LoopOutcome::new(period.as_nanos() as i64);
    out.answer = args.lockstep.then(LatencyHistogram::default);
    let mut cursor = ProfileCursor::default();
    if args.lockstep {
        // One control period of the motor per command, answered at once; without a command for
        // two control periods (wall) the plant goes on with the command it holds, so its
        // command timeout still trips in simulated time.
        let wait = Duration::from_secs_f64(2.0 * per_command as f64 * h / args.time_scale);
        // The telemetry of a period goes out once the bus has been quiet for half a period:
        // publishing right after the answer would hold the CPU the controller needs to take
        // it (on one CPU the answer's delivery waits until the plant blocks).
        let quiet = wait / 4;
        let mut batch: Vec<PlantSample> = Vec::with_capacity(per_command as usize);
        let mut pending = false;
        let mut flush = |batch: &mut Vec<PlantSample>, node: &PlantNode| {
            for sample in batch.iter_mut() {
                sample.complete(node, &mut cursor);
                publish(sample);
            }
            batch.clear();
        };
        out.period_ns = (per_command as f64 * period.as_nanos() as f64) as i64;
        let command_id = codec().id(MessageKind::CurrentCommand);
        'lockstep: while !lp.done() {
            let t = lp.t();
            let got = match (pending, lp.bus.recv(if pending { quiet } else { wait })?) {
                (true, None) => {
                    flush(&mut batch, &lp.node);
                    pending = false;
                    lp.bus.recv(wait - quiet)?
                }
                (_, got) => got,
            };
            let received_ns = now_ns();
            match got {
                Some(BusEvent::Frame(f)) => {
                    if rig_command(&f, args.run_id) == Some(RigCommand::Stop) {
                        out.stopped = true;
                        break 'lockstep;
                    }
                    // Only a command the E2E check accepts moves the plant on by a period: a
                    // flood of other frames must not run its clock.
                    if f.id != command_id || !lp.node.on_frame(&f, t) {
                        continue;
                    }
                }
                Some(BusEvent::ErrorFrame(_)) => {
                    lp.node.on_error_frame(t);
                    continue;
                }
                None => {}
            }
            if pending {
                // A command came before the quiet time: the last period's samples go first.
                flush(&mut batch, &lp.node);
            }
            // Status frames due in this period go out after the answer: nothing but the
            // integration lies between the command and its answer.
            let mut status_due = false;
            for _ in 0..per_command {
                if lp.done() {
                    break;
                }
                batch.push(PlantSample::snapshot(&lp.node, lp.t(), 0));
                status_due |= lp.k().is_multiple_of(status_every);
                status_due |= lp.integrate(&mut out);
            }
            // The answer first, then the status and the telemetry of the period it covered.
            let answer = lp.node.feedback();
            lp.bus.send(&answer)?;
            if let Some(a) = out.answer.as_mut() {
                a.record(now_ns() - received_ns);
            }
            if status_due {
                lp.send_status(0)?;
            }
            pending = true;
        }
        flush(&mut batch, &lp.node);
        out.steps = lp.k();
    } else {
        let mut timer = PeriodicTimer::new(period, now_ns());
        out.steps = periodic(&mut timer, &mut out, n_steps, |tick, out| {
            lp.bus.deliver_arrived_by(tick.arrived_by_ns);
            let overruns = out.overruns;
            let flow = lp.step(overruns, out, |node, t| {
                publish(&mut PlantSample::of(node, t, overruns, &mut cursor));
            })?;
            Ok(flow == Flow::Go)
        })?;
        lp.bus.deliver_arrived_by(None);
    }
    out.t_end = lp.node.motor().time;
    let st = lp.node.status();
    let rx = *lp.node.rx_stats();
    let guard = *lp.node.guard_stats();
    let mut summary = finish(&mut lp.bus, &mut lp.status, "plant", st, &rx, out);
    summary.command_guard = Some(guard);
    Ok(summary)
}

/// The controller's process body. It is given its [`ControllerSetup`] only: no motor
/// parameter reaches it.
pub fn run_controller(
    args: &NodeArgs,
    mut publish: impl FnMut(&ControllerNode, f64, u64),
) -> Result<NodeSummary> {
    let mut setup: ControllerSetup = read_setup(&args.setup)?;
    setup.config.run = args.run_id;
    let period_sim = setup.config.period;
    let bus = open(args, "controller", MessageKind::SpeedFeedback)?;
    let mut lp = ControllerLoop::new(&setup, bus);
    start(args, "controller", &mut lp.bus, &mut lp.status)?;
    let n_steps = setup.schedule.steps;
    let period = Duration::from_secs_f64(period_sim / args.time_scale);
    let mut timer = PeriodicTimer::new(period, now_ns());
    let mut out = LoopOutcome::new(timer.period_ns());
    out.round_trip = args.lockstep.then(|| RoundTrips {
        hist: LatencyHistogram::default(),
        late: 0,
    });
    let feedback_id = codec().id(MessageKind::SpeedFeedback);
    let period_ns = timer.period_ns();
    let k = periodic(&mut timer, &mut out, n_steps, |tick, out| {
        let next_due_ns = tick.next_due_ns;
        lp.bus.deliver_arrived_by(tick.arrived_by_ns);
        let t = lp.t();
        // A tick that runs behind its deadline stamps what it reads with a time older than the
        // frames that arrived since: no clock offset from those. A step a late wake-up makes up
        // reads only what had arrived by its own deadline, so its times are as good as on time.
        lp.node.trust_clock(
            tick.arrived_by_ns.is_some() || now_ns() <= next_due_ns - period_ns + period_ns / 4,
        );
        if lp.receive()? == Flow::Stop {
            return Ok(false);
        }
        let frame = lp.compute(out);
        // Lockstep: the answer is awaited until the next deadline; the socket's timeout is set
        // before the write, so only the write and the read lie in the measured round trip.
        let budget = Duration::from_micros(((next_due_ns - now_ns()) / 1000).max(0) as u64);
        if out.round_trip.is_some() {
            lp.bus.set_recv_timeout(budget)?;
        }
        // Timed from before the write, as the raw echo of `rig bench rt` is.
        let sent_ns = now_ns();
        lp.bus.send(&frame)?;
        if let Some(rt) = out.round_trip.as_mut() {
            let counter = codec().alive_counter(MessageKind::CurrentCommand, &frame);
            let mut answered = false;
            while !answered && now_ns() < next_due_ns {
                match lp.bus.recv(budget)? {
                    Some(BusEvent::Frame(f)) => {
                        if rig_command(&f, args.run_id) == Some(RigCommand::Stop) {
                            return Ok(false);
                        }
                        lp.node.on_frame(&f, t);
                        if f.id == feedback_id && lp.node.feedback_echo() == Some(counter) {
                            rt.hist.record(now_ns() - sent_ns);
                            answered = true;
                        }
                    }
                    Some(BusEvent::ErrorFrame(_)) => lp.node.on_error_frame(t),
                    None => break,
                }
            }
            if !answered {
                rt.late += 1;
            }
        }
        lp.close(out.overruns, out)?;
        publish(&lp.node, t, out.overruns);
        Ok(true)
    })?;
    lp.bus.deliver_arrived_by(None);
    out.steps = k;
    out.t_end = k as f64 * period_sim;
    let st = lp.node.status();
    let rx = *lp.node.rx_stats();
    Ok(finish(
        &mut lp.bus,
        &mut lp.status,
        "controller",
        st,
        &rx,
        out,
    ))
}

/// The command line of both node processes.
#[derive(clap::Args, Debug, Clone)]
pub struct NodeCli {
    /// The node's setup (JSON), as `rig run` resolves it from a scenario and writes it into the
    /// run folder (`plant.json`, `controller.json`): the plant's motor, load, rates and
    /// timeouts; the controller's drive settings and estimate ĉ1(t), never the motor.
    #[arg(long)]
    pub setup: PathBuf,
    /// CAN interface.
    #[arg(long, default_value = "vcan0")]
    pub bus: String,
    /// The run identity every frame is protected under (the rig draws one per run); its low
    /// 16 bits are the `RunId` of the rig's control frames.
    #[arg(long, default_value_t = 1)]
    pub run_id: u32,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0, value_parser = crate::experiment::domain::parser("time_scale"))]
    pub time_scale: f64,
    /// SCHED_FIFO priority (1–99); refused without the right, and reported.
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// Lock memory (mlockall).
    #[arg(long)]
    pub lock_memory: bool,
    /// Pin to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Give up waiting for the rig's Start after this many seconds.
    #[arg(long, default_value_t = 30.0, value_parser = crate::experiment::domain::parser("start_timeout"))]
    pub start_timeout: f64,
    /// Publish one telemetry sample per step on the iceoryx2 services of this run folder.
    #[arg(long, requires = "run_name")]
    pub telemetry_dir: Option<PathBuf>,
    /// The run's name, which names its telemetry services.
    #[arg(long)]
    pub run_name: Option<String>,
    /// Lockstep: the plant integrates one control period per command received and answers it
    /// at once; the controller, paced by its clock, waits within its period for that answer and
    /// measures the command-to-feedback round trip. Both processes must be given it.
    #[arg(long)]
    pub lockstep: bool,
    /// The pid of the rig that started this process: if the process's parent is another one
    /// at start-up, the rig is gone and the node exits at once.
    #[arg(long)]
    pub parent_pid: Option<u32>,
}

impl From<NodeCli> for NodeArgs {
    fn from(c: NodeCli) -> Self {
        NodeArgs {
            setup: c.setup,
            bus: c.bus,
            run_id: c.run_id,
            time_scale: c.time_scale,
            rt: RtSettings {
                fifo_priority: c.rt_priority,
                lock_memory: c.lock_memory,
                cpu: c.cpu,
            },
            start_timeout_s: c.start_timeout,
            telemetry: c.telemetry_dir.zip(c.run_name),
            lockstep: c.lockstep,
        }
    }
}

/// The plant's per-step telemetry: a publisher, or nothing. Publishing never blocks the loop for
/// long (see [`crate::realtime::telemetry::Backpressure`]); a sample that cannot be delivered is counted.
/// It numbers the samples it is given.
pub fn plant_publisher(args: &NodeArgs) -> Result<impl FnMut(&mut PlantSample)> {
    use crate::realtime::telemetry::{TelemetryConfig, TelemetryPublisher};
    let mut publisher = match &args.telemetry {
        Some((dir, name)) => Some(TelemetryPublisher::<PlantSample>::open(
            &TelemetryConfig::new(dir, name),
        )?),
        None => None,
    };
    if let Some(p) = &publisher {
        p.wait_for_subscribers(1, Duration::from_secs(10));
    }
    let mut seq = 0u64;
    Ok(move |sample: &mut PlantSample| {
        let Some(p) = publisher.as_mut() else { return };
        sample.seq = seq;
        // Loss is counted by the publisher and proved by the recorder's seq check.
        let _ = p.publish(sample);
        seq += 1;
    })
}

/// The controller's per-step telemetry, as for the plant. It carries the controller's own
/// estimate ĉ1; the rig, which knows c1, turns it into κ.
pub fn controller_publisher(args: &NodeArgs) -> Result<impl FnMut(&ControllerNode, f64, u64)> {
    use crate::realtime::telemetry::{ControllerSample, TelemetryConfig, TelemetryPublisher};
    let mut publisher = match &args.telemetry {
        Some((dir, name)) => Some(TelemetryPublisher::<ControllerSample>::open(
            &TelemetryConfig::new(dir, name),
        )?),
        None => None,
    };
    if let Some(p) = &publisher {
        p.wait_for_subscribers(1, Duration::from_secs(10));
    }
    let mut seq = 0u64;
    Ok(move |node: &ControllerNode, t: f64, overruns: u64| {
        let Some(p) = publisher.as_mut() else { return };
        let sample = ControllerSample::of(node, t, seq, overruns);
        let _ = p.publish(&sample);
        seq += 1;
    })
}

/// A publisher of controller samples made elsewhere (the bridge to a real controller), or
/// nothing; it numbers them.
pub fn controller_sample_publisher(
    args: &NodeArgs,
) -> Result<impl FnMut(&crate::realtime::telemetry::ControllerSample)> {
    use crate::realtime::telemetry::{ControllerSample, TelemetryConfig, TelemetryPublisher};
    let mut publisher = match &args.telemetry {
        Some((dir, name)) => Some(TelemetryPublisher::<ControllerSample>::open(
            &TelemetryConfig::new(dir, name),
        )?),
        None => None,
    };
    if let Some(p) = &publisher {
        p.wait_for_subscribers(1, Duration::from_secs(10));
    }
    let mut seq = 0u64;
    Ok(move |sample: &ControllerSample| {
        let Some(p) = publisher.as_mut() else { return };
        let mut s = *sample;
        s.seq = seq;
        let _ = p.publish(&s);
        seq += 1;
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_node_that_finds_no_bus_exits_as_the_environments_lack_not_as_bad_input() {
        use crate::experiment::bus::TransportError;
        use crate::experiment::exit::{BAD_INPUT, ENVIRONMENT};
        let missing = anyhow::Error::new(TransportError::NoSuchInterface {
            iface: "can7".into(),
        })
        .context("cannot open can7");
        assert_eq!(finish_code("plant", Err(missing)), ENVIRONMENT);
        let no_can = anyhow::Error::new(TransportError::NoCanSupport(
            std::io::Error::from_raw_os_error(nix::errno::Errno::EAFNOSUPPORT as i32),
        ));
        assert_eq!(finish_code("controller", Err(no_can)), ENVIRONMENT);
        let bad = anyhow::anyhow!("cannot read the setup file");
        assert_eq!(finish_code("plant", Err(bad)), BAD_INPUT);
    }

    #[test]
    fn the_steps_a_late_wake_up_makes_up_are_told_their_own_deadlines() {
        // Tick 0 was due 5.5 periods ago: the first wake-up is late, steps 0–4 are made up
        // (their successors' deadlines have passed), step 5 is on time within its period (it
        // has half a period, 0.5 s, to start). Nothing sleeps: the test stops at step 5.
        let period = Duration::from_secs(1);
        let start = now_ns() - 5_500_000_000;
        let mut timer = PeriodicTimer::new(period, start);
        let mut out = LoopOutcome::new(timer.period_ns());
        let mut seen = Vec::new();
        let k = periodic(&mut timer, &mut out, 7, |tick, _| {
            seen.push(tick);
            Ok(seen.len() < 6)
        })
        .unwrap();
        assert_eq!(k, 5, "stopped at the sixth step");
        assert_eq!(out.overruns, 5);
        for (i, t) in seen.iter().take(5).enumerate() {
            assert_eq!(
                t.arrived_by_ns,
                Some(start + i as i64 * 1_000_000_000),
                "step {i}"
            );
            assert_eq!(t.next_due_ns, start + 6_000_000_000);
        }
        assert_eq!(
            seen[5].arrived_by_ns, None,
            "the step of the wake-up itself"
        );
    }

    #[test]
    fn a_node_whose_rig_is_gone_sees_it_at_start_up() {
        assert!(!parent_is_gone(Some(4242), 4242), "still the rig's");
        assert!(parent_is_gone(Some(4242), 1), "handed to init");
        assert!(parent_is_gone(Some(4242), 777), "handed to a subreaper");
        assert!(
            !parent_is_gone(None, 1),
            "started by hand: nothing to check"
        );
    }
}
