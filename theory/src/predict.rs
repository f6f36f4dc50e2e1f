//! The whole prediction for one operating condition: what `rig predict` prints.

use super::branch::{equilibrium_currents, fold_currents, fold_loads, try_equilibrium_currents};
use super::closed_loop::ClosedLoop;
use super::error::{finite, TheoryError};
use super::hopf::{classify, eigenvalues, hopf_points, HopfPoint, Stability};
use super::lyapunov::{Certificate, LyapunovTerms};
use serde::Serialize;

/// Bumped whenever a field of the JSON output changes meaning or is removed. Version 2: Hopf
/// points on every piece of the branch, with their branch, the direction of the pair and the
/// other eigenvalues (`loses_stability_with_rising_r` replaced by
/// `pair_enters_rhp_with_rising_r` and `changes_stability`).
pub const SCHEMA_VERSION: u32 = 2;

/// One equilibrium of (8)–(11).
#[derive(Debug, Clone, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Equilibrium {
    /// r = x4/u2⁰, a real root of (38).
    pub r: f64,
    /// State `[x1 (Wb), x2 (Wb), x3 (rad/s), x4 (A)]` of (39).
    pub x: [f64; 4],
    /// q-axis current u3 = x4 (A).
    pub iq: f64,
    /// Slip frequency ĉ1 u3 / u2⁰ (rad/s).
    pub slip: f64,
    /// Rotor flux magnitude √(x1² + x2²) (Wb).
    pub flux: f64,
    /// Jacobian (49) eigenvalues as `[re, im]` (1/s), by descending real part.
    pub eigenvalues: Vec<[f64; 2]>,
    /// Local stability.
    pub stability: Stability,
    /// Theorem 1 at this equilibrium.
    pub certificate: Certificate,
}

/// Saddle-node folds for κ > 3.
#[derive(Debug, Clone, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Folds {
    /// Fold currents `[r1, r2]` of (48).
    pub r: [f64; 2],
    /// Normalised load of the upper fold f(r1): jump up on a rising load.
    pub r_star_up: f64,
    /// Normalised load of the lower fold f(r2): jump down on a falling load.
    pub r_star_down: f64,
    /// Load torque at the upper fold (N·m).
    pub load_up_nm: f64,
    /// Load torque at the lower fold (N·m).
    pub load_down_nm: f64,
    /// Width of the hysteresis band (N·m).
    pub hysteresis_nm: f64,
}

/// The κ interval around 1 on which Theorem 1 certifies the operating point at a fixed load.
#[derive(Debug, Clone, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Margin {
    /// Lowest certified κ (the search stops at `kappa_search[0]`).
    pub kappa_low: f64,
    /// Highest certified κ (the search stops at `kappa_search[1]`).
    pub kappa_high: f64,
    /// The search range.
    pub kappa_search: [f64; 2],
}

/// Everything `rig predict` reports.
#[derive(Debug, Clone, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Prediction {
    /// [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// The closed loop analysed.
    pub system: ClosedLoop,
    /// Load torque T_m (N·m).
    pub load_nm: f64,
    /// Steady-state electrical torque T_e = T_m + (c3/c4) w_ref (N·m).
    pub electrical_torque_nm: f64,
    /// Normalised load r*.
    pub r_star: f64,
    /// Torque per unit of r*: c5 c2 (u2⁰)² / c1 (N·m).
    pub torque_scale_nm: f64,
    /// All equilibria at this load, by ascending r.
    pub equilibria: Vec<Equilibrium>,
    /// Index into `equilibria` of the operating point: the stable one of lowest |r|.
    pub operating_point: Option<usize>,
    /// Folds, or `None` for κ ≤ 3 (unique equilibrium at every load).
    pub folds: Option<Folds>,
    /// Theorem-1 margin at this load, if κ = 1 is certified here.
    pub margin: Option<Margin>,
    /// Hopf points on every piece of the branch for loads up to `load_max_nm`.
    pub hopf: Vec<HopfPoint>,
    /// Upper end of the load range scanned for Hopf points (N·m).
    pub load_max_nm: f64,
}

/// Whether Theorem 1 certifies global stability at load `r_star` for `cl`: there must be a
/// single equilibrium (global stability excludes others) and the certificate must hold there.
/// A loop that does not validate ([`ClosedLoop::validate`]) is not certified.
pub fn certified(cl: &ClosedLoop, r_star: f64) -> bool {
    if cl.validate().is_err() {
        return false;
    }
    let roots = equilibrium_currents(cl.kappa, r_star);
    match roots.as_slice() {
        [r] => LyapunovTerms::new(cl, *r).certificate().holds,
        _ => false,
    }
}

/// The largest interval `[κ_low, κ_high]` ∋ 1 on which the certificate holds at load `r_star`,
/// searching κ in `[lo, hi]`: a geometric scan outwards from 1 (120 points per decade), then
/// bisection of the first failure. `None` if κ = 1 itself is not certified, or the search range
/// is not a finite `0 < lo < 1 < hi` (then there is no bounded search to make).
pub fn margin(cl: &ClosedLoop, r_star: f64, lo: f64, hi: f64) -> Option<Margin> {
    if !(lo > 0.0 && lo < 1.0 && hi > 1.0 && hi.is_finite()) {
        return None;
    }
    let at = |k: f64| certified(&ClosedLoop { kappa: k, ..*cl }, r_star);
    if !at(1.0) {
        return None;
    }
    let edge = |limit: f64| {
        let step = (limit.ln() / 120.0 / limit.ln().abs() * std::f64::consts::LN_10).exp();
        let mut good = 1.0f64;
        loop {
            let next = good * step;
            let past = if limit > 1.0 {
                next >= limit
            } else {
                next <= limit
            };
            if past {
                return if at(limit) {
                    limit
                } else {
                    bisect_edge(&at, good, limit)
                };
            }
            if !at(next) {
                return bisect_edge(&at, good, next);
            }
            good = next;
        }
    };
    Some(Margin {
        kappa_low: edge(lo),
        kappa_high: edge(hi),
        kappa_search: [lo, hi],
    })
}

fn bisect_edge(at: &impl Fn(f64) -> bool, mut good: f64, mut bad: f64) -> f64 {
    for _ in 0..60 {
        let mid = (good * bad).sqrt();
        if at(mid) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    good
}

/// Analyses the closed loop `cl` at load `load_nm`, scanning for Hopf points up to
/// `load_max_nm`. An error if `cl` does not validate ([`ClosedLoop::validate`]), a load is not
/// finite, or an equilibrium's eigenvalues or the Hopf scan are not computable: never a hang, and
/// never a NaN in place of an answer.
pub fn predict(cl: &ClosedLoop, load_nm: f64, load_max_nm: f64) -> Result<Prediction, TheoryError> {
    cl.validate()?;
    finite("the load T_m", load_nm)?;
    finite("the upper end of the Hopf scan load_max", load_max_nm)?;
    let r_star = finite("the normalised load r*", cl.r_star_for_load(load_nm))?;
    let equilibria = try_equilibrium_currents(cl.kappa, r_star)?
        .as_slice()
        .iter()
        .map(|&r| {
            let x = cl.equilibrium(r);
            let j = cl.jacobian(r);
            for v in x.iter() {
                finite("an equilibrium state (39)", *v)?;
            }
            Ok(Equilibrium {
                r,
                x: [x[0], x[1], x[2], x[3]],
                iq: x[3],
                slip: cl.kappa * cl.motor.c1 * x[3] / cl.drive.u2_0,
                flux: x[0].hypot(x[1]),
                eigenvalues: eigenvalues(&j)?.iter().map(|z| [z.re, z.im]).collect(),
                stability: classify(&j)?,
                certificate: LyapunovTerms::new(cl, r).certificate(),
            })
        })
        .collect::<Result<Vec<Equilibrium>, TheoryError>>()?;
    let operating_point = equilibria
        .iter()
        .enumerate()
        .filter(|(_, e)| e.stability == Stability::Stable)
        .min_by(|a, b| a.1.r.abs().total_cmp(&b.1.r.abs()))
        .map(|(i, _)| i);
    let folds = fold_currents(cl.kappa)
        .zip(fold_loads(cl.kappa))
        .map(|((r1, r2), (down, up))| {
            let (load_up_nm, load_down_nm) = (cl.load_for_r_star(up), cl.load_for_r_star(down));
            Folds {
                r: [r1, r2],
                r_star_up: up,
                r_star_down: down,
                load_up_nm,
                load_down_nm,
                hysteresis_nm: load_up_nm - load_down_nm,
            }
        });
    // Scan r up to where the load reaches load_max on the branch (f(r) ≥ r/κ for large r).
    let r_star_max = finite(
        "the normalised load at load_max",
        cl.r_star_for_load(load_max_nm),
    )?
    .max(r_star);
    let r_max = try_equilibrium_currents(cl.kappa, r_star_max.max(1e-9))?
        .as_slice()
        .last()
        .copied()
        .unwrap_or(1.0)
        .max(fold_currents(cl.kappa).map_or(0.0, |(_, r2)| 1.5 * r2));
    Ok(Prediction {
        schema_version: SCHEMA_VERSION,
        system: *cl,
        load_nm,
        electrical_torque_nm: cl.electrical_torque_for_load(load_nm),
        r_star,
        torque_scale_nm: cl.torque_scale(),
        equilibria,
        operating_point,
        folds,
        margin: margin(cl, r_star, 0.01, 100.0),
        hopf: hopf_points(cl, r_max, 4000)?,
        load_max_nm,
    })
}
