//! Vector's BLF format (binary logging format), as CANalyzer and CANoe write it and as
//! python-can's `BLFWriter` writes and its `BLFReader` reads it.
//!
//! A file is a 144-byte header (`LOGG`, sizes, object count, start and stop as a Windows
//! SYSTEMTIME, UTC, to the millisecond) and objects (`LOBJ`: header size, header version,
//! object size, object type; then flags, and the time stamp since the start in 10 µs or 1 ns),
//! usually inside `LOG_CONTAINER` objects of up to 128 KiB, zlib-compressed, whose contents
//! may split an object across two containers. Read: `CAN_MESSAGE` (1), `CAN_MESSAGE2` (86),
//! `CAN_FD_MESSAGE` (100), `CAN_FD_MESSAGE_64` (101), and as error frames `CAN_ERROR` (2),
//! `CAN_ERROR_EXT` (73) and `CAN_FD_ERROR_64` (104); other objects are skipped and counted by
//! type. Written: `CAN_MESSAGE`, `CAN_FD_MESSAGE` and `CAN_ERROR_EXT` in zlib containers, time
//! stamps in ns from the first frame's time truncated to the millisecond, so the absolute times
//! are kept.
//!
//! The reader trusts no size it reads: an object must hold its header and lie within the file;
//! a container's declared uncompressed size bounds its decompression (at most 16 MiB); a
//! malformed structure ends the reading with its byte offset, the frames before it kept.

use super::{
    start_ms, Channel, ChannelNumbers, Dir, Frame, LogRead, Payload, ReadError, Record, Written,
    CAN_ERR_BUSERROR,
};
use chrono::{DateTime, Datelike, NaiveDate, Timelike};
use flate2::read::ZlibDecoder;
use flate2::write::ZlibEncoder;
use flate2::Compression;
use std::io::{Read, Seek, SeekFrom, Write};

const FILE_HEADER_SIZE: usize = 144;
const FILE_HEADER_MIN: usize = 72;
const LOG_CONTAINER: u32 = 10;
const CAN_MESSAGE: u32 = 1;
const CAN_ERROR: u32 = 2;
const CAN_ERROR_EXT: u32 = 73;
const CAN_MESSAGE2: u32 = 86;
const CAN_FD_MESSAGE: u32 = 100;
const CAN_FD_MESSAGE_64: u32 = 101;
const CAN_FD_ERROR_64: u32 = 104;
const NO_COMPRESSION: u16 = 0;
const ZLIB_DEFLATE: u16 = 2;
const CAN_MSG_EXT: u32 = 0x8000_0000;
const REMOTE_FLAG: u8 = 0x80;
const DIR_TX: u8 = 0x01;
const TIME_TEN_MICS: u32 = 1;
const TIME_ONE_NANS: u32 = 2;
const MAX_CONTAINER: usize = 128 * 1024;
/// The largest container content or object the reader accepts.
const MAX_CHUNK: usize = 16 << 20;

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// A SYSTEMTIME (year, month, weekday, day, hour, minute, second, ms), UTC, as ns since the
/// epoch; 0 for an unset one (as python-can reads it).
fn systemtime_ns(st: [u16; 8]) -> u64 {
    NaiveDate::from_ymd_opt(i32::from(st[0]), u32::from(st[1]), u32::from(st[3]))
        .and_then(|d| {
            d.and_hms_milli_opt(
                u32::from(st[4]),
                u32::from(st[5]),
                u32::from(st[6]),
                u32::from(st[7]),
            )
        })
        .and_then(|dt| dt.and_utc().timestamp_nanos_opt())
        .and_then(|ns| u64::try_from(ns).ok())
        .unwrap_or(0)
}

/// The SYSTEMTIME of `t_ns` (UTC, truncated to the ms); all zeros for 0, a log without a date
/// (which reads back as 0).
fn systemtime(t_ns: u64) -> [u16; 8] {
    if t_ns == 0 {
        return [0; 8];
    }
    let dt = DateTime::from_timestamp((t_ns / 1_000_000_000) as i64, 0).unwrap_or_default();
    [
        dt.year() as u16,
        dt.month() as u16,
        dt.weekday().num_days_from_sunday() as u16,
        dt.day() as u16,
        dt.hour() as u16,
        dt.minute() as u16,
        dt.second() as u16,
        (t_ns / 1_000_000 % 1000) as u16,
    ]
}

struct Reader {
    start_ns: u64,
    out: LogRead,
}

/// Reads a BLF log.
pub fn read(bytes: &[u8]) -> LogRead {
    let mut r = Reader {
        start_ns: 0,
        out: LogRead::default(),
    };
    if let Err(e) = r.file(bytes) {
        r.out.error = Some(e);
    }
    r.out
}

impl Reader {
    fn file(&mut self, b: &[u8]) -> Result<(), ReadError> {
        if b.len() < FILE_HEADER_MIN || &b[..4] != b"LOGG" {
            return Err(ReadError::offset(0, "not a BLF file (no LOGG header)"));
        }
        let header_size = u32_at(b, 4) as usize;
        if !(FILE_HEADER_MIN..=b.len()).contains(&header_size) {
            return Err(ReadError::offset(
                4,
                format!("header size {header_size} outside 72..={}", b.len()),
            ));
        }
        let mut st = [0u16; 8];
        for (i, v) in st.iter_mut().enumerate() {
            *v = u16_at(b, 40 + 2 * i);
        }
        self.start_ns = systemtime_ns(st);
        let mut pos = header_size;
        let mut inner: Vec<u8> = Vec::new();
        let mut inner_at = 0u64;
        while pos < b.len() {
            if b.len() - pos < 16 {
                if b[pos..].iter().all(|x| *x == 0) {
                    break;
                }
                return Err(ReadError::offset(pos as u64, "an object header cut off"));
            }
            if &b[pos..pos + 4] != b"LOBJ" {
                return Err(ReadError::offset(pos as u64, "no object (LOBJ) here"));
            }
            let size = u32_at(b, pos + 8) as usize;
            let kind = u32_at(b, pos + 12);
            if size < 16 {
                return Err(ReadError::offset(
                    pos as u64,
                    format!("object size {size} < 16"),
                ));
            }
            if size > b.len() - pos {
                return Err(ReadError::offset(
                    pos as u64,
                    format!(
                        "an object of {size} bytes with {} left in the file: cut off",
                        b.len() - pos
                    ),
                ));
            }
            let obj = &b[pos..pos + size];
            if kind == LOG_CONTAINER {
                let content = self.container(obj, pos)?;
                if inner.is_empty() {
                    inner_at = pos as u64;
                }
                inner.extend_from_slice(&content);
                let used = self.objects(&inner, inner_at)?;
                inner.drain(..used);
                if inner.len() > MAX_CHUNK {
                    return Err(ReadError::offset(
                        pos as u64,
                        "more than 16 MiB of containers without a whole object",
                    ));
                }
                if !inner.is_empty() {
                    inner_at = pos as u64;
                }
            } else {
                // An object outside any container (older writers).
                self.object(obj, pos as u64, None)?;
            }
            pos += size + size % 4;
        }
        if inner.iter().any(|x| *x != 0) {
            self.out
                .skip("BLF object cut off at the end of the last container", true);
        }
        Ok(())
    }

    /// A container's content, decompressed.
    fn container(&self, obj: &[u8], at: usize) -> Result<Vec<u8>, ReadError> {
        let err = |m: String| ReadError::offset(at as u64, format!("log container: {m}"));
        if obj.len() < 32 {
            return Err(err(format!("{} bytes, less than its header", obj.len())));
        }
        let method = u16_at(obj, 16);
        let declared = u32_at(obj, 24) as usize;
        let data = &obj[32..];
        match method {
            NO_COMPRESSION => Ok(data.to_vec()),
            ZLIB_DEFLATE => {
                if declared > MAX_CHUNK {
                    return Err(err(format!("declares {declared} bytes, more than 16 MiB")));
                }
                let mut out = Vec::with_capacity(declared);
                ZlibDecoder::new(data)
                    .take(declared as u64 + 1)
                    .read_to_end(&mut out)
                    .map_err(|e| err(format!("zlib: {e}")))?;
                if out.len() != declared {
                    return Err(err(format!(
                        "{} bytes decompressed, {declared} declared",
                        out.len()
                    )));
                }
                Ok(out)
            }
            m => Err(err(format!("compression method {m} (neither 0 nor 2)"))),
        }
    }

    /// The whole objects at the start of `b` (a container's content after what the previous one
    /// left); returns how many bytes they took.
    fn objects(&mut self, b: &[u8], at: u64) -> Result<usize, ReadError> {
        let mut pos = 0;
        loop {
            // Objects are padded; the next one starts within 8 bytes (as python-can looks).
            let window = &b[pos..b.len().min(pos + 8)];
            let Some(skip) = window.windows(4).position(|w| w == b"LOBJ") else {
                if pos + 8 > b.len() {
                    return Ok(pos);
                }
                return Err(ReadError::offset(
                    at,
                    format!("container content byte {pos}: no object (LOBJ) within 8 bytes"),
                ));
            };
            let start = pos + skip;
            if b.len() - start < 16 {
                return Ok(pos);
            }
            let size = u32_at(b, start + 8) as usize;
            if !(16..=MAX_CHUNK).contains(&size) {
                return Err(ReadError::offset(
                    at,
                    format!("container content byte {start}: object size {size}"),
                ));
            }
            if size > b.len() - start {
                return Ok(pos);
            }
            self.object(&b[start..start + size], at, Some(start))?;
            pos = start + size;
        }
    }

    /// One object (`LOBJ` and all), found in the file at `at` (+ `inner` in a container).
    fn object(&mut self, o: &[u8], at: u64, inner: Option<usize>) -> Result<(), ReadError> {
        let err = |m: String| {
            ReadError::offset(
                at,
                match inner {
                    Some(i) => format!("container content byte {i}: {m}"),
                    None => m,
                },
            )
        };
        let version = u16_at(o, 6);
        let kind = u32_at(o, 12);
        let header = match version {
            1 => 32,
            2 => 40,
            v => {
                self.out
                    .skip(format!("BLF object header version {v}"), false);
                return Ok(());
            }
        };
        if o.len() < header {
            return Err(err(format!(
                "object of type {kind}: {} bytes, less than its header",
                o.len()
            )));
        }
        let flags = u32_at(o, 16);
        let stamp = u64_at(o, 24);
        let rel = match flags {
            TIME_TEN_MICS => stamp.saturating_mul(10_000),
            _ => stamp,
        };
        let t_ns = self.start_ns.saturating_add(rel);
        let body = &o[header..];
        let need = |n: usize| {
            if body.len() < n {
                Err(err(format!(
                    "object of type {kind}: {} bytes of content, {n} needed",
                    body.len()
                )))
            } else {
                Ok(())
            }
        };
        let id_of = |raw: u32| (raw & 0x1FFF_FFFF, raw & CAN_MSG_EXT != 0);
        let classic = |raw_id: u32, remote: bool, dlc: u8, data: &[u8]| {
            let (id, extended) = id_of(raw_id);
            if remote {
                Frame::Remote {
                    id,
                    extended,
                    dlc: dlc.min(8),
                }
            } else {
                let n = usize::from(dlc.min(8)).min(data.len());
                Frame::Data {
                    id,
                    extended,
                    data: Payload::new(&data[..n]).expect("≤ 8 bytes"),
                }
            }
        };
        let error = Frame::Error {
            class: CAN_ERR_BUSERROR,
            data: [0; 8],
        };
        let (channel, dir, frame) = match kind {
            CAN_MESSAGE | CAN_MESSAGE2 => {
                need(16)?;
                let f = body[2];
                let frame = classic(u32_at(body, 4), f & REMOTE_FLAG != 0, body[3], &body[8..16]);
                (u16_at(body, 0), Some(f & DIR_TX != 0), frame)
            }
            CAN_ERROR => {
                need(4)?;
                (u16_at(body, 0), None, error)
            }
            CAN_ERROR_EXT => {
                need(32)?;
                (u16_at(body, 0), None, error)
            }
            CAN_FD_ERROR_64 => {
                need(1)?;
                (u16::from(body[0]), None, error)
            }
            CAN_FD_MESSAGE => {
                need(84)?;
                let (f, dlc, raw_id, fd_flags, valid) =
                    (body[2], body[3], u32_at(body, 4), body[13], body[14]);
                let data = &body[20..20 + usize::from(valid.min(64))];
                let frame = if fd_flags & 0x1 == 0 {
                    classic(raw_id, f & REMOTE_FLAG != 0, dlc, data)
                } else {
                    let (id, extended) = id_of(raw_id);
                    Frame::Fd {
                        id,
                        extended,
                        brs: fd_flags & 0x2 != 0,
                        esi: fd_flags & 0x4 != 0,
                        data: Payload::new(data).expect("≤ 64 bytes").padded_to_fd(),
                    }
                };
                (u16_at(body, 0), Some(f & DIR_TX != 0), frame)
            }
            CAN_FD_MESSAGE_64 => {
                need(40)?;
                let (ch, dlc, valid, raw_id, f) =
                    (body[0], body[1], body[2], u32_at(body, 4), u32_at(body, 12));
                let (dir, ext_offset) = (body[34], usize::from(body[35]));
                // The data field ends at the extended data, or with the object (python-can
                // pads a shorter field with zeros, as CANoe does).
                let end = if ext_offset != 0 { ext_offset } else { o.len() };
                let field = end.saturating_sub(header + 40).min(body.len() - 40);
                let mut data = [0u8; 64];
                let n = usize::from(valid.min(64));
                let have = field.min(n);
                data[..have].copy_from_slice(&body[40..40 + have]);
                let data = &data[..n];
                let frame = if f & 0x1000 == 0 {
                    classic(raw_id, f & 0x10 != 0, dlc, data)
                } else {
                    let (id, extended) = id_of(raw_id);
                    Frame::Fd {
                        id,
                        extended,
                        brs: f & 0x2000 != 0,
                        esi: f & 0x4000 != 0,
                        data: Payload::new(data).expect("≤ 64 bytes").padded_to_fd(),
                    }
                };
                (u16::from(ch), Some(dir != 0), frame)
            }
            LOG_CONTAINER => return Err(err("a log container inside a log container".into())),
            other => {
                self.out.skip(format!("BLF object type {other}"), false);
                return Ok(());
            }
        };
        self.out.records.push(Record {
            t_ns,
            channel: Channel::Number(channel),
            dir: dir.map(|tx| if tx { Dir::Tx } else { Dir::Rx }),
            frame,
        });
        Ok(())
    }
}

struct Writer<'a, W: Write> {
    out: &'a mut W,
    buffer: Vec<u8>,
    uncompressed: u64,
    objects: u32,
}

impl<W: Write> Writer<'_, W> {
    fn object(&mut self, kind: u32, rel_ns: u64, data: &[u8]) -> std::io::Result<()> {
        let size = 32 + data.len() as u32;
        let b = &mut self.buffer;
        b.extend_from_slice(b"LOBJ");
        b.extend_from_slice(&32u16.to_le_bytes());
        b.extend_from_slice(&1u16.to_le_bytes());
        b.extend_from_slice(&size.to_le_bytes());
        b.extend_from_slice(&kind.to_le_bytes());
        b.extend_from_slice(&TIME_ONE_NANS.to_le_bytes());
        b.extend_from_slice(&[0u8; 4]);
        b.extend_from_slice(&rel_ns.to_le_bytes());
        b.extend_from_slice(data);
        b.resize(b.len() + data.len() % 4, 0);
        self.objects += 1;
        while self.buffer.len() >= MAX_CONTAINER {
            self.flush(MAX_CONTAINER)?;
        }
        Ok(())
    }

    fn flush(&mut self, n: usize) -> std::io::Result<()> {
        let n = n.min(self.buffer.len());
        if n == 0 {
            return Ok(());
        }
        let mut z = ZlibEncoder::new(Vec::with_capacity(n / 2), Compression::default());
        z.write_all(&self.buffer[..n])?;
        let data = z.finish()?;
        let size = (32 + data.len()) as u32;
        let mut h = Vec::with_capacity(32);
        h.extend_from_slice(b"LOBJ");
        h.extend_from_slice(&16u16.to_le_bytes());
        h.extend_from_slice(&1u16.to_le_bytes());
        h.extend_from_slice(&size.to_le_bytes());
        h.extend_from_slice(&LOG_CONTAINER.to_le_bytes());
        h.extend_from_slice(&ZLIB_DEFLATE.to_le_bytes());
        h.extend_from_slice(&[0u8; 6]);
        h.extend_from_slice(&(n as u32).to_le_bytes());
        h.extend_from_slice(&[0u8; 4]);
        self.out.write_all(&h)?;
        self.out.write_all(&data)?;
        self.out.write_all(&[0u8; 3][..size as usize % 4])?;
        self.uncompressed += 32 + n as u64;
        self.buffer.drain(..n);
        Ok(())
    }
}

fn header(file_size: u64, uncompressed: u64, objects: u32, start: u64, stop: u64) -> Vec<u8> {
    let mut h = Vec::with_capacity(FILE_HEADER_SIZE);
    h.extend_from_slice(b"LOGG");
    h.extend_from_slice(&(FILE_HEADER_SIZE as u32).to_le_bytes());
    // Application 5 (as python-can), version 0.0.0; BLF version 2.6.8.1.
    h.extend_from_slice(&[5, 0, 0, 0, 2, 6, 8, 1]);
    h.extend_from_slice(&file_size.to_le_bytes());
    h.extend_from_slice(&uncompressed.to_le_bytes());
    h.extend_from_slice(&objects.to_le_bytes());
    h.extend_from_slice(&0u32.to_le_bytes());
    for t in [start, stop] {
        for v in systemtime(t) {
            h.extend_from_slice(&v.to_le_bytes());
        }
    }
    h.resize(FILE_HEADER_SIZE, 0);
    h
}

/// Writes `records` as a BLF log.
pub fn write<W: Write + Seek>(records: &[Record], w: &mut W) -> std::io::Result<Written> {
    let mut written = Written::default();
    let mut numbers = ChannelNumbers::default();
    let start = start_ms(records);
    let stop = records.iter().map(|r| r.t_ns).max().unwrap_or(0);
    let mut out = std::io::BufWriter::with_capacity(1 << 16, w);
    out.write_all(&header(
        FILE_HEADER_SIZE as u64,
        FILE_HEADER_SIZE as u64,
        0,
        start,
        stop,
    ))?;
    let mut wr = Writer {
        out: &mut out,
        buffer: Vec::with_capacity(2 * MAX_CONTAINER),
        uncompressed: FILE_HEADER_SIZE as u64,
        objects: 0,
    };
    let mut body = Vec::with_capacity(84);
    for r in records {
        body.clear();
        let ch = numbers.number(&r.channel, &mut written);
        let flags = match r.dir {
            Some(Dir::Tx) => DIR_TX,
            Some(Dir::Rx) => 0,
            None => {
                if !matches!(r.frame, Frame::Error { .. }) {
                    written.detail("direction unknown, written as Rx");
                }
                0
            }
        };
        let raw = |id: u32, extended: bool| if extended { id | CAN_MSG_EXT } else { id };
        let rel = r.t_ns - start;
        match r.frame {
            Frame::Data { id, extended, data } => {
                body.extend_from_slice(&ch.to_le_bytes());
                body.push(flags);
                body.push(data.as_slice().len() as u8);
                body.extend_from_slice(&raw(id, extended).to_le_bytes());
                let mut d = [0u8; 8];
                d[..data.as_slice().len()].copy_from_slice(data.as_slice());
                body.extend_from_slice(&d);
                wr.object(CAN_MESSAGE, rel, &body)?;
            }
            Frame::Remote { id, extended, dlc } => {
                body.extend_from_slice(&ch.to_le_bytes());
                body.push(flags | REMOTE_FLAG);
                body.push(dlc);
                body.extend_from_slice(&raw(id, extended).to_le_bytes());
                body.extend_from_slice(&[0u8; 8]);
                wr.object(CAN_MESSAGE, rel, &body)?;
            }
            Frame::Fd {
                id,
                extended,
                brs,
                esi,
                data,
            } => {
                let len = data.as_slice().len() as u8;
                body.extend_from_slice(&ch.to_le_bytes());
                body.push(flags);
                body.push(super::fd_dlc(len));
                body.extend_from_slice(&raw(id, extended).to_le_bytes());
                body.extend_from_slice(&0u32.to_le_bytes()); // frame length
                body.push(0); // bit count
                body.push(0x1 | if brs { 0x2 } else { 0 } | if esi { 0x4 } else { 0 });
                body.push(len);
                body.extend_from_slice(&[0u8; 5]);
                let mut d = [0u8; 64];
                d[..usize::from(len)].copy_from_slice(data.as_slice());
                body.extend_from_slice(&d);
                wr.object(CAN_FD_MESSAGE, rel, &body)?;
            }
            Frame::Error { class, data } => {
                if class != CAN_ERR_BUSERROR || data != [0; 8] {
                    written.detail("error frame's class bits and detail bytes (BLF keeps none)");
                }
                if r.dir.is_some() {
                    written.detail("error frame's direction (BLF keeps none)");
                }
                body.extend_from_slice(&ch.to_le_bytes());
                body.resize(32, 0);
                wr.object(CAN_ERROR_EXT, rel, &body)?;
            }
        }
        written.frames += 1;
    }
    while !wr.buffer.is_empty() {
        wr.flush(MAX_CONTAINER)?;
    }
    let (uncompressed, objects) = (wr.uncompressed, wr.objects);
    out.flush()?;
    let size = out.stream_position()?;
    out.seek(SeekFrom::Start(0))?;
    out.write_all(&header(size, uncompressed, objects, start, stop))?;
    out.seek(SeekFrom::Start(size))?;
    out.flush()?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::super::{tests::sample, Location};
    use super::*;

    fn blf_of(records: &[Record]) -> Vec<u8> {
        let mut c = std::io::Cursor::new(Vec::new());
        write(records, &mut c).unwrap();
        c.into_inner()
    }

    #[test]
    fn the_header_holds_sizes_counts_and_the_start() {
        let recs = sample();
        let b = blf_of(&recs);
        assert_eq!(&b[..4], b"LOGG");
        assert_eq!(u64_at(&b, 16), b.len() as u64);
        assert_eq!(u32_at(&b, 32), recs.len() as u32);
        let mut st = [0u16; 8];
        for (i, v) in st.iter_mut().enumerate() {
            *v = u16_at(&b, 40 + 2 * i);
        }
        assert_eq!(systemtime_ns(st), recs[0].t_ns / 1_000_000 * 1_000_000);
    }

    #[test]
    fn objects_split_across_containers_and_many_frames_read_back() {
        let one = sample();
        let recs: Vec<Record> = (0..20_000u64)
            .map(|k| {
                let mut r = one[(k % one.len() as u64) as usize].clone();
                r.t_ns += k * 1000;
                r
            })
            .collect();
        let b = blf_of(&recs);
        let back = read(&b);
        assert_eq!(back.error, None);
        assert_eq!(back.records.len(), recs.len());
        assert!(back
            .records
            .iter()
            .zip(&recs)
            .all(|(a, b)| a.frame == b.frame && a.t_ns == b.t_ns));
    }

    #[test]
    fn malformed_files_are_refused_with_the_offset_and_the_frames_before_kept() {
        let recs = sample();
        let good = blf_of(&recs);
        assert_eq!(read(b"LOGX").error.unwrap().at, Location::Offset(0));
        // Cut anywhere in the container: an error at the container's offset, nothing invented.
        for cut in [150, 200, good.len() - 1] {
            let r = read(&good[..cut]);
            let e = r.error.unwrap_or_else(|| panic!("cut at {cut} reads"));
            assert_eq!(e.at, Location::Offset(144), "{e}");
        }
        // A corrupted compressed stream.
        let mut bad = good.clone();
        bad[144 + 40] ^= 0xFF;
        assert!(read(&bad).error.is_some());
        // A zero-sized object in an uncompressed container must not loop.
        let mut inner = Vec::new();
        inner.extend_from_slice(b"LOBJ");
        inner.extend_from_slice(&32u16.to_le_bytes());
        inner.extend_from_slice(&1u16.to_le_bytes());
        inner.extend_from_slice(&0u32.to_le_bytes());
        inner.extend_from_slice(&999u32.to_le_bytes());
        inner.extend_from_slice(&[0u8; 16]);
        let mut f = good[..144].to_vec();
        f.extend_from_slice(b"LOBJ");
        f.extend_from_slice(&16u16.to_le_bytes());
        f.extend_from_slice(&1u16.to_le_bytes());
        f.extend_from_slice(&((32 + inner.len()) as u32).to_le_bytes());
        f.extend_from_slice(&LOG_CONTAINER.to_le_bytes());
        f.extend_from_slice(&[0u8; 16]);
        f.extend_from_slice(&inner);
        let e = read(&f).error.expect("a zero-sized object is an error");
        assert!(e.message.contains("object size 0"), "{e}");
        // An object after the good ones that claims more bytes than the file has.
        let mut long = good.clone();
        long.extend_from_slice(b"LOBJ\x10\x00\x01\x00\xff\xff\xff\x7f\x0a\x00\x00\x00");
        let r = read(&long);
        assert_eq!(r.records.len(), recs.len());
        let e = r.error.unwrap();
        assert_eq!(e.at, Location::Offset(good.len() as u64), "{e}");
    }
}
