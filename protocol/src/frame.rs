//! A classic CAN data frame as the codec sees it.
//!
//! Every frame on the rig's bus consists of an 11-bit identifier and a payload of up to 8 bytes
//! (classic CAN, not CAN FD). The identifier doubles as the frame's priority in arbitration: the
//! lower it is, the earlier the frame wins the bus, which is why the 1 kHz current command has the
//! lowest identifier of the set. [`Frame`] is a plain fixed-size value with no link to any socket
//! API; the transport layer converts it to and from its own frame type.

/// Largest payload of a classic CAN frame, in bytes.
pub const MAX_LEN: usize = 8;

/// A classic CAN data frame: identifier, data length and an 8-byte payload buffer.
///
/// The fields are public so that a transport can fill them straight from a received frame; a
/// frame built that way may carry any values, and nothing in this crate panics on one whose `len`
/// exceeds 8 (it is simply rejected as having the wrong length).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Frame {
    /// Standard (11-bit) identifier. The rig uses no extended identifiers.
    pub id: u32,
    /// Number of valid payload bytes, 0..=8 on a well-formed frame.
    pub len: u8,
    /// Payload; bytes at and past `len` are zero in frames this crate builds and ignored otherwise.
    pub data: [u8; MAX_LEN],
}

impl Frame {
    /// A full 8-byte frame.
    pub const fn new(id: u32, data: [u8; MAX_LEN]) -> Self {
        Self {
            id,
            len: MAX_LEN as u8,
            data,
        }
    }

    /// A frame with the given payload, or `None` if the payload is longer than 8 bytes.
    pub fn from_payload(id: u32, payload: &[u8]) -> Option<Self> {
        if payload.len() > MAX_LEN {
            return None;
        }
        let mut data = [0; MAX_LEN];
        data[..payload.len()].copy_from_slice(payload);
        Some(Self {
            id,
            len: payload.len() as u8,
            data,
        })
    }

    /// Cuts the frame to `len` bytes (at most 8), the bytes after them zero.
    pub fn truncate(&mut self, len: u8) {
        let len = len.min(MAX_LEN as u8);
        self.len = len;
        self.data[usize::from(len)..].fill(0);
    }

    /// The valid payload bytes: the first `len` bytes, at most 8.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(MAX_LEN)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_is_clamped_to_eight_bytes() {
        let mut frame = Frame::new(0x100, [1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(frame.payload(), &[1, 2, 3, 4, 5, 6, 7, 8]);
        frame.len = 200;
        assert_eq!(frame.payload().len(), 8);
        frame.len = 3;
        assert_eq!(frame.payload(), &[1, 2, 3]);
    }

    #[test]
    fn from_payload_rejects_more_than_eight_bytes() {
        assert_eq!(Frame::from_payload(1, &[0; 9]), None);
        let frame = Frame::from_payload(1, &[9, 8]).unwrap();
        assert_eq!((frame.len, frame.data), (2, [9, 8, 0, 0, 0, 0, 0, 0]));
    }
}
