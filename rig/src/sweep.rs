//! Slow passage through a saddle-node: one scenario at several load-ramp rates, the delay law
//! fitted and the jump load extrapolated to zero rate.
//!
//! Near a fold the branch ends; on a ramp of rate ε the state lags the vanishing equilibrium and
//! leaves it late. The canonical normal form ẏ = −μ(t) − y², μ = εt gives a delay in time
//! ∝ ε^(−1/3), so in load ∝ ε^(2/3); the transit to the other branch adds a term ∝ ε. The sweep
//! fits `T_jump(ε) = T0 + a ε^p` by least squares (linear in T0 and a, a golden-section search
//! in p) and compares T0 with the static fold.

use crate::analysis::{detect_jumps, Direction, JumpConfig};
use crate::experiment::predicted_folds;
use crate::scenario::Scenario;
use crate::sim::{simulate, SimOptions};
use crate::theory::ClosedLoop;
use serde::Serialize;

/// The zero-rate extrapolation must match the static fold to within this fraction.
pub const EXTRAPOLATION_TOLERANCE: f64 = 0.005;

/// One run of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SweepPoint {
    /// Load ramp rate (N·m/s).
    pub rate_nm_s: f64,
    /// Load at the first jump in the swept direction (N·m), if one was found.
    pub jump_load_nm: Option<f64>,
    /// Jump load minus the static fold load (N·m).
    pub delay_nm: Option<f64>,
}

/// The fit of `T_jump = T0 + a rate^p`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DelayFit {
    /// Extrapolated jump load at zero rate (N·m).
    pub t0_nm: f64,
    /// Coefficient a (N·m per (N·m/s)^p).
    pub a: f64,
    /// Fitted exponent p.
    pub exponent: f64,
    /// Root-mean-square residual (N·m).
    pub rms_nm: f64,
}

/// What `rig sweep` reports.
#[derive(Debug, Clone, Serialize)]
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
    /// |T0 − static fold| / static fold.
    pub extrapolation_error: Option<f64>,
}

fn fit_for_p(rates: &[f64], loads: &[f64], p: f64) -> (f64, f64, f64) {
    // Least squares of loads ≈ t0 + a x with x = rate^p.
    let n = rates.len() as f64;
    let xs: Vec<f64> = rates.iter().map(|r| r.powf(p)).collect();
    let (sx, sy) = (xs.iter().sum::<f64>(), loads.iter().sum::<f64>());
    let sxx: f64 = xs.iter().map(|x| x * x).sum();
    let sxy: f64 = xs.iter().zip(loads).map(|(x, y)| x * y).sum();
    let a = (n * sxy - sx * sy) / (n * sxx - sx * sx);
    let t0 = (sy - a * sx) / n;
    let ss: f64 = xs
        .iter()
        .zip(loads)
        .map(|(x, y)| (y - t0 - a * x).powi(2))
        .sum();
    (t0, a, ss)
}

/// Fits `loads ≈ T0 + a rates^p` with p in [0.2, 2].
pub fn fit_delay_law(rates: &[f64], loads: &[f64]) -> Option<DelayFit> {
    if rates.len() < 3 || rates.len() != loads.len() {
        return None;
    }
    let (mut lo, mut hi) = (0.2f64, 2.0f64);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let cost = |p: f64| fit_for_p(rates, loads, p).2;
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
    let (t0, a, ss) = fit_for_p(rates, loads, p);
    Some(DelayFit {
        t0_nm: t0,
        a,
        exponent: p,
        rms_nm: (ss / rates.len() as f64).sqrt(),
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
        let mut rows = Vec::new();
        simulate(&sc, &SimOptions { decimation: 10 }, |r| rows.push(*r));
        let jump = detect_jumps(&rows, scale, &JumpConfig::default())
            .into_iter()
            .find(|j| j.direction == direction)
            .map(|j| j.load_nm);
        SweepPoint {
            rate_nm_s: rate,
            jump_load_nm: jump,
            delay_nm: jump.map(|l| l - static_fold),
        }
    };
    let points = crate::parallel::map(rates, threads, |&r| run(r));
    let (rs, ls): (Vec<f64>, Vec<f64>) = points
        .iter()
        .filter_map(|p| p.jump_load_nm.map(|l| (p.rate_nm_s, l)))
        .unzip();
    let fit = fit_delay_law(&rs, &ls);
    // Straight line in log–log of |delay| against rate.
    let logs: Vec<(f64, f64)> = points
        .iter()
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
        extrapolation_error: fit.map(|f| ((f.t0_nm - static_fold) / static_fold).abs()),
        points,
        fit,
        loglog_exponent,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_recovers_a_known_law() {
        let rates = [0.4, 0.2, 0.1, 0.05, 0.025];
        let loads: Vec<f64> = rates
            .iter()
            .map(|r: &f64| 2.75 + 0.4 * r.powf(0.667))
            .collect();
        let f = fit_delay_law(&rates, &loads).unwrap();
        assert!((f.t0_nm - 2.75).abs() < 1e-6, "{f:?}");
        assert!((f.exponent - 0.667).abs() < 1e-4, "{f:?}");
        assert!((f.a - 0.4).abs() < 1e-4);
    }
}
