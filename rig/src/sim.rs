//! The in-process simulation engine: plant and controller nodes stepped in lockstep over an
//! in-process bus, faster than real time, with every command and feedback frame encoded,
//! protected, faulted (per the scenario), received and decoded exactly as on a real bus.
//!
//! Timeline of plant step k (t = k h): the plant sends feedback if k is a feedback instant; the
//! bus delivers due frames; the controller computes and sends a command if k is a control
//! instant; the bus delivers due frames; the plant checks its timeout and integrates over h.
//! The same scenario and seed always give the same trace: nothing here reads a clock or an
//! unseeded random source.

use crate::bus::inproc::{BusCounters, InProcessBus};
use crate::bus::Transport;
use crate::nodes::{ControllerNode, PlantNode};
use crate::scenario::{FaultKind, Scenario};
use crate::trace::TraceRow;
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Event {
    /// When (s).
    pub t: f64,
    /// What.
    pub what: &'static str,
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
    /// The wire model's figures (delays, bus load over the run), with a `[bus] bitrate`.
    pub wire: Option<crate::wire::WireSummary>,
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

/// Runs a scenario to its end (or until the plant process is killed by a fault), calling `sink`
/// with a trace row every `opts.decimation` plant steps, starting at t = 0.
pub fn simulate(s: &Scenario, opts: &SimOptions, mut sink: impl FnMut(&TraceRow)) -> SimOutcome {
    let resolved = crate::nodes::resolve(s);
    let (pcfg, ccfg) = (resolved.plant.config, resolved.controller.config);
    let pcfg_run = pcfg.run;
    let schedule = resolved.plant.schedule;
    let h = pcfg.step;
    let control_every = schedule.control_every;
    let feedback_every = schedule.feedback_every;
    let n_steps = schedule.steps;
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
    let bus = InProcessBus::new(&s.faults, pcfg_run, s.bus.bitrate);
    let mut plant_port = bus.endpoint();
    let mut ctrl_port = bus.endpoint();
    let mut events = Vec::new();
    let decimation = u64::from(opts.decimation.max(1));
    let mut steps = 0;
    let mut t = 0.0;
    let mut controller_alive = true;
    // Countdowns instead of `k % n`: a division per step costs as much as half an RK4 stage.
    let (mut fb_countdown, mut ctrl_countdown, mut trace_countdown) = (0, 0, 0);
    // Status frames on the schedules the node processes follow (the plant's in its steps, the
    // controller's in its periods): they take bus time like the rest.
    let ctrl_status_every = resolved.controller.schedule.status_every.max(1);
    let (mut plant_status_countdown, mut ctrl_status_countdown) = (0, 0);
    let mut plant_status = crate::nodes::StatusTx::new(ifoc_protocol::Node::Plant, pcfg_run);
    let mut ctrl_status = crate::nodes::StatusTx::new(ifoc_protocol::Node::Controller, pcfg_run);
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
        bus.set_time(t);
        if feedback_now {
            // The in-process transport cannot fail for a frame the codec built.
            let _ = plant_port.send(&plant.feedback());
        }
        if plant_status_countdown == 0 {
            let (st, fault) = plant.status();
            let _ = plant_port.send(&plant_status.frame(st, fault, plant.rx_stats(), 0));
            plant_status_countdown = schedule.status_every.max(1) - 1;
        } else {
            plant_status_countdown -= 1;
        }
        while let Some(ev) = ctrl_port.poll() {
            if controller_alive {
                ctrl.on_event(&ev, t);
            }
        }
        if controller_alive && control_now {
            let (frame, ev) = ctrl.tick(t);
            if let Some(ev) = ev {
                events.push(Event { t, what: ev.what() });
            }
            let _ = ctrl_port.send(&frame);
            if ctrl_status_countdown == 0 {
                let (st, fault) = ctrl.status();
                let _ = ctrl_port.send(&ctrl_status.frame(st, fault, ctrl.rx_stats(), 0));
                ctrl_status_countdown = ctrl_status_every - 1;
            } else {
                ctrl_status_countdown -= 1;
            }
        }
        while let Some((t, ev)) = ctrl.take_detection() {
            events.push(Event { t, what: ev.what() });
        }
        while let Some(ev) = plant_port.poll() {
            plant.on_event(&ev, t);
        }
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
        if let Some(ev) = plant.step(t) {
            events.push(Event { t, what: ev.what() });
        }
        while let Some((t, ev)) = plant.take_detection() {
            events.push(Event { t, what: ev.what() });
        }
        steps += 1;
    }
    SimOutcome {
        steps,
        t_end: t,
        events,
        bus: bus.counters(),
        wire: bus.wire_stats().map(|w| w.summary(t)),
        plant_rx: rx_counts(plant.rx_stats()),
        controller_rx: rx_counts(ctrl.rx_stats()),
        saturated_commands: ctrl.saturated_frames(),
    }
}
