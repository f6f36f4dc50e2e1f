//! Raw traffic in can-utils' candump log format, `(seconds.micros) iface id#data` — what
//! `candump -l` writes and `canplayer` replays — read and written with the `socketcan` crate's
//! own parser and printer, so the rig's captures and can-utils' are the same files.
//!
//! A log whose writer was killed can end in a line cut off mid-write (no line end): a cut line
//! is never decoded (`100#0102030405` cut from `100#0102030405060708` would read as a valid
//! 5-byte frame). [`read_log_tolerant`] reads the whole lines and reports the cut one apart;
//! [`read_log`] refuses a log that has one.

use super::socketcan::{from_socketcan, to_socketcan};
use crate::experiment::bus::BusEvent;
use ifoc_protocol::Frame;
use socketcan::dump::{CanDumpRecord, Reader};
use socketcan::CanAnyFrame;
use std::io::{BufRead, Write};

/// One logged frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggedFrame {
    /// Time stamp (µs since the Unix epoch, or since any origin the writer chose).
    pub t_us: u64,
    /// Interface name.
    pub iface: String,
    /// The frame (or error frame).
    pub event: BusEvent,
}

/// Why a log line could not be read.
#[derive(Debug, thiserror::Error)]
#[error("candump log line {line}: {message}")]
pub struct LogError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// The last line of a log, cut off before its line end.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CutLine {
    /// 1-based line number.
    pub line: usize,
    /// What the line holds, as text (lossy).
    pub text: String,
}

/// A log as read: the frames of its whole lines, and the last line if it was cut off.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Log {
    /// The frames of every whole line that are classic standard-id data or error frames.
    pub frames: Vec<LoggedFrame>,
    /// The last line, if it has no line end: not decoded.
    pub cut: Option<CutLine>,
    /// Frames of other kinds (other nodes on a shared bus): skipped, counted.
    pub other: OtherFrames,
}

/// Frames of a log that cannot be the rig's (extended ids, remote frames, CAN FD): what other
/// nodes on a shared bus send. Skipped and counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, schemars::JsonSchema)]
pub struct OtherFrames {
    /// Data frames with a 29-bit id.
    pub extended: u64,
    /// Remote frames.
    pub remote: u64,
    /// CAN FD frames.
    pub fd: u64,
}

impl OtherFrames {
    /// All of them.
    pub fn total(&self) -> u64 {
        self.extended + self.remote + self.fd
    }
}

/// Reads a whole candump log; a cut last line (no line end: the writer stopped in the middle of
/// it) is an error naming it, and so is a remote, extended or FD frame: none is part of the
/// rig's message set ([`read_log_tolerant`] skips and counts them).
pub fn read_log(r: impl BufRead) -> Result<Vec<LoggedFrame>, LogError> {
    let mut bytes = Vec::new();
    let mut r = r;
    r.read_to_end(&mut bytes).map_err(|e| LogError {
        line: 1,
        message: e.to_string(),
    })?;
    let log = read_lines(&bytes, true)?;
    match log.cut {
        None => Ok(log.frames),
        Some(c) => Err(LogError {
            line: c.line,
            message: format!(
                "cut off before its line end ({:?}): the writer stopped in the middle of it",
                c.text
            ),
        }),
    }
}

/// Reads a candump log as [`read_log`] does, except that a last line without its line end is
/// handed back apart, undecoded, in [`Log::cut`] (what a log of a writer that was killed
/// holds), and frames of other kinds than the rig's (extended ids, remote, FD: other nodes on a
/// shared bus) are skipped and counted in [`Log::other`]. A line that is not a candump record
/// is still an error naming it.
pub fn read_log_tolerant(mut r: impl BufRead) -> Result<Log, LogError> {
    let mut bytes = Vec::new();
    r.read_to_end(&mut bytes).map_err(|e| LogError {
        line: 1,
        message: e.to_string(),
    })?;
    read_lines(&bytes, false)
}

fn read_lines(bytes: &[u8], strict: bool) -> Result<Log, LogError> {
    let whole = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    let cut = (whole < bytes.len()).then(|| CutLine {
        line: bytes[..whole].iter().filter(|b| **b == b'\n').count() + 1,
        text: String::from_utf8_lossy(&bytes[whole..]).into_owned(),
    });
    let (frames, other) = read_whole_lines(&bytes[..whole], strict)?;
    Ok(Log { frames, cut, other })
}

fn read_whole_lines(
    r: impl BufRead,
    strict: bool,
) -> Result<(Vec<LoggedFrame>, OtherFrames), LogError> {
    use socketcan::EmbeddedFrame;
    let mut reader = Reader::from_reader(r);
    let mut out = Vec::new();
    let mut other = OtherFrames::default();
    let mut line = 0;
    loop {
        line += 1;
        let rec = match reader.next_record() {
            Ok(Some(rec)) => rec,
            Ok(None) => break,
            Err(e) => {
                return Err(LogError {
                    line,
                    message: e.to_string(),
                })
            }
        };
        let kind = match &rec.frame {
            CanAnyFrame::Normal(f) if f.is_extended() => Some(&mut other.extended),
            CanAnyFrame::Remote(_) => Some(&mut other.remote),
            CanAnyFrame::Fd(_) => Some(&mut other.fd),
            _ => None,
        };
        if let Some(n) = kind {
            if strict {
                return Err(LogError {
                    line,
                    message: "not a classic standard-id data or error frame".into(),
                });
            }
            *n += 1;
            continue;
        }
        let event = match &rec.frame {
            CanAnyFrame::Normal(f) => from_socketcan(&socketcan::CanFrame::Data(*f)),
            CanAnyFrame::Error(f) => from_socketcan(&socketcan::CanFrame::Error(*f)),
            _ => None,
        }
        .ok_or_else(|| LogError {
            line,
            message: "not a classic standard-id data or error frame".into(),
        })?;
        out.push(LoggedFrame {
            t_us: rec.t_us,
            iface: rec.device.clone(),
            event,
        });
    }
    Ok((out, other))
}

/// Writes one frame as a candump log line.
pub fn write_frame(
    w: &mut impl Write,
    t_us: u64,
    iface: &str,
    frame: &Frame,
) -> std::io::Result<()> {
    let Some(socketcan::CanFrame::Data(d)) = to_socketcan(frame) else {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("frame {:#x} is not a classic data frame", frame.id),
        ));
    };
    let rec = CanDumpRecord {
        t_us,
        device: iface.into(),
        frame: CanAnyFrame::Normal(d),
        direction: None,
    };
    writeln!(w, "{rec}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_lines_round_trip_in_candump_format() {
        let frames = [
            Frame::new(0x100, [1, 2, 3, 4, 5, 6, 7, 8]),
            Frame::from_payload(0x7FF, &[0xAB]).unwrap(),
            Frame::from_payload(0x123, &[]).unwrap(),
        ];
        let mut buf = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            write_frame(
                &mut buf,
                1_700_000_000_000_000 + i as u64 * 1500,
                "vcan0",
                f,
            )
            .unwrap();
        }
        let text = String::from_utf8(buf.clone()).unwrap();
        assert_eq!(
            text.lines().next().unwrap(),
            "(1700000000.000000) vcan0 100#0102030405060708"
        );
        assert!(text.contains("(1700000000.001500) vcan0 7FF#AB"), "{text}");
        let back = read_log(&buf[..]).unwrap();
        assert_eq!(back.len(), 3);
        for (b, f) in back.iter().zip(&frames) {
            assert_eq!(b.event, BusEvent::Frame(*f));
            assert_eq!(b.iface, "vcan0");
        }
        assert_eq!(back[1].t_us, 1_700_000_000_001_500);
    }

    #[test]
    fn a_cut_last_line_is_reported_and_never_decoded() {
        let mut whole = Vec::new();
        let f = Frame::new(0x100, [1, 2, 3, 4, 5, 6, 7, 8]);
        for k in 0..3 {
            write_frame(&mut whole, 1_000_000 + k, "vcan0", &f).unwrap();
        }
        let text = String::from_utf8(whole.clone()).unwrap();
        let line_len = text.lines().next().unwrap().len() + 1;
        // Cut at every byte of the third line, including right after `#0102030405` (which
        // would parse as a 5-byte frame).
        for cut_at in 2 * line_len + 1..3 * line_len {
            let log = read_log_tolerant(&whole[..cut_at]).unwrap();
            assert_eq!(log.frames.len(), 2, "cut at {cut_at}");
            let c = log.cut.expect("the cut line is reported");
            assert_eq!(c.line, 3);
            assert_eq!(c.text.as_bytes(), &whole[2 * line_len..cut_at]);
            let e = read_log(&whole[..cut_at]).unwrap_err();
            assert_eq!(e.line, 3, "{e}");
            assert!(e.message.contains("cut off"), "{e}");
        }
        // Cut right after a line end: nothing is cut.
        let log = read_log_tolerant(&whole[..2 * line_len]).unwrap();
        assert_eq!((log.frames.len(), log.cut), (2, None));
        assert_eq!(read_log(&whole[..]).unwrap().len(), 3);
        let empty = read_log_tolerant(&b""[..]).unwrap();
        assert_eq!((empty.frames.len(), empty.cut), (0, None));
        // A cut first line.
        let log = read_log_tolerant(&whole[..10]).unwrap();
        assert_eq!(log.cut.map(|c| c.line), Some(1));
    }

    #[test]
    fn frames_of_other_nodes_are_skipped_and_counted_and_refused_by_the_strict_reader() {
        let log = "(1.000000) vcan0 100#01\n\
                   (1.001000) can0 18FF0102#0102\n\
                   (1.002000) can0 123#R\n\
                   (1.003000) can0 124##1112233\n\
                   (1.004000) vcan0 101#0203\n";
        let l = read_log_tolerant(log.as_bytes()).unwrap();
        assert_eq!(l.frames.len(), 2);
        assert_eq!(
            l.other,
            OtherFrames {
                extended: 1,
                remote: 1,
                fd: 1
            }
        );
        assert_eq!(l.frames[1].t_us, 1_004_000);
        let e = read_log(log.as_bytes()).unwrap_err();
        assert_eq!(e.line, 2, "{e}");
    }

    #[test]
    fn a_bad_line_is_named() {
        let log = "(1.000000) vcan0 100#01\n(2.000000) vcan0 1G0#01\n";
        let e = read_log(log.as_bytes()).unwrap_err();
        assert_eq!(e.line, 2, "{e}");
    }
}
