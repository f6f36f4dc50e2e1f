//! Local stability along the equilibrium branch and Hopf bifurcations.
//!
//! The paper leaves open where a complex pair of Jacobian eigenvalues crosses the imaginary axis;
//! the rig answers it numerically. For the quartic characteristic polynomial
//! `λ⁴ + a1 λ³ + a2 λ² + a3 λ + a4` of J(κ, r) (49), Routh–Hurwitz says all roots are in the open
//! left half-plane iff a1, a3, a4 > 0 and `H3 = a1 a2 a3 − a3² − a1² a4 > 0`. A real eigenvalue
//! crosses zero where a4 = det J = 0 (the folds). A pair `±iω` (ω > 0) is a root iff, from the
//! imaginary part of the polynomial at λ = iω, `ω² = a3 / a1 > 0`, and, from its real part,
//! `ω⁴ − a2 ω² + a4 = 0`, which with ω² = a3/a1 and a factor a1² is `H3 = 0` — whatever the
//! sign of a4. So a complex pair crosses on every piece of the branch ([`Branch`]), the middle
//! (saddle, det J < 0) one included, where the equilibrium stays unstable through the crossing
//! but its unstable manifold grows or shrinks by two dimensions.
//!
//! H3 is also Orlando's product of the pairwise sums of the roots, `H3 = Π_{i<j} (λi + λj)`, so
//! a zero of H3 with a3/a1 < 0 is a real pair ±σ (no crossing), and at a crossing of the pair
//! σ ± iω with the other two roots μ1, μ2, `sign H3 = sign σ · sign(μ1 + μ2)`: the pair enters
//! the right half-plane where H3 takes the sign of μ1 + μ2.
//!
//! Hopf points are the sign changes of H3 along the branch r ↦ (r* = f(r), J(κ, r)), located by
//! bisection (at most 200 halvings), kept where a3/a1 > 0 at the located zero, and confirmed on
//! the eigenvalues themselves. A scan interval that holds two zeros of H3 shows no sign change:
//! such a pair of crossings closer than the scan step is not found.
//!
//! Every computation here is total: eigenvalues come from a Schur decomposition with a bounded
//! number of iterations on a matrix checked to be finite, and a value that is not finite gives a
//! [`TheoryError`] (nalgebra's own `complex_eigenvalues` loops forever on a matrix with an
//! infinite or NaN entry).

use super::branch::{f, Branch};
use super::closed_loop::ClosedLoop;
use super::error::{finite, TheoryError};
use nalgebra::{Complex, Matrix4, Schur};
use serde::Serialize;

/// Iteration bound of the Schur decomposition of a 4 × 4 Jacobian (it takes a few tens).
pub const SCHUR_MAX_ITERATIONS: usize = 10_000;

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

/// Eigenvalues of `j`, sorted by descending real part; an error if an entry of `j` or an
/// eigenvalue is not finite, or the Schur iteration does not converge within
/// [`SCHUR_MAX_ITERATIONS`].
pub fn eigenvalues(j: &Matrix4<f64>) -> Result<[Complex<f64>; 4], TheoryError> {
    if let Some(v) = j.iter().find(|v| !v.is_finite()) {
        return Err(TheoryError::NonFinite {
            what: "a Jacobian entry",
            value: *v,
        });
    }
    let schur = Schur::try_new(*j, f64::EPSILON, SCHUR_MAX_ITERATIONS).ok_or(
        TheoryError::NoConvergence {
            what: "the Schur decomposition of the Jacobian",
            iterations: SCHUR_MAX_ITERATIONS,
        },
    )?;
    let ev = schur.complex_eigenvalues();
    let mut out = [ev[0], ev[1], ev[2], ev[3]];
    for z in &out {
        finite("an eigenvalue's real part", z.re)?;
        finite("an eigenvalue's imaginary part", z.im)?;
    }
    out.sort_by(|a, b| b.re.total_cmp(&a.re));
    Ok(out)
}

/// Local stability of an equilibrium from its linearisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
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
/// real part within 1e-9 of the spectral radius of zero; an error where the eigenvalues are not
/// computable ([`eigenvalues`]).
pub fn classify(j: &Matrix4<f64>) -> Result<Stability, TheoryError> {
    let ev = eigenvalues(j)?;
    let radius = ev.iter().map(|z| z.norm()).fold(0.0, f64::max).max(1e-300);
    let max_re = ev[0].re;
    Ok(if max_re.abs() <= 1e-9 * radius {
        Stability::Critical
    } else if max_re < 0.0 {
        Stability::Stable
    } else {
        Stability::Unstable
    })
}

/// A Hopf point on the branch: a complex pair of eigenvalues of (49) on the imaginary axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct HopfPoint {
    /// κ of the branch.
    pub kappa: f64,
    /// Current `r = x4/u2⁰` at the crossing.
    pub r: f64,
    /// Normalised load r* = f(r).
    pub r_star: f64,
    /// Load torque (N·m).
    pub load_nm: f64,
    /// Angular frequency ω of the crossing pair (rad/s), `√(a3/a1)`.
    pub omega: f64,
    /// The piece of the branch the crossing lies on ([`Branch`]).
    pub branch: Branch,
    /// `true` if the pair moves into the right half-plane as r increases, `false` if it moves
    /// out of it.
    pub pair_enters_rhp_with_rising_r: bool,
    /// `true` if the other two eigenvalues are in the open left half-plane, so the
    /// equilibrium's local stability changes at the crossing; `false` on the middle branch,
    /// whose real positive eigenvalue keeps it unstable on both sides.
    pub changes_stability: bool,
    /// The other two eigenvalues at the crossing as `[re, im]` (1/s), by descending real part.
    pub other_eigenvalues: [[f64; 2]; 2],
    /// Real part of the eigenvalue closest to iω at the located point (≈ 0).
    pub residual_re: f64,
}

/// Finds Hopf points on the branch of `cl` for r in `(0, r_max]` with `n` scan intervals, on
/// every piece of the branch. An error if `cl` does not validate, `r_max` is not finite and
/// positive, or a Jacobian or its eigenvalues are not computable along the scan.
pub fn hopf_points(cl: &ClosedLoop, r_max: f64, n: usize) -> Result<Vec<HopfPoint>, TheoryError> {
    cl.validate()?;
    finite("the upper end r_max of the Hopf scan", r_max)?;
    if r_max <= 0.0 {
        return Err(TheoryError::OutOfDomain {
            what: "r_max",
            value: r_max,
            domain: "r_max > 0",
        });
    }
    let h3_at = |r: f64| -> Result<(f64, [f64; 4]), TheoryError> {
        let a = char_poly(&cl.jacobian(r));
        Ok((finite("the Hurwitz determinant H3", hurwitz_h3(&a))?, a))
    };
    let mut out = Vec::new();
    let mut r_prev = r_max * 1e-6;
    let mut h_prev = h3_at(r_prev)?.0;
    for i in 1..=n {
        let r = r_max * i as f64 / n as f64;
        let (h, _) = h3_at(r)?;
        if h.signum() != h_prev.signum() {
            let (mut lo, mut hi, h_lo) = (r_prev, r, h_prev);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if mid <= lo || mid >= hi {
                    break;
                }
                if h3_at(mid)?.0.signum() == h_lo.signum() {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let rc = 0.5 * (lo + hi);
            if let Some(p) = crossing_at(cl, rc, h_lo)? {
                out.push(p);
            }
        }
        (r_prev, h_prev) = (r, h);
    }
    Ok(out)
}

/// The Hopf point at a located zero `rc` of H3 (with H3 of sign `h_lo` just below it), or
/// `None` if the zero is a real pair ±σ (a3/a1 ≤ 0, checked here since a3 may change sign within
/// the scan step itself).
fn crossing_at(cl: &ClosedLoop, rc: f64, h_lo: f64) -> Result<Option<HopfPoint>, TheoryError> {
    let j = cl.jacobian(rc);
    let a = char_poly(&j);
    let omega2 = a[2] / a[0];
    if !(omega2 > 0.0 && omega2.is_finite()) {
        return Ok(None);
    }
    let omega = omega2.sqrt();
    let ev = eigenvalues(&j)?;
    // The pair: the eigenvalue closest to iω and, of the others, the one closest to −iω.
    let dist = |z: &Complex<f64>, w: f64| (z - Complex::new(0.0, w)).norm();
    let nearest = |skip: Option<usize>, w: f64| {
        (0..4)
            .filter(|&k| Some(k) != skip)
            .min_by(|&x, &y| dist(&ev[x], w).total_cmp(&dist(&ev[y], w)))
            .unwrap_or(0)
    };
    let up = nearest(None, omega);
    let down = nearest(Some(up), -omega);
    let mut others = (0..4).filter(|&k| k != up && k != down).map(|k| ev[k]);
    let (mu1, mu2) = match (others.next(), others.next()) {
        (Some(a), Some(b)) => (a, b),
        _ => return Ok(None),
    };
    let mu_sum = mu1.re + mu2.re;
    let r_star = f(cl.kappa, rc);
    Ok(Some(HopfPoint {
        kappa: cl.kappa,
        r: rc,
        r_star,
        load_nm: cl.load_for_r_star(r_star),
        omega,
        branch: Branch::of(cl.kappa, rc),
        // sign H3 = sign σ · sign(μ1 + μ2): σ > 0 above rc iff H3 there has the sign of μ1 + μ2.
        pair_enters_rhp_with_rising_r: (h_lo > 0.0) == (mu_sum < 0.0),
        changes_stability: mu1.re < 0.0 && mu2.re < 0.0,
        other_eigenvalues: [[mu1.re, mu1.im], [mu2.re, mu2.im]],
        residual_re: ev[up].re,
    }))
}

#[cfg(test)]
mod tests {
    use super::super::closed_loop::tests::parameter_sets;
    use super::super::TheoryError;
    use super::*;
    use ifoc_controller::DriveSettings;
    use ifoc_plant::MotorParams;

    #[test]
    fn char_poly_matches_eigenvalues() {
        for cl in parameter_sets() {
            for r in [0.1, 0.7, 2.0] {
                let j = cl.jacobian(r);
                let a = char_poly(&j);
                for z in eigenvalues(&j).unwrap() {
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
                let max_re = eigenvalues(&j).unwrap()[0].re;
                match classify(&j).unwrap() {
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
        assert!(hopf_points(&cl, 3.0, 3000).unwrap().is_empty());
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
            assert_eq!(classify(&cl.jacobian(r)).unwrap(), want, "r={r}");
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
        let h = hopf_points(&cl, 3.0, 4000).unwrap();
        assert!(
            h.iter().any(|h| h.r > r2 && h.r < r2 + 0.1),
            "{h:?} (r2 = {r2})"
        );
        // Between r2 and that point the branch is unstable by its eigenvalues, beyond it stable.
        let hp = h.iter().find(|h| h.r > r2).unwrap();
        let mid = 0.5 * (r2 + hp.r);
        assert!(eigenvalues(&cl.jacobian(mid)).unwrap()[0].re > 0.0);
        assert!(eigenvalues(&cl.jacobian(hp.r + 0.05)).unwrap()[0].re < 0.0);
    }

    /// A Hopf point found by the scan is a true crossing, checked on the eigenvalues alone: at
    /// the point two of them are ±iω, the other two are the reported ones, and across it the
    /// number of complex eigenvalues in the right half-plane changes by two in the reported
    /// direction; the stability changes exactly where the other two are in the left half-plane.
    #[test]
    fn hopf_points_are_true_crossings_of_a_complex_pair() {
        let mut found = [0; 4];
        for cl in parameter_sets().into_iter().chain([kappa_50_drive()]) {
            for h in hopf_points(&cl, 4.0, 4000).unwrap() {
                found[h.branch as usize] += 1;
                assert_crossing(&cl, &h);
            }
        }
        assert!(
            found[Branch::Middle as usize] > 0 && found[Branch::Upper as usize] > 0,
            "the drives include Hopf points on the middle and the upper branch: {found:?}"
        );
    }

    /// Checks one Hopf point against the eigenvalues of J near it.
    fn assert_crossing(cl: &ClosedLoop, h: &HopfPoint) {
        let ev = eigenvalues(&cl.jacobian(h.r)).unwrap();
        let tol = 1e-6 * h.omega.max(1.0);
        for w in [h.omega, -h.omega] {
            assert!(
                ev.iter().any(|z| (z - Complex::new(0.0, w)).norm() < tol),
                "{w}i among {ev:?} ({h:?})"
            );
        }
        for [re, im] in h.other_eigenvalues {
            assert!(
                ev.iter().any(|z| (z - Complex::new(re, im)).norm() < tol),
                "{re}+{im}i among {ev:?}"
            );
        }
        assert!(h.residual_re.abs() < tol, "{h:?}");
        let e = 1e-4 * h.r;
        let complex_rhp = |r: f64| {
            eigenvalues(&cl.jacobian(r))
                .unwrap()
                .iter()
                .filter(|z| z.re > 0.0 && z.im.abs() > 0.5 * h.omega)
                .count() as i32
        };
        let change = complex_rhp(h.r + e) - complex_rhp(h.r - e);
        assert_eq!(
            change,
            if h.pair_enters_rhp_with_rising_r {
                2
            } else {
                -2
            },
            "{h:?}"
        );
        let stable = |r: f64| classify(&cl.jacobian(r)).unwrap() == Stability::Stable;
        assert_eq!(
            stable(h.r - e) != stable(h.r + e),
            h.changes_stability,
            "{h:?}"
        );
        assert_eq!(h.branch, Branch::of(cl.kappa, h.r));
        if h.branch == Branch::Middle {
            assert!(!h.changes_stability && cl.det_jacobian(h.r) < 0.0);
        }
    }

    fn kappa_50_drive() -> ClosedLoop {
        ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings {
                u2_0: 2.0,
                kp: 0.001,
                ki: 2.0,
                iq_limit: None,
            },
            w_ref: 100.0,
            kappa: 50.0,
        }
    }

    /// κ = 50, u2⁰ = 2 A, kp = 0.001, ki = 2: a complex pair crosses on the middle (saddle)
    /// branch at T_m ≈ 0.3913 N·m, ω ≈ 65.01 rad/s, where det J < 0; a scan that required
    /// det J > 0 reported no Hopf point at all here.
    #[test]
    fn crossing_on_the_middle_branch_is_reported() {
        let cl = kappa_50_drive();
        let p = super::super::predict(&cl, 0.0, 10.0).unwrap();
        let mid: Vec<&HopfPoint> = p
            .hopf
            .iter()
            .filter(|h| h.branch == Branch::Middle)
            .collect();
        assert_eq!(mid.len(), 1, "{:?}", p.hopf);
        let h = mid[0];
        assert!((h.load_nm - 0.3913).abs() < 1e-3 * 0.3913, "{h:?}");
        assert!((h.omega - 65.01).abs() < 1e-3 * 65.01, "{h:?}");
        assert!(cl.det_jacobian(h.r) < 0.0);
        // One real eigenvalue in the right half-plane, one in the left.
        let [a, b] = h.other_eigenvalues;
        assert!(
            a[1] == 0.0 && b[1] == 0.0 && a[0] > 0.0 && b[0] < 0.0,
            "{h:?}"
        );
        assert_crossing(&cl, h);
    }

    /// Independent of H3: the number of eigenvalues in the right half-plane, counted on a fine
    /// grid of r, changes only at the folds (by one) and at the reported Hopf points (by two),
    /// and at every reported point. The default-drive cases a det J > 0 scan already found (the
    /// κ = 16 point next to the lower fold, the drives of `parameter_sets`) are among them.
    #[test]
    fn every_change_of_the_unstable_count_is_a_fold_or_a_reported_hopf_point() {
        let sixteen = ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings::DEFAULT,
            w_ref: 100.0,
            kappa: 16.0,
        };
        let mut hopf_changes = 0;
        for cl in parameter_sets()
            .into_iter()
            .chain([kappa_50_drive(), sixteen])
        {
            let hopf = hopf_points(&cl, 4.0, 4000).unwrap();
            let folds = super::super::branch::fold_currents(cl.kappa);
            let n = 20_000;
            let count = |r: f64| {
                eigenvalues(&cl.jacobian(r))
                    .unwrap()
                    .iter()
                    .filter(|z| z.re > 0.0)
                    .count() as i32
            };
            let mut prev = (4.0 / n as f64, count(4.0 / n as f64));
            for i in 2..=n {
                let r = 4.0 * i as f64 / n as f64;
                let c = count(r);
                if c != prev.1 {
                    let at_fold = folds
                        .is_some_and(|(r1, r2)| [r1, r2].iter().any(|&rf| rf > prev.0 && rf <= r));
                    let at_hopf: Vec<_> =
                        hopf.iter().filter(|h| h.r > prev.0 && h.r <= r).collect();
                    let want = if at_fold { 1 } else { 0 } + 2 * at_hopf.len() as i32;
                    assert!(
                        (c - prev.1).abs() <= want && (c - prev.1).abs() % 2 == want % 2,
                        "κ={} r in ({}, {r}]: {} → {c}, folds {folds:?}, hopf {hopf:?}",
                        cl.kappa,
                        prev.0,
                        prev.1
                    );
                    hopf_changes += at_hopf.len();
                }
                prev = (r, c);
            }
            for h in &hopf {
                assert_crossing(&cl, h);
            }
        }
        assert!(hopf_changes > 0);
        let h = hopf_points(&sixteen, 3.0, 4000).unwrap();
        assert!(
            h.iter()
                .any(|h| h.branch == Branch::Upper && h.changes_stability),
            "{h:?}"
        );
    }

    /// Runs `f` on a thread and fails if it has not returned after a minute: a computation
    /// that would loop forever then fails the test instead of stalling the suite. (A guard
    /// against a hang only; normal durations are measured in benchmarks, never asserted.)
    fn must_return<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(f());
        });
        rx.recv_timeout(std::time::Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("{what} did not return: it hangs"))
    }

    #[test]
    fn eigenvalues_of_a_non_finite_matrix_are_an_error_not_a_hang() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut j = kappa_50_drive().jacobian(0.5);
            j[(2, 3)] = bad;
            let r = must_return("eigenvalues", move || eigenvalues(&j));
            assert!(matches!(r, Err(TheoryError::NonFinite { .. })), "{r:?}");
            let r = must_return("classify", move || classify(&j));
            assert!(r.is_err());
            let r = must_return("min_eigenvalue", move || {
                super::super::lyapunov::min_eigenvalue(&(j + j.transpose()))
            });
            assert_eq!(r, None);
        }
        // Finite entries near the top of the f64 range: an answer or an error, never a hang.
        let j = Matrix4::from_fn(|a, b| if (a + b) % 2 == 0 { 1e307 } else { -1e306 });
        let r = must_return("eigenvalues", move || eigenvalues(&j));
        if let Ok(ev) = r {
            assert!(ev.iter().all(|z| z.re.is_finite() && z.im.is_finite()));
        }
    }

    /// The inputs seen to hang `rig predict` and `rig plot` (u2⁰ = 1e305, kp = 1e305 or 1e304)
    /// and non-finite ones give a typed error from every entry point of the engine.
    #[test]
    fn non_finite_or_overflowing_inputs_are_errors_not_hangs() {
        let base = ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings::DEFAULT,
            w_ref: 100.0,
            kappa: 4.0,
        };
        let with = |f: &dyn Fn(&mut ClosedLoop)| {
            let mut c = base;
            f(&mut c);
            c
        };
        let cases = [
            with(&|c| c.drive.u2_0 = 1e305),
            with(&|c| c.drive.kp = 1e305),
            with(&|c| c.drive.kp = 1e304),
            with(&|c| c.drive.ki = f64::INFINITY),
            with(&|c| c.kappa = f64::NAN),
            with(&|c| c.motor.c4 = f64::INFINITY),
            with(&|c| c.w_ref = f64::NAN),
            with(&|c| c.drive.u2_0 = 1e-310),
        ];
        for cl in cases {
            let r = must_return("predict", move || super::super::predict(&cl, 1.0, 10.0));
            assert!(r.is_err(), "{cl:?}: {r:?}");
            let r = must_return("hopf_points", move || hopf_points(&cl, 3.0, 400));
            assert!(r.is_err(), "{cl:?}: {r:?}");
            // certified() and margin() answer "not certified" / no margin.
            let r = must_return("certified", move || {
                super::super::predict::certified(&cl, 0.2)
            });
            assert!(!r, "{cl:?}");
        }
        for (load, load_max) in [(f64::NAN, 10.0), (f64::INFINITY, 10.0), (1.0, f64::NAN)] {
            let r = must_return("predict", move || {
                super::super::predict(&base, load, load_max)
            });
            assert!(r.is_err(), "{load} {load_max}: {r:?}");
        }
        for r_max in [f64::NAN, f64::INFINITY, -1.0, 0.0] {
            let r = must_return("hopf_points", move || hopf_points(&base, r_max, 400));
            assert!(r.is_err(), "{r_max}: {r:?}");
        }
    }
}
