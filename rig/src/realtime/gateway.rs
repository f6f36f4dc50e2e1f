//! `rig gateway`: a real-time process that forwards frames between two CAN interfaces — the
//! plant's side and the controller's side — and applies the scenario's bus faults on the run's
//! time, through the same [`FaultModel`] as the in-process bus, so a fault gives the same frames
//! over SocketCAN as in simulation.
//!
//! Run time is the plant's simulated time, the clock of the trace and of every expectation:
//! each speed feedback of the run carries it (`PlantTime`, unwrapped past its 24-bit range),
//! and between two feedback frames it advances at the time scale from the last one. Before
//! the first feedback it counts from the rig's `Start` for the gateway's run (a `RigControl`
//! frame protected under the run identity, seen on the plant's side); before the start,
//! frames pass unchanged (the nodes' `Ready` announcements). So a plant whose loop falls
//! behind the wall clock (a loaded machine) meets its faults at the same simulated instants as
//! in simulation. A frame the
//! model delays is held and sent when due; a dropped one is not sent; an altered one is sent as
//! altered; what a fault injects (a babbling node's frames, error frames) goes to both sides.
//! With a bitrate every frame then crosses the wire model ([`crate::experiment::wire::Wire`]) on the run's
//! clock, and is sent when the model delivers it: its stuffed length's time after it won the
//! bus by arbitration. A frame meets the models at its arrival (the kernel's receive stamp);
//! a frame the wire has committed goes out up to the gateway's measured wake-up latency
//! (`wire_lead_us`, at most 1 ms) before its delivery time, so that on average it leaves on
//! time, while arbitration is still decided at the true time. Error frames seen on either side
//! are counted, not forwarded. Error-frame
//! faults are refused on a real interface, whose driver transmits no error frame a program
//! writes.
//!
//! The process prints `ready` on stdout once both sockets are open, and its JSON summary when
//! its standard input closes (the rig closes it after the nodes have stopped) or at the rig's
//! `Stop` plus a grace time; it dies with the rig that started it.

use crate::experiment::bus::{BusEvent, Transport};
use crate::experiment::faults::{BusCounters, FaultModel, Injection, Verdict, ERROR_FRAME_CLASS};
use crate::experiment::scenario::Fault;
use crate::experiment::wire::{Wire, WireItem};
use crate::realtime::rt::{now_ns, LatencyHistogram};
use crate::realtime::socketcan::SocketCanBus;
use anyhow::Result;
use ifoc_protocol::{Frame, RigCommand};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// What the gateway is given: the scenario's bus faults and its bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GatewaySetup {
    /// The bus faults (`kill_process` is not one and is not given).
    pub faults: Vec<Fault>,
    /// The wire model's bitrate (bit/s); none: frames pass at once.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bitrate: Option<u32>,
}

impl GatewaySetup {
    /// The gateway's part of a scenario.
    pub fn of(s: &crate::experiment::scenario::Scenario) -> Self {
        GatewaySetup {
            faults: s
                .faults
                .iter()
                .filter(|f| crate::experiment::faults::is_bus_fault(f))
                .cloned()
                .collect(),
            bitrate: s.bus.bitrate,
        }
    }

    /// Whether a scenario needs the gateway: a bus fault or a bitrate.
    pub fn needed(s: &crate::experiment::scenario::Scenario) -> bool {
        s.bus.bitrate.is_some() || s.faults.iter().any(crate::experiment::faults::is_bus_fault)
    }
}

/// How the gateway runs.
#[derive(Debug, Clone)]
pub struct GatewayOptions {
    /// The plant's interface (where the rig's control frames come from).
    pub plant_side: String,
    /// The controller's interface.
    pub controller_side: String,
    /// The run identity.
    pub run_id: u32,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// After the rig's `Stop`, forward for this long (wall) and end.
    pub stop_grace: Duration,
}

/// Where a frame came from (the wire model's sender index): a node's side, or a fault.
const FROM_PLANT: usize = 0;
const FROM_CONTROLLER: usize = 1;
const FROM_FAULT: usize = 2;

/// What the gateway did, printed as JSON at its end: the same type on both sides of the pipe.
#[derive(Debug, Clone, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GatewaySummary {
    /// Whether the rig's `Start` was seen.
    pub started: bool,
    /// Run time reached (s).
    pub t_end: f64,
    /// Frames sent to the controller's side.
    pub to_controller: u64,
    /// Frames sent to the plant's side.
    pub to_plant: u64,
    /// What the faults did (frames offered after the start only).
    pub faults: BusCounters,
    /// Frames passed before the start, unchanged.
    pub before_start: u64,
    /// Error frames seen on either side (not forwarded: the faults' own go to both sides).
    pub error_frames: u64,
    /// Frames that could not be sent (the interface refused them).
    pub send_errors: u64,
    /// Most frames held for a delay at once.
    pub max_held: usize,
    /// From a frame's arrival (the kernel's receive stamp) to its send, for frames sent at
    /// once, without a bitrate (µs percentiles).
    pub forward_us: serde_json::Value,
    /// The wire model's figures, with a bitrate: per-frame delay from offer to delivery on the
    /// run's clock, bus load.
    pub wire: Option<crate::experiment::wire::WireSummary>,
    /// Frames the wire model delivered that the gateway sent after their delivery time, by how
    /// much (wall µs), with a bitrate.
    pub wire_late_us: serde_json::Value,
    /// Those it sent before their delivery time (committed frames go out up to the lead
    /// early), by how much (wall µs).
    pub wire_early_us: serde_json::Value,
    /// The lead at the end (wall µs): the gateway's wake-up latency as it measured it.
    pub wire_lead_us: f64,
}

/// Why a gateway refuses its setup before it forwards anything.
pub fn refusal(setup: &GatewaySetup, opts: &GatewayOptions) -> Option<String> {
    let error_frames = setup
        .faults
        .iter()
        .any(|f| f.kind == crate::experiment::scenario::FaultKind::ErrorFrames);
    if error_frames {
        for iface in [&opts.plant_side, &opts.controller_side] {
            if !crate::realtime::socketcan::is_virtual(iface) {
                return Some(format!(
                    "error_frames needs a medium that carries an error frame written by a program: {iface} is a real CAN interface, whose driver sends no such thing; run the scenario over vcan, or without error_frames"
                ));
            }
        }
    }
    None
}

/// Runs the gateway until `stop` is set (or the rig's `Stop` plus the grace time).
pub fn run(
    setup: &GatewaySetup,
    opts: &GatewayOptions,
    stop: &AtomicBool,
) -> Result<GatewaySummary> {
    if let Some(why) = refusal(setup, opts) {
        anyhow::bail!(why);
    }
    let mut plant = SocketCanBus::open(&opts.plant_side)?;
    let mut ctrl = SocketCanBus::open(&opts.controller_side)?;
    // Kernel receive stamps: a frame meets the fault model and the wire at the time it
    // arrived, not when the gateway got round to reading it.
    plant.enable_logging(1 << 20)?;
    ctrl.enable_logging(1 << 20)?;
    println!("ready");
    let mut model = FaultModel::new(&setup.faults, opts.run_id);
    let mut wire = setup
        .bitrate
        .map(|b| crate::experiment::wire::node_wire(b, FROM_FAULT));
    // Frames a fault delays, until they go on the wire (or out): (run time, sender, frame), in
    // time order.
    let mut held: VecDeque<(f64, usize, Frame)> = VecDeque::with_capacity(256);
    let mut start_ns: Option<i64> = None;
    let mut stop_at_ns: Option<i64> = None;
    let mut hist = LatencyHistogram::default();
    let mut late = (LatencyHistogram::default(), LatencyHistogram::default());
    let mut sum = GatewaySummary {
        started: false,
        t_end: 0.0,
        to_controller: 0,
        to_plant: 0,
        faults: BusCounters::default(),
        before_start: 0,
        error_frames: 0,
        send_errors: 0,
        max_held: 0,
        forward_us: serde_json::Value::Null,
        wire: None,
        wire_late_us: serde_json::Value::Null,
        wire_early_us: serde_json::Value::Null,
        wire_lead_us: 0.0,
    };
    let feedback_id = ifoc_protocol::bundled_codec().id(ifoc_protocol::MessageKind::SpeedFeedback);
    // (plant time, when its feedback was read): the clock's anchor once feedback flows.
    let mut anchor: Option<(f64, i64)> = None;
    let mut unwrap = PlantClock::default();
    let run_time = |start: Option<i64>, anchor: Option<(f64, i64)>, now: i64| match (start, anchor)
    {
        (None, _) => f64::NEG_INFINITY,
        (Some(_), Some((t, at))) => t + (now - at) as f64 * 1e-9 * opts.time_scale,
        (Some(s), None) => (now - s) as f64 * 1e-9 * opts.time_scale,
    };
    // Sends what came from `from` to the other side (what a fault made, to both).
    let out = |from: usize,
               ev: BusEvent,
               plant: &mut SocketCanBus,
               ctrl: &mut SocketCanBus,
               sum: &mut GatewaySummary| {
        let sides: &[usize] = match from {
            FROM_PLANT => &[FROM_CONTROLLER],
            FROM_CONTROLLER => &[FROM_PLANT],
            _ => &[FROM_PLANT, FROM_CONTROLLER],
        };
        for &side in sides {
            let (bus, n) = match side {
                FROM_PLANT => (&mut *plant, &mut sum.to_plant),
                _ => (&mut *ctrl, &mut sum.to_controller),
            };
            let r = match ev {
                BusEvent::Frame(f) => bus.send(&f),
                BusEvent::ErrorFrame(class) => bus.send_error_frame(class),
            };
            match r {
                Ok(()) => *n += 1,
                Err(_) => sum.send_errors += 1,
            }
        }
    };
    // The gateway's wake-up latency (wall s): committed frames go out this much before their
    // delivery time, so that on average they leave when the model says (arbitration is still
    // decided at the true time: only what is already on the model's bus goes early).
    let lead = std::cell::Cell::new(0.0_f64);
    // Sends what the wire delivers by run time `until` and what it has committed for delivery
    // within the lead of the clock's `t`, recording how late (or early) each went out.
    let deliver = |wire: &mut Option<Wire>,
                   until: f64,
                   t: f64,
                   plant: &mut SocketCanBus,
                   ctrl: &mut SocketCanBus,
                   sum: &mut GatewaySummary,
                   late: &mut (LatencyHistogram, LatencyHistogram)| {
        let Some(w) = wire.as_mut() else { return };
        let ahead = t + lead.get() * opts.time_scale;
        while let Some(d) = w.pop_due(until).or_else(|| w.pop_committed(ahead)) {
            let ev = match d.what {
                WireItem::Frame(f) => BusEvent::Frame(f),
                WireItem::ErrorFrame => BusEvent::ErrorFrame(ERROR_FRAME_CLASS),
            };
            out(d.from, ev, plant, ctrl, sum);
            let off_ns = ((t - d.at) / opts.time_scale * 1e9) as i64;
            if off_ns >= 0 {
                late.0.record(off_ns);
            } else {
                late.1.record(-off_ns);
            }
        }
    };
    // Everything due by run time `t`: the faults' injections and the delayed frames go onto the
    // wire (or out) in time order, the wire moved on to each one's time before it is offered
    // (so a babbler's next frame meets the bus as it is then); then what the wire delivers by
    // `t` goes out. Called at every wake-up and before each frame read is offered, so what the
    // wire sees is in time order however late the gateway woke.
    #[allow(clippy::too_many_arguments)]
    let pump = |t: f64,
                model: &mut FaultModel,
                held: &mut VecDeque<(f64, usize, Frame)>,
                wire: &mut Option<Wire>,
                plant: &mut SocketCanBus,
                ctrl: &mut SocketCanBus,
                sum: &mut GatewaySummary,
                late: &mut (LatencyHistogram, LatencyHistogram)| {
        loop {
            let inj = model.next_injection().filter(|&ti| ti <= t);
            let due = held.front().map(|(at, _, _)| *at).filter(|&at| at <= t);
            let (at, from, ev) = match (inj, due) {
                (Some(ti), d) if d.is_none_or(|d| ti <= d) => {
                    let Some((at, what)) = model.take_injection(t) else {
                        break;
                    };
                    let ev = match what {
                        Injection::Frame(f) => BusEvent::Frame(f),
                        Injection::ErrorFrame => BusEvent::ErrorFrame(ERROR_FRAME_CLASS),
                    };
                    (at, FROM_FAULT, ev)
                }
                (_, Some(_)) => {
                    let (at, from, f) = held.pop_front().expect("a held frame");
                    (at, from, BusEvent::Frame(f))
                }
                _ => break,
            };
            deliver(wire, at, t, plant, ctrl, sum, late);
            match (wire.as_mut(), ev) {
                (Some(w), BusEvent::Frame(f)) => w.offer(at, from, f),
                (Some(w), BusEvent::ErrorFrame(_)) => w.offer_error_frame(at),
                (None, ev) => out(from, ev, plant, ctrl, sum),
            }
        }
        deliver(wire, t, t, plant, ctrl, sum, late);
    };
    loop {
        let now = now_ns();
        if stop.load(Ordering::SeqCst) || stop_at_ns.is_some_and(|s| now >= s) {
            break;
        }
        let t = run_time(start_ns, anchor, now);
        pump(
            t, &mut model, &mut held, &mut wire, &mut plant, &mut ctrl, &mut sum, &mut late,
        );
        // Awake for the next delayed frame, injection and transmission start, and a lead
        // before the next delivery.
        let (start, delivery) = wire.as_ref().map_or((None, None), |w| w.next_instants());
        let next = [
            held.front().map(|(at, _, _)| *at),
            model.next_injection(),
            start,
            delivery.map(|d| d - lead.get() * opts.time_scale),
        ]
        .into_iter()
        .flatten()
        .fold(f64::INFINITY, f64::min);
        let wait = if next.is_finite() && t.is_finite() {
            Duration::from_secs_f64(((next - t) / opts.time_scale).clamp(0.0, 0.005))
        } else {
            Duration::from_millis(5)
        };
        let wake_target = now_ns() + wait.as_nanos() as i64;
        let (from_plant, from_ctrl) = SocketCanBus::wait_either(&plant, &ctrl, wait)?;
        if !from_plant && !from_ctrl && wire.is_some() && wait < Duration::from_millis(5) {
            // A timed wake-up: how late it came, into the lead (at most 1 ms).
            let lateness = (now_ns() - wake_target).max(0) as f64 * 1e-9;
            lead.set((lead.get() + 0.05 * (lateness - lead.get())).clamp(0.0, 1e-3));
        }
        for (readable, from) in [(from_plant, FROM_PLANT), (from_ctrl, FROM_CONTROLLER)] {
            if !readable {
                continue;
            }
            loop {
                let got = match from {
                    FROM_PLANT => plant.try_recv_stamped()?,
                    _ => ctrl.try_recv_stamped()?,
                };
                let Some(got) = got else { break };
                let ev = got.event;
                // The kernel's stamp (CLOCK_REALTIME) on the monotonic clock, never later than
                // now.
                let now = now_ns();
                let read_ns = (got.t_ns - (crate::realtime::rt::realtime_ns() - now)).min(now);
                let f = match ev {
                    BusEvent::Frame(f) => f,
                    BusEvent::ErrorFrame(_) => {
                        sum.error_frames += 1;
                        continue;
                    }
                };
                match crate::experiment::node_loop::rig_command(&f, opts.run_id) {
                    Some(RigCommand::Start) if start_ns.is_none() && from == FROM_PLANT => {
                        start_ns = Some(read_ns);
                        sum.started = true;
                    }
                    Some(RigCommand::Stop) if stop_at_ns.is_none() => {
                        stop_at_ns = Some(read_ns + opts.stop_grace.as_nanos() as i64);
                    }
                    _ => {}
                }
                if start_ns.is_none() {
                    sum.before_start += 1;
                    out(from, BusEvent::Frame(f), &mut plant, &mut ctrl, &mut sum);
                    continue;
                }
                if from == FROM_PLANT
                    && f.id == feedback_id
                    && ifoc_protocol::crc_matches(&f, opts.run_id)
                {
                    if let Ok(ifoc_protocol::Message::SpeedFeedback(fb)) =
                        ifoc_protocol::bundled_codec().decode(&f)
                    {
                        anchor = Some((unwrap.continuous(fb.plant_time), read_ns));
                    }
                }
                let t = run_time(start_ns, anchor, read_ns);
                pump(
                    t, &mut model, &mut held, &mut wire, &mut plant, &mut ctrl, &mut sum, &mut late,
                );
                match model.apply(t, &f) {
                    Verdict::Drop => {}
                    Verdict::Deliver { at, frame } if at <= t => match wire.as_mut() {
                        Some(w) => w.offer(t, from, frame),
                        None => {
                            out(
                                from,
                                BusEvent::Frame(frame),
                                &mut plant,
                                &mut ctrl,
                                &mut sum,
                            );
                            hist.record(now_ns() - read_ns);
                        }
                    },
                    Verdict::Deliver { at, frame } => {
                        let pos = held
                            .iter()
                            .rposition(|(a, _, _)| *a <= at)
                            .map_or(0, |p| p + 1);
                        held.insert(pos, (at, from, frame));
                        sum.max_held = sum.max_held.max(held.len());
                    }
                }
            }
        }
    }
    sum.t_end = run_time(start_ns, anchor, now_ns()).max(0.0);
    sum.faults = model.counters();
    sum.forward_us = hist.to_json();
    if let Some(w) = wire.as_ref() {
        sum.wire = Some(w.stats_ref().summary(sum.t_end));
        sum.wire_late_us = late.0.to_json();
        sum.wire_early_us = late.1.to_json();
        sum.wire_lead_us = lead.get() * 1e6;
    }
    tracing::info!(
        t_end = sum.t_end,
        to_controller = sum.to_controller,
        to_plant = sum.to_plant,
        faults = ?sum.faults,
        send_errors = sum.send_errors,
        "gateway ended"
    );
    Ok(sum)
}

/// The plant's time from its 24-bit wire value: a step backwards by more than half the range
/// is a wrap.
#[derive(Debug, Default, Clone, Copy)]
struct PlantClock {
    last: f64,
    wraps: f64,
}

use crate::experiment::nodes::PLANT_TIME_PERIOD;

impl PlantClock {
    fn continuous(&mut self, wire: f64) -> f64 {
        if wire < self.last - PLANT_TIME_PERIOD / 2.0 {
            self.wraps += PLANT_TIME_PERIOD;
        }
        self.last = wire;
        wire + self.wraps
    }
}

/// Sets `stop` when standard input reaches its end (the rig closes it to end the gateway).
pub fn stop_on_stdin_eof() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = Arc::clone(&stop);
    std::thread::spawn(move || {
        let mut sink = Vec::new();
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink);
        s.store(true, Ordering::SeqCst);
    });
    stop
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_the_gateway_prints_reads_back_as_the_rig_reads_it() {
        let mut sum = GatewaySummary {
            started: true,
            t_end: 2.0,
            to_controller: 2026,
            to_plant: 1994,
            faults: BusCounters::default(),
            before_start: 2,
            error_frames: 0,
            send_errors: 0,
            max_held: 3,
            forward_us: serde_json::Value::Null,
            wire: Some(crate::experiment::wire::WireSummary {
                frames: 4018,
                dropped: 0,
                error_frames: 0,
                load: 0.48,
                span_s: 2.0,
                p50_us: Some(242.0),
                p99_us: None,
                mean_us: Some(255.1),
                max_us: Some(5750.0),
            }),
            wire_late_us: LatencyHistogram::default().to_json(),
            wire_early_us: LatencyHistogram::default().to_json(),
            wire_lead_us: 276.8,
        };
        sum.faults.corrupted = 100;
        let line = serde_json::to_string(&sum).unwrap();
        let back: GatewaySummary = serde_json::from_str(&line).unwrap();
        assert_eq!(serde_json::to_string(&back).unwrap(), line);
        // Not a summary: refused, not taken for one.
        assert!(serde_json::from_str::<GatewaySummary>(r#"{"started": true}"#).is_err());
    }

    #[test]
    fn the_plant_clock_unwraps_its_wire_value() {
        let mut c = PlantClock::default();
        assert_eq!(c.continuous(0.5), 0.5);
        assert_eq!(c.continuous(1677.7), 1677.7);
        assert!((c.continuous(0.0001) - 1677.7217).abs() < 1e-9);
        assert!(
            (c.continuous(0.0002) - 1677.7218).abs() < 1e-9,
            "no second wrap"
        );
    }
}
