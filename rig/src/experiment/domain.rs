//! The physical domain of every number a user gives the rig: one table of ranges (name, unit,
//! bounds, why) used by the command-line parsers, the scenario parser and the campaign parser,
//! and the checked conversions of user numbers into durations, counts and sizes.
//!
//! Inside these ranges the numerics are sound: the equilibrium roots, fold loads, eigenvalues,
//! the Theorem-1 certificate and its κ margin, and the Hopf scan all come out finite (checked at
//! every corner of the domain by `every_corner_of_the_domain_predicts_finite_values` below), and
//! the simulation's step and trace counts fit their integer types. `docs/input-ranges.md` is
//! this table for users; a test keeps the two equal.

use std::time::Duration;

/// One quantity's allowed range: `min ≤ v ≤ max` (or `min < v` when `min_open`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Name as it appears in messages and in `docs/input-ranges.md`.
    pub name: &'static str,
    /// Unit (SI), or `–` for a pure number.
    pub unit: &'static str,
    /// Lower bound.
    pub min: f64,
    /// Whether the lower bound itself is excluded.
    pub min_open: bool,
    /// Upper bound (included).
    pub max: f64,
    /// Where the flag or key is used and why the range is what it is.
    pub why: &'static str,
}

const fn r(
    name: &'static str,
    unit: &'static str,
    min: f64,
    min_open: bool,
    max: f64,
    why: &'static str,
) -> Range {
    Range {
        name,
        unit,
        min,
        min_open,
        max,
        why,
    }
}

/// Most plant steps one run may take (duration × plant_hz): the trace, the step counters and
/// the run time stay bounded (10⁸ steps are about 3 h of simulated time at 10 kHz).
pub const MAX_PLANT_STEPS: f64 = 1e8;

/// Most cases a campaign runs unless `--max-cases` raises it.
pub const DEFAULT_MAX_CASES: u64 = 100_000;

/// Largest normalised load |r*| = |T_e| c1 / (c5 c2 (u2⁰)²) a prediction is asked for; beyond
/// it the branch is so far out that the operating point has no physical meaning (the currents
/// are 10⁶ times u2⁰), and the root bracket would grow without use.
pub const MAX_ABS_R_STAR: f64 = 1e6;

/// Every range, in the order of `docs/input-ranges.md`.
pub const TABLE: &[Range] = &[
    r("c1", "1/s", 1e-2, false, 1e4, "inverse rotor time constant; the paper's motor has 13.67"),
    r("c2", "H/s", 1e-3, false, 1e3, "flux gain L_m R_r / L_r; the paper's motor has 1.56"),
    r("c3", "1/s", 1e-4, false, 1e3, "viscous friction over inertia; the paper's motor has 0.59"),
    r("c4", "1/(kg m²)", 1e-1, false, 1e6, "inverse inertia; the paper's motor has 1176"),
    r("c5", "–", 1e-2, false, 1e2, "torque constant (pole pairs × M/L_r); the paper's motor has 2.86"),
    r("u2_0", "A", 1e-2, false, 1e3, "flux current; the paper uses 4 A"),
    r("kp", "A s/rad", 1e-5, false, 1e2, "proportional speed gain; the paper uses 0.1"),
    r("ki", "A/rad", 1e-5, false, 1e3, "integral speed gain; the paper uses 2"),
    r("iq_limit", "A", 1e-3, false, 1e5, "limit on the magnitude of u3, the PI output"),
    r("kappa", "–", 1e-2, false, 1e2, "degree of tuning ĉ1/c1, the κ-margin search range"),
    r("speed_ref", "rad/s", -1e4, false, 1e4, "speed reference (±95 000 rpm); also `--w-ref`"),
    r("load", "N·m", -1e5, false, 1e5, "load torque; also the profile values, `--load` and an expectation's `load`"),
    r("load_max", "N·m", 0.0, true, 1e5, "upper end of the Hopf scan and plot load range"),
    r("kappa_max", "–", 1e-2, false, 1e2, "upper end of κ in the plots"),
    r("duration", "s", 0.0, true, 1e6, "run length; duration × plant_hz ≤ 10⁸ steps as well"),
    r("time", "s", 0.0, false, 1e6, "segment `from`/`until`, fault `at`, expectation `after` (all within the run)"),
    r("plant_hz", "Hz", 1.0, false, 1e6, "plant integration rate"),
    r("control_hz", "Hz", 1.0, false, 1e6, "control rate (divides plant_hz)"),
    r("feedback_hz", "Hz", 1.0, false, 1e6, "speed feedback rate (divides plant_hz)"),
    r("timeout", "s", 1e-5, false, 1e4, "receive timeouts of `[safety]`"),
    r("x1", "Wb", -1e3, false, 1e3, "initial q-axis rotor flux"),
    r("x2", "Wb", -1e3, false, 1e3, "initial d-axis rotor flux"),
    r("w", "rad/s", -1e5, false, 1e5, "initial rotor speed"),
    r("iq", "A", -1e5, false, 1e5, "initial q-axis current (the PI integral)"),
    r("fault_duration", "s", 0.0, true, 1e6, "how long a fault lasts"),
    r("delay", "s", 0.0, true, 1e2, "extra latency of `delay_frames`"),
    r("tolerance", "–", 0.0, true, 0.5, "relative tolerance of a jump load (0.01 for 1 %)"),
    r("max", "rad/s or A", 0.0, true, 1e6, "bound of `speed_error` and `recovers` (rad/s) or `iq_bound` (A)"),
    r("within", "s", 0.0, true, 1e6, "reaction time a `safe_state` (from the fault's start) or `recovers` (from its end) expectation allows"),
    r("within_periods", "control periods", 0.0, true, 1e6, "detection time a `detected` expectation allows, from the fault's start"),
    r("fault", "–", 0.0, false, 1e6, "the `[[fault]]` a fault expectation reacts to, by position (0 for the first), an integer below the number of faults"),
    r("ramp_rate", "N·m/s", 1e-6, false, 1e5, "load ramp rate of `rig sweep --rates` and `load_rate`; the stretched run must stay within 10⁸ steps"),
    r("time_scale", "–", 1e-3, false, 1e3, "simulated seconds per wall second of `rig run` and `rig bench rt`"),
    r("start_timeout", "s", 0.1, false, 3.6e3, "how long the `plant` and `controller` processes wait for the rig's Start"),
    r("floor", "–", 1.0, false, 1e3, "largest accepted p99 ratio of `rig bench rt`"),
    r("sample_hz", "Hz", 1.0, false, 1e6, "publishing rates of `rig bench telemetry`"),
    r("seconds", "s", 1e-2, false, 1e5, "publishing time of `rig bench telemetry`, listening time of `rig bench check`"),
    r("period", "s", 1e-6, false, 3.6e3, "time between frames of `rig can send`"),
    r("listen_timeout", "s", 1e-3, false, 8.64e4, "`rig can listen --timeout` (up to a day)"),
];

/// The range called `name` (a name missing from [`TABLE`] is a programming error).
pub fn range(name: &str) -> &'static Range {
    TABLE
        .iter()
        .find(|r| r.name == name)
        .unwrap_or_else(|| panic!("no range named {name:?} in domain::TABLE"))
}

impl Range {
    /// Whether `v` lies in the range (NaN never does).
    pub fn contains(&self, v: f64) -> bool {
        let above = if self.min_open {
            v > self.min
        } else {
            v >= self.min
        };
        above && v <= self.max
    }

    /// The range as text, e.g. `(0, 1e6] s`.
    pub fn describe(&self) -> String {
        let unit = if self.unit == "–" {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        format!(
            "{}{}, {}]{unit}",
            if self.min_open { "(" } else { "[" },
            fmt_bound(self.min),
            fmt_bound(self.max)
        )
    }

    /// `v` if it lies in the range, otherwise a message with the range and unit.
    pub fn check(&self, v: f64) -> Result<f64, String> {
        if self.contains(v) {
            Ok(v)
        } else {
            Err(format!(
                "must be in {}, got {}",
                self.describe(),
                fmt_value(v)
            ))
        }
    }
}

/// A bound as written in messages and the docs: plain for small magnitudes, `1e6` otherwise.
pub fn fmt_bound(v: f64) -> String {
    if v == 0.0 || (1e-3..1e4).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// A user's value in a message: plain when short, in exponent form when very large or small.
pub fn fmt_value(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Checks `v` against the range `name`: `Err` names the quantity, the range and the unit.
pub fn check(name: &str, v: f64) -> Result<f64, String> {
    range(name).check(v).map_err(|m| format!("{name} {m}"))
}

/// A clap value parser for the range `name`.
pub fn parser(name: &'static str) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |s: &str| {
        let v: f64 = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` is not a number"))?;
        range(name).check(v)
    }
}

/// Plant steps of a run of `duration_s` at `plant_hz`, if they fit [`MAX_PLANT_STEPS`].
pub fn plant_steps(duration_s: f64, plant_hz: f64) -> Result<u64, String> {
    let n = (duration_s * plant_hz).round();
    if n.is_finite() && (1.0..=MAX_PLANT_STEPS).contains(&n) {
        Ok(n as u64)
    } else {
        Err(format!(
            "duration × plant_hz = {} s × {} Hz = {} plant steps; must be in [1, {}]",
            fmt_value(duration_s),
            fmt_value(plant_hz),
            fmt_value(n),
            fmt_bound(MAX_PLANT_STEPS)
        ))
    }
}

/// A user's number of seconds `v` (for `name`) as a [`Duration`], without the panics of
/// `Duration::from_secs_f64` on negative, non-finite or overflowing values.
pub fn duration_s(name: &str, v: f64) -> Result<Duration, String> {
    Duration::try_from_secs_f64(v).map_err(|_| {
        format!(
            "{name} = {} s is not a usable duration (must be finite, ≥ 0 and below 1.8e19 s)",
            fmt_value(v)
        )
    })
}

/// A user-derived count `v` (for `name`) as an integer of at most `max`: finite, ≥ 0, rounded.
pub fn count(name: &str, v: f64, max: u64) -> Result<u64, String> {
    let n = v.round();
    // `max as f64` rounds up for the largest u64 values, so compare below it strictly.
    if n.is_finite() && n >= 0.0 && n <= max as f64 && n < u64::MAX as f64 {
        Ok(n as u64)
    } else {
        Err(format!(
            "{name} = {} is not a count in [0, {max}]",
            fmt_value(v)
        ))
    }
}

/// The range table as Markdown: what `docs/input-ranges.md` holds between its markers.
pub fn markdown_table() -> String {
    use std::fmt::Write;
    let mut s = String::from("| name | unit | range | what and why |\n|---|---|---|---|\n");
    for r in TABLE {
        let _ = writeln!(
            s,
            "| `{}` | {} | {} | {} |",
            r.name,
            r.unit,
            Range { unit: "–", ..*r }.describe(),
            r.why
        );
    }
    s
}

/// The limit between the load, the speed reference, the motor and u2⁰: the normalised load
/// |r*| at `load_nm` must not exceed [`MAX_ABS_R_STAR`].
pub fn check_r_star(cl: &ifoc_theory::ClosedLoop, load_nm: f64) -> Result<(), String> {
    let r = cl.r_star_for_load(load_nm);
    if r.is_finite() && r.abs() <= MAX_ABS_R_STAR {
        Ok(())
    } else {
        Err(format!(
            "the normalised load r* = (T_m + (c3/c4) w_ref) c1 / (c5 c2 u2_0²) = {r:e} at load {load_nm} N·m \
             (u2_0 = {} A) must be within ±{}: raise u2_0 or lower the load",
            cl.drive.u2_0,
            fmt_bound(MAX_ABS_R_STAR)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ifoc_controller::DriveSettings;
    use ifoc_plant::MotorParams;
    use ifoc_theory::{predict, ClosedLoop};

    #[test]
    fn names_are_unique_and_bounds_ordered() {
        for (i, a) in TABLE.iter().enumerate() {
            assert!(a.min < a.max, "{}", a.name);
            assert!(a.min.is_finite() && a.max.is_finite(), "{}", a.name);
            for b in &TABLE[i + 1..] {
                assert_ne!(a.name, b.name);
            }
        }
    }

    #[test]
    fn checks_name_the_range_and_unit() {
        assert_eq!(check("u2_0", 4.0), Ok(4.0));
        let e = check("u2_0", 1e305).unwrap_err();
        assert!(
            e.contains("u2_0") && e.contains("[0.01, 1000] A") && e.contains("got 1e305"),
            "{e}"
        );
        assert!(check("u2_0", f64::NAN).is_err());
        assert!(check("duration", 0.0).unwrap_err().contains("(0, 1e6] s"));
        assert!(check("tolerance", 0.5).is_ok() && check("tolerance", 0.0).is_err());
        assert!(parser("kappa")("1e308").is_err());
        assert!(parser("kappa")("abc").unwrap_err().contains("not a number"));
    }

    #[test]
    fn conversions_refuse_instead_of_panicking() {
        assert_eq!(duration_s("p", 0.5), Ok(Duration::from_millis(500)));
        for v in [1e300, -1.0, f64::NAN, f64::INFINITY] {
            assert!(duration_s("p", v).is_err(), "{v}");
        }
        assert_eq!(count("n", 3.4, 10), Ok(3));
        for v in [1e300, -1.0, f64::NAN, 11.0] {
            assert!(count("n", v, 10).is_err(), "{v}");
        }
        assert!(count("n", 1.9e19, u64::MAX).is_err());
        assert_eq!(plant_steps(30.0, 1e4), Ok(300_000));
        assert!(plant_steps(1e308, 1e4).is_err());
        assert!(plant_steps(1e6, 1e6).is_err());
    }

    fn bounds(name: &str) -> [f64; 2] {
        let r = range(name);
        let lo = if r.min_open {
            r.min + r.max * 1e-9
        } else {
            r.min
        };
        [lo, r.max]
    }

    /// Every corner of the domain (and the paper's point on each axis) through the whole
    /// prediction: every output finite, at least one equilibrium, each a root of (38) and a
    /// rest point of (8)–(11), folds only for κ > 3 and ordered.
    #[test]
    fn every_corner_of_the_domain_predicts_finite_values() {
        let axes: Vec<(&str, Vec<f64>)> = [
            ("c1", 13.67),
            ("c2", 1.56),
            ("c3", 0.59),
            ("c4", 1176.0),
            ("c5", 2.86),
            ("u2_0", 4.0),
            ("kp", 0.1),
            ("ki", 2.0),
            ("speed_ref", 100.0),
            ("kappa", 4.0),
            ("load", 1.0),
        ]
        .iter()
        .map(|&(n, mid)| {
            let [lo, hi] = bounds(n);
            (n, vec![lo, mid, hi])
        })
        .collect();
        let total: usize = axes.iter().map(|(_, v)| v.len()).product();
        let mut checked = 0;
        let mut skipped_r_star = 0;
        // A deterministic sample of the 3^11 grid: all 2^11 corners plus every axis alone.
        for i in 0..total {
            let mut k = i;
            let mut pick = [0usize; 11];
            for p in pick.iter_mut() {
                *p = k % 3;
                k /= 3;
            }
            let mids = pick.iter().filter(|&&p| p == 1).count();
            let corner = mids == 0;
            let one_axis = mids == 10;
            if !(corner || one_axis) {
                continue;
            }
            let v = |j: usize| axes[j].1[pick[j]];
            let cl = ClosedLoop {
                motor: MotorParams {
                    c1: v(0),
                    c2: v(1),
                    c3: v(2),
                    c4: v(3),
                    c5: v(4),
                },
                drive: DriveSettings {
                    u2_0: v(5),
                    kp: v(6),
                    ki: v(7),
                    iq_limit: None,
                },
                w_ref: v(8),
                kappa: v(9),
            };
            let load = v(10);
            let load_max = load.max(10.0);
            if check_r_star(&cl, load).is_err() || check_r_star(&cl, load_max).is_err() {
                skipped_r_star += 1;
                continue;
            }
            let ctx = format!("{cl:?} load {load}");
            let p = predict(&cl, load, load_max).unwrap_or_else(|e| panic!("{ctx}: {e}"));
            assert!(
                p.r_star.is_finite() && p.torque_scale_nm.is_finite(),
                "{ctx}"
            );
            assert!(p.electrical_torque_nm.is_finite(), "{ctx}");
            assert!(!p.equilibria.is_empty(), "no equilibrium: {ctx}");
            for e in &p.equilibria {
                assert!(
                    e.r.is_finite() && e.iq.is_finite() && e.slip.is_finite(),
                    "{ctx}"
                );
                assert!(e.x.iter().all(|x| x.is_finite()), "{ctx}");
                assert!(
                    e.eigenvalues.iter().flatten().all(|x| x.is_finite()),
                    "{ctx}: {:?}",
                    e.eigenvalues
                );
                let res = ifoc_theory::f(cl.kappa, e.r) - p.r_star;
                assert!(
                    res.abs() <= 1e-9 * p.r_star.abs().max(1.0),
                    "{ctx}: f(r) − r* = {res}"
                );
            }
            match &p.folds {
                Some(f) => {
                    assert!(cl.kappa > 3.0, "{ctx}");
                    assert!(
                        f.r.iter().all(|x| x.is_finite()) && f.r[0] < f.r[1],
                        "{ctx}"
                    );
                    assert!(
                        f.load_up_nm.is_finite() && f.load_down_nm.is_finite(),
                        "{ctx}"
                    );
                    assert!(f.hysteresis_nm >= 0.0, "{ctx}");
                }
                None => assert!(cl.kappa <= 3.0, "{ctx}"),
            }
            if let Some(m) = &p.margin {
                assert!(m.kappa_low <= 1.0 && m.kappa_high >= 1.0, "{ctx}");
            }
            for h in &p.hopf {
                assert!(h.r.is_finite() && h.load_nm.is_finite(), "{ctx}");
            }
            checked += 1;
        }
        assert!(checked > 1000, "only {checked} corners inside the r* bound");
        assert!(skipped_r_star < total, "{skipped_r_star}");
    }

    /// A short in-process run at every corner of the motor, drive, speed-reference, κ and load
    /// axes inside the r* bound: the run is complete and its trace finite.
    #[test]
    fn every_corner_of_the_domain_simulates_to_a_valid_run() {
        let names = [
            "c1",
            "c2",
            "c3",
            "c4",
            "c5",
            "u2_0",
            "kp",
            "ki",
            "speed_ref",
            "kappa",
            "load",
        ];
        let (mut ran, mut refused) = (0, 0);
        for mask in 0u32..(1 << names.len()) {
            let v = |j: usize| bounds(names[j])[((mask >> j) & 1) as usize];
            // The corner as a scenario file: what the parser accepts must run validly; what it
            // refuses (an operating point beyond the message set's signal ranges) never runs.
            let text = format!(
                "duration = 0.02\nkappa = {}\nspeed_ref = {}\nload = {}\n[motor]\nc1 = {}\nc2 = {}\nc3 = {}\nc4 = {}\nc5 = {}\n[drive]\nu2_0 = {}\nkp = {}\nki = {}\n",
                v(9), v(8), v(10), v(0), v(1), v(2), v(3), v(4), v(5), v(6), v(7)
            );
            let s = match crate::experiment::scenario::Scenario::from_str_at(
                &text,
                std::path::Path::new("corner.toml"),
            ) {
                Ok(s) => s,
                Err(_) => {
                    refused += 1;
                    continue;
                }
            };
            let mut rows = Vec::new();
            let out = crate::experiment::sim::simulate(
                &s,
                &crate::experiment::sim::SimOptions { decimation: 10 },
                |r| rows.push(*r),
            );
            let r = crate::experiment::checks::evaluate(
                &s,
                crate::experiment::checks::RunMode::Sim,
                &rows,
                serde_json::json!({ "sim": out }),
            );
            assert!(
                r.validity.complete && r.validity.diverged.is_none(),
                "{:?} {:?} w_ref {} κ {} load {}: {:?}",
                s.motor,
                s.drive,
                v(8),
                v(9),
                v(10),
                r.invalid_reason()
            );
            ran += 1;
        }
        assert!(
            ran >= 32 && refused > 0,
            "{ran} corners ran, {refused} refused by the scenario parser"
        );
    }

    #[test]
    fn r_star_bound_is_refused_with_the_fields() {
        let cl = ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings {
                u2_0: 1e-2,
                ..DriveSettings::DEFAULT
            },
            w_ref: 100.0,
            kappa: 1.0,
        };
        let e = check_r_star(&cl, 1e5).unwrap_err();
        assert!(e.contains("r*") && e.contains("u2_0"), "{e}");
        assert!(check_r_star(
            &ClosedLoop {
                drive: DriveSettings::DEFAULT,
                ..cl
            },
            1.0
        )
        .is_ok());
    }
}
