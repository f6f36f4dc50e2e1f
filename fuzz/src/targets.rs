//! The fuzz targets' entry functions: arbitrary bytes in, a panic only on a bug.
//!
//! Besides "does not panic, does not hang, does not exhaust memory", each target checks a few
//! invariants that must hold for every input: a decoded frame encodes back to the same message,
//! the E2E receivers count every frame exactly once, a log or trace the rig reads is written
//! back and read again unchanged, and an error names a line and column that exist.
//!
//! This file is compiled twice: into the `ifoc-fuzz` library the libFuzzer binaries call, and
//! (through `#[path]`) into the integration test that replays `fuzz/corpus/` on every
//! `cargo test`. It depends only on the rig's own crates.

use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{E2eReceiver, E2eStatus, Frame, MessageKind, RxStats, MAX_LEN};
use ifoc_rig::cli::campaign::{self, Campaign};
use ifoc_rig::cli::cantool::decode_frames;
use ifoc_rig::experiment::bus::BusEvent;
use ifoc_rig::experiment::scenario::{Profile, Scenario, ScenarioError};
use ifoc_rig::experiment::trace::{read_csv, write_csv};
use ifoc_rig::realtime::candump::{read_log, write_frame};
use ifoc_rig::realtime::canlog::{self, Format, Location};
use std::path::Path;
use std::sync::OnceLock;

/// The names of the targets, as in `fuzz_targets/` and `fuzz/corpus/<name>/`.
pub const TARGETS: [&str; 8] = [
    "frame",
    "scenario",
    "scenario_toml",
    "campaign",
    "candump",
    "asc",
    "blf",
    "trace_csv",
];

/// Runs the entry function of target `name` on `data`; `false` if there is no such target.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "frame" => frame(data),
        // The structure-aware target mutates differently but tests the same parser.
        "scenario" | "scenario_toml" => scenario(data),
        "campaign" => campaign(data),
        "candump" => candump(data),
        "asc" => vector_log(Format::Asc, data),
        "blf" => vector_log(Format::Blf, data),
        "trace_csv" => trace_csv(data),
        _ => return false,
    }
    true
}

/// Bytes of one frame record of [`frame`]: identifier (4, LE), length (1), payload (8), time
/// step (2, LE, in 10 µs), flags (1: bit 0 makes the record an error frame).
const FRAME_RECORD: usize = 16;

/// Frames of arbitrary identifier, length and payload, at arbitrary time steps, through the
/// codec's decoder and the E2E receivers (one per message, as a node keeps them). The decode
/// path of `rig can decode` is fuzzed through [`candump`].
pub fn frame(data: &[u8]) {
    let c = codec();
    let mut receivers: Vec<E2eReceiver> = MessageKind::ALL
        .iter()
        .map(|&k| {
            let timeout = c.layout(k).period_s().map_or(1.0, |p| 10.0 * p);
            c.receiver(k, timeout)
        })
        .collect();
    let mut checked = [0u64; 5];
    let mut now = 0.0;
    for rec in data.chunks_exact(FRAME_RECORD) {
        let mut payload = [0u8; MAX_LEN];
        payload.copy_from_slice(&rec[5..13]);
        let f = Frame {
            id: u32::from_le_bytes([rec[0], rec[1], rec[2], rec[3]]),
            len: rec[4],
            data: payload,
        };
        now += f64::from(u16::from_le_bytes([rec[13], rec[14]])) * 1e-5;
        if rec[15] & 1 != 0 {
            for r in &mut receivers {
                assert_eq!(r.report_error_frame(), E2eStatus::ErrorFrame);
            }
            continue;
        }
        assert!(f.payload().len() <= MAX_LEN);
        for (i, r) in receivers.iter_mut().enumerate() {
            if c.kind_of(f.id) == Some(r.kind()) {
                let status = r.check(&f, now);
                checked[i] += 1;
                if let E2eStatus::Lost { missed } = status {
                    assert!(missed > 0, "a loss of zero frames: {f:?}");
                }
            } else {
                r.check_timeout(now);
            }
        }
        let decoded = c.decode(&f);
        if let Ok(m) = decoded {
            // Every decoded value lies in its signal's range, so it encodes back unclamped to the
            // same message, and the stamped frame passes a fresh receiver's checks.
            let enc = c.encode(&m);
            assert!(!enc.saturated.any(), "{m:?} saturates: {:?}", enc.saturated);
            assert_eq!(c.decode(&enc.frame), Ok(m), "{f:?}");
            let mut stamped = enc.frame;
            c.sender(m.kind()).stamp(&mut stamped).expect("stamps");
            let mut rx = c.receiver(m.kind(), 1.0);
            assert_eq!(rx.check(&stamped, 0.0), E2eStatus::Ok, "{stamped:?}");
        }
    }
    for (r, n) in receivers.iter().zip(checked) {
        assert_eq!(
            frames_counted(r.stats()),
            n,
            "{:?}: {:?}",
            r.kind(),
            r.stats()
        );
    }
}

/// Frames classified by a receiver's `check` (error frames and timeouts are counted apart).
fn frames_counted(s: &RxStats) -> u64 {
    s.ok + s.wrong_crc + s.wrong_run + s.repeated_counter + s.lost + s.wrong_length + s.unknown_id
}

/// Scenario text through the scenario parser and validator.
pub fn scenario(data: &[u8]) {
    let Ok(src) = std::str::from_utf8(data) else {
        return;
    };
    match Scenario::from_str_at(src, Path::new("fuzz.toml")) {
        Ok(s) => touch_scenario(&s),
        Err(e) => check_error(&e, src),
    }
}

/// Uses what a valid scenario promises: profiles defined over the whole run.
fn touch_scenario(s: &Scenario) {
    for p in [&s.kappa, &s.speed_ref, &s.load] {
        touch_profile(p, s.duration);
    }
}

fn touch_profile(p: &Profile, duration: f64) {
    let _ = p.range();
    for k in 0..=4 {
        let _ = p.value(duration * f64::from(k) / 4.0);
    }
}

/// An error must point into the text: a line that exists and a column on it.
fn check_error(e: &ScenarioError, src: &str) {
    let _ = e.to_string();
    let lines = src.split('\n').count();
    assert!(
        (1..=lines).contains(&e.line),
        "line {} of {lines}: {e}",
        e.line
    );
    let line_chars = src
        .split('\n')
        .nth(e.line - 1)
        .map_or(0, |l| l.chars().count());
    assert!(
        (1..=line_chars + 1).contains(&e.column),
        "column {} on a line of {line_chars} characters: {e}",
        e.column
    );
}

/// The base scenario every fuzzed campaign refers to, whatever its `base` says.
fn base_scenario() -> &'static Scenario {
    static BASE: OnceLock<Scenario> = OnceLock::new();
    BASE.get_or_init(|| {
        Scenario::from_str_at(
            include_str!("../../scenarios/fig4_kappa4_ramp.toml"),
            Path::new("scenarios/fig4_kappa4_ramp.toml"),
        )
        .expect("the shipped scenario is valid")
    })
}

/// Campaign text through the campaign parser, its base resolved to a shipped scenario (or
/// missing, when the base's file name starts with `missing`), and the first cases applied.
pub fn campaign(data: &[u8]) {
    let Ok(src) = std::str::from_utf8(data) else {
        return;
    };
    let parsed = Campaign::from_str_at(src, Path::new("campaigns/fuzz.toml"), |p| {
        let missing = p
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with("missing"));
        (!missing).then(|| Ok(base_scenario().clone()))
    });
    match parsed {
        Ok(c) => {
            assert!(!c.is_empty());
            for case in c.cases().take(16) {
                let s = campaign::apply(&c.base, &case);
                touch_scenario(&s);
            }
        }
        Err(e) => check_error(&e, src),
    }
}

/// A candump log through the log reader and `rig can decode`'s decoding; every data frame read
/// is written back in candump format and read again unchanged.
pub fn candump(data: &[u8]) {
    let Ok(frames) = read_log(data) else {
        return;
    };
    for json in [true, false] {
        let mut lines = 0;
        let _ = decode_frames(&frames, json, |_| lines += 1);
        assert_eq!(lines, frames.len());
    }
    for lf in &frames {
        if let BusEvent::Frame(f) = lf.event {
            let mut buf = Vec::new();
            write_frame(&mut buf, lf.t_us, "vcan0", &f).expect("a frame read is writable");
            let back = read_log(&buf[..]).expect("a written line reads back");
            assert_eq!(back.len(), 1);
            assert_eq!(back[0].event, lf.event, "{}", String::from_utf8_lossy(&buf));
            assert_eq!(back[0].t_us, lf.t_us);
        }
    }
}

/// An ASC or BLF log through its reader: an error names a line or offset inside the input;
/// the records read are written back in the same format and read again unchanged (times to
/// the µs, the resolution the writers keep; an error frame's direction, which neither format
/// writes, apart), and `rig can decode`'s selection of them decodes.
pub fn vector_log(format: Format, data: &[u8]) {
    let log = canlog::read(format, data);
    if let Some(e) = &log.error {
        match e.at {
            Location::Line(l) => {
                assert!(
                    (1..=data.split(|b| *b == b'\n').count()).contains(&l),
                    "{e}"
                )
            }
            Location::Offset(o) => assert!(o <= data.len() as u64, "{e}"),
        }
    }
    let mut buf = std::io::Cursor::new(Vec::new());
    let written = canlog::write(format, &log.records, &mut buf).expect("writes to memory");
    assert_eq!(written.frames, log.records.len() as u64);
    let back = canlog::read(format, buf.get_ref());
    assert_eq!(
        back.error,
        None,
        "{}",
        String::from_utf8_lossy(buf.get_ref())
    );
    assert_eq!(back.records.len(), log.records.len());
    for (a, b) in log.records.iter().zip(&back.records) {
        assert_eq!(a.frame, b.frame);
        assert_eq!(a.channel, b.channel);
        assert_eq!(a.t_ns / 1000, b.t_ns / 1000, "{a:?} {b:?}");
        if !matches!(a.frame, canlog::Frame::Error { .. }) {
            assert_eq!(a.dir, b.dir);
        }
    }
    let (frames, _) = ifoc_rig::cli::canconvert::rig_frames(&log);
    let mut lines = 0;
    let _ = decode_frames(&frames, true, |_| lines += 1);
    assert_eq!(lines, frames.len());
}

/// Trace CSV text through the trace reader; what it reads is written and read back unchanged.
pub fn trace_csv(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(rows) = read_csv(text) else {
        return;
    };
    let mut buf = Vec::new();
    write_csv(&rows, &mut buf).expect("writes to memory");
    let back = read_csv(std::str::from_utf8(&buf).expect("UTF-8")).expect("reads back");
    assert_eq!(back.len(), rows.len());
    for (a, b) in rows.iter().zip(&back) {
        let (a, b) = (row_values(a), row_values(b));
        for (x, y) in a.iter().zip(&b) {
            assert!(
                x == y || (x.is_nan() && y.is_nan()),
                "{a:?} read back as {b:?}"
            );
        }
    }
}

fn row_values(r: &ifoc_rig::experiment::trace::TraceRow) -> [f64; 14] {
    [
        r.t,
        r.x1,
        r.x2,
        r.w,
        r.w_ref,
        r.speed_error,
        r.integral,
        r.u1,
        r.u2,
        r.u3,
        r.t_m,
        r.t_e,
        r.kappa,
        r.r,
    ]
}
