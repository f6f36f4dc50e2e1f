//! The in-process simulation engine: plant and controller nodes stepped in lockstep over an
//! in-process bus, faster than real time, with every command and feedback frame encoded,
//! protected, faulted (per the scenario), received and decoded exactly as on a real bus.
//!
//! Timeline of plant step k (t = k h): the plant sends feedback and status when due; if k is a
//! control instant, the controller reads what the bus has delivered, computes and sends its
//! command and its status when due; the plant reads what the bus has delivered, checks its
//! timeout and integrates over h. Both run the node processes' loops ([`crate::experiment::node_loop`]).
//! The same scenario and seed always give the same trace: nothing here reads a clock or an
//! unseeded random source.

use crate::experiment::bus::inproc::{BusCounters, InProcessBus};
use crate::experiment::bus::BusEvent;
use crate::experiment::node_loop::{ControllerLoop, Every, PlantLoop};
use crate::experiment::nodes::{ControllerNode, PlantNode};
use crate::experiment::scenario::{FaultKind, FaultTarget, NodeName, Scenario};
use crate::experiment::trace::TraceRow;
use ifoc_plant::electrical_torque;
use serde::Serialize;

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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Event {
    /// When (s).
    pub t: f64,
    /// What.
    pub what: &'static str,
}

/// What a simulation returns besides its trace.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct SimOutcome {
    /// Plant steps integrated.
    pub steps: u64,
    /// Simulated time reached (s).
    pub t_end: f64,
    /// Events in time order.
    pub events: Vec<Event>,
    /// Bus counters.
    pub bus: BusCounters,
    /// The wire model's figures (delays, bus load over the run), with a `[bus] bitrate`.
    pub wire: Option<crate::experiment::wire::WireSummary>,
    /// Command frames received by the plant, by class: `[ok, wrong_crc, repeated, lost_frames,
    /// wrong_length, timeouts, wrong_run]`.
    pub plant_rx: [u64; 7],
    /// Feedback frames received by the controller, by class (same order).
    pub controller_rx: [u64; 7],
    /// Command frames with a value clipped to its signal range.
    pub saturated_commands: u64,
}

fn rx_counts(s: &ifoc_protocol::RxStats) -> [u64; 7] {
    [
        s.ok,
        s.wrong_crc,
        s.repeated_counter,
        s.missed,
        s.wrong_length,
        s.timeouts,
        s.wrong_run,
    ]
}

impl crate::experiment::node_loop::EventLog for Vec<Event> {
    fn event(&mut self, t: f64, what: &'static str) {
        self.push(Event { t, what });
    }
}

/// What watches a simulation besides its trace: the nodes at every step, as the node processes
/// publish them as telemetry, and the bus, as a monitor on a real bus logs it. Every method does
/// nothing by default; [`simulate`] watches with [`Unobserved`], at no cost.
pub trait Observer {
    /// Whether it reads the bus ([`Observer::frame`]): only then is a monitor endpoint put on
    /// the in-process bus.
    fn wants_frames(&self) -> bool {
        false
    }
    /// The plant at `t`, before its step from `t` (what the plant process publishes then).
    fn plant_step(&mut self, _t: f64, _node: &PlantNode) {}
    /// The controller at `t`, right after its period at `t` (what the controller process
    /// publishes then).
    fn controller_period(&mut self, _t: f64, _node: &ControllerNode) {}
    /// A frame or error frame on the bus, as it reached the monitor at `t` (after the fault and
    /// wire models: what every receiver gets).
    fn frame(&mut self, _t: f64, _event: &BusEvent) {}
}

/// An [`Observer`] that watches nothing.
pub struct Unobserved;

impl Observer for Unobserved {}

/// Runs a scenario to its end (or until the plant process is killed by a fault), calling `sink`
/// with a trace row every `opts.decimation` plant steps, starting at t = 0.
///
/// Both nodes run the loops the node processes run ([`crate::experiment::node_loop`]), on the in-process
/// bus: the plant's step is split around the controller's period, which runs between the
/// plant's sends and its reads.
pub fn simulate(s: &Scenario, opts: &SimOptions, sink: impl FnMut(&TraceRow)) -> SimOutcome {
    simulate_observed(s, opts, sink, &mut Unobserved)
}

/// [`simulate`], with `observer` told of every node step and, if it wants them, every frame on
/// the bus.
pub fn simulate_observed(
    s: &Scenario,
    opts: &SimOptions,
    mut sink: impl FnMut(&TraceRow),
    observer: &mut impl Observer,
) -> SimOutcome {
    let resolved = crate::experiment::nodes::resolve(s);
    let run = resolved.plant.config.run;
    let n_steps = resolved.plant.schedule.steps;
    let u2_0 = s.drive.u2_0;
    let c1 = s.motor.c1;
    let kill = |who: NodeName| {
        s.faults
            .iter()
            .filter(|f| {
                f.kind == FaultKind::KillProcess
                    && f.target.as_ref().and_then(FaultTarget::process) == Some(who)
            })
            .map(|f| f.at)
            .fold(f64::INFINITY, f64::min)
    };
    let (kill_plant, kill_controller) = (kill(NodeName::Plant), kill(NodeName::Controller));

    let bus = InProcessBus::new(&s.faults, run, s.bus.bitrate);
    let mut plant = PlantLoop::new(&resolved.plant, bus.endpoint());
    let mut ctrl = ControllerLoop::new(&resolved.controller, bus.endpoint());
    let mut monitor = observer.wants_frames().then(|| bus.endpoint());
    let mut events: Vec<Event> = Vec::new();
    let mut controller_alive = true;
    let mut control = Every::new(resolved.plant.schedule.control_every);
    let mut trace = Every::new(u64::from(opts.decimation.max(1)));
    let mut trace_cursor = crate::experiment::scenario::ProfileCursor::default();
    let mut t = 0.0;
    // The in-process transport cannot fail for a frame the codec built, and carries no
    // `RigControl`: its results are ignored.
    while !plant.done() {
        t = plant.t();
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
        bus.set_time(t);
        let _ = plant.send(0);
        let control_now = control.due();
        if controller_alive && control_now {
            let _ = ctrl.period(0, &mut events);
            observer.controller_period(t, &ctrl.node);
        } else if !controller_alive {
            while ctrl.bus.poll().is_some() {}
        }
        let _ = plant.receive();
        if let Some(m) = monitor.as_mut() {
            while let Some((at, ev)) = m.poll_timed() {
                observer.frame(at, &ev);
            }
        }
        observer.plant_step(t, &plant.node);
        if trace.due() {
            let node = &plant.node;
            let x = node.motor().state;
            let u = *node.applied();
            let load = node.load_at(t, &mut trace_cursor);
            let c = &ctrl.node;
            sink(&TraceRow {
                t,
                x1: x.x1,
                x2: x.x2,
                w: x.w,
                w_ref: c.w_ref(),
                speed_error: c.last_error(),
                integral: c.ifoc().integral(),
                u1: u.u1,
                u2: u.u2,
                u3: u.u3,
                t_m: load,
                t_e: electrical_torque(&s.motor, &x, &u),
                kappa: c.c1_hat() / c1,
                r: u.u3 / u2_0,
            });
        }
        let _ = plant.advance(0, &mut events);
    }
    SimOutcome {
        steps: plant.k().min(n_steps),
        t_end: t,
        events,
        bus: bus.counters(),
        wire: bus.wire_stats().map(|w| w.summary(t)),
        plant_rx: rx_counts(plant.node.rx_stats()),
        controller_rx: rx_counts(ctrl.node.rx_stats()),
        saturated_commands: ctrl.node.saturated_frames(),
    }
}
