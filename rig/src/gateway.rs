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
//! altered. Error frames are counted, not forwarded (a raw socket cannot send one).
//!
//! The process prints `ready` on stdout once both sockets are open, and its JSON summary when
//! its standard input closes (the rig closes it after the nodes have stopped) or at the rig's
//! `Stop` plus a grace time; it dies with the rig that started it.

use crate::bus::socketcan::SocketCanBus;
use crate::bus::{BusEvent, Transport};
use crate::faults::{BusCounters, FaultModel, Verdict};
use crate::rt::{now_ns, LatencyHistogram};
use crate::scenario::Fault;
use anyhow::Result;
use ifoc_protocol::{Frame, RigCommand};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// What the gateway is given: the scenario's bus faults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewaySetup {
    /// The bus faults (`kill_process` is not one and is not given).
    pub faults: Vec<Fault>,
}

impl GatewaySetup {
    /// The gateway's part of a scenario.
    pub fn of(s: &crate::scenario::Scenario) -> Self {
        GatewaySetup {
            faults: s
                .faults
                .iter()
                .filter(|f| crate::faults::is_bus_fault(f))
                .cloned()
                .collect(),
        }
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

/// One direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Plant,
    Controller,
}

/// What the gateway did, printed as JSON at its end.
#[derive(Debug, Clone, Serialize)]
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
    /// Error frames seen (not forwarded).
    pub error_frames: u64,
    /// Frames that could not be sent (the interface refused them).
    pub send_errors: u64,
    /// Most frames held for a delay at once.
    pub max_held: usize,
    /// From reading a frame to sending it, for frames sent at once (µs percentiles).
    pub forward_us: serde_json::Value,
}

/// Runs the gateway until `stop` is set (or the rig's `Stop` plus the grace time).
pub fn run(
    setup: &GatewaySetup,
    opts: &GatewayOptions,
    stop: &AtomicBool,
) -> Result<GatewaySummary> {
    let mut plant = SocketCanBus::open(&opts.plant_side)?;
    let mut ctrl = SocketCanBus::open(&opts.controller_side)?;
    println!("ready");
    let mut model = FaultModel::new(&setup.faults);
    // (release time in run seconds, destination, frame), in release order.
    let mut held: VecDeque<(f64, Side, Frame)> = VecDeque::new();
    let mut start_ns: Option<i64> = None;
    let mut stop_at_ns: Option<i64> = None;
    let mut hist = LatencyHistogram::default();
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
    };
    let feedback_id = crate::nodes::codec().id(ifoc_protocol::MessageKind::SpeedFeedback);
    // (plant time, when its feedback was read): the clock's anchor once feedback flows.
    let mut anchor: Option<(f64, i64)> = None;
    let mut unwrap = PlantClock::default();
    let run_time = |start: Option<i64>, anchor: Option<(f64, i64)>, now: i64| match (start, anchor)
    {
        (None, _) => f64::NEG_INFINITY,
        (Some(_), Some((t, at))) => t + (now - at) as f64 * 1e-9 * opts.time_scale,
        (Some(s), None) => (now - s) as f64 * 1e-9 * opts.time_scale,
    };
    let send = |side: Side,
                f: &Frame,
                plant: &mut SocketCanBus,
                ctrl: &mut SocketCanBus,
                sum: &mut GatewaySummary| {
        let (bus, n) = match side {
            Side::Plant => (plant, &mut sum.to_plant),
            Side::Controller => (ctrl, &mut sum.to_controller),
        };
        match bus.send(f) {
            Ok(()) => *n += 1,
            Err(_) => sum.send_errors += 1,
        }
    };
    loop {
        let now = now_ns();
        if stop.load(Ordering::SeqCst) || stop_at_ns.is_some_and(|s| now >= s) {
            break;
        }
        let t = run_time(start_ns, anchor, now);
        // Frames due go out first.
        while held.front().is_some_and(|(at, _, _)| *at <= t) {
            let (_, side, f) = held.pop_front().expect("a held frame");
            send(side, &f, &mut plant, &mut ctrl, &mut sum);
        }
        let wait = match held.front() {
            Some((at, _, _)) => {
                Duration::from_secs_f64(((at - t) / opts.time_scale).clamp(0.0, 0.005))
            }
            None => Duration::from_millis(5),
        };
        let (from_plant, from_ctrl) = SocketCanBus::wait_either(&plant, &ctrl, wait)?;
        for (readable, from) in [(from_plant, Side::Plant), (from_ctrl, Side::Controller)] {
            if !readable {
                continue;
            }
            loop {
                let ev = match from {
                    Side::Plant => plant.recv(Duration::ZERO)?,
                    Side::Controller => ctrl.recv(Duration::ZERO)?,
                };
                let Some(ev) = ev else { break };
                let read_ns = now_ns();
                let f = match ev {
                    BusEvent::Frame(f) => f,
                    BusEvent::ErrorFrame(_) => {
                        sum.error_frames += 1;
                        continue;
                    }
                };
                let to = match from {
                    Side::Plant => Side::Controller,
                    Side::Controller => Side::Plant,
                };
                match crate::hil::rig_command(&f, opts.run_id) {
                    Some(RigCommand::Start) if start_ns.is_none() && from == Side::Plant => {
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
                    send(to, &f, &mut plant, &mut ctrl, &mut sum);
                    continue;
                }
                if from == Side::Plant
                    && f.id == feedback_id
                    && ifoc_protocol::crc_matches(&f, opts.run_id)
                {
                    if let Ok(ifoc_protocol::Message::SpeedFeedback(fb)) =
                        crate::nodes::codec().decode(&f)
                    {
                        anchor = Some((unwrap.continuous(fb.plant_time), read_ns));
                    }
                }
                let t = run_time(start_ns, anchor, read_ns);
                match model.apply(t, &f) {
                    Verdict::Drop => {}
                    Verdict::Deliver { at, frame } if at <= t => {
                        send(to, &frame, &mut plant, &mut ctrl, &mut sum);
                        hist.record(now_ns() - read_ns);
                    }
                    Verdict::Deliver { at, frame } => {
                        let pos = held
                            .iter()
                            .rposition(|(a, _, _)| *a <= at)
                            .map_or(0, |p| p + 1);
                        held.insert(pos, (at, to, frame));
                        sum.max_held = sum.max_held.max(held.len());
                    }
                }
            }
        }
    }
    sum.t_end = run_time(start_ns, anchor, now_ns()).max(0.0);
    sum.faults = model.counters();
    sum.forward_us = hist.to_json();
    Ok(sum)
}

/// The plant's time from its 24-bit wire value: a step backwards by more than half the range
/// is a wrap.
#[derive(Debug, Default, Clone, Copy)]
struct PlantClock {
    last: f64,
    wraps: f64,
}

use crate::nodes::PLANT_TIME_PERIOD;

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
