//! The equilibrium branch: the map r ↦ r* = f(r) of (43), the real roots of the cubic (38), and
//! the saddle-node folds (48) where the branch turns.
//!
//! For a given κ, every equilibrium of (8)–(11) is fixed by one value of `r = x4/u2⁰`, and the
//! load it sits at is `r* = f(r) = κ r (r² + 1) / (κ² r² + 1)`. So the branch in the (r*, r) plane
//! is the graph of f read sideways. f′ has the sign of `κ² r⁴ + (3 − κ²) r² + 1` (45); for κ > 3
//! that quartic has the two positive roots `r1 < r2` of (48), f has a local maximum at r1 and a
//! local minimum at r2, and the loads between `f(r2)` and `f(r1)` have three equilibria.
//!
//! Corrections to the printed text, each checked by a test in this module:
//! - (42) prints the upper fold load with the prefactor `√((κ−1)(κ+3)) + √((κ+1)(κ−3))`; the
//!   value f(r1) at the local maximum r1 of (48) has `√((κ−1)(κ+3)) − √((κ+1)(κ−3))`. The printed
//!   value is not f(r1), it is not a turning point of the model (numerical fold search), and it does
//!   not tend to 0.5 for large κ as the text says it should.
//! - (41), the lower fold load f(r2), is correct as printed.

use super::closed_loop::fold_polynomial;
use super::error::{finite, TheoryError};
use serde::Serialize;

/// The load map (43): `r* = f(r) = κ r (r² + 1) / (κ² r² + 1)`.
#[inline]
pub fn f(kappa: f64, r: f64) -> f64 {
    kappa * r * (r * r + 1.0) / (kappa * kappa * r * r + 1.0)
}

/// The derivative (45): `f′(r) = κ (κ² r⁴ + (3 − κ²) r² + 1) / (κ² r² + 1)²`.
#[inline]
pub fn f_prime(kappa: f64, r: f64) -> f64 {
    let d = kappa * kappa * r * r + 1.0;
    kappa * fold_polynomial(kappa, r) / (d * d)
}

/// The positive roots `r1 < r2` of (47), from (48):
/// `r = [√((κ−1)(κ+3)) ∓ √((κ+1)(κ−3))] / (2κ)`. `None` for κ ≤ 3 (no fold), and for a κ
/// that is not finite or so large that the roots are not (nothing to compute;
/// [`ClosedLoop::validate`](super::ClosedLoop::validate) refuses such a κ with a typed error).
pub fn fold_currents(kappa: f64) -> Option<(f64, f64)> {
    if !(kappa > 3.0 && kappa.is_finite()) {
        return None;
    }
    let a = ((kappa - 1.0) * (kappa + 3.0)).sqrt();
    let b = ((kappa + 1.0) * (kappa - 3.0)).sqrt();
    let (r1, r2) = ((a - b) / (2.0 * kappa), (a + b) / (2.0 * kappa));
    (r1.is_finite() && r2.is_finite()).then_some((r1, r2))
}

/// The fold loads `(r*_down, r*_up) = (f(r2), f(r1))`: on a rising load the operating point
/// jumps up at `r*_up`, on a falling one it drops back at `r*_down`. `None` for κ ≤ 3.
pub fn fold_loads(kappa: f64) -> Option<(f64, f64)> {
    fold_currents(kappa).map(|(r1, r2)| (f(kappa, r2), f(kappa, r1)))
}

/// The right-hand side of (41) exactly as printed (it equals f(r2)).
pub fn printed_41(kappa: f64) -> f64 {
    let a = ((kappa - 1.0) * (kappa + 3.0)).sqrt();
    let b = ((kappa + 1.0) * (kappa - 3.0)).sqrt();
    let d = (a * a * b * b).sqrt();
    (a + b) * (3.0 * (kappa * kappa - 1.0) + d) / (2.0 * kappa * kappa * (kappa * kappa - 1.0 + d))
}

/// The right-hand side of (42) exactly as printed (it should equal f(r1) and does not).
pub fn printed_42(kappa: f64) -> f64 {
    let a = ((kappa - 1.0) * (kappa + 3.0)).sqrt();
    let b = ((kappa + 1.0) * (kappa - 3.0)).sqrt();
    let d = (a * a * b * b).sqrt();
    (a + b) * (3.0 * (1.0 - kappa * kappa) + d) / (2.0 * kappa * kappa * (1.0 - kappa * kappa + d))
}

/// (42) corrected: the printed form with the prefactor `a − b` in place of `a + b`.
pub fn corrected_42(kappa: f64) -> f64 {
    let a = ((kappa - 1.0) * (kappa + 3.0)).sqrt();
    let b = ((kappa + 1.0) * (kappa - 3.0)).sqrt();
    let d = (a * a * b * b).sqrt();
    (a - b) * (3.0 * (1.0 - kappa * kappa) + d) / (2.0 * kappa * kappa * (1.0 - kappa * kappa + d))
}

/// Which piece of the equilibrium branch an equilibrium lies on, by its current r.
///
/// For κ > 3, f increases on (0, r1], decreases on [r1, r2] and increases on [r2, ∞) (the fold
/// currents (48)). In the branch diagram (r* across, r up) that is three pieces: the **lower**
/// branch r < r1 (small current, where the drive starts and which ends at the upper fold — the
/// jump up on a rising load), the **middle** branch r1 < r < r2 (where f decreases: det J < 0, a
/// saddle, always unstable) and the **upper** branch r > r2 (large current, which ends at the
/// lower fold — the drop back on a falling load). A current exactly at a fold belongs to the
/// branch below it. For κ ≤ 3, f is monotonic and the branch is a **single** piece. The branch is
/// odd in r, so a negative current is classified by |r|.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum Branch {
    /// κ > 3, |r| ≤ r1: below the upper fold.
    Lower,
    /// κ > 3, r1 < |r| ≤ r2: between the folds, det J ≤ 0.
    Middle,
    /// κ > 3, |r| > r2: above the lower fold.
    Upper,
    /// κ ≤ 3: f is monotonic, there is one piece.
    Single,
}

impl Branch {
    /// The piece of the branch of degree of tuning `kappa` on which current `r` lies.
    pub fn of(kappa: f64, r: f64) -> Branch {
        let r = r.abs();
        match fold_currents(kappa) {
            None => Branch::Single,
            Some((r1, _)) if r <= r1 => Branch::Lower,
            Some((_, r2)) if r <= r2 => Branch::Middle,
            Some(_) => Branch::Upper,
        }
    }

    /// The name used in tables and JSON: `lower`, `middle`, `upper` or `single`.
    pub fn name(self) -> &'static str {
        match self {
            Branch::Lower => "lower",
            Branch::Middle => "middle",
            Branch::Upper => "upper",
            Branch::Single => "single",
        }
    }
}

/// Up to three real roots of the cubic (38), `κ r³ − r* κ² r² + κ r − r* = 0`, ascending.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Roots {
    len: usize,
    r: [f64; 3],
}

impl Roots {
    /// The roots as a slice, ascending.
    pub fn as_slice(&self) -> &[f64] {
        &self.r[..self.len]
    }

    fn push(&mut self, r: f64) {
        self.r[self.len] = r;
        self.len += 1;
    }
}

/// Solves `f(r) = target` for r in `[lo, hi]` where f is monotonic with `f(lo) ≤ target ≤ f(hi)`
/// (increasing) or the reverse (decreasing), by bisection to machine precision.
fn bisect(kappa: f64, target: f64, mut lo: f64, mut hi: f64) -> f64 {
    let increasing = f(kappa, hi) >= f(kappa, lo);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        let above = f(kappa, mid) > target;
        if above == increasing {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// All real roots of (38) for a finite degree of tuning `kappa` > 0 and a finite normalised
/// load `r_star`; [`TheoryError`] for any other input, or if no bracket of the roots is
/// representable in f64.
///
/// f is odd and positive for r > 0, so the roots have the sign of r*; f is monotonic between the
/// fold currents (48), so each monotonic piece holds at most one root, found by bisection (at
/// most 200 halvings). This never misses or duplicates a root, even at a fold where two roots
/// merge.
pub fn try_equilibrium_currents(kappa: f64, r_star: f64) -> Result<Roots, TheoryError> {
    finite("κ", kappa)?;
    finite("the normalised load r*", r_star)?;
    if kappa <= 0.0 {
        return Err(TheoryError::OutOfDomain {
            what: "κ",
            value: kappa,
            domain: "κ > 0",
        });
    }
    let mut out = Roots {
        len: 0,
        r: [0.0; 3],
    };
    if r_star == 0.0 {
        out.push(0.0);
        return Ok(out);
    }
    let sign = r_star.signum();
    let t = r_star.abs();
    // f(r) ≥ r/κ·(r²+1)/(r²+1/κ²) ≥ r/κ for κ ≥ 1, and ≥ κ r for κ < 1: an upper bracket. The
    // doubling is bounded by the f64 range (2100 doublings reach infinity from any positive
    // start), and a bracket that does not stay finite is an error.
    let mut hi = t * kappa.max(1.0 / kappa) + 1.0;
    let mut doublings = 0;
    // Doubles until f(hi) ≥ t; a NaN f(hi) compares as neither, so it doubles on too.
    use std::cmp::Ordering::{Equal, Greater};
    while !matches!(f(kappa, hi).partial_cmp(&t), Some(Greater | Equal)) {
        hi *= 2.0;
        doublings += 1;
        if !hi.is_finite() || doublings > 2100 {
            return Err(TheoryError::NonFinite {
                what: "the upper bracket of the roots of (38)",
                value: hi,
            });
        }
    }
    let mut pieces = [(0.0, hi); 3];
    let mut n_pieces = 1;
    if let Some((r1, r2)) = fold_currents(kappa) {
        let hi = hi.max(r2 * 2.0);
        pieces = [(0.0, r1), (r1, r2), (r2, hi)];
        n_pieces = 3;
    }
    for &(lo, hi) in &pieces[..n_pieces] {
        let (flo, fhi) = (f(kappa, lo), f(kappa, hi));
        if (flo.min(fhi)..=flo.max(fhi)).contains(&t) {
            let r = bisect(kappa, t, lo, hi);
            // A root exactly at a fold belongs to two pieces: keep it once.
            if out
                .as_slice()
                .last()
                .is_none_or(|&p| (r - p).abs() > 1e-12 * r.max(1.0))
            {
                out.push(r);
            }
        }
    }
    for v in &mut out.r[..out.len] {
        *v *= sign;
    }
    if sign < 0.0 {
        out.r[..out.len].reverse();
    }
    for &r in out.as_slice() {
        finite("a root of (38)", r)?;
    }
    Ok(out)
}

/// [`try_equilibrium_currents`] for callers that have validated their input: no roots where
/// that returns an error (a κ or r* that is not finite, κ ≤ 0), so it never hangs or returns a
/// NaN root.
pub fn equilibrium_currents(kappa: f64, r_star: f64) -> Roots {
    try_equilibrium_currents(kappa, r_star).unwrap_or(Roots {
        len: 0,
        r: [0.0; 3],
    })
}

#[cfg(test)]
mod tests {
    use super::super::closed_loop::tests::parameter_sets;
    use super::super::closed_loop::ClosedLoop;
    use super::*;
    use nalgebra::{Matrix5, Vector4, Vector5};

    fn cubic(kappa: f64, r_star: f64, r: f64) -> f64 {
        kappa * r.powi(3) - r_star * kappa * kappa * r * r + kappa * r - r_star
    }

    #[test]
    fn roots_solve_the_cubic_38_and_match_companion_eigenvalues() {
        for kappa in [0.3, 1.0, 2.0, 3.0, 4.0, 6.0, 20.0] {
            for r_star in [-0.7, 0.01, 0.2, 0.45, 0.5, 0.52, 0.577, 1.3, 9.0] {
                let roots = equilibrium_currents(kappa, r_star);
                for &r in roots.as_slice() {
                    let scale =
                        kappa * (r.abs().powi(3) + 1.0) + r_star.abs() * kappa * kappa * r * r;
                    assert!(
                        cubic(kappa, r_star, r).abs() < 1e-12 * scale,
                        "κ={kappa} r*={r_star} r={r}"
                    );
                }
                // Independent count: real eigenvalues of the companion matrix of (38).
                let (b, c, d) = (-r_star * kappa, 1.0, -r_star / kappa);
                let comp = nalgebra::Matrix3::new(0.0, 0.0, -d, 1.0, 0.0, -c, 0.0, 1.0, -b);
                let ev = comp.complex_eigenvalues();
                let mut real: Vec<f64> = ev
                    .iter()
                    .filter(|z| z.im.abs() < 1e-7)
                    .map(|z| z.re)
                    .collect();
                real.sort_by(|a, b| a.partial_cmp(b).unwrap());
                assert_eq!(
                    real.len(),
                    roots.as_slice().len(),
                    "κ={kappa} r*={r_star}: {ev:?} vs {roots:?}"
                );
                for (a, b) in real.iter().zip(roots.as_slice()) {
                    assert!((a - b).abs() < 1e-6, "κ={kappa} r*={r_star}: {a} vs {b}");
                }
            }
        }
    }

    /// The paper: a unique equilibrium for κ < 3 at any load.
    #[test]
    fn unique_equilibrium_below_kappa_3_at_any_load() {
        for i in 1..300 {
            let kappa = i as f64 * 0.01;
            for j in 0..200 {
                let r_star = 0.005 * j as f64 + 1e-4;
                assert_eq!(
                    equilibrium_currents(kappa, r_star).as_slice().len(),
                    1,
                    "κ={kappa} r*={r_star}"
                );
            }
        }
    }

    #[test]
    fn three_equilibria_strictly_between_the_folds() {
        for kappa in [3.2, 4.0, 8.0, 50.0] {
            let (lo, hi) = fold_loads(kappa).unwrap();
            assert!(lo < hi);
            let mid = 0.5 * (lo + hi);
            assert_eq!(equilibrium_currents(kappa, mid).as_slice().len(), 3);
            assert_eq!(equilibrium_currents(kappa, lo * 0.999).as_slice().len(), 1);
            assert_eq!(equilibrium_currents(kappa, hi * 1.001).as_slice().len(), 1);
        }
    }

    /// (48): the roots make the quartic (47) vanish and are where f′ changes sign, checked by a
    /// finite-difference derivative of f (not by (45)).
    #[test]
    fn fold_currents_48_are_where_f_turns() {
        for kappa in [3.05, 3.5, 4.0, 7.0, 30.0] {
            let (r1, r2) = fold_currents(kappa).unwrap();
            assert!(0.0 < r1 && r1 < r2);
            assert!(fold_polynomial(kappa, r1).abs() < 1e-10);
            assert!(fold_polynomial(kappa, r2).abs() < 1e-10);
            let d = |r: f64| (f(kappa, r + 1e-7) - f(kappa, r - 1e-7)) / 2e-7;
            let e = 1e-3 * r1;
            assert!(d(r1 - e) > 0.0 && d(r1 + e) < 0.0, "r1 is a local maximum");
            assert!(d(r2 - e) < 0.0 && d(r2 + e) > 0.0, "r2 is a local minimum");
            // (45) itself against the finite difference.
            for r in [0.1, r1, 0.5 * (r1 + r2), 2.0] {
                assert!((d(r) - f_prime(kappa, r)).abs() < 1e-6 * (1.0 + d(r).abs()));
            }
        }
        assert!(fold_currents(3.0).is_none() && fold_currents(2.0).is_none());
    }

    /// The paper: the curves meet at κ = 3, r* = √3/3; for large κ the upper curve tends to 0.5
    /// and the lower to 0.
    #[test]
    fn fold_curves_meet_at_kappa_3_and_tend_to_half_and_zero() {
        let (lo, hi) = fold_loads(3.0 + 1e-12).unwrap();
        let target = 3f64.sqrt() / 3.0;
        assert!(
            (lo - target).abs() < 1e-5 && (hi - target).abs() < 1e-5,
            "{lo} {hi}"
        );
        let (lo, hi) = fold_loads(1e4).unwrap();
        assert!((hi - 0.5).abs() < 1e-3, "upper → 0.5: {hi}");
        assert!(lo < 1e-3, "lower → 0: {lo}");
        // And monotone in between.
        let mut prev = fold_loads(3.01).unwrap();
        for i in 1..200 {
            let k = 3.01 + 0.25 * i as f64;
            let cur = fold_loads(k).unwrap();
            assert!(cur.0 < prev.0 && cur.1 < prev.1 + 1e-12, "κ={k}");
            prev = cur;
        }
    }

    /// (41) as printed is f(r2); (42) as printed is not f(r1), and the corrected form is.
    #[test]
    fn printed_41_is_right_and_printed_42_is_wrong() {
        for kappa in [3.3, 4.0, 6.0, 25.0] {
            let (lo, hi) = fold_loads(kappa).unwrap();
            assert!((printed_41(kappa) - lo).abs() < 1e-12 * lo.max(1.0));
            assert!((corrected_42(kappa) - hi).abs() < 1e-12);
            assert!(
                (printed_42(kappa) - hi).abs() > 0.05,
                "printed (42) = {}",
                printed_42(kappa)
            );
        }
        // The printed (42) does not tend to 0.5 as the text says the upper curve does.
        assert!((printed_42(1e4) - 0.5).abs() > 0.4, "{}", printed_42(1e4));
    }

    /// Finds a turning point of the model's own equilibrium set, with no use of (38)–(48):
    /// Newton on the five unknowns (x, T_m) for { rhs(x, T_m) = 0, det ∂rhs/∂x = 0 }, all
    /// derivatives by finite differences of the raw right-hand side (8)–(11).
    fn numerical_fold(cl: &ClosedLoop, x0: Vector4<f64>, t0: f64) -> (Vector4<f64>, f64) {
        let residual = |v: &Vector5<f64>| {
            let x = Vector4::new(v[0], v[1], v[2], v[3]);
            let r = cl.rhs(&x, v[4]);
            let scale = cl.jacobian(1.0).abs().max().powi(3);
            Vector5::new(
                r[0],
                r[1],
                r[2],
                r[3],
                cl.jacobian_fd(&x, v[4]).determinant() / scale,
            )
        };
        let mut v = Vector5::new(x0[0], x0[1], x0[2], x0[3], t0);
        for _ in 0..60 {
            let f0 = residual(&v);
            let mut j = Matrix5::zeros();
            for k in 0..5 {
                let h = 1e-6 * v[k].abs().max(1e-2);
                let mut vp = v;
                let mut vm = v;
                vp[k] += h;
                vm[k] -= h;
                j.set_column(k, &((residual(&vp) - residual(&vm)) / (2.0 * h)));
            }
            let step = j.lu().solve(&(-f0)).expect("fold Newton: singular");
            v += step;
            if step.norm() < 1e-11 * (1.0 + v.norm()) {
                break;
            }
        }
        (Vector4::new(v[0], v[1], v[2], v[3]), v[4])
    }

    #[test]
    fn numerical_turning_points_of_the_model_match_48_and_43() {
        for cl in parameter_sets().into_iter().filter(|c| c.kappa > 3.0) {
            let (r1, r2) = fold_currents(cl.kappa).unwrap();
            let (lo, hi) = fold_loads(cl.kappa).unwrap();
            for (r_fold, r_star_fold) in [(r1, hi), (r2, lo)] {
                // Start 10 % off in both current and load.
                let x0 = cl.equilibrium(r_fold * 1.1);
                let t0 = cl.load_for_r_star(r_star_fold) * 1.1 + 0.05;
                let (x, t_m) = numerical_fold(&cl, x0, t0);
                let want = cl.load_for_r_star(r_star_fold);
                assert!(
                    (t_m - want).abs() < 1e-7 * want.abs().max(1.0),
                    "κ={} fold T_m {t_m} vs {want}",
                    cl.kappa
                );
                assert!((x[3] / cl.drive.u2_0 - r_fold).abs() < 1e-6, "fold current");
                // The printed (42) is not a turning point: its load is off by far more.
                if r_star_fold == hi {
                    let printed = cl.load_for_r_star(printed_42(cl.kappa));
                    assert!((printed - t_m).abs() > 0.05 * t_m.abs());
                }
            }
        }
    }
}
