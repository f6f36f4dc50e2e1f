//! The physical messages: what the nodes mean, in SI units, before any fixed-point scaling.
//!
//! The controller sends the IFOC current command (slip frequency `u1`, d-axis current `u2`,
//! q-axis current `u3`) and the plant answers with the rotor speed `w` and the simulated time of
//! that sample. Both nodes report their state and error counters to the rig, and the rig tells
//! both when to prepare, start and stop a run. Every field here is what the node works with; the
//! [`Codec`](crate::Codec) turns it into bits and back.
//!
//! The enumerations ([`NodeState`], [`FaultCode`], [`RigCommand`]) carry no numbers of their own:
//! each variant is tied by name to an entry of the signal's `VAL_` table in the DBC, and the codec
//! reads the raw value from there when it is built.

/// Which of the five messages a frame carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MessageKind {
    /// `CurrentCommand`, controller → plant, 1 kHz.
    CurrentCommand,
    /// `SpeedFeedback`, plant → controller, 1 kHz.
    SpeedFeedback,
    /// `ControllerStatus`, controller → rig, 10 Hz.
    ControllerStatus,
    /// `PlantStatus`, plant → rig, 10 Hz.
    PlantStatus,
    /// `RigControl`, rig → controller and plant, 10 Hz.
    RigControl,
}

impl MessageKind {
    /// Every message, in identifier order.
    pub const ALL: [MessageKind; 5] = [
        MessageKind::CurrentCommand,
        MessageKind::SpeedFeedback,
        MessageKind::ControllerStatus,
        MessageKind::PlantStatus,
        MessageKind::RigControl,
    ];

    /// The message's name in the DBC (`BO_ … CurrentCommand: …`).
    pub const fn name(self) -> &'static str {
        match self {
            MessageKind::CurrentCommand => "CurrentCommand",
            MessageKind::SpeedFeedback => "SpeedFeedback",
            MessageKind::ControllerStatus => "ControllerStatus",
            MessageKind::PlantStatus => "PlantStatus",
            MessageKind::RigControl => "RigControl",
        }
    }

    /// Position in [`MessageKind::ALL`].
    pub(crate) const fn index(self) -> usize {
        self as usize
    }
}

/// The IFOC current command, equations (4)–(6): what the current-controlled inverter must impose.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CurrentCommand {
    /// Slip frequency `u1` (rad/s).
    pub slip: f64,
    /// Direct-axis stator current `u2`, the flux current (A): the DBC's signal `Id`.
    pub i_d: f64,
    /// Quadrature-axis stator current `u3`, the torque current (A): the DBC's signal `Iq`.
    pub i_q: f64,
}

/// The plant's speed sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpeedFeedback {
    /// Rotor speed `w` (rad/s).
    pub speed: f64,
    /// Simulated time of the sample (s). On the wire it is a 24-bit count of 0.1 ms that wraps
    /// every 1677.7216 s, so a decoded value lies in [0, 1677.7216) and a receiver that needs a
    /// continuous clock unwraps it (add the period whenever the value steps backwards).
    pub plant_time: f64,
    /// Alive counter (0–15) of the last `CurrentCommand` the plant accepted, 0 before the first.
    /// It ties each feedback frame to the command it answers, so a receiver can measure the
    /// command-to-feedback round trip.
    pub cmd_echo: u8,
}

/// Which node a status message comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Node {
    /// The IFOC controller process (`ControllerStatus`).
    Controller,
    /// The plant emulator process (`PlantStatus`).
    Plant,
}

impl Node {
    /// The status message this node sends.
    pub const fn status_kind(self) -> MessageKind {
        match self {
            Node::Controller => MessageKind::ControllerStatus,
            Node::Plant => MessageKind::PlantStatus,
        }
    }
}

/// A node's state machine.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum NodeState {
    /// Starting up; not yet configured for a run.
    #[default]
    Init,
    /// Configured and waiting for the start command.
    Ready,
    /// Running the loop.
    Running,
    /// Stopped by a fault; see [`FaultCode`].
    Fault,
    /// Stopped in a safe state (zero current command, plant frozen).
    SafeStop,
}

/// The first fault that stopped a node.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum FaultCode {
    /// No fault.
    #[default]
    None,
    /// The plant received no valid current command within its timeout.
    CommandTimeout,
    /// The controller received no valid speed feedback within its timeout.
    FeedbackTimeout,
    /// End-to-end protection failed beyond what the node tolerates.
    E2eError,
    /// A step missed its real-time deadline beyond what the node tolerates.
    DeadlineOverrun,
    /// The rig stopped the run.
    StoppedByRig,
    /// A real device playing the node tripped, went silent or was asked beyond its profile's
    /// limits; the bridge to it put it in its safe state (`rig bridge`).
    DeviceTrip,
}

/// State and error counters of one node; sent as `ControllerStatus` or `PlantStatus`.
///
/// The counters are saturating 8-bit counts since the run started (see [`saturating_u8`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct NodeStatus {
    /// State machine.
    pub state: NodeState,
    /// First fault, or [`FaultCode::None`].
    pub fault: FaultCode,
    /// Frames received with a wrong CRC.
    pub crc_errors: u8,
    /// Frames missed, from alive-counter jumps.
    pub lost_frames: u8,
    /// Receive timeouts.
    pub timeouts: u8,
    /// Steps that missed their deadline.
    pub overruns: u8,
}

/// What the rig asks the nodes to do.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum RigCommand {
    /// Nothing; keep the current state.
    #[default]
    None,
    /// Configure for run `run_id` and go to ready.
    Prepare,
    /// Start the run.
    Start,
    /// Stop the run and go to safe stop.
    Stop,
}

/// Run control from the rig.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigControl {
    /// The command.
    pub command: RigCommand,
    /// Identifier of the run the command belongs to.
    pub run_id: u16,
    /// Simulated seconds per wall-clock second (dimensionless); 1.0 is real time.
    pub time_scale: f64,
}

/// Any of the messages, as decoded from a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    /// A current command.
    CurrentCommand(CurrentCommand),
    /// A speed sample.
    SpeedFeedback(SpeedFeedback),
    /// A node's status.
    Status {
        /// Which node sent it.
        node: Node,
        /// What it reported.
        status: NodeStatus,
    },
    /// Run control.
    RigControl(RigControl),
}

impl Message {
    /// The message this value is sent as.
    pub const fn kind(&self) -> MessageKind {
        match self {
            Message::CurrentCommand(_) => MessageKind::CurrentCommand,
            Message::SpeedFeedback(_) => MessageKind::SpeedFeedback,
            Message::Status { node, .. } => node.status_kind(),
            Message::RigControl(_) => MessageKind::RigControl,
        }
    }
}

/// A count clamped to the 0..=255 of an 8-bit status counter.
pub fn saturating_u8(count: u64) -> u8 {
    u8::try_from(count).unwrap_or(u8::MAX)
}

/// An enumeration whose variants are tied by name to the entries of a DBC `VAL_` table.
pub(crate) trait ValueTable: Copy + 'static {
    /// Every variant with its `VAL_` description, in declaration order.
    const VARIANTS: &'static [(Self, &'static str)];

    /// Position of the variant in [`ValueTable::VARIANTS`].
    fn index(self) -> usize;
}

impl ValueTable for NodeState {
    const VARIANTS: &'static [(Self, &'static str)] = &[
        (NodeState::Init, "init"),
        (NodeState::Ready, "ready"),
        (NodeState::Running, "running"),
        (NodeState::Fault, "fault"),
        (NodeState::SafeStop, "safe_stop"),
    ];

    fn index(self) -> usize {
        self as usize
    }
}

impl ValueTable for FaultCode {
    const VARIANTS: &'static [(Self, &'static str)] = &[
        (FaultCode::None, "none"),
        (FaultCode::CommandTimeout, "command_timeout"),
        (FaultCode::FeedbackTimeout, "feedback_timeout"),
        (FaultCode::E2eError, "e2e_error"),
        (FaultCode::DeadlineOverrun, "deadline_overrun"),
        (FaultCode::StoppedByRig, "stopped_by_rig"),
        (FaultCode::DeviceTrip, "device_trip"),
    ];

    fn index(self) -> usize {
        self as usize
    }
}

/// The inverse of `state as u8` (the form telemetry samples carry a state in).
impl TryFrom<u8> for NodeState {
    type Error = u8;

    fn try_from(v: u8) -> Result<Self, u8> {
        Self::VARIANTS.get(usize::from(v)).map(|&(s, _)| s).ok_or(v)
    }
}

/// The inverse of `fault as u8` (the form telemetry samples carry a fault in).
impl TryFrom<u8> for FaultCode {
    type Error = u8;

    fn try_from(v: u8) -> Result<Self, u8> {
        Self::VARIANTS.get(usize::from(v)).map(|&(f, _)| f).ok_or(v)
    }
}

impl ValueTable for RigCommand {
    const VARIANTS: &'static [(Self, &'static str)] = &[
        (RigCommand::None, "none"),
        (RigCommand::Prepare, "prepare"),
        (RigCommand::Start, "start"),
        (RigCommand::Stop, "stop"),
    ];

    fn index(self) -> usize {
        self as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn indices_follow_declaration_order<T: ValueTable + PartialEq + std::fmt::Debug>() {
        for (i, (variant, _)) in T::VARIANTS.iter().enumerate() {
            assert_eq!(variant.index(), i, "{variant:?}");
        }
    }

    #[test]
    fn value_table_indices_follow_declaration_order() {
        indices_follow_declaration_order::<NodeState>();
        indices_follow_declaration_order::<FaultCode>();
        indices_follow_declaration_order::<RigCommand>();
    }

    #[test]
    fn message_kind_of_each_message() {
        let status = NodeStatus::default();
        assert_eq!(
            Message::Status {
                node: Node::Plant,
                status
            }
            .kind(),
            MessageKind::PlantStatus
        );
        assert_eq!(
            Message::Status {
                node: Node::Controller,
                status
            }
            .kind(),
            MessageKind::ControllerStatus
        );
        for (i, kind) in MessageKind::ALL.iter().enumerate() {
            assert_eq!(kind.index(), i);
        }
    }

    #[test]
    fn saturating_u8_clamps() {
        assert_eq!(saturating_u8(0), 0);
        assert_eq!(saturating_u8(255), 255);
        assert_eq!(saturating_u8(256), 255);
        assert_eq!(saturating_u8(u64::MAX), 255);
    }
}
