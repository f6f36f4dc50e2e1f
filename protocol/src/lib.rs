//! Messages between the IFOC controller, the plant emulator and the rig, and their CAN codec.
//!
//! The controller and the plant run as separate processes on a classic CAN bus (SocketCAN): every
//! millisecond the controller sends the current command of the IFOC law (slip frequency `u1`,
//! d-axis current `u2`, q-axis current `u3`) and the plant answers with the rotor speed `w` and its
//! simulated time. Both report their state and error counts to the rig ten times a second, and the
//! rig tells both when to prepare, start and stop a run.
//!
//! | message | id | sender → receivers | period | carries |
//! |---|---|---|---|---|
//! | `CurrentCommand` | 0x100 | CONTROLLER → PLANT | 1 ms | [`CurrentCommand`] |
//! | `SpeedFeedback` | 0x101 | PLANT → CONTROLLER | 1 ms | [`SpeedFeedback`] |
//! | `ControllerStatus` | 0x110 | CONTROLLER → RIG | 100 ms | [`NodeStatus`] of [`Node::Controller`] |
//! | `PlantStatus` | 0x111 | PLANT → RIG | 100 ms | [`NodeStatus`] of [`Node::Plant`] |
//! | `RigControl` | 0x120 | RIG → CONTROLLER, PLANT | 100 ms | [`RigControl`] |
//!
//! # One description of the layout
//!
//! `ifoc.dbc`, next to this crate's `Cargo.toml`, is the single description of the frames: every
//! message is 8 bytes, every signal Intel (little-endian), raw value × factor + offset = physical
//! value. [`Codec::new`] parses it once at start-up (with the `can-dbc` crate) into fixed-size
//! [`MessageLayout`]s, checking that each signal the code needs is there with the shape its role
//! requires; [`Codec::from_dbc`] does the same for another text and names what is missing or
//! wrong. Encoding and decoding then read only those layouts: no allocation, no DBC text, and
//! positions, widths and scalings that exist nowhere but in the file. The same file loads in other
//! CAN tools (Python `cantools`, for one), so a bus trace can be decoded outside the rig.
//!
//! # Units and fixed point
//!
//! The message structs hold SI values in `f64` (rad/s, A, s). Fixed point exists only in the
//! frames: [`Codec::encode`] rounds each value to the nearest step and clamps it to the signal's
//! range, reporting what was clamped in [`Saturated`], so an out-of-range value is sent as the end
//! of the range and never wraps. The one exception by design is the plant's time stamp, which
//! counts modulo its range: `PlantTime` wraps to 0 after 1677.7216 s ([`Codec::plant_time_period`]).
//! The resolutions and ranges, from the DBC (a unit test checks this table against it):
//!
//! | message | signal | field | resolution | min | max | unit |
//! |---|---|---|---|---|---|---|
//! | CurrentCommand | Slip | `slip`, u1 | 0.01 | -327.68 | 327.67 | rad/s |
//! | CurrentCommand | Id | `id`, u2 | 0.001 | -32.768 | 32.767 | A |
//! | CurrentCommand | Iq | `iq`, u3 | 0.001 | -32.768 | 32.767 | A |
//! | CurrentCommand | CmdCounter | alive counter | 1 | 0 | 15 | - |
//! | CurrentCommand | CmdCrc | CRC-8 | 1 | 0 | 255 | - |
//! | SpeedFeedback | Speed | `speed`, w | 0.001 | -8388.608 | 8388.607 | rad/s |
//! | SpeedFeedback | PlantTime | `plant_time` (wraps) | 0.0001 | 0 | 1677.7215 | s |
//! | SpeedFeedback | FbCounter | alive counter | 1 | 0 | 15 | - |
//! | SpeedFeedback | CmdEcho | `cmd_echo` | 1 | 0 | 15 | - |
//! | SpeedFeedback | FbCrc | CRC-8 | 1 | 0 | 255 | - |
//! | ControllerStatus | State | `state` | 1 | 0 | 4 | - |
//! | ControllerStatus | FaultCode | `fault` | 1 | 0 | 6 | - |
//! | ControllerStatus | CrcErrors | `crc_errors` | 1 | 0 | 255 | - |
//! | ControllerStatus | LostFrames | `lost_frames` | 1 | 0 | 255 | - |
//! | ControllerStatus | Timeouts | `timeouts` | 1 | 0 | 255 | - |
//! | ControllerStatus | Overruns | `overruns` | 1 | 0 | 255 | - |
//! | ControllerStatus | CsCounter | alive counter | 1 | 0 | 15 | - |
//! | ControllerStatus | CsCrc | CRC-8 | 1 | 0 | 255 | - |
//! | PlantStatus | State | `state` | 1 | 0 | 4 | - |
//! | PlantStatus | FaultCode | `fault` | 1 | 0 | 6 | - |
//! | PlantStatus | CrcErrors | `crc_errors` | 1 | 0 | 255 | - |
//! | PlantStatus | LostFrames | `lost_frames` | 1 | 0 | 255 | - |
//! | PlantStatus | Timeouts | `timeouts` | 1 | 0 | 255 | - |
//! | PlantStatus | Overruns | `overruns` | 1 | 0 | 255 | - |
//! | PlantStatus | PsCounter | alive counter | 1 | 0 | 15 | - |
//! | PlantStatus | PsCrc | CRC-8 | 1 | 0 | 255 | - |
//! | RigControl | Command | `command` | 1 | 0 | 3 | - |
//! | RigControl | RunId | `run_id` | 1 | 0 | 65535 | - |
//! | RigControl | TimeScale | `time_scale`, sim s per wall s | 0.001 | 0 | 65.535 | - |
//! | RigControl | RcCounter | alive counter | 1 | 0 | 15 | - |
//! | RigControl | RcCrc | CRC-8 | 1 | 0 | 255 | - |
//!
//! A decoded value is within half a step of what was encoded (5 mrad/s of slip, 0.5 mA of
//! current, 0.5 mrad/s of speed).
//!
//! # End-to-end protection
//!
//! Every message carries a 4-bit alive counter and a CRC-8 SAE J1850 over its identifier, the
//! run identity (4 bytes, never sent) and bytes 0..=6, as in AUTOSAR E2E profile 1 with its Data
//! ID folded into the CRC; [`E2eSender`] stamps them and [`E2eReceiver`] classifies each received
//! frame (a frame of another run among them), counts the classes in [`RxStats`] and detects
//! receive timeouts. See [`e2e`] for the rules.
//!
//! # Example
//!
//! ```
//! use ifoc_protocol::{Codec, CurrentCommand, E2eStatus, Message, MessageKind};
//!
//! let codec = Codec::new();
//! // Controller side.
//! let mut tx = codec.sender(MessageKind::CurrentCommand);
//! let command = CurrentCommand { slip: 2.5, i_d: 4.0, i_q: 1.2 };
//! let mut out = codec.encode(&Message::CurrentCommand(command));
//! assert!(!out.saturated.any());
//! tx.stamp(&mut out.frame)?;
//!
//! // Plant side, 5 ms receive timeout.
//! let mut rx = codec.receiver(MessageKind::CurrentCommand, 0.005);
//! let status = rx.check(&out.frame, 0.0);
//! assert_eq!(status, E2eStatus::Ok);
//! let Message::CurrentCommand(received) = codec.decode(&out.frame)? else { unreachable!() };
//! assert!((received.i_q - 1.2).abs() <= 0.0005);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod codec;
pub mod crc;
pub mod dbc;
pub mod e2e;
pub mod frame;
pub mod layout;
pub mod message;

pub use codec::{bundled_codec, Codec, DecodeError, Encoded, Saturated, BUNDLED_DBC};
pub use crc::crc8_j1850;
pub use e2e::{
    corrupt_crc, crc_matches, frame_crc, restamp_crc, run_fingerprint, E2eReceiver, E2eSender,
    E2eStatus, RxStats, StampError,
};
pub use frame::{Frame, MAX_LEN};
pub use layout::{FromDbcError, MessageLayout, SignalLayout};
pub use message::{
    saturating_u8, CurrentCommand, FaultCode, Message, MessageKind, Node, NodeState, NodeStatus,
    RigCommand, RigControl, SpeedFeedback,
};

#[cfg(test)]
mod tests;
