//! Where each signal sits in its frame and how it is scaled, read once from the DBC file.
//!
//! A DBC signal is a run of bits in the frame's payload (start bit and length; every signal here
//! is Intel, i.e. little-endian: bit `start` of the 64-bit little-endian payload is the signal's
//! least significant bit), interpreted as a signed or unsigned integer `raw` whose physical value
//! is `raw · factor + offset`, within a stated `[min|max]`. This module reads those numbers from
//! the DBC text when the codec is built and checks them against what the code expects of each
//! signal: a scaled quantity, a modular timestamp, a plain integer field, an enumeration backed by
//! a `VAL_` table, the 4-bit alive counter or the CRC byte. What it builds, [`MessageLayout`] and
//! [`SignalLayout`], is plain fixed-size data that the real-time path reads without touching the
//! DBC again.
//!
//! The code knows signals only by name and role. Their positions, widths, scalings, ranges and
//! enumeration values come from the DBC alone: moving a signal in the file moves it on the wire.

use can_dbc::{
    AttributeValue, ByteOrder, Dbc, MessageId, MultiplexIndicator, NumericValue, Signal, ValueType,
};

use crate::message::{FaultCode, MessageKind, NodeState, RigCommand, ValueTable};
use std::ops::{BitOr, BitOrAssign};

/// Which scaled quantities of an encoded message were clamped to their signal's range (or were
/// NaN). A set of flags; [`Saturated::NONE`] when every value fitted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Saturated(u8);

impl Saturated {
    /// Nothing saturated.
    pub const NONE: Saturated = Saturated(0);
    /// `CurrentCommand.slip`.
    pub const SLIP: Saturated = Saturated(1 << 0);
    /// `CurrentCommand.id`.
    pub const ID: Saturated = Saturated(1 << 1);
    /// `CurrentCommand.iq`.
    pub const IQ: Saturated = Saturated(1 << 2);
    /// `SpeedFeedback.speed`.
    pub const SPEED: Saturated = Saturated(1 << 3);
    /// `SpeedFeedback.plant_time` (negative, infinite or NaN; it otherwise wraps by design).
    pub const PLANT_TIME: Saturated = Saturated(1 << 4);
    /// `RigControl.time_scale`.
    pub const TIME_SCALE: Saturated = Saturated(1 << 5);

    /// Whether any quantity saturated.
    pub const fn any(self) -> bool {
        self.0 != 0
    }

    /// Whether every flag of `other` is set here.
    pub const fn contains(self, other: Saturated) -> bool {
        self.0 & other.0 == other.0
    }
}

impl BitOr for Saturated {
    type Output = Saturated;

    fn bitor(self, rhs: Saturated) -> Saturated {
        Saturated(self.0 | rhs.0)
    }
}

impl BitOrAssign for Saturated {
    fn bitor_assign(&mut self, rhs: Saturated) {
        self.0 |= rhs.0;
    }
}

/// Most signals in one message (the status messages have eight).
pub(crate) const MAX_SIGNALS: usize = 8;

/// Most entries in one enumeration's `VAL_` table.
const MAX_VALUES: usize = 8;

/// Widest signal the codec handles, in bits.
const MAX_BITS: u64 = 32;

/// Width of the alive counter, in bits (AUTOSAR E2E profile 1).
const COUNTER_BITS: u8 = 4;

/// Start bit of the CRC, which fills byte 7.
const CRC_START: u8 = 56;

/// Name of the DBC message attribute that holds the send period, in milliseconds.
const CYCLE_TIME_ATTRIBUTE: &str = "GenMsgCycleTime";

/// Why a DBC text cannot serve as the layout of the message set.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FromDbcError {
    /// The text is not valid DBC.
    #[error("not a valid DBC file: {0}")]
    Parse(String),
    /// A message the protocol needs is not defined.
    #[error("message {message} is missing")]
    MissingMessage {
        /// Name of the message.
        message: &'static str,
    },
    /// A message name is defined more than once.
    #[error("message {message} is defined more than once")]
    DuplicateMessage {
        /// Name of the message.
        message: &'static str,
    },
    /// Two messages share an identifier.
    #[error("messages {first} and {second} share the identifier {id:#x}")]
    DuplicateId {
        /// The first message with that identifier.
        first: &'static str,
        /// The second message with that identifier.
        second: &'static str,
        /// The identifier.
        id: u32,
    },
    /// A message's identifier is not an 11-bit standard identifier.
    #[error("message {message} has identifier {id:#x}, not an 11-bit standard identifier")]
    NotStandardId {
        /// Name of the message.
        message: &'static str,
        /// The identifier as the DBC gives it (bit 31 set for an extended identifier).
        id: u32,
    },
    /// A message is not 8 bytes long.
    #[error("message {message} is {size} bytes long, expected 8")]
    FrameSize {
        /// Name of the message.
        message: &'static str,
        /// Its length in the DBC.
        size: u64,
    },
    /// A signal the protocol needs is not defined in its message.
    #[error("signal {message}.{signal} is missing")]
    MissingSignal {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
    },
    /// A signal name appears twice in one message.
    #[error("signal {message}.{signal} is defined more than once")]
    DuplicateSignal {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
    },
    /// A message defines a signal the protocol does not know.
    #[error("signal {message}.{signal} is not part of the protocol")]
    UnexpectedSignal {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal, as written in the DBC.
        signal: String,
    },
    /// A signal is Motorola (big-endian); the protocol is Intel throughout.
    #[error("signal {message}.{signal} is big-endian, expected little-endian (@1)")]
    BigEndian {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
    },
    /// A signal is a multiplexer or multiplexed; the protocol has no multiplexing.
    #[error("signal {message}.{signal} is multiplexed, expected a plain signal")]
    Multiplexed {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
    },
    /// A signal is 0 bits or wider than 32 bits.
    #[error("signal {message}.{signal} is {bits} bits wide, expected 1 to 32")]
    UnsupportedWidth {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
        /// Its width in the DBC.
        bits: u64,
    },
    /// A signal reaches past the end of its 8-byte frame.
    #[error("signal {message}.{signal} reaches past bit 63 of the frame")]
    OutsideFrame {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
    },
    /// Two signals of one message share bits.
    #[error("signals {message}.{first} and {message}.{second} overlap")]
    Overlap {
        /// Name of the message.
        message: &'static str,
        /// The signal that starts first.
        first: &'static str,
        /// The signal that overlaps it.
        second: &'static str,
    },
    /// A signal's factor is not finite and positive, its offset not finite, or its range empty.
    #[error("signal {message}.{signal} has an unusable factor, offset or [min|max] range")]
    Scaling {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
    },
    /// A signal does not have the shape its role requires (see `expected`).
    #[error("signal {message}.{signal} must be {expected}")]
    Shape {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
        /// What the role requires.
        expected: &'static str,
    },
    /// An enumeration signal has no `VAL_` table.
    #[error("signal {message}.{signal} has no VAL_ table")]
    MissingValueTable {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
    },
    /// A value the code needs is absent from the signal's `VAL_` table.
    #[error("the VAL_ table of {message}.{signal} has no entry \"{value}\"")]
    MissingValue {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
        /// The missing description.
        value: &'static str,
    },
    /// The signal's `VAL_` table has an entry the code does not know.
    #[error("the VAL_ table of {message}.{signal} has an unknown entry {raw} \"{value}\"")]
    UnexpectedValue {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
        /// The entry's description, as written in the DBC.
        value: String,
        /// The entry's raw value.
        raw: i64,
    },
    /// A `VAL_` entry's raw value lies outside the signal's range.
    #[error(
        "the VAL_ entry \"{value}\" of {message}.{signal} is {raw}, outside the signal's range"
    )]
    ValueOutOfRange {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
        /// The entry's description.
        value: &'static str,
        /// The entry's raw value.
        raw: i64,
    },
    /// Two `VAL_` entries share a description or a raw value.
    #[error("the VAL_ table of {message}.{signal} repeats \"{value}\" or its raw value")]
    AmbiguousValue {
        /// Name of the message.
        message: &'static str,
        /// Name of the signal.
        signal: &'static str,
        /// The description that is repeated or shares its raw value.
        value: &'static str,
    },
}

/// What a signal is for, with what its role needs at run time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Role {
    /// A physical quantity, rounded to the nearest step and clamped to the range; the flag says
    /// which quantity saturated.
    Scaled(Saturated),
    /// A timestamp that counts modulo the signal's range.
    Wrapping(Saturated),
    /// An integer field sent as is (factor 1, offset 0, exactly the field's width).
    Integer,
    /// An enumeration: the raw value of each variant, in variant order.
    Enum(ValueMap),
    /// The E2E alive counter.
    Counter,
    /// The E2E CRC byte.
    Crc,
}

/// Raw values of an enumeration's variants, in the order of its `VAL_` descriptions in the code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ValueMap {
    raw: [u8; MAX_VALUES],
    count: u8,
}

impl ValueMap {
    /// The raw value of the variant at `index`.
    pub(crate) fn raw(&self, index: usize) -> Option<u8> {
        self.raw[..usize::from(self.count)].get(index).copied()
    }

    /// The index of the variant whose raw value is `raw`.
    pub(crate) fn index_of(&self, raw: i64) -> Option<usize> {
        self.raw[..usize::from(self.count)]
            .iter()
            .position(|&r| i64::from(r) == raw)
    }
}

/// One signal's place in its frame and its scaling, as read from the DBC.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalLayout {
    name: &'static str,
    start: u8,
    bits: u8,
    signed: bool,
    factor: f64,
    offset: f64,
    raw_min: i64,
    raw_max: i64,
    pub(crate) role: Role,
}

impl SignalLayout {
    const EMPTY: SignalLayout = SignalLayout {
        name: "",
        start: 0,
        bits: 0,
        signed: false,
        factor: 1.0,
        offset: 0.0,
        raw_min: 0,
        raw_max: 0,
        role: Role::Integer,
    };

    /// The signal's name in the DBC.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// Position of the least significant bit in the little-endian 64-bit payload.
    pub fn start_bit(&self) -> u8 {
        self.start
    }

    /// Width in bits.
    pub fn bits(&self) -> u8 {
        self.bits
    }

    /// Whether the raw value is two's-complement signed.
    pub fn is_signed(&self) -> bool {
        self.signed
    }

    /// Physical value of one raw step, the resolution (signal unit per count).
    pub fn factor(&self) -> f64 {
        self.factor
    }

    /// Physical value of raw 0 (signal unit).
    pub fn offset(&self) -> f64 {
        self.offset
    }

    /// Smallest raw value sent: the DBC's `min`, within what the bits hold.
    pub fn raw_min(&self) -> i64 {
        self.raw_min
    }

    /// Largest raw value sent: the DBC's `max`, within what the bits hold.
    pub fn raw_max(&self) -> i64 {
        self.raw_max
    }

    /// Smallest physical value sent (signal unit).
    pub fn min(&self) -> f64 {
        self.physical(self.raw_min)
    }

    /// Largest physical value sent (signal unit).
    pub fn max(&self) -> f64 {
        self.physical(self.raw_max)
    }

    /// Physical value of a raw value.
    pub fn physical(&self, raw: i64) -> f64 {
        raw as f64 * self.factor + self.offset
    }

    /// The physical value of this signal in `frame` (its payload read as little-endian).
    pub fn read(&self, frame: &crate::Frame) -> f64 {
        self.physical(self.extract(u64::from_le_bytes(frame.data)))
    }

    /// Writes the physical value `value` of this signal into `frame`, rounded to its step and
    /// clamped to its range as the encoder does; returns whether it had to be clamped (or was
    /// NaN). The other signals, the alive counter and the CRC are left as they are.
    pub fn write(&self, frame: &mut crate::Frame, value: f64) -> bool {
        let (raw, saturated) = self.quantize(value);
        let mut payload = u64::from_le_bytes(frame.data);
        self.insert(&mut payload, raw);
        frame.data = payload.to_le_bytes();
        saturated
    }

    /// Whether this is the message's alive counter or its CRC (the E2E protection).
    pub fn is_e2e(&self) -> bool {
        matches!(self.role, Role::Counter | Role::Crc)
    }

    fn mask(&self) -> u64 {
        (1u64 << self.bits) - 1
    }

    /// The raw value in the little-endian payload `payload`, sign-extended if signed.
    pub(crate) fn extract(&self, payload: u64) -> i64 {
        let value = (payload >> self.start) & self.mask();
        if self.signed && (value >> (self.bits - 1)) & 1 == 1 {
            value as i64 - (1i64 << self.bits)
        } else {
            value as i64
        }
    }

    /// Writes the low `bits` bits of `raw` into the payload.
    pub(crate) fn insert(&self, payload: &mut u64, raw: i64) {
        let mask = self.mask() << self.start;
        *payload = (*payload & !mask) | (((raw as u64) << self.start) & mask);
    }

    /// Whether a received raw value lies in the signal's range.
    pub(crate) fn in_range(&self, raw: i64) -> bool {
        (self.raw_min..=self.raw_max).contains(&raw)
    }

    /// The raw value for a physical value and whether it had to be clamped (or was NaN).
    ///
    /// Rounds to the nearest step (half away from zero). A scaled quantity saturates at its range;
    /// a wrapping timestamp counts modulo the range and saturates only below zero or at infinity.
    /// NaN encodes as the representable value nearest to 0 and is reported as saturated.
    #[inline]
    pub(crate) fn quantize(&self, value: f64) -> (i64, bool) {
        let steps = round_half_away((value - self.offset) / self.factor);
        if steps.is_nan() {
            let zero = (-self.offset / self.factor).round() as i64;
            return (zero.clamp(self.raw_min, self.raw_max), true);
        }
        if let Role::Wrapping(_) = self.role {
            // Validated: unsigned, raw range 0 ..= 2^bits − 1.
            if steps.is_finite() && steps >= 0.0 {
                let modulus = (1u64 << self.bits) as f64;
                // Below the modulus (until the time wraps) the remainder is the value itself,
                // without the library call `rem_euclid` makes.
                let wrapped = if steps < modulus {
                    steps
                } else {
                    steps.rem_euclid(modulus)
                };
                return (wrapped as i64, false);
            }
        }
        if steps < self.raw_min as f64 {
            (self.raw_min, true)
        } else if steps > self.raw_max as f64 {
            (self.raw_max, true)
        } else {
            (steps as i64, false)
        }
    }

    /// The flag reported when this signal saturates.
    pub(crate) fn saturation_flag(&self) -> Saturated {
        match self.role {
            Role::Scaled(flag) | Role::Wrapping(flag) => flag,
            _ => Saturated::NONE,
        }
    }

    /// Whether two signals share a bit.
    fn overlaps(&self, other: &SignalLayout) -> bool {
        let (a0, a1) = (
            u32::from(self.start),
            u32::from(self.start) + u32::from(self.bits),
        );
        let (b0, b1) = (
            u32::from(other.start),
            u32::from(other.start) + u32::from(other.bits),
        );
        a0 < b1 && b0 < a1
    }
}

/// `x.round()` (to the nearest integer, half away from zero), bit for bit (a NaN stays a NaN,
/// its payload kept), without the
/// library call `f64::round` compiles to on x86-64 without SSE4.1 (every quantity of every
/// frame is rounded). Below 2⁵² in magnitude the truncation `t` and `x − t` are exact, so the
/// fraction decides; from 2⁵² on, and for infinities and NaN, `x` is its own rounding.
#[inline]
pub(crate) fn round_half_away(x: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    if x.abs() < TWO_52 {
        let t = x as i64 as f64;
        let d = x - t;
        let r = if d >= 0.5 {
            t + 1.0
        } else if d <= -0.5 {
            t - 1.0
        } else {
            t
        };
        // The sign of a zero result is the input's, as `round` keeps it (−0.3 → −0.0).
        r.copysign(x)
    } else {
        x
    }
}

/// One message's identifier, length, period and signals, as read from the DBC.
#[derive(Clone, Debug, PartialEq)]
pub struct MessageLayout {
    kind: MessageKind,
    id: u32,
    size: u8,
    period_s: Option<f64>,
    signals: [SignalLayout; MAX_SIGNALS],
    count: usize,
}

impl MessageLayout {
    /// Which message this is.
    pub fn kind(&self) -> MessageKind {
        self.kind
    }

    /// The message's name in the DBC.
    pub fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Payload length in bytes (8 for every message of the set).
    pub fn size(&self) -> u8 {
        self.size
    }

    /// Send period from the DBC's `GenMsgCycleTime` attribute (s), if it gives one.
    pub fn period_s(&self) -> Option<f64> {
        self.period_s
    }

    /// Every signal, data signals first, then the alive counter, then the CRC.
    pub fn signals(&self) -> &[SignalLayout] {
        &self.signals[..self.count]
    }

    /// The signal of that DBC name.
    pub fn signal(&self, name: &str) -> Option<&SignalLayout> {
        self.signals().iter().find(|s| s.name == name)
    }

    /// The E2E alive counter.
    pub fn counter(&self) -> &SignalLayout {
        &self.signals[self.count - 2]
    }

    /// The E2E CRC.
    pub fn crc(&self) -> &SignalLayout {
        &self.signals[self.count - 1]
    }

    /// The signal at a position of the message's spec (see [`field`]).
    pub(crate) fn at(&self, index: usize) -> &SignalLayout {
        &self.signals[index]
    }
}

/// Which enumeration a signal carries.
#[derive(Clone, Copy, Debug)]
enum EnumTable {
    NodeState,
    FaultCode,
    RigCommand,
}

impl EnumTable {
    fn names(self) -> Vec<&'static str> {
        fn of<T: ValueTable>() -> Vec<&'static str> {
            T::VARIANTS.iter().map(|&(_, name)| name).collect()
        }
        match self {
            EnumTable::NodeState => of::<NodeState>(),
            EnumTable::FaultCode => of::<FaultCode>(),
            EnumTable::RigCommand => of::<RigCommand>(),
        }
    }
}

/// What the code expects of a signal, before it has seen the DBC.
#[derive(Clone, Copy, Debug)]
enum Expect {
    Scaled(Saturated),
    Wrapping(Saturated),
    Integer(u8),
    Enum(EnumTable),
    Counter,
    Crc,
}

#[derive(Clone, Copy, Debug)]
struct SignalSpec {
    name: &'static str,
    expect: Expect,
}

const fn sig(name: &'static str, expect: Expect) -> SignalSpec {
    SignalSpec { name, expect }
}

/// Positions of the data signals in each message's spec, shared by encoder and decoder.
pub(crate) mod field {
    /// `CurrentCommand.Slip`.
    pub const SLIP: usize = 0;
    /// `CurrentCommand.Id`.
    pub const ID: usize = 1;
    /// `CurrentCommand.Iq`.
    pub const IQ: usize = 2;
    /// `SpeedFeedback.Speed`.
    pub const SPEED: usize = 0;
    /// `SpeedFeedback.PlantTime`.
    pub const PLANT_TIME: usize = 1;
    /// `SpeedFeedback.CmdEcho`.
    pub const CMD_ECHO: usize = 2;
    /// `*Status.State`.
    pub const STATE: usize = 0;
    /// `*Status.FaultCode`.
    pub const FAULT: usize = 1;
    /// `*Status.CrcErrors`.
    pub const CRC_ERRORS: usize = 2;
    /// `*Status.LostFrames`.
    pub const LOST_FRAMES: usize = 3;
    /// `*Status.Timeouts`.
    pub const TIMEOUTS: usize = 4;
    /// `*Status.Overruns`.
    pub const OVERRUNS: usize = 5;
    /// `RigControl.Command`.
    pub const COMMAND: usize = 0;
    /// `RigControl.RunId`.
    pub const RUN_ID: usize = 1;
    /// `RigControl.TimeScale`.
    pub const TIME_SCALE: usize = 2;
}

/// The signal names and roles of each message, indexed like [`MessageKind::ALL`]; the indices of
/// [`field`] point into these lists. Names and roles only: no position, width or scaling.
const SPECS: [&[SignalSpec]; 5] = [
    &[
        sig("Slip", Expect::Scaled(Saturated::SLIP)),
        sig("Id", Expect::Scaled(Saturated::ID)),
        sig("Iq", Expect::Scaled(Saturated::IQ)),
        sig("CmdCounter", Expect::Counter),
        sig("CmdCrc", Expect::Crc),
    ],
    &[
        sig("Speed", Expect::Scaled(Saturated::SPEED)),
        sig("PlantTime", Expect::Wrapping(Saturated::PLANT_TIME)),
        sig("CmdEcho", Expect::Integer(4)),
        sig("FbCounter", Expect::Counter),
        sig("FbCrc", Expect::Crc),
    ],
    &[
        sig("State", Expect::Enum(EnumTable::NodeState)),
        sig("FaultCode", Expect::Enum(EnumTable::FaultCode)),
        sig("CrcErrors", Expect::Integer(8)),
        sig("LostFrames", Expect::Integer(8)),
        sig("Timeouts", Expect::Integer(8)),
        sig("Overruns", Expect::Integer(8)),
        sig("CsCounter", Expect::Counter),
        sig("CsCrc", Expect::Crc),
    ],
    &[
        sig("State", Expect::Enum(EnumTable::NodeState)),
        sig("FaultCode", Expect::Enum(EnumTable::FaultCode)),
        sig("CrcErrors", Expect::Integer(8)),
        sig("LostFrames", Expect::Integer(8)),
        sig("Timeouts", Expect::Integer(8)),
        sig("Overruns", Expect::Integer(8)),
        sig("PsCounter", Expect::Counter),
        sig("PsCrc", Expect::Crc),
    ],
    &[
        sig("Command", Expect::Enum(EnumTable::RigCommand)),
        sig("RunId", Expect::Integer(16)),
        sig("TimeScale", Expect::Scaled(Saturated::TIME_SCALE)),
        sig("RcCounter", Expect::Counter),
        sig("RcCrc", Expect::Crc),
    ],
];

/// Reads one message's layout from a parsed DBC.
pub(crate) fn build(dbc: &Dbc, kind: MessageKind) -> Result<MessageLayout, FromDbcError> {
    let message = kind.name();
    let specs = SPECS[kind.index()];
    let mut candidates = dbc.messages.iter().filter(|m| m.name == message);
    let msg = candidates
        .next()
        .ok_or(FromDbcError::MissingMessage { message })?;
    if candidates.next().is_some() {
        return Err(FromDbcError::DuplicateMessage { message });
    }
    let id = match msg.id {
        MessageId::Standard(id) if id <= 0x7FF => u32::from(id),
        other => {
            return Err(FromDbcError::NotStandardId {
                message,
                id: other.raw(),
            })
        }
    };
    if msg.size != 8 {
        return Err(FromDbcError::FrameSize {
            message,
            size: msg.size,
        });
    }
    if let Some(extra) = msg
        .signals
        .iter()
        .find(|s| !specs.iter().any(|spec| spec.name == s.name))
    {
        return Err(FromDbcError::UnexpectedSignal {
            message,
            signal: extra.name.clone(),
        });
    }

    let mut signals = [SignalLayout::EMPTY; MAX_SIGNALS];
    for (slot, spec) in signals.iter_mut().zip(specs) {
        let signal = spec.name;
        let mut found = msg.signals.iter().filter(|s| s.name == signal);
        let dbc_signal = found
            .next()
            .ok_or(FromDbcError::MissingSignal { message, signal })?;
        if found.next().is_some() {
            return Err(FromDbcError::DuplicateSignal { message, signal });
        }
        *slot = build_signal(dbc, msg.id, message, spec, dbc_signal)?;
    }
    let count = specs.len();
    let mut by_start: Vec<&SignalLayout> = signals[..count].iter().collect();
    by_start.sort_by_key(|s| s.start);
    for pair in by_start.windows(2) {
        if pair[0].overlaps(pair[1]) {
            return Err(FromDbcError::Overlap {
                message,
                first: pair[0].name,
                second: pair[1].name,
            });
        }
    }

    let period_s = match dbc.resolved_message_attribute(msg.id, CYCLE_TIME_ATTRIBUTE) {
        Some(AttributeValue::Uint(ms)) if *ms > 0 => Some(*ms as f64 / 1000.0),
        Some(AttributeValue::Int(ms)) if *ms > 0 => Some(*ms as f64 / 1000.0),
        Some(AttributeValue::Double(ms)) if *ms > 0.0 => Some(*ms / 1000.0),
        _ => None,
    };

    Ok(MessageLayout {
        kind,
        id,
        size: 8,
        period_s,
        signals,
        count,
    })
}

fn numeric(value: NumericValue) -> f64 {
    match value {
        NumericValue::Uint(v) => v as f64,
        NumericValue::Int(v) => v as f64,
        NumericValue::Double(v) => v,
    }
}

/// A DBC bound in raw steps, rounded inwards unless it sits on a step already (to within the
/// decimal rounding of the DBC's numbers).
fn raw_bound(steps: f64, inward: fn(f64) -> f64) -> f64 {
    let nearest = steps.round();
    if (steps - nearest).abs() < 1e-6 {
        nearest
    } else {
        inward(steps)
    }
}

fn build_signal(
    dbc: &Dbc,
    msg_id: MessageId,
    message: &'static str,
    spec: &SignalSpec,
    s: &Signal,
) -> Result<SignalLayout, FromDbcError> {
    let signal = spec.name;
    if s.byte_order != ByteOrder::LittleEndian {
        return Err(FromDbcError::BigEndian { message, signal });
    }
    if s.multiplexer_indicator != MultiplexIndicator::Plain {
        return Err(FromDbcError::Multiplexed { message, signal });
    }
    if s.size == 0 || s.size > MAX_BITS {
        return Err(FromDbcError::UnsupportedWidth {
            message,
            signal,
            bits: s.size,
        });
    }
    if s.start_bit + s.size > 64 {
        return Err(FromDbcError::OutsideFrame { message, signal });
    }
    let (start, bits) = (s.start_bit as u8, s.size as u8);
    let signed = s.value_type == ValueType::Signed;
    let (factor, offset) = (s.factor, s.offset);
    if !(factor.is_finite() && factor > 0.0 && offset.is_finite()) {
        return Err(FromDbcError::Scaling { message, signal });
    }
    let (bits_min, bits_max) = if signed {
        (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1)
    } else {
        (0, (1i64 << bits) - 1)
    };
    let (min, max) = (numeric(s.min), numeric(s.max));
    let (raw_min, raw_max) = if min == 0.0 && max == 0.0 {
        // DBC convention: [0|0] states no range; the bits are the range.
        (bits_min, bits_max)
    } else {
        let lo = raw_bound((min - offset) / factor, f64::ceil);
        let hi = raw_bound((max - offset) / factor, f64::floor);
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return Err(FromDbcError::Scaling { message, signal });
        }
        (
            (lo.max(bits_min as f64) as i64),
            (hi.min(bits_max as f64) as i64),
        )
    };
    if raw_min > raw_max {
        return Err(FromDbcError::Scaling { message, signal });
    }
    let plain = !signed && factor == 1.0 && offset == 0.0;
    let full = raw_min == bits_min && raw_max == bits_max;
    let shape = |expected: &'static str| FromDbcError::Shape {
        message,
        signal,
        expected,
    };
    let role = match spec.expect {
        Expect::Scaled(flag) => Role::Scaled(flag),
        Expect::Wrapping(flag) => {
            if signed || !full {
                return Err(shape(
                    "unsigned with a [min|max] range spanning all its bits (it counts modulo it)",
                ));
            }
            Role::Wrapping(flag)
        }
        Expect::Integer(width) => {
            if !(plain && full && bits == width) {
                return Err(shape(match width {
                    4 => "an unsigned 4-bit integer with factor 1, offset 0 and its full range",
                    8 => "an unsigned 8-bit integer with factor 1, offset 0 and its full range",
                    _ => "an unsigned 16-bit integer with factor 1, offset 0 and its full range",
                }));
            }
            Role::Integer
        }
        Expect::Counter => {
            if !(plain && full && bits == COUNTER_BITS) {
                return Err(shape(
                    "a 4-bit unsigned alive counter with factor 1, offset 0 and range [0|15]",
                ));
            }
            Role::Counter
        }
        Expect::Crc => {
            if !(plain && full && bits == 8 && start == CRC_START) {
                return Err(shape(
                    "an 8-bit unsigned CRC filling byte 7 (start bit 56, factor 1, offset 0)",
                ));
            }
            Role::Crc
        }
        Expect::Enum(table) => {
            if !(plain && bits <= 8) {
                return Err(shape(
                    "an unsigned enumeration of at most 8 bits with factor 1 and offset 0",
                ));
            }
            Role::Enum(value_map(
                dbc, msg_id, message, signal, table, raw_min, raw_max,
            )?)
        }
    };
    Ok(SignalLayout {
        name: signal,
        start,
        bits,
        signed,
        factor,
        offset,
        raw_min,
        raw_max,
        role,
    })
}

fn value_map(
    dbc: &Dbc,
    msg_id: MessageId,
    message: &'static str,
    signal: &'static str,
    table: EnumTable,
    raw_min: i64,
    raw_max: i64,
) -> Result<ValueMap, FromDbcError> {
    let entries = dbc
        .value_descriptions_for_signal(msg_id, signal)
        .ok_or(FromDbcError::MissingValueTable { message, signal })?;
    if let Some(unknown) = entries
        .iter()
        .find(|e| !table.names().contains(&e.description.as_str()))
    {
        return Err(FromDbcError::UnexpectedValue {
            message,
            signal,
            value: unknown.description.clone(),
            raw: unknown.id,
        });
    }
    let names = table.names();
    let mut map = ValueMap {
        raw: [0; MAX_VALUES],
        count: names.len() as u8,
    };
    for (i, &value) in names.iter().enumerate() {
        let mut found = entries.iter().filter(|e| e.description == value);
        let entry = found.next().ok_or(FromDbcError::MissingValue {
            message,
            signal,
            value,
        })?;
        if found.next().is_some() || entries.iter().filter(|e| e.id == entry.id).count() > 1 {
            return Err(FromDbcError::AmbiguousValue {
                message,
                signal,
                value,
            });
        }
        if !(raw_min..=raw_max).contains(&entry.id) {
            return Err(FromDbcError::ValueOutOfRange {
                message,
                signal,
                value,
                raw: entry.id,
            });
        }
        // In range of an unsigned signal of at most 8 bits, so it fits.
        map.raw[i] = entry.id as u8;
    }
    Ok(map)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Bit for bit, but for NaN, which stays a NaN (`round` may quiet a signalling one).
    fn same_as_round(x: f64) -> bool {
        if x.is_nan() {
            return round_half_away(x).is_nan();
        }
        round_half_away(x).to_bits() == x.round().to_bits()
    }

    #[test]
    fn rounding_is_f64_round_bit_for_bit_at_the_edges() {
        let two_52 = 4_503_599_627_370_496.0_f64;
        let mut xs = vec![
            0.0,
            0.5,
            1.5,
            2.5,
            0.49999999999999994,
            0.5000000000000001,
            1.0 - f64::EPSILON / 2.0,
            f64::MIN_POSITIVE,
            5e-324,
            two_52 - 0.5,
            two_52 - 1.5,
            two_52,
            two_52 + 1.0,
            2.0 * two_52,
            i64::MAX as f64,
            f64::MAX,
            f64::INFINITY,
            f64::NAN,
        ];
        for i in 0..2000 {
            xs.push(f64::from(i) * 0.25 - 250.0);
            xs.push(f64::from(i) * 0.1 - 100.0);
        }
        for x in xs {
            assert!(same_as_round(x), "{x:e}");
            assert!(same_as_round(-x), "{:e}", -x);
            let (up, down) = (
                f64::from_bits(x.to_bits() + 1),
                f64::from_bits(x.to_bits().max(1) - 1),
            );
            assert!(same_as_round(up) && same_as_round(down), "{x:e}");
        }
        assert!(round_half_away(-0.3).is_sign_negative());
        assert!(round_half_away(f64::NAN).is_nan());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]

        #[test]
        fn rounding_is_f64_round_bit_for_bit(bits in any::<u64>(), x in -1e7..1e7f64) {
            prop_assert!(same_as_round(f64::from_bits(bits)));
            prop_assert!(same_as_round(x));
        }
    }

    #[test]
    fn field_indices_point_at_the_named_signals() {
        let at = |kind: MessageKind, i: usize| SPECS[kind.index()][i].name;
        use MessageKind as K;
        assert_eq!(at(K::CurrentCommand, field::SLIP), "Slip");
        assert_eq!(at(K::CurrentCommand, field::ID), "Id");
        assert_eq!(at(K::CurrentCommand, field::IQ), "Iq");
        assert_eq!(at(K::SpeedFeedback, field::SPEED), "Speed");
        assert_eq!(at(K::SpeedFeedback, field::PLANT_TIME), "PlantTime");
        for kind in [K::ControllerStatus, K::PlantStatus] {
            assert_eq!(at(kind, field::STATE), "State");
            assert_eq!(at(kind, field::FAULT), "FaultCode");
            assert_eq!(at(kind, field::CRC_ERRORS), "CrcErrors");
            assert_eq!(at(kind, field::LOST_FRAMES), "LostFrames");
            assert_eq!(at(kind, field::TIMEOUTS), "Timeouts");
            assert_eq!(at(kind, field::OVERRUNS), "Overruns");
        }
        assert_eq!(at(K::RigControl, field::COMMAND), "Command");
        assert_eq!(at(K::RigControl, field::RUN_ID), "RunId");
        assert_eq!(at(K::RigControl, field::TIME_SCALE), "TimeScale");
        for kind in MessageKind::ALL {
            let specs = SPECS[kind.index()];
            assert!(specs.len() <= MAX_SIGNALS);
            assert!(matches!(specs[specs.len() - 2].expect, Expect::Counter));
            assert!(matches!(specs[specs.len() - 1].expect, Expect::Crc));
        }
    }

    #[test]
    fn signed_extract_and_insert_round_trip() {
        let layout = SignalLayout {
            name: "x",
            start: 5,
            bits: 12,
            signed: true,
            raw_min: -2048,
            raw_max: 2047,
            ..SignalLayout::EMPTY
        };
        for raw in [-2048, -1, 0, 1, 2047] {
            let mut payload = u64::MAX;
            layout.insert(&mut payload, raw);
            assert_eq!(layout.extract(payload), raw);
            // Bits outside the signal are untouched.
            assert_eq!(payload | (0xFFF << 5), u64::MAX);
        }
    }
}
