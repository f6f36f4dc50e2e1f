//! `[[fault]]` entries: the kinds of fault, their parameters and targets as read, and their
//! check against the run they belong to.

use super::*;

/// Kinds of fault the rig can inject, as scenario data (what each does: [`crate::experiment::faults`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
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
/// Read through `RawFault`: its `target` is resolved then, against its kind, so that a
/// name that means nothing is refused where the file is read (at the entry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
#[derive(Deserialize, schemars::JsonSchema)]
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

/// One fault against a run of `duration` seconds on a bus of `bitrate` (none: no wire model).
pub(super) fn check_fault(f: &Fault, duration: f64, bitrate: Option<u32>) -> Result<(), String> {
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
