//! Local stability along the equilibrium branch and Hopf bifurcations.
//!
//! The paper leaves open where a complex pair of Jacobian eigenvalues crosses the imaginary axis;
//! the rig answers it numerically. For the quartic characteristic polynomial
//! `λ⁴ + a1 λ³ + a2 λ² + a3 λ + a4` of J(κ, r) (49), Routh–Hurwitz says all roots are in the open
//! left half-plane iff a1, a3, a4 > 0 and `H3 = a1 a2 a3 − a3² − a1² a4 > 0`. A real eigenvalue
//! crosses zero where a4 = det J = 0 (the folds); a complex pair crosses at `±iω` where H3 = 0
//! with a1 a3 > 0 and a4 > 0, and then `ω² = a3 / a1`. Hopf points are the sign changes of H3
//! along the branch r ↦ (r* = f(r), J(κ, r)), located by bisection and confirmed on the
//! eigenvalues themselves.

use super::branch::f;
use super::closed_loop::ClosedLoop;
use nalgebra::{Complex, Matrix4};
use serde::Serialize;

/// Coefficients `[a1, a2, a3, a4]` of the monic characteristic polynomial of `j`.
pub fn char_poly(j: &Matrix4<f64>) -> [f64; 4] {
    let a1 = -j.trace();
    let mut a2 = 0.0;
    for p in 0..4 {
        for q in p + 1..4 {
            a2 += j[(p, p)] * j[(q, q)] - j[(p, q)] * j[(q, p)];
        }
    }
    let mut a3 = 0.0;
    for skip in 0..4 {
        let idx: Vec<usize> = (0..4).filter(|&i| i != skip).collect();
        let m = nalgebra::Matrix3::from_fn(|a, b| j[(idx[a], idx[b])]);
        a3 -= m.determinant();
    }
    [a1, a2, a3, j.determinant()]
}

/// The Hurwitz determinant `H3 = a1 a2 a3 − a3² − a1² a4`.
pub fn hurwitz_h3(a: &[f64; 4]) -> f64 {
    a[0] * a[1] * a[2] - a[2] * a[2] - a[0] * a[0] * a[3]
}

/// Eigenvalues of `j`, sorted by descending real part.
pub fn eigenvalues(j: &Matrix4<f64>) -> [Complex<f64>; 4] {
    let ev = j.complex_eigenvalues();
    let mut out = [ev[0], ev[1], ev[2], ev[3]];
    out.sort_by(|a, b| b.re.total_cmp(&a.re));
    out
}

/// Local stability of an equilibrium from its linearisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stability {
    /// All eigenvalues in the open left half-plane: locally exponentially stable.
    Stable,
    /// At least one eigenvalue in the open right half-plane.
    Unstable,
    /// An eigenvalue on the imaginary axis (to rounding): a bifurcation point.
    Critical,
}

/// Classifies by the sign of the largest real part of the eigenvalues, with `Critical` for a
/// real part within 1e-9 of the spectral radius of zero.
pub fn classify(j: &Matrix4<f64>) -> Stability {
    let ev = eigenvalues(j);
    let radius = ev.iter().map(|z| z.norm()).fold(0.0, f64::max).max(1e-300);
    let max_re = ev[0].re;
    if max_re.abs() <= 1e-9 * radius {
        Stability::Critical
    } else if max_re < 0.0 {
        Stability::Stable
    } else {
        Stability::Unstable
    }
}

/// A Hopf point on the branch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HopfPoint {
    /// κ of the branch.
    pub kappa: f64,
    /// Current `r = x4/u2⁰` at the crossing.
    pub r: f64,
    /// Normalised load r* = f(r).
    pub r_star: f64,
    /// Load torque (N·m).
    pub load_nm: f64,
    /// Angular frequency ω of the crossing pair (rad/s).
    pub omega: f64,
    /// `true` if the pair moves into the right half-plane as r increases (stability lost on a
    /// rising current), `false` if it returns.
    pub loses_stability_with_rising_r: bool,
    /// Largest real part of the crossing pair at the located point (≈ 0).
    pub residual_re: f64,
}

/// Finds Hopf points on the branch of `cl` for r in `(0, r_max]` with `n` scan intervals.
pub fn hopf_points(cl: &ClosedLoop, r_max: f64, n: usize) -> Vec<HopfPoint> {
    let h3_at = |r: f64| {
        let a = char_poly(&cl.jacobian(r));
        (hurwitz_h3(&a), a)
    };
    // A zero of H3 is a crossing of a complex pair ±iω only where ω² = a3/a1 > 0 and det J > 0;
    // checked at the located zero, since a3 may change sign within the scan step itself.
    let admissible = |a: &[f64; 4]| a[0] > 0.0 && a[2] > 0.0 && a[3] > 0.0;
    let mut out = Vec::new();
    let mut r_prev = r_max * 1e-6;
    let mut h_prev = h3_at(r_prev).0;
    for i in 1..=n {
        let r = r_max * i as f64 / n as f64;
        let (h, _) = h3_at(r);
        if h.signum() != h_prev.signum() {
            let (mut lo, mut hi, h_lo) = (r_prev, r, h_prev);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if mid <= lo || mid >= hi {
                    break;
                }
                if h3_at(mid).0.signum() == h_lo.signum() {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let rc = 0.5 * (lo + hi);
            let (_, ac) = h3_at(rc);
            if !admissible(&ac) {
                (r_prev, h_prev) = (r, h);
                continue;
            }
            let omega = (ac[2] / ac[0]).sqrt();
            let ev = eigenvalues(&cl.jacobian(rc));
            // The eigenvalue closest to iω confirms the crossing.
            let residual = ev
                .iter()
                .min_by(|x, y| {
                    let dx = (x.im.abs() - omega).abs() + x.re.abs();
                    let dy = (y.im.abs() - omega).abs() + y.re.abs();
                    dx.total_cmp(&dy)
                })
                .map(|z| z.re)
                .unwrap_or(f64::NAN);
            let r_star = f(cl.kappa, rc);
            out.push(HopfPoint {
                kappa: cl.kappa,
                r: rc,
                r_star,
                load_nm: cl.load_for_r_star(r_star),
                omega,
                loses_stability_with_rising_r: h_lo > 0.0,
                residual_re: residual,
            });
        }
        (r_prev, h_prev) = (r, h);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::closed_loop::tests::parameter_sets;
    use super::*;
    use ifoc_controller::DriveSettings;
    use ifoc_plant::MotorParams;

    #[test]
    fn char_poly_matches_eigenvalues() {
        for cl in parameter_sets() {
            for r in [0.1, 0.7, 2.0] {
                let j = cl.jacobian(r);
                let a = char_poly(&j);
                for z in eigenvalues(&j) {
                    let v = z.powi(4) + z.powi(3) * a[0] + z.powi(2) * a[1] + z * a[2] + a[3];
                    assert!(
                        v.norm() < 1e-6 * (1.0 + a.iter().map(|x| x.abs()).fold(0.0, f64::max))
                    );
                }
            }
        }
    }

    /// The classification by Liénard–Chipart agrees with the signs of the eigenvalues.
    #[test]
    fn classification_agrees_with_eigenvalues() {
        let mut counts = [0; 2];
        for cl in parameter_sets() {
            for i in 1..60 {
                let r = 0.05 * i as f64;
                let j = cl.jacobian(r);
                let max_re = eigenvalues(&j)[0].re;
                match classify(&j) {
                    Stability::Stable => {
                        assert!(max_re < 0.0);
                        counts[0] += 1
                    }
                    Stability::Unstable => {
                        assert!(max_re > 0.0);
                        counts[1] += 1
                    }
                    Stability::Critical => assert!(max_re.abs() < 1e-3),
                }
            }
        }
        assert!(counts[0] > 100 && counts[1] > 10, "{counts:?}");
    }

    /// The paper's Fact 2 (no Hopf): equilibria with (46) satisfied are stable, the others not.
    /// With the default drive there is no Hopf point on the κ = 4 branch, so the middle branch
    /// between the folds is the only unstable part.
    #[test]
    fn middle_branch_is_unstable_and_outer_branches_stable_for_kappa_4() {
        let cl = ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings::DEFAULT,
            w_ref: 100.0,
            kappa: 4.0,
        };
        assert!(hopf_points(&cl, 3.0, 3000).is_empty());
        let (r1, r2) = super::super::branch::fold_currents(4.0).unwrap();
        for i in 1..300 {
            let r = 0.01 * i as f64;
            if (r - r1).abs() < 1e-3 || (r - r2).abs() < 1e-3 {
                continue;
            }
            let want = if r > r1 && r < r2 {
                Stability::Unstable
            } else {
                Stability::Stable
            };
            assert_eq!(classify(&cl.jacobian(r)), want, "r={r}");
        }
    }

    /// Hopf points where a3 changes sign within the same scan step are found (default drive at
    /// κ = 16 has one just above the lower fold current r2).
    #[test]
    fn hopf_point_next_to_the_lower_fold_is_found() {
        let cl = ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings::DEFAULT,
            w_ref: 100.0,
            kappa: 16.0,
        };
        let (_, r2) = super::super::branch::fold_currents(16.0).unwrap();
        let h = hopf_points(&cl, 3.0, 4000);
        assert!(
            h.iter().any(|h| h.r > r2 && h.r < r2 + 0.1),
            "{h:?} (r2 = {r2})"
        );
        // Between r2 and that point the branch is unstable by its eigenvalues, beyond it stable.
        let hp = h.iter().find(|h| h.r > r2).unwrap();
        let mid = 0.5 * (r2 + hp.r);
        assert!(eigenvalues(&cl.jacobian(mid))[0].re > 0.0);
        assert!(eigenvalues(&cl.jacobian(hp.r + 0.05))[0].re < 0.0);
    }

    /// A Hopf point found by the scan is a true crossing: just before it all eigenvalues are in
    /// the left half-plane and just after a complex pair is in the right one (or the reverse).
    #[test]
    fn hopf_points_are_true_crossings_of_a_complex_pair() {
        let mut found = 0;
        for cl in parameter_sets() {
            for h in hopf_points(&cl, 4.0, 4000) {
                found += 1;
                assert!(h.residual_re.abs() < 1e-6 * h.omega.max(1.0), "{h:?}");
                let e = 1e-4 * h.r;
                let before = eigenvalues(&cl.jacobian(h.r - e));
                let after = eigenvalues(&cl.jacobian(h.r + e));
                let (s, u) = if h.loses_stability_with_rising_r {
                    (before, after)
                } else {
                    (after, before)
                };
                let pair = u.iter().filter(|z| z.re > 0.0).count();
                assert_eq!(pair, 2, "two eigenvalues cross: {u:?}");
                assert!(u
                    .iter()
                    .filter(|z| z.re > 0.0)
                    .all(|z| z.im.abs() > 0.5 * h.omega));
                assert!(s[0].re < u[0].re);
            }
        }
        assert!(
            found > 0,
            "the parameter sets include a drive with a Hopf point"
        );
    }
}
