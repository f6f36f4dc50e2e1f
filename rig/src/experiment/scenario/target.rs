//! What a fault acts on (a message, a signal, a process) and the E2E classes a `detected`
//! expectation waits for: names shared by the fault model and the nodes.

use super::*;

/// What a fault's `target` names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Whole frames of one or two messages.
    Messages([Option<MessageKind>; 2]),
    /// One signal of a message.
    Signal(MessageKind, &'static SignalLayout),
}

impl Target {
    /// Whether frames with `id` are targeted.
    pub(crate) fn hits(&self, codec: &Codec, id: u32) -> bool {
        match self {
            Target::Messages(ks) => ks.iter().flatten().any(|&k| codec.id(k) == id),
            Target::Signal(k, _) => codec.id(*k) == id,
        }
    }

    /// The message of a one-message target.
    pub fn message(&self) -> Option<MessageKind> {
        match *self {
            Target::Messages([Some(k), None]) => Some(k),
            Target::Signal(k, _) => Some(k),
            _ => None,
        }
    }
}

/// A fault's `target`, resolved: a process (`kill_process`) or a message or signal on the bus.
/// It is written back as the name it was read from.
#[derive(Debug, Clone, PartialEq)]
pub enum FaultTarget {
    /// A node's process ("plant" or "controller").
    Process(NodeName),
    /// A message or signal, with the name that gave it (a message has several: `command` and
    /// `CurrentCommand`; a signal too: `Speed` and `SpeedFeedback.Speed`).
    Bus(Target, String),
}

impl FaultTarget {
    /// Resolves `name`: "plant" and "controller" are processes, anything else goes through
    /// [`parse_target`] (and its error says what is wrong).
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "plant" => Ok(FaultTarget::Process(NodeName::Plant)),
            "controller" => Ok(FaultTarget::Process(NodeName::Controller)),
            _ => parse_target(name).map(|t| FaultTarget::Bus(t, name.to_string())),
        }
    }

    /// The name it was given.
    pub fn name(&self) -> &str {
        match self {
            FaultTarget::Process(n) => n.name(),
            FaultTarget::Bus(_, name) => name,
        }
    }

    /// The process it names, if it names one.
    pub fn process(&self) -> Option<NodeName> {
        match *self {
            FaultTarget::Process(n) => Some(n),
            FaultTarget::Bus(..) => None,
        }
    }

    /// The message or signal it names, if it names one.
    pub fn bus(&self) -> Option<Target> {
        match *self {
            FaultTarget::Process(_) => None,
            FaultTarget::Bus(t, _) => Some(t),
        }
    }
}

impl fmt::Display for FaultTarget {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl schemars::JsonSchema for FaultTarget {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "FaultTarget".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "description": "A process (\"plant\", \"controller\") or a message or signal by its DBC name."
        })
    }
}

impl Serialize for FaultTarget {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for FaultTarget {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        FaultTarget::parse(&name).map_err(de::Error::custom)
    }
}

/// The messages a fault may target: every message of the DBC but the rig's `RigControl`.
const TARGETS: [MessageKind; 4] = [
    MessageKind::CurrentCommand,
    MessageKind::SpeedFeedback,
    MessageKind::ControllerStatus,
    MessageKind::PlantStatus,
];

/// Resolves a fault's `target` by DBC message or signal name (see the module documentation).
pub fn parse_target(name: &str) -> Result<Target, String> {
    let codec = ifoc_protocol::bundled_codec();
    let one = |k| Target::Messages([Some(k), None]);
    match name {
        "command" => return Ok(one(MessageKind::CurrentCommand)),
        "feedback" => return Ok(one(MessageKind::SpeedFeedback)),
        "status" => {
            return Ok(Target::Messages([
                Some(MessageKind::ControllerStatus),
                Some(MessageKind::PlantStatus),
            ]))
        }
        _ => {}
    }
    if name == MessageKind::RigControl.name() {
        return Err(
            "RigControl is the rig's own message (it starts and stops the run) and no fault target"
                .into(),
        );
    }
    if let Some(k) = TARGETS.iter().find(|k| k.name() == name) {
        return Ok(one(*k));
    }
    let signal_of = |k: MessageKind, s: &str| -> Option<&'static SignalLayout> {
        codec.layout(k).signals().iter().find(|g| g.name() == s)
    };
    if let Some((m, s)) = name.split_once('.') {
        let Some(&k) = TARGETS.iter().find(|k| k.name() == m) else {
            return Err(format!(
                "unknown message {m:?} in target {name:?}; the messages are {}",
                names()
            ));
        };
        return signal_of(k, s)
            .map(|g| Target::Signal(k, g))
            .ok_or_else(|| {
                format!(
                    "message {m} has no signal {s:?}; its signals are {}",
                    codec
                        .layout(k)
                        .signals()
                        .iter()
                        .map(|g| g.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            });
    }
    let found: Vec<(MessageKind, &'static SignalLayout)> = TARGETS
        .iter()
        .filter_map(|&k| signal_of(k, name).map(|g| (k, g)))
        .collect();
    match found.as_slice() {
        [(k, g)] => Ok(Target::Signal(*k, g)),
        [] => Err(format!(
            "unknown target {name:?}: name a message ({}, or command, feedback, status) or a signal (Message.Signal, as in protocol/ifoc.dbc)",
            names()
        )),
        many => Err(format!(
            "signal {name:?} is in {}: say which, as Message.{name}",
            many.iter()
                .map(|(k, _)| k.name())
                .collect::<Vec<_>>()
                .join(" and ")
        )),
    }
}

fn names() -> String {
    TARGETS
        .iter()
        .map(|k| k.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The classes a node's E2E receiver counts, as a `detected` expectation names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum E2eClass {
    /// A frame whose CRC (over the run identity too) does not match.
    WrongCrc,
    /// A frame that repeats the previous alive counter.
    RepeatedCounter,
    /// An accepted frame after a gap in the alive counter.
    LostFrames,
    /// A frame of the wrong length.
    WrongLength,
    /// No valid frame within the receive timeout.
    Timeout,
    /// A frame of another run (its CRC matches another run identity's).
    WrongRun,
    /// An error frame on the bus (counted by every receiver that gets it).
    ErrorFrame,
}

impl E2eClass {
    /// All of them, in the order of the nodes' event names (`nodes::DETECTED`).
    pub const ALL: [E2eClass; 7] = [
        E2eClass::WrongCrc,
        E2eClass::RepeatedCounter,
        E2eClass::LostFrames,
        E2eClass::WrongLength,
        E2eClass::Timeout,
        E2eClass::WrongRun,
        E2eClass::ErrorFrame,
    ];

    /// How many of this class `s` counts.
    pub fn count(self, s: &RxStats) -> u64 {
        match self {
            E2eClass::WrongCrc => s.wrong_crc,
            E2eClass::RepeatedCounter => s.repeated_counter,
            E2eClass::LostFrames => s.lost,
            E2eClass::WrongLength => s.wrong_length,
            E2eClass::Timeout => s.timeouts,
            E2eClass::WrongRun => s.wrong_run,
            E2eClass::ErrorFrame => s.error_frames,
        }
    }
}
