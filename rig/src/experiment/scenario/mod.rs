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

mod expect;
mod fault;
mod profile;
mod target;

pub use self::expect::*;
pub use self::fault::*;
pub use self::profile::*;
pub use self::target::*;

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

/// A section read as the domain type `T` itself (`[motor]` as [`MotorParams`], `[drive]` as
/// [`DriveSettings`]), each number first checked against the range its key has in
/// [`crate::experiment::domain::TABLE`], so that a value out of range is refused at its own line
/// and column. `T` alone lists the fields: missing and unknown keys are `T`'s errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ranged<T>(pub T);

impl<'de, T: serde::de::DeserializeOwned> Deserialize<'de> for Ranged<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Section<T>(std::marker::PhantomData<T>);
        impl<'de, T: serde::de::DeserializeOwned> Visitor<'de> for Section<T> {
            type Value = T;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a table")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<T, A::Error> {
                let mut table = toml::Table::new();
                let fields = fields_of::<T>();
                while let Some(key) = m.next_key_seed(KnownKey(fields))? {
                    let value = m.next_value_seed(InRange(&key))?;
                    table.insert(key, value);
                }
                T::deserialize(toml::Value::Table(table))
                    .map_err(|e| de::Error::custom(e.message()))
            }
        }
        d.deserialize_map(Section(std::marker::PhantomData))
            .map(Ranged)
    }
}

/// The field names of the struct `T` deserializes as (none if it is no struct): what serde's
/// derive hands to `deserialize_struct`, caught by a deserializer that reads nothing else.
fn fields_of<'de, T: Deserialize<'de>>() -> &'static [&'static str] {
    struct Probe<'a>(&'a mut &'static [&'static str]);
    impl<'de> Deserializer<'de> for Probe<'_> {
        type Error = de::value::Error;
        fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Self::Error> {
            Err(de::Error::custom("not a struct"))
        }
        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            fields: &'static [&'static str],
            _: V,
        ) -> Result<V::Value, Self::Error> {
            *self.0 = fields;
            Err(de::Error::custom("fields read"))
        }
        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes
            byte_buf option unit unit_struct newtype_struct seq tuple tuple_struct map enum
            identifier ignored_any
        }
    }
    let mut fields: &'static [&'static str] = &[];
    let _ = T::deserialize(Probe(&mut fields));
    fields
}

/// A key of a section, refused where it stands if the section's type has no such field.
struct KnownKey(&'static [&'static str]);

impl<'de> de::DeserializeSeed<'de> for KnownKey {
    type Value = String;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<String, D::Error> {
        let key = String::deserialize(d)?;
        if self.0.is_empty() || self.0.contains(&key.as_str()) {
            Ok(key)
        } else {
            Err(de::Error::unknown_field(&key, self.0))
        }
    }
}

/// The value of the key it names: a number in that key's range if the domain table has one,
/// anything otherwise (for the section's own type to accept or refuse).
struct InRange<'a>(&'a str);

impl<'de> de::DeserializeSeed<'de> for InRange<'_> {
    type Value = toml::Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<toml::Value, D::Error> {
        if crate::experiment::domain::TABLE
            .iter()
            .any(|r| r.name == self.0)
        {
            in_range(d, self.0, self.0).map(toml::Value::Float)
        } else {
            toml::Value::deserialize(d)
        }
    }
}

/// `[rates]`: sampling of the plant integrator, the controller and the speed feedback.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
    motor: Option<Ranged<MotorParams>>,
    #[serde(default)]
    drive: Option<Spanned<Ranged<DriveSettings>>>,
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
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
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
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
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
        let motor: MotorParams = raw.motor.map_or(MotorParams::PAPER_1CV, |m| m.0);
        let drive_span = raw.drive.as_ref().map(|d| d.span());
        let drive: DriveSettings = raw
            .drive
            .map_or(DriveSettings::DEFAULT, |d| d.into_inner().0);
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

    /// `[motor]` and `[drive]` are read as `MotorParams` and `DriveSettings` themselves: their
    /// fields are those types' fields, a missing one is refused at the section, and a value
    /// out of its range at its own line.
    #[test]
    fn motor_and_drive_sections_are_read_as_the_domain_types() {
        assert_eq!(fields_of::<MotorParams>(), ["c1", "c2", "c3", "c4", "c5"]);
        assert_eq!(
            fields_of::<DriveSettings>(),
            ["u2_0", "kp", "ki", "iq_limit"]
        );
        assert!(fields_of::<f64>().is_empty());
        let motor = "\n[motor]\nc1 = 10.0\nc2 = 1.5\nc3 = 0.5\nc4 = 1000\nc5 = 3.0\n";
        let s = parse(&format!("{GOOD}{motor}")).unwrap();
        assert_eq!(
            s.motor,
            MotorParams {
                c1: 10.0,
                c2: 1.5,
                c3: 0.5,
                c4: 1000.0,
                c5: 3.0
            },
            "an integer reads as a number too"
        );
        let e = err_of(&format!("{GOOD}{}", motor.replace("c5 = 3.0\n", "")));
        assert!(e.message.contains("missing field `c5`"), "{e}");
        let lines = GOOD.lines().count();
        let e = err_of(&format!("{GOOD}{}", motor.replace("c3 = 0.5", "c3 = -1")));
        assert!(e.message.starts_with("c3 must be in"), "{e}");
        assert_eq!(e.line, lines + 5, "{e}");
        let e = err_of(&format!(
            "{GOOD}{}",
            motor.replace("c3 = 0.5", "c3 = \"x\"")
        ));
        assert!(e.message.contains("invalid type: string"), "{e}");
        assert_eq!(e.line, lines + 5, "{e}");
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
    fn cursor_evaluation_equals_plain_evaluation_bit_for_bit_in_any_order() {
        // Every kind of segment, a step of no length and times back and forth, on the
        // boundaries, just beside them and past the end.
        let p = Profile {
            initial: 0.25,
            segments: vec![
                Segment {
                    from: 0.0,
                    until: 1.0,
                    kind: SegmentKind::Hold,
                    to: None,
                },
                Segment {
                    from: 1.0,
                    until: 3.0,
                    kind: SegmentKind::Ramp,
                    to: Some(2.0),
                },
                Segment {
                    from: 3.0,
                    until: 3.0,
                    kind: SegmentKind::Step,
                    to: Some(-1.0),
                },
                Segment {
                    from: 3.0,
                    until: 4.5,
                    kind: SegmentKind::Ramp,
                    to: Some(0.1),
                },
                Segment {
                    from: 4.5,
                    until: 6.0,
                    kind: SegmentKind::Step,
                    to: Some(7.0),
                },
                Segment {
                    from: 6.0,
                    until: 9.0,
                    kind: SegmentKind::Ramp,
                    to: Some(7.0),
                },
            ],
        };
        let mut times: Vec<f64> = (0..=2200).map(|i| f64::from(i) * 0.005 - 0.5).collect();
        for b in [0.0, 1.0, 3.0, 4.5, 6.0, 9.0_f64] {
            times.extend([b, f64::from_bits(b.to_bits() + 1), b - 1e-12, b + 1e-12]);
        }
        let mut order = times.clone();
        order.reverse();
        order.extend(times.iter().step_by(7));
        order.extend(times.iter().rev().step_by(3));
        for (sequence, ts) in [("forward", &times), ("mixed", &order)] {
            let mut c = ProfileCursor::default();
            for &t in ts.iter() {
                assert_eq!(
                    p.value_at(t, &mut c).to_bits(),
                    p.value(t).to_bits(),
                    "{sequence}: t = {t}"
                );
            }
        }
        // A constant has no segment to resume in.
        let k = Profile::constant(3.5);
        let mut c = ProfileCursor::default();
        assert!(times.iter().all(|&t| k.value_at(t, &mut c) == 3.5));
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
