//! Scenario files: one TOML description of an experiment for every mode of the rig (theory,
//! in-process simulation, vcan, a real bus).
//!
//! ```toml
//! name = "fig4"
//! description = "κ = 4, load ramp 0 → 4 N·m"
//! duration = 30.0            # s
//! seed = 1
//! kappa = 4.0                # a constant, or a profile table (below)
//! speed_ref = 100.0          # rad/s, constant or profile
//! load = { initial = 0.0, segment = [
//!   { from = 0.0, until = 2.0, kind = "hold" },
//!   { from = 2.0, until = 30.0, kind = "ramp", to = 4.0 },
//! ] }                        # N·m
//!
//! [motor]                    # optional: the paper's 1-cv motor by default
//! c1 = 13.67                 # 1/s
//! c2 = 1.56                  # H/s
//! c3 = 0.59                  # 1/s
//! c4 = 1176.0                # 1/(kg m²)
//! c5 = 2.86
//!
//! [drive]                    # optional: DriveSettings::DEFAULT
//! u2_0 = 4.0                 # A
//! kp = 0.1                   # A s/rad
//! ki = 2.0                   # A/rad
//! iq_limit = 40.0            # A, optional
//!
//! [rates]                    # optional: 10 kHz plant, 1 kHz control and feedback
//! plant_hz = 10000.0
//! control_hz = 1000.0
//! feedback_hz = 1000.0
//!
//! [safety]                   # optional: receive timeouts (s)
//! command_timeout = 0.02     # plant: no valid command → currents zero (safe state)
//! feedback_timeout = 0.02    # controller: no valid feedback → safe stop
//!
//! [initial]                  # optional: the operating point at t = 0 by default
//! x1 = 0.0                   # Wb
//! x2 = 0.4565                # Wb
//! w = 100.0                  # rad/s
//! iq = 0.0                   # A (sets the PI integral)
//!
//! [bus]                      # optional: the wire model (none: frames pass at once)
//! bitrate = 500000           # bit/s, 10 000 to 1 000 000
//!
//! [[fault]]                  # fault injection, see FaultKind and crate::experiment::faults
//! kind = "drop_frames"
//! target = "command"         # a DBC message, or Message.Signal for the signal kinds
//! at = 12.0
//! duration = 0.05
//!
//! [[fault]]
//! kind = "signal_offset"     # a speed-sensor offset, re-encoded with a valid CRC
//! target = "SpeedFeedback.Speed"
//! offset = 5.0
//! at = 14.0
//! duration = 0.5
//!
//! [[expect]]                 # checks on the run, see ExpectKind
//! kind = "jump_up"
//! tolerance = 0.01
//!
//! [[expect]]                 # a fault reaction: the fault by position (0 is the first)
//! kind = "safe_state"        # also detected, recovers, rides_through
//! fault = 0
//! node = "plant"             # plant | controller
//! within = 0.025             # s after the fault's start
//! ```
//!
//! Bus faults (every kind but `kill_process`) act the same in every mode: in-process through
//! the in-process bus, over SocketCAN through `rig gateway` between the plant's and the
//! controller's interfaces, both applying [`crate::experiment::faults::FaultModel`] and, with a bitrate,
//! the wire model [`crate::experiment::wire::Wire`]. A fault's window must lie inside the run.
//!
//! A profile is piecewise: segments tile time from 0 to at least `duration` with no gap and no
//! overlap; `hold` keeps the value, `ramp` moves linearly to `to` at `until`, `step` jumps to `to`
//! at `from` and holds it. Every error names the file, line and column. Unknown keys are errors.

use ifoc_controller::DriveSettings;
use ifoc_plant::MotorParams;
use ifoc_protocol::{Codec, MessageKind, RxStats, SignalLayout};
use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// A scenario file that cannot be used, with where and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}:{line}:{column}: {message}", file.display())]
pub struct ScenarioError {
    /// The file (or `<string>`).
    pub file: PathBuf,
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// What is wrong.
    pub message: String,
}

impl ScenarioError {
    fn at(file: &Path, src: &str, span: Option<Range<usize>>, message: impl Into<String>) -> Self {
        let offset = span.map_or(0, |s| s.start.min(src.len()));
        let before = &src[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        Self {
            file: file.to_path_buf(),
            line,
            column,
            message: message.into(),
        }
    }
}

/// A number in the range `range` of [`crate::experiment::domain::TABLE`], named `label` in the message.
fn in_range<'de, D: Deserializer<'de>>(d: D, label: &str, range: &str) -> Result<f64, D::Error> {
    let v = f64::deserialize(d)?;
    crate::experiment::domain::range(range)
        .check(v)
        .map_err(|m| de::Error::custom(format!("{label} {m}")))
}

/// Deserializers of the fields with a range (`#[serde(deserialize_with = …)]` takes a path).
macro_rules! ranged {
    ($($f:ident, $fo:ident => $label:literal, $range:literal;)*) => {$(
        #[allow(dead_code)]
        fn $f<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
            in_range(d, $label, $range)
        }
        #[allow(dead_code)]
        fn $fo<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
            in_range(d, $label, $range).map(Some)
        }
    )*};
}

ranged! {
    r_c1, r_c1_opt => "c1", "c1";
    r_c2, r_c2_opt => "c2", "c2";
    r_c3, r_c3_opt => "c3", "c3";
    r_c4, r_c4_opt => "c4", "c4";
    r_c5, r_c5_opt => "c5", "c5";
    r_u2_0, r_u2_0_opt => "u2_0", "u2_0";
    r_kp, r_kp_opt => "kp", "kp";
    r_ki, r_ki_opt => "ki", "ki";
    r_iq_limit, r_iq_limit_opt => "iq_limit", "iq_limit";
    r_plant_hz, r_plant_hz_opt => "plant_hz", "plant_hz";
    r_control_hz, r_control_hz_opt => "control_hz", "control_hz";
    r_feedback_hz, r_feedback_hz_opt => "feedback_hz", "feedback_hz";
    r_command_timeout, r_command_timeout_opt => "command_timeout", "timeout";
    r_feedback_timeout, r_feedback_timeout_opt => "feedback_timeout", "timeout";
    r_x1, r_x1_opt => "x1", "x1";
    r_x2, r_x2_opt => "x2", "x2";
    r_w, r_w_opt => "w", "w";
    r_iq, r_iq_opt => "iq", "iq";
    r_from, r_from_opt => "from", "time";
    r_until, r_until_opt => "until", "time";
    r_at, r_at_opt => "at", "time";
    r_after, r_after_opt => "after", "time";
    r_fault_duration, r_fault_duration_opt => "duration", "fault_duration";
    r_delay, r_delay_opt => "delay", "delay";
    r_max, r_max_opt => "max", "max";
    r_within, r_within_opt => "within", "within";
    r_within_periods, r_within_periods_opt => "within_periods", "within_periods";
    r_expect_load, r_expect_load_opt => "load", "load";
    r_duration, r_duration_opt => "duration", "duration";
    r_tolerance, r_tolerance_opt => "tolerance", "tolerance";
}

/// The position of a `[[fault]]`: an integer in its range (checked against the number of
/// faults once they are read).
fn r_fault_index_opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<usize>, D::Error> {
    let v = in_range(d, "fault", "fault")?;
    if v.fract() != 0.0 {
        return Err(de::Error::custom(format!(
            "fault must be an integer (the position of a [[fault]], 0 for the first), got {v}"
        )));
    }
    Ok(Some(v as usize))
}

fn finite<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let v = f64::deserialize(d)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(de::Error::custom(format!(
            "must be a finite number, got {v}"
        )))
    }
}

/// `[motor]`: the motor's true parameters (known to the plant only).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorSection {
    /// c1 (1/s).
    #[serde(deserialize_with = "r_c1")]
    pub c1: f64,
    /// c2 (H/s).
    #[serde(deserialize_with = "r_c2")]
    pub c2: f64,
    /// c3 (1/s).
    #[serde(deserialize_with = "r_c3")]
    pub c3: f64,
    /// c4 (1/(kg m²)).
    #[serde(deserialize_with = "r_c4")]
    pub c4: f64,
    /// c5.
    #[serde(deserialize_with = "r_c5")]
    pub c5: f64,
}

impl From<MotorSection> for MotorParams {
    fn from(m: MotorSection) -> Self {
        MotorParams {
            c1: m.c1,
            c2: m.c2,
            c3: m.c3,
            c4: m.c4,
            c5: m.c5,
        }
    }
}

impl From<MotorParams> for MotorSection {
    fn from(m: MotorParams) -> Self {
        MotorSection {
            c1: m.c1,
            c2: m.c2,
            c3: m.c3,
            c4: m.c4,
            c5: m.c5,
        }
    }
}

/// `[drive]`: flux current, PI gains and the optional current limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveSection {
    /// u2⁰ (A).
    #[serde(deserialize_with = "r_u2_0")]
    pub u2_0: f64,
    /// kp (A s/rad).
    #[serde(deserialize_with = "r_kp")]
    pub kp: f64,
    /// ki (A/rad).
    #[serde(deserialize_with = "r_ki")]
    pub ki: f64,
    /// |u3| limit (A).
    #[serde(default, deserialize_with = "r_iq_limit_opt")]
    pub iq_limit: Option<f64>,
}

impl From<DriveSection> for DriveSettings {
    fn from(d: DriveSection) -> Self {
        DriveSettings {
            u2_0: d.u2_0,
            kp: d.kp,
            ki: d.ki,
            iq_limit: d.iq_limit,
        }
    }
}

impl From<DriveSettings> for DriveSection {
    fn from(d: DriveSettings) -> Self {
        DriveSection {
            u2_0: d.u2_0,
            kp: d.kp,
            ki: d.ki,
            iq_limit: d.iq_limit,
        }
    }
}

/// `[rates]`: sampling of the plant integrator, the controller and the speed feedback.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rates {
    /// Plant integration rate (Hz).
    #[serde(deserialize_with = "r_plant_hz")]
    pub plant_hz: f64,
    /// Control rate (Hz).
    #[serde(deserialize_with = "r_control_hz")]
    pub control_hz: f64,
    /// Speed feedback rate (Hz).
    #[serde(deserialize_with = "r_feedback_hz")]
    pub feedback_hz: f64,
}

impl Default for Rates {
    fn default() -> Self {
        Rates {
            plant_hz: 10_000.0,
            control_hz: 1_000.0,
            feedback_hz: 1_000.0,
        }
    }
}

/// `[safety]`: receive timeouts after which a node goes to its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Safety {
    /// The plant zeroes its currents if no valid command arrived for this long (s).
    #[serde(deserialize_with = "r_command_timeout")]
    pub command_timeout: f64,
    /// The controller stops the drive if no valid feedback arrived for this long (s).
    #[serde(deserialize_with = "r_feedback_timeout")]
    pub feedback_timeout: f64,
}

impl Default for Safety {
    fn default() -> Self {
        Safety {
            command_timeout: 0.02,
            feedback_timeout: 0.02,
        }
    }
}

/// `[initial]`: the state at t = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialState {
    /// q-axis rotor flux (Wb).
    #[serde(deserialize_with = "r_x1")]
    pub x1: f64,
    /// d-axis rotor flux (Wb).
    #[serde(deserialize_with = "r_x2")]
    pub x2: f64,
    /// Rotor speed (rad/s).
    #[serde(deserialize_with = "r_w")]
    pub w: f64,
    /// q-axis current the PI integral starts at (A).
    #[serde(deserialize_with = "r_iq")]
    pub iq: f64,
}

/// What a profile segment does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentKind {
    /// Keep the value.
    Hold,
    /// Move linearly to `to`, reached at `until`.
    Ramp,
    /// Jump to `to` at `from` and hold it.
    Step,
}

/// One piece of a profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Start time (s).
    #[serde(deserialize_with = "r_from")]
    pub from: f64,
    /// End time (s).
    #[serde(deserialize_with = "r_until")]
    pub until: f64,
    /// What it does.
    pub kind: SegmentKind,
    /// Target value for `ramp` and `step`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<f64>,
}

/// A signal over time: a constant, or an initial value and segments tiling time. (A scenario
/// reads it through [`RawProfile`], which also takes a bare number; the derived
/// `Deserialize` reads the form `Serialize` writes, as in the nodes' setups.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Value at t = 0.
    pub initial: f64,
    /// Segments in time order (empty for a constant).
    pub segments: Vec<Segment>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileTable {
    #[serde(deserialize_with = "finite")]
    initial: f64,
    #[serde(default)]
    segment: Vec<Spanned<Segment>>,
}

/// Where [`Profile::value_at`] resumes: the first segment not yet over and the value before it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProfileCursor {
    index: usize,
    value: f64,
}

/// A profile as read, with the spans of its segments for later checks.
#[derive(Debug, Clone)]
pub struct RawProfile {
    initial: f64,
    segments: Vec<Spanned<Segment>>,
}

impl<'de> Deserialize<'de> for RawProfile {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RawProfile;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a profile table { initial = …, segment = [ … ] }")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<RawProfile, E> {
                if !v.is_finite() {
                    return Err(E::custom(format!("must be a finite number, got {v}")));
                }
                Ok(RawProfile {
                    initial: v,
                    segments: Vec::new(),
                })
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<RawProfile, E> {
                self.visit_f64(v as f64)
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<RawProfile, E> {
                self.visit_f64(v as f64)
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<RawProfile, A::Error> {
                let t = ProfileTable::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(RawProfile {
                    initial: t.initial,
                    segments: t.segment,
                })
            }
        }
        d.deserialize_any(V)
    }
}

impl Profile {
    /// A constant.
    pub fn constant(v: f64) -> Self {
        Profile {
            initial: v,
            segments: Vec::new(),
        }
    }

    /// The same profile with every value multiplied by `k`.
    pub fn scaled(&self, k: f64) -> Profile {
        Profile {
            initial: self.initial * k,
            segments: self
                .segments
                .iter()
                .map(|s| Segment {
                    to: s.to.map(|v| v * k),
                    ..*s
                })
                .collect(),
        }
    }

    /// The same profile with every ramp running at `rate` (units per second) and every hold and
    /// step as long as before; later segments shift in time. Returns the profile and how much
    /// longer it became (s).
    pub fn with_ramp_rate(&self, rate: f64) -> (Profile, f64) {
        let mut out = Vec::with_capacity(self.segments.len());
        let mut v = self.initial;
        let mut shift = 0.0;
        for seg in &self.segments {
            let mut s = *seg;
            s.from += shift;
            if seg.kind == SegmentKind::Ramp {
                let to = seg.to.unwrap_or(v);
                let len = (to - v).abs() / rate;
                shift += len - (seg.until - seg.from);
                s.until = s.from + len;
            } else {
                s.until += shift;
            }
            v = match seg.kind {
                SegmentKind::Hold => v,
                _ => seg.to.unwrap_or(v),
            };
            out.push(s);
        }
        (
            Profile {
                initial: self.initial,
                segments: out,
            },
            shift,
        )
    }

    /// Value at time `t` (s). After the last segment the last value holds.
    pub fn value(&self, t: f64) -> f64 {
        self.value_at(t, &mut ProfileCursor::default())
    }

    /// Value at time `t` (s), resuming the segment search from `cursor`: for times that only
    /// increase, each call costs O(1) instead of a walk over all segments.
    pub fn value_at(&self, t: f64, cursor: &mut ProfileCursor) -> f64 {
        if cursor.index > 0 && t < self.segments[cursor.index - 1].until {
            *cursor = ProfileCursor::default();
        }
        let mut v = if cursor.index == 0 {
            self.initial
        } else {
            cursor.value
        };
        for (i, s) in self.segments.iter().enumerate().skip(cursor.index) {
            if t < s.from {
                break;
            }
            let to = s.to.unwrap_or(v);
            v = match s.kind {
                SegmentKind::Hold => v,
                SegmentKind::Step => to,
                SegmentKind::Ramp if t >= s.until => to,
                SegmentKind::Ramp => v + (to - v) * (t - s.from) / (s.until - s.from),
            };
            if t < s.until {
                break;
            }
            // Segment i is over for good: later calls start after it, from its end value.
            cursor.index = i + 1;
            cursor.value = v;
        }
        v
    }

    /// Every value the profile holds at a segment boundary, in time order (for prediction).
    pub fn breakpoints(&self) -> Vec<(f64, f64)> {
        let mut out = vec![(0.0, self.initial)];
        for s in &self.segments {
            out.push((s.until, self.value(s.until)));
        }
        out
    }

    /// Smallest and largest value over the run: the initial value and every `to` (a ramp
    /// reaches its `to` even where a step at the same instant replaces it at once).
    pub fn range(&self) -> (f64, f64) {
        std::iter::once(self.initial)
            .chain(self.segments.iter().filter_map(|s| s.to))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    }
}

/// Kinds of fault the rig can inject, as scenario data (what each does: [`crate::experiment::faults`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Frames of `target` are not delivered for `duration`.
    DropFrames,
    /// Frames of `target` arrive `delay` seconds late for `duration`.
    DelayFrames,
    /// Frames of `target` carry a wrong CRC for `duration`.
    CorruptCrc,
    /// Frames of `target` repeat their alive counter for `duration`.
    RepeatCounter,
    /// The bus is silent for everyone for `duration`.
    BusOff,
    /// The process `target` ("plant" or "controller") is killed at `at`.
    KillProcess,
    /// A babbling node floods the bus at `id` (or `target`'s id) with `rate` frames/s.
    Babbling,
    /// `target`'s payload stays what it was before the fault, with a fresh counter and CRC.
    Frozen,
    /// The signal `target` reads `offset` more.
    SignalOffset,
    /// The signal `target` reads `gain` times its value.
    SignalGain,
    /// The signal `target` reads `value`.
    SignalStuck,
    /// Each frame of `target` is lost with probability `probability` (reproducible by `seed`).
    RandomLoss,
    /// Each frame of `target` is late by up to `jitter` seconds (reproducible by `seed`).
    Jitter,
    /// Frames of `target` carry `len` bytes.
    WrongLength,
    /// `rate` error frames per second on the bus.
    ErrorFrames,
}

impl FaultKind {
    /// The name in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::DropFrames => "drop_frames",
            FaultKind::DelayFrames => "delay_frames",
            FaultKind::CorruptCrc => "corrupt_crc",
            FaultKind::RepeatCounter => "repeat_counter",
            FaultKind::BusOff => "bus_off",
            FaultKind::KillProcess => "kill_process",
            FaultKind::Babbling => "babbling",
            FaultKind::Frozen => "frozen",
            FaultKind::SignalOffset => "signal_offset",
            FaultKind::SignalGain => "signal_gain",
            FaultKind::SignalStuck => "signal_stuck",
            FaultKind::RandomLoss => "random_loss",
            FaultKind::Jitter => "jitter",
            FaultKind::WrongLength => "wrong_length",
            FaultKind::ErrorFrames => "error_frames",
        }
    }

    /// What its `target` names.
    fn target_kind(self) -> TargetKind {
        match self {
            FaultKind::KillProcess => TargetKind::Process,
            FaultKind::BusOff | FaultKind::ErrorFrames => TargetKind::None,
            FaultKind::SignalOffset | FaultKind::SignalGain | FaultKind::SignalStuck => {
                TargetKind::Signal
            }
            FaultKind::Babbling => TargetKind::MessageOrId,
            _ => TargetKind::Message,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TargetKind {
    None,
    Process,
    Message,
    MessageOrId,
    Signal,
}

/// One `[[fault]]` entry.
///
/// Read through [`RawFault`]: its `target` is resolved then, against its kind, so that a
/// name that means nothing is refused where the file is read (at the entry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawFault")]
pub struct Fault {
    /// What happens.
    pub kind: FaultKind,
    /// A message or signal by DBC name (see [`crate::experiment::faults`]), or a process ("plant",
    /// "controller").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<FaultTarget>,
    /// When it starts (s).
    pub at: f64,
    /// How long it lasts (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    /// Extra latency for `delay_frames` (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<f64>,
    /// The identifier a `babbling` node floods at (11-bit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u32>,
    /// Frames (`babbling`) or error frames (`error_frames`) per second.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate: Option<f64>,
    /// What `signal_offset` adds (the signal's unit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset: Option<f64>,
    /// What `signal_gain` multiplies by.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain: Option<f64>,
    /// What `signal_stuck` holds the signal at (the signal's unit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<f64>,
    /// The loss probability of `random_loss`, in (0, 1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probability: Option<f64>,
    /// The largest extra latency of `jitter` (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jitter: Option<f64>,
    /// The seed of `random_loss` and `jitter` (0 by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The length `wrong_length` gives the frames (bytes, 0–8).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub len: Option<u8>,
}

/// A `[[fault]]` entry as written, its `target` still a name: what [`Fault`] is read from.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFault {
    kind: FaultKind,
    #[serde(default)]
    target: Option<String>,
    #[serde(deserialize_with = "r_at")]
    at: f64,
    #[serde(default, deserialize_with = "r_fault_duration_opt")]
    duration: Option<f64>,
    #[serde(default, deserialize_with = "r_delay_opt")]
    delay: Option<f64>,
    #[serde(default)]
    id: Option<u32>,
    #[serde(default)]
    rate: Option<f64>,
    #[serde(default)]
    offset: Option<f64>,
    #[serde(default)]
    gain: Option<f64>,
    #[serde(default)]
    value: Option<f64>,
    #[serde(default)]
    probability: Option<f64>,
    #[serde(default)]
    jitter: Option<f64>,
    #[serde(default)]
    seed: Option<u64>,
    #[serde(default)]
    len: Option<u8>,
}

impl TryFrom<RawFault> for Fault {
    type Error = String;

    fn try_from(r: RawFault) -> Result<Fault, String> {
        let target = r
            .target
            .map(|t| read_target(r.kind, r.id, &t))
            .transpose()?;
        Ok(Fault {
            kind: r.kind,
            target,
            at: r.at,
            duration: r.duration,
            delay: r.delay,
            id: r.id,
            rate: r.rate,
            offset: r.offset,
            gain: r.gain,
            value: r.value,
            probability: r.probability,
            jitter: r.jitter,
            seed: r.seed,
            len: r.len,
        })
    }
}

/// The processes `kill_process` may target.
const PROCESSES: [&str; 2] = ["plant", "controller"];

fn unknown_process(name: &str) -> String {
    format!("unknown process {name:?}; kill_process targets one of {PROCESSES:?}")
}

/// Resolves the `target` named `name` of a fault of `kind` (with `id`, for babbling) read from
/// a file. A name that resolves to nothing is refused with what [`check_fault`] says of the
/// kind's target where that does not depend on the name (a kind with no target, a process, a
/// babbling node given an id too), and with [`parse_target`]'s reason otherwise; a bus
/// fault's target is a message or signal, never a process name.
fn read_target(kind: FaultKind, id: Option<u32>, name: &str) -> Result<FaultTarget, String> {
    match kind.target_kind() {
        TargetKind::None => FaultTarget::parse(name)
            .map_err(|_| format!("{} takes no `target`, got {name:?}", kind.name())),
        TargetKind::Process => FaultTarget::parse(name).map_err(|_| unknown_process(name)),
        TargetKind::MessageOrId if id.is_some() => FaultTarget::parse(name).map_err(|_| {
            "babbling takes `id` or `target` (a message, whose id it floods at), not both".into()
        }),
        _ => parse_target(name).map(|t| FaultTarget::Bus(t, name.to_string())),
    }
}

impl Fault {
    /// A fault of `kind` on `target` from `at` for `duration`, with no other field.
    pub fn of(
        kind: FaultKind,
        target: Option<FaultTarget>,
        at: f64,
        duration: Option<f64>,
    ) -> Self {
        Fault {
            kind,
            target,
            at,
            duration,
            delay: None,
            id: None,
            rate: None,
            offset: None,
            gain: None,
            value: None,
            probability: None,
            jitter: None,
            seed: None,
            len: None,
        }
    }

    /// A fault of `kind` on the target named `target` from `at` for `duration`, with no other
    /// field: for tests and names known to resolve ([`FaultTarget::parse`]).
    ///
    /// # Panics
    ///
    /// If `target` names no process, message or signal.
    pub fn new(kind: FaultKind, target: Option<&str>, at: f64, duration: Option<f64>) -> Self {
        let target = target.map(|t| {
            FaultTarget::parse(t)
                .unwrap_or_else(|e| panic!("Fault::new: {t:?} is no fault target: {e}"))
        });
        Fault::of(kind, target, at, duration)
    }

    /// The fields it has beyond kind, target, at and duration, by name.
    fn parameters(&self) -> [(&'static str, bool); 9] {
        [
            ("delay", self.delay.is_some()),
            ("id", self.id.is_some()),
            ("rate", self.rate.is_some()),
            ("offset", self.offset.is_some()),
            ("gain", self.gain.is_some()),
            ("value", self.value.is_some()),
            ("probability", self.probability.is_some()),
            ("jitter", self.jitter.is_some()),
            ("seed", self.seed.is_some()),
        ]
    }
}

/// The parameters each fault kind takes (`len` is checked apart), required or optional.
fn parameters_of(kind: FaultKind) -> (&'static [&'static str], &'static [&'static str]) {
    match kind {
        FaultKind::DelayFrames => (&["delay"], &[]),
        FaultKind::Babbling => (&["rate"], &["id"]),
        FaultKind::ErrorFrames => (&["rate"], &[]),
        FaultKind::SignalOffset => (&["offset"], &[]),
        FaultKind::SignalGain => (&["gain"], &[]),
        FaultKind::SignalStuck => (&["value"], &[]),
        FaultKind::RandomLoss => (&["probability"], &["seed"]),
        FaultKind::Jitter => (&["jitter"], &["seed"]),
        _ => (&[], &[]),
    }
}

/// The most frames or error frames per second a fault may inject (ten times what a 1 Mbit/s
/// bus can carry).
pub const MAX_INJECTION_RATE: f64 = 200_000.0;

/// Kinds of check on a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExpectKind {
    /// A jump to the upper branch on a rising load near the predicted upper fold.
    JumpUp,
    /// A jump back to the lower branch on a falling load near the predicted lower fold.
    JumpDown,
    /// No jump at all during the run.
    NoJump,
    /// |w_ref − w| stays below `max` (rad/s) after `after` seconds.
    SpeedError,
    /// |u3| stays below `max` (A) after `after` seconds.
    IqBound,
    /// Fault `fault` drives `node` to its safe state within `within` seconds of its start.
    SafeState,
    /// `node`'s E2E receiver counts `class` within `within_periods` control periods of fault
    /// `fault`'s start.
    Detected,
    /// After fault `fault` ends, |w_ref − w| is back within `max` (rad/s) `within` seconds
    /// later and stays there until the next fault starts or the run ends.
    Recovers,
    /// Fault `fault` trips no safe state: none from its start until its end plus the longer
    /// receive timeout and two control periods.
    RidesThrough,
}

impl ExpectKind {
    /// Whether it checks the reaction to a fault (it names one with `fault`).
    pub fn is_fault_reaction(self) -> bool {
        matches!(
            self,
            ExpectKind::SafeState
                | ExpectKind::Detected
                | ExpectKind::Recovers
                | ExpectKind::RidesThrough
        )
    }
}

/// A node, as an expectation names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeName {
    /// The plant emulator.
    Plant,
    /// The controller.
    Controller,
}

impl NodeName {
    /// The name in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            NodeName::Plant => "plant",
            NodeName::Controller => "controller",
        }
    }
}

/// One `[[expect]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    /// The check.
    pub kind: ExpectKind,
    /// Relative tolerance on a jump load (fraction of the predicted fold load).
    #[serde(
        default,
        deserialize_with = "r_tolerance_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub tolerance: Option<f64>,
    /// Expected jump load (N·m); the predicted fold by default.
    #[serde(
        default,
        deserialize_with = "r_expect_load_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub load: Option<f64>,
    /// Bound for `speed_error` (rad/s) or `iq_bound` (A).
    #[serde(
        default,
        deserialize_with = "r_max_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub max: Option<f64>,
    /// Start of the window a bound applies to (s); before the end of the run.
    #[serde(
        default,
        deserialize_with = "r_after_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub after: Option<f64>,
    /// The fault a reaction expectation is about: its position among the `[[fault]]`s.
    #[serde(
        default,
        deserialize_with = "r_fault_index_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub fault: Option<usize>,
    /// The node that must react (`safe_state`, `detected`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<NodeName>,
    /// The E2E class that must be counted (`detected`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<E2eClass>,
    /// Reaction time allowed (s): from the fault's start (`safe_state`) or end (`recovers`).
    #[serde(
        default,
        deserialize_with = "r_within_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub within: Option<f64>,
    /// Detection time allowed, in control periods from the fault's start (`detected`).
    #[serde(
        default,
        deserialize_with = "r_within_periods_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub within_periods: Option<f64>,
}

/// Checks a list of `[[fault]]` and `[[expect]]` entries of a run of `duration` seconds (a
/// scenario's, or a campaign case's that replace its base's), each error located by `err` at
/// the entry's span.
pub(crate) fn check_faults_and_expectations(
    raw_faults: Vec<Spanned<Fault>>,
    raw_expects: Vec<Spanned<Expect>>,
    duration: f64,
    bitrate: Option<u32>,
    err: &dyn Fn(Range<usize>, String) -> ScenarioError,
) -> Result<(Vec<Fault>, Vec<Expect>), ScenarioError> {
    let mut faults = Vec::new();
    for f in raw_faults {
        let span = f.span();
        let f = f.into_inner();
        check_fault(&f, duration, bitrate).map_err(|m| err(span, m))?;
        faults.push(f);
    }
    let mut expect = Vec::new();
    for e in raw_expects {
        let span = e.span();
        let e = e.into_inner();
        let is_jump = matches!(e.kind, ExpectKind::JumpUp | ExpectKind::JumpDown);
        let is_bound = matches!(e.kind, ExpectKind::SpeedError | ExpectKind::IqBound);
        let takes_max = is_bound || e.kind == ExpectKind::Recovers;
        if takes_max && e.max.is_none() {
            return Err(err(span, "this expectation needs `max`".into()));
        }
        if !takes_max && e.max.is_some() {
            return Err(err(
                span,
                "`max` belongs to speed_error, iq_bound and recovers".into(),
            ));
        }
        if !is_bound && e.after.is_some() {
            return Err(err(
                span,
                "`after` belongs to speed_error and iq_bound".into(),
            ));
        }
        check_reaction(&e, &faults, duration).map_err(|m| err(span.clone(), m))?;
        if let Some(a) = e.after.filter(|&a| a >= duration) {
            return Err(err(
                span,
                format!(
                    "after = {} s is not before the end of the run ({duration} s): the window would be empty",
                    crate::experiment::domain::fmt_value(a)
                ),
            ));
        }
        if !is_jump && (e.tolerance.is_some() || e.load.is_some()) {
            return Err(err(
                span,
                "`tolerance` and `load` belong to jump_up and jump_down".into(),
            ));
        }
        expect.push(e);
    }
    Ok((faults, expect))
}

/// One fault against a run of `duration` seconds on a bus of `bitrate` (none: no wire model).
fn check_fault(f: &Fault, duration: f64, bitrate: Option<u32>) -> Result<(), String> {
    let kind = f.kind.name();
    if f.at >= duration {
        return Err(format!(
            "{kind} at {} s is not before the end of the run ({duration} s)",
            f.at
        ));
    }
    match (f.kind == FaultKind::KillProcess, f.duration) {
        (false, None) => return Err(format!("{kind} needs `duration` (s)")),
        (_, Some(d)) if !(d.is_finite() && d > 0.0) => {
            return Err(format!("fault duration must be > 0, got {d}"))
        }
        (true, Some(_)) => return Err("kill_process takes no `duration`".into()),
        (false, Some(d)) if f.at + d > duration + 1e-9 => {
            return Err(format!(
                "{kind} from {} s for {d} s ends at {} s, after the end of the run ({duration} s): its window would be cut; make duration at most {} s",
                f.at,
                f.at + d,
                crate::experiment::domain::fmt_value(duration - f.at)
            ))
        }
        _ => {}
    }
    // The target: resolved when read, here checked against what the kind acts on.
    let target_kind = f.kind.target_kind();
    match (target_kind, &f.target) {
        (TargetKind::None, Some(t)) => {
            return Err(format!("{kind} takes no `target`, got {:?}", t.name()))
        }
        (TargetKind::None, None) => {}
        (TargetKind::Process, Some(FaultTarget::Process(_))) => {}
        (TargetKind::Process, Some(t)) => return Err(unknown_process(t.name())),
        (TargetKind::Process, None) => {
            return Err(format!("kill_process needs `target`, one of {PROCESSES:?}"))
        }
        (TargetKind::MessageOrId, t) => match (t, f.id) {
            (Some(_), Some(_)) => {
                return Err("babbling takes `id` or `target` (a message, whose id it floods at), not both".into())
            }
            (None, None) => {
                return Err("babbling needs `id` (the identifier it floods at) or `target` (a message)".into())
            }
            (None, Some(id)) if id > 0x7FF => {
                return Err(format!("id {id:#x} is not an 11-bit identifier (0 to 0x7FF)"))
            }
            (None, Some(_)) => {}
            (Some(t), None) => match t.bus() {
                Some(Target::Messages([Some(_), None])) => {}
                _ => return Err(format!("babbling floods at one message's id; {:?} is not one message", t.name())),
            },
        },
        (TargetKind::Message, None) | (TargetKind::Signal, None) => {
            return Err(format!(
                "{kind} needs `target`: {}",
                if target_kind == TargetKind::Signal {
                    "a signal, as Message.Signal (e.g. SpeedFeedback.Speed)"
                } else {
                    "a message (CurrentCommand, SpeedFeedback, ControllerStatus, PlantStatus; or command, feedback, status)"
                }
            ))
        }
        (TargetKind::Message | TargetKind::Signal, Some(FaultTarget::Process(n))) => {
            return Err(format!(
                "{kind} acts on the bus: name a message or signal, not the process {:?}",
                n.name()
            ))
        }
        (TargetKind::Message, Some(FaultTarget::Bus(t, _))) => {
            if let Target::Signal(k, g) = t {
                return Err(format!(
                    "{kind} acts on whole frames: name the message ({}), not its signal {}",
                    k.name(),
                    g.name()
                ));
            }
        }
        (TargetKind::Signal, Some(FaultTarget::Bus(t, _))) => match t {
            Target::Signal(k, g) if g.is_e2e() => {
                return Err(format!(
                    "{}.{} is the message's E2E protection, which {kind} re-encodes: use repeat_counter or corrupt_crc for it",
                    k.name(),
                    g.name()
                ))
            }
            Target::Signal(..) => {}
            _ => {
                return Err(format!(
                    "{kind} acts on one signal: name it as Message.Signal (e.g. SpeedFeedback.Speed), not a message"
                ))
            }
        },
    }
    // The parameters.
    let (required, optional) = parameters_of(f.kind);
    for (name, present) in f.parameters() {
        if present && !required.contains(&name) && !optional.contains(&name) {
            return Err(format!("{kind} takes no `{name}`"));
        }
        if !present && required.contains(&name) {
            return Err(format!("{kind} needs `{name}`"));
        }
    }
    let positive = |name: &str, v: Option<f64>| match v {
        Some(v) if !(v.is_finite() && v > 0.0) => Err(format!("{name} must be > 0, got {v}")),
        _ => Ok(()),
    };
    let finite = |name: &str, v: Option<f64>| match v {
        Some(v) if !v.is_finite() => Err(format!("{name} must be a finite number, got {v}")),
        _ => Ok(()),
    };
    positive("delay", f.delay)?;
    positive("jitter", f.jitter)?;
    positive("rate", f.rate)?;
    finite("offset", f.offset)?;
    finite("gain", f.gain)?;
    finite("value", f.value)?;
    if let Some(r) = f.rate.filter(|&r| r > MAX_INJECTION_RATE) {
        return Err(format!(
            "rate {r} /s is beyond {MAX_INJECTION_RATE} /s, ten times what a 1 Mbit/s bus carries"
        ));
    }
    if let Some(p) = f.probability {
        if !(p > 0.0 && p <= 1.0) {
            return Err(format!("probability must be in (0, 1], got {p}"));
        }
    }
    match (f.kind, f.len) {
        (FaultKind::WrongLength, None) => return Err("wrong_length needs `len` (bytes)".into()),
        (FaultKind::WrongLength, Some(l)) if l > 8 => {
            return Err(format!("len {l} is beyond a classic frame's 8 bytes"))
        }
        (FaultKind::WrongLength, Some(8)) => return Err(
            "len = 8 is every message's own length: a wrong_length fault needs another (0 to 7)"
                .into(),
        ),
        (FaultKind::WrongLength, _) => {}
        (_, Some(_)) => return Err(format!("{kind} takes no `len`")),
        _ => {}
    }
    if f.kind == FaultKind::Babbling && bitrate.is_none() {
        return Err("babbling needs a bus with a bitrate (`[bus] bitrate = 500000`): without the wire model a flood takes no bus time and wins no arbitration".into());
    }
    Ok(())
}

/// The fields of a fault expectation, against the scenario's faults: each kind has what it
/// needs and nothing that belongs to another.
fn check_reaction(e: &Expect, faults: &[Fault], duration: f64) -> Result<(), String> {
    let kind = e.kind;
    let name = serde_json::to_value(kind)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_default();
    let wants = |field: &str, present: bool, needed: bool| -> Result<(), String> {
        match (present, needed) {
            (false, true) => Err(format!("{name} needs `{field}`")),
            (true, false) => Err(format!(
                "`{field}` does not belong to {name}{}",
                if kind.is_fault_reaction() {
                    ""
                } else {
                    " (it belongs to the fault reactions: safe_state, detected, recovers, rides_through)"
                }
            )),
            _ => Ok(()),
        }
    };
    use ExpectKind::*;
    wants("fault", e.fault.is_some(), kind.is_fault_reaction())?;
    wants(
        "node",
        e.node.is_some(),
        matches!(kind, SafeState | Detected),
    )?;
    wants("class", e.class.is_some(), kind == Detected)?;
    wants(
        "within",
        e.within.is_some(),
        matches!(kind, SafeState | Recovers),
    )?;
    wants(
        "within_periods",
        e.within_periods.is_some(),
        kind == Detected,
    )?;
    let Some(i) = e.fault else { return Ok(()) };
    let f = faults.get(i).ok_or_else(|| {
        format!(
            "fault = {i}, but the scenario has {} [[fault]] entr{} (0 is the first)",
            faults.len(),
            if faults.len() == 1 { "y" } else { "ies" }
        )
    })?;
    let end = f.at + f.duration.unwrap_or(0.0);
    if matches!(kind, Recovers | RidesThrough) && f.duration.is_none() {
        return Err(format!(
            "{name} needs a fault that ends; fault {i} ({:?}) has no duration",
            f.kind
        ));
    }
    if kind == Recovers && end + e.within.unwrap_or(0.0) >= duration {
        return Err(format!(
            "fault {i} ends at {end} s and recovery is allowed {} s: nothing of the run (duration {duration} s) is left to check",
            crate::experiment::domain::fmt_value(e.within.unwrap_or(0.0))
        ));
    }
    Ok(())
}

/// The run's `duration` (s), in its range.
#[derive(Debug, Clone, Copy)]
struct RunLength(f64);

impl<'de> Deserialize<'de> for RunLength {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        r_duration(d).map(RunLength)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    description: Option<String>,
    duration: Spanned<RunLength>,
    #[serde(default)]
    seed: u64,
    kappa: Spanned<RawProfile>,
    speed_ref: Spanned<RawProfile>,
    load: Spanned<RawProfile>,
    #[serde(default)]
    motor: Option<MotorSection>,
    #[serde(default)]
    drive: Option<Spanned<DriveSection>>,
    #[serde(default)]
    rates: Option<Spanned<Rates>>,
    #[serde(default)]
    safety: Option<Spanned<Safety>>,
    #[serde(default)]
    initial: Option<InitialState>,
    #[serde(default)]
    bus: Option<Spanned<Bus>>,
    #[serde(default)]
    fault: Vec<Spanned<Fault>>,
    #[serde(default)]
    expect: Vec<Spanned<Expect>>,
}

/// The `[bus]` section: the wire between the nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bus {
    /// The bitrate (bit/s) of the wire model ([`crate::experiment::wire`]): each frame takes its stuffed
    /// length's time, frames wait for the bus and win it by arbitration. None: frames pass at
    /// once (no wire model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bitrate: Option<u32>,
}

/// The bitrates the wire model takes (bit/s).
pub const BITRATES: std::ops::RangeInclusive<u32> = 10_000..=1_000_000;

/// A validated scenario.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    /// Short name (the file stem by default).
    pub name: String,
    /// What the experiment shows.
    pub description: String,
    /// Run length (s).
    pub duration: f64,
    /// Seed for everything random in a run.
    pub seed: u64,
    /// Degree of tuning κ over time.
    pub kappa: Profile,
    /// Speed reference (rad/s) over time.
    pub speed_ref: Profile,
    /// Load torque (N·m) over time.
    pub load: Profile,
    /// True motor parameters.
    pub motor: MotorParams,
    /// Drive settings.
    pub drive: DriveSettings,
    /// Rates.
    pub rates: Rates,
    /// Receive timeouts.
    pub safety: Safety,
    /// Initial state; `None` means the operating point at the loads of t = 0.
    pub initial: Option<InitialState>,
    /// The wire between the nodes.
    pub bus: Bus,
    /// Faults to inject.
    pub faults: Vec<Fault>,
    /// Checks on the run.
    pub expect: Vec<Expect>,
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let src = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: path.to_path_buf(),
            line: 0,
            column: 0,
            message: format!("cannot read: {e}"),
        })?;
        Self::from_str_at(&src, path)
    }

    /// Parses and validates scenario text; `path` is used in messages and for the default name.
    pub fn from_str_at(src: &str, path: &Path) -> Result<Scenario, ScenarioError> {
        let raw: RawScenario = toml::from_str(src)
            .map_err(|e| ScenarioError::at(path, src, e.span(), e.message().trim().to_string()))?;
        let err = |span: Range<usize>, msg: String| ScenarioError::at(path, src, Some(span), msg);
        let duration = raw.duration.get_ref().0;
        let duration_span = raw.duration.span();
        let profile = |name: &str, p: &Spanned<RawProfile>| {
            let raw = p.get_ref();
            let range = crate::experiment::domain::range(name);
            range
                .check(raw.initial)
                .map_err(|m| err(p.span(), format!("{name}: value at t = 0 {m}")))?;
            let mut t = 0.0;
            let mut segments = Vec::with_capacity(raw.segments.len());
            for s in &raw.segments {
                let seg = *s.get_ref();
                let span = s.span();
                if seg.from > t + 1e-12 {
                    return Err(err(
                        span,
                        format!(
                            "{name}: gap from {t} s to {} s; segments must tile time without gaps",
                            seg.from
                        ),
                    ));
                }
                if seg.from < t - 1e-12 {
                    return Err(err(span, format!("{name}: segment from {} s overlaps the previous one, which ends at {t} s", seg.from)));
                }
                if seg.until <= seg.from && seg.kind != SegmentKind::Step {
                    return Err(err(
                        span,
                        format!(
                            "{name}: segment ends at {} s, not after its start {} s",
                            seg.until, seg.from
                        ),
                    ));
                }
                if seg.until < seg.from {
                    return Err(err(
                        span,
                        format!(
                            "{name}: segment ends at {} s, before its start {} s",
                            seg.until, seg.from
                        ),
                    ));
                }
                match (seg.kind, seg.to) {
                    (SegmentKind::Hold, Some(_)) => {
                        return Err(err(span, format!("{name}: a `hold` segment takes no `to`")))
                    }
                    (SegmentKind::Ramp | SegmentKind::Step, None) => {
                        return Err(err(
                            span,
                            format!(
                                "{name}: a `{}` segment needs `to`",
                                if seg.kind == SegmentKind::Ramp {
                                    "ramp"
                                } else {
                                    "step"
                                }
                            ),
                        ))
                    }
                    (_, Some(v)) if !range.contains(v) => {
                        return Err(err(
                            span,
                            format!("{name}: `to` {}", range.check(v).unwrap_err()),
                        ))
                    }
                    _ => {}
                }
                t = seg.until;
                segments.push(seg);
            }
            if !segments.is_empty() && t < duration - 1e-12 {
                return Err(err(p.span(), format!("{name}: segments end at {t} s, before the run's duration {duration} s; add a `hold` segment")));
            }
            Ok(Profile {
                initial: raw.initial,
                segments,
            })
        };
        let kappa = profile("kappa", &raw.kappa)?;
        let speed_ref = profile("speed_ref", &raw.speed_ref)?;
        let load = profile("load", &raw.load)?;
        let rates = raw.rates.map(|r| {
            let span = r.span();
            (r.into_inner(), span)
        });
        if let Some((r, span)) = &rates {
            let ratio = r.plant_hz / r.control_hz;
            if (ratio - ratio.round()).abs() > 1e-9 || ratio < 1.0 {
                return Err(err(
                    span.clone(),
                    format!(
                        "rates: plant_hz {} must be an integer multiple of control_hz {}",
                        r.plant_hz, r.control_hz
                    ),
                ));
            }
            let ratio = r.plant_hz / r.feedback_hz;
            if (ratio - ratio.round()).abs() > 1e-9 || ratio < 1.0 {
                return Err(err(
                    span.clone(),
                    format!(
                        "rates: plant_hz {} must be an integer multiple of feedback_hz {}",
                        r.plant_hz, r.feedback_hz
                    ),
                ));
            }
        }
        // A receive timeout no longer than its loop's period would expire between every two
        // frames: the node would sit in its safe state, or accept any counter, all run long.
        let r = rates.as_ref().map_or_else(Rates::default, |(r, _)| *r);
        let safety_span = raw.safety.as_ref().map(|s| s.span());
        let safety = raw.safety.map_or_else(Safety::default, |s| s.into_inner());
        for (name, timeout, what, hz) in [
            (
                "command_timeout",
                safety.command_timeout,
                "control",
                r.control_hz,
            ),
            (
                "feedback_timeout",
                safety.feedback_timeout,
                "feedback",
                r.feedback_hz,
            ),
        ] {
            if timeout <= 1.0 / hz {
                let span = safety_span
                    .clone()
                    .or_else(|| rates.as_ref().map(|(_, s)| s.clone()))
                    .unwrap_or_else(|| duration_span.clone());
                return Err(err(
                    span,
                    format!(
                        "safety.{name} = {timeout} s is not longer than the {what} period 1/{hz} Hz = {} s: it would expire between every two frames; make it longer than the period (a few periods)",
                        1.0 / hz
                    ),
                ));
            }
        }
        let plant_hz = r.plant_hz;
        if let Err(m) = crate::experiment::domain::plant_steps(duration, plant_hz) {
            let span = rates
                .as_ref()
                .map_or_else(|| duration_span.clone(), |(_, s)| s.clone());
            return Err(err(span, m));
        }
        let motor: MotorParams = raw.motor.map_or(MotorParams::PAPER_1CV, Into::into);
        let drive_span = raw.drive.as_ref().map(|d| d.span());
        let drive: DriveSettings = raw
            .drive
            .map_or(DriveSettings::DEFAULT, |d| d.into_inner().into());
        let (load_lo, load_hi) = load.range();
        let (w_lo, w_hi) = speed_ref.range();
        for (t_m, w_ref) in [
            (load_lo, w_lo),
            (load_lo, w_hi),
            (load_hi, w_lo),
            (load_hi, w_hi),
        ] {
            let cl = ifoc_theory::ClosedLoop {
                motor,
                drive,
                w_ref,
                kappa: 1.0,
            };
            crate::experiment::domain::check_r_star(&cl, t_m)
                .map_err(|m| err(raw.load.span(), format!("load: {m}")))?;
        }
        // Every mode carries the commands in the message set: an operating point whose flux
        // current, torque current or slip frequency lies beyond its signals' ranges would run
        // on clipped commands, not on the drive the scenario describes.
        let (kappa_lo, kappa_hi) = kappa.range();
        let layout =
            ifoc_protocol::bundled_codec().layout(ifoc_protocol::MessageKind::CurrentCommand);
        let limit = |name: &str| {
            layout
                .signal(name)
                .map_or(f64::INFINITY, |g| g.max().min(-g.min()))
        };
        let (id_max, iq_max, slip_max) = (limit("Id"), limit("Iq"), limit("Slip"));
        if drive.u2_0 > id_max {
            return Err(err(
                drive_span.clone().unwrap_or_else(|| duration_span.clone()),
                format!(
                    "drive.u2_0 = {} A is beyond the range of the flux-current signal Id (±{id_max} A in protocol/ifoc.dbc): every mode sends it in CurrentCommand",
                    drive.u2_0
                ),
            ));
        }
        for (t_m, w_ref, k) in [
            (load_lo, w_lo, kappa_lo),
            (load_lo, w_hi, kappa_hi),
            (load_hi, w_lo, kappa_lo),
            (load_hi, w_hi, kappa_hi),
            (load_lo, w_lo, kappa_hi),
            (load_hi, w_hi, kappa_lo),
        ] {
            let cl = ifoc_theory::ClosedLoop {
                motor,
                drive,
                w_ref,
                kappa: k,
            };
            let roots = ifoc_theory::equilibrium_currents(k, cl.r_star_for_load(t_m));
            // The branch a run starts on: the equilibrium of smallest |r|.
            let Some(r) = roots
                .as_slice()
                .iter()
                .copied()
                .min_by(|a, b| a.abs().total_cmp(&b.abs()))
            else {
                continue;
            };
            let (iq, slip) = (drive.u2_0 * r, k * motor.c1 * r);
            if iq.abs() > iq_max || slip.abs() > slip_max {
                return Err(err(
                    raw.load.span(),
                    format!(
                        "at load {t_m} N·m, speed reference {w_ref} rad/s and κ = {k}, the operating point needs iq = {iq:.4} A and slip = {slip:.4} rad/s, beyond the message set's ranges (Iq ±{iq_max} A, Slip ±{slip_max} rad/s in protocol/ifoc.dbc)"
                    ),
                ));
            }
        }
        let bus = match raw.bus {
            None => Bus::default(),
            Some(b) => {
                let span = b.span();
                let b = b.into_inner();
                if let Some(r) = b.bitrate.filter(|r| !BITRATES.contains(r)) {
                    return Err(err(
                        span,
                        format!(
                            "bus.bitrate = {r} bit/s is outside {} to {} bit/s (classic CAN: 125000, 250000, 500000, 1000000 are usual)",
                            BITRATES.start(),
                            BITRATES.end()
                        ),
                    ));
                }
                b
            }
        };
        let (faults, expect) =
            check_faults_and_expectations(raw.fault, raw.expect, duration, bus.bitrate, &err)?;
        let name = raw.name.unwrap_or_else(|| {
            path.file_stem()
                .map_or_else(|| "scenario".into(), |s| s.to_string_lossy().into_owned())
        });
        Ok(Scenario {
            name,
            description: raw.description.unwrap_or_default(),
            duration,
            seed: raw.seed,
            kappa,
            speed_ref,
            load,
            motor,
            drive,
            rates: rates.map_or_else(Rates::default, |(r, _)| r),
            safety,
            initial: raw.initial,
            bus,
            faults,
            expect,
        })
    }
}

// Fault targets and E2E classes: the names a scenario uses for what a fault acts on and what
// a `detected` expectation waits for, shared by the fault model and the nodes.

/// What a fault's `target` names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Whole frames of one or two messages.
    Messages([Option<MessageKind>; 2]),
    /// One signal of a message.
    Signal(MessageKind, &'static SignalLayout),
}

impl Target {
    /// Whether frames with `id` are targeted.
    pub(crate) fn hits(&self, codec: &Codec, id: u32) -> bool {
        match self {
            Target::Messages(ks) => ks.iter().flatten().any(|&k| codec.id(k) == id),
            Target::Signal(k, _) => codec.id(*k) == id,
        }
    }

    /// The message of a one-message target.
    pub fn message(&self) -> Option<MessageKind> {
        match *self {
            Target::Messages([Some(k), None]) => Some(k),
            Target::Signal(k, _) => Some(k),
            _ => None,
        }
    }
}

/// A fault's `target`, resolved: a process (`kill_process`) or a message or signal on the bus.
/// It is written back as the name it was read from.
#[derive(Debug, Clone, PartialEq)]
pub enum FaultTarget {
    /// A node's process ("plant" or "controller").
    Process(NodeName),
    /// A message or signal, with the name that gave it (a message has several: `command` and
    /// `CurrentCommand`; a signal too: `Speed` and `SpeedFeedback.Speed`).
    Bus(Target, String),
}

impl FaultTarget {
    /// Resolves `name`: "plant" and "controller" are processes, anything else goes through
    /// [`parse_target`] (and its error says what is wrong).
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "plant" => Ok(FaultTarget::Process(NodeName::Plant)),
            "controller" => Ok(FaultTarget::Process(NodeName::Controller)),
            _ => parse_target(name).map(|t| FaultTarget::Bus(t, name.to_string())),
        }
    }

    /// The name it was given.
    pub fn name(&self) -> &str {
        match self {
            FaultTarget::Process(n) => n.name(),
            FaultTarget::Bus(_, name) => name,
        }
    }

    /// The process it names, if it names one.
    pub fn process(&self) -> Option<NodeName> {
        match *self {
            FaultTarget::Process(n) => Some(n),
            FaultTarget::Bus(..) => None,
        }
    }

    /// The message or signal it names, if it names one.
    pub fn bus(&self) -> Option<Target> {
        match *self {
            FaultTarget::Process(_) => None,
            FaultTarget::Bus(t, _) => Some(t),
        }
    }
}

impl fmt::Display for FaultTarget {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl Serialize for FaultTarget {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for FaultTarget {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        FaultTarget::parse(&name).map_err(de::Error::custom)
    }
}

/// The messages a fault may target: every message of the DBC but the rig's `RigControl`.
const TARGETS: [MessageKind; 4] = [
    MessageKind::CurrentCommand,
    MessageKind::SpeedFeedback,
    MessageKind::ControllerStatus,
    MessageKind::PlantStatus,
];

/// Resolves a fault's `target` by DBC message or signal name (see the module documentation).
pub fn parse_target(name: &str) -> Result<Target, String> {
    let codec = ifoc_protocol::bundled_codec();
    let one = |k| Target::Messages([Some(k), None]);
    match name {
        "command" => return Ok(one(MessageKind::CurrentCommand)),
        "feedback" => return Ok(one(MessageKind::SpeedFeedback)),
        "status" => {
            return Ok(Target::Messages([
                Some(MessageKind::ControllerStatus),
                Some(MessageKind::PlantStatus),
            ]))
        }
        _ => {}
    }
    if name == MessageKind::RigControl.name() {
        return Err(
            "RigControl is the rig's own message (it starts and stops the run) and no fault target"
                .into(),
        );
    }
    if let Some(k) = TARGETS.iter().find(|k| k.name() == name) {
        return Ok(one(*k));
    }
    let signal_of = |k: MessageKind, s: &str| -> Option<&'static SignalLayout> {
        codec.layout(k).signals().iter().find(|g| g.name() == s)
    };
    if let Some((m, s)) = name.split_once('.') {
        let Some(&k) = TARGETS.iter().find(|k| k.name() == m) else {
            return Err(format!(
                "unknown message {m:?} in target {name:?}; the messages are {}",
                names()
            ));
        };
        return signal_of(k, s)
            .map(|g| Target::Signal(k, g))
            .ok_or_else(|| {
                format!(
                    "message {m} has no signal {s:?}; its signals are {}",
                    codec
                        .layout(k)
                        .signals()
                        .iter()
                        .map(|g| g.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            });
    }
    let found: Vec<(MessageKind, &'static SignalLayout)> = TARGETS
        .iter()
        .filter_map(|&k| signal_of(k, name).map(|g| (k, g)))
        .collect();
    match found.as_slice() {
        [(k, g)] => Ok(Target::Signal(*k, g)),
        [] => Err(format!(
            "unknown target {name:?}: name a message ({}, or command, feedback, status) or a signal (Message.Signal, as in protocol/ifoc.dbc)",
            names()
        )),
        many => Err(format!(
            "signal {name:?} is in {}: say which, as Message.{name}",
            many.iter()
                .map(|(k, _)| k.name())
                .collect::<Vec<_>>()
                .join(" and ")
        )),
    }
}

fn names() -> String {
    TARGETS
        .iter()
        .map(|k| k.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The classes a node's E2E receiver counts, as a `detected` expectation names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum E2eClass {
    /// A frame whose CRC (over the run identity too) does not match.
    WrongCrc,
    /// A frame that repeats the previous alive counter.
    RepeatedCounter,
    /// An accepted frame after a gap in the alive counter.
    LostFrames,
    /// A frame of the wrong length.
    WrongLength,
    /// No valid frame within the receive timeout.
    Timeout,
    /// A frame of another run (its CRC matches another run identity's).
    WrongRun,
    /// An error frame on the bus (counted by every receiver that gets it).
    ErrorFrame,
}

impl E2eClass {
    /// All of them, in the order of the nodes' event names (`nodes::DETECTED`).
    pub const ALL: [E2eClass; 7] = [
        E2eClass::WrongCrc,
        E2eClass::RepeatedCounter,
        E2eClass::LostFrames,
        E2eClass::WrongLength,
        E2eClass::Timeout,
        E2eClass::WrongRun,
        E2eClass::ErrorFrame,
    ];

    /// How many of this class `s` counts.
    pub fn count(self, s: &RxStats) -> u64 {
        match self {
            E2eClass::WrongCrc => s.wrong_crc,
            E2eClass::RepeatedCounter => s.repeated_counter,
            E2eClass::LostFrames => s.lost,
            E2eClass::WrongLength => s.wrong_length,
            E2eClass::Timeout => s.timeouts,
            E2eClass::WrongRun => s.wrong_run,
            E2eClass::ErrorFrame => s.error_frames,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "t"
duration = 10.0
kappa = 4
speed_ref = 100.0
load = { initial = 0.0, segment = [
  { from = 0.0, until = 2.0, kind = "hold" },
  { from = 2.0, until = 8.0, kind = "ramp", to = 3.0 },
  { from = 8.0, until = 10.0, kind = "step", to = 1.0 },
] }

[drive]
u2_0 = 3.0
kp = 0.2
ki = 4.0

[[fault]]
kind = "drop_frames"
target = "command"
at = 5.0
duration = 0.1

[[expect]]
kind = "jump_up"
tolerance = 0.01
"#;

    fn parse(s: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_str_at(s, Path::new("s.toml"))
    }

    #[test]
    fn a_good_file_parses_with_defaults() {
        let s = parse(GOOD).unwrap();
        assert_eq!(s.kappa.value(3.0), 4.0);
        assert_eq!(s.motor, MotorParams::PAPER_1CV);
        assert_eq!(s.drive.u2_0, 3.0);
        assert_eq!(s.rates, Rates::default());
        assert_eq!(s.load.value(1.0), 0.0);
        assert!((s.load.value(5.0) - 1.5).abs() < 1e-12);
        assert_eq!(s.load.value(8.0), 1.0);
        assert_eq!(s.load.value(20.0), 1.0);
        assert_eq!(s.faults.len(), 1);
        assert_eq!(s.expect[0].kind, ExpectKind::JumpUp);
    }

    fn err_of(s: &str) -> ScenarioError {
        parse(s).unwrap_err()
    }

    #[test]
    fn unknown_key_is_an_error_with_line_and_column() {
        let e = err_of(&GOOD.replace("ki = 4.0", "ki = 4.0\nkd = 1.0"));
        assert!(e.message.contains("kd"), "{e}");
        assert_eq!(e.line, 16, "{e}");
        assert_eq!(e.column, 1, "{e}");
        assert!(e.to_string().starts_with("s.toml:16:1:"), "{e}");
    }

    #[test]
    fn impossible_values_name_the_field() {
        let e = err_of(&GOOD.replace("u2_0 = 3.0", "u2_0 = 0.0"));
        assert!(
            e.message.contains("u2_0 must be in [0.01, 1000] A, got 0"),
            "{e}"
        );
        assert_eq!(e.line, 13);
        let e = err_of(&GOOD.replace("kappa = 4", "kappa = -1"));
        assert!(
            e.message.contains("kappa") && e.message.contains("[0.01, 100]"),
            "{e}"
        );
        let e = err_of(&GOOD.replace("kappa = 4", "kappa = \"four\""));
        assert!(e.message.contains("a number or a profile table"), "{e}");
    }

    #[test]
    fn gaps_and_overlaps_are_errors() {
        let e = err_of(&GOOD.replace("{ from = 2.0, until = 8.0", "{ from = 2.5, until = 8.0"));
        assert!(e.message.contains("gap"), "{e}");
        assert_eq!(e.line, 8);
        let e = err_of(&GOOD.replace("{ from = 2.0, until = 8.0", "{ from = 1.5, until = 8.0"));
        assert!(e.message.contains("overlaps"), "{e}");
        let e = err_of(&GOOD.replace("until = 10.0, kind", "until = 9.0, kind"));
        assert!(e.message.contains("before the run's duration"), "{e}");
        let e = err_of(&GOOD.replace("kind = \"ramp\", to = 3.0", "kind = \"ramp\""));
        assert!(e.message.contains("needs `to`"), "{e}");
    }

    #[test]
    fn unknown_fault_kind_is_an_error() {
        let e = err_of(&GOOD.replace("drop_frames", "melt_down"));
        assert!(e.message.contains("melt_down"), "{e}");
        assert_eq!(e.line, 18);
        let e = err_of(&GOOD.replace("target = \"command\"", "target = \"engine\""));
        assert!(e.message.contains("unknown target"), "{e}");
    }

    #[test]
    fn every_fault_kind_checks_its_target_window_and_parameters() {
        // The [[fault]] of GOOD starts at line 17; each replacement keeps it there.
        let with = |body: &str| {
            GOOD.replace(
                "kind = \"drop_frames\"\ntarget = \"command\"\nat = 5.0\nduration = 0.1",
                body,
            )
        };
        let ok = |body: &str| {
            parse(&with(body)).unwrap_or_else(|e| panic!("{body}: {e}"));
        };
        let bad = |body: &str, says: &str| {
            let e = err_of(&with(body));
            assert!(e.message.contains(says), "{body}: {e}");
            assert_eq!(e.line, 17, "{body}: {e}");
        };
        let bus = "\n[bus]\nbitrate = 500000\n";
        ok("kind = \"frozen\"\ntarget = \"SpeedFeedback\"\nat = 1\nduration = 1");
        ok("kind = \"signal_offset\"\ntarget = \"SpeedFeedback.Speed\"\nat = 1\nduration = 1\noffset = 2.5");
        ok("kind = \"signal_gain\"\ntarget = \"Speed\"\nat = 1\nduration = 1\ngain = 0.9");
        ok("kind = \"signal_stuck\"\ntarget = \"CurrentCommand.Iq\"\nat = 1\nduration = 1\nvalue = 0");
        ok("kind = \"random_loss\"\ntarget = \"feedback\"\nat = 1\nduration = 1\nprobability = 0.2\nseed = 4");
        ok("kind = \"jitter\"\ntarget = \"command\"\nat = 1\nduration = 1\njitter = 0.001");
        ok("kind = \"wrong_length\"\ntarget = \"command\"\nat = 1\nduration = 1\nlen = 6");
        ok("kind = \"error_frames\"\nat = 1\nduration = 1\nrate = 500");
        let babble = "kind = \"babbling\"\nid = 0\nat = 1\nduration = 1\nrate = 5000";
        parse(&format!("{}{bus}", with(babble))).unwrap();
        bad(babble, "needs a bus with a bitrate");
        bad(
            "kind = \"frozen\"\ntarget = \"SpeedFeedback.Speed\"\nat = 1\nduration = 1",
            "acts on whole frames",
        );
        bad("kind = \"signal_offset\"\ntarget = \"SpeedFeedback\"\nat = 1\nduration = 1\noffset = 1", "acts on one signal");
        bad("kind = \"signal_offset\"\ntarget = \"SpeedFeedback.Sped\"\nat = 1\nduration = 1\noffset = 1", "has no signal \"Sped\"");
        bad("kind = \"signal_offset\"\ntarget = \"SpeedFeedback.FbCrc\"\nat = 1\nduration = 1\noffset = 1", "E2E protection");
        bad(
            "kind = \"signal_offset\"\ntarget = \"Speed\"\nat = 1\nduration = 1",
            "needs `offset`",
        );
        bad(
            "kind = \"signal_offset\"\ntarget = \"Speed\"\nat = 1\nduration = 1\noffset = nan",
            "finite",
        );
        bad("kind = \"signal_gain\"\ntarget = \"Speed\"\nat = 1\nduration = 1\ngain = 2\noffset = 1", "takes no `offset`");
        bad("kind = \"random_loss\"\ntarget = \"feedback\"\nat = 1\nduration = 1\nprobability = 1.5", "probability must be in (0, 1]");
        bad(
            "kind = \"jitter\"\ntarget = \"feedback\"\nat = 1\nduration = 1\njitter = -1",
            "jitter must be > 0",
        );
        bad(
            "kind = \"wrong_length\"\ntarget = \"feedback\"\nat = 1\nduration = 1\nlen = 8",
            "another (0 to 7)",
        );
        bad(
            "kind = \"wrong_length\"\ntarget = \"feedback\"\nat = 1\nduration = 1",
            "needs `len`",
        );
        bad(
            "kind = \"drop_frames\"\ntarget = \"command\"\nat = 1\nduration = 1\nlen = 3",
            "takes no `len`",
        );
        bad(
            "kind = \"babbling\"\nid = 4096\nat = 1\nduration = 1\nrate = 10",
            "11-bit",
        );
        bad(
            "kind = \"babbling\"\nid = 1\ntarget = \"command\"\nat = 1\nduration = 1\nrate = 10",
            "not both",
        );
        bad(
            "kind = \"error_frames\"\ntarget = \"command\"\nat = 1\nduration = 1\nrate = 10",
            "takes no `target`",
        );
        bad(
            "kind = \"error_frames\"\nat = 1\nduration = 1\nrate = 1e9",
            "beyond",
        );
        bad(
            "kind = \"drop_frames\"\ntarget = \"RigControl\"\nat = 1\nduration = 1",
            "rig's own",
        );
        bad(
            "kind = \"drop_frames\"\ntarget = \"Speed\"\nat = 1\nduration = 1",
            "name the message (SpeedFeedback)",
        );
        bad(
            "kind = \"drop_frames\"\ntarget = \"command\"\nat = 9.5\nduration = 1",
            "after the end of the run",
        );
        bad(
            "kind = \"drop_frames\"\ntarget = \"command\"\nat = 10\nduration = 1",
            "not before the end of the run",
        );
        bad(
            "kind = \"kill_process\"\ntarget = \"gateway\"\nat = 1",
            "unknown process",
        );
        let e = err_of(&format!("{GOOD}\n[bus]\nbitrate = 2000000\n"));
        assert!(e.message.contains("bus.bitrate = 2000000"), "{e}");
    }

    #[test]
    fn fault_targets_are_resolved_when_read_and_written_back_as_named() {
        // A name that resolves to nothing is refused by the parse, at the fault's line.
        let e = err_of(&GOOD.replace("target = \"command\"", "target = \"SpeedFeedback.Sped\""));
        assert!(e.message.contains("has no signal \"Sped\""), "{e}");
        assert_eq!(e.line, 17, "{e}");
        let e = toml::from_str::<Fault>(
            "kind = \"drop_frames\"\ntarget = \"engine\"\nat = 1\nduration = 1",
        )
        .unwrap_err();
        assert!(e.to_string().contains("unknown target \"engine\""), "{e}");
        let e = toml::from_str::<FaultTarget>("\"Feedback\"");
        assert!(e.is_err());
        // Targets by every kind of name: resolved, and written back as the file gave them.
        let src = GOOD.replace(
            "kind = \"drop_frames\"\ntarget = \"command\"\nat = 5.0\nduration = 0.1",
            "kind = \"drop_frames\"\ntarget = \"command\"\nat = 5.0\nduration = 0.1\n\n\
             [[fault]]\nkind = \"signal_gain\"\ntarget = \"Speed\"\nat = 6\nduration = 1\ngain = 0.9\n\n\
             [[fault]]\nkind = \"frozen\"\ntarget = \"SpeedFeedback\"\nat = 7\nduration = 1\n\n\
             [[fault]]\nkind = \"kill_process\"\ntarget = \"controller\"\nat = 9",
        );
        let s = parse(&src).unwrap();
        let targets: Vec<Option<FaultTarget>> = s.faults.iter().map(|f| f.target.clone()).collect();
        assert_eq!(
            targets,
            [
                Some(FaultTarget::Bus(
                    parse_target("command").unwrap(),
                    "command".into()
                )),
                Some(FaultTarget::Bus(
                    parse_target("SpeedFeedback.Speed").unwrap(),
                    "Speed".into()
                )),
                Some(FaultTarget::Bus(
                    parse_target("SpeedFeedback").unwrap(),
                    "SpeedFeedback".into()
                )),
                Some(FaultTarget::Process(NodeName::Controller)),
            ]
        );
        let names: Vec<&str> = s
            .faults
            .iter()
            .filter_map(|f| f.target.as_ref())
            .map(|t| t.name())
            .collect();
        assert_eq!(names, ["command", "Speed", "SpeedFeedback", "controller"]);
        for f in &s.faults {
            let toml = toml::to_string(f).unwrap();
            assert_eq!(&toml::from_str::<Fault>(&toml).unwrap(), f, "{toml}");
            let json = serde_json::to_string(f).unwrap();
            assert_eq!(&serde_json::from_str::<Fault>(&json).unwrap(), f, "{json}");
        }
        // The scenario with its faults written back as TOML, read again.
        let head = &src[..src.find("[[fault]]").unwrap()];
        let tail = &src[src.find("[[expect]]").unwrap()..];
        let written: String = s
            .faults
            .iter()
            .map(|f| format!("[[fault]]\n{}\n", toml::to_string(f).unwrap()))
            .collect();
        let again =
            parse(&format!("{head}{written}{tail}")).unwrap_or_else(|e| panic!("{e}\n{written}"));
        assert_eq!(again.faults, s.faults);
    }

    #[test]
    fn cursor_evaluation_equals_plain_evaluation() {
        let s = parse(GOOD).unwrap();
        let mut c = ProfileCursor::default();
        for i in 0..=2400 {
            let t = i as f64 * 0.005;
            assert_eq!(s.load.value_at(t, &mut c), s.load.value(t), "t = {t}");
        }
        // Going back in time restarts the search.
        assert_eq!(s.load.value_at(1.0, &mut c), 0.0);
        assert!((s.load.value_at(5.0, &mut c) - 1.5).abs() < 1e-12);
    }

    #[test]
    fn ramp_rate_rescaling_keeps_values_and_holds() {
        let s = parse(GOOD).unwrap();
        let (p, extra) = s.load.with_ramp_rate(0.25);
        // The 0 → 3 N·m ramp over 6 s becomes 12 s.
        assert!((extra - 6.0).abs() < 1e-12);
        assert_eq!(p.value(1.0), 0.0);
        assert!((p.value(2.0 + 6.0) - 1.5).abs() < 1e-12);
        assert!((p.value(14.0 - 1e-9) - 3.0).abs() < 1e-6);
        assert_eq!(p.value(14.0), 1.0);
        assert_eq!(p.segments.last().unwrap().until, 16.0);
    }

    /// Values outside their range of `domain::TABLE`, each refused at its line and column with
    /// the range and unit in the message.
    #[test]
    fn values_outside_their_domain_are_located() {
        let cases: &[(&str, &str, &str, usize)] = &[
            (
                "kp = 0.2",
                "kp = 1e305",
                "kp must be in [1e-5, 100] A s/rad, got 1e305",
                14,
            ),
            (
                "u2_0 = 3.0",
                "u2_0 = 1e50",
                "u2_0 must be in [0.01, 1000] A",
                13,
            ),
            (
                "kappa = 4",
                "kappa = 1e308",
                "kappa: value at t = 0 must be in [0.01, 100]",
                4,
            ),
            (
                "speed_ref = 100.0",
                "speed_ref = 1e308",
                "[-1e4, 1e4] rad/s",
                5,
            ),
            (
                "kind = \"ramp\", to = 3.0",
                "kind = \"ramp\", to = 1e308",
                "load: `to` must be in [-1e5, 1e5] N·m",
                8,
            ),
            (
                "duration = 10.0",
                "duration = 1e308",
                "duration must be in (0, 1e6] s",
                3,
            ),
            ("at = 5.0", "at = 1e300", "at must be in [0, 1e6] s", 20),
            (
                "duration = 0.1",
                "duration = 1e300",
                "duration must be in (0, 1e6] s, got 1e300",
                21,
            ),
            (
                "tolerance = 0.01",
                "tolerance = 1.5",
                "tolerance must be in (0, 0.5], got 1.5",
                25,
            ),
        ];
        for (from, to, want, line) in cases {
            let text = GOOD.replace(from, to);
            assert_ne!(text, GOOD, "{from}");
            let e = err_of(&text);
            assert!(e.message.contains(want), "{to}: {e}");
            assert_eq!(e.line, *line, "{to}: {e}");
            assert!(e.column > 0, "{e}");
        }
        let rates = |p: &str| {
            format!("{GOOD}\n[rates]\nplant_hz = {p}\ncontrol_hz = 1000\nfeedback_hz = 1000\n")
        };
        let e = err_of(&rates("1e308"));
        assert!(e.message.contains("plant_hz must be in [1, 1e6] Hz"), "{e}");
        assert_eq!(e.line, 28, "{e}");
        // Between fields: duration × plant_hz must fit the step budget.
        let e = err_of(
            &GOOD
                .replace("duration = 10.0", "duration = 1e5")
                .replace("until = 10.0", "until = 1e5"),
        );
        assert!(e.message.contains("plant steps") && e.line == 3, "{e}");
        let e = err_of(
            &rates("1e6")
                .replace("duration = 10.0", "duration = 200")
                .replace("until = 10.0", "until = 200"),
        );
        assert!(e.message.contains("plant steps") && e.line == 27, "{e}");
        // Between fields: the normalised load stays within the theory's domain.
        let e = err_of(
            &GOOD
                .replace("u2_0 = 3.0", "u2_0 = 0.01")
                .replace("to = 3.0", "to = 1e5"),
        );
        assert!(e.message.contains("r*") && e.line == 6, "{e}");
    }

    #[test]
    fn an_expectation_window_must_lie_in_the_run() {
        let bound = |after: &str| {
            format!("{GOOD}\n[[expect]]\nkind = \"speed_error\"\nmax = 5.0\nafter = {after}\n")
        };
        assert!(parse(&bound("2.0")).is_ok());
        let e = err_of(&bound("1e9"));
        assert!(e.message.contains("after must be in [0, 1e6] s"), "{e}");
        assert_eq!((e.line, e.column), (30, 9), "{e}");
        let e = err_of(&bound("nan"));
        assert!(
            e.message.contains("after must be in") && e.message.contains("NaN"),
            "{e}"
        );
        let e = err_of(&bound("10.0"));
        assert!(
            e.message.contains("not before the end of the run") && e.line == 27,
            "{e}"
        );
        let e = err_of(&bound("-1.0"));
        assert!(e.message.contains("after must be in"), "{e}");
    }

    #[test]
    fn a_timeout_no_longer_than_its_period_is_refused() {
        let slow = "\n[rates]\nplant_hz = 100\ncontrol_hz = 10\nfeedback_hz = 50\n";
        let e = err_of(&format!("{GOOD}{slow}"));
        assert!(
            e.message.contains("command_timeout") && e.message.contains("control period"),
            "{e}"
        );
        let e = err_of(&format!(
            "{GOOD}{slow}[safety]\ncommand_timeout = 0.3\nfeedback_timeout = 0.02\n"
        ));
        assert!(e.message.contains("feedback_timeout"), "{e}");
        assert!(parse(&format!(
            "{GOOD}{slow}[safety]\ncommand_timeout = 0.3\nfeedback_timeout = 0.05\n"
        ))
        .is_ok());
    }

    #[test]
    fn rates_must_divide() {
        let e = err_of(&format!(
            "{GOOD}\n[rates]\nplant_hz = 10000\ncontrol_hz = 3000\nfeedback_hz = 1000\n"
        ));
        assert!(e.message.contains("integer multiple"), "{e}");
    }
}
