//! Encoding physical messages into frames and decoding frames back, with the layout of the DBC.
//!
//! This is the one place where SI values become fixed-point integers. Encoding divides by the
//! signal's factor, rounds to the nearest step and clamps to the signal's range, so a value out of
//! range is sent as the nearest end of the range, never wrapped into a wrong one; which quantities
//! were clamped is returned as [`Saturated`]. Decoding multiplies back. Either way the work is a
//! few shifts and multiplies on a 64-bit word, using only the [`MessageLayout`]s read at start-up:
//! no allocation, no look-up in the DBC text, no panic on any frame.
//!
//! The codec knows nothing of the alive counter and the CRC beyond where they sit: an encoded
//! frame carries zeros there until an [`E2eSender`] stamps it, and decoding does not check them;
//! run a received frame through an [`E2eReceiver`] first.

use can_dbc::Dbc;

use crate::e2e::{E2eReceiver, E2eSender};
use crate::frame::Frame;
pub use crate::layout::Saturated;
use crate::layout::{self, field, FromDbcError, MessageLayout, Role, SignalLayout};
use crate::message::{
    CurrentCommand, Message, MessageKind, Node, NodeStatus, RigControl, SpeedFeedback, ValueTable,
};

/// The DBC file the crate ships, the single description of the message set.
pub const BUNDLED_DBC: &str = include_str!("../ifoc.dbc");

/// An encoded message: the frame (alive counter and CRC still zero) and what saturated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Encoded {
    /// The frame, ready for [`E2eSender::stamp`].
    pub frame: Frame,
    /// Quantities that were clamped to their range.
    pub saturated: Saturated,
}

/// Why a frame does not decode to a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The identifier belongs to no message of the set.
    #[error("unknown identifier {id:#x}")]
    UnknownId {
        /// The frame's identifier.
        id: u32,
    },
    /// The frame's length differs from the message's.
    #[error("frame {id:#x} has {len} bytes, expected 8")]
    WrongLength {
        /// The frame's identifier.
        id: u32,
        /// The frame's length field.
        len: u8,
    },
    /// A raw value lies outside the signal's `[min|max]` range.
    #[error("signal {signal} has raw value {raw}, outside its range")]
    OutOfRange {
        /// Name of the signal.
        signal: &'static str,
        /// The raw value received.
        raw: i64,
    },
    /// A raw value has no entry in the signal's `VAL_` table.
    #[error("signal {signal} has raw value {raw}, which names no value")]
    UnknownValue {
        /// Name of the signal.
        signal: &'static str,
        /// The raw value received.
        raw: i64,
    },
}

/// Encoder and decoder of the message set, built once from the DBC.
#[derive(Clone, Debug, PartialEq)]
pub struct Codec {
    layouts: [MessageLayout; 5],
}

impl Default for Codec {
    fn default() -> Self {
        Self::new()
    }
}

impl Codec {
    /// The codec of the DBC the crate ships ([`BUNDLED_DBC`]).
    ///
    /// # Panics
    ///
    /// Never in practice: the bundled file is fixed at compile time and a unit test builds it.
    pub fn new() -> Self {
        Self::from_dbc(BUNDLED_DBC).expect("the bundled ifoc.dbc describes the message set")
    }

    /// The alive counter of `frame`, read as a frame of message `kind`.
    pub fn alive_counter(&self, kind: MessageKind, frame: &Frame) -> u8 {
        self.layout(kind).counter().read(frame) as u8
    }

    /// The codec of a DBC text, checked against what the code expects of every message and signal.
    pub fn from_dbc(text: &str) -> Result<Self, FromDbcError> {
        let dbc = Dbc::try_from(text).map_err(|e| FromDbcError::Parse(e.to_string()))?;
        let layouts = [
            layout::build(&dbc, MessageKind::CurrentCommand)?,
            layout::build(&dbc, MessageKind::SpeedFeedback)?,
            layout::build(&dbc, MessageKind::ControllerStatus)?,
            layout::build(&dbc, MessageKind::PlantStatus)?,
            layout::build(&dbc, MessageKind::RigControl)?,
        ];
        for (i, a) in layouts.iter().enumerate() {
            if let Some(b) = layouts[i + 1..].iter().find(|b| b.id() == a.id()) {
                return Err(FromDbcError::DuplicateId {
                    first: a.name(),
                    second: b.name(),
                    id: a.id(),
                });
            }
        }
        Ok(Self { layouts })
    }

    /// The layout of a message.
    pub fn layout(&self, kind: MessageKind) -> &MessageLayout {
        &self.layouts[kind.index()]
    }

    /// The identifier of a message.
    pub fn id(&self, kind: MessageKind) -> u32 {
        self.layout(kind).id()
    }

    /// The message an identifier belongs to.
    pub fn kind_of(&self, id: u32) -> Option<MessageKind> {
        self.layouts.iter().find(|l| l.id() == id).map(|l| l.kind())
    }

    /// Period after which `SpeedFeedback.plant_time` wraps to 0 (s): 2²⁴ · 0.1 ms = 1677.7216 s
    /// with the bundled DBC.
    pub fn plant_time_period(&self) -> f64 {
        let s = self
            .layout(MessageKind::SpeedFeedback)
            .at(field::PLANT_TIME);
        (s.raw_max() - s.raw_min() + 1) as f64 * s.factor()
    }

    /// An E2E sender for a message, its alive counter starting at 0.
    pub fn sender(&self, kind: MessageKind) -> E2eSender {
        E2eSender::new(self.layout(kind))
    }

    /// An E2E receiver for a message that times out `timeout_s` seconds after its last good frame.
    pub fn receiver(&self, kind: MessageKind, timeout_s: f64) -> E2eReceiver {
        E2eReceiver::new(self.layout(kind), timeout_s)
    }

    /// Encodes a message; alive counter and CRC are left zero for [`E2eSender::stamp`].
    pub fn encode(&self, message: &Message) -> Encoded {
        let layout = self.layout(message.kind());
        let mut w = Writer {
            layout,
            payload: 0,
            saturated: Saturated::NONE,
        };
        match message {
            Message::CurrentCommand(c) => {
                w.quantity(field::SLIP, c.slip);
                w.quantity(field::ID, c.i_d);
                w.quantity(field::IQ, c.i_q);
            }
            Message::SpeedFeedback(f) => {
                w.quantity(field::SPEED, f.speed);
                w.quantity(field::PLANT_TIME, f.plant_time);
                w.integer(field::CMD_ECHO, f.cmd_echo.into());
            }
            Message::Status { status, .. } => {
                w.enumerated(field::STATE, status.state);
                w.enumerated(field::FAULT, status.fault);
                w.integer(field::CRC_ERRORS, status.crc_errors.into());
                w.integer(field::LOST_FRAMES, status.lost_frames.into());
                w.integer(field::TIMEOUTS, status.timeouts.into());
                w.integer(field::OVERRUNS, status.overruns.into());
            }
            Message::RigControl(r) => {
                w.enumerated(field::COMMAND, r.command);
                w.integer(field::RUN_ID, r.run_id.into());
                w.quantity(field::TIME_SCALE, r.time_scale);
            }
        }
        Encoded {
            frame: Frame {
                id: layout.id(),
                len: layout.size(),
                data: w.payload.to_le_bytes(),
            },
            saturated: w.saturated,
        }
    }

    /// Decodes a frame. Checks identifier, length and every signal's range, not the E2E fields.
    pub fn decode(&self, frame: &Frame) -> Result<Message, DecodeError> {
        let kind = self
            .kind_of(frame.id)
            .ok_or(DecodeError::UnknownId { id: frame.id })?;
        let layout = self.layout(kind);
        if frame.len != layout.size() {
            return Err(DecodeError::WrongLength {
                id: frame.id,
                len: frame.len,
            });
        }
        let r = Reader {
            layout,
            payload: u64::from_le_bytes(frame.data),
        };
        Ok(match kind {
            MessageKind::CurrentCommand => Message::CurrentCommand(CurrentCommand {
                slip: r.quantity(field::SLIP)?,
                i_d: r.quantity(field::ID)?,
                i_q: r.quantity(field::IQ)?,
            }),
            MessageKind::SpeedFeedback => Message::SpeedFeedback(SpeedFeedback {
                speed: r.quantity(field::SPEED)?,
                plant_time: r.quantity(field::PLANT_TIME)?,
                cmd_echo: r.integer(field::CMD_ECHO)?,
            }),
            MessageKind::ControllerStatus | MessageKind::PlantStatus => Message::Status {
                node: if kind == MessageKind::ControllerStatus {
                    Node::Controller
                } else {
                    Node::Plant
                },
                status: NodeStatus {
                    state: r.enumerated(field::STATE)?,
                    fault: r.enumerated(field::FAULT)?,
                    crc_errors: r.integer(field::CRC_ERRORS)?,
                    lost_frames: r.integer(field::LOST_FRAMES)?,
                    timeouts: r.integer(field::TIMEOUTS)?,
                    overruns: r.integer(field::OVERRUNS)?,
                },
            },
            MessageKind::RigControl => Message::RigControl(RigControl {
                command: r.enumerated(field::COMMAND)?,
                run_id: r.integer(field::RUN_ID)?,
                time_scale: r.quantity(field::TIME_SCALE)?,
            }),
        })
    }
}

/// Builds one payload.
struct Writer<'a> {
    layout: &'a MessageLayout,
    payload: u64,
    saturated: Saturated,
}

impl Writer<'_> {
    fn quantity(&mut self, index: usize, value: f64) {
        let s = self.layout.at(index);
        let (raw, clamped) = s.quantize(value);
        if clamped {
            self.saturated |= s.saturation_flag();
        }
        s.insert(&mut self.payload, raw);
    }

    fn integer(&mut self, index: usize, value: i64) {
        // Validated at start-up: the signal is exactly as wide as the field, so nothing clamps.
        let s = self.layout.at(index);
        s.insert(&mut self.payload, value.clamp(s.raw_min(), s.raw_max()));
    }

    fn enumerated<T: ValueTable>(&mut self, index: usize, value: T) {
        let s = self.layout.at(index);
        if let Role::Enum(map) = s.role {
            s.insert(
                &mut self.payload,
                map.raw(value.index()).map_or(0, i64::from),
            );
        }
    }
}

/// Reads one payload.
struct Reader<'a> {
    layout: &'a MessageLayout,
    payload: u64,
}

impl Reader<'_> {
    fn raw(&self, index: usize) -> Result<(&SignalLayout, i64), DecodeError> {
        let s = self.layout.at(index);
        let raw = s.extract(self.payload);
        if s.in_range(raw) {
            Ok((s, raw))
        } else {
            Err(DecodeError::OutOfRange {
                signal: s.name(),
                raw,
            })
        }
    }

    fn quantity(&self, index: usize) -> Result<f64, DecodeError> {
        let (s, raw) = self.raw(index)?;
        Ok(s.physical(raw))
    }

    fn integer<T: TryFrom<i64>>(&self, index: usize) -> Result<T, DecodeError> {
        let (s, raw) = self.raw(index)?;
        T::try_from(raw).map_err(|_| DecodeError::OutOfRange {
            signal: s.name(),
            raw,
        })
    }

    fn enumerated<T: ValueTable>(&self, index: usize) -> Result<T, DecodeError> {
        let (s, raw) = self.raw(index)?;
        let unknown = DecodeError::UnknownValue {
            signal: s.name(),
            raw,
        };
        match s.role {
            Role::Enum(map) => map
                .index_of(raw)
                .and_then(|i| T::VARIANTS.get(i))
                .map(|&(variant, _)| variant)
                .ok_or(unknown),
            _ => Err(unknown),
        }
    }
}

/// The codec of the bundled DBC ([`BUNDLED_DBC`]), built once per process and shared by every
/// node, tool and test that speaks the rig's message set.
pub fn bundled_codec() -> &'static Codec {
    static CODEC: std::sync::OnceLock<Codec> = std::sync::OnceLock::new();
    CODEC.get_or_init(Codec::new)
}
