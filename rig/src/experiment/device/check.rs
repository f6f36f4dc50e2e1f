//! A device's traffic checked against its profile, frame by frame: what `rig bench check`
//! reports of a live bus, without transmitting.
//!
//! For each message of the profile: is it there, at its period (no gap longer than its
//! timeout), with the DBC's length, an alive counter that steps by one, a valid checksum, and
//! every signal inside the DBC's `[min|max]` and the quantities inside the profile's limits.
//! Each is a verdict with the figures behind it; the profile passes only if every verdict does.

use super::profile::{DeviceProfile, Direction};
use serde::Serialize;

/// One check and its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Verdict {
    /// The message it is about.
    pub message: String,
    /// What was checked: `present`, `period`, `length`, `counter`, `checksum`, `range`,
    /// `limits` for a message from the device; `free` (nobody else sends it) for one to it.
    pub check: &'static str,
    /// Whether it held.
    pub passed: bool,
    /// The figures, in words.
    pub detail: String,
}

#[derive(Debug, Clone, Default)]
struct Seen {
    frames: u64,
    first: Option<f64>,
    last: Option<f64>,
    longest_gap: f64,
    wrong_length: u64,
    counter_prev: Option<u64>,
    counter_checked: u64,
    counter_jumps: u64,
    counter_repeats: u64,
    checksum_checked: u64,
    checksum_bad: u64,
    out_of_range: Vec<(String, u64, f64)>,
    beyond_limits: Vec<(&'static str, u64, f64)>,
}

/// The traffic of one device on one bus, as it is read.
#[derive(Debug, Clone)]
pub struct TrafficCheck<'a> {
    profile: &'a DeviceProfile,
    seen: Vec<Seen>,
    /// Frames whose identifier is none of the profile's messages.
    pub other_frames: u64,
    start: Option<f64>,
    end: f64,
}

fn bump<T: PartialEq + Clone>(list: &mut Vec<(T, u64, f64)>, key: T, value: f64) {
    match list.iter_mut().find(|(k, _, _)| *k == key) {
        Some((_, n, worst)) => {
            *n += 1;
            if value.abs() > worst.abs() {
                *worst = value;
            }
        }
        None => list.push((key, 1, value)),
    }
}

impl<'a> TrafficCheck<'a> {
    /// An empty check of `profile`'s messages.
    pub fn new(profile: &'a DeviceProfile) -> Self {
        TrafficCheck {
            profile,
            seen: vec![Seen::default(); profile.messages.len()],
            other_frames: 0,
            start: None,
            end: 0.0,
        }
    }

    /// The listening began at `t` (s): a message's first gap counts from here.
    pub fn started(&mut self, t: f64) {
        self.start = Some(t);
        self.end = t;
    }

    /// A frame read at `t` (s).
    pub fn frame(&mut self, t: f64, id: u32, extended: bool, data: &[u8]) {
        self.end = self.end.max(t);
        let p = self.profile;
        let Some(k) = p.messages.iter().position(|m| {
            p.dbc.messages[m.message].id == id && p.dbc.messages[m.message].extended == extended
        }) else {
            self.other_frames += 1;
            return;
        };
        let dm = &p.messages[k];
        let msg = &p.dbc.messages[dm.message];
        let s = &mut self.seen[k];
        s.frames += 1;
        let since = s.last.or(self.start).or(s.first);
        if let Some(prev) = since {
            s.longest_gap = s.longest_gap.max(t - prev);
        }
        s.first.get_or_insert(t);
        s.last = Some(t);
        let whole = match ifoc_protocol::dbc::DbcFrame::from_payload(id, extended, data) {
            Some(f) if f.len == msg.len => f,
            _ => {
                s.wrong_length += 1;
                return;
            }
        };
        if let Some(c) = &dm.checksum {
            s.checksum_checked += 1;
            if !whole.checksum_ok(c.kind.algorithm(), &c.data_id, c.byte) {
                s.checksum_bad += 1;
            }
        }
        let frame = whole.data;
        if let Some(ci) = dm.counter {
            let sig = &msg.signals[ci];
            let v = sig.raw_bits(&frame);
            if let Some(prev) = s.counter_prev {
                s.counter_checked += 1;
                let modulo = 1u64 << sig.size;
                if v == prev {
                    s.counter_repeats += 1;
                } else if v != (prev + 1) % modulo {
                    s.counter_jumps += 1;
                }
            }
            s.counter_prev = Some(v);
        }
        for (sig, v) in msg.decode(&frame) {
            if sig.min < sig.max && !(sig.min..=sig.max).contains(&v) {
                bump(&mut s.out_of_range, sig.name.clone(), v);
            }
        }
        let l = &p.limits;
        for (name, q, limit) in [
            ("slip", &p.slip, l.slip),
            ("i_d", &p.i_d, l.i_d),
            ("i_q", &p.i_q, l.i_q),
            ("speed", &p.speed, l.speed),
        ] {
            if q.at.message != dm.message {
                continue;
            }
            let sig = &msg.signals[q.at.signal];
            if !msg.is_present(sig, &frame) {
                continue;
            }
            let v = sig.decode(&frame) * q.to_rig;
            // NaN is beyond every limit.
            if v.is_nan() || v.abs() > limit {
                bump(&mut s.beyond_limits, name, v);
            }
        }
    }

    /// The listening ended at `t` (s): a message's last gap counts to here.
    pub fn ended(&mut self, t: f64) {
        self.end = self.end.max(t);
        for s in &mut self.seen {
            if let Some(last) = s.last.or(self.start) {
                s.longest_gap = s.longest_gap.max(self.end - last);
            }
        }
    }

    /// Every verdict, message by message.
    pub fn verdicts(&self) -> Vec<Verdict> {
        let p = self.profile;
        let listened = self.end - self.start.unwrap_or(self.end);
        let mut out = Vec::new();
        for (dm, s) in p.messages.iter().zip(&self.seen) {
            let msg = &p.dbc.messages[dm.message];
            let name = &msg.name;
            let mut v = |check: &'static str, passed: bool, detail: String| {
                out.push(Verdict {
                    message: name.clone(),
                    check,
                    passed,
                    detail,
                })
            };
            let id = if msg.extended {
                format!("{:08X} (29-bit)", msg.id)
            } else {
                format!("{:03X}", msg.id)
            };
            if dm.direction == Direction::ToDevice {
                // The rig's to send: nobody else may be sending it.
                v(
                    "free",
                    s.frames == 0,
                    if s.frames == 0 {
                        format!("no other node sends id {id} ({listened:.3} s): the rig can")
                    } else {
                        format!("another node sends id {id} ({} frames in {listened:.3} s): armed, the rig would be a second sender on it", s.frames)
                    },
                );
                continue;
            }
            v(
                "present",
                s.frames > 0,
                format!("{} frames of id {id} in {listened:.3} s", s.frames),
            );
            if s.frames == 0 {
                continue;
            }
            let span = s.last.unwrap_or(0.0) - s.first.unwrap_or(0.0);
            let mean = if s.frames > 1 {
                span / (s.frames - 1) as f64
            } else {
                f64::NAN
            };
            // The period: within a fifth of the profile's, and, for a message the rig waits
            // for, no gap as long as its timeout.
            let mean_ok = (mean - dm.period).abs() <= 0.2 * dm.period;
            let gap_ok = dm.timeout.is_none_or(|t| s.longest_gap < t);
            v(
                "period",
                mean_ok && gap_ok,
                format!(
                    "mean {:.3} ms against {:.3} ms; longest gap {:.3} ms{}",
                    mean * 1e3,
                    dm.period * 1e3,
                    s.longest_gap * 1e3,
                    dm.timeout
                        .map(|t| format!(" (timeout {:.3} ms)", t * 1e3))
                        .unwrap_or_default()
                ),
            );
            v(
                "length",
                s.wrong_length == 0,
                format!(
                    "{} of {} frames not {} bytes",
                    s.wrong_length, s.frames, msg.len
                ),
            );
            if dm.counter.is_some() {
                v(
                    "counter",
                    s.counter_jumps == 0 && s.counter_repeats == 0 && s.counter_checked > 0,
                    format!(
                        "{} steps checked: {} jumps, {} repeats",
                        s.counter_checked, s.counter_jumps, s.counter_repeats
                    ),
                );
            }
            if let Some(c) = &dm.checksum {
                v(
                    "checksum",
                    s.checksum_bad == 0 && s.checksum_checked > 0,
                    format!(
                        "{} of {} frames with a wrong {:?} checksum",
                        s.checksum_bad, s.checksum_checked, c.kind
                    ),
                );
            }
            v(
                "range",
                s.out_of_range.is_empty(),
                if s.out_of_range.is_empty() {
                    "every signal within the DBC's [min|max]".into()
                } else {
                    s.out_of_range
                        .iter()
                        .map(|(n, k, w)| format!("{n}: {k} frames outside, worst {w}"))
                        .collect::<Vec<_>>()
                        .join("; ")
                },
            );
            let carries = [
                ("slip", &p.slip),
                ("i_d", &p.i_d),
                ("i_q", &p.i_q),
                ("speed", &p.speed),
            ]
            .into_iter()
            .filter(|(_, q)| q.at.message == dm.message)
            .map(|(n, _)| n)
            .collect::<Vec<_>>();
            if !carries.is_empty() {
                v(
                    "limits",
                    s.beyond_limits.is_empty(),
                    if s.beyond_limits.is_empty() {
                        format!("{} within the profile's limits", carries.join(", "))
                    } else {
                        s.beyond_limits
                            .iter()
                            .map(|(n, k, w)| format!("{n}: {k} frames beyond, worst {w}"))
                            .collect::<Vec<_>>()
                            .join("; ")
                    },
                );
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn profile() -> DeviceProfile {
        DeviceProfile::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/example_inverter.toml"),
        )
        .unwrap()
    }

    /// A status frame of the example inverter as the device would send it: page, counter,
    /// speed (rpm), state, and the sum8 checksum.
    fn status(p: &DeviceProfile, n: u64, rpm: f64, page: u64) -> (u32, Vec<u8>) {
        let m = p.dbc.message("INV_Status").unwrap();
        let mut d = [0u8; 8];
        m.signal("INV_Page").unwrap().put_raw(page, &mut d);
        m.signal("INV_StatusCounter")
            .unwrap()
            .put_raw(n % 16, &mut d);
        if page == 0 {
            m.signal("INV_SpeedRpm")
                .unwrap()
                .encode(rpm, &mut d)
                .unwrap();
            m.signal("INV_State").unwrap().put_raw(2, &mut d);
        } else {
            m.signal("INV_DcLink")
                .unwrap()
                .encode(560.0, &mut d)
                .unwrap();
            m.signal("INV_Temp").unwrap().encode(35.0, &mut d).unwrap();
        }
        d[7] = d[..7].iter().fold(0u8, |a, b| a.wrapping_add(*b));
        (m.id, d.to_vec())
    }

    fn run(p: &DeviceProfile, frames: impl Iterator<Item = (f64, u32, Vec<u8>)>) -> Vec<Verdict> {
        let mut c = TrafficCheck::new(p);
        c.started(0.0);
        let mut end = 0.0;
        for (t, id, d) in frames {
            c.frame(t, id, true, &d);
            end = t;
        }
        c.ended(end + 0.0005);
        c.verdicts()
    }

    fn verdict<'v>(vs: &'v [Verdict], message: &str, check: &str) -> &'v Verdict {
        vs.iter()
            .find(|v| v.message == message && v.check == check)
            .unwrap_or_else(|| panic!("no verdict {message} {check}: {vs:?}"))
    }

    #[test]
    fn a_device_that_keeps_its_profile_passes_every_check_of_its_messages() {
        let p = profile();
        let vs = run(
            &p,
            (0..1000).map(|n| {
                let (id, d) = status(&p, n, 955.0, n % 2);
                (n as f64 * 1e-3, id, d)
            }),
        );
        for check in [
            "present", "period", "length", "counter", "checksum", "range", "limits",
        ] {
            let v = verdict(&vs, "INV_Status", check);
            assert!(v.passed, "{v:?}");
        }
        // The command message is not on the bus: the rig may send it.
        let cmd = verdict(&vs, "INV_Cmd", "free");
        assert!(
            cmd.passed
                && cmd
                    .detail
                    .starts_with("no other node sends id 0CF20A01 (29-bit)"),
            "{cmd:?}"
        );
        assert_eq!(vs.iter().filter(|v| v.message == "INV_Cmd").count(), 1);
    }

    #[test]
    fn each_fault_of_the_traffic_fails_its_own_check() {
        let p = profile();
        let good = |n: u64| {
            let (id, d) = status(&p, n, 955.0, n % 2);
            (n as f64 * 1e-3, id, d)
        };
        // A checksum broken in one frame.
        let vs = run(
            &p,
            (0..100).map(|n| {
                let mut f = good(n);
                if n == 50 {
                    f.2[7] ^= 1;
                }
                f
            }),
        );
        let v = verdict(&vs, "INV_Status", "checksum");
        assert!(!v.passed && v.detail.starts_with("1 of 100"), "{v:?}");
        assert!(verdict(&vs, "INV_Status", "counter").passed);
        // A frame lost: the counter jumps once.
        let vs = run(&p, (0..100).filter(|&n| n != 40).map(good));
        let v = verdict(&vs, "INV_Status", "counter");
        assert!(
            !v.passed && v.detail.contains("1 jumps, 0 repeats"),
            "{v:?}"
        );
        // Silent for 30 ms: beyond the 20 ms timeout.
        let vs = run(&p, (0..100).filter(|n| !(40..70).contains(n)).map(good));
        let v = verdict(&vs, "INV_Status", "period");
        assert!(
            !v.passed && v.detail.contains("longest gap 31.000 ms"),
            "{v:?}"
        );
        // A speed beyond the profile's 400 rad/s (4 000 rpm is 419 rad/s).
        let vs = run(
            &p,
            (0..100).map(|n| {
                let (id, d) = status(&p, n, if n == 10 { 4000.0 } else { 955.0 }, n % 2);
                (n as f64 * 1e-3, id, d)
            }),
        );
        let v = verdict(&vs, "INV_Status", "limits");
        assert!(
            !v.passed && v.detail.starts_with("speed: 1 frames beyond, worst 418.8"),
            "{v:?}"
        );
        // Short frames.
        let vs = run(
            &p,
            (0..100).map(|n| {
                let mut f = good(n);
                f.2.truncate(6);
                f
            }),
        );
        assert!(!verdict(&vs, "INV_Status", "length").passed);
        // Another node already sends the command the rig would send.
        let cmd = p.dbc.message("INV_Cmd").unwrap();
        let vs = run(&p, (0..100).map(good).chain([(0.1, cmd.id, vec![0; 8])]));
        let v = verdict(&vs, "INV_Cmd", "free");
        assert!(
            !v.passed && v.detail.contains("would be a second sender"),
            "{v:?}"
        );
    }
}
