//! Device profiles: how a real device on the bus carries the rig's quantities, read from TOML
//! and checked against the device's own DBC.
//!
//! ```toml
//! name = "example_inverter"
//! dbc = "example_inverter.dbc"   # relative to the profile
//! device = "plant"               # what the device plays: plant (an inverter and motor) or controller
//!
//! [quantities]                   # each rig quantity: its message, signal and unit
//! slip = { message = "INV_Cmd", signal = "INV_SlipFreq", unit = "rad/s" }
//! i_d = { message = "INV_Cmd", signal = "INV_IdRef", unit = "A" }
//! i_q = { message = "INV_Cmd", signal = "INV_IqRef", unit = "A" }
//! speed = { message = "INV_Status", signal = "INV_SpeedRpm", unit = "rpm" }
//!
//! [[message]]                    # every message the rig sends or expects
//! name = "INV_Cmd"
//! direction = "to_device"
//! period = 0.001                 # s: the rate the device needs it at
//! counter = "INV_CmdCounter"     # optional: +1 per frame, modulo its bits
//! checksum = { signal = "INV_CmdChecksum", kind = "crc8_j1850" }   # optional
//!
//! [[message]]
//! name = "INV_Status"
//! direction = "from_device"
//! period = 0.001
//! timeout = 0.02                 # s: nothing valid for this long is a trip
//!
//! [enable]                       # how the device is switched on and off
//! command = { message = "INV_Cmd", signal = "INV_EnableCmd" }
//! on = "Enable"                  # value-table labels (or numbers)
//! off = "Disable"
//! sequence = [{ set = "Reset", hold = 0.01 }, { set = "Enable" }]
//! status = { message = "INV_Status", signal = "INV_State" }   # optional
//! running = ["Running"]
//! tripped = ["Tripped"]
//!
//! [limits]                       # enforced on every frame before it is sent
//! i_d = 10.0                     # A, |i_d| at most
//! i_q = 40.0                     # A
//! slip = 300.0                   # rad/s
//! speed = 400.0                  # rad/s: feedback beyond it trips
//! i_q_rate = 20000.0             # A/s: the largest change of i_q between two commands
//! ```
//!
//! Every name is resolved against the DBC when the profile is read: a message or signal the
//! DBC lacks, a unit that is not the DBC's, a label its value table lacks, a counter or
//! checksum that cannot be one, a limit the signal's scaling cannot carry, each refused with
//! the profile's file and the key it is about. Nothing else of the rig needs the DBC's names.

use ifoc_protocol::dbc::{
    ChecksumAlgorithm, DbcDatabase, DbcMessage, DbcSignal, Presence, SignalKind,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A profile that cannot be used, with where and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {what}: {message}", file.display())]
pub struct ProfileError {
    /// The profile file.
    pub file: PathBuf,
    /// The key or entry it is about (`quantities.speed`, `message INV_Cmd`, …).
    pub what: String,
    /// What is wrong.
    pub message: String,
}

/// What the device plays in the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DeviceRole {
    /// A current-fed inverter and its motor: it takes the rig's current commands and answers
    /// with the speed. The rig runs its controller against it (`--external plant`).
    Plant,
    /// A controller under test: it sends current commands and reads the speed. The rig runs
    /// its plant emulator against it (`--external controller`).
    Controller,
}

/// Which way a message goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// The rig sends it to the device.
    ToDevice,
    /// The device sends it to the rig.
    FromDevice,
}

/// A checksum algorithm over a frame's bytes other than the checksum's own byte, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ChecksumKind {
    /// CRC-8 SAE J1850 (0x1D, init 0xFF, final XOR 0xFF) over `data_id` then the other bytes.
    Crc8J1850,
    /// The low byte of the sum of `data_id` and the other bytes.
    Sum8,
    /// The XOR of `data_id` and the other bytes.
    Xor8,
}

impl ChecksumKind {
    /// The protocol's algorithm of that name.
    pub fn algorithm(self) -> ChecksumAlgorithm {
        match self {
            ChecksumKind::Crc8J1850 => ChecksumAlgorithm::Crc8J1850,
            ChecksumKind::Sum8 => ChecksumAlgorithm::Sum8,
            ChecksumKind::Xor8 => ChecksumAlgorithm::Xor8,
        }
    }

    /// The checksum of `frame` (its `len` bytes), leaving out the byte at `skip`.
    pub fn compute(self, data_id: &[u8], frame: &[u8], skip: usize) -> u8 {
        self.algorithm().compute(data_id, frame, skip)
    }
}

/// A signal of a message, as a profile names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SignalRef {
    /// The message's name in the DBC.
    pub message: String,
    /// The signal's name in the DBC.
    pub signal: String,
}

/// A rig quantity in a device signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct QuantityRaw {
    /// The message's name in the DBC.
    pub message: String,
    /// The signal's name in the DBC.
    pub signal: String,
    /// The device signal's unit (one [`unit_factor`] knows); the DBC's unit, if it states one.
    pub unit: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct QuantitiesRaw {
    slip: QuantityRaw,
    i_d: QuantityRaw,
    i_q: QuantityRaw,
    speed: QuantityRaw,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct ChecksumRaw {
    signal: String,
    kind: ChecksumKind,
    #[serde(default)]
    data_id: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct MessageRaw {
    name: String,
    direction: Direction,
    period: f64,
    #[serde(default)]
    timeout: Option<f64>,
    #[serde(default)]
    counter: Option<String>,
    #[serde(default)]
    checksum: Option<ChecksumRaw>,
}

/// A value of an enable or status signal: a value-table label or a raw number.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum Level {
    /// A label of the signal's value table.
    Label(String),
    /// A raw number.
    Raw(i64),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct StepRaw {
    set: Level,
    #[serde(default)]
    hold: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct EnableRaw {
    command: SignalRef,
    on: Level,
    off: Level,
    #[serde(default)]
    sequence: Vec<StepRaw>,
    #[serde(default)]
    status: Option<SignalRef>,
    #[serde(default)]
    running: Vec<Level>,
    #[serde(default)]
    tripped: Vec<Level>,
}

/// `[limits]`: hard limits on what the rig sends, and on the speed it accepts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// |i_d| at most (A).
    pub i_d: f64,
    /// |i_q| at most (A).
    pub i_q: f64,
    /// |slip| at most (rad/s).
    pub slip: f64,
    /// |speed| at most (rad/s): a feedback beyond it trips.
    pub speed: f64,
    /// The largest change of i_q from one command to the next, per second (A/s).
    pub i_q_rate: f64,
    /// The same for i_d (A/s); none: unbounded.
    #[serde(default)]
    pub i_d_rate: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct ProfileRaw {
    name: String,
    #[serde(default)]
    description: String,
    dbc: PathBuf,
    device: DeviceRole,
    quantities: QuantitiesRaw,
    message: Vec<MessageRaw>,
    enable: EnableRaw,
    limits: Limits,
}

/// A resolved signal: its message's position and its own in the DBC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SignalAt {
    /// Position of the message in [`DbcDatabase::messages`].
    pub message: usize,
    /// Position of the signal in its message's signals.
    pub signal: usize,
}

/// A rig quantity, resolved: where it is and how device units convert to the rig's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantity {
    /// The signal.
    pub at: SignalAt,
    /// rig value = device value × `to_rig`.
    pub to_rig: f64,
}

/// A checksum, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct Checksum {
    /// Its signal.
    pub signal: usize,
    /// The byte it sits in.
    pub byte: usize,
    /// The algorithm.
    pub kind: ChecksumKind,
    /// The bytes the algorithm runs over first (never sent).
    pub data_id: Vec<u8>,
}

/// One message of the profile, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceMessage {
    /// Its position in the DBC's messages.
    pub message: usize,
    /// Which way it goes.
    pub direction: Direction,
    /// Its period (s).
    pub period: f64,
    /// Its receive timeout (s), for a message from the device.
    pub timeout: Option<f64>,
    /// Its alive counter's signal.
    pub counter: Option<usize>,
    /// Its checksum.
    pub checksum: Option<Checksum>,
}

/// A step of the enable sequence: the enable signal's raw value, held so long.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The raw value.
    pub raw: i64,
    /// How long it is held (s) before the next step; the last step is held on.
    pub hold: f64,
}

/// How the device is switched on and off, resolved to raw values.
#[derive(Debug, Clone, PartialEq)]
pub struct Enable {
    /// The enable signal: in the message of the commands (to a plant device; from a controller
    /// device, its request to run).
    pub command: SignalAt,
    /// Its raw value for "on".
    pub on: i64,
    /// Its raw value for "off".
    pub off: i64,
    /// The enable sequence; `[on]` held when the profile gives none.
    pub sequence: Vec<Step>,
    /// The device's state signal, with its raw values for running and tripped.
    pub status: Option<(SignalAt, Vec<i64>, Vec<i64>)>,
}

/// A device profile, read and resolved against its DBC.
#[derive(Debug, Clone)]
pub struct DeviceProfile {
    /// The profile's name.
    pub name: String,
    /// What it is.
    pub description: String,
    /// The profile file.
    pub file: PathBuf,
    /// The DBC file.
    pub dbc_file: PathBuf,
    /// The device's message set.
    pub dbc: DbcDatabase,
    /// What the device plays.
    pub role: DeviceRole,
    /// Slip frequency (rad/s in the rig).
    pub slip: Quantity,
    /// Flux current (A).
    pub i_d: Quantity,
    /// Torque current (A).
    pub i_q: Quantity,
    /// Speed (rad/s).
    pub speed: Quantity,
    /// The messages the rig sends or expects.
    pub messages: Vec<DeviceMessage>,
    /// Switching on and off.
    pub enable: Enable,
    /// Hard limits.
    pub limits: Limits,
}

/// How many of the rig's units one of `unit` is (rad/s for speeds and frequencies, A for
/// currents): the units device files use.
pub fn unit_factor(unit: &str, of: &str) -> Option<f64> {
    use std::f64::consts::PI;
    match (of, unit) {
        ("rad/s", "rad/s") => Some(1.0),
        ("rad/s", "rpm" | "1/min" | "min-1") => Some(2.0 * PI / 60.0),
        ("rad/s", "Hz" | "rev/s" | "rps") => Some(2.0 * PI),
        ("rad/s", "deg/s") => Some(PI / 180.0),
        ("A", "A") => Some(1.0),
        ("A", "mA") => Some(1e-3),
        ("A", "kA") => Some(1e3),
        _ => None,
    }
}

impl DeviceProfile {
    /// Reads a profile and its DBC.
    pub fn from_file(path: &Path) -> Result<DeviceProfile, ProfileError> {
        let err = |what: &str, message: String| ProfileError {
            file: path.to_path_buf(),
            what: what.into(),
            message,
        };
        let text = std::fs::read_to_string(path)
            .map_err(|e| err("the file", format!("cannot read: {e}")))?;
        let raw: ProfileRaw = toml::from_str(&text).map_err(|e| {
            let at = e
                .span()
                .map(|s| {
                    let before = &text[..s.start.min(text.len())];
                    format!(
                        "line {}, column {}",
                        before.matches('\n').count() + 1,
                        before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1
                    )
                })
                .unwrap_or_else(|| "the file".into());
            err(&at, e.message().to_string())
        })?;
        let dbc_file = path.parent().unwrap_or(Path::new(".")).join(&raw.dbc);
        let dbc_text = std::fs::read_to_string(&dbc_file)
            .map_err(|e| err("dbc", format!("cannot read {}: {e}", dbc_file.display())))?;
        let dbc = DbcDatabase::from_dbc(&dbc_text)
            .map_err(|e| err("dbc", format!("{}: {e}", dbc_file.display())))?;
        resolve(raw, dbc, path.to_path_buf(), dbc_file)
    }

    /// The DBC message of a profile message.
    pub fn dbc_message(&self, m: &DeviceMessage) -> &DbcMessage {
        &self.dbc.messages[m.message]
    }

    /// The DBC signal at `at`.
    pub fn signal(&self, at: SignalAt) -> &DbcSignal {
        &self.dbc.messages[at.message].signals[at.signal]
    }
    /// The shortest receive timeout of the device's messages (s); infinite when none has one.
    pub fn shortest_timeout(&self) -> f64 {
        self.messages
            .iter()
            .filter(|m| m.direction == Direction::FromDevice)
            .filter_map(|m| m.timeout)
            .fold(f64::INFINITY, f64::min)
    }

    /// The profile message that is DBC message `message`.
    pub fn message_of(&self, message: usize) -> Option<&DeviceMessage> {
        self.messages.iter().find(|m| m.message == message)
    }
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

fn resolve(
    raw: ProfileRaw,
    dbc: DbcDatabase,
    file: PathBuf,
    dbc_file: PathBuf,
) -> Result<DeviceProfile, ProfileError> {
    let err = |what: String, message: String| ProfileError {
        file: file.clone(),
        what,
        message,
    };
    let names = |db: &DbcDatabase| {
        db.messages
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let find_message = |what: &str, name: &str| -> Result<usize, ProfileError> {
        dbc.messages
            .iter()
            .position(|m| m.name == name)
            .ok_or_else(|| {
                err(
                    what.into(),
                    format!(
                        "the DBC {} has no message {name:?} (it has {})",
                        dbc_file.display(),
                        names(&dbc)
                    ),
                )
            })
    };
    let find_signal = |what: &str, message: &str, signal: &str| -> Result<SignalAt, ProfileError> {
        let m = find_message(what, message)?;
        let s = dbc.messages[m]
            .signals
            .iter()
            .position(|s| s.name == signal)
            .ok_or_else(|| {
                err(
                    what.into(),
                    format!(
                        "message {message} of the DBC has no signal {signal:?} (it has {})",
                        dbc.messages[m]
                            .signals
                            .iter()
                            .map(|s| s.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?;
        Ok(SignalAt {
            message: m,
            signal: s,
        })
    };
    let sig = |at: SignalAt| &dbc.messages[at.message].signals[at.signal];

    // Messages first: quantities must lie in one of them, going the right way.
    let mut messages: Vec<DeviceMessage> = Vec::new();
    for m in &raw.message {
        let what = format!("message {}", m.name);
        let index = find_message(&what, &m.name)?;
        if messages.iter().any(|x| x.message == index) {
            return Err(err(what, "listed twice".into()));
        }
        if !(positive(m.period) && m.period <= 10.0) {
            return Err(err(
                what,
                format!("period must be in (0, 10] s, got {}", m.period),
            ));
        }
        let timeout = match (m.direction, m.timeout) {
            (Direction::FromDevice, None) => {
                return Err(err(
                    what,
                    "a message from the device needs `timeout` (s): how long without a valid frame is a trip".into(),
                ))
            }
            (Direction::ToDevice, Some(_)) => {
                return Err(err(
                    what,
                    "`timeout` belongs to messages from the device".into(),
                ))
            }
            (_, Some(t)) if !(positive(t) && t >= m.period) => {
                return Err(err(
                    what,
                    format!(
                        "timeout must be at least the period ({} s), got {t}",
                        m.period
                    ),
                ))
            }
            (_, t) => t,
        };
        let msg = &dbc.messages[index];
        let counter = m
            .counter
            .as_ref()
            .map(|c| {
                let s = msg.signals.iter().position(|s| &s.name == c).ok_or_else(|| {
                    err(
                        format!("{what}: counter"),
                        format!("message {} has no signal {c:?}", m.name),
                    )
                })?;
                let cs = &msg.signals[s];
                if cs.kind != SignalKind::Unsigned
                    || cs.factor != 1.0
                    || cs.offset != 0.0
                    || cs.size > 16
                    || cs.presence != Presence::Always
                {
                    return Err(err(
                        format!("{what}: counter"),
                        format!("{c} cannot be an alive counter: it must be an unsigned integer of at most 16 bits, unscaled, in every frame"),
                    ));
                }
                Ok(s)
            })
            .transpose()?;
        let checksum = m
            .checksum
            .as_ref()
            .map(|c| {
                let s = msg.signals.iter().position(|s| s.name == c.signal).ok_or_else(|| {
                    err(
                        format!("{what}: checksum"),
                        format!("message {} has no signal {:?}", m.name, c.signal),
                    )
                })?;
                let cs = &msg.signals[s];
                // An 8-bit unsigned signal on a byte boundary.
                let byte = cs.whole_byte(msg.len);
                match byte {
                    Some(byte)
                        if cs.size == 8
                            && cs.kind == SignalKind::Unsigned
                            && cs.presence == Presence::Always =>
                    {
                        Ok(Checksum {
                            signal: s,
                            byte,
                            kind: c.kind,
                            data_id: c.data_id.clone(),
                        })
                    }
                    _ => Err(err(
                        format!("{what}: checksum"),
                        format!("{} cannot be a checksum: it must be one whole byte, unsigned, in every frame", c.signal),
                    )),
                }
            })
            .transpose()?;
        messages.push(DeviceMessage {
            message: index,
            direction: m.direction,
            period: m.period,
            timeout,
            counter,
            checksum,
        });
    }
    if !messages
        .iter()
        .any(|m| m.direction == Direction::FromDevice)
    {
        return Err(err(
            "message".into(),
            "no message from the device: a device that never answers cannot be watched".into(),
        ));
    }

    // The quantities: in a listed message going the right way, in the DBC's unit.
    let (commands_to, speed_to) = match raw.device {
        DeviceRole::Plant => (Direction::ToDevice, Direction::FromDevice),
        DeviceRole::Controller => (Direction::FromDevice, Direction::ToDevice),
    };
    let quantity = |key: &str, q: &QuantityRaw, dir: Direction, rig_unit: &str| {
        let what = format!("quantities.{key}");
        let at = find_signal(&what, &q.message, &q.signal)?;
        let listed = messages.iter().find(|m| m.message == at.message);
        match listed {
            None => {
                return Err(err(
                    what,
                    format!(
                        "message {} is not among the profile's [[message]]s",
                        q.message
                    ),
                ))
            }
            Some(m) if m.direction != dir => {
                return Err(err(
                    what,
                    format!(
                        "message {} goes {}, but a device playing the {} {} {key}",
                        q.message,
                        if m.direction == Direction::ToDevice {
                            "to the device"
                        } else {
                            "from the device"
                        },
                        if raw.device == DeviceRole::Plant {
                            "plant"
                        } else {
                            "controller"
                        },
                        if dir == Direction::ToDevice {
                            "receives"
                        } else {
                            "sends"
                        },
                    ),
                ))
            }
            Some(_) => {}
        }
        let s = sig(at);
        // What the rig reads may come in the frames of one multiplexor value only (it is then
        // read from those, and its freshness watched with the message's timeout); what it
        // sends must be in every frame, as it writes no multiplexor.
        if s.presence != Presence::Always && dir == Direction::ToDevice {
            return Err(err(
                what,
                format!("{} is multiplexed: a quantity the rig sends must be in every frame of its message", s.name),
            ));
        }
        if !s.unit.is_empty() && s.unit != q.unit {
            return Err(err(
                what,
                format!(
                    "unit {:?}, but the DBC gives {} the unit {:?}",
                    q.unit, s.name, s.unit
                ),
            ));
        }
        let to_rig = unit_factor(&q.unit, rig_unit).ok_or_else(|| {
            err(
                what.clone(),
                format!(
                    "unit {:?} is not one of {key}'s (in {rig_unit}: {})",
                    q.unit,
                    if rig_unit == "A" {
                        "A, mA, kA"
                    } else {
                        "rad/s, rpm, 1/min, Hz, rev/s, deg/s"
                    }
                ),
            )
        })?;
        Ok(Quantity { at, to_rig })
    };
    let slip = quantity("slip", &raw.quantities.slip, commands_to, "rad/s")?;
    let i_d = quantity("i_d", &raw.quantities.i_d, commands_to, "A")?;
    let i_q = quantity("i_q", &raw.quantities.i_q, commands_to, "A")?;
    let speed = quantity("speed", &raw.quantities.speed, speed_to, "rad/s")?;

    // Limits: positive, and carried by the signals' scalings (both signs).
    let l = raw.limits;
    for (key, v) in [
        ("i_d", l.i_d),
        ("i_q", l.i_q),
        ("slip", l.slip),
        ("speed", l.speed),
        ("i_q_rate", l.i_q_rate),
    ]
    .into_iter()
    .chain(l.i_d_rate.map(|r| ("i_d_rate", r)))
    {
        if !positive(v) {
            return Err(err(
                format!("limits.{key}"),
                format!("must be > 0, got {v}"),
            ));
        }
    }
    for (key, q, limit) in [
        ("i_d", &i_d, l.i_d),
        ("i_q", &i_q, l.i_q),
        ("slip", &slip, l.slip),
        ("speed", &speed, l.speed),
    ] {
        let s = sig(q.at);
        let device_value = limit / q.to_rig;
        if !(s.carries(device_value) && s.carries(-device_value)) {
            let (lo, hi) = s.carried_range();
            return Err(err(
                format!("limits.{key}"),
                format!(
                    "±{limit} is ±{device_value} in {}'s unit, beyond what its scaling carries ([{lo}, {hi}]): the limit could not be sent or read",
                    s.name
                ),
            ));
        }
    }

    // Enable: a signal in a message of the commands (to a plant device: the rig switches it on
    // and off; from a controller device: its request to run the inverter, which the rig's
    // plant obeys); labels from its value table.
    let e = &raw.enable;
    let command = find_signal("enable.command", &e.command.message, &e.command.signal)?;
    match messages.iter().find(|m| m.message == command.message) {
        Some(m) if m.direction == commands_to => {}
        _ => {
            return Err(err(
                "enable.command".into(),
                format!(
                    "message {} is not a [[message]] {} the device",
                    e.command.message,
                    if commands_to == Direction::ToDevice {
                        "to"
                    } else {
                        "from"
                    }
                ),
            ))
        }
    }
    if raw.device == DeviceRole::Controller && (e.status.is_some() || !e.sequence.is_empty()) {
        return Err(err(
            "enable".into(),
            "a device playing the controller switches the inverter itself: `sequence` and `status` are for a device playing the plant".into(),
        ));
    }
    let level = |what: &str, at: SignalAt, v: &Level| -> Result<i64, ProfileError> {
        let s = sig(at);
        let raw = match v {
            Level::Raw(r) => *r,
            Level::Label(l) => s.raw_of_label(l).ok_or_else(|| {
                err(
                    what.into(),
                    format!(
                        "{} has no value labelled {l:?} (its labels: {})",
                        s.name,
                        if s.labels.is_empty() {
                            "none".to_string()
                        } else {
                            s.labels
                                .iter()
                                .map(|(_, l)| l.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        }
                    ),
                )
            })?,
        };
        if !s.carries(raw as f64 * s.factor + s.offset) {
            return Err(err(what.into(), format!("{raw} does not fit {}", s.name)));
        }
        Ok(raw)
    };
    let on = level("enable.on", command, &e.on)?;
    let off = level("enable.off", command, &e.off)?;
    if on == off {
        return Err(err(
            "enable".into(),
            "`on` and `off` are the same value".into(),
        ));
    }
    let mut sequence = Vec::new();
    for (i, st) in e.sequence.iter().enumerate() {
        let what = format!("enable.sequence[{i}]");
        let raw = level(&what, command, &st.set)?;
        let hold = st.hold.unwrap_or(0.0);
        if !(hold.is_finite() && (0.0..=10.0).contains(&hold)) {
            return Err(err(what, format!("hold must be in [0, 10] s, got {hold}")));
        }
        sequence.push(Step { raw, hold });
    }
    match sequence.last() {
        None => sequence.push(Step { raw: on, hold: 0.0 }),
        Some(s) if s.raw != on => {
            return Err(err(
                "enable.sequence".into(),
                "must end with the `on` value: the value the device is run with".into(),
            ))
        }
        Some(_) => {}
    }
    let status = match &e.status {
        None if !e.running.is_empty() || !e.tripped.is_empty() => {
            return Err(err(
                "enable".into(),
                "`running` and `tripped` need `status`".into(),
            ))
        }
        None => None,
        Some(r) => {
            let at = find_signal("enable.status", &r.message, &r.signal)?;
            match messages.iter().find(|m| m.message == at.message) {
                Some(m) if m.direction == Direction::FromDevice => {}
                _ => {
                    return Err(err(
                        "enable.status".into(),
                        format!("message {} is not a [[message]] from the device", r.message),
                    ))
                }
            }
            let running = e
                .running
                .iter()
                .map(|v| level("enable.running", at, v))
                .collect::<Result<Vec<_>, _>>()?;
            let tripped = e
                .tripped
                .iter()
                .map(|v| level("enable.tripped", at, v))
                .collect::<Result<Vec<_>, _>>()?;
            Some((at, running, tripped))
        }
    };

    if raw.name.trim().is_empty() {
        return Err(err("name".into(), "must not be empty".into()));
    }
    Ok(DeviceProfile {
        name: raw.name,
        description: raw.description,
        file,
        dbc_file,
        dbc,
        role: raw.device,
        slip,
        i_d,
        i_q,
        speed,
        messages,
        enable: Enable {
            command,
            on,
            off,
            sequence,
            status,
        },
        limits: l,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/example_inverter.toml")
    }

    /// The example profile with `from` replaced by `to`, read from a copy beside its DBC.
    fn variant(from: &str, to: &str) -> Result<DeviceProfile, ProfileError> {
        let text = std::fs::read_to_string(example()).unwrap();
        assert!(text.contains(from), "{from:?} is in the example");
        let dir = std::env::temp_dir().join(format!("ifoc-profile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::copy(
            example().with_file_name("example_inverter.dbc"),
            dir.join("example_inverter.dbc"),
        )
        .unwrap();
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = dir.join(format!("variant{n}.toml"));
        std::fs::write(&path, text.replace(from, to)).unwrap();
        DeviceProfile::from_file(&path)
    }

    #[test]
    fn the_example_profile_resolves_against_its_dbc() {
        let p = DeviceProfile::from_file(&example()).unwrap();
        assert_eq!(p.role, DeviceRole::Plant);
        assert_eq!(p.signal(p.i_q.at).name, "INV_IqRef");
        assert_eq!(p.signal(p.speed.at).name, "INV_SpeedRpm");
        assert!((p.speed.to_rig - std::f64::consts::PI / 30.0).abs() < 1e-15);
        let cmd = p.message_of(p.i_q.at.message).unwrap();
        assert_eq!(cmd.direction, Direction::ToDevice);
        assert_eq!(cmd.checksum.as_ref().unwrap().byte, 7);
        assert!(cmd.counter.is_some());
        assert_eq!((p.enable.on, p.enable.off), (1, 0));
        assert_eq!(p.enable.sequence.last().unwrap().raw, 1);
        let (_, running, tripped) = p.enable.status.clone().unwrap();
        assert_eq!((running, tripped), (vec![2], vec![3]));
    }

    #[test]
    fn a_profile_that_does_not_fit_its_dbc_is_refused_with_what_and_why() {
        let cases = [
            (
                "signal = \"INV_IqRef\"",
                "signal = \"INV_Iq\"",
                "quantities.i_q: message INV_Cmd of the DBC has no signal \"INV_Iq\"",
            ),
            (
                "name = \"INV_Status\"",
                "name = \"INV_State\"",
                "message INV_State: the DBC",
            ),
            (
                "unit = \"rpm\"",
                "unit = \"rad/s\"",
                "quantities.speed: unit \"rad/s\", but the DBC gives INV_SpeedRpm the unit \"rpm\"",
            ),
            (
                "i_q = 40.0",
                "i_q = 200.0",
                "limits.i_q: ±200 is ±200 in INV_IqRef's unit, beyond what its scaling carries",
            ),
            (
                "on = \"Enable\"",
                "on = \"Go\"",
                "enable.on: INV_EnableCmd has no value labelled \"Go\" (its labels: Disable, Enable, Reset)",
            ),
            (
                "counter = \"INV_CmdCounter\"",
                "counter = \"INV_IqRef\"",
                "message INV_Cmd: counter: INV_IqRef cannot be an alive counter",
            ),
            (
                "signal = \"INV_CmdChecksum\"",
                "signal = \"INV_EnableCmd\"",
                "message INV_Cmd: checksum: INV_EnableCmd cannot be a checksum",
            ),
            (
                "timeout = 0.02",
                "",
                "message INV_Status: a message from the device needs `timeout`",
            ),
        ];
        for (from, to, want) in cases {
            let e = variant(from, to).unwrap_err().to_string();
            assert!(e.contains(want), "{from:?} → {to:?}: {e}");
        }
    }

    #[test]
    fn checksums_are_the_algorithms_they_name() {
        let frame = [1u8, 2, 3, 4, 5, 6, 7, 0xAA];
        assert_eq!(ChecksumKind::Sum8.compute(&[], &frame, 7), 28);
        assert_eq!(
            ChecksumKind::Xor8.compute(&[0x10], &frame, 7),
            0x10 ^ 1 ^ 2 ^ 3 ^ 4 ^ 5 ^ 6 ^ 7
        );
        assert_eq!(
            ChecksumKind::Crc8J1850.compute(&[0x01], &frame, 7),
            ifoc_protocol::crc8_j1850(&[1, 1, 2, 3, 4, 5, 6, 7])
        );
        // The checksum's own byte is left out wherever it sits.
        assert_eq!(
            ChecksumKind::Sum8.compute(&[], &frame, 0),
            2 + 3 + 4 + 5 + 6 + 7 + 0xAA
        );
    }

    #[test]
    fn device_units_convert_to_the_rigs() {
        assert_eq!(
            unit_factor("rpm", "rad/s"),
            Some(std::f64::consts::PI / 30.0)
        );
        assert_eq!(unit_factor("mA", "A"), Some(1e-3));
        assert_eq!(unit_factor("rpm", "A"), None);
        assert_eq!(unit_factor("furlong", "rad/s"), None);
    }
}
