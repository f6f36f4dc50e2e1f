//! The two nodes of the drive as pure state machines: the plant emulator and the IFOC
//! controller. Frames in, frames out, a clock value passed in; no I/O and no allocation per step.
//!
//! The same nodes run in the in-process simulation (lockstep, faster than real time) and in the
//! real-time processes over SocketCAN, so both modes share one behaviour, including the safe
//! states:
//! - the plant applies the latest valid current command; if none arrived within
//!   `command_timeout`, it enters its safe state (all currents zero, hence no electrical torque)
//!   and stays there (latched);
//! - the controller computes a command from the latest valid speed feedback; if none arrived
//!   within `feedback_timeout`, it enters safe stop and from then on commands zero current.

use crate::scenario::{Profile, ProfileCursor, Scenario};
use crate::theory::{equilibrium_currents, ClosedLoop};
use ifoc_controller::{DriveSettings, Ifoc};
use ifoc_plant::{Motor, MotorInputs, MotorParams, MotorState, Rk4Map};
use ifoc_protocol::{
    Codec, CurrentCommand, E2eReceiver, E2eSender, FaultCode, Frame, Message, MessageKind,
    NodeState, RxStats, SpeedFeedback,
};

/// The codec of the bundled DBC, parsed once per process.
pub fn codec() -> &'static Codec {
    static CODEC: std::sync::OnceLock<Codec> = std::sync::OnceLock::new();
    CODEC.get_or_init(Codec::new)
}

/// What the controller process is allowed to know: its drive settings, its own estimate ĉ1 over
/// time, the speed reference and its rates. No motor parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// Flux current, PI gains, current limit.
    pub drive: DriveSettings,
    /// The controller's estimate ĉ1(t) of the inverse rotor time constant (1/s).
    pub c1_hat: Profile,
    /// Speed reference w_ref(t) (rad/s).
    pub speed_ref: Profile,
    /// Control period (s).
    pub period: f64,
    /// Feedback receive timeout (s).
    pub feedback_timeout: f64,
    /// Initial PI integral (rad), so that the run starts at the chosen operating point.
    pub initial_integral: f64,
}

/// What the plant emulator knows: the true motor, the load it plays, its rates.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    /// True motor parameters.
    pub motor: MotorParams,
    /// Load torque T_m(t) (N·m).
    pub load: Profile,
    /// Integration step (s).
    pub step: f64,
    /// Command receive timeout (s).
    pub command_timeout: f64,
    /// State at t = 0.
    pub initial: MotorState,
    /// Command applied at t = 0 until the first one arrives.
    pub initial_command: MotorInputs,
}

/// The starting point of a scenario: its `[initial]` section, or else the operating point (the
/// stable equilibrium of lowest current) at the κ, load and speed reference of t = 0.
pub fn initial_point(s: &Scenario) -> (MotorState, f64) {
    if let Some(i) = s.initial {
        return (
            MotorState {
                x1: i.x1,
                x2: i.x2,
                w: i.w,
            },
            i.iq,
        );
    }
    let cl = ClosedLoop {
        motor: s.motor,
        drive: s.drive,
        w_ref: s.speed_ref.initial,
        kappa: s.kappa.initial,
    };
    let r_star = cl.r_star_for_load(s.load.initial);
    let roots = equilibrium_currents(cl.kappa, r_star);
    let r = roots
        .as_slice()
        .iter()
        .copied()
        .find(|&r| {
            crate::theory::hopf::classify(&cl.jacobian(r))
                == Ok(crate::theory::hopf::Stability::Stable)
        })
        .or_else(|| roots.as_slice().first().copied())
        .unwrap_or(0.0);
    let x = cl.equilibrium(r);
    (
        MotorState {
            x1: x[0],
            x2: x[1],
            w: cl.w_ref - x[2],
        },
        x[3],
    )
}

impl ControllerConfig {
    /// The controller's view of a scenario. This is the one place where the rig turns κ into
    /// the controller's estimate ĉ1 = κ c1; the controller itself never receives c1.
    pub fn from_scenario(s: &Scenario) -> Self {
        let (_, iq0) = initial_point(s);
        ControllerConfig {
            drive: s.drive,
            c1_hat: s.kappa.scaled(s.motor.c1),
            speed_ref: s.speed_ref.clone(),
            period: 1.0 / s.rates.control_hz,
            feedback_timeout: s.safety.feedback_timeout,
            initial_integral: iq0 / s.drive.ki,
        }
    }
}

impl PlantConfig {
    /// The plant's view of a scenario.
    pub fn from_scenario(s: &Scenario) -> Self {
        let (x0, iq0) = initial_point(s);
        PlantConfig {
            motor: s.motor,
            load: s.load.clone(),
            step: 1.0 / s.rates.plant_hz,
            command_timeout: s.safety.command_timeout,
            initial: x0,
            initial_command: MotorInputs {
                u1: s.kappa.initial * s.motor.c1 * iq0 / s.drive.u2_0,
                u2: s.drive.u2_0,
                u3: iq0,
            },
        }
    }
}

/// Something a node reports when its state changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeEvent {
    /// The plant saw no valid command within its timeout and zeroed its currents.
    PlantSafeState,
    /// The controller saw no valid feedback within its timeout and stopped the drive.
    ControllerSafeStop,
}

/// The plant emulator.
#[derive(Debug, Clone)]
pub struct PlantNode {
    cfg: PlantConfig,
    codec: Codec,
    motor: Motor,
    applied: MotorInputs,
    command_rx: E2eReceiver,
    feedback_tx: E2eSender,
    command_id: u32,
    state: NodeState,
    fault: FaultCode,
    load_now: f64,
    load_cursor: ProfileCursor,
    /// The RK4 step for the applied inputs, rebuilt when they change.
    map: Rk4Map,
    map_inputs: MotorInputs,
}

impl PlantNode {
    /// A plant at its initial state, running, with the command clock started at `t0`.
    pub fn new(cfg: PlantConfig, t0: f64) -> Self {
        let codec = codec().clone();
        let mut command_rx = codec.receiver(MessageKind::CurrentCommand, cfg.command_timeout);
        command_rx.reset(t0);
        Self {
            motor: Motor::new(cfg.motor, cfg.initial),
            applied: cfg.initial_command,
            command_rx,
            feedback_tx: codec.sender(MessageKind::SpeedFeedback),
            command_id: codec.id(MessageKind::CurrentCommand),
            state: NodeState::Running,
            fault: FaultCode::None,
            load_now: cfg.load.value(t0),
            load_cursor: ProfileCursor::default(),
            map: Rk4Map::new(&cfg.motor, &cfg.initial_command, cfg.step),
            map_inputs: cfg.initial_command,
            codec,
            cfg,
        }
    }

    /// Takes a received frame. Only current commands concern the plant.
    pub fn on_frame(&mut self, frame: &Frame, now: f64) {
        if frame.id != self.command_id {
            return;
        }
        if !self.command_rx.check(frame, now).is_accepted() {
            return;
        }
        if let Ok(Message::CurrentCommand(c)) = self.codec.decode(frame) {
            if self.state == NodeState::Running {
                self.applied = MotorInputs {
                    u1: c.slip,
                    u2: c.id,
                    u3: c.iq,
                };
            }
        }
    }

    /// The speed feedback frame for the present state. It echoes the alive counter of the last
    /// command accepted, which ties it to the command it answers.
    pub fn feedback(&mut self) -> Frame {
        let msg = SpeedFeedback {
            speed: self.motor.state.w,
            plant_time: self.motor.time,
            cmd_echo: self.command_rx.last_counter().unwrap_or(0),
        };
        let mut frame = self.codec.encode(&Message::SpeedFeedback(msg)).frame;
        // The encoder builds the feedback frame, so its id and length are the sender's.
        let _ = self.feedback_tx.stamp(&mut frame);
        frame
    }

    /// Checks the command timeout at `now`, then integrates one step. Returns an event when the
    /// plant enters its safe state.
    pub fn step(&mut self, now: f64) -> Option<NodeEvent> {
        let mut event = None;
        if self.state == NodeState::Running && self.command_rx.check_timeout(now) {
            self.state = NodeState::SafeStop;
            self.fault = FaultCode::CommandTimeout;
            self.applied = MotorInputs::ZERO;
            event = Some(NodeEvent::PlantSafeState);
        }
        self.load_now = self.cfg.load.value_at(now, &mut self.load_cursor);
        if self.map_inputs != self.applied {
            self.map = Rk4Map::new(&self.cfg.motor, &self.applied, self.cfg.step);
            self.map_inputs = self.applied;
        }
        self.motor.state = self.map.apply(&self.motor.state, self.load_now);
        self.motor.time += self.cfg.step;
        event
    }

    /// The motor (state and time).
    pub fn motor(&self) -> &Motor {
        &self.motor
    }

    /// The inputs being applied.
    pub fn applied(&self) -> &MotorInputs {
        &self.applied
    }

    /// Load torque of the last step (N·m).
    pub fn load(&self) -> f64 {
        self.load_now
    }

    /// Load torque the plant's profile gives at `t` (N·m), resuming from `cursor`.
    pub fn load_at(&self, t: f64, cursor: &mut ProfileCursor) -> f64 {
        self.cfg.load.value_at(t, cursor)
    }

    /// Node state and fault code.
    pub fn status(&self) -> (NodeState, FaultCode) {
        (self.state, self.fault)
    }

    /// Counts of received command frames by class.
    pub fn rx_stats(&self) -> &RxStats {
        self.command_rx.stats()
    }
}

/// The IFOC controller.
#[derive(Debug, Clone)]
pub struct ControllerNode {
    cfg: ControllerConfig,
    codec: Codec,
    ifoc: Ifoc,
    feedback_rx: E2eReceiver,
    command_tx: E2eSender,
    feedback_id: u32,
    state: NodeState,
    fault: FaultCode,
    speed: f64,
    w_ref: f64,
    last_error: f64,
    last_command: CurrentCommand,
    saturated_frames: u64,
    feedback_echo: Option<u8>,
}

impl ControllerNode {
    /// A controller running from `t0`, assuming the speed reference is met until the first
    /// feedback arrives.
    pub fn new(cfg: ControllerConfig, t0: f64) -> Self {
        let mut ifoc = Ifoc::new(cfg.drive, cfg.c1_hat.value(t0), cfg.period);
        ifoc.set_integral(cfg.initial_integral);
        let codec = codec().clone();
        let mut feedback_rx = codec.receiver(MessageKind::SpeedFeedback, cfg.feedback_timeout);
        feedback_rx.reset(t0);
        let w_ref = cfg.speed_ref.value(t0);
        Self {
            ifoc,
            feedback_rx,
            command_tx: codec.sender(MessageKind::CurrentCommand),
            feedback_id: codec.id(MessageKind::SpeedFeedback),
            codec,
            state: NodeState::Running,
            fault: FaultCode::None,
            speed: w_ref,
            w_ref,
            last_error: 0.0,
            last_command: CurrentCommand {
                slip: 0.0,
                id: 0.0,
                iq: 0.0,
            },
            saturated_frames: 0,
            feedback_echo: None,
            cfg,
        }
    }

    /// Takes a received frame. Only speed feedback concerns the controller.
    pub fn on_frame(&mut self, frame: &Frame, now: f64) {
        if frame.id != self.feedback_id {
            return;
        }
        if !self.feedback_rx.check(frame, now).is_accepted() {
            return;
        }
        if let Ok(Message::SpeedFeedback(f)) = self.codec.decode(frame) {
            self.speed = f.speed;
            self.feedback_echo = Some(f.cmd_echo);
        }
    }

    /// One control period at `now`: the command frame to send, and an event when the controller
    /// enters safe stop.
    pub fn tick(&mut self, now: f64) -> (Frame, Option<NodeEvent>) {
        let mut event = None;
        if self.state == NodeState::Running && self.feedback_rx.check_timeout(now) {
            self.state = NodeState::SafeStop;
            self.fault = FaultCode::FeedbackTimeout;
            event = Some(NodeEvent::ControllerSafeStop);
        }
        let cmd = if self.state == NodeState::Running {
            self.ifoc.set_c1_hat(self.cfg.c1_hat.value(now));
            self.w_ref = self.cfg.speed_ref.value(now);
            self.last_error = self.w_ref - self.speed;
            let c = self.ifoc.step(self.speed, self.w_ref);
            CurrentCommand {
                slip: c.u1,
                id: c.u2,
                iq: c.u3,
            }
        } else {
            CurrentCommand {
                slip: 0.0,
                id: 0.0,
                iq: 0.0,
            }
        };
        self.last_command = cmd;
        let encoded = self.codec.encode(&Message::CurrentCommand(cmd));
        if encoded.saturated.any() {
            self.saturated_frames += 1;
        }
        let mut frame = encoded.frame;
        // The encoder builds the command frame, so its id and length are the sender's.
        let _ = self.command_tx.stamp(&mut frame);
        (frame, event)
    }

    /// The PI controller (integral state, estimate).
    pub fn ifoc(&self) -> &Ifoc {
        &self.ifoc
    }

    /// Latest measured speed (rad/s).
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// Speed reference of the last tick (rad/s).
    pub fn w_ref(&self) -> f64 {
        self.w_ref
    }

    /// The command of the last tick (before quantization).
    pub fn last_command(&self) -> &CurrentCommand {
        &self.last_command
    }

    /// Speed error of the last tick (rad/s).
    pub fn last_error(&self) -> f64 {
        self.last_error
    }

    /// κ the controller runs with, given the true c1 (for traces only: the rig knows c1).
    pub fn c1_hat(&self) -> f64 {
        self.ifoc.c1_hat()
    }

    /// Node state and fault code.
    pub fn status(&self) -> (NodeState, FaultCode) {
        (self.state, self.fault)
    }

    /// Counts of received feedback frames by class.
    pub fn rx_stats(&self) -> &RxStats {
        self.feedback_rx.stats()
    }

    /// Command frames in which a value hit the end of its signal range.
    pub fn saturated_frames(&self) -> u64 {
        self.saturated_frames
    }
}

impl ControllerNode {
    /// The `CmdEcho` of the last accepted feedback: the alive counter of the command the plant
    /// had last accepted when it sent it (`None` before the first feedback).
    pub fn feedback_echo(&self) -> Option<u8> {
        self.feedback_echo
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cantool::alive_counter;
    use std::path::Path;

    fn scenario() -> Scenario {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml");
        Scenario::from_file(&p).unwrap()
    }

    #[test]
    fn feedback_echoes_the_counter_of_the_last_accepted_command() {
        let s = scenario();
        let mut plant = PlantNode::new(PlantConfig::from_scenario(&s), 0.0);
        let mut ctl = ControllerNode::new(ControllerConfig::from_scenario(&s), 0.0);
        let period = 1.0 / s.rates.control_hz;
        for k in 0..40u32 {
            let t = f64::from(k) * period;
            let (cmd, _) = ctl.tick(t);
            let sent = alive_counter(MessageKind::CurrentCommand, &cmd);
            plant.on_frame(&cmd, t);
            let fb = plant.feedback();
            ctl.on_frame(&fb, t);
            assert_eq!(ctl.feedback_echo(), Some(sent), "step {k}");
            // A corrupted command is not accepted, so the echo stays at the last good one.
            let mut bad = ctl.tick(t + period / 2.0).0;
            bad.data[7] ^= 0x55;
            plant.on_frame(&bad, t);
            ctl.on_frame(&plant.feedback(), t);
            assert_eq!(
                ctl.feedback_echo(),
                Some(sent),
                "step {k}, corrupted command"
            );
        }
    }
}
