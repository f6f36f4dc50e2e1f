//! CAN logs in the three formats the rig reads and writes: can-utils' candump log (`.log`,
//! `candump -l`), and Vector's ASC (`.asc`, text) and BLF (`.blf`, binary, zlib-compressed
//! containers), as CANalyzer, CANoe and python-can write them.
//!
//! Every format is read into the same [`Record`]s (absolute time in ns, channel, direction
//! where known, and the frame: classic data, remote, CAN FD with BRS/ESI, or error frame) and
//! written from them. A reader never stops silently: what it cannot read is either counted in
//! [`LogRead::skipped`] by kind (events that are not CAN frames, a cut last line) or ends the
//! reading with a [`ReadError`] naming the line or byte offset, the records before it kept. A
//! writer reports in [`Written`] every detail its format cannot hold (an error frame's class
//! bits, an unknown direction, a channel name that becomes a number).

pub mod asc;
pub mod blf;
pub mod dump;

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;

/// The error-frame flag of a SocketCAN identifier (`CAN_ERR_FLAG`).
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// The error class "bus error" (`CAN_ERR_BUSERROR`): what an ASC or BLF error frame is.
pub const CAN_ERR_BUSERROR: u32 = 0x80;
/// The valid CAN FD data lengths, by DLC.
pub const FD_LENGTHS: [u8; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// A log format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// can-utils' candump log (`.log`).
    Candump,
    /// Vector ASC (`.asc`).
    Asc,
    /// Vector BLF (`.blf`).
    Blf,
}

impl Format {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Format::Candump => "candump",
            Format::Asc => "asc",
            Format::Blf => "blf",
        }
    }

    /// The format a file's extension names (`.log`, `.asc`, `.blf`, any case).
    pub fn from_extension(path: &Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "log" => Some(Format::Candump),
            "asc" => Some(Format::Asc),
            "blf" => Some(Format::Blf),
            _ => None,
        }
    }

    /// The format a log's content shows: BLF's `LOGG` signature, a candump record's `(`, or an
    /// ASC header or event line.
    pub fn sniff(bytes: &[u8]) -> Option<Format> {
        if bytes.starts_with(b"LOGG") {
            return Some(Format::Blf);
        }
        let text = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
        let first = text.lines().map(str::trim).find(|l| !l.is_empty())?;
        let lower = first.to_ascii_lowercase();
        if first.starts_with('(') {
            Some(Format::Candump)
        } else if [
            "date ",
            "base ",
            "//",
            "begin triggerblock",
            "internal events",
            "no internal",
        ]
        .iter()
        .any(|p| lower.starts_with(p))
            || asc::starts_with_time(first)
        {
            Some(Format::Asc)
        } else {
            None
        }
    }

    /// The format of the file at `path`: its extension's, else its content's.
    pub fn of_file(path: &Path, bytes: &[u8]) -> Option<Format> {
        Format::from_extension(path).or_else(|| Format::sniff(bytes))
    }
}

/// Where a frame was logged: an interface name (candump) or a channel number, 1-based (ASC,
/// BLF).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    /// An interface name (`can0`, `vcan1`).
    Name(String),
    /// A channel number as ASC and BLF count them (from 1).
    Number(u16),
}

/// Which way a frame went on the channel that logged it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dir {
    /// Received.
    Rx,
    /// Transmitted.
    Tx,
}

/// Up to 64 data bytes.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Payload {
    len: u8,
    bytes: [u8; 64],
}

impl Payload {
    /// The bytes of `data`, if there are at most 64.
    pub fn new(data: &[u8]) -> Option<Payload> {
        let mut bytes = [0u8; 64];
        bytes.get_mut(..data.len())?.copy_from_slice(data);
        Some(Payload {
            len: data.len() as u8,
            bytes,
        })
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }

    /// The same bytes padded with zeros to the next valid CAN FD length.
    pub fn padded_to_fd(&self) -> Payload {
        let mut p = *self;
        p.len = fd_len(self.len);
        p
    }
}

impl std::fmt::Debug for Payload {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for b in self.as_slice() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// The smallest valid CAN FD length of at least `n` bytes (64 at most).
pub fn fd_len(n: u8) -> u8 {
    FD_LENGTHS.iter().copied().find(|&l| l >= n).unwrap_or(64)
}

/// The CAN FD DLC of a valid FD length (the next larger one's otherwise).
pub fn fd_dlc(len: u8) -> u8 {
    FD_LENGTHS.iter().position(|&l| l >= len).unwrap_or(15) as u8
}

/// A logged frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// A classic data frame (0–8 bytes).
    Data {
        /// Identifier.
        id: u32,
        /// A 29-bit identifier.
        extended: bool,
        /// The data.
        data: Payload,
    },
    /// A remote frame.
    Remote {
        /// Identifier.
        id: u32,
        /// A 29-bit identifier.
        extended: bool,
        /// Its DLC (0–8).
        dlc: u8,
    },
    /// A CAN FD data frame (a valid FD length).
    Fd {
        /// Identifier.
        id: u32,
        /// A 29-bit identifier.
        extended: bool,
        /// Bit rate switch.
        brs: bool,
        /// Error state indicator.
        esi: bool,
        /// The data.
        data: Payload,
    },
    /// An error frame: SocketCAN's error class bits (`CAN_ERR_*`) and its eight detail bytes.
    Error {
        /// The class bits (`CAN_ERR_BUSERROR` for what ASC and BLF log).
        class: u32,
        /// The detail bytes.
        data: [u8; 8],
    },
}

/// A frame as logged: when, where, which way.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    /// Time stamp, ns since the Unix epoch (or since the log's start when it has no date).
    pub t_ns: u64,
    /// The channel.
    pub channel: Channel,
    /// The direction, when the log records it.
    pub dir: Option<Dir>,
    /// The frame.
    pub frame: Frame,
}

/// Where a log is malformed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// A 1-based line (text formats).
    Line(usize),
    /// A byte offset from the start of the file (BLF).
    Offset(u64),
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::Line(n) => write!(f, "line {n}"),
            Location::Offset(o) => write!(f, "byte offset {o} ({o:#x})"),
        }
    }
}

/// Why reading stopped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{at}: {message}")]
pub struct ReadError {
    /// Where.
    pub at: Location,
    /// What is wrong.
    pub message: String,
}

impl ReadError {
    pub(crate) fn line(line: usize, message: impl Into<String>) -> Self {
        ReadError {
            at: Location::Line(line),
            message: message.into(),
        }
    }

    pub(crate) fn offset(offset: u64, message: impl Into<String>) -> Self {
        ReadError {
            at: Location::Offset(offset),
            message: message.into(),
        }
    }
}

/// A kind of thing a reader read and did not turn into a record.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Skipped {
    /// What it is (`ASC event "Statistic:"`, `BLF object type 65`, `cut last line`).
    pub kind: String,
    /// Whether it is, or may be, a CAN frame (a cut line is): a conversion that skips one has
    /// lost a frame.
    pub frame: bool,
}

/// What a reader read.
#[derive(Debug, Clone, Default)]
pub struct LogRead {
    /// The records, in the log's order.
    pub records: Vec<Record>,
    /// What was read and not turned into records, by kind: counted, never dropped silently.
    pub skipped: BTreeMap<Skipped, u64>,
    /// Where reading stopped on malformed input; the records before it are kept.
    pub error: Option<ReadError>,
}

impl LogRead {
    pub(crate) fn skip(&mut self, kind: impl Into<String>, frame: bool) {
        *self
            .skipped
            .entry(Skipped {
                kind: kind.into(),
                frame,
            })
            .or_default() += 1;
    }

    /// How many skipped entries are (or may be) CAN frames.
    pub fn frames_skipped(&self) -> u64 {
        self.skipped
            .iter()
            .filter(|(k, _)| k.frame)
            .map(|(_, n)| n)
            .sum()
    }
}

/// Reads a log of `format` from its bytes.
pub fn read(format: Format, bytes: &[u8]) -> LogRead {
    match format {
        Format::Candump => dump::read(bytes),
        Format::Asc => asc::read(bytes),
        Format::Blf => blf::read(bytes),
    }
}

/// What a writer wrote, and what of it its format could not hold.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Written {
    /// Records written.
    pub frames: u64,
    /// Details the format cannot hold, by kind, with the number of records they concern (the
    /// records themselves are written).
    pub details: BTreeMap<String, u64>,
    /// Channels renamed or renumbered: from → to.
    pub channels: BTreeMap<String, String>,
}

impl Written {
    pub(crate) fn detail(&mut self, kind: &str) {
        *self.details.entry(kind.to_string()).or_default() += 1;
    }
}

/// Writes `records` as a log of `format` to `w`.
pub fn write<W: Write + Seek>(
    format: Format,
    records: &[Record],
    w: &mut W,
) -> std::io::Result<Written> {
    match format {
        Format::Candump => dump::write(records, w),
        Format::Asc => asc::write(records, w),
        Format::Blf => blf::write(records, w),
    }
}

/// Channel numbers for ASC and BLF: a number stays; a name ending in digits `n` becomes
/// channel `n + 1` (as python-can numbers `can0` as channel 1), unless another name took it
/// first; any other name gets the next free number.
#[derive(Debug, Default)]
pub(crate) struct ChannelNumbers {
    by_channel: BTreeMap<Channel, u16>,
    taken: BTreeMap<u16, Channel>,
}

impl ChannelNumbers {
    pub(crate) fn number(&mut self, ch: &Channel, written: &mut Written) -> u16 {
        if let Some(&n) = self.by_channel.get(ch) {
            return n;
        }
        let wanted = match ch {
            Channel::Number(n) => Some(*n),
            Channel::Name(s) => {
                let digits = s.len() - s.trim_end_matches(|c: char| c.is_ascii_digit()).len();
                s[s.len() - digits..]
                    .parse::<u16>()
                    .ok()
                    .and_then(|d| d.checked_add(1))
            }
        };
        let n = match wanted.filter(|n| !self.taken.contains_key(n)) {
            Some(n) => n,
            None => (1..=u16::MAX)
                .find(|n| !self.taken.contains_key(n))
                .unwrap_or(u16::MAX),
        };
        self.by_channel.insert(ch.clone(), n);
        self.taken.insert(n, ch.clone());
        if let Channel::Name(s) = ch {
            written.channels.insert(s.clone(), n.to_string());
        }
        n
    }
}

/// The candump interface name of a channel: its name, or `can<n-1>` for channel number `n` (as
/// python-can names ASC's and BLF's channel 1 `can0`).
pub(crate) fn channel_name(ch: &Channel, written: &mut Written) -> String {
    match ch {
        Channel::Name(s) => s.clone(),
        Channel::Number(n) => {
            let name = format!("can{}", n.saturating_sub(1));
            written.channels.insert(n.to_string(), name.clone());
            name
        }
    }
}

/// The earliest time stamp of `records` truncated to whole milliseconds (the start both ASC
/// and BLF headers hold), or 0.
pub(crate) fn start_ms(records: &[Record]) -> u64 {
    records
        .iter()
        .map(|r| r.t_ns)
        .min()
        .map_or(0, |t| t / 1_000_000 * 1_000_000)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One record of every kind, on two channels, with and without direction.
    pub(crate) fn sample() -> Vec<Record> {
        let t0 = 1_700_000_000_123_456_000;
        let p = |b: &[u8]| Payload::new(b).unwrap();
        let rec = |k: u64, ch: &str, dir, frame| Record {
            t_ns: t0 + k * 1_250_000,
            channel: Channel::Name(ch.into()),
            dir,
            frame,
        };
        vec![
            rec(
                0,
                "vcan0",
                Some(Dir::Rx),
                Frame::Data {
                    id: 0x123,
                    extended: false,
                    data: p(&[1, 2, 3, 4, 5, 6, 7, 8]),
                },
            ),
            rec(
                1,
                "vcan0",
                Some(Dir::Tx),
                Frame::Data {
                    id: 0x1ABCDE0F,
                    extended: true,
                    data: p(&[0xAA]),
                },
            ),
            rec(
                2,
                "vcan1",
                Some(Dir::Rx),
                Frame::Data {
                    id: 0x7FF,
                    extended: false,
                    data: p(&[]),
                },
            ),
            rec(
                3,
                "vcan1",
                Some(Dir::Rx),
                Frame::Remote {
                    id: 0x321,
                    extended: false,
                    dlc: 4,
                },
            ),
            rec(
                4,
                "vcan0",
                Some(Dir::Tx),
                Frame::Remote {
                    id: 0x18FF00FE,
                    extended: true,
                    dlc: 0,
                },
            ),
            rec(
                5,
                "vcan0",
                Some(Dir::Rx),
                Frame::Fd {
                    id: 0x456,
                    extended: false,
                    brs: true,
                    esi: false,
                    data: p(&(0..12).collect::<Vec<u8>>()),
                },
            ),
            rec(
                6,
                "vcan1",
                Some(Dir::Tx),
                Frame::Fd {
                    id: 0x1F000001,
                    extended: true,
                    brs: false,
                    esi: true,
                    data: p(&(0..64).collect::<Vec<u8>>()),
                },
            ),
            rec(
                7,
                "vcan0",
                Some(Dir::Rx),
                Frame::Fd {
                    id: 0x10,
                    extended: false,
                    brs: true,
                    esi: true,
                    data: p(&[9, 8, 7]),
                },
            ),
            rec(
                8,
                "vcan1",
                None,
                Frame::Error {
                    class: CAN_ERR_BUSERROR,
                    data: [0; 8],
                },
            ),
        ]
    }

    #[test]
    fn formats_are_named_by_extension_and_recognised_by_content() {
        assert_eq!(
            Format::from_extension(Path::new("a/b.LOG")),
            Some(Format::Candump)
        );
        assert_eq!(
            Format::from_extension(Path::new("x.asc")),
            Some(Format::Asc)
        );
        assert_eq!(
            Format::from_extension(Path::new("x.blf")),
            Some(Format::Blf)
        );
        assert_eq!(Format::from_extension(Path::new("x.txt")), None);
        assert_eq!(Format::sniff(b"LOGG\x90\0\0\0"), Some(Format::Blf));
        assert_eq!(
            Format::sniff(b"\n(1.000000) can0 123#01\n"),
            Some(Format::Candump)
        );
        assert_eq!(
            Format::sniff(b"date Mon Jan 01 10:00:00.000 2024\n"),
            Some(Format::Asc)
        );
        assert_eq!(
            Format::sniff(b"   0.001000 1  123  Rx d 1 01\n"),
            Some(Format::Asc)
        );
        assert_eq!(Format::sniff(b"hello\n"), None);
        assert_eq!(Format::sniff(b""), None);
    }

    #[test]
    fn every_format_round_trips_what_it_can_hold() {
        let recs = sample();
        for f in [Format::Candump, Format::Asc, Format::Blf] {
            let mut buf = std::io::Cursor::new(Vec::new());
            let w = write(f, &recs, &mut buf).unwrap();
            assert_eq!(w.frames, recs.len() as u64, "{f:?}");
            let back = read(f, buf.get_ref());
            assert_eq!(back.error, None, "{f:?}");
            assert!(back.skipped.is_empty(), "{f:?}: {:?}", back.skipped);
            assert_eq!(back.records.len(), recs.len(), "{f:?}");
            for (a, b) in recs.iter().zip(&back.records) {
                // Every format holds µs; channel names become numbers in ASC and BLF.
                assert_eq!(a.t_ns / 1000, b.t_ns / 1000, "{f:?} {a:?} {b:?}");
                assert_eq!(a.frame, b.frame, "{f:?}");
                assert_eq!(a.dir, b.dir, "{f:?}");
                let n = |c: &Channel| match c {
                    Channel::Name(s) => s.trim_start_matches("vcan").parse::<u16>().unwrap() + 1,
                    Channel::Number(n) => *n,
                };
                assert_eq!(n(&a.channel), n(&b.channel), "{f:?}");
            }
        }
    }

    #[test]
    fn channel_numbers_follow_trailing_digits_without_collisions() {
        let mut w = Written::default();
        let mut c = ChannelNumbers::default();
        assert_eq!(c.number(&Channel::Name("can0".into()), &mut w), 1);
        assert_eq!(c.number(&Channel::Name("vcan0".into()), &mut w), 2);
        assert_eq!(c.number(&Channel::Name("can0".into()), &mut w), 1);
        assert_eq!(c.number(&Channel::Name("bus".into()), &mut w), 3);
        assert_eq!(c.number(&Channel::Number(7), &mut w), 7);
        assert_eq!(w.channels.get("vcan0").map(String::as_str), Some("2"));
    }
}
