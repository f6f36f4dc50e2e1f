//! Any device's DBC, encoded and decoded generically: the message sets of devices the rig did
//! not write (an inverter, a controller under test), as real device files lay them out.
//!
//! [`crate::codec::Codec`] is the rig's own message set, checked against what the code expects
//! of each signal. This module takes any DBC and supports what device files use:
//!
//! - standard 11-bit and extended 29-bit identifiers;
//! - Intel (little-endian, `@1`) and Motorola (big-endian, `@0`) signals: an Intel signal's start
//!   bit is its least significant bit, a Motorola signal's its most significant bit, both in the
//!   DBC's numbering (bit `8·k + j` is bit `j` of byte `k`, 0 its least significant);
//! - unsigned and signed (two's complement) integers, and IEEE floats (`SIG_VALTYPE_` 1, 32 bits,
//!   and 2, 64 bits);
//! - the linear scaling `physical = raw · factor + offset`, `[min|max]` and the unit;
//! - simple multiplexing: one multiplexor switch (`M`) per message and signals present only for
//!   one switch value (`m3`);
//! - value tables (`VAL_`): the label of a raw value.
//!
//! What it does not support it refuses when the file is read, naming the message and signal:
//! frames longer than 8 bytes (CAN FD), extended multiplexing (`SG_MUL_VAL_`, a multiplexed
//! multiplexor), a signal that does not fit its frame, a float whose length is not its type's.
//! Building is done once; encoding and decoding then touch only plain data and allocate nothing.

use can_dbc::{
    ByteOrder, Dbc, MessageId, MultiplexIndicator, NumericValue, SignalExtendedValueType, ValueType,
};

/// A DBC that cannot be used, with the message and signal it is about.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DbcError {
    /// The text is not a DBC.
    #[error("cannot parse the DBC: {0}")]
    Parse(String),
    /// A message or signal the module cannot represent faithfully.
    #[error("message {message}{}: {reason}", signal.as_ref().map(|s| format!(", signal {s}")).unwrap_or_default())]
    Unsupported {
        /// The message's name.
        message: String,
        /// The signal's name, when it is about one.
        signal: Option<String>,
        /// What is not supported, and why.
        reason: String,
    },
}

/// How a signal's bits read as a number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignalKind {
    /// An unsigned integer.
    Unsigned,
    /// A two's-complement signed integer.
    Signed,
    /// An IEEE 754 single (32 bits).
    Float32,
    /// An IEEE 754 double (64 bits).
    Float64,
}

/// The order of a signal's bits in the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Little-endian (`@1`): the start bit is the least significant bit.
    Intel,
    /// Big-endian (`@0`): the start bit is the most significant bit.
    Motorola,
}

/// When a signal is present in its frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Presence {
    /// Always.
    Always,
    /// Always: it is the message's multiplexor switch.
    Switch,
    /// Only when the switch reads this raw value.
    When(u64),
}

/// One signal of a device's message.
#[derive(Debug, Clone, PartialEq)]
pub struct DbcSignal {
    /// Its name in the DBC.
    pub name: String,
    /// The shift that brings it to bit 0 of the frame's 64-bit word (little-endian word for
    /// Intel, big-endian for Motorola).
    shift: u32,
    /// Its length in bits, 1 to 64.
    pub size: u32,
    /// Its bit order.
    pub order: Order,
    /// How its bits read.
    pub kind: SignalKind,
    /// `physical = raw · factor + offset`.
    pub factor: f64,
    /// See `factor`.
    pub offset: f64,
    /// The DBC's stated minimum (physical).
    pub min: f64,
    /// The DBC's stated maximum (physical).
    pub max: f64,
    /// The unit.
    pub unit: String,
    /// When it is in the frame.
    pub presence: Presence,
    /// Its value table: raw value and label.
    pub labels: Vec<(i64, String)>,
}

/// Why a value could not be encoded exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EncodeError {
    /// NaN or infinite.
    NotFinite,
    /// The value's raw number lies outside what the signal's bits hold (the range is the
    /// physical one those bits can carry).
    OutOfRange {
        /// The lowest value the signal can carry.
        lo: f64,
        /// The highest.
        hi: f64,
    },
}

impl std::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EncodeError::NotFinite => f.write_str("not a finite number"),
            EncodeError::OutOfRange { lo, hi } => {
                write!(f, "outside what the signal's bits carry, [{lo}, {hi}]")
            }
        }
    }
}

impl std::error::Error for EncodeError {}

fn mask(size: u32) -> u64 {
    if size >= 64 {
        u64::MAX
    } else {
        (1u64 << size) - 1
    }
}

impl DbcSignal {
    fn word(&self, data: &[u8; 8]) -> u64 {
        match self.order {
            Order::Intel => u64::from_le_bytes(*data),
            Order::Motorola => u64::from_be_bytes(*data),
        }
    }

    fn put_word(&self, w: u64, data: &mut [u8; 8]) {
        *data = match self.order {
            Order::Intel => w.to_le_bytes(),
            Order::Motorola => w.to_be_bytes(),
        };
    }

    /// The signal's bits in `data`, as an unsigned number.
    pub fn raw_bits(&self, data: &[u8; 8]) -> u64 {
        (self.word(data) >> self.shift) & mask(self.size)
    }

    /// The raw integer (sign-extended for a signed signal); floats give their bits unsigned.
    pub fn raw(&self, data: &[u8; 8]) -> i128 {
        let bits = self.raw_bits(data);
        match self.kind {
            SignalKind::Signed if self.size < 64 && bits >> (self.size - 1) & 1 == 1 => {
                i128::from(bits) - (1i128 << self.size)
            }
            SignalKind::Signed => i128::from(bits as i64),
            _ => i128::from(bits),
        }
    }

    /// The physical value in `data`.
    pub fn decode(&self, data: &[u8; 8]) -> f64 {
        let raw = match self.kind {
            SignalKind::Float32 => f64::from(f32::from_bits(self.raw_bits(data) as u32)),
            SignalKind::Float64 => f64::from_bits(self.raw_bits(data)),
            _ => self.raw(data) as f64,
        };
        raw * self.factor + self.offset
    }

    /// The label of the raw value in `data`, if its value table has one.
    pub fn label(&self, data: &[u8; 8]) -> Option<&str> {
        let raw = self.raw(data);
        self.labels
            .iter()
            .find(|(v, _)| i128::from(*v) == raw)
            .map(|(_, l)| l.as_str())
    }

    /// The raw value a label stands for.
    pub fn raw_of_label(&self, label: &str) -> Option<i64> {
        self.labels
            .iter()
            .find(|(_, l)| l == label)
            .map(|(v, _)| *v)
    }

    /// The lowest and highest raw integers its bits hold (floats: none).
    fn raw_range(&self) -> Option<(i128, i128)> {
        match self.kind {
            SignalKind::Unsigned => Some((0, i128::from(mask(self.size)))),
            SignalKind::Signed => {
                let half = 1i128 << (self.size - 1);
                Some((-half, half - 1))
            }
            SignalKind::Float32 | SignalKind::Float64 => None,
        }
    }

    /// The lowest and highest physical values its bits can carry (not the DBC's `[min|max]`,
    /// which a device may state more narrowly).
    pub fn carried_range(&self) -> (f64, f64) {
        let (a, b) = match self.raw_range() {
            Some((lo, hi)) => (lo as f64, hi as f64),
            None if self.kind == SignalKind::Float32 => (f64::from(f32::MIN), f64::from(f32::MAX)),
            None => (f64::MIN, f64::MAX),
        };
        let (a, b) = (a * self.factor + self.offset, b * self.factor + self.offset);
        (a.min(b), a.max(b))
    }

    /// The raw number `value` encodes to (rounded to the nearest, ties away from zero).
    fn raw_for(&self, value: f64) -> Result<u64, EncodeError> {
        if !value.is_finite() {
            return Err(EncodeError::NotFinite);
        }
        let scaled = (value - self.offset) / self.factor;
        let out_of_range = || {
            let (lo, hi) = self.carried_range();
            EncodeError::OutOfRange { lo, hi }
        };
        match self.kind {
            SignalKind::Float32 => {
                let f = scaled as f32;
                if f.is_finite() {
                    Ok(u64::from(f.to_bits()))
                } else {
                    Err(out_of_range())
                }
            }
            SignalKind::Float64 => Ok(scaled.to_bits()),
            _ => {
                let (lo, hi) = self.raw_range().expect("an integer signal");
                let r = scaled.round();
                if !(r >= lo as f64 && r <= hi as f64) {
                    return Err(out_of_range());
                }
                Ok((r as i128 as u64) & mask(self.size))
            }
        }
    }

    /// Writes `value` into `data`, leaving every other bit as it was.
    pub fn encode(&self, value: f64, data: &mut [u8; 8]) -> Result<(), EncodeError> {
        let raw = self.raw_for(value)?;
        self.put_raw(raw, data);
        Ok(())
    }

    /// Writes the raw bits `raw` (its low `size` bits) into `data`.
    pub fn put_raw(&self, raw: u64, data: &mut [u8; 8]) {
        let m = mask(self.size) << self.shift;
        let w = (self.word(data) & !m) | ((raw << self.shift) & m);
        self.put_word(w, data);
    }

    /// The byte it fills whole in a frame of `len` bytes, if it is exactly one byte on a byte
    /// boundary (as a checksum must be).
    pub fn whole_byte(&self, len: u8) -> Option<usize> {
        if self.size != 8 {
            return None;
        }
        let mut probe = [0u8; 8];
        self.put_raw(0xFF, &mut probe);
        let byte = probe.iter().position(|&b| b == 0xFF)?;
        (byte < usize::from(len) && probe.iter().filter(|&&b| b != 0).count() == 1).then_some(byte)
    }

    /// Whether `value` encodes within the signal's bits.
    pub fn carries(&self, value: f64) -> bool {
        self.raw_for(value).is_ok()
    }
}

/// A classic frame of a device's message set: what goes on the device's bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DbcFrame {
    /// The identifier (11 or 29 bits).
    pub id: u32,
    /// Whether it is extended.
    pub extended: bool,
    /// Its length (0 to 8).
    pub len: u8,
    /// Its bytes, zero beyond `len`: the form [`DbcSignal`] and [`DbcMessage`] read and write.
    pub data: [u8; 8],
}

impl DbcFrame {
    /// A frame of `payload` (none if it is longer than 8 bytes).
    pub fn from_payload(id: u32, extended: bool, payload: &[u8]) -> Option<Self> {
        let len = u8::try_from(payload.len()).ok().filter(|&n| n <= 8)?;
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Some(DbcFrame {
            id,
            extended,
            len,
            data,
        })
    }

    /// Its bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// Writes the checksum `algorithm` computes over `data_id` and the other bytes into byte
    /// `byte` (nothing if the frame is too short to have it).
    pub fn stamp_checksum(&mut self, algorithm: ChecksumAlgorithm, data_id: &[u8], byte: usize) {
        if byte < usize::from(self.len) {
            self.data[byte] = algorithm.compute(data_id, self.payload(), byte);
        }
    }

    /// Whether byte `byte` holds the checksum `algorithm` computes over `data_id` and the other
    /// bytes.
    pub fn checksum_ok(&self, algorithm: ChecksumAlgorithm, data_id: &[u8], byte: usize) -> bool {
        byte < usize::from(self.len)
            && self.data[byte] == algorithm.compute(data_id, self.payload(), byte)
    }
}

/// A checksum over a frame's bytes other than the checksum's own, in order, after a data id
/// that is never sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChecksumAlgorithm {
    /// CRC-8 SAE J1850 (0x1D, init 0xFF, final XOR 0xFF).
    Crc8J1850,
    /// The low byte of the sum.
    Sum8,
    /// The XOR.
    Xor8,
}

impl ChecksumAlgorithm {
    /// The checksum of `data_id` then `frame` without the byte at `skip`.
    pub fn compute(self, data_id: &[u8], frame: &[u8], skip: usize) -> u8 {
        let bytes = data_id.iter().copied().chain(
            frame
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != skip)
                .map(|(_, &b)| b),
        );
        match self {
            ChecksumAlgorithm::Crc8J1850 => {
                let mut d = crate::crc::crc8_digest();
                for b in bytes {
                    d.update(&[b]);
                }
                d.finalize()
            }
            ChecksumAlgorithm::Sum8 => bytes.fold(0u8, |a, b| a.wrapping_add(b)),
            ChecksumAlgorithm::Xor8 => bytes.fold(0u8, |a, b| a ^ b),
        }
    }
}

/// One message of a device's DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct DbcMessage {
    /// Its name in the DBC.
    pub name: String,
    /// The identifier: 11 bits, or 29 with `extended`.
    pub id: u32,
    /// Whether the identifier is extended (29-bit).
    pub extended: bool,
    /// The frame's length in bytes (0 to 8).
    pub len: u8,
    /// Its signals, in the file's order.
    pub signals: Vec<DbcSignal>,
    /// The position of the multiplexor switch in `signals`, if it has one.
    pub switch: Option<usize>,
}

impl DbcMessage {
    /// The signal named `name`.
    pub fn signal(&self, name: &str) -> Option<&DbcSignal> {
        self.signals.iter().find(|s| s.name == name)
    }

    /// Whether `signal` is present in the frame `data` (a multiplexed signal only for its
    /// switch value).
    pub fn is_present(&self, signal: &DbcSignal, data: &[u8; 8]) -> bool {
        match signal.presence {
            Presence::Always | Presence::Switch => true,
            Presence::When(v) => self
                .switch
                .is_some_and(|i| self.signals[i].raw_bits(data) == v),
        }
    }

    /// The signals present in `data`, each with its physical value.
    pub fn decode<'a>(&'a self, data: &'a [u8; 8]) -> impl Iterator<Item = (&'a DbcSignal, f64)> {
        self.signals
            .iter()
            .filter(|s| self.is_present(s, data))
            .map(|s| (s, s.decode(data)))
    }
}

/// A device's message set, read from its DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct DbcDatabase {
    /// Its messages, in the file's order.
    pub messages: Vec<DbcMessage>,
}

fn number(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

impl DbcDatabase {
    /// Reads a DBC's text.
    pub fn from_dbc(text: &str) -> Result<Self, DbcError> {
        let dbc = Dbc::try_from(text).map_err(|e| DbcError::Parse(e.to_string()))?;
        let mut messages = Vec::with_capacity(dbc.messages.len());
        for m in &dbc.messages {
            messages.push(read_message(&dbc, m)?);
        }
        if let Some(x) = dbc.extended_multiplex.first() {
            let message = dbc
                .messages
                .iter()
                .find(|m| m.id == x.message_id)
                .map_or_else(|| format!("{:?}", x.message_id), |m| m.name.clone());
            return Err(DbcError::Unsupported {
                message,
                signal: Some(x.signal_name.clone()),
                reason: "extended multiplexing (SG_MUL_VAL_) is not supported".into(),
            });
        }
        Ok(DbcDatabase { messages })
    }

    /// The message named `name`.
    pub fn message(&self, name: &str) -> Option<&DbcMessage> {
        self.messages.iter().find(|m| m.name == name)
    }

    /// The message with identifier `id` (`extended`: 29-bit).
    pub fn by_id(&self, id: u32, extended: bool) -> Option<&DbcMessage> {
        self.messages
            .iter()
            .find(|m| m.id == id && m.extended == extended)
    }
}

fn read_message(dbc: &Dbc, m: &can_dbc::Message) -> Result<DbcMessage, DbcError> {
    let unsupported = |signal: Option<&str>, reason: String| DbcError::Unsupported {
        message: m.name.clone(),
        signal: signal.map(String::from),
        reason,
    };
    let (id, extended) = match m.id {
        MessageId::Standard(id) if id <= 0x7FF => (u32::from(id), false),
        MessageId::Extended(id) if id <= 0x1FFF_FFFF => (id, true),
        other => {
            return Err(unsupported(
                None,
                format!("identifier {other:?} does not fit its format"),
            ))
        }
    };
    if m.size > 8 {
        return Err(unsupported(
            None,
            format!(
                "{} bytes: frames longer than 8 bytes (CAN FD) are not supported",
                m.size
            ),
        ));
    }
    let mut signals = Vec::with_capacity(m.signals.len());
    let mut switch = None;
    for s in &m.signals {
        let fail = |reason: String| unsupported(Some(&s.name), reason);
        let size = u32::try_from(s.size)
            .ok()
            .filter(|n| (1..=64).contains(n))
            .ok_or_else(|| fail(format!("length {} bits is not 1 to 64", s.size)))?;
        let bits = 8 * u32::from(m.size as u8);
        let start = u32::try_from(s.start_bit).unwrap_or(u32::MAX);
        let (order, shift) = match s.byte_order {
            ByteOrder::LittleEndian => {
                if start.checked_add(size).is_none_or(|end| end > bits) {
                    return Err(fail(format!(
                        "bits {start}..{} lie beyond the frame's {} bytes",
                        start.saturating_add(size),
                        m.size
                    )));
                }
                (Order::Intel, start)
            }
            ByteOrder::BigEndian => {
                // In the big-endian word, bit 0 of the frame's numbering (byte 0's least
                // significant) sits at position 56; the start bit is the MSB.
                let msb = if start < 64 {
                    (7 - start / 8) * 8 + start % 8
                } else {
                    u32::MAX
                };
                // The frame occupies the top `bits` bits of the big-endian word.
                let lsb = msb.checked_sub(size - 1);
                match lsb {
                    Some(lsb) if msb != u32::MAX && lsb >= 64 - bits => (Order::Motorola, lsb),
                    _ => {
                        return Err(fail(format!(
                            "a Motorola signal of {size} bits from bit {start} does not fit the frame's {} bytes",
                            m.size
                        )))
                    }
                }
            }
        };
        let ext = dbc.extended_value_type_for_signal(m.id, &s.name);
        let kind = match (ext, s.value_type) {
            (Some(SignalExtendedValueType::IEEEfloat32Bit), _) => SignalKind::Float32,
            (Some(SignalExtendedValueType::IEEEdouble64bit), _) => SignalKind::Float64,
            (_, ValueType::Signed) => SignalKind::Signed,
            (_, ValueType::Unsigned) => SignalKind::Unsigned,
        };
        match (kind, size) {
            (SignalKind::Float32, 32) | (SignalKind::Float64, 64) => {}
            (SignalKind::Float32 | SignalKind::Float64, n) => {
                return Err(fail(format!(
                    "a {} float of {n} bits",
                    if kind == SignalKind::Float32 {
                        "32-bit"
                    } else {
                        "64-bit"
                    }
                )))
            }
            _ => {}
        }
        if !(s.factor.is_finite() && s.factor != 0.0 && s.offset.is_finite()) {
            return Err(fail(format!(
                "scaling ({}, {}) is not a finite non-zero factor and a finite offset",
                s.factor, s.offset
            )));
        }
        let presence = match s.multiplexer_indicator {
            MultiplexIndicator::Plain => Presence::Always,
            MultiplexIndicator::Multiplexor => {
                if switch.is_some() {
                    return Err(fail("a second multiplexor switch in one message".into()));
                }
                switch = Some(signals.len());
                Presence::Switch
            }
            MultiplexIndicator::MultiplexedSignal(v) => Presence::When(v),
            MultiplexIndicator::MultiplexorAndMultiplexedSignal(_) => {
                return Err(fail(
                    "a multiplexed multiplexor (extended multiplexing) is not supported".into(),
                ))
            }
        };
        let labels = dbc
            .value_descriptions_for_signal(m.id, &s.name)
            .map(|v| v.iter().map(|d| (d.id, d.description.clone())).collect())
            .unwrap_or_default();
        signals.push(DbcSignal {
            name: s.name.clone(),
            shift,
            size,
            order,
            kind,
            factor: s.factor,
            offset: s.offset,
            min: number(&s.min),
            max: number(&s.max),
            unit: s.unit.clone(),
            presence,
            labels,
        });
    }
    if switch.is_none() {
        if let Some(s) = signals
            .iter()
            .find(|s| matches!(s.presence, Presence::When(_)))
        {
            return Err(unsupported(
                Some(&s.name),
                "multiplexed, but the message has no multiplexor switch".into(),
            ));
        }
    }
    Ok(DbcMessage {
        name: m.name.clone(),
        id,
        extended,
        len: m.size as u8,
        signals,
        switch,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEVICE: &str = r#"VERSION ""

BS_:

BU_: INV RIG

BO_ 2566834433 InvStatus: 8 INV
 SG_ Page M : 7|4@0+ (1,0) [0|15] "" RIG
 SG_ State m0 : 3|4@0+ (1,0) [0|15] "" RIG
 SG_ Speed m0 : 15|16@0- (0.5,0) [-16384|16383.5] "rpm" RIG
 SG_ Temp m1 : 15|8@0+ (1,-40) [-40|215] "degC" RIG
 SG_ Volt m1 : 23|32@0- (1,0) [-1e9|1e9] "V" RIG

BO_ 291 InvCommand: 8 RIG
 SG_ Torque : 0|16@1- (0.01,0) [-327.68|327.67] "Nm" INV
 SG_ Flux : 16|32@1- (1,0) [0|10] "A" INV
 SG_ Enable : 48|1@1+ (1,0) [0|1] "" INV

VAL_ 2566834433 State 0 "Off" 1 "Ready" 2 "Running" 15 "Fault" ;
SIG_VALTYPE_ 291 Flux : 1;
"#;

    fn db() -> DbcDatabase {
        DbcDatabase::from_dbc(DEVICE).unwrap()
    }

    #[test]
    fn extended_ids_and_lengths_are_read() {
        let db = db();
        let st = db.message("InvStatus").unwrap();
        assert!(st.extended);
        assert_eq!(st.id, 2566834433 & 0x1FFF_FFFF);
        assert!(db.by_id(st.id, true).is_some());
        assert!(db.by_id(st.id, false).is_none());
        let cmd = db.message("InvCommand").unwrap();
        assert_eq!((cmd.id, cmd.extended, cmd.len), (291, false, 8));
        assert_eq!(cmd.signal("Flux").unwrap().kind, SignalKind::Float32);
    }

    /// Motorola bits by hand: `Speed` starts at bit 15 (byte 1's MSB) and runs 16 bits, so it
    /// is bytes 1..=2 big-endian; `Page` is the high nibble of byte 0, `State` the low one.
    #[test]
    fn motorola_signals_sit_where_the_dbc_numbering_puts_them() {
        let db = db();
        let st = db.message("InvStatus").unwrap();
        let data = [0x02, 0xFF, 0x38, 0, 0, 0, 0, 0];
        let v: Vec<(&str, f64)> = st
            .decode(&data)
            .map(|(s, v)| (s.name.as_str(), v))
            .collect();
        assert_eq!(v, [("Page", 0.0), ("State", 2.0), ("Speed", -100.0)]);
        assert_eq!(st.signal("State").unwrap().label(&data), Some("Running"));
        let mut out = [0u8; 8];
        st.signal("Page").unwrap().encode(0.0, &mut out).unwrap();
        st.signal("State").unwrap().encode(2.0, &mut out).unwrap();
        st.signal("Speed")
            .unwrap()
            .encode(-100.0, &mut out)
            .unwrap();
        assert_eq!(out, data);
        // Page 1: the other set of signals.
        let data = [0x10, 0x41, 0xFF, 0xFF, 0xFF, 0xFE, 0, 0];
        let v: Vec<(&str, f64)> = st
            .decode(&data)
            .map(|(s, v)| (s.name.as_str(), v))
            .collect();
        assert_eq!(v, [("Page", 1.0), ("Temp", 25.0), ("Volt", -2.0)]);
    }

    #[test]
    fn intel_signed_and_float_signals_round_trip() {
        let db = db();
        let cmd = db.message("InvCommand").unwrap();
        let mut data = [0u8; 8];
        cmd.signal("Torque")
            .unwrap()
            .encode(-1.5, &mut data)
            .unwrap();
        cmd.signal("Flux").unwrap().encode(3.25, &mut data).unwrap();
        cmd.signal("Enable")
            .unwrap()
            .encode(1.0, &mut data)
            .unwrap();
        assert_eq!(&data[..2], &(-150i16).to_le_bytes());
        assert_eq!(&data[2..6], &3.25f32.to_le_bytes());
        assert_eq!(data[6], 1);
        let v: Vec<f64> = cmd.decode(&data).map(|(_, v)| v).collect();
        assert_eq!(v, [-1.5, 3.25, 1.0]);
    }

    #[test]
    fn a_device_frame_carries_its_checksum_in_the_byte_of_its_signal() {
        let db = db();
        let st = db.message("InvStatus").unwrap();
        // Speed (bytes 1..=2) is no whole byte; Temp (byte 1 alone, 8 bits) is.
        assert_eq!(st.signal("Speed").unwrap().whole_byte(8), None);
        assert_eq!(st.signal("Temp").unwrap().whole_byte(8), Some(1));
        assert_eq!(
            st.signal("Temp").unwrap().whole_byte(1),
            None,
            "beyond a 1-byte frame"
        );
        let mut f = DbcFrame::from_payload(st.id, true, &[1, 0, 3, 4, 5, 6, 7, 8]).unwrap();
        f.stamp_checksum(ChecksumAlgorithm::Sum8, &[0x10], 1);
        assert_eq!(f.data[1], 0x10 + 1 + 3 + 4 + 5 + 6 + 7 + 8);
        assert!(f.checksum_ok(ChecksumAlgorithm::Sum8, &[0x10], 1));
        assert!(
            !f.checksum_ok(ChecksumAlgorithm::Sum8, &[0x11], 1),
            "the data id counts"
        );
        assert!(!f.checksum_ok(ChecksumAlgorithm::Xor8, &[0x10], 1));
        assert_eq!(
            ChecksumAlgorithm::Crc8J1850.compute(&[0xAA], &[1, 2, 0xFF], 2),
            crate::crc8_j1850(&[0xAA, 1, 2])
        );
        assert!(
            DbcFrame::from_payload(1, false, &[0; 9]).is_none(),
            "9 bytes"
        );
        assert_eq!(
            DbcFrame::from_payload(1, false, &[7; 3]).unwrap().payload(),
            &[7; 3]
        );
    }

    #[test]
    fn values_the_bits_cannot_carry_are_refused() {
        let db = db();
        let t = db.message("InvCommand").unwrap().signal("Torque").unwrap();
        assert_eq!(t.carried_range(), (-327.68, 327.67));
        let mut data = [0u8; 8];
        assert!(matches!(
            t.encode(400.0, &mut data),
            Err(EncodeError::OutOfRange { .. })
        ));
        assert_eq!(t.encode(f64::NAN, &mut data), Err(EncodeError::NotFinite));
        assert_eq!(data, [0; 8], "nothing written");
        assert!(t.carries(327.67) && !t.carries(327.68));
    }

    #[test]
    fn what_cannot_be_represented_is_refused_with_the_message_and_signal() {
        let cases = [
            (
                DEVICE.replace("InvCommand: 8", "InvCommand: 12"),
                "message InvCommand: 12 bytes: frames longer than 8 bytes (CAN FD) are not supported",
            ),
            (
                DEVICE.replace(" SG_ Enable : 48|1@1+", " SG_ Enable : 63|2@1+"),
                "message InvCommand, signal Enable: bits 63..65 lie beyond the frame's 8 bytes",
            ),
            (
                DEVICE.replace(" SG_ Volt m1 : 23|32@0-", " SG_ Volt m1 : 55|32@0-"),
                "message InvStatus, signal Volt: a Motorola signal of 32 bits from bit 55 does not fit the frame's 8 bytes",
            ),
            (
                DEVICE.replace("SIG_VALTYPE_ 291 Flux : 1;", "SIG_VALTYPE_ 291 Torque : 1;"),
                "message InvCommand, signal Torque: a 32-bit float of 16 bits",
            ),
            (
                DEVICE.replace(" SG_ Page M :", " SG_ Page :"),
                "message InvStatus, signal State: multiplexed, but the message has no multiplexor switch",
            ),
        ];
        for (text, want) in cases {
            let e = DbcDatabase::from_dbc(&text).unwrap_err();
            assert_eq!(e.to_string(), want);
        }
    }
}
