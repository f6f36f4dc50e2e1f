//! The two nodes of the drive as pure state machines: the plant emulator and the IFOC
//! controller. Frames in, frames out, a clock value passed in; no I/O and no allocation per step.
//!
//! The same nodes run in the in-process simulation (lockstep, faster than real time) and in the
//! real-time processes over SocketCAN, so both modes share one behaviour, including the safe
//! states:
//! - the plant applies the latest valid current command; if none arrived within
//!   `command_timeout`, it enters its safe state (all currents zero, hence no electrical torque)
//!   and stays there (latched); a babbling source on the command id does the same (see
//!   [`CommandGuard`]);
//! - the controller computes a command from the latest valid speed feedback; if none arrived
//!   within `feedback_timeout`, it enters safe stop and from then on commands zero current.
//!
//! Both nodes protect their frames under the run identity of their configuration
//! ([`ControllerConfig::run`], [`PlantConfig::run`]): a frame of another run on the same bus
//! fails the E2E check. The in-process simulation takes it from the scenario's seed
//! ([`run_identity_of_seed`]), so a seed always gives the same run; `rig run` draws a random one
//! per run and hands it to both processes.

use crate::experiment::bus::BusEvent;
use crate::experiment::scenario::{E2eClass, Profile, ProfileCursor, Scenario};
use ifoc_controller::{DriveSettings, Ifoc};
use ifoc_plant::{Motor, MotorInputs, MotorParams, MotorState, Rk4Map};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{
    Codec, CurrentCommand, E2eReceiver, E2eSender, FaultCode, Frame, Message, MessageKind, Node,
    NodeState, RxStats, SpeedFeedback,
};
use ifoc_theory::{equilibrium_currents, ClosedLoop};
use serde::{Deserialize, Serialize};

/// What the controller process is allowed to know: its drive settings, its own estimate ĉ1 over
/// time, the speed reference and its rates. No motor parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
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
    /// Run identity its frames are protected under (shared with the plant).
    pub run: u32,
}

/// What the plant emulator knows: the true motor, the load it plays, its rates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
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
    /// The controller's command period (s), the rate the command id may carry.
    pub command_period: f64,
    /// Run identity its frames are protected under (shared with the controller).
    pub run: u32,
}

/// The run identity of the in-process simulation of a scenario with seed `seed`: a fixed mix of
/// the seed (SplitMix64's finaliser), never 0, the tools' unbound identity.
pub fn run_identity_of_seed(seed: u64) -> u32 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z as u32).max(1)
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
            ifoc_theory::hopf::classify(&cl.jacobian(r)) == Ok(ifoc_theory::hopf::Stability::Stable)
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
            run: run_identity_of_seed(s.seed),
        }
    }
}

impl PlantConfig {
    /// The plant's view of a scenario. The command it applies until the first one arrives is
    /// the controller's own first command (`first_command`, from
    /// [`ControllerNode::first_command`]): the plant holds no copy of the control law.
    pub fn from_scenario(s: &Scenario, first_command: MotorInputs) -> Self {
        let (x0, _) = initial_point(s);
        PlantConfig {
            motor: s.motor,
            load: s.load.clone(),
            step: 1.0 / s.rates.plant_hz,
            command_timeout: s.safety.command_timeout,
            initial: x0,
            initial_command: first_command,
            command_period: 1.0 / s.rates.control_hz,
            run: run_identity_of_seed(s.seed),
        }
    }
}

/// When the plant does what, in plant steps: the one schedule of the simulation engine and
/// the plant process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantSchedule {
    /// Steps to integrate: the run ends at `steps × step`.
    pub steps: u64,
    /// Feedback every this many steps (from step 0).
    pub feedback_every: u64,
    /// Plant steps per control period.
    pub control_every: u64,
    /// Status every this many steps (0.1 s).
    pub status_every: u64,
}

/// When the controller does what, in control periods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ControllerSchedule {
    /// Control periods: the run ends at `steps × period`.
    pub steps: u64,
    /// Status every this many periods (0.1 s).
    pub status_every: u64,
}

/// Everything the plant process is given: its configuration and its schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantSetup {
    /// What it knows.
    pub config: PlantConfig,
    /// When it acts.
    pub schedule: PlantSchedule,
}

/// Everything the controller process is given: no motor parameter, its own estimate ĉ1(t).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ControllerSetup {
    /// What it knows.
    pub config: ControllerConfig,
    /// When it acts.
    pub schedule: ControllerSchedule,
}

/// A scenario resolved once into what each node may know — the same for the simulation
/// engine, the node processes of `rig run`, a campaign case and a sweep point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Resolved {
    /// The plant's.
    pub plant: PlantSetup,
    /// The controller's.
    pub controller: ControllerSetup,
}

/// Resolves a scenario into the nodes' setups (see [`Resolved`]).
pub fn resolve(s: &Scenario) -> Resolved {
    let controller = ControllerConfig::from_scenario(s);
    let first = ControllerNode::first_command(&controller);
    let plant = PlantConfig::from_scenario(s, first);
    let h = plant.step;
    let period = controller.period;
    let steps_of = |d: f64, step: f64| (d / step).round() as u64;
    Resolved {
        plant: PlantSetup {
            schedule: PlantSchedule {
                steps: steps_of(s.duration, h),
                feedback_every: (s.rates.plant_hz / s.rates.feedback_hz).round().max(1.0) as u64,
                control_every: (s.rates.plant_hz / s.rates.control_hz).round().max(1.0) as u64,
                status_every: (0.1 / h).round().max(1.0) as u64,
            },
            config: plant,
        },
        controller: ControllerSetup {
            schedule: ControllerSchedule {
                steps: steps_of(s.duration, period),
                status_every: (0.1 / period).round().max(1.0) as u64,
            },
            config: controller,
        },
    }
}

/// The period of the feedback's `PlantTime` on the wire (s): 2²⁴ × 0.1 ms.
pub const PLANT_TIME_PERIOD: f64 = 1677.7216;

/// Something a node reports when its state changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeEvent {
    /// The plant saw no valid command within its timeout and zeroed its currents.
    PlantSafeState,
    /// The controller saw no valid feedback within its timeout and stopped the drive.
    ControllerSafeStop,
    /// A node's E2E receiver counted a class of failure, first in its episode.
    Detected(Node, E2eClass),
    /// The plant saw a babbling source on the command id and zeroed its currents.
    PlantBabbling,
}

impl NodeEvent {
    /// How runs report it.
    pub fn what(self) -> &'static str {
        match self {
            NodeEvent::PlantSafeState => "plant: command timeout, safe state (currents zero)",
            NodeEvent::ControllerSafeStop => "controller: feedback timeout, safe stop",
            NodeEvent::PlantBabbling => {
                "plant: babbling source on the command id, safe state (currents zero)"
            }
            NodeEvent::Detected(node, class) => DETECTED[node_index(node)][class as usize],
        }
    }

    /// The node it happened in.
    pub fn node(self) -> Node {
        match self {
            NodeEvent::PlantSafeState | NodeEvent::PlantBabbling => Node::Plant,
            NodeEvent::ControllerSafeStop => Node::Controller,
            NodeEvent::Detected(node, _) => node,
        }
    }

    /// Whether it is a safe state (the plant's currents zeroed, the controller's safe stop).
    pub fn is_safe_state(self) -> bool {
        !matches!(self, NodeEvent::Detected(..))
    }

    /// Every event there is, for reading reports back.
    pub fn all() -> impl Iterator<Item = NodeEvent> {
        [
            NodeEvent::PlantSafeState,
            NodeEvent::ControllerSafeStop,
            NodeEvent::PlantBabbling,
        ]
        .into_iter()
        .chain([Node::Plant, Node::Controller].into_iter().flat_map(|n| {
            E2eClass::ALL
                .into_iter()
                .map(move |c| NodeEvent::Detected(n, c))
        }))
    }

    /// The event a report's text names (the inverse of [`NodeEvent::what`]).
    pub fn from_what(what: &str) -> Option<NodeEvent> {
        Self::all().find(|e| e.what() == what)
    }
}

fn node_index(n: Node) -> usize {
    match n {
        Node::Plant => 0,
        Node::Controller => 1,
    }
}

/// The texts of [`NodeEvent::Detected`], by node and class.
const DETECTED: [[&str; 7]; 2] = [
    [
        "plant: E2E detected wrong_crc",
        "plant: E2E detected repeated_counter",
        "plant: E2E detected lost_frames",
        "plant: E2E detected wrong_length",
        "plant: E2E detected timeout",
        "plant: E2E detected wrong_run",
        "plant: E2E detected error_frame",
    ],
    [
        "controller: E2E detected wrong_crc",
        "controller: E2E detected repeated_counter",
        "controller: E2E detected lost_frames",
        "controller: E2E detected wrong_length",
        "controller: E2E detected timeout",
        "controller: E2E detected wrong_run",
        "controller: E2E detected error_frame",
    ],
];

/// When a receiver first counted each E2E class in an episode: a class is reported at its
/// first count after the start or after an accepted frame, so a fault that corrupts every
/// frame for a while is one detection, and a run's events stay few. Fixed size, no allocation.
#[derive(Debug, Clone, Copy)]
struct Detections {
    seen: [u64; 7],
    accepted: u64,
    armed: [bool; 7],
    pending: [Option<f64>; 7],
    /// Bit i set: `pending[i]` is `Some` (the loops ask after every step, almost always for
    /// nothing).
    pending_mask: u8,
}

/// `rx.check_timeout(now)`, with `detections` updated when it counted a timeout. That is the
/// only count a timeout check changes, and every other count changes in a frame's check or an
/// error frame's report, after which the nodes update their detections at once: so the
/// detections are up to date without looking at every count at every step.
#[inline]
fn check_timeout(rx: &mut E2eReceiver, detections: &mut Detections, now: f64) -> bool {
    let before = rx.stats().timeouts;
    let timed_out = rx.check_timeout(now);
    if rx.stats().timeouts != before {
        detections.update(rx.stats(), now);
    }
    timed_out
}

impl Detections {
    fn new() -> Self {
        Detections {
            seen: [0; 7],
            accepted: 0,
            armed: [true; 7],
            pending: [None; 7],
            pending_mask: 0,
        }
    }

    /// Looks at the receiver's counters after a check at `now`.
    fn update(&mut self, s: &RxStats, now: f64) {
        for (i, c) in E2eClass::ALL.iter().enumerate() {
            let n = c.count(s);
            if n > self.seen[i] {
                self.seen[i] = n;
                if self.armed[i] {
                    self.armed[i] = false;
                    self.pending[i].get_or_insert(now);
                    self.pending_mask |= 1 << i;
                }
            }
        }
        let accepted = s.ok + s.lost;
        if accepted > self.accepted {
            self.accepted = accepted;
            self.armed = [true; 7];
        }
    }

    /// The next detection not yet taken.
    fn take(&mut self, node: Node) -> Option<(f64, NodeEvent)> {
        if self.pending_mask == 0 {
            return None;
        }
        let i = self.pending_mask.trailing_zeros() as usize;
        self.pending_mask &= !(1 << i);
        let t = self.pending[i].take()?;
        Some((t, NodeEvent::Detected(node, E2eClass::ALL[i])))
    }
}

/// Frames on the command id beyond one per command period that the guard tolerates at once
/// (bunched commands after a late wake-up of the plant or the controller: 100 periods, 1 s of
/// wall time at the tenth of real time the emulated VM runs at; a loaded VM was seen to hand
/// the plant 41 at once): a level of more than this is babbling.
pub const RATE_BURST: f64 = 100.0;
/// Rejected command frames (any E2E failure) beyond one per command period tolerated at once.
pub const FAILURE_BURST: f64 = 6.0;

/// What the plant's guard on the command id has counted.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(deny_unknown_fields)]
pub struct GuardStats {
    /// Commands applied.
    pub applied: u64,
    /// Commands the E2E check accepted but the guard held back (not applied) because they were
    /// not yet seen to be consistent (first after start or after a rejected frame, a counter
    /// jump, too close to the previous frame).
    pub held: u64,
    /// Applied commands whose values (slip, d and q current) differ from those of the command
    /// applied before them (the first applied counts as one).
    pub value_changes: u64,
    /// Simulated time the babbling source was detected (s), if it was.
    pub babbling_at: Option<f64>,
    /// Simulated time of the first frame on the command id the E2E check rejected (s). With a
    /// babbler of random frames that is its first frame (255 in 256), so `babbling_at −
    /// onset_at` is the detection time.
    pub onset_at: Option<f64>,
    /// Highest rate level reached (frames beyond one per command period).
    pub peak_rate_level: f64,
    /// Highest failure level reached (rejected frames beyond one per command period).
    pub peak_failure_level: f64,
}

/// The plant's guard against a babbling source on the command id: whatever sends there, valid
/// frames or not, faster than the controller's rate, or a burst of E2E failures, drives the
/// plant to its safe state (latched); and no frame is applied before it is seen to be
/// consistent.
///
/// **Detection.** Two leaky buckets, drained by one frame per command period T of the node's
/// clock: every frame on the command id raises the rate level by 1, every frame the E2E check
/// rejects (wrong CRC or run, repeated counter, wrong length) raises the failure level by 1. The
/// controller alone keeps the rate level at or below 1 and the failure level at 0 (at or below
/// 1 when a fault corrupts every command); a late wake-up of the plant that hands it k commands
/// at once raises the rate level to k, so up to [`RATE_BURST`] of them are tolerated. A level
/// above its burst ([`RATE_BURST`], [`FAILURE_BURST`]) is babbling. A source adding m frames per
/// period on top of the controller's raises the rate level by m per period, so it is detected
/// within ⌊[`RATE_BURST`] / m⌋ + 1 periods of its first frame: 101 periods at m = 1, 1 period
/// for m > 100 (a `cangen -g 0` flood puts tens to hundreds of frames in each period). A flood of
/// random frames is almost all E2E failures (255 in 256 fail the CRC alone), and the failure
/// level, to which the controller adds nothing, rises by m − 1 per period: detection within
/// ⌈([`FAILURE_BURST`] + 1) / (m − 1)⌉ + 1 periods for m ≥ 2, within one period for m > 8.
///
/// **Nothing forged is applied before detection.** The CRC is 8 bits: a random frame passes it
/// with probability 2⁻⁸, whatever the run identity (the identity rejects the frames of another
/// run, not random ones). So a frame the E2E check accepts is applied only if, besides,
/// 1. its counter is exactly the previous accepted frame's + 1 (status `Ok`, not `Lost`, and not
///    the first frame after start or a timeout, which takes any counter): a random counter
///    passes with probability 2⁻⁴;
/// 2. the frame before it on the command id was accepted too (nothing rejected in between), and
/// 3. it came at least T/2 after that frame (the controller sends one per T).
///
/// A frame that passes the E2E check but not these is held: it becomes the reference for the
/// next counter and is not applied. Take a babbler sending random frames. One of its frames F
/// is applied only if it passes the CRC (2⁻⁸), carries the next counter (2⁻⁴) and its
/// predecessor on the command id was accepted and at least T/2 before it. If that predecessor
/// is another babbler frame, it too passed the CRC by chance: at most 2⁻²⁰ for the pair. If it
/// is the controller's frame, F is the first babbler frame after a silence of the babbler of at
/// least T/2: at most 2⁻¹², once per such silence. Before detection a babbler has sent at most
/// a bounded number of frames: every rejected frame raises the failure level by one and the
/// level drains by one per period, so a source of random frames at m > 1 frames per period is
/// detected after at most about ([`FAILURE_BURST`] + 1) · m / (m − 1) of them; after detection
/// nothing is applied again (latched). The expected number of forged commands applied per
/// babbler is therefore at most a few times 2⁻¹² (about 10⁻³), and zero for a flood without
/// half-period silences. A babbler that replays genuine frames of this run has their counters:
/// its copies are repeats (rejected) or jumps (held), and its rate trips the rate bucket. The
/// measured figure, forged commands applied during a 60 s `cangen` flood, is in
/// `docs/benchmarks.md`.
#[derive(Debug, Clone)]
pub struct CommandGuard {
    period: f64,
    rate_level: f64,
    failure_level: f64,
    /// Time of the previous frame on the command id, and whether the E2E check accepted it.
    previous: Option<(f64, bool)>,
    stats: GuardStats,
    last_values: Option<CurrentCommand>,
}

/// What the guard says about one frame on the command id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuardVerdict {
    /// Apply the command.
    Apply,
    /// Accepted by the E2E check but not yet consistent: keep as the reference, do not apply.
    Hold,
    /// Rejected by the E2E check.
    Reject,
    /// The command id is babbling: go to the safe state.
    Babbling,
}

impl CommandGuard {
    /// A guard for a controller that sends one command every `period` seconds.
    pub fn new(period: f64) -> Self {
        Self {
            period,
            rate_level: 0.0,
            failure_level: 0.0,
            previous: None,
            stats: GuardStats::default(),
            last_values: None,
        }
    }

    /// Judges a frame on the command id at `now` (s), given the E2E status it got and whether
    /// the receiver had been in timeout before it (the E2E check then takes any counter).
    pub fn judge(
        &mut self,
        status: ifoc_protocol::E2eStatus,
        after_timeout: bool,
        now: f64,
    ) -> GuardVerdict {
        let (gap, previous_accepted) = match self.previous {
            Some((t, ok)) => (now - t, ok),
            None => (f64::INFINITY, false),
        };
        let drained = if gap.is_finite() {
            gap.max(0.0) / self.period
        } else {
            0.0
        };
        let accepted = status.is_accepted();
        self.rate_level = (self.rate_level - drained).max(0.0) + 1.0;
        self.failure_level =
            (self.failure_level - drained).max(0.0) + f64::from(u8::from(!accepted));
        self.stats.peak_rate_level = self.stats.peak_rate_level.max(self.rate_level - 1.0);
        self.stats.peak_failure_level = self.stats.peak_failure_level.max(self.failure_level - 1.0);
        self.previous = Some((now, accepted));
        if self.stats.onset_at.is_none() && !accepted {
            self.stats.onset_at = Some(now);
        }
        if self.rate_level > RATE_BURST + 1.0 || self.failure_level > FAILURE_BURST + 1.0 {
            if self.stats.babbling_at.is_none() {
                self.stats.babbling_at = Some(now);
            }
            return GuardVerdict::Babbling;
        }
        if !accepted {
            return GuardVerdict::Reject;
        }
        let consistent = status == ifoc_protocol::E2eStatus::Ok
            && !after_timeout
            && previous_accepted
            && gap >= 0.5 * self.period;
        if consistent {
            GuardVerdict::Apply
        } else {
            self.stats.held += 1;
            GuardVerdict::Hold
        }
    }

    /// Records that a command with `values` was applied.
    pub fn applied(&mut self, values: CurrentCommand) {
        self.stats.applied += 1;
        if self.last_values != Some(values) {
            self.stats.value_changes += 1;
        }
        self.last_values = Some(values);
    }

    /// The counts so far.
    pub fn stats(&self) -> &GuardStats {
        &self.stats
    }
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
    guard: CommandGuard,
    /// An event of a frame (babbling), reported by the next step.
    pending_event: Option<NodeEvent>,
    detections: Detections,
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
        let mut command_rx = codec
            .receiver(MessageKind::CurrentCommand, cfg.command_timeout)
            .for_run(cfg.run);
        command_rx.reset(t0);
        Self {
            motor: Motor::new(cfg.motor, cfg.initial),
            applied: cfg.initial_command,
            command_rx,
            feedback_tx: codec.sender(MessageKind::SpeedFeedback).for_run(cfg.run),
            command_id: codec.id(MessageKind::CurrentCommand),
            guard: CommandGuard::new(cfg.command_period),
            pending_event: None,
            detections: Detections::new(),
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

    /// Takes an error frame the bus reported: counted by the command receiver (and reported as
    /// a detection), nothing else; a bus full of them starves the commands, which the timeout
    /// catches.
    pub fn on_error_frame(&mut self, now: f64) {
        self.command_rx.report_error_frame();
        self.detections.update(self.command_rx.stats(), now);
    }

    /// Takes what the bus delivered: a frame or an error frame.
    pub fn on_event(&mut self, ev: &BusEvent, now: f64) {
        match ev {
            BusEvent::Frame(f) => {
                self.on_frame(f, now);
            }
            BusEvent::ErrorFrame(_) => self.on_error_frame(now),
        }
    }

    /// Takes a received frame. Only current commands concern the plant; each goes through the
    /// E2E check and the [`CommandGuard`], and is applied only if both pass it. Returns whether
    /// the E2E check accepted the frame (applied or held).
    pub fn on_frame(&mut self, frame: &Frame, now: f64) -> bool {
        if frame.id != self.command_id {
            return false;
        }
        let after_timeout = self.command_rx.check_timeout(now);
        // A timeout that has elapsed is a safe state whatever arrives now: the receiver takes
        // any counter after a timeout, so without this a replayed or stale frame arriving in
        // the step the timeout elapses would clear it before `step` could see it.
        if after_timeout {
            self.command_timeout();
        }
        let status = self.command_rx.check(frame, now);
        self.detections.update(self.command_rx.stats(), now);
        match self.guard.judge(status, after_timeout, now) {
            GuardVerdict::Apply => {
                if let Ok(Message::CurrentCommand(c)) = self.codec.decode(frame) {
                    if self.state == NodeState::Running {
                        self.applied = MotorInputs {
                            u1: c.slip,
                            u2: c.i_d,
                            u3: c.i_q,
                        };
                        self.guard.applied(c);
                    }
                }
            }
            GuardVerdict::Babbling => {
                if self.state == NodeState::Running {
                    self.state = NodeState::SafeStop;
                    self.fault = FaultCode::E2eError;
                    self.applied = MotorInputs::ZERO;
                    self.pending_event = Some(NodeEvent::PlantBabbling);
                }
            }
            GuardVerdict::Hold | GuardVerdict::Reject => {}
        }
        status.is_accepted()
    }

    /// The command timeout has elapsed: the safe state (latched), reported by the next step.
    fn command_timeout(&mut self) {
        if self.state == NodeState::Running {
            self.state = NodeState::SafeStop;
            self.fault = FaultCode::CommandTimeout;
            self.applied = MotorInputs::ZERO;
            self.pending_event = Some(NodeEvent::PlantSafeState);
        }
    }

    /// What the guard on the command id counted.
    pub fn guard_stats(&self) -> &GuardStats {
        self.guard.stats()
    }

    /// The speed feedback frame for the present state. It echoes the alive counter of the last
    /// command accepted, which ties it to the command it answers.
    pub fn feedback(&mut self) -> Frame {
        self.feedback_of(self.motor.state.w, self.motor.time)
    }

    /// The speed feedback frame for a speed measured elsewhere (rad/s) at `plant_time` (s): what
    /// the bridge to a real device (`rig bridge`) sends for the device's own reading, echoing
    /// the last command accepted as [`PlantNode::feedback`] does.
    pub fn feedback_of(&mut self, speed: f64, plant_time: f64) -> Frame {
        let msg = SpeedFeedback {
            speed,
            plant_time,
            cmd_echo: self.command_rx.last_counter().unwrap_or(0),
        };
        let mut frame = self.codec.encode(&Message::SpeedFeedback(msg)).frame;
        // The encoder builds the feedback frame, so its id and length are the sender's.
        let _ = self.feedback_tx.stamp(&mut frame);
        frame
    }

    /// Checks the command timeout at `now`, then integrates one step. Returns an event when the
    /// plant enters its safe state (by timeout here, or by babbling in a frame since the last
    /// step).
    #[inline]
    pub fn step(&mut self, now: f64) -> Option<NodeEvent> {
        let event = self.supervise(now);
        self.load_now = self.cfg.load.value_at(now, &mut self.load_cursor);
        if self.map_inputs != self.applied {
            self.map = Rk4Map::new(&self.cfg.motor, &self.applied, self.cfg.step);
            self.map_inputs = self.applied;
        }
        self.motor.state = self.map.apply(&self.motor.state, self.load_now);
        self.motor.time += self.cfg.step;
        event
    }

    /// The part of a step that is not physics: the command timeout checked at `now`, the E2E
    /// detections updated, and the safe-state event since the last step, if any. [`PlantNode::step`]
    /// calls it first; the bridge to a real device calls it alone (its motor is the device's).
    #[inline]
    pub fn supervise(&mut self, now: f64) -> Option<NodeEvent> {
        if check_timeout(&mut self.command_rx, &mut self.detections, now) {
            self.command_timeout();
        }
        self.pending_event.take()
    }

    /// The safe state for a reason outside the commands (a real device that tripped, went
    /// silent or breached a limit): currents zero, `fault` latched. Returns whether the plant
    /// was running (a trip is entered once).
    pub fn trip(&mut self, fault: FaultCode) -> bool {
        if self.state != NodeState::Running {
            return false;
        }
        self.state = NodeState::SafeStop;
        self.fault = fault;
        self.applied = MotorInputs::ZERO;
        true
    }

    /// What it was configured with.
    pub fn config(&self) -> &PlantConfig {
        &self.cfg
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

    /// The next E2E detection not yet taken (see [`E2eClass`]): the loops take them after
    /// each frame and step, as they take the safe-state events.
    pub fn take_detection(&mut self) -> Option<(f64, NodeEvent)> {
        self.detections.take(Node::Plant)
    }

    /// Whether an E2E detection waits to be taken ([`PlantNode::take_detection`]).
    #[inline]
    pub fn has_detection(&self) -> bool {
        self.detections.pending_mask != 0
    }

    /// Counts of received command frames by class.
    pub fn rx_stats(&self) -> &RxStats {
        self.command_rx.stats()
    }
}

/// A node's status frames (`PlantStatus`, `ControllerStatus`), E2E-protected under the run
/// identity: what every mode sends on the status schedule ([`PlantSchedule::status_every`],
/// [`ControllerSchedule::status_every`]).
#[derive(Debug, Clone)]
pub struct StatusTx {
    node: Node,
    sender: ifoc_protocol::E2eSender,
}

impl StatusTx {
    /// The status sender of `node` under run identity `run`.
    pub fn new(node: Node, run: u32) -> Self {
        Self {
            node,
            sender: codec().sender(node.status_kind()).for_run(run),
        }
    }

    /// The next status frame: state, fault and the receive counters (saturating at 255).
    pub fn frame(
        &mut self,
        state: NodeState,
        fault: FaultCode,
        rx: &RxStats,
        overruns: u64,
    ) -> Frame {
        let status = ifoc_protocol::NodeStatus {
            state,
            fault,
            crc_errors: ifoc_protocol::saturating_u8(rx.wrong_crc),
            lost_frames: ifoc_protocol::saturating_u8(rx.missed),
            timeouts: ifoc_protocol::saturating_u8(rx.timeouts),
            overruns: ifoc_protocol::saturating_u8(overruns),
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
    detections: Detections,
    /// A safe stop seen while a frame was checked, reported by the next tick.
    pending_event: Option<NodeEvent>,
    /// See [`ControllerNode::clock_offset`].
    clock_offset: Option<f64>,
    /// Whether the times given now are the clock's own (see [`ControllerNode::trust_clock`]).
    clock_trusted: bool,
    /// Where the profiles ĉ1(t) and w_ref(t) resume.
    c1_hat_cursor: ProfileCursor,
    speed_ref_cursor: ProfileCursor,
}

impl ControllerNode {
    /// A controller running from `t0`, assuming the speed reference is met until the first
    /// feedback arrives.
    pub fn new(cfg: ControllerConfig, t0: f64) -> Self {
        let mut ifoc = Ifoc::new(cfg.drive, cfg.c1_hat.value(t0), cfg.period);
        ifoc.set_integral(cfg.initial_integral);
        let codec = codec().clone();
        let mut feedback_rx = codec
            .receiver(MessageKind::SpeedFeedback, cfg.feedback_timeout)
            .for_run(cfg.run);
        feedback_rx.reset(t0);
        let w_ref = cfg.speed_ref.value(t0);
        Self {
            ifoc,
            feedback_rx,
            command_tx: codec.sender(MessageKind::CurrentCommand).for_run(cfg.run),
            feedback_id: codec.id(MessageKind::SpeedFeedback),
            codec,
            state: NodeState::Running,
            fault: FaultCode::None,
            speed: w_ref,
            w_ref,
            last_error: 0.0,
            last_command: CurrentCommand {
                slip: 0.0,
                i_d: 0.0,
                i_q: 0.0,
            },
            saturated_frames: 0,
            feedback_echo: None,
            detections: Detections::new(),
            pending_event: None,
            clock_offset: None,
            clock_trusted: true,
            c1_hat_cursor: ProfileCursor::default(),
            speed_ref_cursor: ProfileCursor::default(),
            cfg,
        }
    }

    /// The command a controller of `cfg` sends first, at t = 0 with the speed on its
    /// reference: what the plant applies until that command arrives.
    pub fn first_command(cfg: &ControllerConfig) -> MotorInputs {
        let mut ifoc = Ifoc::new(cfg.drive, cfg.c1_hat.value(0.0), cfg.period);
        ifoc.set_integral(cfg.initial_integral);
        let w_ref = cfg.speed_ref.value(0.0);
        let c = ifoc.step(w_ref, w_ref);
        MotorInputs {
            u1: c.u1,
            u2: c.u2,
            u3: c.u3,
        }
    }

    /// Takes an error frame the bus reported: counted by the feedback receiver (and reported as
    /// a detection), nothing else.
    pub fn on_error_frame(&mut self, now: f64) {
        self.feedback_rx.report_error_frame();
        self.detections.update(self.feedback_rx.stats(), now);
    }

    /// Takes what the bus delivered: a frame or an error frame.
    pub fn on_event(&mut self, ev: &BusEvent, now: f64) {
        match ev {
            BusEvent::Frame(f) => {
                self.on_frame(f, now);
            }
            BusEvent::ErrorFrame(_) => self.on_error_frame(now),
        }
    }

    /// Takes a received frame. Only speed feedback concerns the controller. Returns whether it
    /// was feedback the E2E check accepted.
    pub fn on_frame(&mut self, frame: &Frame, now: f64) -> bool {
        if frame.id != self.feedback_id {
            return false;
        }
        // As for the plant: an elapsed timeout is a safe stop before any frame is checked.
        if self.feedback_rx.check_timeout(now) {
            self.feedback_timeout();
        }
        let accepted = self.feedback_rx.check(frame, now).is_accepted();
        self.detections.update(self.feedback_rx.stats(), now);
        if !accepted {
            return false;
        }
        if let Ok(Message::SpeedFeedback(f)) = self.codec.decode(frame) {
            self.speed = f.speed;
            self.feedback_echo = Some(f.cmd_echo);
            // How far this clock is ahead of the plant's (the wire's 24-bit time wraps), plus
            // this frame's transport time: the least over the run is the best estimate.
            let d = now - f.plant_time;
            let d = d - PLANT_TIME_PERIOD * (d / PLANT_TIME_PERIOD).round();
            if self.clock_trusted {
                self.clock_offset = Some(self.clock_offset.map_or(d, |o: f64| o.min(d)));
            }
        }
        true
    }

    /// The part of a tick that is not the control law: the feedback timeout checked at `now`,
    /// the E2E detections updated, and the safe-stop event since the last tick, if any. The
    /// bridge to a real controller calls it alone (its law is the device's).
    pub fn supervise(&mut self, now: f64) -> Option<NodeEvent> {
        if check_timeout(&mut self.feedback_rx, &mut self.detections, now) {
            self.feedback_timeout();
        }
        self.pending_event.take()
    }

    /// The command frame for references decided elsewhere (a real controller's), stamped for
    /// the run as [`ControllerNode::tick`]'s are; zero currents once in safe stop.
    pub fn command_frame(&mut self, cmd: CurrentCommand) -> Frame {
        let cmd = if self.state == NodeState::Running {
            cmd
        } else {
            CurrentCommand {
                slip: 0.0,
                i_d: 0.0,
                i_q: 0.0,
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
        frame
    }

    /// Safe stop for a reason outside the feedback (a real controller that tripped, fell
    /// silent or asked beyond the limits), `fault` latched. Returns whether it was running.
    pub fn trip(&mut self, fault: FaultCode) -> bool {
        if self.state != NodeState::Running {
            return false;
        }
        self.state = NodeState::SafeStop;
        self.fault = fault;
        true
    }

    /// What it was configured with.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// How far this controller's clock is ahead of the plant's: the least, over the accepted
    /// feedback so far, of its time at reception minus the frame's `PlantTime` (each such
    /// difference adds the frame's transport time and the wait for the next tick, so the least
    /// comes nearest to the true offset, and an event shifted by it never lands before the
    /// plant time of the frame that caused it). Over the bus, where each node keeps its own
    /// clock, this puts the controller's events on the plant's clock, the run's. In simulation
    /// both share one clock and it is the quantization of `PlantTime` only. Zero before the
    /// first feedback.
    pub fn clock_offset(&self) -> f64 {
        self.clock_offset.unwrap_or(0.0)
    }

    /// Whether the times the next frames are given with are this clock's reading when they
    /// were taken (true by default). A real-time loop that makes up for a late wake-up runs
    /// its missed ticks with their scheduled, older times: frames read then would make the
    /// offset look smaller than it is and shift every event late, so they do not count.
    pub fn trust_clock(&mut self, yes: bool) {
        self.clock_trusted = yes;
    }

    /// One control period at `now`: the command frame to send, and an event when the controller
    /// enters safe stop.
    pub fn tick(&mut self, now: f64) -> (Frame, Option<NodeEvent>) {
        let event = self.supervise(now);
        let cmd = if self.state == NodeState::Running {
            self.ifoc
                .set_c1_hat(self.cfg.c1_hat.value_at(now, &mut self.c1_hat_cursor));
            self.w_ref = self.cfg.speed_ref.value_at(now, &mut self.speed_ref_cursor);
            self.last_error = self.w_ref - self.speed;
            let c = self.ifoc.step(self.speed, self.w_ref);
            CurrentCommand {
                slip: c.u1,
                i_d: c.u2,
                i_q: c.u3,
            }
        } else {
            CurrentCommand {
                slip: 0.0,
                i_d: 0.0,
                i_q: 0.0,
            }
        };
        (self.command_frame(cmd), event)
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

    /// The next E2E detection not yet taken (see [`E2eClass`]).
    pub fn take_detection(&mut self) -> Option<(f64, NodeEvent)> {
        self.detections.take(Node::Controller)
    }

    /// The feedback timeout has elapsed: safe stop (latched), reported by the next tick.
    fn feedback_timeout(&mut self) {
        if self.state == NodeState::Running {
            self.state = NodeState::SafeStop;
            self.fault = FaultCode::FeedbackTimeout;
            self.pending_event = Some(NodeEvent::ControllerSafeStop);
        }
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
    use std::path::Path;

    fn scenario() -> Scenario {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml");
        Scenario::from_file(&p).unwrap()
    }

    #[test]
    fn the_controller_is_given_no_motor_parameter_and_the_plant_no_control_law() {
        let s = scenario();
        let r = resolve(&s);
        let text = serde_json::to_string(&r.controller).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        // Every key of the controller's setup, at any depth.
        fn keys(v: &serde_json::Value, out: &mut Vec<String>) {
            match v {
                serde_json::Value::Object(m) => {
                    for (k, x) in m {
                        out.push(k.clone());
                        keys(x, out);
                    }
                }
                serde_json::Value::Array(a) => a.iter().for_each(|x| keys(x, out)),
                _ => {}
            }
        }
        let mut ks = Vec::new();
        keys(&v, &mut ks);
        for forbidden in [
            "motor",
            "c1",
            "c2",
            "c3",
            "c4",
            "c5",
            "load",
            "initial_command",
        ] {
            assert!(!ks.iter().any(|k| k == forbidden), "{forbidden} in {text}");
        }
        // Its estimate is κ(t) c1, and nothing else carries c1.
        assert_eq!(r.controller.config.c1_hat, s.kappa.scaled(s.motor.c1));
        // The plant's command before the first one arrives is the controller's first command.
        let mut ctl = ControllerNode::new(r.controller.config.clone(), 0.0);
        ctl.tick(0.0);
        let first = ctl.last_command();
        let held = r.plant.config.initial_command;
        assert_eq!(
            (held.u1, held.u2, held.u3),
            (first.slip, first.i_d, first.i_q)
        );
        // Both setups come back from their JSON unchanged.
        let back: Resolved = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
        assert_eq!(
            r.plant.schedule.steps,
            (s.duration * s.rates.plant_hz).round() as u64
        );
        assert_eq!(
            r.controller.schedule.steps,
            (s.duration * s.rates.control_hz).round() as u64
        );
    }

    #[test]
    fn the_controller_measures_how_far_its_clock_is_ahead_of_the_plant_s() {
        let s = scenario();
        let r = resolve(&s);
        let mut plant = PlantNode::new(r.plant.config, 0.0);
        let mut ctl = ControllerNode::new(r.controller.config, 0.0);
        let h = 1.0 / s.rates.plant_hz;
        for _ in 0..20 {
            plant.step(plant.motor().time);
        }
        // The plant is at 2 ms; the controller takes its feedback at 2.7 ms of its own clock.
        let fb = plant.feedback();
        ctl.on_frame(&fb, 20.0 * h + 0.0007);
        assert!(
            (ctl.clock_offset() - 0.0007).abs() < 1e-9,
            "{}",
            ctl.clock_offset()
        );
        // A later frame that took longer (or waited for a tick) does not move it; a quicker one
        // does.
        for _ in 0..10 {
            plant.step(plant.motor().time);
        }
        ctl.on_frame(&plant.feedback(), 30.0 * h + 0.0009);
        assert!((ctl.clock_offset() - 0.0007).abs() < 1e-9);
        for _ in 0..10 {
            plant.step(plant.motor().time);
        }
        ctl.on_frame(&plant.feedback(), 40.0 * h + 0.0005);
        assert!((ctl.clock_offset() - 0.0005).abs() < 1e-9);
        // A frame taken on a catch-up tick (an older time than the clock's) does not count.
        for _ in 0..10 {
            plant.step(plant.motor().time);
        }
        ctl.trust_clock(false);
        ctl.on_frame(&plant.feedback(), 50.0 * h - 0.002);
        ctl.trust_clock(true);
        assert!((ctl.clock_offset() - 0.0005).abs() < 1e-9);
        // Across the wrap of the wire's 24-bit time the offset stays small.
        let d = 1677.7216 + 0.0007;
        assert!((d - PLANT_TIME_PERIOD * (d / PLANT_TIME_PERIOD).round() - 0.0007).abs() < 1e-9);
    }

    #[test]
    fn feedback_echoes_the_counter_of_the_last_accepted_command() {
        let s = scenario();
        let mut plant = PlantNode::new(resolve(&s).plant.config, 0.0);
        let mut ctl = ControllerNode::new(ControllerConfig::from_scenario(&s), 0.0);
        let period = 1.0 / s.rates.control_hz;
        for k in 0..40u32 {
            let t = f64::from(k) * period;
            let (cmd, _) = ctl.tick(t);
            let sent =
                ifoc_protocol::bundled_codec().alive_counter(MessageKind::CurrentCommand, &cmd);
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

    /// A small deterministic source of random frames for a babbler (xorshift64).
    struct Noise(u64);

    impl Noise {
        fn frame(&mut self, id: u32) -> Frame {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            Frame::new(id, self.0.to_le_bytes())
        }
    }

    /// Plant and controller over the in-process bus with a third endpoint, on which
    /// `babble(k, j, port)` sends what it likes at plant step j of control period k; returns
    /// the plant and whether every command the plant applied was one the controller sent.
    fn run_with_babbler(
        periods: u32,
        mut babble: impl FnMut(u32, u32, &mut crate::experiment::bus::inproc::Endpoint),
    ) -> (PlantNode, bool) {
        use crate::experiment::bus::inproc::InProcessBus;
        use crate::experiment::bus::Transport;
        let s = scenario();
        let (pcfg, ccfg) = (
            resolve(&s).plant.config,
            ControllerConfig::from_scenario(&s),
        );
        let steps = (s.rates.plant_hz / s.rates.control_hz).round() as u32;
        let (h, period) = (pcfg.step, ccfg.period);
        let mut plant = PlantNode::new(pcfg, 0.0);
        let mut ctl = ControllerNode::new(ccfg, 0.0);
        let bus = InProcessBus::new(&[], 0, None);
        let (mut plant_port, mut ctl_port, mut babbler) =
            (bus.endpoint(), bus.endpoint(), bus.endpoint());
        let mut sent: Vec<CurrentCommand> = Vec::new();
        let mut only_sent = true;
        for k in 0..periods {
            for j in 0..steps {
                let t = f64::from(k) * period + f64::from(j) * h;
                bus.set_time(t);
                if j == 0 {
                    plant_port.send(&plant.feedback()).unwrap();
                    while let Some(ev) = ctl_port.poll() {
                        ctl.on_event(&ev, t);
                    }
                    let (cmd, _) = ctl.tick(t);
                    if let Ok(Message::CurrentCommand(c)) = codec().decode(&cmd) {
                        sent.push(c);
                    }
                    ctl_port.send(&cmd).unwrap();
                }
                babble(k, j, &mut babbler);
                while let Some(ev) = plant_port.poll() {
                    let before = plant.guard_stats().applied;
                    plant.on_event(&ev, t);
                    if plant.guard_stats().applied > before {
                        // What was applied is one of the commands the controller sent.
                        let u = *plant.applied();
                        only_sent &= sent
                            .iter()
                            .any(|c| c.slip == u.u1 && c.i_d == u.u2 && c.i_q == u.u3);
                    }
                }
                plant.step(t);
            }
        }
        (plant, only_sent)
    }

    #[test]
    fn without_a_babbler_every_command_but_the_first_is_applied() {
        let (plant, only_sent) = run_with_babbler(500, |_, _, _| {});
        let g = *plant.guard_stats();
        assert!(only_sent);
        assert_eq!(g.applied, 499, "{g:?}");
        assert_eq!(
            g.held, 1,
            "the first command only confirms the sequence: {g:?}"
        );
        assert_eq!(g.babbling_at, None);
        assert_eq!(plant.status(), (NodeState::Running, FaultCode::None));
        assert!(g.peak_rate_level <= 0.0 + 1e-9, "{g:?}");
    }

    #[test]
    fn a_flood_of_random_frames_on_the_command_id_is_detected_at_once_and_nothing_forged_is_applied(
    ) {
        let command_id = codec().id(MessageKind::CurrentCommand);
        // 200 random frames per control period from period 100 on: 20 per plant step.
        let mut noise = Noise(0x1234_5678_9ABC_DEF1);
        let (plant, only_sent) = run_with_babbler(400, |k, j, port| {
            if k >= 100 && j < 5 {
                for _ in 0..40 {
                    crate::experiment::bus::Transport::send(port, &noise.frame(command_id))
                        .unwrap();
                }
            }
        });
        let g = *plant.guard_stats();
        assert!(only_sent, "a forged command was applied: {g:?}");
        let t = g.babbling_at.expect("babbling detected");
        // Within the first control period of the flood (t = 0.1 s).
        assert!((0.1..0.101).contains(&t), "detected at {t}");
        assert_eq!(plant.status(), (NodeState::SafeStop, FaultCode::E2eError));
        assert_eq!(*plant.applied(), MotorInputs::ZERO);
        // Periods 1..=100 (the command of period 100 came just before the flood), nothing after.
        assert_eq!(g.applied, 100, "{g:?}");
    }

    #[test]
    fn a_replay_of_valid_frames_at_twice_the_rate_is_detected_within_the_documented_bound() {
        // A second sender of this run's own identity, one extra valid frame per period: m = 1,
        // detected within floor(RATE_BURST / 1) + 1 = 101 periods of its first frame.
        let s = scenario();
        let mut twin = ControllerNode::new(ControllerConfig::from_scenario(&s), 0.0);
        let (plant, only_sent) = run_with_babbler(300, |k, j, port| {
            // In the middle of each period, from period 100 on.
            if k >= 100 && j == 5 {
                let t = f64::from(k) * 1e-3 + 5e-4;
                crate::experiment::bus::Transport::send(port, &twin.tick(t).0).unwrap();
            }
        });
        let g = *plant.guard_stats();
        let t = g.babbling_at.expect("babbling detected");
        let periods = (t - 0.1) / 1e-3;
        assert!(
            periods <= RATE_BURST + 1.0,
            "detected after {periods} periods"
        );
        assert!(
            periods >= RATE_BURST - 1.0,
            "detected after {periods} periods"
        );
        assert_eq!(plant.status(), (NodeState::SafeStop, FaultCode::E2eError));
        // The twin's commands are valid frames of the run, so "only sent" does not apply; what
        // the guard must do is stop applying the interleaved stream: no two frames of it are
        // T/2 apart with consecutive counters from one sender.
        let _ = only_sent;
        assert!(g.held > 1, "{g:?}");
    }

    #[test]
    fn commands_of_another_run_are_rejected_as_wrong_run_and_never_applied() {
        let s = scenario();
        let mut pcfg = resolve(&s).plant.config;
        let mut ccfg = ControllerConfig::from_scenario(&s);
        pcfg.run = 0xA;
        ccfg.run = 0xB;
        let period = ccfg.period;
        let mut plant = PlantNode::new(pcfg, 0.0);
        let mut ctl = ControllerNode::new(ccfg, 0.0);
        let mut events = Vec::new();
        for k in 0..100u32 {
            let t = f64::from(k) * period;
            plant.on_frame(&ctl.tick(t).0, t);
            events.extend(plant.step(t));
        }
        let rx = *plant.rx_stats();
        assert_eq!(rx.accepted(), 0, "{rx:?}");
        assert_eq!(rx.wrong_crc, 1, "the first foreign frame: {rx:?}");
        assert_eq!(rx.wrong_run, 99, "{rx:?}");
        assert_eq!(plant.guard_stats().applied, 0);
        // One rejected frame per period is no babbling: the plant goes safe by its timeout.
        assert_eq!(events, vec![NodeEvent::PlantSafeState]);
        assert_eq!(plant.status().1, FaultCode::CommandTimeout);
    }

    #[test]
    fn the_run_identity_comes_from_the_seed_so_the_simulation_stays_deterministic() {
        let mut s = scenario();
        s.duration = 0.5;
        let a = resolve(&s).plant.config.run;
        assert_eq!(
            a,
            ControllerConfig::from_scenario(&s).run,
            "both nodes share it"
        );
        assert_eq!(a, run_identity_of_seed(s.seed));
        assert_ne!(a, 0);
        assert_ne!(run_identity_of_seed(1), run_identity_of_seed(2));
        let trace = |s: &Scenario| {
            let mut rows = Vec::new();
            let out = crate::experiment::sim::simulate(
                s,
                &crate::experiment::sim::SimOptions { decimation: 1 },
                |r| rows.push(*r),
            );
            (rows, out.plant_rx, out.controller_rx)
        };
        let (r1, p1, c1) = trace(&s);
        let (r2, p2, c2) = trace(&s);
        assert_eq!(r1, r2);
        assert_eq!((p1, c1), (p2, c2));
        assert!(p1[0] >= 500 && p1[1..].iter().all(|&n| n == 0), "{p1:?}");
        s.seed = 2;
        let (r3, ..) = trace(&s);
        assert_eq!(r1, r3, "the identity changes the frames, not the physics");
    }

    #[test]
    fn random_frames_that_pass_the_crc_are_not_applied_before_a_slow_flood_is_detected() {
        // Three random frames per period (m = 3, detected within ceil(7 / 2) + 1 = 5 periods),
        // over 300 seeds: some of them pass the 8-bit CRC of the run, none is applied.
        let command_id = codec().id(MessageKind::CurrentCommand);
        let run = resolve(&scenario()).plant.config.run;
        let mut crc_passed = 0;
        for seed in 1..=300u64 {
            let mut noise = Noise(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
            let (plant, only_sent) = run_with_babbler(40, |k, j, port| {
                if k >= 20 && matches!(j, 2 | 6 | 8) {
                    let f = noise.frame(command_id);
                    crc_passed += u32::from(ifoc_protocol::crc_matches(&f, run));
                    crate::experiment::bus::Transport::send(port, &f).unwrap();
                }
            });
            let g = *plant.guard_stats();
            assert!(
                only_sent,
                "seed {seed}: a forged command was applied: {g:?}"
            );
            let t = g.babbling_at.expect("babbling detected");
            let bound = ((FAILURE_BURST + 1.0) / 2.0).ceil() + 1.0;
            assert!((t - 0.02) / 1e-3 <= bound, "seed {seed}: detected at {t}");
            assert_eq!(*plant.applied(), MotorInputs::ZERO);
        }
        assert!(
            crc_passed >= 3,
            "only {crc_passed} random frames passed the CRC"
        );
    }
}
