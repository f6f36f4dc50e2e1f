//! `[[expect]]` entries: the checks on a run, and their check against the run and its faults.

use super::*;

/// Kinds of check on a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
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
    /// The trace columns (CSV names) the check reads; the fault reactions read the nodes'
    /// events besides. A run whose trace cannot measure one of them cannot judge the check.
    pub fn columns(self) -> &'static [&'static str] {
        match self {
            ExpectKind::JumpUp | ExpectKind::JumpDown | ExpectKind::NoJump => {
                &["t_s", "u3_a", "t_m_nm", "kappa", "w_ref_rad_s", "r"]
            }
            ExpectKind::SpeedError | ExpectKind::Recovers => &["t_s", "w_rad_s", "w_ref_rad_s"],
            ExpectKind::IqBound => &["t_s", "u3_a"],
            ExpectKind::SafeState | ExpectKind::Detected | ExpectKind::RidesThrough => &["t_s"],
        }
    }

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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
