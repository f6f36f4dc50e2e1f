//! The fault model: what the scenario's bus faults do to each frame, as a pure function of the
//! run's time and the frame, and the frames and error frames they put on the bus themselves.
//! The in-process bus ([`crate::experiment::bus::inproc`]) and `rig gateway` ([`crate::realtime::gateway`]) both put
//! every frame through one [`FaultModel`] and take its injections, so the same fault gives the
//! same frames in every mode.
//!
//! A fault acts on frames sent in `[at, at + duration)`. Its `target` names a message of the
//! DBC (`CurrentCommand`, `SpeedFeedback`, `ControllerStatus`, `PlantStatus`; or the aliases
//! `command`, `feedback` and `status`, the last for both status messages) or, for the signal
//! kinds, one signal (`SpeedFeedback.Speed`, or `Speed` where the name is unique). The rig's
//! own `RigControl` is no target: it starts and stops the run. `kill_process` is not a bus
//! fault: the rig carries it out.
//!
//! | kind | what the receivers get |
//! |---|---|
//! | `drop_frames` | nothing of the target |
//! | `delay_frames` | the target `delay` s late |
//! | `corrupt_crc` | the target with a wrong CRC |
//! | `repeat_counter` | the target's last frame before the window, again (same counter, valid CRC) |
//! | `bus_off` | nothing at all |
//! | `frozen` | the target's last payload before the window, with a fresh counter and CRC (what E2E cannot see: a frozen sensor) |
//! | `signal_offset`, `signal_gain`, `signal_stuck` | the target signal plus `offset`, times `gain`, or at `value`, re-encoded (rounded and clamped to its range) with a valid CRC |
//! | `random_loss` | each target frame lost with probability `probability` |
//! | `jitter` | each target frame late by a delay uniform in `[0, jitter)` s |
//! | `wrong_length` | the target with `len` bytes (the rest cut off) |
//! | `babbling` | also a flood of `rate` frames/s at `id` (or at the target's id), 8 zero bytes, which wins arbitration over every higher id (with a `[bus] bitrate`) |
//! | `error_frames` | also `rate` error frames/s (a protocol error, stuff bit), each taking the bus for an error frame's time |
//!
//! Random kinds are reproducible and independent of the order frames of different messages
//! arrive in and of the clock the window is judged on: a target frame draws from a hash of
//! (`seed`, the fault's position, the frame's alive counter unwrapped over the run), so sim and
//! the gateway lose and delay the same frames.

use crate::experiment::scenario::{Fault, FaultKind, FaultTarget, Target};
use ifoc_protocol::{Codec, Frame};
use serde::{Deserialize, Serialize};

/// What the faults did to the traffic.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct BusCounters {
    /// Frames offered to the bus by the nodes.
    pub sent: u64,
    /// Frames dropped by a fault.
    pub dropped: u64,
    /// Frames made invalid by a fault (CRC corrupted, or replaced by the previous frame).
    pub corrupted: u64,
    /// Frames altered into other valid-looking frames (frozen payload, a manipulated signal,
    /// a wrong length).
    #[serde(default)]
    pub altered: u64,
    /// Frames delayed by a fault.
    pub delayed: u64,
    /// Frames a babbling fault put on the bus.
    #[serde(default)]
    pub injected: u64,
    /// Error frames a fault put on the bus.
    #[serde(default)]
    pub error_frames: u64,
}

/// What becomes of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Not delivered.
    Drop,
    /// Delivered at `at` (s, run time; the send time unless delayed), as `frame`.
    Deliver {
        /// When.
        at: f64,
        /// What (the frame sent, or what a fault made of it).
        frame: Frame,
    },
}

/// Something a fault puts on the bus by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Injection {
    /// A babbling node's frame.
    Frame(Frame),
    /// An error frame.
    ErrorFrame,
}

/// The kernel's error class of the injected error frames: a protocol violation
/// (`CAN_ERR_PROT`), a bit-stuffing error (`CAN_ERR_PROT_STUFF` in byte 2).
pub const ERROR_FRAME_CLASS: u32 = 0x0000_0008;

/// Whether a scenario fault acts on the bus (everything but `kill_process`).
pub fn is_bus_fault(f: &Fault) -> bool {
    f.kind != FaultKind::KillProcess
}

/// A uniform number in `[0, 1)` for the `k`-th draw of fault `index` under `seed`
/// (SplitMix64 of the three).
fn draw(seed: u64, index: usize, k: u64) -> f64 {
    let mut z = seed
        ^ (index as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)
        ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// One fault, resolved.
#[derive(Debug, Clone)]
struct Active {
    fault: Fault,
    target: Option<Target>,
    /// The random kinds' draw index: the target frame's alive counter, unwrapped over every
    /// target frame seen (inside the window or not), and the last counter seen.
    seq: u64,
    last_counter: Option<u8>,
    /// `frozen`: the payload it repeats; `repeat_counter`: the frame it repeats.
    held: Option<Frame>,
    /// The next injection's time (`babbling`, `error_frames`), and how many so far.
    next: Option<f64>,
    injected: u64,
}

impl Active {
    fn end(&self) -> f64 {
        self.fault.at + self.fault.duration.unwrap_or(0.0)
    }

    fn inside(&self, now: f64) -> bool {
        now >= self.fault.at && now < self.end()
    }
}

/// The scenario's bus faults, applied frame by frame.
#[derive(Debug, Clone)]
pub struct FaultModel {
    active: Vec<Active>,
    codec: Codec,
    run: u32,
    counters: BusCounters,
}

impl FaultModel {
    /// The model of `faults` (their bus kinds; a `kill_process` is ignored here) for the run
    /// identity `run` (under which altered frames get a valid CRC). A bus fault's target is a
    /// message or signal (the scenario's checks refuse a process before a model is built).
    pub fn new(faults: &[Fault], run: u32) -> Self {
        let active = faults
            .iter()
            .filter(|f| is_bus_fault(f))
            .map(|f| Active {
                target: f.target.as_ref().and_then(FaultTarget::bus),
                seq: 0,
                last_counter: None,
                held: None,
                next: matches!(f.kind, FaultKind::Babbling | FaultKind::ErrorFrames)
                    .then_some(f.at),
                injected: 0,
                fault: f.clone(),
            })
            .collect();
        FaultModel {
            active,
            codec: ifoc_protocol::bundled_codec().clone(),
            run,
            counters: BusCounters::default(),
        }
    }

    /// Whether any bus fault is configured.
    pub fn is_empty(&self) -> bool {
        self.active.is_empty()
    }

    /// What happens to `frame`, sent at run time `now` (s).
    pub fn apply(&mut self, now: f64, frame: &Frame) -> Verdict {
        self.counters.sent += 1;
        if self.active.is_empty() {
            return Verdict::Deliver {
                at: now,
                frame: *frame,
            };
        }
        let mut out = *frame;
        let mut at = now;
        let run = self.run;
        for (index, a) in self.active.iter_mut().enumerate() {
            let hits = a
                .target
                .as_ref()
                .is_none_or(|t| t.hits(&self.codec, frame.id));
            if hits && matches!(a.fault.kind, FaultKind::RandomLoss | FaultKind::Jitter) {
                // The frame's identity for the draw: its alive counter, unwrapped. The same
                // frame has the same one in every mode, whatever clock the window is judged
                // on, so sim and the gateway lose and delay the same frames.
                if let Some(kind) = self.codec.kind_of(frame.id) {
                    let c = self.codec.layout(kind).counter();
                    let modulus = (c.raw_max() + 1) as u8;
                    let n = (c.read(frame) as u8) % modulus;
                    a.seq += a
                        .last_counter
                        .map_or(u64::from(n), |l| u64::from((n + modulus - l) % modulus));
                    a.last_counter = Some(n);
                }
            }
            if !a.inside(now) {
                // Before its window, `repeat_counter` and `frozen` remember what they repeat.
                if hits
                    && now < a.fault.at
                    && matches!(a.fault.kind, FaultKind::RepeatCounter | FaultKind::Frozen)
                {
                    a.held = Some(*frame);
                }
                continue;
            }
            if !hits {
                continue;
            }
            let f = &a.fault;
            match f.kind {
                FaultKind::BusOff | FaultKind::DropFrames => {
                    self.counters.dropped += 1;
                    return Verdict::Drop;
                }
                FaultKind::RandomLoss => {
                    let u = draw(f.seed.unwrap_or(0), index, a.seq);
                    if u < f.probability.unwrap_or(0.0) {
                        self.counters.dropped += 1;
                        return Verdict::Drop;
                    }
                }
                FaultKind::CorruptCrc => {
                    ifoc_protocol::corrupt_crc(&mut out, 0x5A);
                    self.counters.corrupted += 1;
                }
                FaultKind::RepeatCounter => {
                    // The frame from before the window again: valid CRC, the same alive counter.
                    if let Some(prev) = a.held {
                        out = prev;
                        self.counters.corrupted += 1;
                    }
                }
                FaultKind::Frozen => {
                    // The payload from before the window (or the window's first), with this
                    // frame's counter and a valid CRC.
                    let held = *a.held.get_or_insert(out);
                    if let Some(kind) = self.codec.kind_of(out.id) {
                        let counter = self.codec.layout(kind).counter();
                        let c = counter.read(&out);
                        out = Frame { id: out.id, ..held };
                        counter.write(&mut out, c);
                        ifoc_protocol::restamp_crc(&mut out, run);
                        self.counters.altered += 1;
                    }
                }
                FaultKind::SignalOffset | FaultKind::SignalGain | FaultKind::SignalStuck => {
                    if let Some(Target::Signal(_, g)) = a.target {
                        if usize::from(out.len) == 8 {
                            let v = g.read(&out);
                            let v = match f.kind {
                                FaultKind::SignalOffset => v + f.offset.unwrap_or(0.0),
                                FaultKind::SignalGain => v * f.gain.unwrap_or(1.0),
                                _ => f.value.unwrap_or(v),
                            };
                            g.write(&mut out, v);
                            ifoc_protocol::restamp_crc(&mut out, run);
                            self.counters.altered += 1;
                        }
                    }
                }
                FaultKind::WrongLength => {
                    out.truncate(f.len.unwrap_or(8));
                    self.counters.altered += 1;
                }
                FaultKind::DelayFrames => {
                    at += f.delay.unwrap_or(0.0);
                    self.counters.delayed += 1;
                }
                FaultKind::Jitter => {
                    let u = draw(f.seed.unwrap_or(0), index, a.seq);
                    at += u * f.jitter.unwrap_or(0.0);
                    self.counters.delayed += 1;
                }
                FaultKind::Babbling | FaultKind::ErrorFrames | FaultKind::KillProcess => {}
            }
        }
        Verdict::Deliver { at, frame: out }
    }

    /// When the next injection is due (s, run time), if any fault still has one to make.
    #[inline]
    pub fn next_injection(&self) -> Option<f64> {
        self.active
            .iter()
            .filter_map(|a| a.next)
            .fold(None, |m, t| Some(m.map_or(t, |m: f64| m.min(t))))
    }

    /// The next injection due at or before `now`: its time and what it is.
    pub fn take_injection(&mut self, now: f64) -> Option<(f64, Injection)> {
        let (i, t) = self
            .active
            .iter()
            .enumerate()
            .filter_map(|(i, a)| a.next.map(|t| (i, t)))
            .filter(|&(_, t)| t <= now)
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        let a = &mut self.active[i];
        a.injected += 1;
        let rate = a.fault.rate.unwrap_or(1.0);
        let next = a.fault.at + a.injected as f64 / rate;
        a.next = (next < a.end()).then_some(next);
        let what = match a.fault.kind {
            FaultKind::ErrorFrames => {
                self.counters.error_frames += 1;
                Injection::ErrorFrame
            }
            _ => {
                self.counters.injected += 1;
                let id = a
                    .fault
                    .id
                    .or_else(|| a.target.and_then(|t| t.message()).map(|k| self.codec.id(k)))
                    .unwrap_or(0);
                Injection::Frame(Frame::new(id, [0; 8]))
            }
        };
        Some((t, what))
    }

    /// The counters so far.
    pub fn counters(&self) -> BusCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::scenario::parse_target;
    use ifoc_protocol::MessageKind;
    use ifoc_protocol::{crc_matches, Message, SpeedFeedback};

    fn fault(kind: FaultKind, target: Option<&str>, at: f64, duration: f64) -> Fault {
        let mut f = Fault::new(kind, target, at, Some(duration));
        if kind == FaultKind::DelayFrames {
            f.delay = Some(0.25);
        }
        f
    }

    /// A valid feedback frame of run `run` with counter `n`, speed `w`.
    fn feedback(run: u32, n: u8, w: f64) -> Frame {
        let c = ifoc_protocol::bundled_codec();
        let mut f = c
            .encode(&Message::SpeedFeedback(SpeedFeedback {
                speed: w,
                plant_time: 0.001 * f64::from(n),
                cmd_echo: 0,
            }))
            .frame;
        let mut tx = c.sender(MessageKind::SpeedFeedback).for_run(run);
        for _ in 0..n {
            tx.stamp(&mut f.clone()).unwrap();
        }
        tx.stamp(&mut f).unwrap();
        f
    }

    fn speed_of(f: &Frame) -> f64 {
        match ifoc_protocol::bundled_codec().decode(f).unwrap() {
            Message::SpeedFeedback(fb) => fb.speed,
            m => panic!("{m:?}"),
        }
    }

    fn counter_of(f: &Frame) -> f64 {
        ifoc_protocol::bundled_codec()
            .layout(MessageKind::SpeedFeedback)
            .counter()
            .read(f)
    }

    #[test]
    fn each_kind_acts_on_its_target_inside_its_window_only() {
        let c = ifoc_protocol::bundled_codec();
        let cmd = Frame::new(c.id(MessageKind::CurrentCommand), [1; 8]);
        let fb = Frame::new(c.id(MessageKind::SpeedFeedback), [2; 8]);
        let mut m = FaultModel::new(
            &[
                fault(FaultKind::DropFrames, Some("command"), 1.0, 0.5),
                fault(FaultKind::CorruptCrc, Some("feedback"), 2.0, 0.5),
                fault(FaultKind::DelayFrames, Some("CurrentCommand"), 3.0, 0.5),
                fault(FaultKind::RepeatCounter, Some("SpeedFeedback"), 4.0, 0.5),
                fault(FaultKind::BusOff, None, 5.0, 0.5),
                Fault::new(FaultKind::KillProcess, Some("plant"), 0.0, None),
            ],
            0,
        );
        let deliver = |at: f64, frame: Frame| Verdict::Deliver { at, frame };
        assert_eq!(
            m.apply(0.5, &cmd),
            deliver(0.5, cmd),
            "a kill is no bus fault"
        );
        assert_eq!(m.apply(1.0, &cmd), Verdict::Drop);
        assert_eq!(m.apply(1.2, &fb), deliver(1.2, fb), "not its target");
        assert_eq!(
            m.apply(1.5, &cmd),
            deliver(1.5, cmd),
            "the window is half-open"
        );
        let mut bad = fb;
        bad.data[7] ^= 0x5A;
        assert_eq!(m.apply(2.1, &fb), deliver(2.1, bad));
        assert_eq!(m.apply(3.0, &cmd), deliver(3.25, cmd));
        let fb_new = Frame::new(fb.id, [3; 8]);
        assert_eq!(m.apply(3.9, &fb), deliver(3.9, fb));
        assert_eq!(
            m.apply(4.1, &fb_new),
            deliver(4.1, fb),
            "the frame from before the window"
        );
        assert_eq!(m.apply(4.6, &fb_new), deliver(4.6, fb_new));
        assert_eq!(m.apply(5.2, &fb), Verdict::Drop);
        assert_eq!(m.apply(5.2, &cmd), Verdict::Drop);
        assert_eq!(
            m.counters(),
            BusCounters {
                sent: 11,
                dropped: 3,
                corrupted: 2,
                delayed: 1,
                ..BusCounters::default()
            }
        );
    }

    #[test]
    fn targets_resolve_by_dbc_name_and_bad_names_say_what_exists() {
        assert_eq!(
            parse_target("SpeedFeedback").unwrap().message(),
            Some(MessageKind::SpeedFeedback)
        );
        assert_eq!(
            parse_target("feedback").unwrap(),
            parse_target("SpeedFeedback").unwrap()
        );
        let Target::Signal(k, g) = parse_target("SpeedFeedback.Speed").unwrap() else {
            panic!()
        };
        assert_eq!((k, g.name()), (MessageKind::SpeedFeedback, "Speed"));
        assert_eq!(
            parse_target("Speed").unwrap(),
            parse_target("SpeedFeedback.Speed").unwrap(),
            "a unique signal name alone"
        );
        let e = parse_target("State").unwrap_err();
        assert!(e.contains("ControllerStatus and PlantStatus"), "{e}");
        let e = parse_target("SpeedFeedback.Sped").unwrap_err();
        assert!(e.contains("PlantTime"), "{e}");
        let e = parse_target("Feedback").unwrap_err();
        assert!(e.contains("SpeedFeedback"), "{e}");
        assert!(parse_target("RigControl")
            .unwrap_err()
            .contains("rig's own"));
        assert!(parse_target("RigControl.Command").is_err());
    }

    #[test]
    fn a_frozen_sensor_and_a_manipulated_signal_pass_every_e2e_check() {
        let run = 0xBEEF;
        let mut m = FaultModel::new(
            &[
                fault(FaultKind::Frozen, Some("feedback"), 1.0, 1.0),
                Fault {
                    offset: Some(5.0),
                    ..fault(
                        FaultKind::SignalOffset,
                        Some("SpeedFeedback.Speed"),
                        3.0,
                        1.0,
                    )
                },
                Fault {
                    gain: Some(0.5),
                    ..fault(FaultKind::SignalGain, Some("Speed"), 5.0, 1.0)
                },
                Fault {
                    value: Some(-3.25),
                    ..fault(FaultKind::SignalStuck, Some("Speed"), 7.0, 1.0)
                },
            ],
            run,
        );
        let c = ifoc_protocol::bundled_codec();
        let mut rx = c.receiver(MessageKind::SpeedFeedback, 10.0).for_run(run);
        let times = [0.5, 1.1, 1.5, 2.5, 3.5, 5.5, 7.5];
        let mut got = Vec::new();
        for (n, &t) in times.iter().enumerate() {
            let sent = feedback(run, n as u8, 100.0 + n as f64);
            let Verdict::Deliver { frame, .. } = m.apply(t, &sent) else {
                panic!()
            };
            assert!(crc_matches(&frame, run), "a valid CRC at {t}");
            assert!(rx.check(&frame, t).is_accepted(), "accepted at {t}");
            assert_eq!(
                counter_of(&frame),
                counter_of(&sent),
                "the counter is fresh"
            );
            got.push(speed_of(&frame));
        }
        // Frozen at the frame before the window (100), then free, then offset, gain, stuck.
        let want = [100.0, 100.0, 100.0, 103.0, 109.0, 52.5, -3.25];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-9, "{got:?}");
        }
        assert_eq!(m.counters().altered, 5);
    }

    #[test]
    fn random_loss_and_jitter_are_seeded_and_do_not_depend_on_other_traffic() {
        let c = ifoc_protocol::bundled_codec();
        let fb = Frame::new(c.id(MessageKind::SpeedFeedback), [2; 8]);
        let cmd = Frame::new(c.id(MessageKind::CurrentCommand), [1; 8]);
        let faults = |seed| {
            [
                Fault {
                    probability: Some(0.3),
                    seed: Some(seed),
                    ..fault(FaultKind::RandomLoss, Some("feedback"), 0.0, 10.0)
                },
                Fault {
                    jitter: Some(0.002),
                    seed: Some(seed),
                    ..fault(FaultKind::Jitter, Some("command"), 0.0, 10.0)
                },
            ]
        };
        // Frames carry their alive counter, as the nodes send them.
        let numbered = |f: Frame, k: u64| {
            let mut f = f;
            let kind = c.kind_of(f.id).unwrap();
            c.layout(kind).counter().write(&mut f, (k % 16) as f64);
            f
        };
        let run = |seed: u64, interleave: bool| {
            let mut m = FaultModel::new(&faults(seed), 0);
            let (mut lost, mut delays) = (Vec::new(), Vec::new());
            let mut n_cmd = 0;
            for k in 0..2000 {
                let t = k as f64 * 1e-3;
                if interleave || k % 2 == 0 {
                    if let Verdict::Deliver { at, .. } = m.apply(t, &numbered(cmd, n_cmd)) {
                        delays.push(at - t);
                    }
                    n_cmd += 1;
                }
                lost.push(m.apply(t, &numbered(fb, k)) == Verdict::Drop);
            }
            (lost, delays)
        };
        // Judged on a clock a little ahead (a window that starts a frame earlier), the frames
        // both windows hold meet the same fate.
        let mut ahead = FaultModel::new(&faults(7), 0);
        let mut exact = FaultModel::new(&faults(7), 0);
        for k in 0..2000u64 {
            let t = k as f64 * 1e-3;
            let f = numbered(fb, k);
            let (x, y) = (ahead.apply(t + 0.0007, &f), exact.apply(t, &f));
            if t >= 0.001 {
                assert_eq!(x == Verdict::Drop, y == Verdict::Drop, "frame {k}");
            }
        }
        let (a, da) = run(7, true);
        let (b, _) = run(7, false);
        assert_eq!(a, b, "the feedback's losses do not depend on the commands");
        let (c2, _) = run(8, true);
        assert_ne!(a, c2, "another seed, other losses");
        let p = a.iter().filter(|&&l| l).count() as f64 / a.len() as f64;
        assert!((p - 0.3).abs() < 0.04, "loss rate {p}");
        assert!(da.iter().all(|&d| (0.0..0.002).contains(&d)));
        let mean = da.iter().sum::<f64>() / da.len() as f64;
        assert!((mean - 0.001).abs() < 0.0001, "mean jitter {mean}");
        assert_eq!(run(7, true).1, da, "reproducible");
    }

    #[test]
    fn wrong_length_cuts_the_frame_and_the_receiver_sees_it() {
        let run = 3;
        let mut m = FaultModel::new(
            &[Fault {
                len: Some(5),
                ..fault(FaultKind::WrongLength, Some("feedback"), 1.0, 1.0)
            }],
            run,
        );
        let sent = feedback(run, 0, 50.0);
        let Verdict::Deliver { frame, .. } = m.apply(1.0, &sent) else {
            panic!()
        };
        assert_eq!(frame.len, 5);
        assert_eq!(&frame.data[5..], &[0, 0, 0]);
        let mut rx = ifoc_protocol::bundled_codec()
            .receiver(MessageKind::SpeedFeedback, 1.0)
            .for_run(run);
        assert_eq!(rx.check(&frame, 1.0), ifoc_protocol::E2eStatus::WrongLength);
    }

    #[test]
    fn babbling_and_error_frames_are_injected_at_their_rate_inside_their_window() {
        let c = ifoc_protocol::bundled_codec();
        let mut m = FaultModel::new(
            &[
                Fault {
                    id: Some(0),
                    rate: Some(1000.0),
                    ..fault(FaultKind::Babbling, None, 1.0, 0.1)
                },
                Fault {
                    rate: Some(100.0),
                    ..fault(FaultKind::ErrorFrames, None, 1.05, 0.1)
                },
                Fault {
                    rate: Some(10.0),
                    ..fault(FaultKind::Babbling, Some("command"), 2.0, 0.5)
                },
            ],
            0,
        );
        assert_eq!(m.next_injection(), Some(1.0));
        assert_eq!(m.take_injection(0.999), None);
        let mut got = Vec::new();
        while let Some(x) = m.take_injection(10.0) {
            got.push(x);
        }
        let frames0 = got
            .iter()
            .filter(|(_, w)| matches!(w, Injection::Frame(f) if f.id == 0))
            .count();
        let errors = got
            .iter()
            .filter(|(_, w)| *w == Injection::ErrorFrame)
            .count();
        let forged = got
            .iter()
            .filter(|(_, w)| {
                matches!(w, Injection::Frame(f) if f.id == c.id(MessageKind::CurrentCommand))
            })
            .count();
        assert_eq!((frames0, errors, forged), (100, 10, 5));
        assert!(got.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
        assert!(got.iter().all(|(t, _)| (1.0..1.1).contains(t)
            || (1.05..1.15).contains(t)
            || (2.0..2.5).contains(t)));
        assert_eq!(m.next_injection(), None);
        let k = m.counters();
        assert_eq!((k.injected, k.error_frames, k.sent), (105, 10, 0));
    }
}
