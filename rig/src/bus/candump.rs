//! Raw traffic in can-utils' candump log format, `(seconds.micros) iface id#data` — what
//! `candump -l` writes and `canplayer` replays — read and written with the `socketcan` crate's
//! own parser and printer, so the rig's captures and can-utils' are the same files.

use super::socketcan::{from_socketcan, to_socketcan};
use super::BusEvent;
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

/// Reads a whole candump log. Remote, extended and FD frames are reported as errors: they are not
/// part of the rig's message set.
pub fn read_log(r: impl BufRead) -> Result<Vec<LoggedFrame>, LogError> {
    let mut reader = Reader::from_reader(r);
    let mut out = Vec::new();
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
    Ok(out)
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
    fn a_bad_line_is_named() {
        let log = "(1.000000) vcan0 100#01\n(2.000000) vcan0 1G0#01\n";
        let e = read_log(log.as_bytes()).unwrap_err();
        assert_eq!(e.line, 2, "{e}");
    }
}
