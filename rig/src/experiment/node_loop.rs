//! The nodes' loop bodies, generic over the [`Transport`]: one per-step schedule shared by the
//! simulation engine ([`crate::experiment::sim`], on the in-process bus) and the node processes
//! ([`crate::realtime::node_process`], on SocketCAN). When a node sends feedback and status, in which order a step
//! sends, reads and integrates, and how its safe-state events are logged are decided here once.
//!
//! No clock is read and nothing is allocated per step: time is the step count times the step,
//! the transport is the only I/O. What differs between the modes stays with the caller: the
//! process's wake-ups and telemetry, the simulation's trace and its killed processes.
//!
//! A plant step at t = k h: feedback when due, status when due ([`PlantLoop::send`]); everything
//! already received ([`PlantLoop::receive`]); the integration over h, except after the last step
//! ([`PlantLoop::advance`]). A control period at t = k T: everything already received, the
//! command, status when due, the detections ([`ControllerLoop::period`]). A safe-state event
//! is logged at its time and, in the plant, announced by a status frame at once.

use crate::experiment::bus::{BusEvent, Transport, TransportError};
use crate::experiment::nodes::{
    ControllerNode, ControllerSetup, PlantNode, PlantSchedule, PlantSetup, StatusTx,
};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{Frame, Message, MessageKind, Node, RigCommand};
use std::time::Duration;

/// Something that keeps a run's events: the simulation's list, a process's summary.
pub trait EventLog {
    /// An event at `t` (s, on the plant's clock, the run's).
    fn event(&mut self, t: f64, what: &'static str);
}

impl EventLog for Vec<(f64, &'static str)> {
    fn event(&mut self, t: f64, what: &'static str) {
        self.push((t, what));
    }
}

/// `log.event(t, what)`, kept out of the loops' per-step code: a run has a handful of events.
#[cold]
#[inline(never)]
fn log_rare(log: &mut impl EventLog, t: f64, what: &'static str) {
    log.event(t, what);
}

/// Whether a loop goes on after what it read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// On to the next step.
    Go,
    /// The rig's `Stop` for this run was read: the loop ends now.
    Stop,
}

/// Something due every `every` steps, from step 0: a countdown, not a division per step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Every {
    every: u64,
    left: u64,
}

impl Every {
    /// Due at steps 0, `every`, 2 `every`, … (0 counts as 1).
    pub fn new(every: u64) -> Self {
        Self {
            every: every.max(1),
            left: 0,
        }
    }

    /// Whether it is due at this step; call once per step.
    #[inline]
    pub fn due(&mut self) -> bool {
        if self.left == 0 {
            self.left = self.every - 1;
            true
        } else {
            self.left -= 1;
            false
        }
    }
}

/// What a `RigControl` frame asks of run `run_id`, if it is one: protected under that run
/// identity and carrying its low 16 bits.
pub fn rig_command(f: &Frame, run_id: u32) -> Option<RigCommand> {
    if f.id != codec().id(MessageKind::RigControl) || !ifoc_protocol::crc_matches(f, run_id) {
        return None;
    }
    match codec().decode(f) {
        Ok(Message::RigControl(rc)) if u32::from(rc.run_id) == run_id & 0xFFFF => Some(rc.command),
        _ => None,
    }
}

/// Reads everything already received and hands it to `on_event`. Returns [`Flow::Stop`] when
/// the rig's `Stop` for run `run` was among it (the frames after it are left unread).
// Inlined into each loop's step, which calls it at every step, almost always with nothing
// received: the check then costs no call.
#[inline(always)]
fn drain<T: Transport>(
    bus: &mut T,
    run: u32,
    mut on_event: impl FnMut(&BusEvent),
) -> Result<Flow, TransportError> {
    while let Some(ev) = bus.recv(Duration::ZERO)? {
        if let BusEvent::Frame(f) = ev {
            if rig_command(&f, run) == Some(RigCommand::Stop) {
                return Ok(Flow::Stop);
            }
        }
        on_event(&ev);
    }
    Ok(Flow::Go)
}

/// The plant emulator's loop on a transport `T`.
pub struct PlantLoop<T> {
    /// The pure plant node.
    pub node: PlantNode,
    /// Its transport.
    pub bus: T,
    /// Its status sender (also the one that announces `Ready` before the run starts, so the
    /// alive counter runs on).
    pub status: StatusTx,
    schedule: PlantSchedule,
    feedback_due: Every,
    status_due: Every,
    run: u32,
    step: f64,
    k: u64,
    /// `k × step`, the step's time, computed once per step.
    t: f64,
}

impl<T: Transport> PlantLoop<T> {
    /// The plant of `setup` at t = 0 on `bus`.
    pub fn new(setup: &PlantSetup, bus: T) -> Self {
        let cfg = setup.config.clone();
        let run = cfg.run;
        let step = cfg.step;
        Self {
            node: PlantNode::new(cfg, 0.0),
            bus,
            status: StatusTx::new(Node::Plant, run),
            schedule: setup.schedule,
            feedback_due: Every::new(setup.schedule.feedback_every),
            status_due: Every::new(setup.schedule.status_every),
            run,
            step,
            k: 0,
            t: 0.0,
        }
    }

    /// The step about to run.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// Its time (s).
    #[inline]
    pub fn t(&self) -> f64 {
        self.t
    }

    /// Whether every step of the schedule has run (the last one, at `steps × step`, only
    /// sends, reads and records: no integration after it).
    #[inline]
    pub fn done(&self) -> bool {
        self.k > self.schedule.steps
    }

    /// A status frame now, with the process's `overruns`.
    // Once every 0.1 s: kept out of the steps' code.
    #[inline(never)]
    pub fn send_status(&mut self, overruns: u64) -> Result<(), TransportError> {
        let (st, fault) = self.node.status();
        let frame = self.status.frame(st, fault, self.node.rx_stats(), overruns);
        self.bus.send(&frame)
    }

    /// The step's sends: feedback when due, then status when due.
    #[inline]
    pub fn send(&mut self, overruns: u64) -> Result<(), TransportError> {
        if self.feedback_due.due() {
            let fb = self.node.feedback();
            self.bus.send(&fb)?;
        }
        if self.status_due.due() {
            self.send_status(overruns)?;
        }
        Ok(())
    }

    /// The step's reads: everything already received, at the step's time.
    #[inline]
    pub fn receive(&mut self) -> Result<Flow, TransportError> {
        let t = self.t();
        let node = &mut self.node;
        drain(&mut self.bus, self.run, |ev| node.on_event(ev, t))
    }

    /// The step's integration over h (none at the last step) with its events logged; then the
    /// step count moves on. Returns whether the plant entered a safe state, which the caller
    /// announces ([`PlantLoop::advance`] does at once).
    // With `advance`, inlined into the caller's step loop: the integration is the whole of most
    // steps, and a call with its result costs as much as the plant's affine step.
    #[inline(always)]
    pub fn integrate(&mut self, log: &mut impl EventLog) -> bool {
        let t = self.t();
        let mut entered = false;
        if self.k < self.schedule.steps {
            if let Some(ev) = self.node.step(t) {
                log_rare(log, t, ev.what());
                entered = true;
            }
        }
        if self.node.has_detection() {
            self.log_detections(log);
        }
        self.k += 1;
        self.t = self.k as f64 * self.step;
        entered
    }

    #[cold]
    #[inline(never)]
    fn log_detections(&mut self, log: &mut impl EventLog) {
        while let Some((t, ev)) = self.node.take_detection() {
            log.event(t, ev.what());
        }
    }

    /// [`PlantLoop::integrate`], and a status frame at once when it entered a safe state.
    #[inline(always)]
    pub fn advance(
        &mut self,
        overruns: u64,
        log: &mut impl EventLog,
    ) -> Result<(), TransportError> {
        if self.integrate(log) {
            self.send_status(overruns)?;
        }
        Ok(())
    }

    /// One whole step as a process runs it on its own: [`send`](Self::send),
    /// [`receive`](Self::receive), `observe` (the node at the step's time, before the
    /// integration: telemetry), [`advance`](Self::advance).
    pub fn step(
        &mut self,
        overruns: u64,
        log: &mut impl EventLog,
        observe: impl FnOnce(&PlantNode, f64),
    ) -> Result<Flow, TransportError> {
        self.send(overruns)?;
        if self.receive()? == Flow::Stop {
            return Ok(Flow::Stop);
        }
        observe(&self.node, self.t());
        self.advance(overruns, log)?;
        Ok(Flow::Go)
    }
}

/// The controller's loop on a transport `T`.
pub struct ControllerLoop<T> {
    /// The pure controller node.
    pub node: ControllerNode,
    /// Its transport.
    pub bus: T,
    /// Its status sender (also the one that announces `Ready` before the run starts, so the
    /// alive counter runs on).
    pub status: StatusTx,
    status_due: Every,
    run: u32,
    period: f64,
    k: u64,
}

impl<T: Transport> ControllerLoop<T> {
    /// The controller of `setup` at t = 0 on `bus`.
    pub fn new(setup: &ControllerSetup, bus: T) -> Self {
        let cfg = setup.config.clone();
        let run = cfg.run;
        let period = cfg.period;
        Self {
            node: ControllerNode::new(cfg, 0.0),
            bus,
            status: StatusTx::new(Node::Controller, run),
            status_due: Every::new(setup.schedule.status_every),
            run,
            period,
            k: 0,
        }
    }

    /// The period about to run.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// Its time on this controller's clock (s).
    #[inline]
    pub fn t(&self) -> f64 {
        self.k as f64 * self.period
    }

    /// An event at `t` on this clock, logged on the plant's (see
    /// [`ControllerNode::clock_offset`]).
    fn log(&self, log: &mut impl EventLog, t: f64, what: &'static str) {
        log.event(t - self.node.clock_offset(), what);
    }

    /// The period's reads: everything already received, at the period's time.
    #[inline]
    pub fn receive(&mut self) -> Result<Flow, TransportError> {
        let t = self.t();
        let node = &mut self.node;
        drain(&mut self.bus, self.run, |ev| node.on_event(ev, t))
    }

    /// The period's command, computed (and its event logged), not yet sent.
    pub fn compute(&mut self, log: &mut impl EventLog) -> Frame {
        let t = self.t();
        let (frame, ev) = self.node.tick(t);
        if let Some(ev) = ev {
            self.log(log, t, ev.what());
        }
        frame
    }

    /// The period's command, computed and sent (returned too: a lockstep caller waits for the
    /// feedback that echoes it).
    pub fn command(&mut self, log: &mut impl EventLog) -> Result<Frame, TransportError> {
        let frame = self.compute(log);
        self.bus.send(&frame)?;
        Ok(frame)
    }

    /// The period's end: status when due, the detections logged; then the period count moves on.
    pub fn close(&mut self, overruns: u64, log: &mut impl EventLog) -> Result<(), TransportError> {
        if self.status_due.due() {
            let (st, fault) = self.node.status();
            let frame = self.status.frame(st, fault, self.node.rx_stats(), overruns);
            self.bus.send(&frame)?;
        }
        while let Some((t, ev)) = self.node.take_detection() {
            self.log(log, t, ev.what());
        }
        self.k += 1;
        Ok(())
    }

    /// One whole period: [`receive`](Self::receive), [`command`](Self::command),
    /// [`close`](Self::close).
    pub fn period(
        &mut self,
        overruns: u64,
        log: &mut impl EventLog,
    ) -> Result<Flow, TransportError> {
        if self.receive()? == Flow::Stop {
            return Ok(Flow::Stop);
        }
        self.command(log)?;
        self.close(overruns, log)?;
        Ok(Flow::Go)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::nodes::resolve;
    use crate::experiment::scenario::Scenario;
    use ifoc_protocol::bundled_codec as codec;
    use ifoc_protocol::RigControl;

    fn scenario() -> Scenario {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/fig4_kappa4_ramp.toml");
        Scenario::from_file(&p).unwrap()
    }

    /// A transport that records what is sent and hands out a queue of events.
    #[derive(Default)]
    struct Script {
        sent: Vec<Frame>,
        inbox: std::collections::VecDeque<BusEvent>,
    }

    impl Transport for Script {
        fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
            self.sent.push(*frame);
            Ok(())
        }
        fn recv(&mut self, _: Duration) -> Result<Option<BusEvent>, TransportError> {
            Ok(self.inbox.pop_front())
        }
    }

    #[test]
    fn every_is_due_at_zero_and_each_multiple() {
        let mut e = Every::new(3);
        let which: Vec<u64> = (0..10u64).filter(|_| e.due()).collect();
        assert_eq!(which, vec![0, 3, 6, 9]);
        let mut e = Every::new(0);
        assert!((0..5).all(|_| e.due()), "0 counts as every step");
    }

    fn stop_frame(run: u32) -> Frame {
        let mut stop = codec()
            .encode(&Message::RigControl(RigControl {
                command: RigCommand::Stop,
                run_id: (run & 0xFFFF) as u16,
                time_scale: 1.0,
            }))
            .frame;
        let _ = codec()
            .sender(MessageKind::RigControl)
            .for_run(run)
            .stamp(&mut stop);
        stop
    }

    #[test]
    fn the_plant_sends_feedback_and_status_on_its_schedule_and_stops_at_the_rigs_stop() {
        let r = resolve(&scenario());
        let sched = r.plant.schedule;
        let mut lp = PlantLoop::new(&r.plant, Script::default());
        let mut log = Vec::new();
        let steps = 3 * sched.status_every;
        for _ in 0..steps {
            assert_eq!(lp.step(0, &mut log, |_, _| {}).unwrap(), Flow::Go);
        }
        let fb = codec().id(MessageKind::SpeedFeedback);
        let st = codec().id(MessageKind::PlantStatus);
        let n = |id| lp.bus.sent.iter().filter(|f| f.id == id).count() as u64;
        assert_eq!(n(fb), steps.div_ceil(sched.feedback_every));
        assert_eq!(lp.k(), steps);
        // Without a command the plant times out: its safe stop is logged once and announced by
        // a status frame at once, beside the schedule's three.
        let stops: Vec<_> = log
            .iter()
            .filter(|(_, w)| w.contains("safe state"))
            .collect();
        assert_eq!(stops.len(), 1, "{log:?}");
        assert_eq!(n(st), 3 + 1);
        lp.bus
            .inbox
            .push_back(BusEvent::Frame(stop_frame(r.plant.config.run)));
        let (k, sent) = (lp.k(), lp.bus.sent.len());
        assert_eq!(lp.step(0, &mut log, |_, _| {}).unwrap(), Flow::Stop);
        assert_eq!(lp.k(), k, "a Stop ends the step before its integration");
        assert!(
            lp.bus.sent.len() <= sent + 2,
            "only the step's own sends went out"
        );
        // A Stop of another run is not this run's: the loop goes on.
        lp.bus
            .inbox
            .push_back(BusEvent::Frame(stop_frame(r.plant.config.run ^ 1)));
        assert_eq!(lp.step(0, &mut log, |_, _| {}).unwrap(), Flow::Go);
    }

    #[test]
    fn the_controller_commands_every_period_times_out_without_feedback_and_stops_before_commanding()
    {
        let r = resolve(&scenario());
        let sched = r.controller.schedule;
        let mut lp = ControllerLoop::new(&r.controller, Script::default());
        let mut log = Vec::new();
        let periods = 2 * sched.status_every;
        for _ in 0..periods {
            assert_eq!(lp.period(0, &mut log).unwrap(), Flow::Go);
        }
        let cmd = codec().id(MessageKind::CurrentCommand);
        let st = codec().id(MessageKind::ControllerStatus);
        let n = |lp: &ControllerLoop<Script>, id| {
            lp.bus.sent.iter().filter(|f| f.id == id).count() as u64
        };
        assert_eq!(n(&lp, cmd), periods);
        assert_eq!(n(&lp, st), 2);
        assert!(log.iter().any(|(_, w)| w.contains("timeout")), "{log:?}");
        // Every command is the codec's and carries a fresh alive counter.
        let counters: Vec<u8> = lp
            .bus
            .sent
            .iter()
            .filter(|f| f.id == cmd)
            .map(|f| codec().alive_counter(MessageKind::CurrentCommand, f))
            .collect();
        let wrap = 1u16 << codec().layout(MessageKind::CurrentCommand).counter().bits();
        assert!(
            counters
                .windows(2)
                .all(|w| u16::from(w[1]) == (u16::from(w[0]) + 1) % wrap),
            "{counters:?}"
        );
        lp.bus
            .inbox
            .push_back(BusEvent::Frame(stop_frame(r.controller.config.run)));
        let sent = lp.bus.sent.len();
        assert_eq!(lp.period(0, &mut log).unwrap(), Flow::Stop);
        assert_eq!(lp.bus.sent.len(), sent, "no command after the rig's Stop");
    }
}
