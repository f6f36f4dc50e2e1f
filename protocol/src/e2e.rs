//! End-to-end protection of each message, in the spirit of AUTOSAR E2E profile 1.
//!
//! The bus itself protects each frame with a 15-bit CRC, but what arrives at the application can
//! still be wrong: a frame lost in a full queue, a stale frame sent twice by a stuck sender, bytes
//! corrupted between the controller and the application, a frame built for one message and sent
//! with another's identifier, a frame of another run on the same bus, or a sender that fell
//! silent. Each message therefore carries
//!
//! - an **alive counter**, 4 bits, that the sender increments by 1 modulo 16 for every frame of
//!   that message, and
//! - a **CRC-8 SAE J1850** in byte 7 over the data id followed by bytes 0..=6 (see
//!   [`crate::crc`] for the CRC itself).
//!
//! The data id is 6 bytes that are never sent: the 2-byte message identifier (little-endian)
//! followed by the 4-byte **run identity** (little-endian), a number the two nodes of one run
//! share (AUTOSAR folds its Data ID into the CRC the same way). A frame stamped for another run
//! fails the check like a corrupted one; identity 0 is the unbound identity of the tools
//! (`rig can send` without `--run-id`, the cantools witness), which no run uses.
//!
//! An [`E2eSender`] per message stamps both into an encoded frame. An [`E2eReceiver`] per message
//! classifies every received frame ([`E2eStatus`]) and counts the classes in [`RxStats`]:
//!
//! | status | meaning | frame accepted |
//! |---|---|---|
//! | `Ok` | CRC good, counter = previous + 1 (or the first frame) | yes |
//! | `Lost { missed }` | CRC good, counter jumped by `missed + 1` | yes |
//! | `RepeatedCounter` | CRC good, counter unchanged: the same frame again | no |
//! | `WrongCrc` | CRC mismatch | no |
//! | `WrongRun` | CRC mismatch that matches a foreign run identity (see below) | no |
//! | `WrongLength` | not 8 bytes | no |
//! | `UnknownId` | not this receiver's message | no |
//! | `ErrorFrame` | an error frame reported by the transport | no |
//!
//! **Telling a foreign run from corruption.** The CRC is affine over GF(2), so folding the
//! identity r into it is the same as XORing an 8-bit fingerprint L(r), which depends on r only,
//! onto the CRC of the frame under identity 0: CRC(id ‖ r ‖ d) = CRC(id ‖ 0 ‖ d) ⊕ L(r). A
//! receiver that sees a mismatch therefore recovers the fingerprint of the identity the frame
//! was stamped with, `byte 7 ⊕ CRC(id ‖ 0 ‖ d)`. A mismatched frame whose alive counter carries
//! on this receiver's own sequence (the last accepted counter + 1 + the mismatches since) is
//! taken for a corrupted frame of the run: `WrongCrc`. Otherwise it is `WrongRun` when its
//! fingerprint is L(0) (a frame of a tool) or equals that of the previous such frame (a second
//! frame of the same foreign stream), and `WrongCrc` when not. So the first frame of a foreign
//! run counts as a CRC error and the later ones as frames of another run (all of them as CRC
//! errors in the 1 case in 16 where its counters run in step with the receiver's own); a
//! corruption that always flips the same CRC bits keeps the run's counters and stays a CRC
//! error; a random corruption is taken for a foreign frame with probability about 2/256.
//! Either way the frame is rejected; the class only tells the counts apart.
//!
//! The counter says nothing across a gap of 16 frames or more (a jump of 16 looks like +0, of 17
//! like +1), so each receiver also watches time: with no accepted frame for longer than its
//! timeout it goes into timeout, counted once per outage, and the first frame after it (as after
//! start-up) is accepted whatever its counter. At 1 kHz a timeout of a few periods keeps every
//! gap well below 16 frames.

use crate::crc::{crc8_j1850, crc8_j1850_resumed, crc8_register_after};
use crate::frame::Frame;
use crate::layout::{MessageLayout, SignalLayout};
use crate::message::MessageKind;

/// Index of the CRC byte in the payload.
const CRC_BYTE: usize = 7;

/// The E2E CRC of a frame's bytes 0..=6 under the data id: the message identifier (2 bytes,
/// little-endian) and the run identity `run` (4 bytes, little-endian).
pub fn frame_crc(id: u32, run: u32, frame: &Frame) -> u8 {
    let mut bytes = [0u8; 2 + 4 + CRC_BYTE];
    // Identifiers are 11-bit (checked when the layout is built), so the low 16 bits are the id.
    bytes[..2].copy_from_slice(&(id as u16).to_le_bytes());
    bytes[2..6].copy_from_slice(&run.to_le_bytes());
    bytes[6..].copy_from_slice(&frame.data[..CRC_BYTE]);
    crc8_j1850(&bytes)
}

/// The CRC register after the data id of message `id` under run identity `run`: what a
/// sender or receiver keeps, so that each frame's CRC runs over its 7 payload bytes alone
/// ([`frame_crc_after`]).
fn data_id_register(id: u32, run: u32) -> u8 {
    let mut bytes = [0u8; 6];
    bytes[..2].copy_from_slice(&(id as u16).to_le_bytes());
    bytes[2..].copy_from_slice(&run.to_le_bytes());
    crc8_register_after(&bytes)
}

/// [`frame_crc`], from the register after the data id ([`data_id_register`]).
#[inline]
fn frame_crc_after(register: u8, frame: &Frame) -> u8 {
    crc8_j1850_resumed(register, &frame.data[..CRC_BYTE])
}

/// Whether a frame of 8 bytes carries the CRC of its own identifier under run identity `run`
/// (the counter is not looked at).
pub fn crc_matches(frame: &Frame, run: u32) -> bool {
    usize::from(frame.len) > CRC_BYTE && frame.data[CRC_BYTE] == frame_crc(frame.id, run, frame)
}

/// Writes the CRC of `frame` under run identity `run` into its CRC byte (a frame whose payload was
/// changed on purpose, as a fault injector re-encoding a signal does, stays valid). A frame too
/// short to carry the CRC byte is left as it is.
pub fn restamp_crc(frame: &mut Frame, run: u32) {
    if usize::from(frame.len) > CRC_BYTE {
        frame.data[CRC_BYTE] = frame_crc(frame.id, run, frame);
    }
}

/// Spoils the CRC byte of `frame` by XOR with `mask` (a nonzero mask: it no longer matches).
pub fn corrupt_crc(frame: &mut Frame, mask: u8) {
    frame.data[CRC_BYTE] ^= mask;
}

/// The 8-bit fingerprint L(r) of a run identity: what folding it into the CRC XORs onto the CRC
/// of the same frame under identity 0 (the same for every frame, see the module documentation).
pub fn run_fingerprint(run: u32) -> u8 {
    let zero = Frame::new(0, [0; 8]);
    frame_crc(0, run, &zero) ^ frame_crc(0, 0, &zero)
}

/// Why a frame cannot be stamped by a sender.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StampError {
    /// The frame's identifier is not the sender's message.
    #[error("frame {found:#x} given to the sender of {expected:#x}")]
    WrongId {
        /// The sender's identifier.
        expected: u32,
        /// The frame's identifier.
        found: u32,
    },
    /// The frame's length is not the message's.
    #[error("frame of {found} bytes, the message has {expected}")]
    WrongLength {
        /// The message's length.
        expected: u8,
        /// The frame's length field.
        found: u8,
    },
}

/// Stamps the alive counter and CRC into every frame of one message before it is sent.
#[derive(Clone, Debug)]
pub struct E2eSender {
    kind: MessageKind,
    id: u32,
    size: u8,
    counter: SignalLayout,
    next: u8,
    run: u32,
    /// The CRC register after the data id (`id`, `run`).
    register: u8,
}

impl E2eSender {
    /// A sender for the message of `layout` under run identity 0 (see [`E2eSender::for_run`]);
    /// its first frame carries counter 0.
    pub fn new(layout: &MessageLayout) -> Self {
        Self {
            kind: layout.kind(),
            id: layout.id(),
            size: layout.size(),
            counter: *layout.counter(),
            next: 0,
            run: 0,
            register: data_id_register(layout.id(), 0),
        }
    }

    /// The same sender, stamping for run identity `run`.
    pub fn for_run(mut self, run: u32) -> Self {
        self.run = run;
        self.register = data_id_register(self.id, run);
        self
    }

    /// The run identity this sender stamps with.
    pub fn run(&self) -> u32 {
        self.run
    }

    /// The message this sender stamps.
    pub fn kind(&self) -> MessageKind {
        self.kind
    }

    /// The counter the next stamped frame will carry.
    pub fn next_counter(&self) -> u8 {
        self.next
    }

    /// Writes the next alive counter and the CRC into `frame` and advances the counter; returns
    /// the counter written. A frame of another message or length is left as it is.
    pub fn stamp(&mut self, frame: &mut Frame) -> Result<u8, StampError> {
        if frame.id != self.id {
            return Err(StampError::WrongId {
                expected: self.id,
                found: frame.id,
            });
        }
        if frame.len != self.size {
            return Err(StampError::WrongLength {
                expected: self.size,
                found: frame.len,
            });
        }
        let counter = self.next;
        let mut payload = u64::from_le_bytes(frame.data);
        self.counter.insert(&mut payload, i64::from(counter));
        frame.data = payload.to_le_bytes();
        frame.data[CRC_BYTE] = frame_crc_after(self.register, frame);
        self.next = (counter + 1) % modulus(&self.counter);
        Ok(counter)
    }
}

/// Number of distinct counter values (16 for the 4-bit counter).
fn modulus(counter: &SignalLayout) -> u8 {
    (counter.raw_max() + 1) as u8
}

/// How a received frame was classified.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum E2eStatus {
    /// Good CRC and the expected counter (or the first frame after start or a timeout).
    Ok,
    /// The CRC does not match; the frame is rejected.
    WrongCrc,
    /// The CRC does not match this run's identity but is that of a foreign stream (another
    /// run's, or a tool's); the frame is rejected.
    WrongRun,
    /// Good CRC but the counter did not advance; the frame is rejected as a repeat.
    RepeatedCounter,
    /// Good CRC, but the counter jumped: `missed` frames were lost. The frame is accepted.
    Lost {
        /// Frames missed between the previous accepted frame and this one (1..=14).
        missed: u8,
    },
    /// The frame's length is not the message's; rejected.
    WrongLength,
    /// The frame is not this receiver's message; rejected.
    UnknownId,
    /// The transport reported an error frame.
    ErrorFrame,
}

impl E2eStatus {
    /// Whether the frame's contents may be used.
    pub fn is_accepted(self) -> bool {
        matches!(self, E2eStatus::Ok | E2eStatus::Lost { .. })
    }
}

/// Counts of what a receiver saw, one per class of [`E2eStatus`] plus frames missed and timeouts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct RxStats {
    /// Frames classified [`E2eStatus::Ok`].
    pub ok: u64,
    /// Frames classified [`E2eStatus::WrongCrc`].
    pub wrong_crc: u64,
    /// Frames classified [`E2eStatus::WrongRun`].
    pub wrong_run: u64,
    /// Frames classified [`E2eStatus::RepeatedCounter`].
    pub repeated_counter: u64,
    /// Frames classified [`E2eStatus::Lost`] (each one an accepted frame after a gap).
    pub lost: u64,
    /// Frames missed, the sum of `missed` over all [`E2eStatus::Lost`] frames.
    pub missed: u64,
    /// Frames classified [`E2eStatus::WrongLength`].
    pub wrong_length: u64,
    /// Frames classified [`E2eStatus::UnknownId`].
    pub unknown_id: u64,
    /// Error frames reported by the transport.
    pub error_frames: u64,
    /// Transitions into timeout.
    pub timeouts: u64,
}

impl RxStats {
    /// Frames whose contents were accepted (`ok + lost`).
    pub fn accepted(&self) -> u64 {
        self.ok + self.lost
    }

    fn count(&mut self, status: E2eStatus) {
        match status {
            E2eStatus::Ok => self.ok += 1,
            E2eStatus::WrongCrc => self.wrong_crc += 1,
            E2eStatus::WrongRun => self.wrong_run += 1,
            E2eStatus::RepeatedCounter => self.repeated_counter += 1,
            E2eStatus::Lost { missed } => {
                self.lost += 1;
                self.missed += u64::from(missed);
            }
            E2eStatus::WrongLength => self.wrong_length += 1,
            E2eStatus::UnknownId => self.unknown_id += 1,
            E2eStatus::ErrorFrame => self.error_frames += 1,
        }
    }
}

/// Checks the alive counter, CRC and timing of every received frame of one message.
///
/// Time is whatever monotonic clock the node runs on, in seconds, passed in by the caller: the
/// receiver reads no clock itself.
#[derive(Clone, Debug)]
pub struct E2eReceiver {
    kind: MessageKind,
    id: u32,
    size: u8,
    counter: SignalLayout,
    timeout_s: f64,
    /// Counter of the last accepted frame; `None` after start and after a timeout.
    last_counter: Option<u8>,
    /// Time the timeout is measured from: the last accepted frame, or when the receiver was
    /// armed; `None` until the first call that gives a time.
    reference_s: Option<f64>,
    timed_out: bool,
    stats: RxStats,
    run: u32,
    /// Fingerprint of the run identity of the last foreign-looking frame that failed the CRC.
    last_foreign: Option<u8>,
    /// Frames that failed the CRC since the last accepted one (wrapping).
    mismatches: u8,
    /// The CRC register after the data id (`id`, `run`).
    register: u8,
}

impl E2eReceiver {
    /// A receiver for the message of `layout` that times out `timeout_s` seconds after the last
    /// accepted frame. Its timer starts at the first time it is given (a frame or
    /// [`E2eReceiver::check_timeout`]); [`E2eReceiver::reset`] restarts it.
    pub fn new(layout: &MessageLayout, timeout_s: f64) -> Self {
        Self {
            kind: layout.kind(),
            id: layout.id(),
            size: layout.size(),
            counter: *layout.counter(),
            timeout_s,
            last_counter: None,
            reference_s: None,
            timed_out: false,
            stats: RxStats::default(),
            run: 0,
            last_foreign: None,
            mismatches: 0,
            register: data_id_register(layout.id(), 0),
        }
    }

    /// The same receiver, checking frames against run identity `run`.
    pub fn for_run(mut self, run: u32) -> Self {
        self.run = run;
        self.register = data_id_register(self.id, run);
        self
    }

    /// The run identity this receiver checks against.
    pub fn run(&self) -> u32 {
        self.run
    }

    /// The message this receiver checks.
    pub fn kind(&self) -> MessageKind {
        self.kind
    }

    /// The configured timeout (s).
    pub fn timeout_s(&self) -> f64 {
        self.timeout_s
    }

    /// The counts so far.
    #[inline]
    pub fn stats(&self) -> &RxStats {
        &self.stats
    }

    /// Whether the receiver is in timeout (no accepted frame since it timed out).
    pub fn is_timed_out(&self) -> bool {
        self.timed_out
    }

    /// Forgets the last counter and restarts the timer at `now_s`, as at start-up; the counts stay.
    pub fn reset(&mut self, now_s: f64) {
        self.last_counter = None;
        self.reference_s = Some(now_s);
        self.timed_out = false;
    }

    /// Alive counter of the last accepted frame (`None` before the first).
    pub fn last_counter(&self) -> Option<u8> {
        self.last_counter
    }

    /// Classifies a frame received at `now_s` (s) and counts it. Decode the frame only if the
    /// status [is accepted](E2eStatus::is_accepted).
    pub fn check(&mut self, frame: &Frame, now_s: f64) -> E2eStatus {
        self.check_timeout(now_s);
        let mut status = self.classify(frame);
        if status == E2eStatus::WrongCrc {
            let m = modulus(&self.counter);
            let counter = self.counter.extract(u64::from_le_bytes(frame.data)) as u8;
            let own = self.last_counter.is_some_and(|last| {
                counter == ((u16::from(last) + 1 + u16::from(self.mismatches)) % u16::from(m)) as u8
            });
            if !own {
                // The fingerprint of the identity the frame was stamped with, if it is intact.
                let seen = frame.data[CRC_BYTE] ^ frame_crc(self.id, 0, frame);
                if seen == run_fingerprint(0) || self.last_foreign == Some(seen) {
                    status = E2eStatus::WrongRun;
                }
                self.last_foreign = Some(seen);
            }
            self.mismatches = self.mismatches.wrapping_add(1);
        }
        if status.is_accepted() {
            self.mismatches = 0;
            self.last_counter = Some(self.counter.extract(u64::from_le_bytes(frame.data)) as u8);
            self.reference_s = Some(now_s);
            self.timed_out = false;
        }
        self.stats.count(status);
        status
    }

    fn classify(&self, frame: &Frame) -> E2eStatus {
        if frame.id != self.id {
            return E2eStatus::UnknownId;
        }
        if frame.len != self.size {
            return E2eStatus::WrongLength;
        }
        if frame.data[CRC_BYTE] != frame_crc_after(self.register, frame) {
            return E2eStatus::WrongCrc;
        }
        let counter = self.counter.extract(u64::from_le_bytes(frame.data)) as u8;
        let Some(last) = self.last_counter else {
            return E2eStatus::Ok;
        };
        let m = modulus(&self.counter);
        match (counter + m - last) % m {
            0 => E2eStatus::RepeatedCounter,
            1 => E2eStatus::Ok,
            delta => E2eStatus::Lost { missed: delta - 1 },
        }
    }

    /// Counts an error frame reported by the transport; returns [`E2eStatus::ErrorFrame`].
    pub fn report_error_frame(&mut self) -> E2eStatus {
        self.stats.count(E2eStatus::ErrorFrame);
        E2eStatus::ErrorFrame
    }

    /// Whether more than the timeout has passed at `now_s` (s) since the last accepted frame.
    ///
    /// The transition into timeout is counted once in [`RxStats::timeouts`]; the receiver stays in
    /// timeout until a frame is accepted, and that frame may carry any counter. Before any frame
    /// the timer runs from the first time the receiver was given.
    #[inline]
    pub fn check_timeout(&mut self, now_s: f64) -> bool {
        let Some(reference) = self.reference_s else {
            self.reference_s = Some(now_s);
            return false;
        };
        if !self.timed_out && now_s - reference > self.timeout_s {
            self.timed_out = true;
            self.last_counter = None;
            self.stats.timeouts += 1;
        }
        self.timed_out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::Codec;
    use crate::message::{CurrentCommand, Message};

    const PERIOD: f64 = 0.001;
    const TIMEOUT: f64 = 0.005;

    fn command(codec: &Codec, slip: f64) -> Frame {
        codec
            .encode(&Message::CurrentCommand(CurrentCommand {
                slip,
                i_d: 4.0,
                i_q: 1.5,
            }))
            .frame
    }

    /// A sender, a receiver and a stream of stamped command frames.
    fn link() -> (Codec, E2eSender, E2eReceiver) {
        let codec = Codec::new();
        let tx = codec.sender(MessageKind::CurrentCommand);
        let rx = codec.receiver(MessageKind::CurrentCommand, TIMEOUT);
        (codec, tx, rx)
    }

    fn stamped(codec: &Codec, tx: &mut E2eSender, slip: f64) -> Frame {
        let mut frame = command(codec, slip);
        tx.stamp(&mut frame).unwrap();
        frame
    }

    #[test]
    fn the_crc_from_the_kept_register_is_the_frame_crc() {
        for (i, run) in [0u32, 1, 42, 0xDEAD_BEEF, u32::MAX].into_iter().enumerate() {
            for id in [0x100u32, 0x101, 0x7FF, 0] {
                let mut data = [0u8; 8];
                for (j, b) in data.iter_mut().enumerate() {
                    *b = (j as u8)
                        .wrapping_mul(37)
                        .wrapping_add(i as u8 * 11 + id as u8);
                }
                let f = Frame::new(id, data);
                assert_eq!(
                    frame_crc_after(data_id_register(id, run), &f),
                    frame_crc(id, run, &f)
                );
            }
        }
    }

    #[test]
    fn sender_counts_0_to_15_and_wraps() {
        let (codec, mut tx, _) = link();
        let counter = *codec.layout(MessageKind::CurrentCommand).counter();
        for i in 0..40u8 {
            let frame = stamped(&codec, &mut tx, 1.0);
            assert_eq!(
                counter.extract(u64::from_le_bytes(frame.data)),
                i64::from(i % 16)
            );
            assert_eq!(frame.data[7], frame_crc(frame.id, 0, &frame));
        }
    }

    #[test]
    fn stamp_rejects_a_frame_of_another_message_or_length() {
        let (codec, mut tx, _) = link();
        let mut other = Frame::new(codec.id(MessageKind::SpeedFeedback), [0; 8]);
        assert_eq!(
            tx.stamp(&mut other),
            Err(StampError::WrongId {
                expected: 0x100,
                found: 0x101
            })
        );
        let mut short = command(&codec, 0.0);
        short.len = 7;
        assert!(matches!(
            tx.stamp(&mut short),
            Err(StampError::WrongLength { .. })
        ));
        assert_eq!(tx.next_counter(), 0, "a rejected frame uses no counter");
    }

    #[test]
    fn in_order_stream_is_ok_across_counter_wrap_15_to_0() {
        let (codec, mut tx, mut rx) = link();
        for i in 0..48 {
            let frame = stamped(&codec, &mut tx, 1.0);
            assert_eq!(
                rx.check(&frame, f64::from(i) * PERIOD),
                E2eStatus::Ok,
                "frame {i}"
            );
        }
        assert_eq!(rx.stats().ok, 48);
        assert_eq!(rx.stats().accepted(), 48);
        assert_eq!(
            *rx.stats(),
            RxStats {
                ok: 48,
                ..RxStats::default()
            }
        );
    }

    #[test]
    fn counter_wrap_15_to_0_is_ok_explicitly() {
        let (codec, mut tx, mut rx) = link();
        for i in 0..16 {
            rx.check(&stamped(&codec, &mut tx, 1.0), f64::from(i) * PERIOD);
        }
        assert_eq!(rx.last_counter, Some(15));
        let wrapped = stamped(&codec, &mut tx, 1.0);
        assert_eq!(rx.check(&wrapped, 0.016), E2eStatus::Ok);
        assert_eq!(rx.last_counter, Some(0));
    }

    #[test]
    fn wrong_crc_is_rejected_and_counted() {
        let (codec, mut tx, mut rx) = link();
        rx.check(&stamped(&codec, &mut tx, 1.0), 0.0);
        let mut bad = stamped(&codec, &mut tx, 1.0);
        bad.data[2] ^= 0x10;
        assert_eq!(rx.check(&bad, PERIOD), E2eStatus::WrongCrc);
        let mut bad_crc = stamped(&codec, &mut tx, 1.0);
        bad_crc.data[7] ^= 0x01;
        assert_eq!(rx.check(&bad_crc, 2.0 * PERIOD), E2eStatus::WrongCrc);
        assert_eq!(rx.stats().wrong_crc, 2);
        // The right frame under another id fails too: the id is part of the CRC.
        let mut moved = stamped(&codec, &mut tx, 1.0);
        moved.id = codec.id(MessageKind::SpeedFeedback);
        let mut fb_rx = codec.receiver(MessageKind::SpeedFeedback, TIMEOUT);
        assert_eq!(fb_rx.check(&moved, 0.0), E2eStatus::WrongCrc);
    }

    #[test]
    fn repeated_counter_is_rejected_and_counted() {
        let (codec, mut tx, mut rx) = link();
        let frame = stamped(&codec, &mut tx, 1.0);
        assert_eq!(rx.check(&frame, 0.0), E2eStatus::Ok);
        assert_eq!(rx.check(&frame, PERIOD), E2eStatus::RepeatedCounter);
        assert_eq!(rx.check(&frame, 2.0 * PERIOD), E2eStatus::RepeatedCounter);
        assert_eq!(rx.stats().repeated_counter, 2);
        let next = stamped(&codec, &mut tx, 1.0);
        assert_eq!(rx.check(&next, 3.0 * PERIOD), E2eStatus::Ok);
    }

    #[test]
    fn lost_frames_are_counted_and_the_frame_accepted() {
        let (codec, mut tx, mut rx) = link();
        assert_eq!(rx.check(&stamped(&codec, &mut tx, 1.0), 0.0), E2eStatus::Ok);
        // Drop one frame (counter 1), receive 2.
        stamped(&codec, &mut tx, 1.0);
        assert_eq!(
            rx.check(&stamped(&codec, &mut tx, 1.0), 0.002),
            E2eStatus::Lost { missed: 1 }
        );
        // Drop 3 frames (counters 3, 4, 5), receive 6.
        for _ in 0..3 {
            stamped(&codec, &mut tx, 1.0);
        }
        let after_gap = stamped(&codec, &mut tx, 1.0);
        let status = rx.check(&after_gap, 0.004);
        assert_eq!(status, E2eStatus::Lost { missed: 3 });
        assert!(status.is_accepted());
        // Across the wrap: last 6, drop 7..=15 and 0..=2 (12 frames), receive 3.
        for _ in 0..12 {
            stamped(&codec, &mut tx, 1.0);
        }
        assert_eq!(
            rx.check(&stamped(&codec, &mut tx, 1.0), 0.005),
            E2eStatus::Lost { missed: 12 }
        );
        assert_eq!(rx.last_counter, Some(3));
        assert_eq!(
            rx.check(&stamped(&codec, &mut tx, 1.0), 0.006),
            E2eStatus::Ok
        );
        let stats = rx.stats();
        assert_eq!((stats.lost, stats.missed, stats.ok), (3, 16, 2));
    }

    #[test]
    fn wrong_length_unknown_id_and_error_frames_are_counted() {
        let (codec, mut tx, mut rx) = link();
        let mut short = stamped(&codec, &mut tx, 1.0);
        short.len = 6;
        assert_eq!(rx.check(&short, 0.0), E2eStatus::WrongLength);
        let mut long = short;
        long.len = 255;
        assert_eq!(rx.check(&long, 0.0), E2eStatus::WrongLength);
        let mut other = stamped(&codec, &mut tx, 1.0);
        other.id = 0x7FF;
        assert_eq!(rx.check(&other, 0.0), E2eStatus::UnknownId);
        assert_eq!(rx.report_error_frame(), E2eStatus::ErrorFrame);
        let stats = rx.stats();
        assert_eq!(
            (
                stats.wrong_length,
                stats.unknown_id,
                stats.error_frames,
                stats.accepted()
            ),
            (2, 1, 1, 0)
        );
    }

    #[test]
    fn first_frame_is_accepted_with_any_counter() {
        let (codec, mut tx, mut rx) = link();
        for _ in 0..9 {
            stamped(&codec, &mut tx, 1.0);
        }
        assert_eq!(rx.check(&stamped(&codec, &mut tx, 1.0), 0.0), E2eStatus::Ok);
        assert_eq!(rx.last_counter, Some(9));
    }

    #[test]
    fn timeout_is_detected_and_counted_once_per_outage() {
        let (codec, mut tx, mut rx) = link();
        assert!(!rx.check_timeout(0.0), "the first call arms the timer");
        assert!(!rx.check_timeout(0.004));
        assert!(
            rx.check_timeout(0.0051),
            "no frame at all for longer than the timeout"
        );
        assert_eq!(rx.stats().timeouts, 1);

        assert_eq!(
            rx.check(&stamped(&codec, &mut tx, 1.0), 0.006),
            E2eStatus::Ok
        );
        assert!(!rx.check_timeout(0.010));
        assert!(!rx.is_timed_out());
        assert!(rx.check_timeout(0.0111));
        assert!(rx.check_timeout(0.02), "still in timeout");
        assert!(rx.check_timeout(0.5));
        assert_eq!(rx.stats().timeouts, 2, "one count per outage, not per poll");

        // Bad frames do not end a timeout.
        let mut bad = stamped(&codec, &mut tx, 1.0);
        bad.data[0] ^= 1;
        assert_eq!(rx.check(&bad, 0.6), E2eStatus::WrongCrc);
        assert!(rx.is_timed_out());
    }

    #[test]
    fn first_frame_after_timeout_is_accepted_with_any_counter() {
        let (codec, mut tx, mut rx) = link();
        assert_eq!(rx.check(&stamped(&codec, &mut tx, 1.0), 0.0), E2eStatus::Ok);
        let repeat_after_outage = {
            // Sender jumps by exactly 16: the counter is back where it was.
            for _ in 0..15 {
                stamped(&codec, &mut tx, 1.0);
            }
            stamped(&codec, &mut tx, 1.0)
        };
        assert!(rx.check_timeout(0.1));
        assert_eq!(rx.check(&repeat_after_outage, 0.1), E2eStatus::Ok);
        assert!(!rx.is_timed_out());
    }

    #[test]
    fn a_late_frame_counts_the_timeout_it_ended() {
        let (codec, mut tx, mut rx) = link();
        rx.check(&stamped(&codec, &mut tx, 1.0), 0.0);
        for _ in 0..4 {
            stamped(&codec, &mut tx, 1.0);
        }
        // Nobody polled check_timeout, but the gap was longer than the timeout.
        assert_eq!(
            rx.check(&stamped(&codec, &mut tx, 1.0), 0.02),
            E2eStatus::Ok
        );
        assert_eq!(rx.stats().timeouts, 1);
        assert_eq!(rx.stats().lost, 0);
    }

    #[test]
    fn reset_forgets_the_counter_and_restarts_the_timer() {
        let (codec, mut tx, mut rx) = link();
        let frame = stamped(&codec, &mut tx, 1.0);
        rx.check(&frame, 0.0);
        rx.reset(1.0);
        assert!(!rx.check_timeout(1.004));
        assert_eq!(
            rx.check(&frame, 1.004),
            E2eStatus::Ok,
            "any counter after reset"
        );
    }

    const RUN_A: u32 = 0x5EED_0001;
    const RUN_B: u32 = 0x5EED_0002;

    #[test]
    fn a_frame_stamped_for_run_a_fails_for_run_b_and_counts_as_wrong_run() {
        let codec = Codec::new();
        let mut tx_a = codec.sender(MessageKind::CurrentCommand).for_run(RUN_A);
        let mut rx_a = codec
            .receiver(MessageKind::CurrentCommand, TIMEOUT)
            .for_run(RUN_A);
        let mut rx_b = codec
            .receiver(MessageKind::CurrentCommand, TIMEOUT)
            .for_run(RUN_B);
        for i in 0..20 {
            let frame = stamped(&codec, &mut tx_a, 1.0 + f64::from(i));
            let t = f64::from(i) * PERIOD;
            assert_eq!(rx_a.check(&frame, t), E2eStatus::Ok, "frame {i}, own run");
            let status = rx_b.check(&frame, t);
            assert!(!status.is_accepted(), "frame {i}: {status:?}");
            // The first frame of the foreign stream cannot be told from a corruption yet.
            let expected = if i == 0 {
                E2eStatus::WrongCrc
            } else {
                E2eStatus::WrongRun
            };
            assert_eq!(status, expected, "frame {i}");
        }
        assert_eq!(rx_b.stats().wrong_crc, 1);
        assert_eq!(rx_b.stats().wrong_run, 19);
        assert_eq!(rx_b.stats().accepted(), 0);
        assert!(crc_matches(&stamped(&codec, &mut tx_a, 0.0), RUN_A));
        assert!(!crc_matches(&stamped(&codec, &mut tx_a, 0.0), RUN_B));
    }

    #[test]
    fn a_tool_frame_of_identity_0_is_wrong_run_at_once_and_corruption_stays_wrong_crc() {
        let (codec, mut tool, _) = link();
        let mut rx = codec
            .receiver(MessageKind::CurrentCommand, TIMEOUT)
            .for_run(RUN_A);
        assert_eq!(
            rx.check(&stamped(&codec, &mut tool, 1.0), 0.0),
            E2eStatus::WrongRun
        );
        let mut own = codec.sender(MessageKind::CurrentCommand).for_run(RUN_A);
        // Single-bit corruptions of frames of the run itself: CRC errors, each with its own
        // fingerprint (a one-bit error changes it), never taken for a foreign run here.
        let mut wrong_run = 0;
        for bit in 0..56 {
            let mut f = stamped(&codec, &mut own, 2.0);
            f.data[bit / 8] ^= 1 << (bit % 8);
            if rx.check(&f, 0.0) == E2eStatus::WrongRun {
                wrong_run += 1;
            }
        }
        assert!(
            wrong_run <= 2,
            "{wrong_run} corruptions taken for a foreign run"
        );
        assert_eq!(rx.stats().wrong_crc + rx.stats().wrong_run, 57);
        // A corruption that flips the same CRC bits of every frame of the run (a constant
        // fingerprint) keeps the run's counters: CRC errors, never a foreign run.
        let mut rx = codec
            .receiver(MessageKind::CurrentCommand, TIMEOUT)
            .for_run(RUN_A);
        assert_eq!(
            rx.check(&stamped(&codec, &mut own, 2.0), 0.0),
            E2eStatus::Ok
        );
        for i in 0..20 {
            let mut f = stamped(&codec, &mut own, 2.0);
            f.data[7] ^= 0x5A;
            assert_eq!(rx.check(&f, 0.0), E2eStatus::WrongCrc, "frame {i}");
        }
    }

    #[test]
    fn the_identity_enters_the_crc_as_a_fingerprint_independent_of_the_frame() {
        let (codec, mut tx, _) = link();
        for (i, run) in [1u32, 0xFFFF_FFFF, 0x1234_5678, RUN_A]
            .into_iter()
            .enumerate()
        {
            for slip in [-300.0, 0.0, 12.5] {
                let f = stamped(&codec, &mut tx, slip + i as f64);
                assert_eq!(
                    frame_crc(f.id, run, &f) ^ frame_crc(f.id, 0, &f),
                    run_fingerprint(run),
                    "run {run:#x}, slip {slip}"
                );
            }
        }
        // Distinct identities give distinct CRCs on the same frame for these examples, and the
        // fingerprint of identity 0 is 0.
        assert_eq!(run_fingerprint(0), 0);
        assert_ne!(run_fingerprint(RUN_A), run_fingerprint(RUN_B));
    }
}
