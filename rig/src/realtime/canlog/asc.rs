//! Vector's ASC format: the text log of CANalyzer and CANoe, and what python-can's `ASCWriter`
//! writes and its `ASCReader` reads.
//!
//! ```text
//! date Tue Dec 22 05:00:44.123 2026
//! base hex  timestamps absolute
//! internal events logged
//! Begin Triggerblock Tue Dec 22 05:00:44.123 2026
//!    0.000000 Start of measurement
//!    0.000347 1  123             Rx   d 8 01 02 03 04 05 06 07 08
//!    0.001597 1  1ABCDE0Fx       Tx   d 1 AA
//!    0.002847 2  321             Rx   r 4
//!    0.006597 CANFD   1 Rx      456                                   1 0 9 12 00 01 … 0    0     3000        0 0 0 0 0
//!    0.010347 2  ErrorFrame
//! End TriggerBlock
//! ```
//!
//! The dates are local time, to the millisecond (as CANalyzer and python-can write them); with
//! `timestamps absolute` an event's time is seconds since the trigger block's start, with
//! `timestamps relative` since the previous event. The rig writes the start as the first frame's
//! time truncated to the millisecond and every time in µs from it, so the absolute times are
//! kept to the µs. Events that are not CAN frames (statistics, chip status, system variables,
//! other buses) are skipped and counted by kind; a line that is neither a header line nor an
//! event, or a CAN frame line that does not parse, is an error naming the line.

use super::Channel;
use super::{
    fd_dlc, fd_len, start_ms, ChannelNumbers, Dir, Frame, LogRead, Payload, ReadError, Record,
    Written, CAN_ERR_BUSERROR,
};
use chrono::{Datelike, Local, NaiveDate, NaiveDateTime, NaiveTime, TimeZone, Timelike};
use std::io::Write;

/// Whether `line` starts with an event's time stamp (`12.345678`).
pub fn starts_with_time(line: &str) -> bool {
    line.split_whitespace()
        .next()
        .is_some_and(|t| parse_seconds(t).is_some())
}

/// Seconds with a fraction (`0.000347`, `12.5`) as ns, exactly.
fn parse_seconds(t: &str) -> Option<u64> {
    let (s, frac) = t.split_once('.')?;
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = s.parse().ok()?;
    let mut ns: u64 = frac.parse().ok()?;
    for _ in frac.len()..9 {
        ns *= 10;
    }
    secs.checked_mul(1_000_000_000)?.checked_add(ns)
}

fn month(s: &str) -> Option<u32> {
    const NAMES: [(&str, u32); 16] = [
        ("jan", 1),
        ("feb", 2),
        ("mar", 3),
        ("mär", 3),
        ("apr", 4),
        ("may", 5),
        ("mai", 5),
        ("jun", 6),
        ("jul", 7),
        ("aug", 8),
        ("sep", 9),
        ("oct", 10),
        ("okt", 10),
        ("nov", 11),
        ("dec", 12),
        ("dez", 12),
    ];
    let lower = s.to_lowercase();
    NAMES
        .iter()
        .find(|(n, _)| lower.starts_with(n))
        .map(|(_, m)| *m)
        .or_else(|| s.parse().ok().filter(|m| (1..=12).contains(m)))
}

/// A header date after its weekday (`Dec 22 05:00:44.123 2026`, `Dec 22 05:00:44.123 pm 2026`,
/// `12 22 05:00:44 2026`), local time, as ns since the epoch.
fn parse_date(rest: &str) -> Option<u64> {
    let t: Vec<&str> = rest.split_whitespace().collect();
    let (m, d, time) = (
        month(t.first()?)?,
        t.get(1)?.parse::<u32>().ok()?,
        *t.get(2)?,
    );
    let (meridian, year) = match t.get(3)? {
        x if x.eq_ignore_ascii_case("am") || x.eq_ignore_ascii_case("pm") => {
            (Some(x.eq_ignore_ascii_case("pm")), t.get(4)?)
        }
        y => (None, y),
    };
    let year: i32 = year.parse().ok()?;
    let mut parts = time.split(':');
    let mut h: u32 = parts.next()?.parse().ok()?;
    let min: u32 = parts.next()?.parse().ok()?;
    let sec_str = parts.next()?;
    let (sec, ns) = match sec_str.split_once('.') {
        Some((s, f)) => {
            let ns = parse_seconds(&format!("0.{f}"))?;
            (s.parse::<u32>().ok()?, ns as u32)
        }
        None => (sec_str.parse::<u32>().ok()?, 0),
    };
    if let Some(pm) = meridian {
        if !(1..=12).contains(&h) {
            return None;
        }
        h = match (h, pm) {
            (12, false) => 0,
            (12, true) => 12,
            (h, true) => h + 12,
            (h, false) => h,
        };
    }
    let ndt = NaiveDateTime::new(
        NaiveDate::from_ymd_opt(year, m, d)?,
        NaiveTime::from_hms_nano_opt(h, min, sec, ns)?,
    );
    let local = Local.from_local_datetime(&ndt).earliest()?;
    u64::try_from(local.timestamp_nanos_opt()?).ok()
}

/// A date as ASC headers hold it: local time, ms (`Tue Dec 22 05:00:44.123 2026`).
fn format_date(t_ns: u64) -> String {
    let secs = (t_ns / 1_000_000_000) as i64;
    let ms = (t_ns / 1_000_000 % 1000) as u32;
    match Local.timestamp_opt(secs, ms * 1_000_000).earliest() {
        Some(dt) => format!(
            "{} {} {:02} {:02}:{:02}:{:02}.{:03} {}",
            dt.format("%a"),
            dt.format("%b"),
            dt.day(),
            dt.hour(),
            dt.minute(),
            dt.second(),
            ms,
            dt.year()
        ),
        None => "Thu Jan 01 00:00:00.000 1970".into(),
    }
}

struct Parser {
    base: u32,
    /// `timestamps relative`: each event's time is since the previous one.
    deltas: bool,
    start_ns: u64,
    last_ns: u64,
}

impl Parser {
    fn byte(&self, s: &str) -> Option<u8> {
        u8::from_str_radix(s, self.base).ok()
    }

    fn id(&self, s: &str) -> Option<(u32, bool)> {
        let (digits, extended) = match s.strip_suffix(['x', 'X']) {
            Some(d) => (d, true),
            None => (s, false),
        };
        let id = u32::from_str_radix(digits, self.base).ok()?;
        let max = if extended { 0x1FFF_FFFF } else { 0x7FF };
        (id <= max).then_some((id, extended))
    }

    fn data(&self, tokens: &[&str], n: usize) -> Result<Payload, String> {
        if tokens.len() < n {
            return Err(format!("{n} data bytes expected, {} found", tokens.len()));
        }
        let mut bytes = Vec::with_capacity(n);
        for t in &tokens[..n] {
            bytes.push(
                self.byte(t)
                    .ok_or_else(|| format!("data byte {t:?} is not a byte"))?,
            );
        }
        Payload::new(&bytes).ok_or_else(|| format!("{n} data bytes: more than 64"))
    }
}

fn dir_of(s: &str) -> Option<Dir> {
    if s.eq_ignore_ascii_case("rx") {
        Some(Dir::Rx)
    } else if s.eq_ignore_ascii_case("tx") {
        Some(Dir::Tx)
    } else {
        None
    }
}

fn channel_of(s: &str) -> Result<u16, String> {
    s.parse::<u16>()
        .map_err(|_| format!("channel {s:?} is not a number"))
}

/// Reads an ASC log.
pub fn read(bytes: &[u8]) -> LogRead {
    let mut out = LogRead::default();
    let mut p = Parser {
        base: 16,
        deltas: false,
        start_ns: 0,
        last_ns: 0,
    };
    for (i, raw) in bytes.split(|b| *b == b'\n').enumerate() {
        let text = String::from_utf8_lossy(raw);
        match line(&mut p, text.trim(), &mut out) {
            Ok(()) => {}
            Err(message) => {
                out.error = Some(ReadError::line(i + 1, message));
                break;
            }
        }
    }
    out
}

fn line(p: &mut Parser, l: &str, out: &mut LogRead) -> Result<(), String> {
    if l.is_empty() || l.starts_with("//") {
        return Ok(());
    }
    let lower = l.to_lowercase();
    let tokens: Vec<&str> = l.split_whitespace().collect();
    if lower.starts_with("date ") {
        // `date <weekday> <date>`: the start of the measurement until a trigger block says.
        let rest = tokens.get(2..).map(|t| t.join(" ")).unwrap_or_default();
        p.start_ns = parse_date(&rest).ok_or_else(|| format!("date {rest:?} not understood"))?;
        p.last_ns = p.start_ns;
        return Ok(());
    }
    if lower.starts_with("base ") {
        p.base = match tokens.get(1).map(|b| b.to_lowercase()).as_deref() {
            Some("hex") => 16,
            Some("dec") => 10,
            other => return Err(format!("base {other:?} is neither hex nor dec")),
        };
        if let Some(t) = tokens.get(2) {
            if !t.eq_ignore_ascii_case("timestamps") {
                return Err(format!("{t:?} where `timestamps` belongs"));
            }
            p.deltas = match tokens.get(3).map(|b| b.to_lowercase()).as_deref() {
                Some("absolute") => false,
                Some("relative") => true,
                other => {
                    return Err(format!(
                        "timestamps {other:?}: neither absolute nor relative"
                    ))
                }
            };
        }
        return Ok(());
    }
    if lower.ends_with("internal events logged") {
        return Ok(());
    }
    if lower.starts_with("begin triggerblock") {
        if tokens.len() > 3 {
            let rest = tokens[3..].join(" ");
            p.start_ns =
                parse_date(&rest).ok_or_else(|| format!("date {rest:?} not understood"))?;
        }
        p.last_ns = p.start_ns;
        return Ok(());
    }
    if lower.starts_with("end triggerblock") {
        return Ok(());
    }
    let Some(rel) = tokens.first().and_then(|t| parse_seconds(t)) else {
        return Err(format!("not an ASC header line or event: {l:?}"));
    };
    let t_ns = if p.deltas { p.last_ns } else { p.start_ns }.saturating_add(rel);
    p.last_ns = t_ns;
    let Some(&kind) = tokens.get(1) else {
        return Err("a time stamp and nothing else".into());
    };
    if kind.eq_ignore_ascii_case("start") && lower.contains("start of measurement") {
        return Ok(());
    }
    if kind.eq_ignore_ascii_case("canfd") {
        let rec = fd_line(p, t_ns, &tokens[2..])?;
        out.records.push(rec);
        return Ok(());
    }
    if !kind.bytes().all(|b| b.is_ascii_digit()) {
        out.skip(format!("ASC event {kind:?}"), false);
        return Ok(());
    }
    let channel = Channel::Number(channel_of(kind)?);
    let Some(&what) = tokens.get(2) else {
        return Err("a channel and nothing else".into());
    };
    if what.eq_ignore_ascii_case("errorframe") {
        out.records.push(Record {
            t_ns,
            channel,
            dir: None,
            frame: Frame::Error {
                class: CAN_ERR_BUSERROR,
                data: [0; 8],
            },
        });
        return Ok(());
    }
    let Some((id, extended)) = p.id(what) else {
        out.skip(format!("ASC event {what:?}"), false);
        return Ok(());
    };
    let dir = tokens
        .get(3)
        .and_then(|d| dir_of(d))
        .ok_or_else(|| format!("Rx or Tx expected after the identifier {what}"))?;
    let frame = match tokens.get(4).map(|t| t.to_ascii_lowercase()).as_deref() {
        Some("d") => {
            let dlc_s = tokens.get(5).ok_or("a data frame without its DLC")?;
            let dlc = p
                .byte(dlc_s)
                .filter(|d| *d <= 15)
                .ok_or_else(|| format!("DLC {dlc_s:?} is not 0–15"))?;
            let n = usize::from(dlc.min(8));
            Frame::Data {
                id,
                extended,
                data: p.data(&tokens[6.min(tokens.len())..], n)?,
            }
        }
        Some("r") => {
            let dlc = match tokens.get(5) {
                Some(s) if s.bytes().all(|b| b.is_ascii_hexdigit()) => p
                    .byte(s)
                    .filter(|d| *d <= 8)
                    .ok_or_else(|| format!("remote DLC {s:?} is not 0–8"))?,
                _ => 0,
            };
            Frame::Remote { id, extended, dlc }
        }
        other => return Err(format!("frame type {other:?}: neither d nor r")),
    };
    out.records.push(Record {
        t_ns,
        channel,
        dir: Some(dir),
        frame,
    });
    Ok(())
}

/// `CANFD <ch> <dir> <id> [name] <brs> <esi> <dlc> <len> <data…> <duration> <length> <flags> …`.
fn fd_line(p: &Parser, t_ns: u64, t: &[&str]) -> Result<Record, String> {
    let ch = channel_of(t.first().ok_or("CANFD without its channel")?)?;
    let dir = t
        .get(1)
        .and_then(|d| dir_of(d))
        .ok_or("CANFD: Rx or Tx expected after the channel")?;
    let what = t.get(2).ok_or("CANFD without its identifier")?;
    let channel = Channel::Number(ch);
    if what.eq_ignore_ascii_case("errorframe") {
        return Ok(Record {
            t_ns,
            channel,
            dir: Some(dir),
            frame: Frame::Error {
                class: CAN_ERR_BUSERROR,
                data: [0; 8],
            },
        });
    }
    let (id, extended) = p
        .id(what)
        .ok_or_else(|| format!("CANFD: identifier {what:?} not understood"))?;
    let mut k = 3;
    // A symbolic name may stand between the identifier and BRS.
    if t.get(k)
        .is_some_and(|s| !s.bytes().all(|b| b.is_ascii_digit()))
    {
        k += 1;
    }
    let flag = |s: Option<&&str>, name: &str| match s.copied() {
        Some("0") => Ok(false),
        Some("1") => Ok(true),
        other => Err(format!("CANFD: {name} {other:?} is neither 0 nor 1")),
    };
    let brs = flag(t.get(k), "BRS")?;
    let esi = flag(t.get(k + 1), "ESI")?;
    let dlc_s = t.get(k + 2).ok_or("CANFD without its DLC")?;
    let dlc = p
        .byte(dlc_s)
        .filter(|d| *d <= 15)
        .ok_or_else(|| format!("CANFD: DLC {dlc_s:?} is not 0–F"))?;
    let len_s = t.get(k + 3).ok_or("CANFD without its data length")?;
    let len: usize = len_s
        .parse()
        .ok()
        .filter(|n| *n <= 64)
        .ok_or_else(|| format!("CANFD: data length {len_s:?} is not 0–64"))?;
    let data = p.data(&t[(k + 4).min(t.len())..], len)?;
    // The flags after duration and length: bit 12 EDL (an FD frame), bit 4 a remote frame.
    let flags = t
        .get(k + 4 + len + 2)
        .and_then(|f| u32::from_str_radix(f, 16).ok());
    let frame = match flags {
        Some(f) if f & 0x1000 == 0 => {
            if f & 0x10 != 0 {
                Frame::Remote {
                    id,
                    extended,
                    dlc: dlc.min(8),
                }
            } else {
                Frame::Data {
                    id,
                    extended,
                    data: Payload::new(&data.as_slice()[..len.min(8)]).expect("≤ 8 bytes"),
                }
            }
        }
        _ => Frame::Fd {
            id,
            extended,
            brs,
            esi,
            data: data.padded_to_fd(),
        },
    };
    Ok(Record {
        t_ns,
        channel,
        dir: Some(dir),
        frame,
    })
}

fn hex_bytes(out: &mut String, data: &[u8]) {
    use std::fmt::Write as _;
    for (i, b) in data.iter().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        let _ = write!(out, "{b:02X}");
    }
}

/// Writes `records` as an ASC log (hex, `timestamps absolute`, one trigger block), in the
/// layout python-can's `ASCWriter` uses.
pub fn write(records: &[Record], w: &mut impl Write) -> std::io::Result<Written> {
    use std::fmt::Write as _;
    let mut written = Written::default();
    let mut numbers = ChannelNumbers::default();
    let mut out = std::io::BufWriter::with_capacity(1 << 16, w);
    let start = start_ms(records);
    let date = format_date(start);
    writeln!(out, "date {date}")?;
    writeln!(out, "base hex  timestamps absolute")?;
    writeln!(out, "internal events logged")?;
    writeln!(out, "Begin Triggerblock {date}")?;
    writeln!(out, "   0.000000 Start of measurement")?;
    let mut l = String::with_capacity(256);
    for r in records {
        l.clear();
        let rel = r.t_ns.saturating_sub(start) / 1000;
        let _ = write!(l, "{:>4}.{:06} ", rel / 1_000_000, rel % 1_000_000);
        let ch = numbers.number(&r.channel, &mut written);
        let dir = match r.dir {
            Some(Dir::Tx) => "Tx",
            Some(Dir::Rx) => "Rx",
            None => {
                if !matches!(r.frame, Frame::Error { .. }) {
                    written.detail("direction unknown, written as Rx");
                }
                "Rx"
            }
        };
        let id = |id: u32, extended: bool| {
            if extended {
                format!("{id:X}x")
            } else {
                format!("{id:X}")
            }
        };
        match r.frame {
            Frame::Data {
                id: i,
                extended,
                data,
            } => {
                let _ = write!(
                    l,
                    "{ch}  {:<15} {dir:<4} d {:x} ",
                    id(i, extended),
                    data.as_slice().len()
                );
                hex_bytes(&mut l, data.as_slice());
            }
            Frame::Remote {
                id: i,
                extended,
                dlc,
            } => {
                let _ = write!(l, "{ch}  {:<15} {dir:<4} r {dlc:x}", id(i, extended));
            }
            Frame::Fd {
                id: i,
                extended,
                brs,
                esi,
                data,
            } => {
                let len = data.as_slice().len() as u8;
                let flags = 0x1000 | if brs { 0x2000 } else { 0 } | if esi { 0x4000 } else { 0 };
                let _ = write!(
                    l,
                    "CANFD {ch:>3} {dir:<4} {:>8}  {:>32} {} {} {:x} {:>2} ",
                    id(i, extended),
                    "",
                    u8::from(brs),
                    u8::from(esi),
                    fd_dlc(fd_len(len)),
                    len
                );
                hex_bytes(&mut l, data.as_slice());
                let _ = write!(
                    l,
                    " {:>8} {:>4} {flags:>8X} {:>8} {:>8} {:>8} {:>8} {:>8}",
                    0, 0, 0, 0, 0, 0, 0
                );
            }
            Frame::Error { class, data } => {
                if class != CAN_ERR_BUSERROR || data != [0; 8] {
                    written.detail("error frame's class bits and detail bytes (ASC has none)");
                }
                if r.dir.is_some() {
                    written.detail("error frame's direction (ASC has none)");
                }
                let _ = write!(l, "{ch}  ErrorFrame");
            }
        }
        writeln!(out, "{}", l.trim_end())?;
        written.frames += 1;
    }
    writeln!(out, "End TriggerBlock")?;
    out.flush()?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_parse_exactly() {
        assert_eq!(parse_seconds("0.000347"), Some(347_000));
        assert_eq!(parse_seconds("12.5"), Some(12_500_000_000));
        assert_eq!(parse_seconds("1.000000001"), Some(1_000_000_001));
        assert_eq!(parse_seconds("1."), None);
        assert_eq!(parse_seconds("x.1"), None);
        assert_eq!(parse_seconds("1"), None);
    }

    #[test]
    fn dates_read_back_as_written() {
        let t = 1_700_000_000_123_000_000;
        let s = format_date(t);
        let rest = s.split_once(' ').unwrap().1;
        assert_eq!(parse_date(rest), Some(t), "{s}");
        // 12-hour clock, as some CANalyzer versions write it.
        let a = parse_date("Dec 22 05:00:44.123 pm 2026").unwrap();
        let b = parse_date("Dec 22 17:00:44.123 2026").unwrap();
        assert_eq!(a, b);
        assert_eq!(
            parse_date("Dez 22 17:00:44 2026"),
            parse_date("12 22 17:00:44 2026")
        );
        assert_eq!(parse_date("Foo 22 17:00:44 2026"), None);
    }

    #[test]
    fn canalyzer_logs_with_relative_times_events_and_symbolic_names_read() {
        let log = "date Tue Dec 22 05:00:44.000 2026\n\
                   base dec  timestamps relative\n\
                   no internal events logged\n\
                   // version 13.0.0\n\
                   Begin Triggerblock\n\
                   \x20  0.001000 1  291             Rx   d 2 1 255  Length = 228000 BitCount = 119 ID = 291\n\
                   \x20  0.001000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%\n\
                   \x20  0.001000 CAN 1 Status:chip status error active\n\
                   \x20  0.002000 CANFD   2 Tx 100x  Engine_FD  1 0 9 12 1 2 3 4 5 6 7 8 9 10 11 12   0 0  3000  0 0 0 0 0\n\
                   \x20  0.000500 CANFD   2 Rx 101  0 0 8 8 1 2 3 4 5 6 7 8   0 0  0  0 0 0 0 0\n\
                   \x20  0.000500 2  ErrorFrame ECC: 10100010\n\
                   End TriggerBlock\n";
        let r = read(log.as_bytes());
        assert_eq!(r.error, None);
        assert_eq!(r.records.len(), 4, "{:?}", r.records);
        let start = parse_date("Dec 22 05:00:44.000 2026").unwrap();
        assert_eq!(r.records[0].t_ns, start + 1_000_000);
        assert_eq!(
            r.records[0].frame,
            Frame::Data {
                id: 291,
                extended: false,
                data: Payload::new(&[1, 255]).unwrap()
            }
        );
        assert_eq!(r.records[1].t_ns, start + 5_000_000);
        assert!(
            matches!(r.records[1].frame, Frame::Fd { id: 100, extended: true, brs: true, esi: false, data } if data.as_slice().len() == 12)
        );
        assert_eq!(r.records[1].dir, Some(Dir::Tx));
        // Flags without EDL: a classic frame logged on an FD channel.
        assert!(matches!(r.records[2].frame, Frame::Data { id: 101, .. }));
        assert!(matches!(r.records[3].frame, Frame::Error { .. }));
        assert_eq!(r.records[3].t_ns, start + 6_000_000);
        assert_eq!(r.skipped.values().sum::<u64>(), 2, "{:?}", r.skipped);
        assert_eq!(r.frames_skipped(), 0);
    }

    #[test]
    fn a_malformed_line_is_named_and_the_frames_before_it_kept() {
        let good = "date Tue Dec 22 05:00:44.000 2026\nbase hex  timestamps absolute\n\
                    Begin Triggerblock Tue Dec 22 05:00:44.000 2026\n   0.001000 1  123 Rx d 1 01\n";
        for (bad, why) in [
            ("   0.002000 1  124 Rx d 2 01\n", "data bytes"),
            ("   0.002000 1  124 Rx d 1 0G\n", "not a byte"),
            ("   0.002000 1  124 Qx d 1 01\n", "Rx or Tx"),
            ("   0.002000 1  124 Rx q 1 01\n", "neither d nor r"),
            ("   0.002000 CANFD 1 Rx 124 2 0 1 1 01\n", "BRS"),
            ("   0.002000 CANFD 1 Rx 124 1 0 9 12 01\n", "data bytes"),
            ("garbage\n", "not an ASC"),
            ("base oct\n", "neither hex nor dec"),
        ] {
            let log = format!("{good}{bad}   0.003000 1  125 Rx d 0\n");
            let r = read(log.as_bytes());
            let e = r.error.unwrap_or_else(|| panic!("{bad:?} read"));
            assert_eq!(e.at, super::super::Location::Line(5), "{bad:?}: {e}");
            assert!(e.message.contains(why), "{bad:?}: {e}");
            assert_eq!(r.records.len(), 1, "{bad:?}");
        }
    }
}
