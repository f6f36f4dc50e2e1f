//! The timing of a classic CAN bus: a frame arrives when it would on a real wire.
//!
//! Pure and I/O-free: no clock, no socket, no allocation in steady state. Time enters only as
//! arguments (seconds, `f64`, any origin). Meant for the in-process simulated bus and for a
//! real-time gateway that forwards between two SocketCAN interfaces and wants the forwarded frames
//! to arrive as they would have over one physical bus.
//!
//! # How long a frame is
//!
//! [`frame_bits`] counts, exactly, the bit times a classic base-format (11-bit identifier) data
//! frame holds the bus, from the start-of-frame bit to the end of the 3-bit intermission, so that
//! the counts of back-to-back frames add up to the bus time. The sequence is that of
//! ISO 11898-1 (Bosch CAN 2.0 part A): SOF (dominant, 0), the 11 identifier bits MSB first, RTR
//! (0, a data frame), IDE (0, base format), r0 (0), the 4 DLC bits, the data bytes MSB first, the
//! 15-bit CRC sequence (CRC-15/CAN: polynomial 0x4599, initial value 0, over SOF .. data), then
//! the fixed-form tail: CRC delimiter, ACK slot, ACK delimiter, 7 EOF bits and 3 intermission
//! bits (13 bits, [`TAIL_BITS`]). SOF through the CRC sequence is bit-stuffed: after five
//! consecutive bits of equal value the transmitter inserts one complementary bit, and that stuff
//! bit is the first bit of the next run (so a stuff bit may follow the last CRC bit; the CRC
//! delimiter itself is never stuffed). The stuffing is computed over the real bit sequence,
//! CRC included, not estimated.
//!
//! Bounds, all including the 3-bit intermission, for `n` data bytes:
//!
//! - [`frame_bits_unstuffed`]: 47 + 8n (44 bits of frame + 3 of intermission), no stuff bits;
//! - [`worst_case_bits`]: 55 + 10n, the classic bound of Davis, Burns, Bril and Lukkien,
//!   "Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised",
//!   Real-Time Systems 35 (2007): 34 + 8n stuffable bits carry at most ⌊(34 + 8n − 1)/4⌋ stuff
//!   bits (5 bits for the first, 4 for each next), plus 13 tail bits;
//! - [`max_frame_bits`]: the exact maximum over every identifier and payload of each length,
//!   53, 62, 72, 83, 93, 102, 113, 124, 133 for n = 0..=8. No base-format frame reaches the
//!   55 + 10n bound: RTR, IDE and r0 are three fixed dominant bits in a row and the CRC is a
//!   function of the rest, so the alternating 4-bit runs the bound assumes cannot line up
//!   (the gap is 1 to 3 bits). The table comes from an exact dynamic programme over the CRC
//!   register and the stuffing state, `scripts/witness/can_bits.py worst`; a frame reaching
//!   each maximum is pinned in the tests.
//!
//! [`ERROR_FRAME_BITS`] = 23 is an error frame as it holds the bus in the worst case: an active
//! error flag (6 dominant bits), the other nodes' superposed flags echoing it for up to 6 more
//! bits, the 8-bit error delimiter and the 3-bit intermission.
//!
//! ## Relation to can-utils' `canbusload`
//!
//! `canbusload` (linux-can/can-utils, `canframelen.c`, read at commit 95aae6b) counts a frame
//! with `can_frame_length(frame, mode, CAN_MTU)`, documented as "the number of bits a frame
//! needs on the wire (including inter frame space)". Its exact mode (`canbusload -e`,
//! `CFL_EXACT`) builds the same bit sequence, computes the same CRC-15 (pycrc, width 15, poly
//! 0x4599, init 0, no reflection), counts the stuff bits over SOF .. CRC with a stuff bit
//! allowed right after the last CRC bit (`if (i <= end) stuffed++;`), and ends with (lines
//! 233-236 of `canframelen.c`, in `cfl_exact`)
//!
//! ```c
//! return end - start + stuffed +
//!     3 +     /* CRC del, ACK, ACK del */
//!     7 +     /* EOF */
//!     3;      /* IFS */
//! ```
//!
//! so its count is ours, intermission included, with no constant between them:
//! [`canbusload_bits`] is [`frame_bits`]. Its other modes are ours too: `CFL_NO_BITSTUFFING`
//! (`canbusload -i`) is `47 + frame->len * 8` = [`frame_bits_unstuffed`], and `CFL_WORSTCASE`
//! (the default) is `55 + frame->len * 10` = [`worst_case_bits`] (versions before 2014, commit
//! d6b576c, used `(269 + 48n) / 5` there, a smaller estimate). The Python witness,
//! `scripts/witness/can_bits.py`, written from the standard and not from this code, agrees
//! with this module on the pinned vectors and agreed with `canframelen.c` compiled on its own
//! over 200 000 random frames. (The can-utils package installed here, 2020.11.0, postdates
//! all three formulas.) `canbusload` reports `bits × 100 / bitrate` per interval, an
//! integer percentage: [`WireStats::load`] × 100 before truncation.
//!
//! # The bus
//!
//! [`Wire`] is one medium shared by every sender. Each sender (a small index) has one FIFO of
//! frames waiting, as a CAN controller with a single transmit buffer (or a SocketCAN queue in
//! front of one) has: a sender's frames go out in the order it offered them, whatever their
//! identifiers, and arbitration is among the heads of the senders' queues. This is the
//! realistic model for the rig's nodes (one TX path each); a controller with several mailboxes
//! that sends its lowest id first would be a priority queue instead, which this model is not.
//! A sender's queue is unbounded unless given a limit ([`Wire::set_queue_limit`],
//! [`Wire::with_queue_limit`]): a frame offered to a full queue is dropped, as a full SocketCAN
//! queue refuses a write. Unbounded, a node that offers faster than the bus carries builds a
//! backlog that it keeps sending after it stops offering; bounded, its flood ends with its
//! offers (a babbling node is best modelled with a small limit).
//!
//! - When the bus is idle and frames are waiting, a transmission starts at
//!   max(bus free time, earliest offer time among the heads).
//! - Among the heads offered at or before that start instant, an error frame goes first, then
//!   the lowest identifier wins arbitration; equal identifiers (two senders sending the same id,
//!   which a real bus forbids) go by sender index, then offer order.
//! - A frame is delivered to the receivers at the end of its last EOF bit, start +
//!   (bits − 3) bit times, and the bus is free again after the intermission, start + bits bit
//!   times. (A receiver of a real controller takes the frame one bit earlier, at the last but
//!   one EOF bit; the transmitter at the end of EOF, as here.)
//! - An error frame ([`Wire::offer_error_frame`]) interrupts nothing already committed: it goes
//!   first at the next arbitration and holds the bus [`ERROR_FRAME_BITS`]; it is "delivered"
//!   20 bit times after its start (the end of its delimiter) so receivers can count it.
//!
//! ## Causality
//!
//! A transmission is committed only once the caller has advanced the model to its start
//! ([`Wire::pop_due`] with `now` ≥ start), because until then a frame offered later, but before
//! that start, could still win the arbitration. Callers must therefore offer frames in
//! nondecreasing time, and offer everything of instant `t` before calling `pop_due(t)`; between
//! offers they call `pop_due` as time passes (a real-time caller sleeps until
//! [`Wire::next_due`] or the next received frame, whichever comes first). An offer with a time
//! earlier than the start of the last committed transmission is treated as offered at that start
//! (and counted in [`WireStats::late_offers`]): it cannot take back an arbitration already
//! decided. An offer earlier than a `now` already passed, but not earlier than the last start, is
//! taken at its own time: the bus may have been idle then, and its delivery may already be due.
//!
//! # Limits
//!
//! No bit errors, no lost arbitration by a bit error, no retransmission: an error frame occupies
//! the bus and nothing else (the frame it would have destroyed is neither cut short nor sent
//! again; a caller that wants that offers the frame again). No error counters, error-passive
//! suspend transmission or bus-off; no overload frames; no remote frames; no extended (29-bit)
//! identifiers (an id is taken modulo 2^11); no CAN FD. No propagation delay, sample point or
//! oscillator tolerance: every bit is exactly 1/bitrate, and a transmission may start at any
//! instant (a hard synchronisation on an idle bus). A frame whose `len` exceeds 8 is counted as
//! an 8-byte frame (DLC 8).

use std::collections::VecDeque;

use ifoc_protocol::Frame;
use serde::{Deserialize, Serialize, Serializer};

/// The bits after the CRC sequence: CRC delimiter, ACK slot, ACK delimiter (3), EOF (7) and
/// the intermission (3). Never stuffed.
pub const TAIL_BITS: u32 = 13;

/// The intermission (interframe space) between two frames, in bits: included in
/// [`frame_bits`]; the bus is free at its end.
pub const IFS_BITS: u32 = 3;

/// An error frame as it holds the bus, worst case, intermission included: active error flag
/// (6) + the other nodes' flags echoing it (up to 6) + error delimiter (8) + intermission (3).
pub const ERROR_FRAME_BITS: u32 = 23;

/// The lowest bitrate [`check_bitrate`] accepts, bit/s.
pub const MIN_BITRATE: u32 = 10_000;

/// The highest bitrate [`check_bitrate`] accepts, bit/s (the top of classic CAN).
pub const MAX_BITRATE: u32 = 1_000_000;

/// The `from` of an error frame's [`Delivery`]: error frames have no sender in this model.
pub const ERROR_SENDER: usize = usize::MAX;

/// The upper end of the delay histogram's 1 µs buckets, in µs; longer delays share one
/// overflow bucket (their quantiles read as the maximum).
pub const DELAY_HISTOGRAM_US: usize = 10_000;

/// The exact maximum of [`frame_bits`] for each payload length 0..=8 (see the module docs).
const MAX_FRAME_BITS: [u32; 9] = [53, 62, 72, 83, 93, 102, 113, 124, 133];

/// CRC-15/CAN: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1.
const CRC15_POLY: u16 = 0x4599;

/// The number of data bytes a frame carries on the wire: `len`, at most 8.
fn data_len(len: u8) -> u32 {
    u32::from(len.min(8))
}

/// The bits of a frame on the wire from SOF to the end of its 3-bit intermission, stuff bits
/// included, computed exactly over its identifier, payload and CRC (see the module docs).
///
/// The identifier is taken modulo 2^11; a `len` over 8 counts as 8. Equal to can-utils'
/// `can_frame_length(frame, CFL_EXACT, CAN_MTU)`.
pub fn frame_bits(frame: &Frame) -> u32 {
    stuffed_part(frame).sent + TAIL_BITS
}

/// The stuff bits [`frame_bits`] contains: `frame_bits(frame) − frame_bits_unstuffed(len)`.
pub fn stuff_bits(frame: &Frame) -> u32 {
    stuffed_part(frame).stuffed
}

/// The 15-bit CRC sequence the frame carries (CRC-15/CAN over SOF .. the last data bit).
pub fn frame_crc15(frame: &Frame) -> u16 {
    stuffed_part(frame).crc
}

/// can-utils' `canbusload -e` count of a frame (`can_frame_length(.., CFL_EXACT, ..)`): the
/// same convention as [`frame_bits`], intermission included, so the same number. Kept as its
/// own name for comparisons with `canbusload`'s output.
pub fn canbusload_bits(frame: &Frame) -> u32 {
    frame_bits(frame)
}

/// A frame of `len` data bytes without stuff bits, intermission included: 47 + 8·len
/// (44 + 8·len bits of frame, 3 of intermission); can-utils' `CFL_NO_BITSTUFFING`. A `len` over
/// 8 counts as 8.
pub fn frame_bits_unstuffed(len: u8) -> u32 {
    47 + 8 * data_len(len)
}

/// The classic upper bound of a frame of `len` data bytes with stuff bits, intermission
/// included: 55 + 10·len (Davis et al. 2007; can-utils' `CFL_WORSTCASE`). [`frame_bits`] never
/// exceeds it and, for base-format frames, never reaches it: see [`max_frame_bits`].
pub fn worst_case_bits(len: u8) -> u32 {
    55 + 10 * data_len(len)
}

/// The exact maximum of [`frame_bits`] over every identifier and payload of `len` bytes,
/// intermission included: 53, 62, 72, 83, 93, 102, 113, 124, 133 for 0..=8 bytes, 1 to 3 bits
/// under [`worst_case_bits`] (computed by `scripts/witness/can_bits.py worst`).
pub fn max_frame_bits(len: u8) -> u32 {
    MAX_FRAME_BITS[data_len(len) as usize]
}

/// Accepts a bitrate in [`MIN_BITRATE`]..=[`MAX_BITRATE`] bit/s, for configuration checks;
/// [`Wire::new`] itself takes any positive bitrate.
pub fn check_bitrate(bitrate: u32) -> Result<(), String> {
    if (MIN_BITRATE..=MAX_BITRATE).contains(&bitrate) {
        Ok(())
    } else {
        Err(format!(
            "CAN bitrate {bitrate} bit/s is outside {MIN_BITRATE}..={MAX_BITRATE} bit/s"
        ))
    }
}

/// The bit sequence SOF .. CRC as it goes through the CRC register and the stuffing rule.
#[derive(Clone, Copy)]
struct Stuffer {
    /// The CRC-15 register.
    crc: u16,
    /// Bits sent so far, stuff bits included.
    sent: u32,
    /// Stuff bits among them.
    stuffed: u32,
    /// The value of the last bit on the wire and the length of its run (0 before SOF).
    run_bit: bool,
    run: u8,
}

impl Stuffer {
    const fn new() -> Self {
        Self {
            crc: 0,
            sent: 0,
            stuffed: 0,
            run_bit: false,
            run: 0,
        }
    }

    /// One bit through the CRC register (ISO 11898-1: CRC_NXT = bit xor CRC_RG(14); shift;
    /// if CRC_NXT, xor the polynomial).
    fn crc_bit(&mut self, bit: bool) {
        let next = bit ^ (self.crc & 0x4000 != 0);
        self.crc = (self.crc << 1) & 0x7FFF;
        if next {
            self.crc ^= CRC15_POLY;
        }
    }

    /// One bit onto the wire, followed by a stuff bit if it ends a run of five.
    fn send_bit(&mut self, bit: bool) {
        self.sent += 1;
        if self.run > 0 && bit == self.run_bit {
            self.run += 1;
        } else {
            self.run_bit = bit;
            self.run = 1;
        }
        if self.run == 5 {
            self.sent += 1;
            self.stuffed += 1;
            self.run_bit = !bit;
            self.run = 1;
        }
    }

    /// The low `width` bits of `value`, MSB first, through the CRC and onto the wire.
    fn field(&mut self, value: u32, width: u32) {
        for k in (0..width).rev() {
            let bit = (value >> k) & 1 == 1;
            self.crc_bit(bit);
            self.send_bit(bit);
        }
    }
}

/// SOF .. CRC of a frame, sent: `crc` is the frame's CRC, `sent` its stuffed length.
fn stuffed_part(frame: &Frame) -> Stuffer {
    let n = data_len(frame.len);
    let mut s = Stuffer::new();
    s.field(0, 1); // SOF
    s.field(frame.id & 0x7FF, 11);
    s.field(0, 3); // RTR, IDE, r0: a base-format data frame
    s.field(n, 4); // DLC
    for &byte in &frame.data[..n as usize] {
        s.field(u32::from(byte), 8);
    }
    let crc = s.crc;
    for k in (0..15).rev() {
        s.send_bit((crc >> k) & 1 == 1);
    }
    s
}

/// What went over the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WireItem {
    /// A data frame.
    Frame(Frame),
    /// An error frame ([`ERROR_FRAME_BITS`] on the bus).
    ErrorFrame,
}

impl WireItem {
    /// The bits it holds the bus, intermission included.
    pub fn bits(&self) -> u32 {
        match self {
            WireItem::Frame(frame) => frame_bits(frame),
            WireItem::ErrorFrame => ERROR_FRAME_BITS,
        }
    }
}

/// A transmission as the receivers see it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Delivery {
    /// When the receivers have it (s): the end of its last EOF bit, `start + (bits − 3)` bit
    /// times (an error frame: the end of its delimiter, `start + 20` bit times).
    pub at: f64,
    /// Who sent it: the `from` of [`Wire::offer`], or [`ERROR_SENDER`] for an error frame.
    pub from: usize,
    /// The frame, or an error frame.
    pub what: WireItem,
    /// When it was offered (s), after the late-offer rule of the module docs.
    pub offered: f64,
    /// When its SOF went on the bus (s).
    pub start: f64,
    /// The bits it held the bus, intermission included (the bus is free at `start + bits`
    /// bit times).
    pub bits: u32,
}

/// A frame waiting in its sender's queue.
#[derive(Clone, Copy, Debug)]
struct Pending {
    offered: f64,
    seq: u64,
    frame: Frame,
}

/// One sender's transmit FIFO.
#[derive(Clone, Debug)]
struct SenderQueue {
    from: usize,
    /// The most frames it holds waiting; an offer beyond is dropped.
    limit: usize,
    frames: VecDeque<Pending>,
}

/// The winner of the next arbitration.
#[derive(Clone, Copy, Debug)]
enum Next {
    /// The error frame at the front of the error queue.
    Error,
    /// The head of `senders[i]`.
    Sender(usize),
}

/// One classic CAN bus: frames offered by senders, arbitrated, delivered when a real wire would
/// deliver them (see the module docs for the model and its limits).
#[derive(Clone, Debug)]
pub struct Wire {
    bitrate: u32,
    bit_time: f64,
    /// One FIFO per sender seen so far, in order of first offer; kept (empty) when drained.
    senders: Vec<SenderQueue>,
    /// The capacity a new sender's FIFO starts with.
    queue_capacity: usize,
    /// The queue limit a new sender starts with.
    default_limit: usize,
    /// Offer times and sequence numbers of the error frames waiting.
    errors: VecDeque<(f64, u64)>,
    /// Committed transmissions not yet popped, in delivery order.
    inflight: VecDeque<Delivery>,
    /// When the bus is free after the last committed transmission (−∞ before the first).
    bus_free: f64,
    /// The start of the last committed transmission (−∞ before the first).
    last_start: f64,
    /// Offer counter: the tie-break of equal keys.
    seq: u64,
    /// Frames and error frames waiting, not committed.
    pending: usize,
    stats: WireStats,
}

/// What a node's transmit queue holds by default in the rig's buses ([`node_wire`]): Linux's
/// default `txqueuelen` for a CAN interface. A frame sent to a full queue is lost, as the
/// write fails with `ENOBUFS` on a real interface.
pub const NODE_QUEUE: usize = 10;

/// What a fault's babbling node holds waiting for the bus: its controller's transmit buffer.
/// Its flood holds the bus while it babbles, not for the backlog of what it offered faster than
/// the bus carries (see [`Wire::set_queue_limit`]).
pub const BABBLER_QUEUE: usize = 1;

/// The wire of the rig's buses (the in-process bus, `rig gateway`): every sender's queue holds
/// [`NODE_QUEUE`] frames, the faults' sender `fault_sender` (a babbling node) [`BABBLER_QUEUE`].
pub fn node_wire(bitrate: u32, fault_sender: usize) -> Wire {
    let mut w = Wire::new(bitrate).with_queue_limit(NODE_QUEUE);
    w.set_queue_limit(fault_sender, BABBLER_QUEUE);
    w
}

/// The senders [`Wire::new`] preallocates for.
const DEFAULT_SENDERS: usize = 8;
/// The frames per sender [`Wire::new`] preallocates for.
const DEFAULT_QUEUE: usize = 64;

impl Wire {
    /// An idle bus at `bitrate` bit/s, with room for 8 senders of 64 waiting frames each
    /// before anything is allocated again. Any positive bitrate is modelled (0 counts as 1);
    /// validate configured ones with [`check_bitrate`].
    pub fn new(bitrate: u32) -> Self {
        Self::with_capacity(bitrate, DEFAULT_SENDERS, DEFAULT_QUEUE)
    }

    /// An idle bus with room for `senders` senders of `per_sender` waiting frames each: within
    /// that, offering and popping never allocate (a new sender's FIFO is allocated at its first
    /// offer; more frames or senders than this grow the queues).
    pub fn with_capacity(bitrate: u32, senders: usize, per_sender: usize) -> Self {
        let bitrate = bitrate.max(1);
        let per_sender = per_sender.max(1);
        Self {
            bitrate,
            bit_time: 1.0 / f64::from(bitrate),
            senders: Vec::with_capacity(senders),
            queue_capacity: per_sender,
            default_limit: usize::MAX,
            errors: VecDeque::with_capacity(16),
            inflight: VecDeque::with_capacity(senders.max(1) * per_sender + 16),
            bus_free: f64::NEG_INFINITY,
            last_start: f64::NEG_INFINITY,
            seq: 0,
            pending: 0,
            stats: WireStats::new(bitrate),
        }
    }

    /// The bitrate, bit/s.
    pub fn bitrate(&self) -> u32 {
        self.bitrate
    }

    /// One bit time, s.
    pub fn bit_time(&self) -> f64 {
        self.bit_time
    }

    /// A frame offered at time `t` (s) by sender `from` (a small index; frames of one sender
    /// keep their order even with equal ids). `t` earlier than the last committed start (or
    /// NaN) is taken as that start: see the module docs on causality.
    ///
    /// A sender whose queue is at its limit ([`Wire::set_queue_limit`]; none by default) drops
    /// the frame instead, as a full SocketCAN queue refuses a write with `ENOBUFS`; it is
    /// counted in [`WireStats::dropped`].
    pub fn offer(&mut self, t: f64, from: usize, frame: Frame) {
        self.stats.offered += 1;
        let i = self.sender(from);
        if self.senders[i].frames.len() >= self.senders[i].limit {
            self.stats.dropped += 1;
            return;
        }
        let offered = self.offer_time(t);
        let seq = self.next_seq();
        self.senders[i].frames.push_back(Pending {
            offered,
            seq,
            frame,
        });
        self.waiting_one_more();
    }

    /// Every sender's queue, from now on and for senders not seen yet, holds at most `limit`
    /// frames waiting (at least 1), not counting the one on the bus; see
    /// [`Wire::set_queue_limit`].
    pub fn with_queue_limit(mut self, limit: usize) -> Self {
        self.default_limit = limit.max(1);
        for q in &mut self.senders {
            q.limit = self.default_limit;
        }
        self
    }

    /// Sender `from`'s queue holds at most `limit` frames waiting (at least 1), not counting
    /// the one on the bus; a frame offered while it is full is dropped. Unlimited by default.
    /// A babbling node is a sender with a small limit: its flood then holds the bus while it
    /// offers and for at most `limit` frames more, instead of the backlog of everything it
    /// offered faster than the bus carries. (A real node's limit is its controller's transmit
    /// buffers plus the interface's queue, `txqueuelen`.) Frames already waiting beyond a
    /// lowered limit stay.
    pub fn set_queue_limit(&mut self, from: usize, limit: usize) {
        let i = self.sender(from);
        self.senders[i].limit = limit.max(1);
    }

    /// The index of sender `from`'s queue, made at its first use.
    fn sender(&mut self, from: usize) -> usize {
        match self.senders.iter().position(|q| q.from == from) {
            Some(i) => i,
            None => {
                self.senders.push(SenderQueue {
                    from,
                    limit: self.default_limit,
                    frames: VecDeque::with_capacity(self.queue_capacity),
                });
                self.senders.len() - 1
            }
        }
    }

    /// An error frame put on the bus at `t` (s): it takes the bus at once; it interrupts
    /// nothing already committed in this model: it goes first at the next arbitration, ahead
    /// of every id, and occupies [`ERROR_FRAME_BITS`]. `t` is treated as in [`Wire::offer`].
    pub fn offer_error_frame(&mut self, t: f64) {
        let offered = self.offer_time(t);
        let seq = self.next_seq();
        self.errors.push_back((offered, seq));
        self.waiting_one_more();
    }

    /// Advances the model to `now` (s), committing every transmission that starts at or before
    /// `now`, and returns the next delivery due at or before `now`, if any, in delivery order.
    /// Call it until it returns `None` to take everything due.
    pub fn pop_due(&mut self, now: f64) -> Option<Delivery> {
        if self.stats.latest_now_s.is_none_or(|latest| now > latest) {
            self.stats.latest_now_s = Some(now);
        }
        while let Some((start, next)) = self.next_transmission() {
            if start > now {
                break;
            }
            self.commit(start, next);
        }
        if self.inflight.front().is_some_and(|d| d.at <= now) {
            let delivery = self.inflight.pop_front()?;
            self.stats.record(&delivery);
            Some(delivery)
        } else {
            None
        }
    }

    /// The next delivery already committed whose time is at or before `until` (s), without
    /// committing anything: for a real-time caller that sends a little ahead of the delivery
    /// time to make up for its own wake-up latency, while arbitration stays decided at the
    /// true time ([`Wire::pop_due`]).
    pub fn pop_committed(&mut self, until: f64) -> Option<Delivery> {
        if self.inflight.front().is_some_and(|d| d.at <= until) {
            let delivery = self.inflight.pop_front()?;
            self.stats.record(&delivery);
            Some(delivery)
        } else {
            None
        }
    }

    /// The time (s) of the next delivery already committed, or of the next one that would be
    /// if nothing else is offered (for a real-time caller to sleep until); `None` when nothing
    /// is waiting.
    pub fn next_due(&self) -> Option<f64> {
        if let Some(d) = self.inflight.front() {
            return Some(d.at);
        }
        let (start, next) = self.next_transmission()?;
        let bits = match next {
            Next::Error => ERROR_FRAME_BITS,
            Next::Sender(i) => frame_bits(&self.senders[i].frames.front()?.frame),
        };
        Some(start + f64::from(bits - IFS_BITS) * self.bit_time)
    }

    /// When the next transmission not yet committed would start if nothing else is offered
    /// (s), and when the next committed one is delivered: the two instants a real-time caller
    /// must be awake at (to commit it by [`Wire::pop_due`], and to send it).
    pub fn next_instants(&self) -> (Option<f64>, Option<f64>) {
        (
            self.next_transmission().map(|(start, _)| start),
            self.inflight.front().map(|d| d.at),
        )
    }

    /// Frames and error frames offered and not yet committed to the bus.
    pub fn pending(&self) -> usize {
        self.pending
    }

    /// Transmissions committed and not yet popped.
    pub fn in_flight(&self) -> usize {
        self.inflight.len()
    }

    /// When the bus is free after the last committed transmission (s), `None` before the first.
    pub fn bus_free_at(&self) -> Option<f64> {
        self.bus_free.is_finite().then_some(self.bus_free)
    }

    /// A copy of the statistics of what has been delivered (popped) so far. Copies the delay
    /// histogram (one allocation); [`Wire::stats_ref`] does not.
    pub fn stats(&self) -> WireStats {
        self.stats.clone()
    }

    /// The statistics of what has been delivered (popped) so far, by reference.
    pub fn stats_ref(&self) -> &WireStats {
        &self.stats
    }

    fn next_seq(&mut self) -> u64 {
        let seq = self.seq;
        self.seq += 1;
        seq
    }

    fn waiting_one_more(&mut self) {
        self.pending += 1;
        self.stats.max_pending = self.stats.max_pending.max(self.pending);
    }

    /// The offer time after the late-offer rule, and the first offer time for the stats.
    fn offer_time(&mut self, t: f64) -> f64 {
        let t = if t >= self.last_start && t > f64::NEG_INFINITY {
            t
        } else {
            self.stats.late_offers += 1;
            if self.last_start.is_finite() {
                self.last_start
            } else {
                0.0
            }
        };
        if self.stats.first_offer_s.is_none() {
            self.stats.first_offer_s = Some(t);
        }
        t
    }

    /// The start and the winner of the next transmission if nothing else is offered.
    fn next_transmission(&self) -> Option<(f64, Next)> {
        let mut earliest = self.errors.front().map(|&(t, _)| t);
        for q in &self.senders {
            if let Some(p) = q.frames.front() {
                earliest = Some(earliest.map_or(p.offered, |e| e.min(p.offered)));
            }
        }
        let start = self.bus_free.max(earliest?);
        if self.errors.front().is_some_and(|&(t, _)| t <= start) {
            return Some((start, Next::Error));
        }
        let mut best: Option<((u32, usize, u64), usize)> = None;
        for (i, q) in self.senders.iter().enumerate() {
            let Some(p) = q.frames.front() else { continue };
            if p.offered > start {
                continue;
            }
            let key = (p.frame.id & 0x7FF, q.from, p.seq);
            if best.is_none_or(|(k, _)| key < k) {
                best = Some((key, i));
            }
        }
        best.map(|(_, i)| (start, Next::Sender(i)))
    }

    /// Puts the winner on the bus at `start`.
    fn commit(&mut self, start: f64, next: Next) {
        let (what, from, offered) = match next {
            Next::Error => {
                let Some((t, _)) = self.errors.pop_front() else {
                    return;
                };
                (WireItem::ErrorFrame, ERROR_SENDER, t)
            }
            Next::Sender(i) => {
                let q = &mut self.senders[i];
                let Some(p) = q.frames.pop_front() else {
                    return;
                };
                (WireItem::Frame(p.frame), q.from, p.offered)
            }
        };
        let bits = what.bits();
        self.pending -= 1;
        self.last_start = start;
        self.bus_free = start + f64::from(bits) * self.bit_time;
        self.inflight.push_back(Delivery {
            at: start + f64::from(bits - IFS_BITS) * self.bit_time,
            from,
            what,
            offered,
            start,
            bits,
        });
    }
}

/// What a [`Wire`] has delivered: counts, bus time and the offer-to-delivery delays of its
/// data frames. Serialises with the delay histogram as `[µs, count]` pairs of its nonempty
/// 1 µs buckets (the last bucket, [`DELAY_HISTOGRAM_US`], holds every longer delay).
#[derive(Clone, Debug, Serialize, schemars::JsonSchema)]
pub struct WireStats {
    /// The bus's bitrate, bit/s.
    pub bitrate: u32,
    /// Data frames offered, dropped ones included.
    pub offered: u64,
    /// Data frames dropped because their sender's queue was full ([`Wire::set_queue_limit`]).
    pub dropped: u64,
    /// Offers (frames and error frames) taken at the last committed start because their time
    /// was earlier (the causality rule of the module docs).
    pub late_offers: u64,
    /// The most frames and error frames waiting at once, not yet committed.
    pub max_pending: usize,
    /// Data frames delivered.
    pub frames: u64,
    /// Error frames delivered.
    pub error_frames: u64,
    /// Bits delivered (frames and error frames, intermissions included).
    pub bits: u64,
    /// Bus time of what was delivered, s: `bits / bitrate`.
    pub busy_s: f64,
    /// The time of the first offer, s.
    pub first_offer_s: Option<f64>,
    /// The latest `now` given to [`Wire::pop_due`], s.
    pub latest_now_s: Option<f64>,
    /// Sum of the data frames' delays (offer → delivery), s.
    pub delay_sum_s: f64,
    /// The shortest delay, s.
    pub delay_min_s: Option<f64>,
    /// The longest delay, s.
    pub delay_max_s: Option<f64>,
    /// Delays in 1 µs buckets, `[k]` = [k, k+1) µs, the last one everything from
    /// [`DELAY_HISTOGRAM_US`] µs on.
    #[serde(rename = "delay_histogram_us", serialize_with = "sparse_histogram")]
    histogram: Vec<u64>,
}

/// The nonempty buckets of a histogram as `[index, count]` pairs.
fn sparse_histogram<S: Serializer>(histogram: &[u64], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(
        histogram
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(k, &c)| (k, c)),
    )
}

impl WireStats {
    fn new(bitrate: u32) -> Self {
        Self {
            bitrate,
            offered: 0,
            dropped: 0,
            late_offers: 0,
            max_pending: 0,
            frames: 0,
            error_frames: 0,
            bits: 0,
            busy_s: 0.0,
            first_offer_s: None,
            latest_now_s: None,
            delay_sum_s: 0.0,
            delay_min_s: None,
            delay_max_s: None,
            histogram: vec![0; DELAY_HISTOGRAM_US + 1],
        }
    }

    fn record(&mut self, d: &Delivery) {
        self.bits += u64::from(d.bits);
        self.busy_s = self.bits as f64 / f64::from(self.bitrate);
        match d.what {
            WireItem::ErrorFrame => self.error_frames += 1,
            WireItem::Frame(_) => {
                self.frames += 1;
                let delay = (d.at - d.offered).max(0.0);
                self.delay_sum_s += delay;
                self.delay_min_s = Some(self.delay_min_s.map_or(delay, |m| m.min(delay)));
                self.delay_max_s = Some(self.delay_max_s.map_or(delay, |m| m.max(delay)));
                let bucket = ((delay * 1e6) as usize).min(DELAY_HISTOGRAM_US);
                self.histogram[bucket] += 1;
            }
        }
    }

    /// The bus load over a span of `span_s` seconds: busy time / span (0 for a span ≤ 0).
    pub fn load(&self, span_s: f64) -> f64 {
        if span_s > 0.0 {
            self.busy_s / span_s
        } else {
            0.0
        }
    }

    /// From the first offer to the latest `now` given to [`Wire::pop_due`], s (0 before both).
    pub fn span_s(&self) -> f64 {
        match (self.first_offer_s, self.latest_now_s) {
            (Some(first), Some(latest)) if latest > first => latest - first,
            _ => 0.0,
        }
    }

    /// The mean delay of the data frames, s.
    pub fn mean_delay(&self) -> Option<f64> {
        (self.frames > 0).then(|| self.delay_sum_s / self.frames as f64)
    }

    /// The `q`-quantile (0..=1, nearest rank) of the data frames' delays, s, read from the
    /// histogram: the upper edge of its 1 µs bucket, capped at the maximum delay, so at most
    /// 1 µs above the true quantile and never above the maximum; a quantile in the overflow
    /// bucket reads as the maximum. `None` with no delivered frame or `q` outside 0..=1.
    pub fn delay_quantile(&self, q: f64) -> Option<f64> {
        if self.frames == 0 || !(0.0..=1.0).contains(&q) {
            return None;
        }
        let max = self.delay_max_s?;
        let rank = ((q * self.frames as f64).ceil() as u64).clamp(1, self.frames);
        let mut seen = 0;
        for (k, &count) in self.histogram.iter().enumerate() {
            seen += count;
            if seen >= rank {
                if k == DELAY_HISTOGRAM_US {
                    return Some(max);
                }
                return Some(((k + 1) as f64 * 1e-6).min(max));
            }
        }
        Some(max)
    }

    /// The headline numbers: frames, error frames, the load over `span_s` seconds (the run's
    /// length, say; [`WireStats::span_s`] is the model's own view of it), and the p50, p99,
    /// mean and maximum delay in µs.
    pub fn summary(&self, span_s: f64) -> WireSummary {
        let us = |s: Option<f64>| s.map(|s| s * 1e6);
        WireSummary {
            frames: self.frames,
            dropped: self.dropped,
            error_frames: self.error_frames,
            load: self.load(span_s),
            span_s,
            p50_us: us(self.delay_quantile(0.5)),
            p99_us: us(self.delay_quantile(0.99)),
            mean_us: us(self.mean_delay()),
            max_us: us(self.delay_max_s),
        }
    }
}

/// The headline numbers of a [`WireStats`] ([`WireStats::summary`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct WireSummary {
    /// Data frames delivered.
    pub frames: u64,
    /// Data frames lost because their sender's transmit queue was full.
    #[serde(default)]
    pub dropped: u64,
    /// Error frames delivered.
    pub error_frames: u64,
    /// Busy time over [`WireSummary::span_s`] (0 for an empty span).
    pub load: f64,
    /// The span the load is over, s.
    pub span_s: f64,
    /// Median offer-to-delivery delay of the data frames, µs.
    pub p50_us: Option<f64>,
    /// 99th percentile delay, µs.
    pub p99_us: Option<f64>,
    /// Mean delay, µs.
    pub mean_us: Option<f64>,
    /// Longest delay, µs.
    pub max_us: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (id, payload, CRC-15, bits incl. IFS), from `python3 scripts/witness/can_bits.py
    /// vectors`, which builds each frame's bits as a list and stuffs them one by one, with its
    /// own CRC-15 (and agrees with can-utils' canframelen.c). Rerun it to regenerate.
    const WITNESS: [(u32, &[u8], u16, u32); 10] = [
        (0x000, &[], 0x0000, 53),
        (0x7FF, &[], 0x272F, 50),
        (
            0x100,
            &[0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00],
            0x34A8,
            126,
        ),
        (
            0x7FF,
            &[0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF],
            0x4C89,
            126,
        ),
        (
            0x123,
            &[0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88],
            0x4237,
            112,
        ),
        (
            0x555,
            &[0xAA, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA],
            0x7DCE,
            112,
        ),
        (0x101, &[0x01, 0x02, 0x03], 0x2919, 76),
        (0x0F0, &[0x0F, 0xF0, 0x00, 0xFF], 0x7104, 87),
        (0x120, &[0xDE, 0xAD, 0xBE, 0xEF, 0x00, 0x01], 0x53CE, 100),
        (0x3C3, &[0x5A], 0x7D23, 57),
    ];

    /// (payload length, the most bits any frame of that length takes, one such frame), from
    /// `$(bash scripts/pyenv.sh | tail -n1) scripts/witness/can_bits.py worst` (an exact
    /// dynamic programme over the CRC register and the stuffing state; needs numpy).
    const WORST: [(u8, u32, u32, &[u8]); 9] = [
        (0, 53, 0x000, &[]),
        (1, 62, 0x4F8, &[0xFF]),
        (2, 72, 0x007, &[0x0F, 0x0F]),
        (3, 83, 0x07D, &[0xC0, 0x1E, 0x1E]),
        (4, 93, 0x03E, &[0x10, 0x78, 0x03, 0xFE]),
        (5, 102, 0x002, &[0xF0, 0xF0, 0xF0, 0xFF, 0xC0]),
        (6, 113, 0x03E, &[0x0F, 0x00, 0x78, 0x78, 0x7C, 0x1E]),
        (7, 124, 0x01F, &[0x87, 0x87, 0xC1, 0xE1, 0xE1, 0xE1, 0xE1]),
        (
            8,
            133,
            0x078,
            &[0x01, 0xE1, 0xE1, 0xE1, 0xE1, 0xE1, 0xE0, 0x0F],
        ),
    ];

    /// xorshift64: the tests' deterministic randomness.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            self.0 = x;
            x
        }

        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }

        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }

        fn frame(&mut self) -> Frame {
            let id = self.below(0x800) as u32;
            let len = self.below(9) as usize;
            let mut data = [0u8; 8];
            for b in &mut data[..len] {
                *b = self.next() as u8;
            }
            Frame::from_payload(id, &data[..len]).unwrap()
        }
    }

    fn frame(id: u32, payload: &[u8]) -> Frame {
        Frame::from_payload(id, payload).unwrap()
    }

    /// Pops everything due at `now`.
    fn drain(wire: &mut Wire, now: f64, into: &mut Vec<Delivery>) {
        while let Some(d) = wire.pop_due(now) {
            into.push(d);
        }
    }

    fn crc15_of_bytes(bytes: &[u8]) -> u16 {
        let mut s = Stuffer::new();
        for &b in bytes {
            for k in (0..8).rev() {
                s.crc_bit((b >> k) & 1 == 1);
            }
        }
        s.crc
    }

    #[test]
    fn crc15_has_the_catalogued_check_value() {
        // CRC-15/CAN in the CRC catalogue: check = 0x059E over the ASCII "123456789".
        assert_eq!(crc15_of_bytes(b"123456789"), 0x059E);
        assert_eq!(crc15_of_bytes(b""), 0);
    }

    #[test]
    fn frame_bits_match_the_python_witness() {
        for (id, payload, crc, bits) in WITNESS {
            let f = frame(id, payload);
            assert_eq!(frame_crc15(&f), crc, "CRC of {id:03X}#{payload:02X?}");
            assert_eq!(frame_bits(&f), bits, "bits of {id:03X}#{payload:02X?}");
            assert_eq!(canbusload_bits(&f), bits);
            assert_eq!(
                stuff_bits(&f),
                bits - frame_bits_unstuffed(f.len),
                "stuff bits of {id:03X}#{payload:02X?}"
            );
        }
    }

    #[test]
    fn an_all_dominant_frame_counted_by_hand() {
        // Id 0, no data: SOF, 11 id bits, RTR, IDE, r0 and DLC are 19 zeros and their CRC is 0,
        // so 34 zeros are stuffed. After a stuff bit (1) the next zero starts a new run, so each
        // stuff bit takes 5 zeros: 6 of them (after zeros 5, 10, .., 30; 4 zeros remain), and
        // 34 + 6 + 13 tail bits = 53.
        let f = frame(0x000, &[]);
        assert_eq!(frame_crc15(&f), 0);
        assert_eq!(stuff_bits(&f), 6);
        assert_eq!(frame_bits(&f), 53);
    }

    #[test]
    fn unstuffed_and_bound_formulas() {
        assert_eq!(frame_bits_unstuffed(0), 47);
        assert_eq!(frame_bits_unstuffed(8), 111);
        assert_eq!(worst_case_bits(0), 55);
        assert_eq!(worst_case_bits(8), 135);
        // Davis et al.: 34 + 8n stuffable bits, at most floor((34 + 8n - 1) / 4) stuff bits,
        // 13 tail bits.
        for n in 0..=8u8 {
            let g = 34 + 8 * u32::from(n);
            assert_eq!(worst_case_bits(n), g + 13 + (g - 1) / 4);
            assert_eq!(frame_bits_unstuffed(n), g + 13);
        }
        // A len past 8 is an 8-byte frame.
        assert_eq!(worst_case_bits(15), 135);
        assert_eq!(max_frame_bits(200), 133);
        let mut f = Frame::new(0x123, [0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88]);
        f.len = 12;
        assert_eq!(frame_bits(&f), 112);
        assert_eq!(ERROR_FRAME_BITS, 6 + 6 + 8 + 3);
    }

    #[test]
    fn the_worst_frames_reach_the_exact_maximum_under_the_bound() {
        for (n, bits, id, payload) in WORST {
            let f = frame(id, payload);
            assert_eq!(f.len, n);
            assert_eq!(frame_bits(&f), bits, "{id:03X}#{payload:02X?}");
            assert_eq!(max_frame_bits(n), bits);
            assert!(bits < worst_case_bits(n), "length {n}");
            assert!(worst_case_bits(n) - bits <= 3, "length {n}");
        }
    }

    #[test]
    fn random_frames_stay_within_the_bounds() {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        for _ in 0..200_000 {
            let f = rng.frame();
            let bits = frame_bits(&f);
            assert!(bits >= frame_bits_unstuffed(f.len), "{f:?}");
            assert!(bits <= max_frame_bits(f.len), "{f:?}: {bits}");
            assert!(bits < worst_case_bits(f.len), "{f:?}: {bits}");
            assert_eq!(bits - frame_bits_unstuffed(f.len), stuff_bits(&f));
        }
    }

    #[test]
    fn bitrates_are_checked() {
        assert!(check_bitrate(9_999).is_err());
        assert!(check_bitrate(10_000).is_ok());
        assert!(check_bitrate(500_000).is_ok());
        assert!(check_bitrate(1_000_000).is_ok());
        assert!(check_bitrate(1_000_001).is_err());
        assert!(check_bitrate(0).unwrap_err().contains("outside"));
        assert_eq!(Wire::new(0).bitrate(), 1);
    }

    #[test]
    fn pop_committed_sends_early_only_what_is_already_on_the_bus() {
        let mut w = Wire::new(500_000);
        let f = Frame::new(0x100, [0; 8]);
        let due = f64::from(frame_bits(&f) - IFS_BITS) * w.bit_time();
        w.offer(0.0, 0, f);
        assert_eq!(
            w.pop_committed(1.0),
            None,
            "nothing committed before pop_due"
        );
        assert_eq!(w.pop_due(0.0), None, "committed at 0, not yet delivered");
        let d = w.pop_committed(due).expect("committed and due by then");
        assert!((d.at - due).abs() < 1e-12);
        // A frame offered later is not committed by pop_committed, however far it looks.
        w.offer(1.0, 1, f);
        assert_eq!(w.pop_committed(10.0), None);
        assert!(w.pop_due(1.0 + due).is_some());
    }

    #[test]
    fn an_idle_bus_delivers_at_the_end_of_eof() {
        for bitrate in [125_000, 250_000, 500_000, 1_000_000] {
            let mut wire = Wire::new(bitrate);
            let f = Frame::new(0x100, [1, 2, 3, 4, 5, 6, 7, 8]);
            let bits = frame_bits(&f);
            let t = 0.012_345;
            wire.offer(t, 0, f);
            let expect = t + f64::from(bits - 3) / f64::from(bitrate);
            assert!((wire.next_due().unwrap() - expect).abs() < 1e-12);
            assert!(wire.pop_due(t).is_none());
            assert!(wire.pop_due(expect - 1e-9).is_none());
            let d = wire.pop_due(expect).unwrap();
            assert!(
                (d.at - expect).abs() < 1e-12,
                "{bitrate}: {} vs {expect}",
                d.at
            );
            assert_eq!((d.start, d.offered, d.from, d.bits), (t, t, 0, bits));
            assert_eq!(d.what, WireItem::Frame(f));
            let free = wire.bus_free_at().unwrap();
            assert!((free - (t + f64::from(bits) / f64::from(bitrate))).abs() < 1e-12);
            assert!(wire.pop_due(1.0).is_none());
            assert_eq!(wire.next_due(), None);
        }
    }

    #[test]
    fn back_to_back_the_lower_id_first_and_the_other_after_the_intermission() {
        let mut wire = Wire::new(500_000);
        let bt = wire.bit_time();
        let high = frame(0x200, &[0xAA; 8]);
        let low = frame(0x100, &[0x55, 0x01]);
        wire.offer(0.0, 0, high);
        wire.offer(0.0, 1, low);
        let mut out = Vec::new();
        drain(&mut wire, 1.0, &mut out);
        assert_eq!(out.len(), 2);
        let (a, b) = (out[0], out[1]);
        assert_eq!((a.what, a.from), (WireItem::Frame(low), 1));
        assert_eq!((b.what, b.from), (WireItem::Frame(high), 0));
        let la = f64::from(frame_bits(&low));
        let lb = f64::from(frame_bits(&high));
        assert!((a.start - 0.0).abs() < 1e-15);
        assert!((a.at - (la - 3.0) * bt).abs() < 1e-12);
        assert!(
            (b.start - la * bt).abs() < 1e-12,
            "second starts when the first's IFS ends"
        );
        assert!((b.at - (la + lb - 3.0) * bt).abs() < 1e-12);
    }

    /// Steps a caller through time in steps of `dt` up to `end`: at each step it offers what is
    /// due (by `offers`, sorted by time), then pops what is due; then drains the rest.
    fn run(wire: &mut Wire, offers: &[(f64, usize, Frame)], dt: f64, end: f64) -> Vec<Delivery> {
        let mut out = Vec::new();
        let mut next = 0;
        let mut k = 0u64;
        loop {
            let now = k as f64 * dt;
            while next < offers.len() && offers[next].0 <= now {
                let (t, from, f) = offers[next];
                wire.offer(t, from, f);
                next += 1;
            }
            drain(wire, now, &mut out);
            if now > end {
                break;
            }
            k += 1;
        }
        drain(wire, f64::INFINITY, &mut out);
        out
    }

    #[test]
    fn a_babbling_id_zero_starves_every_higher_id_for_the_whole_flood() {
        let bitrate = 500_000;
        let mut wire = Wire::new(bitrate);
        let bt = wire.bit_time();
        let mut offers = Vec::new();
        // A flood at id 0x000 (4-byte frames, about 170 µs each), offered every 50 µs for
        // 10 ms: over three times what the bus carries, so its queue only runs dry long after
        // the last offer.
        for k in 0..200u32 {
            offers.push((f64::from(k) * 50e-6, 0, frame(0x000, &k.to_le_bytes())));
        }
        let victim = frame(0x100, &[1, 2, 3, 4, 5, 6, 7, 8]);
        offers.push((1e-3, 1, victim));
        offers.sort_by(|a, b| a.0.total_cmp(&b.0));
        let out = run(&mut wire, &offers, 10e-6, 0.1);
        assert_eq!(out.len(), 201);
        let v = out.iter().position(|d| d.from == 1).unwrap();
        assert_eq!(v, 200, "the victim goes out only after every flood frame");
        let last = out[199];
        let end_of_flood = last.start + f64::from(last.bits) * bt;
        assert!(
            end_of_flood > 20e-3,
            "the flood lasts {end_of_flood} s on the bus"
        );
        assert!(
            (out[200].start - end_of_flood).abs() < 1e-12,
            "the victim starts right after the flood"
        );
        assert_eq!(out[200].what, WireItem::Frame(victim));
        // And the flood held the bus without a gap.
        for w in out.windows(2).take(199) {
            assert!((w[1].start - (w[0].start + f64::from(w[0].bits) * bt)).abs() < 1e-12);
        }
    }

    #[test]
    fn a_babbler_with_a_bounded_queue_holds_the_bus_only_while_it_babbles() {
        // The same flood from a sender that holds at most 2 frames waiting: what it offers
        // while full is dropped, and the victim goes out within 3 flood frames of its end.
        let mut wire = Wire::new(500_000);
        wire.set_queue_limit(0, 2);
        let bt = wire.bit_time();
        let babble = frame(0x000, &[0; 8]);
        let mut offers: Vec<(f64, usize, Frame)> = (0..200u32)
            .map(|k| (f64::from(k) * 50e-6, 0, babble))
            .collect();
        let victim = frame(0x100, &[1, 2, 3, 4, 5, 6, 7, 8]);
        offers.push((1e-3, 1, victim));
        offers.sort_by(|a, b| a.0.total_cmp(&b.0));
        let out = run(&mut wire, &offers, 10e-6, 0.1);
        let v = out.iter().position(|d| d.from == 1).unwrap();
        assert_eq!(
            v,
            out.len() - 1,
            "the victim still waits for the whole flood"
        );
        let babble_time = f64::from(frame_bits(&babble)) * bt;
        let last_offer = 199.0 * 50e-6;
        assert!(out[v].start > last_offer);
        assert!(out[v].start <= last_offer + 3.0 * babble_time + 1e-12);
        let stats = wire.stats();
        assert_eq!(stats.offered, 201);
        assert_eq!(stats.dropped + stats.frames, 201);
        assert!(stats.dropped > 100, "{} dropped", stats.dropped);
        assert!(stats.max_pending <= 3);

        // And a queue limit keeps every frame it admits, in order.
        let mut wire = Wire::new(125_000).with_queue_limit(3);
        for k in 0..6u8 {
            wire.offer(0.0, 4, frame(0x200, &[k]));
        }
        let mut out = Vec::new();
        drain(&mut wire, 1.0, &mut out);
        let got: Vec<Frame> = out
            .iter()
            .map(|d| match d.what {
                WireItem::Frame(f) => f,
                WireItem::ErrorFrame => unreachable!(),
            })
            .collect();
        assert_eq!(got, [0u8, 1, 2].map(|k| frame(0x200, &[k])));
        assert_eq!(wire.stats_ref().dropped, 3);
    }

    #[test]
    fn a_flood_above_the_victim_delays_it_at_most_one_frame() {
        let mut wire = Wire::new(250_000);
        let bt = wire.bit_time();
        let mut offers = Vec::new();
        let flood = |k: u32| frame(0x7F0, &[(k & 0xFF) as u8, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0]);
        for k in 0..800u32 {
            offers.push((f64::from(k) * 25e-6, 0, flood(k)));
        }
        for k in 0..10u32 {
            offers.push((
                1e-3 + f64::from(k) * 1.37e-3,
                1,
                frame(0x100, &[k as u8; 4]),
            ));
        }
        offers.sort_by(|a, b| a.0.total_cmp(&b.0));
        let out = run(&mut wire, &offers, 5e-6, 0.2);
        assert_eq!(out.len(), 810);
        let longest_flood = (0..800).map(|k| frame_bits(&flood(k))).max().unwrap();
        let mut waited = 0;
        for d in out.iter().filter(|d| d.from == 1) {
            let own = f64::from(d.bits - 3) * bt;
            let delay = d.at - d.offered;
            assert!(delay >= own - 1e-12);
            assert!(
                delay <= own + f64::from(longest_flood) * bt + 1e-12,
                "victim waited {delay} s"
            );
            if delay > own + 1e-9 {
                waited += 1;
            }
        }
        assert!(waited > 0, "the flood was in the way at least once");
    }

    #[test]
    fn equal_ids_keep_each_senders_order() {
        let mut wire = Wire::new(1_000_000);
        for k in 0..5u8 {
            wire.offer(0.0, 1, frame(0x100, &[10 + k]));
            wire.offer(0.0, 0, frame(0x100, &[k]));
        }
        let mut out = Vec::new();
        drain(&mut wire, 1.0, &mut out);
        assert_eq!(out.len(), 10);
        for from in [0, 1] {
            let payloads: Vec<u8> = out
                .iter()
                .filter(|d| d.from == from)
                .map(|d| match d.what {
                    WireItem::Frame(f) => f.data[0],
                    WireItem::ErrorFrame => unreachable!(),
                })
                .collect();
            let base = if from == 0 { 0 } else { 10 };
            assert_eq!(payloads, (base..base + 5).collect::<Vec<u8>>());
        }
        // With equal ids the lower sender index wins each arbitration.
        assert!(out[..5].iter().all(|d| d.from == 0));
    }

    #[test]
    fn a_senders_queue_blocks_its_own_lower_ids() {
        // One transmit FIFO per sender: its 0x050 waits behind its own 0x300, which itself
        // loses to the other sender's 0x100.
        let mut wire = Wire::new(500_000);
        wire.offer(0.0, 0, frame(0x300, &[]));
        wire.offer(0.0, 0, frame(0x050, &[]));
        wire.offer(0.0, 1, frame(0x100, &[]));
        let mut out = Vec::new();
        drain(&mut wire, 1.0, &mut out);
        let ids: Vec<u32> = out
            .iter()
            .map(|d| match d.what {
                WireItem::Frame(f) => f.id,
                WireItem::ErrorFrame => u32::MAX,
            })
            .collect();
        assert_eq!(ids, [0x100, 0x300, 0x050]);
    }

    #[test]
    fn bus_load_is_bits_over_bitrate() {
        let bitrate = 500_000;
        let mut wire = Wire::new(bitrate);
        let f = Frame::new(0x101, [0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE, 0xF0]);
        let n = 1000u32;
        let mut out = Vec::new();
        for k in 0..n {
            let t = f64::from(k) * 1e-3;
            wire.offer(t, 0, f);
            drain(&mut wire, t, &mut out);
        }
        drain(&mut wire, 1.0, &mut out);
        let stats = wire.stats();
        assert_eq!(stats.frames, u64::from(n));
        assert_eq!(stats.bits, u64::from(n * frame_bits(&f)));
        let expect = f64::from(n * frame_bits(&f)) / f64::from(bitrate);
        assert!((stats.load(1.0) - expect).abs() < 1e-9);
        assert!((stats.span_s() - 1.0).abs() < 1e-12);
        assert!((stats.summary(stats.span_s()).load - expect).abs() < 1e-9);
        assert_eq!(stats.load(0.0), 0.0);

        // Mixed lengths: the load is the exact sum of their bits.
        let mut wire = Wire::new(bitrate);
        let mut rng = Rng(77);
        let mut sum = 0u64;
        for k in 0..n {
            let f = rng.frame();
            sum += u64::from(frame_bits(&f));
            wire.offer(f64::from(k) * 1e-3, (k % 3) as usize, f);
        }
        drain(&mut wire, 2.0, &mut out);
        assert_eq!(wire.stats_ref().bits, sum);
        assert!((wire.stats_ref().load(1.0) - sum as f64 / f64::from(bitrate)).abs() < 1e-9);
    }

    #[test]
    fn an_error_frame_goes_ahead_of_everything_waiting() {
        let mut wire = Wire::new(250_000);
        let bt = wire.bit_time();
        let a = frame(0x100, &[0; 8]);
        wire.offer(0.0, 0, a);
        assert!(wire.pop_due(0.0).is_none()); // commits `a` at 0
        wire.offer(10e-6, 1, frame(0x000, &[1]));
        wire.offer_error_frame(10e-6);
        wire.offer(10e-6, 2, frame(0x001, &[2]));
        let mut out = Vec::new();
        drain(&mut wire, 1.0, &mut out);
        let order: Vec<usize> = out.iter().map(|d| d.from).collect();
        assert_eq!(order, [0, ERROR_SENDER, 1, 2]);
        let e = out[1];
        assert_eq!((e.what, e.bits), (WireItem::ErrorFrame, ERROR_FRAME_BITS));
        assert!((e.start - f64::from(frame_bits(&a)) * bt).abs() < 1e-12);
        assert!((e.at - (e.start + 20.0 * bt)).abs() < 1e-12);
        assert!((out[2].start - (e.start + 23.0 * bt)).abs() < 1e-12);
        let stats = wire.stats();
        assert_eq!((stats.frames, stats.error_frames), (3, 1));
        let frame_bits_sum: u64 = [a, frame(0x000, &[1]), frame(0x001, &[2])]
            .iter()
            .map(|f| u64::from(frame_bits(f)))
            .sum();
        assert_eq!(stats.bits, frame_bits_sum + u64::from(ERROR_FRAME_BITS));

        // On an idle bus too, offered together with id 0.
        let mut wire = Wire::new(250_000);
        wire.offer(0.5, 0, frame(0x000, &[]));
        wire.offer_error_frame(0.5);
        drain(&mut wire, 1.0, &mut out);
        assert_eq!(out[out.len() - 2].what, WireItem::ErrorFrame);
        assert_eq!(out[out.len() - 2].start, 0.5);
    }

    #[test]
    fn offers_out_of_order_in_time_are_taken_as_documented() {
        let mut wire = Wire::new(500_000);
        let bt = wire.bit_time();
        let a = frame(0x200, &[1]);
        wire.offer(1.0, 0, a);
        assert!(wire.pop_due(1.0).is_none()); // `a` committed, starting at 1.0
                                              // Earlier than the last committed start: taken at that start, after `a`, even with a
                                              // lower id.
        let b = frame(0x001, &[2]);
        wire.offer(0.5, 1, b);
        let mut out = Vec::new();
        drain(&mut wire, 1.1, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].what, WireItem::Frame(a));
        assert_eq!(out[1].what, WireItem::Frame(b));
        assert_eq!(out[1].offered, 1.0);
        assert!((out[1].start - (1.0 + f64::from(frame_bits(&a)) * bt)).abs() < 1e-12);
        assert_eq!(wire.stats_ref().late_offers, 1);

        // Earlier than a `now` already passed but after the last start: taken at its own time
        // (the bus was idle then), and due at once.
        assert!(wire.pop_due(2.0).is_none());
        let c = frame(0x300, &[3]);
        wire.offer(1.5, 0, c);
        let d = wire.pop_due(2.0).unwrap();
        assert_eq!((d.offered, d.start), (1.5, 1.5));
        assert!((d.at - (1.5 + f64::from(frame_bits(&c) - 3) * bt)).abs() < 1e-12);
        assert_eq!(wire.stats_ref().late_offers, 1);

        // A NaN time is late too.
        wire.offer(f64::NAN, 0, c);
        let d = wire.pop_due(3.0).unwrap();
        assert_eq!(d.offered, 1.5);
        assert_eq!(wire.stats_ref().late_offers, 2);
    }

    #[test]
    fn a_later_offer_with_a_lower_id_wins_if_it_comes_before_the_start() {
        // Causality: nothing is committed before the caller reaches its start.
        let mut wire = Wire::new(125_000);
        wire.offer(0.0, 0, frame(0x100, &[0; 8])); // holds the bus until ~1 ms
        wire.offer(0.0002, 1, frame(0x300, &[]));
        assert!(wire.pop_due(0.0005).is_none());
        wire.offer(0.0006, 2, frame(0x010, &[])); // before the bus is free: wins
        let mut out = Vec::new();
        drain(&mut wire, 1.0, &mut out);
        let from: Vec<usize> = out.iter().map(|d| d.from).collect();
        assert_eq!(from, [0, 2, 1]);
    }

    #[test]
    fn delay_quantiles_read_the_histogram() {
        let mut wire = Wire::new(1_000_000);
        let mut out = Vec::new();
        assert_eq!(wire.stats_ref().delay_quantile(0.5), None);
        // 99 frames of 53 bits (delay 50 µs on an idle bus), then one of 8 bytes.
        for k in 0..99 {
            let t = f64::from(k) * 1e-3;
            wire.offer(t, 0, frame(0x000, &[]));
            drain(&mut wire, t + 0.5e-3, &mut out);
        }
        let big = frame(0x100, &[0; 8]);
        wire.offer(0.2, 0, big);
        drain(&mut wire, 0.3, &mut out);
        let stats = wire.stats();
        let p50 = stats.delay_quantile(0.5).unwrap();
        assert!((50e-6 - 1e-12..=51e-6).contains(&p50), "{p50}");
        let p99 = stats.delay_quantile(0.99).unwrap();
        assert!((50e-6 - 1e-12..=51e-6).contains(&p99), "{p99}");
        let max = f64::from(frame_bits(&big) - 3) * 1e-6;
        assert!((stats.delay_quantile(1.0).unwrap() - max).abs() < 1e-12);
        assert!((stats.delay_max_s.unwrap() - max).abs() < 1e-12);
        assert!((stats.delay_min_s.unwrap() - 50e-6).abs() < 1e-12);
        assert_eq!(stats.delay_quantile(1.5), None);
        assert_eq!(stats.delay_quantile(f64::NAN), None);
        let s = stats.summary(0.3);
        assert_eq!(s.frames, 100);
        assert!((s.max_us.unwrap() - max * 1e6).abs() < 1e-6);
        assert!((s.mean_us.unwrap() - (99.0 * 50.0 + max * 1e6) / 100.0).abs() < 1e-6);

        let json = serde_json::to_value(&stats).unwrap();
        assert_eq!(json["frames"], 100);
        let hist = json["delay_histogram_us"].as_array().unwrap();
        let total: u64 = hist.iter().map(|p| p[1].as_u64().unwrap()).sum();
        assert_eq!(total, 100);
        assert!(hist.len() <= 3);
        let json = serde_json::to_value(s).unwrap();
        assert!(json["p99_us"].as_f64().is_some());
        let back: WireSummary = serde_json::from_value(json).unwrap();
        assert_eq!(back, s);
        assert!((s.load - stats.busy_s / 0.3).abs() < 1e-12);

        // Past the histogram: the quantile reads as the maximum.
        let mut wire = Wire::new(10_000);
        for _ in 0..20 {
            wire.offer(0.0, 0, big);
        }
        drain(&mut wire, 10.0, &mut out);
        let stats = wire.stats();
        assert!(stats.delay_max_s.unwrap() > 0.2);
        assert_eq!(stats.delay_quantile(0.99), stats.delay_max_s);
    }

    /// An offline schedule of a whole offer list (all offers known): per-sender FIFOs,
    /// arbitration among the heads, error frames first. Returns (start, from, index into
    /// `offers`) per transmission.
    fn offline(bit_time: f64, offers: &[(f64, usize, Option<Frame>)]) -> Vec<(f64, usize, usize)> {
        let mut left: Vec<usize> = (0..offers.len()).collect();
        let mut free = f64::NEG_INFINITY;
        let mut out = Vec::new();
        while !left.is_empty() {
            // The heads: per sender, its first offer left; every error frame left counts, and
            // the first of them is their head.
            let mut heads: Vec<usize> = Vec::new();
            for &i in &left {
                let (_, from, f) = offers[i];
                let is_head = !heads.iter().any(|&h| {
                    let (_, hf, hframe) = offers[h];
                    hframe.is_some() == f.is_some() && (f.is_none() || hf == from)
                });
                if is_head {
                    heads.push(i);
                }
            }
            let earliest = heads
                .iter()
                .map(|&i| offers[i].0)
                .fold(f64::INFINITY, f64::min);
            let start = free.max(earliest);
            let winner = heads
                .iter()
                .copied()
                .filter(|&i| offers[i].0 <= start)
                .min_by_key(|&i| match offers[i].2 {
                    None => (0, 0, 0, i),
                    Some(f) => (1, f.id, offers[i].1, i),
                })
                .unwrap();
            let bits = offers[winner]
                .2
                .map_or(ERROR_FRAME_BITS, |f| frame_bits(&f));
            free = start + f64::from(bits) * bit_time;
            out.push((start, offers[winner].1, winner));
            left.retain(|&i| i != winner);
        }
        out
    }

    #[test]
    fn random_traffic_keeps_the_bus_invariants() {
        for seed in 1..=12u64 {
            let mut rng = Rng(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1);
            let bitrate = [125_000, 250_000, 500_000, 1_000_000][rng.below(4) as usize];
            let mut wire = Wire::with_capacity(bitrate, 2, 4);
            let bt = wire.bit_time();
            let senders = 1 + rng.below(5) as usize;
            let ids = [0x000, 0x100, 0x100, 0x101, 0x7FF];
            // Offers: nondecreasing times with gaps around a frame time, so queues build up
            // and drain; some ties in time, some error frames.
            let mut offers: Vec<(f64, usize, Option<Frame>)> = Vec::new();
            let mut t = rng.unit();
            for _ in 0..1500 {
                let gap = match rng.below(4) {
                    0 => 0.0,
                    _ => rng.unit() * 150.0 * bt,
                };
                t += gap;
                if rng.below(50) == 0 {
                    offers.push((t, ERROR_SENDER, None));
                } else {
                    let mut f = rng.frame();
                    if rng.below(2) == 0 {
                        f.id = ids[rng.below(ids.len() as u64) as usize];
                    }
                    offers.push((t, rng.below(senders as u64) as usize, Some(f)));
                }
            }
            // The caller: offers everything of an instant, pops what is due then, and pops at
            // random instants before the next offer, checking next_due on the way.
            let mut out: Vec<Delivery> = Vec::new();
            let mut i = 0;
            while i < offers.len() {
                let now = offers[i].0;
                while i < offers.len() && offers[i].0 == now {
                    match offers[i] {
                        (t, from, Some(f)) => wire.offer(t, from, f),
                        (t, _, None) => wire.offer_error_frame(t),
                    }
                    i += 1;
                }
                drain(&mut wire, now, &mut out);
                let next_offer = offers.get(i).map_or(f64::INFINITY, |o| o.0);
                let mut popped_to = now;
                for _ in 0..rng.below(3) {
                    let x = popped_to + (next_offer - popped_to).min(1.0) * rng.unit() * 0.999;
                    if x >= next_offer {
                        break;
                    }
                    drain(&mut wire, x, &mut out);
                    popped_to = x;
                }
                if let Some(due) = wire.next_due() {
                    assert!(due > popped_to, "everything due at {popped_to} was popped");
                    if due < next_offer {
                        let d = wire
                            .pop_due(due)
                            .expect("next_due is when the next one is due");
                        assert_eq!(d.at, due);
                        out.push(d);
                        drain(&mut wire, due, &mut out);
                    }
                }
            }
            drain(&mut wire, f64::INFINITY, &mut out);
            assert_eq!(wire.pending(), 0);
            assert_eq!(wire.in_flight(), 0);
            assert_eq!(wire.next_due(), None);

            // Every offer delivered exactly once, in the offline schedule's order and times.
            let expect = offline(bt, &offers);
            assert_eq!(out.len(), offers.len(), "seed {seed}");
            for (k, (d, &(start, from, idx))) in out.iter().zip(&expect).enumerate() {
                let (t, _, f) = offers[idx];
                assert_eq!(d.start, start, "seed {seed}, transmission {k}");
                assert_eq!(d.from, from, "seed {seed}, transmission {k}");
                assert_eq!(d.offered, t);
                assert_eq!(d.what, f.map_or(WireItem::ErrorFrame, WireItem::Frame));
            }
            // The invariants, on their own.
            let mut prev: Option<Delivery> = None;
            for d in &out {
                assert!(d.start >= d.offered);
                assert!(d.at >= d.offered + f64::from(d.bits - 3) * bt - 1e-12);
                assert_eq!(d.bits, d.what.bits());
                if let Some(p) = prev {
                    assert!(d.at >= p.at, "deliveries in nondecreasing time");
                    let free = p.start + f64::from(p.bits) * bt;
                    assert!(d.start >= free - 1e-12, "no overlap");
                    // Work-conserving: the bus idles only while nothing is waiting.
                    assert!(d.start == free || d.start == d.offered);
                }
                prev = Some(*d);
            }
            let stats = wire.stats();
            let frames = offers.iter().filter(|o| o.2.is_some()).count() as u64;
            assert_eq!(stats.frames, frames);
            assert_eq!(stats.offered, frames);
            assert_eq!(stats.error_frames, offers.len() as u64 - frames);
            assert_eq!(stats.late_offers, 0);
            assert_eq!(stats.dropped, 0);
            assert_eq!(
                stats.bits,
                out.iter().map(|d| u64::from(d.bits)).sum::<u64>()
            );
        }
    }
}
