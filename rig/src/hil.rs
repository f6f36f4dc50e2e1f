//! The node processes of a hardware-in-the-loop run: the plant emulator and the controller,
//! each a periodic real-time loop around its pure node (`crate::nodes`) on a SocketCAN bus.
//!
//! Both load the same scenario file. Time scale `s` (simulated seconds per wall second) sets the
//! wall period of each loop: the plant wakes every `h / s`, the controller every `T / s`, so the
//! same scenario runs at full rate on a real machine and slowed down in an emulated VM with the
//! same behaviour in simulated time. Simulated time is the loop's step count times its step,
//! never a wall-clock reading: a late wake-up runs the missed steps back to back (counted as
//! overruns), so no step of the model is ever skipped.
//!
//! Start-up: each node announces `Ready` in its status frame every 100 ms (simulated) until the
//! rig's `RigControl` frame says `Start` for its run id; `Stop` ends the loop at once. At the end a
//! node prints one JSON line on stdout with its counters and wake-up latency percentiles.

use crate::bus::socketcan::SocketCanBus;
use crate::bus::{BusEvent, Transport};
use crate::nodes::{codec, ControllerConfig, ControllerNode, NodeEvent, PlantConfig, PlantNode};
use crate::rt::{apply, now_ns, LatencyHistogram, PeriodicTimer, RtSettings};
use crate::scenario::Scenario;
use anyhow::Result;
use ifoc_protocol::{
    saturating_u8, E2eSender, FaultCode, Frame, Message, MessageKind, Node, NodeState, NodeStatus,
    RigCommand, RxStats,
};
use serde_json::json;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What a node process is told on its command line.
#[derive(Debug, Clone)]
pub struct NodeArgs {
    /// The scenario file.
    pub scenario: PathBuf,
    /// CAN interface.
    pub bus: String,
    /// Run id the rig's `RigControl` frames carry.
    pub run_id: u16,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Real-time settings.
    pub rt: RtSettings,
    /// Give up waiting for `Start` after this many wall seconds.
    pub start_timeout_s: f64,
    /// Where the run's telemetry services live, and the run's name (`None`: no telemetry).
    pub telemetry: Option<(PathBuf, String)>,
}

struct StatusTx {
    node: Node,
    sender: E2eSender,
}

impl StatusTx {
    fn new(node: Node) -> Self {
        Self {
            node,
            sender: codec().sender(node.status_kind()),
        }
    }

    fn frame(&mut self, state: NodeState, fault: FaultCode, rx: &RxStats, overruns: u64) -> Frame {
        let status = NodeStatus {
            state,
            fault,
            crc_errors: saturating_u8(rx.wrong_crc),
            lost_frames: saturating_u8(rx.missed),
            timeouts: saturating_u8(rx.timeouts),
            overruns: saturating_u8(overruns),
        };
        let mut f = codec()
            .encode(&Message::Status {
                node: self.node,
                status,
            })
            .frame;
        let _ = self.sender.stamp(&mut f);
        f
    }
}

/// What a `RigControl` frame asks of run `run_id`, if it is one.
fn rig_command(f: &Frame, run_id: u16) -> Option<RigCommand> {
    if f.id != codec().id(MessageKind::RigControl) {
        return None;
    }
    match codec().decode(f) {
        Ok(Message::RigControl(rc)) if rc.run_id == run_id => Some(rc.command),
        _ => None,
    }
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

#[allow(clippy::too_many_arguments)]
fn summary(
    node: &str,
    steps: u64,
    t_end: f64,
    hist: &LatencyHistogram,
    overruns: u64,
    rx: &RxStats,
    events: &[(f64, &str)],
    period_ns: i64,
) -> serde_json::Value {
    json!({
        "node": node,
        "steps": steps,
        "t_end": t_end,
        "period_wall_us": period_ns as f64 / 1000.0,
        "wakeup_latency_us": {
            "count": hist.count(),
            "p50": hist.quantile_us(0.5),
            "p99": hist.quantile_us(0.99),
            "max": hist.max_ns() as f64 / 1000.0,
        },
        "overruns": overruns,
        "rx": {
            "ok": rx.ok, "wrong_crc": rx.wrong_crc, "repeated_counter": rx.repeated_counter,
            "lost": rx.lost, "missed": rx.missed, "wrong_length": rx.wrong_length, "timeouts": rx.timeouts,
        },
        "events": events.iter().map(|(t, w)| json!({"t": t, "what": w})).collect::<Vec<_>>(),
    })
}

/// The plant emulator's process body.
pub fn run_plant(
    args: &NodeArgs,
    mut publish: impl FnMut(&PlantNode, f64, u64),
) -> Result<serde_json::Value> {
    let s = Scenario::from_file(&args.scenario)?;
    let cfg = PlantConfig::from_scenario(&s);
    let h = cfg.step;
    let mut bus = SocketCanBus::open(&args.bus)?;
    bus.set_filters(&[
        codec().id(MessageKind::CurrentCommand),
        codec().id(MessageKind::RigControl),
    ])?;
    for line in apply(&args.rt) {
        eprintln!("plant: {line}");
    }
    let mut status = StatusTx::new(Node::Plant);
    if !wait_for_start(&mut bus, &mut status, args)? {
        anyhow::bail!(
            "plant: no Start for run {} within {} s",
            args.run_id,
            args.start_timeout_s
        );
    }
    let mut node = PlantNode::new(cfg, 0.0);
    let feedback_every = (s.rates.plant_hz / s.rates.feedback_hz).round() as u64;
    let status_every = (0.1 / h).round() as u64;
    let n_steps = (s.duration / h).round() as u64;
    let period = Duration::from_secs_f64(h / args.time_scale);
    let mut timer = PeriodicTimer::new(period, now_ns());
    let mut hist = LatencyHistogram::default();
    let mut overruns = 0u64;
    let mut events: Vec<(f64, &str)> = Vec::with_capacity(8);
    let mut k = 0u64;
    let mut stopped = false;
    'run: while k <= n_steps {
        let w = timer.wait();
        hist.record(w.latency_ns);
        overruns += w.missed;
        // Run this step and any missed ones back to back: simulated time never skips.
        for _ in 0..=w.missed {
            if k > n_steps {
                break;
            }
            let t = k as f64 * h;
            while let Some(ev) = bus.recv(Duration::ZERO)? {
                if let BusEvent::Frame(f) = ev {
                    if rig_command(&f, args.run_id) == Some(RigCommand::Stop) {
                        stopped = true;
                        break 'run;
                    }
                    node.on_frame(&f, t);
                }
            }
            if k.is_multiple_of(feedback_every) {
                bus.send(&node.feedback())?;
            }
            if k.is_multiple_of(status_every) {
                let (st, fault) = node.status();
                bus.send(&status.frame(st, fault, node.rx_stats(), overruns))?;
            }
            publish(&node, t, overruns);
            if k == n_steps {
                k += 1;
                break;
            }
            if let Some(NodeEvent::PlantSafeState) = node.step(t) {
                events.push((t, "plant: command timeout, safe state (currents zero)"));
                let (st, fault) = node.status();
                bus.send(&status.frame(st, fault, node.rx_stats(), overruns))?;
            }
            k += 1;
        }
    }
    let (st, fault) = node.status();
    let _ = bus.send(&status.frame(
        if st == NodeState::Running {
            NodeState::Ready
        } else {
            st
        },
        fault,
        node.rx_stats(),
        overruns,
    ));
    let mut out = summary(
        "plant",
        k,
        node.motor().time,
        &hist,
        overruns,
        node.rx_stats(),
        &events,
        timer.period_ns(),
    );
    out["stopped_by_rig"] = json!(stopped);
    Ok(out)
}

/// The controller's process body. It never reads the motor parameters: the scenario is turned
/// into a [`ControllerConfig`] at once.
pub fn run_controller(
    args: &NodeArgs,
    mut publish: impl FnMut(&ControllerNode, f64, u64),
) -> Result<serde_json::Value> {
    let s = Scenario::from_file(&args.scenario)?;
    let duration = s.duration;
    let cfg = ControllerConfig::from_scenario(&s);
    drop(s);
    let period_sim = cfg.period;
    let mut bus = SocketCanBus::open(&args.bus)?;
    bus.set_filters(&[
        codec().id(MessageKind::SpeedFeedback),
        codec().id(MessageKind::RigControl),
    ])?;
    for line in apply(&args.rt) {
        eprintln!("controller: {line}");
    }
    let mut status = StatusTx::new(Node::Controller);
    if !wait_for_start(&mut bus, &mut status, args)? {
        anyhow::bail!(
            "controller: no Start for run {} within {} s",
            args.run_id,
            args.start_timeout_s
        );
    }
    let mut node = ControllerNode::new(cfg, 0.0);
    let n_steps = (duration / period_sim).round() as u64;
    let status_every = (0.1 / period_sim).round().max(1.0) as u64;
    let period = Duration::from_secs_f64(period_sim / args.time_scale);
    let mut timer = PeriodicTimer::new(period, now_ns());
    let mut hist = LatencyHistogram::default();
    let mut overruns = 0u64;
    let mut events: Vec<(f64, &str)> = Vec::with_capacity(8);
    let mut k = 0u64;
    let mut stopped = false;
    'run: while k <= n_steps {
        let w = timer.wait();
        hist.record(w.latency_ns);
        overruns += w.missed;
        for _ in 0..=w.missed {
            if k > n_steps {
                break;
            }
            let t = k as f64 * period_sim;
            while let Some(ev) = bus.recv(Duration::ZERO)? {
                if let BusEvent::Frame(f) = ev {
                    if rig_command(&f, args.run_id) == Some(RigCommand::Stop) {
                        stopped = true;
                        break 'run;
                    }
                    node.on_frame(&f, t);
                }
            }
            let (frame, ev) = node.tick(t);
            if let Some(NodeEvent::ControllerSafeStop) = ev {
                events.push((t, "controller: feedback timeout, safe stop"));
            }
            bus.send(&frame)?;
            if k.is_multiple_of(status_every) {
                let (st, fault) = node.status();
                bus.send(&status.frame(st, fault, node.rx_stats(), overruns))?;
            }
            publish(&node, t, overruns);
            k += 1;
        }
    }
    let (st, fault) = node.status();
    let _ = bus.send(&status.frame(
        if st == NodeState::Running {
            NodeState::Ready
        } else {
            st
        },
        fault,
        node.rx_stats(),
        overruns,
    ));
    let mut out = summary(
        "controller",
        k,
        k as f64 * period_sim,
        &hist,
        overruns,
        node.rx_stats(),
        &events,
        timer.period_ns(),
    );
    out["stopped_by_rig"] = json!(stopped);
    Ok(out)
}

/// The command line of both node processes.
#[derive(clap::Args, Debug, Clone)]
pub struct NodeCli {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// CAN interface.
    #[arg(long, default_value = "vcan0")]
    pub bus: String,
    /// Run id of the rig's control frames.
    #[arg(long, default_value_t = 1)]
    pub run_id: u16,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0, value_parser = crate::cli::positive)]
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
    #[arg(long, default_value_t = 30.0, value_parser = crate::cli::positive)]
    pub start_timeout: f64,
    /// Publish one telemetry sample per step on the iceoryx2 services of this run folder.
    #[arg(long, requires = "run_name")]
    pub telemetry_dir: Option<PathBuf>,
    /// The run's name, which names its telemetry services.
    #[arg(long)]
    pub run_name: Option<String>,
}

impl From<NodeCli> for NodeArgs {
    fn from(c: NodeCli) -> Self {
        NodeArgs {
            scenario: c.scenario,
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
        }
    }
}

/// The plant's per-step telemetry: a publisher, or nothing. Publishing never blocks the loop for
/// long (see [`crate::telemetry::Backpressure`]); a sample that cannot be delivered is counted.
pub fn plant_publisher(args: &NodeArgs) -> Result<impl FnMut(&PlantNode, f64, u64)> {
    use crate::telemetry::{PlantSample, TelemetryConfig, TelemetryPublisher};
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
    let mut cursor = crate::scenario::ProfileCursor::default();
    Ok(move |node: &PlantNode, t: f64, overruns: u64| {
        let Some(p) = publisher.as_mut() else { return };
        let x = node.motor().state;
        let u = *node.applied();
        let (state, fault) = node.status();
        let sample = PlantSample {
            seq,
            t,
            x1: x.x1,
            x2: x.x2,
            w: x.w,
            t_m: node.load_at(t, &mut cursor),
            t_e: node.motor().torque(&u),
            u1: u.u1,
            u2: u.u2,
            u3: u.u3,
            overruns,
            state: state as u8,
            fault: fault as u8,
        };
        // Loss is counted by the publisher and proved by the recorder's seq check.
        let _ = p.publish(&sample);
        seq += 1;
    })
}

/// The controller's per-step telemetry, as for the plant. It carries the controller's own
/// estimate ĉ1; the rig, which knows c1, turns it into κ.
pub fn controller_publisher(args: &NodeArgs) -> Result<impl FnMut(&ControllerNode, f64, u64)> {
    use crate::telemetry::{ControllerSample, TelemetryConfig, TelemetryPublisher};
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
        let c = node.last_command();
        let (state, fault) = node.status();
        let sample = ControllerSample {
            seq,
            t,
            w_meas: node.speed(),
            w_ref: node.w_ref(),
            integral: node.ifoc().integral(),
            u1: c.slip,
            u2: c.id,
            u3: c.iq,
            c1_hat: node.c1_hat(),
            overruns,
            state: state as u8,
            fault: fault as u8,
        };
        let _ = p.publish(&sample);
        seq += 1;
    })
}
