//! The in-process simulation engine: plant and controller nodes stepped in lockstep over an
//! in-process bus, faster than real time, with every command and feedback frame encoded,
//! protected, faulted (per the scenario), received and decoded exactly as on a real bus.
//!
//! Timeline of plant step k (t = k h): the plant sends feedback if k is a feedback instant; the
//! bus delivers due frames; the controller computes and sends a command if k is a control
//! instant; the bus delivers due frames; the plant checks its timeout and integrates over h.
//! The same scenario and seed always give the same trace: nothing here reads a clock or an
//! unseeded random source.

use crate::nodes::{ControllerConfig, ControllerNode, NodeEvent, PlantConfig, PlantNode};
use crate::scenario::{Fault, FaultKind, Scenario};
use crate::trace::TraceRow;
use ifoc_plant::electrical_torque;
use ifoc_protocol::{Codec, Frame, MessageKind};
use serde::Serialize;
use std::collections::VecDeque;

/// How a simulation records.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Record one trace row every this many plant steps (1 = every step).
    pub decimation: u32,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions { decimation: 10 }
    }
}

/// A timestamped event of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Event {
    /// When (s).
    pub t: f64,
    /// What.
    pub what: &'static str,
}

/// Bus and node counters at the end of a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BusCounters {
    /// Frames offered to the bus.
    pub sent: u64,
    /// Frames dropped by an injected fault.
    pub dropped: u64,
    /// Frames altered by an injected fault.
    pub corrupted: u64,
    /// Frames delayed by an injected fault.
    pub delayed: u64,
}

/// What a simulation returns besides its trace.
#[derive(Debug, Clone, Serialize)]
pub struct SimOutcome {
    /// Plant steps integrated.
    pub steps: u64,
    /// Simulated time reached (s).
    pub t_end: f64,
    /// Events in time order.
    pub events: Vec<Event>,
    /// Bus counters.
    pub bus: BusCounters,
    /// Command frames received by the plant, by class: `[ok, wrong_crc, repeated, lost_frames,
    /// wrong_length, timeouts]`.
    pub plant_rx: [u64; 6],
    /// Feedback frames received by the controller, by class (same order).
    pub controller_rx: [u64; 6],
    /// Command frames with a value clipped to its signal range.
    pub saturated_commands: u64,
}

/// The in-process bus: a queue with injected faults. Delivery is instantaneous unless a
/// `delay_frames` fault holds a frame back.
struct InProcessBus<'a> {
    faults: &'a [Fault],
    codec: Codec,
    queue: VecDeque<(f64, Frame)>,
    /// The last frame of each message as sent, for `repeat_counter`.
    last: [Option<Frame>; 2],
    counters: BusCounters,
}

impl<'a> InProcessBus<'a> {
    fn new(faults: &'a [Fault]) -> Self {
        Self {
            faults,
            codec: crate::nodes::codec().clone(),
            queue: VecDeque::with_capacity(64),
            last: [None; 2],
            counters: BusCounters::default(),
        }
    }

    fn send(&mut self, mut frame: Frame, now: f64) {
        self.counters.sent += 1;
        let kind = self.codec.kind_of(frame.id);
        let (slot, target) = match kind {
            Some(MessageKind::CurrentCommand) => (Some(0), "command"),
            Some(MessageKind::SpeedFeedback) => (Some(1), "feedback"),
            _ => (None, "status"),
        };
        let original = frame;
        let mut release = now;
        for f in self.faults {
            let active = now >= f.at && now < f.at + f.duration.unwrap_or(0.0);
            if !active {
                continue;
            }
            let hits = f.target.as_deref().is_none_or(|t| t == target);
            match f.kind {
                FaultKind::BusOff => {
                    self.counters.dropped += 1;
                    return;
                }
                FaultKind::DropFrames if hits => {
                    self.counters.dropped += 1;
                    return;
                }
                FaultKind::CorruptCrc if hits => {
                    frame.data[7] ^= 0x5A;
                    self.counters.corrupted += 1;
                }
                FaultKind::RepeatCounter if hits => {
                    // The previous frame again: valid CRC, the same alive counter, stale data.
                    if let Some(prev) = slot.and_then(|s| self.last[s]) {
                        frame = prev;
                        self.counters.corrupted += 1;
                    }
                }
                FaultKind::DelayFrames if hits => {
                    release = now + f.delay.unwrap_or(0.0);
                    self.counters.delayed += 1;
                }
                _ => {}
            }
        }
        if let Some(s) = slot {
            if self.last[s].is_none() || original != frame {
                // Keep the first frame repeated for the whole fault window.
                if self.last[s].is_none() {
                    self.last[s] = Some(original);
                }
            } else {
                self.last[s] = Some(original);
            }
        }
        // Keep the queue ordered by release time (stable for equal times).
        let pos = self
            .queue
            .iter()
            .rposition(|(t, _)| *t <= release)
            .map_or(0, |p| p + 1);
        self.queue.insert(pos, (release, frame));
    }

    fn deliver(&mut self, now: f64, mut to: impl FnMut(&Frame)) {
        while let Some((t, _)) = self.queue.front() {
            if *t > now + 1e-12 {
                break;
            }
            let (_, f) = self.queue.pop_front().expect("front exists");
            to(&f);
        }
    }
}

fn rx_counts(s: &ifoc_protocol::RxStats) -> [u64; 6] {
    [
        s.ok,
        s.wrong_crc,
        s.repeated_counter,
        s.missed,
        s.wrong_length,
        s.timeouts,
    ]
}

/// Runs a scenario to its end (or until the plant process is killed by a fault), calling `sink`
/// with a trace row every `opts.decimation` plant steps, starting at t = 0.
pub fn simulate(s: &Scenario, opts: &SimOptions, mut sink: impl FnMut(&TraceRow)) -> SimOutcome {
    let pcfg = PlantConfig::from_scenario(s);
    let ccfg = ControllerConfig::from_scenario(s);
    let h = pcfg.step;
    let control_every = (s.rates.plant_hz / s.rates.control_hz).round() as u64;
    let feedback_every = (s.rates.plant_hz / s.rates.feedback_hz).round() as u64;
    let n_steps = (s.duration / h).round() as u64;
    let u2_0 = s.drive.u2_0;
    let c1 = s.motor.c1;
    let kill = |who: &str| {
        s.faults
            .iter()
            .filter(|f| f.kind == FaultKind::KillProcess && f.target.as_deref() == Some(who))
            .map(|f| f.at)
            .fold(f64::INFINITY, f64::min)
    };
    let (kill_plant, kill_controller) = (kill("plant"), kill("controller"));

    let mut plant = PlantNode::new(pcfg, 0.0);
    let mut ctrl = ControllerNode::new(ccfg, 0.0);
    let mut bus = InProcessBus::new(&s.faults);
    let mut events = Vec::new();
    let decimation = u64::from(opts.decimation.max(1));
    let mut steps = 0;
    let mut t = 0.0;
    let mut controller_alive = true;
    // Countdowns instead of `k % n`: a division per step costs as much as half an RK4 stage.
    let (mut fb_countdown, mut ctrl_countdown, mut trace_countdown) = (0, 0, 0);
    let mut trace_cursor = crate::scenario::ProfileCursor::default();
    for k in 0..=n_steps {
        t = k as f64 * h;
        if t >= kill_plant {
            events.push(Event {
                t,
                what: "plant process killed",
            });
            break;
        }
        if controller_alive && t >= kill_controller {
            controller_alive = false;
            events.push(Event {
                t,
                what: "controller process killed",
            });
        }
        let feedback_now = fb_countdown == 0;
        fb_countdown = if feedback_now {
            feedback_every - 1
        } else {
            fb_countdown - 1
        };
        let control_now = ctrl_countdown == 0;
        ctrl_countdown = if control_now {
            control_every - 1
        } else {
            ctrl_countdown - 1
        };
        let trace_now = trace_countdown == 0;
        trace_countdown = if trace_now {
            decimation - 1
        } else {
            trace_countdown - 1
        };
        if feedback_now {
            let f = plant.feedback();
            bus.send(f, t);
        }
        if controller_alive {
            bus.deliver(t, |f| ctrl.on_frame(f, t));
        }
        if controller_alive && control_now {
            let (frame, ev) = ctrl.tick(t);
            if let Some(NodeEvent::ControllerSafeStop) = ev {
                events.push(Event {
                    t,
                    what: "controller: feedback timeout, safe stop",
                });
            }
            bus.send(frame, t);
        }
        bus.deliver(t, |f| plant.on_frame(f, t));
        if trace_now {
            let x = plant.motor().state;
            let u = *plant.applied();
            let load = plant.load_at(t, &mut trace_cursor);
            sink(&TraceRow {
                t,
                x1: x.x1,
                x2: x.x2,
                w: x.w,
                w_ref: ctrl.w_ref(),
                speed_error: ctrl.last_error(),
                integral: ctrl.ifoc().integral(),
                u1: u.u1,
                u2: u.u2,
                u3: u.u3,
                t_m: load,
                t_e: electrical_torque(&s.motor, &x, &u),
                kappa: ctrl.c1_hat() / c1,
                r: u.u3 / u2_0,
            });
        }
        if k == n_steps {
            break;
        }
        if let Some(NodeEvent::PlantSafeState) = plant.step(t) {
            events.push(Event {
                t,
                what: "plant: command timeout, safe state (currents zero)",
            });
        }
        steps += 1;
    }
    SimOutcome {
        steps,
        t_end: t,
        events,
        bus: bus.counters,
        plant_rx: rx_counts(plant.rx_stats()),
        controller_rx: rx_counts(ctrl.rx_stats()),
        saturated_commands: ctrl.saturated_frames(),
    }
}
