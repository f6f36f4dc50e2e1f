//! Slow passage through a saddle-node: one scenario at several load-ramp rates, the delay law
//! fitted and the jump load extrapolated to zero rate.
//!
//! Near a fold the branch ends; on a ramp of rate ε the state lags the vanishing equilibrium and
//! leaves it late. The canonical normal form ẏ = −μ(t) − y², μ = εt gives a delay in time
//! ∝ ε^(−1/3), so in load ∝ ε^(2/3); the transit to the other branch adds a term ∝ ε.
//!
//! Late means past the fold in the direction the load moves: a rising load leaves the lower
//! branch above the upper fold (delay ≥ 0), a falling load leaves the upper branch below the
//! lower fold (delay ≤ 0); before the fold the branch it sits on still exists. So, with
//! `s = +1` for a rising and `s = −1` for a falling ramp, the sweep fits
//!
//! ```text
//! T_jump(ε) = T0 + s b ε^p,   b ≥ 0,   s (T0 − T_fold) ≥ 0,   p in [0.2, 2]
//! ```
//!
//! by least squares: for each p the two-parameter problem in (T0, b) is a convex quadratic with
//! two linear inequality constraints, solved exactly by comparing the unconstrained solution with
//! the solutions on each constraint and on both (an active set); p is chosen by a golden-section
//! search of that constrained cost. The law then moves the right way with the rate, and its
//! zero-rate load T0 lies on the side of the fold a jump in that direction can happen at. A
//! jump measured on the other side of the static fold (a falling load "dropping" above the lower
//! fold: the state had not settled on the upper branch since the jump up, a transient and not a
//! passage through this fold) is kept in the report, marked, and left out of the fit. Where a
//! constraint decides the fit (the free fit would have moved the wrong way or extrapolated
//! through the fold), the fit says which. A zero-rate load held at the fold by its bound is not
//! a measurement, so the comparison with the static fold uses `t0_free`, the zero-rate load of
//! the same law fitted without the fold bound (the slope's sign still imposed): the
//! extrapolation check stays a real one, whichever side the data fall on.

use crate::experiment::analysis::{Direction, JumpConfig, StreamingJumps};
use crate::experiment::checks::predicted_folds;
use crate::experiment::scenario::Scenario;
use crate::experiment::sim::{simulate, SimOptions};
use ifoc_theory::ClosedLoop;
use serde::Serialize;

/// The zero-rate extrapolation must match the static fold to within this fraction.
pub const EXTRAPOLATION_TOLERANCE: f64 = 0.005;

/// One run of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SweepPoint {
    /// Load ramp rate (N·m/s).
    pub rate_nm_s: f64,
    /// Load at the first jump in the swept direction (N·m), if one was found.
    pub jump_load_nm: Option<f64>,
    /// Jump load minus the static fold load (N·m).
    pub delay_nm: Option<f64>,
    /// Whether the jump is on the side of the static fold a passage through it can be (delay
    /// ≥ 0 rising, ≤ 0 falling); only those enter the fit. `false` without a jump.
    pub possible: bool,
}

/// The fit of `T_jump = T0 + a rate^p` with `a = s b` (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct DelayFit {
    /// Extrapolated jump load at zero rate (N·m).
    pub t0_nm: f64,
    /// Coefficient a = s b (N·m per (N·m/s)^p): ≥ 0 for a rising, ≤ 0 for a falling load.
    pub a: f64,
    /// Fitted exponent p.
    pub exponent: f64,
    /// Root-mean-square residual (N·m).
    pub rms_nm: f64,
    /// The constraint b ≥ 0 decided the fit: the free fit moved the wrong way (a = 0 here).
    pub slope_at_bound: bool,
    /// The constraint s (T0 − T_fold) ≥ 0 decided the fit: the free fit extrapolated through
    /// the fold (T0 = T_fold here, not measured).
    pub t0_at_bound: bool,
    /// The zero-rate load of the same law fitted without the fold bound (the slope's sign still
    /// imposed): what the measured jumps extrapolate to, on whichever side. Equal to `t0_nm`
    /// unless `t0_at_bound`. The comparison with the static fold uses it.
    pub t0_free_nm: f64,
}

/// What `rig sweep` reports.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct SweepReport {
    /// Scenario name.
    pub scenario: String,
    /// `up` or `down`.
    pub direction: Direction,
    /// The static fold load the jumps are compared with (N·m).
    pub static_fold_nm: f64,
    /// One entry per rate, as given.
    pub points: Vec<SweepPoint>,
    /// The fit over all points with a jump (needs at least three).
    pub fit: Option<DelayFit>,
    /// Exponent of a straight-line fit of log(delay) against log(rate) (delay from the fold).
    pub loglog_exponent: Option<f64>,
    /// |T0_free − static fold| / static fold ([`DelayFit::t0_free_nm`]: the data's own
    /// extrapolation, so a T0 held at the fold by its bound is not counted as a match).
    pub extrapolation_error: Option<f64>,
}

/// The constrained least squares of `loads ≈ t0 + s b rates^p` at a fixed p (module doc):
/// `(t0, a = s b, cost, slope_at_bound, t0_at_bound)`.
fn fit_for_p(
    rates: &[f64],
    loads: &[f64],
    p: f64,
    s: f64,
    fold: Option<f64>,
) -> (f64, f64, f64, bool, bool) {
    let n = rates.len() as f64;
    let xs: Vec<f64> = rates.iter().map(|r| r.powf(p)).collect();
    let cost = |t0: f64, a: f64| -> f64 {
        xs.iter()
            .zip(loads)
            .map(|(x, y)| (y - t0 - a * x).powi(2))
            .sum()
    };
    let (sx, sy) = (xs.iter().sum::<f64>(), loads.iter().sum::<f64>());
    let sxx: f64 = xs.iter().map(|x| x * x).sum();
    let sxy: f64 = xs.iter().zip(loads).map(|(x, y)| x * y).sum();
    // Feasible up to rounding, so that data exactly on the fold are not reported as held there.
    let eps = 1e-12 * (1.0 + fold.map_or(0.0, f64::abs) + sy.abs() / n);
    let feasible =
        |t0: f64, a: f64| s * a >= -eps && fold.is_none_or(|fold| s * (t0 - fold) >= -eps);
    let mut candidates: Vec<(f64, f64, bool, bool)> = Vec::with_capacity(4);
    // Free.
    let den = n * sxx - sx * sx;
    if den > 0.0 {
        let a = (n * sxy - sx * sy) / den;
        candidates.push(((sy - a * sx) / n, a, false, false));
    }
    // b = 0: the mean.
    candidates.push((sy / n, 0.0, true, false));
    if let Some(fold) = fold {
        // T0 at the fold: a from the residuals y − fold.
        if sxx > 0.0 {
            let sxr: f64 = xs.iter().zip(loads).map(|(x, y)| x * (y - fold)).sum();
            candidates.push((fold, sxr / sxx, false, true));
        }
        // Both.
        candidates.push((fold, 0.0, true, true));
    }
    // The last candidate (b = 0 and, with a fold, T0 on it) is always feasible.
    let last = *candidates.last().unwrap_or(&(sy / n, 0.0, true, false));
    candidates
        .into_iter()
        .filter(|&(t0, a, _, _)| t0.is_finite() && a.is_finite() && feasible(t0, a))
        .map(|(t0, a, sb, tb)| (t0, a, cost(t0, a), sb, tb))
        .min_by(|x, y| x.2.total_cmp(&y.2))
        .unwrap_or((last.0, last.1, cost(last.0, last.1), last.2, last.3))
}

/// Fits `loads ≈ T0 + s b rates^p` with b ≥ 0, s (T0 − fold) ≥ 0 and p in [0.2, 2], where
/// s = +1 for [`Direction::Up`] and −1 for [`Direction::Down`] (module doc). Needs at least three
/// points, finite and with positive rates, and a finite fold.
pub fn fit_delay_law(
    rates: &[f64],
    loads: &[f64],
    direction: Direction,
    fold: f64,
) -> Option<DelayFit> {
    if rates.len() < 3
        || rates.len() != loads.len()
        || !fold.is_finite()
        || rates.iter().any(|r| !(r.is_finite() && *r > 0.0))
        || loads.iter().any(|l| !l.is_finite())
    {
        return None;
    }
    let s = match direction {
        Direction::Up => 1.0,
        Direction::Down => -1.0,
    };
    // Golden-section search of the exponent for the cost of the fit at p.
    let best = |fold: Option<f64>| {
        let (mut lo, mut hi) = (0.2f64, 2.0f64);
        let g = (5f64.sqrt() - 1.0) / 2.0;
        let cost = |p: f64| fit_for_p(rates, loads, p, s, fold).2;
        let (mut c, mut d) = (hi - g * (hi - lo), lo + g * (hi - lo));
        for _ in 0..100 {
            if cost(c) < cost(d) {
                hi = d;
            } else {
                lo = c;
            }
            c = hi - g * (hi - lo);
            d = lo + g * (hi - lo);
        }
        let p = 0.5 * (lo + hi);
        (p, fit_for_p(rates, loads, p, s, fold))
    };
    let (p, (t0, a, ss, slope_at_bound, t0_at_bound)) = best(Some(fold));
    let t0_free = if t0_at_bound { best(None).1 .0 } else { t0 };
    Some(DelayFit {
        t0_nm: t0,
        a,
        exponent: p,
        rms_nm: (ss / rates.len() as f64).sqrt(),
        slope_at_bound,
        t0_at_bound,
        t0_free_nm: t0_free,
    })
}

/// The scenario with its load ramps at `rate` (N·m/s) and the duration stretched to match.
pub fn at_rate(s: &Scenario, rate: f64) -> Scenario {
    let (load, extra) = s.load.with_ramp_rate(rate);
    let mut out = s.clone();
    out.load = load;
    out.duration += extra;
    out
}

/// Runs `s` at each rate (in parallel on up to `threads` threads) and fits the delay law for
/// the first jump in `direction`.
pub fn sweep(s: &Scenario, rates: &[f64], direction: Direction, threads: usize) -> SweepReport {
    let folds = predicted_folds(s, s.kappa.initial, s.speed_ref.initial);
    let static_fold = folds.map_or(f64::NAN, |f| match direction {
        Direction::Up => f.load_up_nm,
        Direction::Down => f.load_down_nm,
    });
    let cl = ClosedLoop {
        motor: s.motor,
        drive: s.drive,
        w_ref: s.speed_ref.initial,
        kappa: s.kappa.initial,
    };
    let scale = cl.torque_scale();
    let run = |rate: f64| {
        let sc = at_rate(s, rate);
        // Streamed through the detector: a slow rate's long run holds no trace in memory.
        let mut detector = StreamingJumps::new(scale, JumpConfig::default());
        simulate(&sc, &SimOptions { decimation: 10 }, |r| detector.push(r));
        let jump = detector
            .finish()
            .into_iter()
            .find(|j| j.direction == direction)
            .map(|j| j.load_nm);
        let delay = jump.map(|l| l - static_fold);
        SweepPoint {
            rate_nm_s: rate,
            jump_load_nm: jump,
            delay_nm: delay,
            possible: delay.is_some_and(|d| match direction {
                Direction::Up => d >= 0.0,
                Direction::Down => d <= 0.0,
            }),
        }
    };
    let points = crate::experiment::parallel::map(rates, threads, |&r| run(r));
    let (rs, ls): (Vec<f64>, Vec<f64>) = points
        .iter()
        .filter(|p| p.possible)
        .filter_map(|p| p.jump_load_nm.map(|l| (p.rate_nm_s, l)))
        .unzip();
    let fit = fit_delay_law(&rs, &ls, direction, static_fold);
    // Straight line in log–log of |delay| against rate, over the points the fit uses.
    let logs: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.possible)
        .filter_map(|p| {
            p.delay_nm
                .filter(|d| d.abs() > 0.0)
                .map(|d| (p.rate_nm_s.ln(), d.abs().ln()))
        })
        .collect();
    let loglog_exponent = (logs.len() >= 2).then(|| {
        let n = logs.len() as f64;
        let (sx, sy) = logs
            .iter()
            .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
        let sxx: f64 = logs.iter().map(|(x, _)| x * x).sum();
        let sxy: f64 = logs.iter().map(|(x, y)| x * y).sum();
        (n * sxy - sx * sy) / (n * sxx - sx * sx)
    });
    SweepReport {
        scenario: s.name.clone(),
        direction,
        static_fold_nm: static_fold,
        extrapolation_error: fit.map(|f| ((f.t0_free_nm - static_fold) / static_fold).abs()),
        points,
        fit,
        loglog_exponent,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATES: [f64; 6] = [0.4, 0.2, 0.1, 0.05, 0.025, 0.0125];

    /// A rising load: T = 2.75 + 0.4 rate^(2/3) is recovered exactly.
    #[test]
    fn the_fit_recovers_a_known_rising_law() {
        let loads: Vec<f64> = RATES.iter().map(|r| 2.75 + 0.4 * r.powf(0.667)).collect();
        let f = fit_delay_law(&RATES, &loads, Direction::Up, 2.75).unwrap();
        assert!((f.t0_nm - 2.75).abs() < 1e-6, "{f:?}");
        assert!((f.exponent - 0.667).abs() < 1e-4, "{f:?}");
        assert!((f.a - 0.4).abs() < 1e-4);
        // The true T0 is on the bound: held there or not, the free fit agrees.
        assert!(
            !f.slope_at_bound && (f.t0_free_nm - 2.75).abs() < 1e-6,
            "{f:?}"
        );
    }

    /// A falling load: T = 2.385 − 0.3 rate^(2/3) is recovered with a negative slope.
    #[test]
    fn the_fit_recovers_a_known_falling_law() {
        let loads: Vec<f64> = RATES.iter().map(|r| 2.385 - 0.3 * r.powf(0.667)).collect();
        let f = fit_delay_law(&RATES, &loads, Direction::Down, 2.385).unwrap();
        assert!((f.t0_nm - 2.385).abs() < 1e-6, "{f:?}");
        assert!((f.exponent - 0.667).abs() < 1e-4, "{f:?}");
        assert!((f.a + 0.3).abs() < 1e-4, "{f:?}");
        assert!(
            !f.slope_at_bound && (f.t0_free_nm - 2.385).abs() < 1e-6,
            "{f:?}"
        );
    }

    /// Falling-load data whose free fit extrapolates through the lower fold (a law whose
    /// zero-rate load is 0.01 N·m above it): the constrained T0 is held at the fold, with the
    /// bound reported; the same data read as a rising law (slope of the wrong sign) gives
    /// a = 0 with the slope bound reported.
    #[test]
    fn the_zero_rate_load_stays_on_the_possible_side_of_the_fold() {
        let fold = 2.385;
        let loads: Vec<f64> = RATES
            .iter()
            .map(|r| fold + 0.01 - 0.3 * r.powf(0.667))
            .collect();
        let f = fit_delay_law(&RATES, &loads, Direction::Down, fold).unwrap();
        assert!(f.t0_nm <= fold && f.a < 0.0, "{f:?}");
        assert!(f.t0_at_bound && !f.slope_at_bound, "{f:?}");
        assert!((f.t0_free_nm - (fold + 0.01)).abs() < 1e-6, "{f:?}");
        let up = fit_delay_law(&RATES, &loads, Direction::Up, fold).unwrap();
        assert!(up.a >= 0.0 && up.t0_nm >= fold, "{up:?}");
        assert!(up.slope_at_bound, "{up:?}");
    }

    /// The direction's sign is enforced whatever the data: a falling law with a rising trend
    /// in the data gets a = 0, never a positive slope.
    #[test]
    fn the_slope_sign_follows_the_direction() {
        let loads: Vec<f64> = RATES.iter().map(|r| 2.30 + 0.2 * r).collect();
        let f = fit_delay_law(&RATES, &loads, Direction::Down, 2.385).unwrap();
        assert_eq!(f.a, 0.0, "{f:?}");
        assert!(f.slope_at_bound && f.t0_nm <= 2.385);
        assert!(fit_delay_law(&RATES[..2], &loads[..2], Direction::Down, 2.385).is_none());
        assert!(fit_delay_law(&RATES, &loads, Direction::Down, f64::NAN).is_none());
    }

    fn shipped(name: &str) -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(name);
        Scenario::from_file(&path).unwrap()
    }

    /// A real falling sweep through the lower fold of κ = 4 (the hysteresis scenario): every
    /// jump that enters the fit is below the fold, the fitted law falls with the rate and its
    /// zero-rate load is at or below the fold and within the tolerance of it.
    #[test]
    fn a_real_falling_sweep_extrapolates_below_the_lower_fold() {
        let r = sweep(
            &shipped("hysteresis_kappa4.toml"),
            &RATES,
            Direction::Down,
            2,
        );
        let fit = r.fit.expect("three or more jumps below the fold");
        for p in r.points.iter().filter(|p| p.possible) {
            assert!(p.jump_load_nm.unwrap() <= r.static_fold_nm, "{p:?}");
        }
        assert!(fit.a <= 0.0 && fit.t0_nm <= r.static_fold_nm, "{fit:?}");
        assert!(
            r.extrapolation_error.unwrap() <= EXTRAPOLATION_TOLERANCE,
            "{r:?}"
        );
    }

    /// The same for a rising sweep through the upper fold (Fig. 4 scenario).
    #[test]
    fn a_real_rising_sweep_extrapolates_above_the_upper_fold() {
        let r = sweep(&shipped("fig4_kappa4_ramp.toml"), &RATES, Direction::Up, 2);
        let fit = r.fit.expect("three or more jumps above the fold");
        assert!(r.points.iter().all(|p| p.possible), "{r:?}");
        assert!(fit.a >= 0.0 && fit.t0_nm >= r.static_fold_nm, "{fit:?}");
        assert!(
            r.extrapolation_error.unwrap() <= EXTRAPOLATION_TOLERANCE,
            "{r:?}"
        );
    }
}
