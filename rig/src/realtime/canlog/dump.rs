//! The candump log format (`(seconds.micros) iface id#data [R|T]`) as [`Record`]s, read and
//! written with the `socketcan` crate's own parser and printer (as [`crate::realtime::candump`]
//! does for the rig's own frames). A last line without its line end (a writer killed in the
//! middle of it) is never decoded: it is skipped and counted as a frame lost.

use super::{channel_name, Channel, Dir, Frame, LogRead, Payload, ReadError, Record, Written};
use socketcan::dump::{CanDumpRecord, Direction, Reader};
use socketcan::{
    CanAnyFrame, CanDataFrame, CanErrorFrame, CanFdFrame, CanRemoteFrame, EmbeddedFrame, Id,
};
use std::io::Write;

fn id_of(id: Id) -> (u32, bool) {
    match id {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    }
}

fn to_id(id: u32, extended: bool) -> Option<Id> {
    if extended {
        socketcan::ExtendedId::new(id).map(Id::Extended)
    } else {
        u16::try_from(id)
            .ok()
            .and_then(socketcan::StandardId::new)
            .map(Id::Standard)
    }
}

/// Reads a candump log.
pub fn read(bytes: &[u8]) -> LogRead {
    let mut out = LogRead::default();
    let whole = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    if whole < bytes.len() && !bytes[whole..].iter().all(u8::is_ascii_whitespace) {
        out.skip("cut last line (no line end)", true);
    }
    for (i, text) in bytes[..whole].split(|b| *b == b'\n').enumerate() {
        let line = i + 1;
        // Blank lines (python-can skips them too) are not records.
        if text.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let rec = match Reader::from_reader(text).next_record() {
            Ok(Some(rec)) => rec,
            Ok(None) => continue,
            Err(e) => {
                out.error = Some(ReadError::line(line, format!("not a candump record: {e}")));
                break;
            }
        };
        let dir = rec.direction.map(|d| match d {
            Direction::Received => Dir::Rx,
            Direction::Transmitted => Dir::Tx,
        });
        let frame = match &rec.frame {
            CanAnyFrame::Normal(f) => {
                let (id, extended) = id_of(f.id());
                Frame::Data {
                    id,
                    extended,
                    data: Payload::new(f.data()).expect("at most 8 bytes"),
                }
            }
            CanAnyFrame::Remote(f) => {
                let (id, extended) = id_of(f.id());
                Frame::Remote {
                    id,
                    extended,
                    dlc: f.dlc() as u8,
                }
            }
            CanAnyFrame::Fd(f) => {
                let (id, extended) = id_of(f.id());
                Frame::Fd {
                    id,
                    extended,
                    brs: f.is_brs(),
                    esi: f.is_esi(),
                    data: Payload::new(f.data()).expect("at most 64 bytes"),
                }
            }
            CanAnyFrame::Error(f) => {
                let mut data = [0u8; 8];
                data[..f.data().len().min(8)].copy_from_slice(&f.data()[..f.data().len().min(8)]);
                Frame::Error {
                    class: f.error_bits(),
                    data,
                }
            }
        };
        out.records.push(Record {
            t_ns: rec.t_us.saturating_mul(1000),
            channel: Channel::Name(rec.device),
            dir,
            frame,
        });
    }
    out
}

/// Writes `records` as a candump log (`candump -l`, with ` R`/` T` where the direction is
/// known, as `candump -x` writes it). Channel numbers become `can<n-1>`.
pub fn write(records: &[Record], w: &mut impl Write) -> std::io::Result<Written> {
    let mut written = Written::default();
    let mut out = std::io::BufWriter::with_capacity(1 << 16, w);
    for r in records {
        let bad = || std::io::Error::new(std::io::ErrorKind::InvalidData, format!("{r:?}"));
        let frame = match r.frame {
            Frame::Data { id, extended, data } => CanAnyFrame::Normal(
                CanDataFrame::new(to_id(id, extended).ok_or_else(bad)?, data.as_slice())
                    .ok_or_else(bad)?,
            ),
            Frame::Remote { id, extended, dlc } => CanAnyFrame::Remote(
                CanRemoteFrame::new_remote(to_id(id, extended).ok_or_else(bad)?, usize::from(dlc))
                    .ok_or_else(bad)?,
            ),
            Frame::Fd {
                id,
                extended,
                brs,
                esi,
                data,
            } => {
                let mut flags = socketcan::id::FdFlags::empty();
                flags.set(socketcan::id::FdFlags::BRS, brs);
                flags.set(socketcan::id::FdFlags::ESI, esi);
                CanAnyFrame::Fd(
                    CanFdFrame::with_flags(
                        to_id(id, extended).ok_or_else(bad)?,
                        data.as_slice(),
                        flags,
                    )
                    .ok_or_else(bad)?,
                )
            }
            Frame::Error { class, data } => {
                CanAnyFrame::Error(CanErrorFrame::new_error(class, &data).map_err(|_| bad())?)
            }
        };
        let rec = CanDumpRecord {
            t_us: r.t_ns / 1000,
            device: channel_name(&r.channel, &mut written),
            frame,
            direction: r.dir.map(|d| match d {
                Dir::Rx => Direction::Received,
                Dir::Tx => Direction::Transmitted,
            }),
        };
        writeln!(out, "{rec}")?;
        written.frames += 1;
    }
    out.flush()?;
    Ok(written)
}
