//! `rig bridge`: the node a real device plays in a run (`rig run --external plant` or
//! `--external controller`).
//!
//! One process, one thread, two sockets: the rig's bus, where it is the plant node or the
//! controller node (the rig's message set, the run's identity), and the device's bus, where it
//! speaks the device's DBC through its profile. What it decides is
//! [`crate::experiment::device::link`]'s ([`PlantLink`], [`ControllerLink`]); here are the
//! sockets, the clock, the telemetry and the signals, the same for both.
//!
//! Before anything: the device must answer (a valid frame of the profile) within a few of its
//! timeouts, or the bridge exits having sent nothing. Armed (`--arm`) with a device playing the
//! plant, a watchdog process (`rig bench watchdog`) is started before the first frame goes out;
//! it trips the device if this process dies (a controller device is left by its speed feedback
//! stopping, which its own timeout answers). Listen-only (the default), every frame for the device is built and
//! counted, the first ones shown, none sent: the device's own traffic is still read and relayed.
//! A signal (SIGINT, SIGTERM; the rig's death sends SIGTERM) ends the run with the zero-current
//! command and the disable, as the run's end and the rig's Stop do.

use crate::experiment::bus::{BusEvent, Transport};
use crate::experiment::device::link::{
    ControllerLink, LinkCounts, Out, PlantLink, Trip, TripCause,
};
use crate::experiment::device::{DeviceProfile, DeviceSilent};
use crate::experiment::node_loop::rig_command;
use crate::experiment::nodes::{ControllerSetup, NodeEvent, PlantSetup, StatusTx};
use crate::experiment::scenario::ProfileCursor;
use crate::realtime::device::{ArmedSocket, DeviceFrame, ListenSocket, WatchdogInfo};
use crate::realtime::node_process::{
    read_setup, Latency, NodeArgs, NodeEventEntry, NodeSummary, RxCounts,
};
use crate::realtime::rt::LatencyHistogram;
use crate::realtime::socketcan::SocketCanBus;
use crate::realtime::telemetry::{ControllerSample, PlantSample};
use anyhow::Result;
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{FaultCode, Frame, MessageKind, Node, NodeState, RigCommand, RxStats};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What `rig bridge` is told.
#[derive(Debug, Clone)]
pub struct BridgeArgs {
    /// The plant node's arguments: its setup, the rig's bus, run identity, time scale,
    /// telemetry.
    pub node: NodeArgs,
    /// The device's profile.
    pub profile: PathBuf,
    /// The device's bus.
    pub device_bus: String,
    /// Transmit on the device's bus.
    pub arm: bool,
    /// Forward every this many commands (the device's period over the controller's).
    pub every: u64,
    /// The pid of the rig.
    pub parent_pid: Option<u32>,
}

/// What the bridge adds to the plant's summary: the device's side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DeviceSide {
    /// The profile's name.
    pub profile: String,
    /// The device's bus.
    pub bus: String,
    /// Whether frames were transmitted to the device.
    pub armed: bool,
    /// Frames transmitted on the device's bus (0 unless armed).
    pub transmitted: u64,
    /// The first frames built for the device, as candump would log them (listen-only: what
    /// would have been sent).
    pub first_frames: Vec<String>,
    /// What crossed the link.
    pub counts: LinkCounts,
    /// Why and when the device was put in its safe state.
    pub trip: Option<Trip>,
    /// Microseconds from the trip's detection to its zero-current frame leaving (to the
    /// device when it plays the plant, to the rig's plant when it plays the controller).
    pub trip_to_zero_current_us: Option<f64>,
    /// The watchdog that outlives the bridge (armed only).
    pub watchdog: Option<WatchdogInfoSerde>,
    /// The device's last speed (rad/s).
    pub last_speed: Option<f64>,
}

/// [`WatchdogInfo`] in a summary that reads back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WatchdogInfoSerde {
    /// Its pid.
    pub pid: u32,
    /// Its silence (ms).
    pub silence_ms: f64,
}

impl From<WatchdogInfo> for WatchdogInfoSerde {
    fn from(w: WatchdogInfo) -> Self {
        WatchdogInfoSerde {
            pid: w.pid,
            silence_ms: w.silence_ms,
        }
    }
}

/// How long the device has to answer before the start (s): five of its receive timeouts, at
/// least a second.
pub fn answer_within(profile: &DeviceProfile) -> f64 {
    let t = crate::realtime::device::shortest_feedback_timeout(profile);
    if t.is_finite() {
        (5.0 * t).max(1.0)
    } else {
        1.0
    }
}

/// What the bridge's loop asks of either link.
trait Link {
    /// The node it plays.
    const NODE: Node;
    /// What it takes from the rig's bus.
    const RECEIVES: MessageKind;
    fn answered(&self) -> bool;
    fn start(&mut self, now: f64, out: &mut impl FnMut(Out));
    fn on_rig_frame(&mut self, f: &Frame, now: f64, out: &mut impl FnMut(Out));
    fn on_device_frame(&mut self, f: &DeviceFrame, now: f64, out: &mut impl FnMut(Out));
    fn on_error_frame(&mut self, t: f64);
    fn tick(&mut self, now: f64, out: &mut impl FnMut(Out)) -> Option<NodeEvent>;
    fn stop(&mut self, cause: TripCause, now: f64, out: &mut impl FnMut(Out));
    fn trip(&self) -> Option<&Trip>;
    fn counts(&self) -> LinkCounts;
    fn status(&self) -> (NodeState, FaultCode);
    fn rx(&self) -> RxStats;
    fn take_detection(&mut self) -> Option<(f64, NodeEvent)>;
}

impl Link for PlantLink<'_> {
    const NODE: Node = Node::Plant;
    const RECEIVES: MessageKind = MessageKind::CurrentCommand;
    fn answered(&self) -> bool {
        PlantLink::answered(self)
    }
    fn start(&mut self, now: f64, out: &mut impl FnMut(Out)) {
        PlantLink::start(self, now, out)
    }
    fn on_rig_frame(&mut self, f: &Frame, now: f64, out: &mut impl FnMut(Out)) {
        PlantLink::on_rig_frame(self, f, now, out)
    }
    fn on_device_frame(&mut self, f: &DeviceFrame, now: f64, out: &mut impl FnMut(Out)) {
        PlantLink::on_device_frame(self, f.id, f.extended, f.payload(), now, out)
    }
    fn on_error_frame(&mut self, t: f64) {
        self.node_mut().on_error_frame(t)
    }
    fn tick(&mut self, now: f64, out: &mut impl FnMut(Out)) -> Option<NodeEvent> {
        PlantLink::tick(self, now, out)
    }
    fn stop(&mut self, cause: TripCause, now: f64, out: &mut impl FnMut(Out)) {
        PlantLink::stop(self, cause, now, out)
    }
    fn trip(&self) -> Option<&Trip> {
        PlantLink::trip(self)
    }
    fn counts(&self) -> LinkCounts {
        PlantLink::counts(self)
    }
    fn status(&self) -> (NodeState, FaultCode) {
        self.node().status()
    }
    fn rx(&self) -> RxStats {
        *self.node().rx_stats()
    }
    fn take_detection(&mut self) -> Option<(f64, NodeEvent)> {
        self.node_mut().take_detection()
    }
}

impl Link for ControllerLink<'_> {
    const NODE: Node = Node::Controller;
    const RECEIVES: MessageKind = MessageKind::SpeedFeedback;
    fn answered(&self) -> bool {
        ControllerLink::answered(self)
    }
    fn start(&mut self, _now: f64, _out: &mut impl FnMut(Out)) {
        ControllerLink::start(self)
    }
    fn on_rig_frame(&mut self, f: &Frame, now: f64, out: &mut impl FnMut(Out)) {
        ControllerLink::on_rig_frame(self, f, now, out)
    }
    fn on_device_frame(&mut self, f: &DeviceFrame, now: f64, out: &mut impl FnMut(Out)) {
        ControllerLink::on_device_frame(self, f.id, f.extended, f.payload(), now, out)
    }
    fn on_error_frame(&mut self, t: f64) {
        self.node_mut().on_error_frame(t)
    }
    fn tick(&mut self, now: f64, out: &mut impl FnMut(Out)) -> Option<NodeEvent> {
        ControllerLink::tick(self, now, out)
    }
    fn stop(&mut self, cause: TripCause, now: f64, out: &mut impl FnMut(Out)) {
        ControllerLink::stop(self, cause, now, out)
    }
    fn trip(&self) -> Option<&Trip> {
        ControllerLink::trip(self)
    }
    fn counts(&self) -> LinkCounts {
        ControllerLink::counts(self)
    }
    fn status(&self) -> (NodeState, FaultCode) {
        self.node().status()
    }
    fn rx(&self) -> RxStats {
        *self.node().rx_stats()
    }
    fn take_detection(&mut self) -> Option<(f64, NodeEvent)> {
        self.node_mut().take_detection()
    }
}

/// The bridge of a device playing the plant: returns its summary (the plant's, with
/// [`DeviceSide`]); `publish` gets a plant sample per speed the device reports (its fluxes and
/// electrical torque NaN: not measured; its load the scenario's).
pub fn run_bridge(
    args: &BridgeArgs,
    stop: &AtomicBool,
    mut publish: impl FnMut(&mut PlantSample),
) -> Result<NodeSummary> {
    let profile = DeviceProfile::from_file(&args.profile).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut setup: PlantSetup = read_setup(&args.node.setup)?;
    setup.config.run = args.node.run_id;
    let link = PlantLink::new(&profile, &setup, args.node.time_scale, args.every)
        .map_err(anyhow::Error::msg)?;
    let steps = setup.schedule.steps as f64 * setup.config.step;
    let status_every = setup.schedule.status_every as f64 * setup.config.step;
    let mut cursor = ProfileCursor::default();
    let feedback_id = codec().id(MessageKind::SpeedFeedback);
    let mut summary = run_link(
        args,
        stop,
        &profile,
        link,
        (steps, status_every),
        |link: &PlantLink, t, f: &Frame| {
            if f.id != feedback_id {
                return false;
            }
            let (st, fault) = link.node().status();
            let u = link.sent();
            let mut s = PlantSample {
                seq: 0,
                t,
                x1: f64::NAN,
                x2: f64::NAN,
                w: link.speed().unwrap_or(f64::NAN),
                t_m: link.node().load_at(t, &mut cursor),
                t_e: f64::NAN,
                u1: u.u1,
                u2: u.u2,
                u3: u.u3,
                overruns: 0,
                state: st as u8,
                fault: fault as u8,
            };
            publish(&mut s);
            true
        },
        |link: &PlantLink| (link.speed(), Some(*link.node().guard_stats())),
    )?;
    summary.node = "plant".into();
    Ok(summary)
}

/// The bridge of a device playing the controller: returns its summary (the controller's, with
/// [`DeviceSide`]); `publish` gets a controller sample per command of the device passed on
/// (its speed reference and estimate ĉ1 the scenario's, its integral NaN: not measured).
pub fn run_controller_bridge(
    args: &BridgeArgs,
    stop: &AtomicBool,
    mut publish: impl FnMut(&ControllerSample),
) -> Result<NodeSummary> {
    let profile = DeviceProfile::from_file(&args.profile).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut setup: ControllerSetup = read_setup(&args.node.setup)?;
    setup.config.run = args.node.run_id;
    let link = ControllerLink::new(&profile, &setup, args.node.time_scale, args.every)
        .map_err(anyhow::Error::msg)?;
    let steps = setup.schedule.steps as f64 * setup.config.period;
    let status_every = setup.schedule.status_every as f64 * setup.config.period;
    let command_id = codec().id(MessageKind::CurrentCommand);
    let mut seq = 0u64;
    let mut summary = run_link(
        args,
        stop,
        &profile,
        link,
        (steps, status_every),
        |link: &ControllerLink, t, f: &Frame| {
            if f.id != command_id {
                return false;
            }
            let cfg = link.node().config();
            let (st, fault) = link.node().status();
            let c = link.sent();
            let s = ControllerSample {
                seq,
                t,
                w_meas: link.node().speed(),
                w_ref: cfg.speed_ref.value(t),
                integral: f64::NAN,
                u1: c.slip,
                u2: c.i_d,
                u3: c.i_q,
                c1_hat: cfg.c1_hat.value(t),
                overruns: 0,
                state: st as u8,
                fault: fault as u8,
            };
            seq += 1;
            publish(&s);
            true
        },
        |link: &ControllerLink| (Some(link.node().speed()), None),
    )?;
    summary.node = "controller".into();
    Ok(summary)
}

/// The loop of either bridge: the device's answer, Ready until Start, then frames both ways
/// until the run's end (`times`: its duration and status interval, simulated s), a Stop or a
/// signal; the zero-current end. `sample(link, t, frame)` is called for each frame sent on
/// the rig's bus and says whether it published a sample; `last(link)` gives the last speed and
/// the guard's counts for the summary.
fn run_link<L: Link>(
    args: &BridgeArgs,
    stop: &AtomicBool,
    profile: &DeviceProfile,
    mut link: L,
    (duration, status_every): (f64, f64),
    mut sample: impl FnMut(&L, f64, &Frame) -> bool,
    last: impl Fn(&L) -> (Option<f64>, Option<crate::experiment::nodes::GuardStats>),
) -> Result<NodeSummary> {
    let run = args.node.run_id;
    let time_scale = args.node.time_scale;
    let mut rig = SocketCanBus::open(&args.node.bus)?;
    rig.set_filters(&[codec().id(L::RECEIVES), codec().id(MessageKind::RigControl)])?;
    let mut dev = ListenSocket::open(&args.device_bus)?;
    let origin = Instant::now();
    // The device answers first, or nothing goes further.
    let within = answer_within(profile);
    while origin.elapsed().as_secs_f64() < within && !link.answered() {
        if let Some(f) = dev.recv(Duration::from_millis(20))? {
            link.on_device_frame(&f, 0.0, &mut |_| {});
        }
        if stop.load(Ordering::Relaxed) {
            anyhow::bail!("interrupted before the device answered; nothing was sent");
        }
    }
    if !link.answered() {
        return Err(anyhow::Error::new(DeviceSilent {
            bus: args.device_bus.clone(),
            profile: profile.name.clone(),
            within,
        }));
    }
    tracing::info!(profile = %profile.name, bus = %args.device_bus, "the device answers");
    // Armed, a plant device gets its watchdog before the first frame goes out.
    let (armed, watchdog, _watchdog_child) = if args.arm {
        let (info, child) = if L::NODE == Node::Plant {
            let silence = crate::realtime::device::watchdog_silence(profile);
            let child =
                crate::realtime::device::spawn_watchdog(profile, &args.device_bus, silence)?;
            (
                Some(WatchdogInfo {
                    pid: child.id(),
                    silence_ms: silence * 1e3,
                }),
                Some(child),
            )
        } else {
            (None, None)
        };
        (Some(ArmedSocket::open(&args.device_bus)?), info, child)
    } else {
        (None, None, None)
    };
    let mut status = StatusTx::new(L::NODE, run);
    // Ready until Start; the device is listened to meanwhile (a device that falls silent
    // before the start is an error, nothing sent).
    let timeout = crate::realtime::device::shortest_feedback_timeout(profile);
    let start_deadline = Instant::now() + Duration::from_secs_f64(args.node.start_timeout_s);
    let mut next_ready = Instant::now();
    let mut last_heard = Instant::now();
    let started = loop {
        if Instant::now() >= next_ready {
            rig.send(&status.frame(NodeState::Ready, FaultCode::None, &RxStats::default(), 0))?;
            next_ready += Duration::from_millis(100);
        }
        if Instant::now() >= start_deadline || stop.load(Ordering::Relaxed) {
            break false;
        }
        let (r, d) = SocketCanBus::wait_either_fd(&rig, dev.fd(), Duration::from_millis(5))?;
        if d {
            while let Some(f) = dev.recv(Duration::ZERO)? {
                let before = link.counts().feedback_valid;
                link.on_device_frame(&f, 0.0, &mut |_| {});
                if link.counts().feedback_valid > before {
                    last_heard = Instant::now();
                }
            }
        }
        if last_heard.elapsed().as_secs_f64() > timeout.max(0.0) * 20.0 {
            anyhow::bail!(
                "the device on {} fell silent before the start; nothing was sent",
                args.device_bus
            );
        }
        if r {
            let mut go = None;
            while let Some(ev) = rig.recv(Duration::ZERO)? {
                if let BusEvent::Frame(f) = ev {
                    match rig_command(&f, run) {
                        Some(RigCommand::Start) => go = Some(true),
                        Some(RigCommand::Stop) => go = Some(false),
                        _ => {}
                    }
                }
            }
            if let Some(g) = go {
                break g;
            }
        }
    };
    if !started {
        anyhow::bail!(
            "bridge: no Start for run {} within {} s; nothing was sent",
            run,
            args.node.start_timeout_s
        );
    }
    // The run.
    let start = Instant::now();
    let wall = |i: Instant| i.duration_since(start).as_secs_f64();
    let end_s = duration / time_scale;
    let status_wall = status_every / time_scale;
    let mut next_status = 0.0;
    let mut outbox: Vec<Out> = Vec::with_capacity(8);
    let mut first_frames: Vec<String> = Vec::new();
    let mut transmitted = 0u64;
    let mut events: Vec<NodeEventEntry> = Vec::new();
    let mut samples = 0u64;
    let mut trip_to_zero: Option<f64> = None;
    let mut tripped_seen = false;
    let mut stopped_by_rig = false;
    // Sends what the link asked for; a sample for each frame that makes one.
    let mut flush = |outbox: &mut Vec<Out>,
                     rig: &mut SocketCanBus,
                     link: &L,
                     detected: Option<Instant>|
     -> Result<()> {
        let now = Instant::now();
        for o in outbox.drain(..) {
            match o {
                Out::Device(f) => {
                    if first_frames.len() < 8 {
                        first_frames
                            .push(crate::realtime::device::candump_line(&args.device_bus, &f));
                    }
                    if let Some(s) = &armed {
                        s.send(&f)?;
                        transmitted += 1;
                    }
                    if let (Some(d), None) = (detected, trip_to_zero) {
                        trip_to_zero = Some(d.elapsed().as_secs_f64() * 1e6);
                    }
                }
                Out::Rig(f) => {
                    rig.send(&f)?;
                    // A controller device's trip ends in the plant's zero-current command.
                    if let (Node::Controller, Some(d), None) = (L::NODE, detected, trip_to_zero) {
                        trip_to_zero = Some(d.elapsed().as_secs_f64() * 1e6);
                    }
                    if sample(link, wall(now) * time_scale, &f) {
                        samples += 1;
                    }
                }
            }
        }
        Ok(())
    };
    link.start(0.0, &mut |o| outbox.push(o));
    flush(&mut outbox, &mut rig, &link, None)?;
    let tick = Duration::from_secs_f64((timeout / 8.0).clamp(1e-4, 1e-3));
    let cause = loop {
        let now = Instant::now();
        let t = wall(now);
        if t >= end_s {
            break TripCause::End;
        }
        if stop.load(Ordering::Relaxed) {
            break TripCause::Stopped;
        }
        let (r, d) = SocketCanBus::wait_either_fd(&rig, dev.fd(), tick)?;
        if r {
            let mut stop_now = false;
            while let Some(ev) = rig.recv(Duration::ZERO)? {
                match ev {
                    BusEvent::Frame(f) => {
                        if rig_command(&f, run) == Some(RigCommand::Stop) {
                            stop_now = true;
                            break;
                        }
                        let now = Instant::now();
                        let had_trip = link.trip().is_some();
                        link.on_rig_frame(&f, wall(now), &mut |o| outbox.push(o));
                        let detected = (!had_trip && link.trip().is_some()).then_some(now);
                        flush(&mut outbox, &mut rig, &link, detected)?;
                    }
                    BusEvent::ErrorFrame(_) => {
                        link.on_error_frame(wall(Instant::now()) * time_scale)
                    }
                }
            }
            if stop_now {
                stopped_by_rig = true;
                break TripCause::Stopped;
            }
        }
        if d {
            while let Some(f) = dev.recv(Duration::ZERO)? {
                let now = Instant::now();
                let had_trip = link.trip().is_some();
                link.on_device_frame(&f, wall(now), &mut |o| outbox.push(o));
                let detected = (!had_trip && link.trip().is_some()).then_some(now);
                flush(&mut outbox, &mut rig, &link, detected)?;
            }
        }
        let now = Instant::now();
        let had_trip = link.trip().is_some();
        if let Some(ev) = link.tick(wall(now), &mut |o| outbox.push(o)) {
            events.push(NodeEventEntry {
                t: wall(now) * time_scale,
                what: ev.what().into(),
            });
        }
        let detected = (!had_trip && link.trip().is_some()).then_some(now);
        flush(&mut outbox, &mut rig, &link, detected)?;
        while let Some((t, ev)) = link.take_detection() {
            events.push(NodeEventEntry {
                t,
                what: ev.what().into(),
            });
        }
        if link.trip().is_some() && !tripped_seen {
            tripped_seen = true;
            let trip = link.trip().cloned().expect("tripped");
            tracing::warn!(cause = ?trip.cause, detail = %trip.detail, "device trip: the safe state sent");
            events.push(NodeEventEntry {
                t: trip.at_s * time_scale,
                what: format!("device trip ({:?}): {}", trip.cause, trip.detail),
            });
            // The safe state is announced at once.
            next_status = t;
        }
        if t >= next_status {
            let (st, fault) = link.status();
            rig.send(&status.frame(st, fault, &link.rx(), 0))?;
            next_status += status_wall;
        }
    };
    let now = Instant::now();
    link.stop(cause, wall(now), &mut |o| outbox.push(o));
    flush(&mut outbox, &mut rig, &link, Some(now))?;
    let (st, fault) = link.status();
    let rx = link.rx();
    let st = if st == NodeState::Running {
        NodeState::Ready
    } else {
        st
    };
    let _ = rig.send(&status.frame(st, fault, &rx, 0));
    let counts = link.counts();
    tracing::info!(
        profile = %profile.name,
        armed = args.arm,
        transmitted,
        forwarded = counts.commands_forwarded,
        relayed = counts.speed_relayed,
        "bridge ended"
    );
    let period = profile
        .message_of(profile.i_q.at.message)
        .map(|m| m.period)
        .unwrap_or(0.0);
    let (last_speed, guard) = last(&link);
    Ok(NodeSummary {
        node: String::new(),
        steps: samples,
        t_end: wall(now) * time_scale,
        period_wall_us: period * 1e6,
        wakeup_latency_us: Latency::of(&LatencyHistogram::default()),
        overruns: 0,
        rx: RxCounts::from(&rx),
        events,
        events_dropped: 0,
        stopped_by_rig,
        policy: crate::realtime::rt::thread_policy(),
        answer_us: None,
        round_trip_us: None,
        round_trip_late: None,
        command_guard: guard,
        device: Some(DeviceSide {
            profile: profile.name.clone(),
            bus: args.device_bus.clone(),
            armed: args.arm,
            transmitted,
            first_frames,
            counts,
            trip: link.trip().cloned(),
            trip_to_zero_current_us: trip_to_zero,
            watchdog: watchdog.map(Into::into),
            last_speed,
        }),
    })
}
