//! One experiment: a scenario's trace checked against the theory, whatever mode produced it.
//!
//! [`evaluate`] turns a trace (and the run's counters) into a [`RunReport`]: the jumps found in
//! the trace, the predicted folds at the κ and speed reference in force at each jump, and every
//! `[[expect]]` of the scenario with measured and predicted values side by side.

use crate::experiment::analysis::{hysteresis_width, Direction, Jump, JumpConfig, StreamingJumps};
use crate::experiment::nodes::NodeEvent;
use crate::experiment::scenario::{ExpectKind, FaultKind, FaultTarget, NodeName, Scenario};
use crate::experiment::trace::TraceRow;
use ifoc_theory::{fold_loads, ClosedLoop};
use serde::{Deserialize, Serialize};

/// Bumped when a field of `report.json` changes meaning or is removed.
pub const REPORT_SCHEMA_VERSION: u32 = 1;

/// Default relative tolerance of a jump expectation.
pub const DEFAULT_JUMP_TOLERANCE: f64 = 0.02;

/// The predicted folds at one κ and speed reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct PredictedFolds {
    /// κ.
    pub kappa: f64,
    /// Load of the jump up (N·m).
    pub load_up_nm: f64,
    /// Load of the jump down (N·m).
    pub load_down_nm: f64,
    /// How far codec quantization can move the upper fold (N·m): the tolerance for "not
    /// before the fold".
    pub quantization_nm: f64,
}

/// The folds of `s` at κ `kappa` and speed reference `w_ref`, or `None` for κ ≤ 3.
pub fn predicted_folds(s: &Scenario, kappa: f64, w_ref: f64) -> Option<PredictedFolds> {
    let cl = ClosedLoop {
        motor: s.motor,
        drive: s.drive,
        w_ref,
        kappa,
    };
    let (down, up) = fold_loads(kappa)?;
    let (r1, _) = ifoc_theory::fold_currents(kappa)?;
    // The codec rounds slip and q-current to their steps; the plant then runs with an effective
    // κ_eff = κ (1 + δslip/slip)/(1 + δiq/iq). Bound |Δκ|/κ by half a step of each, and map it to a
    // load shift through dT_up/dκ (central difference).
    let codec = ifoc_protocol::bundled_codec();
    let layout = codec.layout(ifoc_protocol::MessageKind::CurrentCommand);
    let q_slip = layout.signal("Slip").map_or(0.0, |s| s.factor());
    let q_iq = layout.signal("Iq").map_or(0.0, |s| s.factor());
    let slip = kappa * s.motor.c1 * r1;
    let iq = s.drive.u2_0 * r1;
    let rel = 0.5 * q_slip / slip + 0.5 * q_iq / iq;
    let dk = 1e-4 * kappa;
    let up_at = |k: f64| fold_loads(k).map_or(up, |(_, u)| u);
    let d_up_dk = (up_at(kappa + dk) - up_at(kappa - dk)) / (2.0 * dk) * cl.torque_scale();
    Some(PredictedFolds {
        kappa,
        load_up_nm: cl.load_for_r_star(up),
        load_down_nm: cl.load_for_r_star(down),
        quantization_nm: (d_up_dk * kappa * rel).abs(),
    })
}

/// One checked expectation.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct ExpectOutcome {
    /// The expectation's kind.
    pub kind: ExpectKind,
    /// Whether it held.
    pub pass: bool,
    /// Measured value (a load in N·m, a speed error in rad/s, a current in A), if any.
    pub measured: Option<f64>,
    /// Predicted or required value, if any.
    pub predicted: Option<f64>,
    /// The accepted interval for `measured`.
    pub accepted: Option<[f64; 2]>,
    /// What was compared, in words.
    pub detail: String,
}

/// Measurements taken from the trace alone.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct Measurements {
    /// Jumps found, in time order.
    pub jumps: Vec<Jump>,
    /// First jump up's load minus the next jump down's (N·m).
    pub hysteresis_nm: Option<f64>,
    /// Largest |w_ref − w| over the trace after 1 s (rad/s).
    pub max_speed_error: f64,
    /// Largest |u3| over the trace (A).
    pub max_iq: f64,
    /// Rows in the trace.
    pub rows: usize,
}

/// Whether a run covered what it was asked to: its whole duration, with every value finite.
///
/// A run that stopped early (interrupted, a node that died without a fault scheduling it, a
/// trace that ends before the scenario does) is *incomplete*; a trace with a NaN or an infinite
/// value has *diverged*. Either fails the run, whatever its expectations say.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Validity {
    /// The run covered its whole duration (no reason below).
    pub complete: bool,
    /// Why it is incomplete, one line each.
    pub incomplete: Vec<String>,
    /// The first non-finite trace value, if any.
    pub diverged: Option<Divergence>,
    /// Simulated time the trace covers, from its first to its last row (s).
    pub covered_s: f64,
    /// Trace columns the run could not measure (a real device's inside): empty cells in
    /// `trace.csv`, read by no check.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unmeasured: Vec<String>,
}

/// The first non-finite value of a trace.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Divergence {
    /// When (s), the row's time.
    pub t: f64,
    /// Which trace column (its CSV name).
    pub quantity: String,
    /// The value, as text (`NaN`, `inf`, `-inf`).
    pub value: String,
}

impl Validity {
    /// A run that covered its duration with every value finite.
    pub fn ok(&self) -> bool {
        self.complete && self.diverged.is_none()
    }
}

/// Which mode produced a run's trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// The in-process simulation (`rig sim`, campaigns in-process).
    Sim,
    /// The node processes over a CAN bus (`rig run`, vcan or a real interface).
    Bus,
}

impl std::fmt::Display for RunMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RunMode::Sim => "sim",
            RunMode::Bus => "bus",
        })
    }
}

/// A run's report: `report.json`.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct RunReport {
    /// [`REPORT_SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Which mode produced the trace: `sim` or `bus`.
    pub mode: RunMode,
    /// The scenario as run.
    pub scenario: Scenario,
    /// Predicted folds at the scenario's κ at t = 0 (none for κ ≤ 3).
    pub prediction: Option<PredictedFolds>,
    /// What the trace shows.
    pub measurements: Measurements,
    /// Every expectation with its outcome.
    pub expectations: Vec<ExpectOutcome>,
    /// Whether the run covered its duration with finite values.
    pub validity: Validity,
    /// The run is valid and all expectations held.
    pub passed: bool,
    /// Mode-specific figures (counters, timing), free-form.
    pub extra: serde_json::Value,
}

/// A running maximum of |value| over the samples at or after a time, with their count. A
/// non-finite value makes the maximum NaN (never skipped, as `f64::max` would).
#[derive(Debug, Clone, Copy)]
struct MaxAbsAfter {
    after: f64,
    /// End of the window (exclusive; infinite: the run's end).
    until: f64,
    max: f64,
    n: usize,
}

impl MaxAbsAfter {
    fn new(after: f64) -> Self {
        Self::between(after, f64::INFINITY)
    }

    fn between(after: f64, until: f64) -> Self {
        MaxAbsAfter {
            after,
            until,
            max: 0.0,
            n: 0,
        }
    }

    fn push(&mut self, t: f64, v: f64) {
        if t >= self.after && t < self.until {
            let v = v.abs();
            self.max = if v.is_nan() || self.max.is_nan() {
                f64::NAN
            } else {
                self.max.max(v)
            };
            self.n += 1;
        }
    }
}

fn check_jump(
    s: &Scenario,
    e: &crate::experiment::scenario::Expect,
    jumps: &[Jump],
) -> ExpectOutcome {
    let dir = if e.kind == ExpectKind::JumpUp {
        Direction::Up
    } else {
        Direction::Down
    };
    let tol = e.tolerance.unwrap_or(DEFAULT_JUMP_TOLERANCE);
    let Some(j) = jumps.iter().find(|j| j.direction == dir) else {
        return ExpectOutcome {
            kind: e.kind,
            pass: false,
            measured: None,
            predicted: None,
            accepted: None,
            detail: format!(
                "no jump {} found in the trace",
                if dir == Direction::Up { "up" } else { "down" }
            ),
        };
    };
    let at = j;
    let folds = predicted_folds(s, at.kappa, at.w_ref);
    let (predicted, q) = match (e.load, folds) {
        (Some(l), f) => (Some(l), f.map_or(0.0, |f| f.quantization_nm)),
        (None, Some(f)) => (
            Some(if dir == Direction::Up {
                f.load_up_nm
            } else {
                f.load_down_nm
            }),
            f.quantization_nm,
        ),
        (None, None) => (None, 0.0),
    };
    let Some(p) = predicted else {
        return ExpectOutcome {
            kind: e.kind,
            pass: false,
            measured: Some(j.load_nm),
            predicted: None,
            accepted: None,
            detail: format!(
                "a jump at {:.4} N·m, but κ = {} has no fold to compare with",
                j.load_nm, at.kappa
            ),
        };
    };
    // A delayed jump comes after the fold in the direction the load moves: above it on a rising
    // load, below it on a falling one; never before it by more than the quantization shift.
    let accepted = if dir == Direction::Up {
        [p - q, p * (1.0 + tol)]
    } else {
        [p * (1.0 - tol), p + q]
    };
    let pass = j.load_nm >= accepted[0] && j.load_nm <= accepted[1];
    ExpectOutcome {
        kind: e.kind,
        pass,
        measured: Some(j.load_nm),
        predicted: Some(p),
        accepted: Some(accepted),
        detail: format!(
            "jump {} at t = {:.3} s, T_m = {:.4} N·m (load rate {:.4} N·m/s); predicted fold {:.4} N·m at κ = {}; accepted [{:.4}, {:.4}] (tolerance {:.1} %, quantization {:.2e} N·m)",
            if dir == Direction::Up { "up" } else { "down" },
            j.t_jump,
            j.load_nm,
            j.load_rate_nm_s,
            p,
            at.kappa,
            accepted[0],
            accepted[1],
            tol * 100.0,
            q
        ),
    }
}

/// The first non-finite value of a row, if any, named by its CSV column.
pub fn first_non_finite(r: &TraceRow) -> Option<Divergence> {
    first_non_finite_of(r, 0)
}

/// As [`first_non_finite`], leaving out the columns of `unmeasured` (a mask of positions).
pub fn first_non_finite_of(r: &TraceRow, unmeasured: u16) -> Option<Divergence> {
    let values = r.values();
    // Every row goes through here: first the common case, all finite, without a branch per
    // column (0 · v is ±0 for a finite v and NaN for an infinite or NaN one).
    if values.iter().fold(0.0, |acc, v| acc + 0.0 * v) == 0.0 {
        return None;
    }
    let i = values
        .iter()
        .enumerate()
        .position(|(i, v)| unmeasured & (1 << i) == 0 && !v.is_finite())?;
    Some(Divergence {
        t: r.t,
        quantity: crate::experiment::trace::CSV_HEADER
            .split(',')
            .nth(i)
            .unwrap_or("?")
            .into(),
        value: format!("{}", values[i]),
    })
}

/// How far a trace may end before the run's end and still count as covering it: one interval
/// of the trace, or of the slowest loop, plus rounding (s).
pub fn coverage_slack(s: &Scenario, rows: &[TraceRow]) -> f64 {
    let interval = match rows {
        [.., a, b] => (b.t - a.t).abs(),
        _ => 0.0,
    };
    slack_of(s, interval)
}

fn slack_of(s: &Scenario, interval: f64) -> f64 {
    interval.max(1.0 / s.rates.control_hz.min(s.rates.feedback_hz)) + 1e-9 * s.duration.max(1.0)
}

/// When the trace must reach for the run to count as covering its scenario: the duration, or
/// the instant a `kill_process` fault of the plant ends it (the plant is what is traced; the
/// scenario asked for that end).
pub fn expected_end(s: &Scenario) -> f64 {
    s.faults
        .iter()
        .filter(|f| {
            f.kind == FaultKind::KillProcess
                && f.target.as_ref().and_then(FaultTarget::process) == Some(NodeName::Plant)
        })
        .map(|f| f.at)
        .fold(s.duration, f64::min)
}

/// A trace checked row by row as it is recorded, in memory that does not grow with the run's
/// length: validity (coverage, the first non-finite value), the jumps (by
/// [`StreamingJumps`]), the measurements and every expectation's window. [`evaluate`] is the
/// same over a trace held whole; every mode goes through this.
#[derive(Debug, Clone)]
pub struct Evaluator<'a> {
    s: &'a Scenario,
    jumps: StreamingJumps,
    rows: usize,
    first_t: f64,
    last_t: f64,
    prev_t: f64,
    diverged: Option<Divergence>,
    speed_error: MaxAbsAfter,
    iq: MaxAbsAfter,
    /// One per `[[expect]]` (used by the bounds and `recovers` only).
    windows: Vec<MaxAbsAfter>,
    /// The nodes' events (safe states, E2E detections), for the fault reactions.
    events: Vec<(f64, NodeEvent)>,
    /// Columns the run does not measure ([`crate::experiment::trace::column_mask`]).
    unmeasured: u16,
}

/// Where `recovers` of fault `i` looks: from its end plus `within` to the start of the next
/// fault that starts after that end (or the run's end).
fn recovery_window(s: &Scenario, i: usize, within: f64) -> (f64, f64) {
    let f = &s.faults[i];
    let end = f.at + f.duration.unwrap_or(0.0);
    let next = s
        .faults
        .iter()
        .map(|g| g.at)
        .filter(|&a| a >= end)
        .fold(f64::INFINITY, f64::min);
    (end + within, next)
}

/// The end of the window `rides_through` of fault `i` looks at: its end plus the longer
/// receive timeout and two control periods.
fn ride_through_end(s: &Scenario, i: usize) -> f64 {
    let f = &s.faults[i];
    f.at + f.duration.unwrap_or(0.0)
        + s.safety.command_timeout.max(s.safety.feedback_timeout)
        + 2.0 / s.rates.control_hz
}

fn node_of(n: crate::experiment::scenario::NodeName) -> ifoc_protocol::Node {
    match n {
        crate::experiment::scenario::NodeName::Plant => ifoc_protocol::Node::Plant,
        crate::experiment::scenario::NodeName::Controller => ifoc_protocol::Node::Controller,
    }
}

/// A fault reaction checked on the run's events (and, for `recovers`, its window).
fn check_reaction(
    s: &Scenario,
    e: &crate::experiment::scenario::Expect,
    events: &[(f64, NodeEvent)],
    w: &MaxAbsAfter,
) -> ExpectOutcome {
    let i = e.fault.unwrap_or(0);
    let f = &s.faults[i];
    let fault = format!("fault {i} ({:?} at {} s)", f.kind, f.at);
    let out = |pass: bool, measured: Option<f64>, predicted: Option<f64>, accepted, detail| {
        ExpectOutcome {
            kind: e.kind,
            pass,
            measured,
            predicted,
            accepted,
            detail,
        }
    };
    match e.kind {
        ExpectKind::SafeState => {
            let node = node_of(
                e.node
                    .unwrap_or(crate::experiment::scenario::NodeName::Plant),
            );
            let within = e.within.unwrap_or(0.0);
            let first = events
                .iter()
                .filter(|(t, ev)| ev.is_safe_state() && ev.node() == node && *t >= f.at)
                .map(|(t, _)| *t)
                .next();
            let after = first.map(|t| t - f.at);
            let pass = after.is_some_and(|d| d <= within);
            out(
                pass,
                after,
                Some(within),
                Some([0.0, within]),
                match after {
                    Some(d) => format!(
                        "{node:?} safe state {:.1} ms after the start of {fault}; allowed {:.1} ms",
                        d * 1e3,
                        within * 1e3
                    ),
                    None => format!("no safe state of the {node:?} after the start of {fault}"),
                },
            )
        }
        ExpectKind::Detected => {
            let node = node_of(
                e.node
                    .unwrap_or(crate::experiment::scenario::NodeName::Plant),
            );
            let class = e
                .class
                .unwrap_or(crate::experiment::scenario::E2eClass::WrongCrc);
            let period = 1.0 / s.rates.control_hz;
            let within = e.within_periods.unwrap_or(0.0);
            let want = NodeEvent::Detected(node, class);
            // Over a bus each node keeps its own clock, started by the rig's `Start` at its own
            // period boundary: over a loaded bus a receiver's clock may lag the sender's (on
            // which the faults are applied) by a period or two, so the first faulty frame can
            // be counted up to two periods "before" the fault's start. Such a count is taken as
            // at the start ([`DETECTION_CLOCK_SKEW_PERIODS`]).
            let skew = DETECTION_CLOCK_SKEW_PERIODS * period;
            let first = events
                .iter()
                .filter(|(t, ev)| *ev == want && *t >= f.at - skew - 1e-9)
                .map(|(t, _)| *t)
                .next();
            let periods = first.map(|t| ((t - f.at) / period).max(0.0));
            out(
                periods.is_some_and(|p| p <= within),
                periods,
                Some(within),
                Some([0.0, within]),
                match periods {
                    Some(p) => format!(
                        "{node:?} counted {class:?} {p:.2} control periods after the start of {fault}; allowed {within}"
                    ),
                    None => format!(
                        "the {node:?} never counted {class:?} after the start of {fault}"
                    ),
                },
            )
        }
        ExpectKind::Recovers => {
            let max = e.max.unwrap_or(0.0);
            let (m, n) = (w.max, w.n);
            out(
                n > 0 && m <= max,
                (n > 0).then_some(m),
                Some(max),
                Some([0.0, max]),
                if n == 0 {
                    format!(
                        "no trace sample in [{}, {}) s after {fault}: nothing was checked",
                        w.after, w.until
                    )
                } else {
                    format!(
                        "max |w_ref − w| over {n} samples in [{:.3}, {}) s after {fault} is {m:.4} rad/s; bound {max} rad/s",
                        w.after,
                        if w.until.is_finite() { format!("{:.3}", w.until) } else { "the end".into() }
                    )
                },
            )
        }
        ExpectKind::RidesThrough => {
            let until = ride_through_end(s, i);
            let tripped: Vec<&(f64, NodeEvent)> = events
                .iter()
                .filter(|(t, ev)| ev.is_safe_state() && *t >= f.at && *t <= until)
                .collect();
            out(
                tripped.is_empty(),
                Some(tripped.len() as f64),
                Some(0.0),
                Some([0.0, 0.0]),
                match tripped.first() {
                    None => format!("no safe state from the start of {fault} to t = {until:.4} s"),
                    Some((t, ev)) => {
                        format!("{} at t = {t:.4} s, during or after {fault}", ev.what())
                    }
                },
            )
        }
        _ => unreachable!("not a fault reaction"),
    }
}

impl<'a> Evaluator<'a> {
    /// An evaluator for a trace of `s`.
    pub fn new(s: &'a Scenario) -> Self {
        let cl = ClosedLoop {
            motor: s.motor,
            drive: s.drive,
            w_ref: s.speed_ref.initial,
            kappa: s.kappa.initial,
        };
        Evaluator {
            s,
            jumps: StreamingJumps::new(cl.torque_scale(), JumpConfig::default()),
            rows: 0,
            first_t: 0.0,
            last_t: 0.0,
            prev_t: 0.0,
            diverged: None,
            speed_error: MaxAbsAfter::new(1.0),
            iq: MaxAbsAfter::new(0.0),
            windows: s
                .expect
                .iter()
                .map(|e| match (e.kind, e.fault) {
                    (ExpectKind::Recovers, Some(i)) => {
                        let (a, b) = recovery_window(s, i, e.within.unwrap_or(0.0));
                        MaxAbsAfter::between(a, b)
                    }
                    _ => MaxAbsAfter::new(e.after.unwrap_or(0.0)),
                })
                .collect(),
            events: Vec::new(),
            unmeasured: 0,
        }
    }

    /// Declares the trace columns (CSV names) the run cannot measure, before the first row:
    /// they are not checked for finite values, and an expectation that reads one is refused
    /// (the columns it reads are returned, with the expectation's kind, as the error).
    pub fn unmeasured(&mut self, names: &[&str]) -> Result<(), String> {
        let (mask, unknown) = crate::experiment::trace::column_mask(names);
        if !unknown.is_empty() {
            return Err(format!("not trace columns: {}", unknown.join(", ")));
        }
        for e in &self.s.expect {
            let needs: Vec<&str> = e
                .kind
                .columns()
                .iter()
                .copied()
                .filter(|c| names.contains(c))
                .collect();
            if !needs.is_empty() {
                return Err(format!(
                    "expectation {:?} reads {}, which this run cannot measure",
                    e.kind,
                    needs.join(", ")
                ));
            }
        }
        self.unmeasured = mask;
        Ok(())
    }

    /// Takes a node's event (a safe state, an E2E detection) at `t`.
    pub fn event(&mut self, t: f64, ev: NodeEvent) {
        self.events.push((t, ev));
    }

    /// Takes a run's events as the node processes report them, `(t, what)` with `what` as
    /// [`NodeEvent::what`] writes it (texts that name no event are skipped).
    pub fn events_named<'w>(&mut self, events: impl IntoIterator<Item = (f64, &'w str)>) {
        for (t, what) in events {
            if let Some(ev) = NodeEvent::from_what(what) {
                self.event(t, ev);
            }
        }
    }

    /// Takes the next row of the trace.
    pub fn push(&mut self, r: &TraceRow) {
        if self.rows == 0 {
            self.first_t = r.t;
            self.last_t = r.t;
        }
        self.rows += 1;
        self.prev_t = self.last_t;
        self.last_t = r.t;
        if self.diverged.is_none() {
            self.diverged = first_non_finite_of(r, self.unmeasured);
        }
        self.jumps.push(r);
        self.speed_error.push(r.t, r.w_ref - r.w);
        self.iq.push(r.t, r.u3);
        for (e, w) in self.s.expect.iter().zip(&mut self.windows) {
            match e.kind {
                ExpectKind::SpeedError | ExpectKind::Recovers => w.push(r.t, r.w_ref - r.w),
                ExpectKind::IqBound => w.push(r.t, r.u3),
                _ => {}
            }
        }
    }

    /// Rows taken so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    fn validity(&self) -> Validity {
        let s = self.s;
        let mut incomplete = Vec::new();
        let slack = slack_of(s, (self.last_t - self.prev_t).abs());
        let end = expected_end(s);
        if self.rows == 0 {
            incomplete.push("no trace was recorded".to_string());
        } else if self.last_t < end - slack {
            incomplete.push(format!(
                "the trace ends at t = {} s, before the run's end at {end} s",
                self.last_t
            ));
        }
        Validity {
            complete: incomplete.is_empty(),
            incomplete,
            diverged: self.diverged.clone(),
            covered_s: self.last_t - self.first_t,
            unmeasured: crate::experiment::trace::CSV_HEADER
                .split(',')
                .enumerate()
                .filter(|(i, _)| self.unmeasured & (1 << i) != 0)
                .map(|(_, c)| c.to_string())
                .collect(),
        }
    }

    /// The report of the trace taken, produced in `mode`, with mode-specific figures `extra`.
    pub fn finish(self, mode: RunMode, extra: serde_json::Value) -> RunReport {
        let s = self.s;
        let validity = self.validity();
        let rows = self.rows;
        let windows = self.windows;
        let mut events = self.events;
        events.sort_by(|a, b| a.0.total_cmp(&b.0));
        let jumps = self.jumps.finish();
        let measurements = Measurements {
            hysteresis_nm: hysteresis_width(&jumps),
            max_speed_error: self.speed_error.max,
            max_iq: self.iq.max,
            rows,
            jumps,
        };
        let expectations: Vec<ExpectOutcome> = s
            .expect
            .iter()
            .zip(&windows)
            .map(|(e, w)| match e.kind {
                // Nothing recorded proves nothing: every check fails.
                _ if rows == 0 => ExpectOutcome {
                    kind: e.kind,
                    pass: false,
                    measured: None,
                    predicted: None,
                    accepted: None,
                    detail: "no trace was recorded".into(),
                },
                ExpectKind::JumpUp | ExpectKind::JumpDown => check_jump(s, e, &measurements.jumps),
                ExpectKind::SafeState
                | ExpectKind::Detected
                | ExpectKind::Recovers
                | ExpectKind::RidesThrough => check_reaction(s, e, &events, w),
                ExpectKind::NoJump => ExpectOutcome {
                    kind: e.kind,
                    pass: measurements.jumps.is_empty(),
                    measured: Some(measurements.jumps.len() as f64),
                    predicted: Some(0.0),
                    accepted: Some([0.0, 0.0]),
                    detail: match measurements.jumps.first() {
                        None => "no jump in the trace".into(),
                        Some(j) => format!(
                            "{} jump(s); the first at t = {:.3} s, T_m = {:.4} N·m",
                            measurements.jumps.len(),
                            j.t_jump,
                            j.load_nm
                        ),
                    },
                },
                ExpectKind::SpeedError | ExpectKind::IqBound => {
                    let after = w.after;
                    let max = e.max.unwrap_or(0.0);
                    let (what, unit) = if e.kind == ExpectKind::SpeedError {
                        ("|w_ref − w|", "rad/s")
                    } else {
                        ("|u3|", "A")
                    };
                    let (m, n) = (w.max, w.n);
                    // A window that holds no sample checks nothing, and a NaN is no bound.
                    ExpectOutcome {
                        kind: e.kind,
                        pass: n > 0 && m <= max,
                        measured: (n > 0).then_some(m),
                        predicted: Some(max),
                        accepted: Some([0.0, max]),
                        detail: if n == 0 {
                            format!(
                                "no trace sample at or after t = {after} s: nothing was checked"
                            )
                        } else {
                            format!(
                                "max {what} over {n} samples after t = {after} s is {m:.4} {unit}; bound {max} {unit}"
                            )
                        },
                    }
                }
            })
            .collect();
        RunReport {
            schema_version: REPORT_SCHEMA_VERSION,
            mode,
            prediction: predicted_folds(s, s.kappa.initial, s.speed_ref.initial),
            passed: validity.ok() && expectations.iter().all(|e| e.pass),
            validity,
            scenario: s.clone(),
            measurements,
            expectations,
            extra,
        }
    }
}

impl RunReport {
    /// Marks the run incomplete (a node that died, an interruption): it fails, whatever its
    /// expectations say.
    pub fn mark_incomplete(&mut self, reason: impl Into<String>) {
        self.validity.complete = false;
        self.validity.incomplete.push(reason.into());
        self.passed = false;
    }

    /// One line on why the run is not valid, if it is not.
    pub fn invalid_reason(&self) -> Option<String> {
        let v = &self.validity;
        let mut parts: Vec<String> = v.incomplete.clone();
        if let Some(d) = &v.diverged {
            parts.push(format!(
                "diverged at t = {} s: {} = {}",
                d.t, d.quantity, d.value
            ));
        }
        (!parts.is_empty()).then(|| parts.join("; "))
    }
}

/// Evaluates a whole trace of scenario `s` produced in `mode` (an [`Evaluator`] fed every row).
pub fn evaluate(
    s: &Scenario,
    mode: RunMode,
    rows: &[TraceRow],
    extra: serde_json::Value,
) -> RunReport {
    let mut e = Evaluator::new(s);
    for r in rows {
        e.push(r);
    }
    e.finish(mode, extra)
}

/// Control periods a detection may be timestamped before its fault's start and still count (as
/// at the start): the lag of a receiving node's clock behind the sender's over a loaded bus.
pub const DETECTION_CLOCK_SKEW_PERIODS: f64 = 2.0;

/// As [`evaluate`], with the nodes' events of the run for the fault reactions: `(t, what)` as
/// the node processes' summaries list them.
pub fn evaluate_with_events<'w>(
    s: &Scenario,
    mode: RunMode,
    rows: &[TraceRow],
    events: impl IntoIterator<Item = (f64, &'w str)>,
    extra: serde_json::Value,
) -> RunReport {
    evaluate_measured(s, mode, rows, events, &[], extra)
        .expect("every column measured: no expectation is refused")
}

/// As [`evaluate_with_events`], for a run that cannot measure the columns `unmeasured`
/// ([`Evaluator::unmeasured`]: an expectation that reads one is refused, as the error).
pub fn evaluate_measured<'w>(
    s: &Scenario,
    mode: RunMode,
    rows: &[TraceRow],
    events: impl IntoIterator<Item = (f64, &'w str)>,
    unmeasured: &[&str],
    extra: serde_json::Value,
) -> Result<RunReport, String> {
    let mut e = Evaluator::new(s);
    e.unmeasured(unmeasured)?;
    for r in rows {
        e.push(r);
    }
    e.events_named(events);
    Ok(e.finish(mode, extra))
}

impl Evaluator<'_> {
    /// Takes the simulation engine's events.
    pub fn sim_events(&mut self, events: &[crate::experiment::sim::Event]) {
        for ev in events {
            if let Some(k) = NodeEvent::from_what(ev.what) {
                self.event(ev.t, k);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An unmeasured column is not checked for finite values; every other one still is.
    #[test]
    fn only_the_declared_unmeasured_columns_may_be_missing() {
        let (mask, _) = crate::experiment::trace::column_mask(&["x1_wb", "t_e_nm"]);
        let mut r = TraceRow {
            x1: f64::NAN,
            t_e: f64::NAN,
            ..Default::default()
        };
        assert!(first_non_finite_of(&r, mask).is_none());
        assert_eq!(first_non_finite(&r).unwrap().quantity, "x1_wb");
        r.w = f64::INFINITY;
        assert_eq!(first_non_finite_of(&r, mask).unwrap().quantity, "w_rad_s");
    }

    /// A detection up to two control periods before its fault's start (the receiver's clock
    /// behind the sender's) counts as at the start; one earlier is not the fault's.
    #[test]
    fn a_detection_on_a_lagging_clock_counts_and_an_earlier_one_does_not() {
        let src = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/fault_base.toml"
        ))
        .unwrap()
            + r#"
[[fault]]
kind = "wrong_length"
at = 1.0
target = "feedback"
duration = 0.1
len = 4
[[expect]]
kind = "detected"
fault = 0
node = "controller"
class = "wrong_length"
within_periods = 3
"#;
        let s = Scenario::from_str_at(&src, std::path::Path::new("skew.toml")).unwrap();
        let period = 1.0 / s.rates.control_hz;
        let rows: Vec<TraceRow> = (0..=2000)
            .map(|k| TraceRow {
                t: k as f64 * 1e-3,
                w: 100.0,
                w_ref: 100.0,
                ..Default::default()
            })
            .collect();
        let outcome = |t: f64| {
            let r = evaluate_with_events(
                &s,
                RunMode::Bus,
                &rows,
                [(t, "controller: E2E detected wrong_length")],
                serde_json::Value::Null,
            );
            let e = r
                .expectations
                .iter()
                .find(|e| e.kind == ExpectKind::Detected)
                .unwrap()
                .clone();
            (e.pass, e.measured)
        };
        assert_eq!(outcome(1.0 - period), (true, Some(0.0)));
        assert_eq!(outcome(1.0 - 2.0 * period), (true, Some(0.0)));
        let (pass, at) = outcome(1.0 + 2.5 * period);
        assert!(pass && (at.unwrap() - 2.5).abs() < 1e-9, "{at:?}");
        assert_eq!(outcome(1.0 - 2.5 * period), (false, None));
        let (pass, at) = outcome(1.0 + 3.5 * period);
        assert!(!pass && (at.unwrap() - 3.5).abs() < 1e-9, "{at:?}");
    }

    /// The codec's quantization moves the predicted upper fold by less than 0.1 % over the
    /// drives the rig is meant for (the κ part computed by `predicted_folds`, plus the flux part:
    /// T_up ∝ (u2⁰)², and Id is rounded to 1 mA).
    #[test]
    fn quantization_moves_the_fold_by_less_than_a_tenth_of_a_percent() {
        let src = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/fig4_kappa4_ramp.toml"
        ))
        .unwrap();
        let base = Scenario::from_str_at(&src, std::path::Path::new("fig4.toml")).unwrap();
        let q_id = ifoc_protocol::bundled_codec()
            .layout(ifoc_protocol::MessageKind::CurrentCommand)
            .signal("Id")
            .unwrap()
            .factor();
        for kappa in [3.2, 4.0, 6.0, 10.0] {
            for u2_0 in [2.0, 3.0, 4.0, 6.0] {
                let mut s = base.clone();
                s.drive.u2_0 = u2_0;
                let f = predicted_folds(&s, kappa, 100.0).unwrap();
                let flux_part = 2.0 * 0.5 * q_id / u2_0 * f.load_up_nm.abs();
                let rel = (f.quantization_nm + flux_part) / f.load_up_nm.abs();
                assert!(
                    rel < 1e-3,
                    "κ = {kappa}, u2⁰ = {u2_0}: {:.4} %",
                    rel * 100.0
                );
                if kappa == 4.0 && u2_0 == 4.0 {
                    assert!((f.quantization_nm - 3.3e-4).abs() < 0.2e-4, "{f:?}");
                }
            }
        }
    }
}
