//! Transports: how frames get from one node to another. One small interface, two
//! implementations: the in-process bus of the simulation engine ([`inproc`]) here, and Linux
//! SocketCAN on a vcan or a real interface ([`crate::realtime::socketcan`]) on the real-time
//! side; `rig gateway` ([`crate::realtime::gateway`]) forwards between two SocketCAN interfaces
//! and applies the faults there.
//!
//! Frames are [`ifoc_protocol::Frame`]s (classic CAN, 11-bit ids, up to 8 bytes); a transport
//! also reports error frames, which receivers count.

pub mod inproc;

use ifoc_protocol::Frame;
use std::time::Duration;

/// Something a transport received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusEvent {
    /// A data frame.
    Frame(Frame),
    /// An error frame, with the kernel's error class bits (`CAN_ERR_*`).
    ErrorFrame(u32),
}

/// Why a transport operation failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The machine's kernel has no CAN support, so no CAN socket can be opened.
    #[error(
        "this kernel has no SocketCAN support (socket(AF_CAN) failed: {0}); load the can and can_raw modules (modprobe can_raw), or run the vcan tests through scripts/vm/run.sh, which boots a kernel that has them"
    )]
    NoCanSupport(std::io::Error),
    /// The interface does not exist.
    #[error("no CAN interface named {iface:?}: create one with `rig vcan up {iface}` (as root), or name an existing one (ip -br link show type can)")]
    NoSuchInterface {
        /// The name asked for.
        iface: String,
    },
    /// The frame is not a classic frame this transport can send.
    #[error("frame {id:#x} with {len} bytes cannot be sent as a classic CAN frame")]
    BadFrame {
        /// Its identifier.
        id: u32,
        /// Its length.
        len: u8,
    },
    /// The socket reported an error.
    #[error("CAN socket on {iface}: {source}")]
    Io {
        /// The interface.
        iface: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

/// A way to send and receive frames.
pub trait Transport {
    /// Sends one frame.
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError>;
    /// The next received frame or error frame, waiting at most `timeout`; `Ok(None)` if none
    /// came in time (a zero timeout only takes what is already there).
    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, TransportError>;
}

/// The bus is in use: frames of the message set were heard on it before the run started.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bus {bus} is in use: {total} frames of the message set in {window_ms} ms before the start ({seen}); another run or node is on it, so this run starts nothing")]
pub struct BusBusy {
    /// The interface.
    pub bus: String,
    /// Frames heard.
    pub total: u64,
    /// The frames by message, as text (`CurrentCommand 300, PlantStatus 3`).
    pub seen: String,
    /// How long the rig listened (ms).
    pub window_ms: u64,
}
