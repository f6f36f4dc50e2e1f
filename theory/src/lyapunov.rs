//! Theorem 1: the quadratic Lyapunov function (16) and the global-stability certificate.
//!
//! `V(z) = ½ zᵀ (P1 + m P2) z` in the error coordinates `z = x − xᵉ` of (12)–(15), with
//! `V̇ = −zᵀ Q(m) z` (20). The text lost P1 and P2. They are reconstructed here from the model:
//!
//! - `P2 = diag(1, 1, 0, 0)`: `½(z1² + z2²)` has derivative
//!   `−c1 z1² − c1 z2² + (c2 − g x2ᵉ) z1 z4 + g x1ᵉ z2 z4` along (12)–(13) (the bilinear terms
//!   cancel), which is exactly the m-part of (19).
//! - `P1 = Mᵀ S M` with the two combinations `φa = z1 − α z3` and `φb = z4 − kp z3` (rows of M),
//!   chosen because every nonlinear term of (12)–(15) cancels in them:
//!   `φ̇a = −c1 (1 + κ) z1 + α c3 z3 + c2 z4` and `φ̇b = ki z3`. Matching the derivative of
//!   `½ φᵀ S φ` to the non-m part of (19) — α1, α3, α4, β13, β14 as printed, no z3 z4 term —
//!   gives a unique S:
//!   `s_aa = (kp² c2 + ki α) / c2`, `s_ab = −kp α`, `s_bb = α² (1 + c3 kp / ki)`, which is positive
//!   definite, so `P1 + m P2 ≻ 0` for every m > 0.
//!
//! The (4,4) entry of Q, cut off in the text, is α4 (the coefficient of z4² in (19)). The
//! polynomial p(m) = det Q(m) / m of (22)–(24) and the minor (26) are correct as printed. One
//! more correction: Theorem 1 asks only m2 > m0, but m must also be positive (the second leading
//! minor is `(α1 + c1 m) c1 m`), so the certificate here is `m2 > max(m0, 0)`.
//!
//! Tests check V̇ = −zᵀQz along the full nonlinear closed loop at random points, det Q = m p(m),
//! Δ3 against (26), and the certificate against a direct search for an m with Q(m) ≻ 0.

use super::closed_loop::ClosedLoop;
use super::hopf::SCHUR_MAX_ITERATIONS;
use nalgebra::{Matrix4, SymmetricEigen};
use serde::Serialize;

/// The constants of Section III at one equilibrium.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct LyapunovTerms {
    /// α = κ c1 / (u2⁰ c4 c5).
    pub alpha: f64,
    /// α1 = (c1/c2)(κ + 1)(kp² c2 + ki α).
    pub alpha1: f64,
    /// α3 = (c3/c2) α² (kp² c2 + ki α).
    pub alpha3: f64,
    /// α4 = c2 kp α.
    pub alpha4: f64,
    /// β13 = −(α/2)[(c1/c2)(κ+1) ki α + (c3/c2)(kp² c2 + ki α) − kp ki].
    pub beta13: f64,
    /// β14 = ½ [ki α + kp² c2 + kp α c1 (κ + 1)].
    pub beta14: f64,
    /// A = x1ᵉ c1 κ / (2 u2⁰): half the coefficient of m z2 z4.
    pub a: f64,
    /// B = (c2 u2⁰ − x2ᵉ c1 κ) / (2 u2⁰): half the coefficient of m z1 z4.
    pub b: f64,
    /// c1, kept for Q(m).
    pub c1: f64,
}

impl LyapunovTerms {
    /// The terms for the closed loop `cl` at the equilibrium of current `r`.
    pub fn new(cl: &ClosedLoop, r: f64) -> Self {
        let m = &cl.motor;
        let d = &cl.drive;
        let k = cl.kappa;
        let alpha = k * m.c1 / (d.u2_0 * m.c4 * m.c5);
        let common = d.kp * d.kp * m.c2 + d.ki * alpha;
        let den = 1.0 + k * k * r * r;
        // g x1ᵉ and c2 − g x2ᵉ in closed form, each with its exact factor (1 − κ), so both vanish
        // exactly in the tuned case.
        let g_x1 = m.c2 * k * (1.0 - k) * r / den;
        let c2_minus_g_x2 = m.c2 * (1.0 - k) / den;
        Self {
            alpha,
            alpha1: m.c1 / m.c2 * (k + 1.0) * common,
            alpha3: m.c3 / m.c2 * alpha * alpha * common,
            alpha4: m.c2 * d.kp * alpha,
            beta13: -alpha / 2.0
                * (m.c1 / m.c2 * (k + 1.0) * d.ki * alpha + m.c3 / m.c2 * common - d.kp * d.ki),
            beta14: 0.5 * (d.ki * alpha + d.kp * d.kp * m.c2 + d.kp * alpha * m.c1 * (k + 1.0)),
            a: g_x1 / 2.0,
            b: c2_minus_g_x2 / 2.0,
            c1: m.c1,
        }
    }

    /// Q(m) of (20), with the missing (4,4) entry α4.
    pub fn q(&self, m: f64) -> Matrix4<f64> {
        let q14 = -self.beta14 - self.b * m;
        let q24 = -self.a * m;
        Matrix4::new(
            self.alpha1 + self.c1 * m,
            0.0,
            self.beta13,
            q14,
            0.0,
            self.c1 * m,
            0.0,
            q24,
            self.beta13,
            0.0,
            self.alpha3,
            0.0,
            q14,
            q24,
            0.0,
            self.alpha4,
        )
    }

    /// Coefficients `(p2, p1, p0)` of p(m) = p2 m² + p1 m + p0, (22)–(24).
    pub fn p(&self) -> (f64, f64, f64) {
        let (a2, b) = (self.a * self.a, self.b);
        let c1 = self.c1;
        let p2 = -c1 * self.alpha3 * (a2 + b * b);
        let p1 = -self.alpha1 * self.alpha3 * a2 - 2.0 * c1 * self.alpha3 * self.beta14 * b
            + self.beta13 * self.beta13 * a2
            + c1 * c1 * self.alpha3 * self.alpha4;
        let p0 = c1
            * (self.alpha1 * self.alpha3 * self.alpha4
                - self.alpha3 * self.beta14 * self.beta14
                - self.beta13 * self.beta13 * self.alpha4);
        (p2, p1, p0)
    }

    /// The third leading minor (26): `m c1 [(α1 + m c1) α3 − β13²]`.
    pub fn delta3(&self, m: f64) -> f64 {
        m * self.c1 * ((self.alpha1 + m * self.c1) * self.alpha3 - self.beta13 * self.beta13)
    }

    /// m0 of (25): Δ3(m) > 0 for m > max(m0, 0).
    pub fn m0(&self) -> f64 {
        (self.beta13 * self.beta13 - self.alpha1 * self.alpha3) / (self.c1 * self.alpha3)
    }

    /// The set of m > 0 on which Q(m) ≻ 0, from Theorem 1: all four leading minors positive.
    pub fn certificate(&self) -> Certificate {
        let (p2, p1, p0) = self.p();
        let lower = self.m0().max(0.0);
        // p2 ≤ 0 always; p2 = 0 exactly in the tuned case, where p is affine.
        let (m1, m2) = if p2 < 0.0 {
            let disc = p1 * p1 - 4.0 * p2 * p0;
            if disc <= 0.0 {
                (f64::NAN, f64::NAN)
            } else {
                let s = disc.sqrt();
                ((-p1 + s) / (2.0 * p2), (-p1 - s) / (2.0 * p2))
            }
        } else if p1 > 0.0 {
            (-p0 / p1, f64::INFINITY)
        } else if p1 < 0.0 {
            (f64::NEG_INFINITY, -p0 / p1)
        } else if p0 > 0.0 {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            (f64::NAN, f64::NAN)
        };
        let from = lower.max(m1);
        // Terms that are not finite (an input that overflows) prove nothing: not certified.
        let computable = [p2, p1, p0, self.m0()].iter().all(|v| v.is_finite());
        let holds = computable && (m2.is_finite() && m2 > from || m2 == f64::INFINITY);
        let interval = holds.then_some((from, m2));
        let witness = interval.map(|(lo, hi)| {
            if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                2.0 * lo + 1.0
            }
        });
        Certificate {
            m0: self.m0(),
            p: [p2, p1, p0],
            m_roots: [m1, m2],
            holds,
            m_interval: interval,
            m_witness: witness,
            min_eig_q: witness.and_then(|m| min_eigenvalue(&self.q(m))),
            computable,
        }
    }
}

/// P1 (reconstructed, see the module doc) for the closed loop `cl`.
pub fn p1(cl: &ClosedLoop) -> Matrix4<f64> {
    let m = &cl.motor;
    let d = &cl.drive;
    let alpha = cl.kappa * m.c1 / (d.u2_0 * m.c4 * m.c5);
    let s_aa = (d.kp * d.kp * m.c2 + d.ki * alpha) / m.c2;
    let s_ab = -d.kp * alpha;
    let s_bb = alpha * alpha * (1.0 + m.c3 * d.kp / d.ki);
    // Rows of M: φa = z1 − α z3, φb = z4 − kp z3.
    let ma = [1.0, 0.0, -alpha, 0.0];
    let mb = [0.0, 0.0, -d.kp, 1.0];
    Matrix4::from_fn(|i, j| {
        s_aa * ma[i] * ma[j] + s_ab * (ma[i] * mb[j] + mb[i] * ma[j]) + s_bb * mb[i] * mb[j]
    })
}

/// P2 = diag(1, 1, 0, 0).
pub fn p2() -> Matrix4<f64> {
    Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, 1.0, 0.0, 0.0))
}

/// Smallest eigenvalue of a symmetric matrix; `None` if an entry is not finite or the
/// iteration (bounded by [`SCHUR_MAX_ITERATIONS`]) does not converge (nalgebra's
/// `SymmetricEigen::new` iterates without bound and never ends on a NaN entry).
pub fn min_eigenvalue(q: &Matrix4<f64>) -> Option<f64> {
    if q.iter().any(|v| !v.is_finite()) {
        return None;
    }
    SymmetricEigen::try_new(*q, f64::EPSILON, SCHUR_MAX_ITERATIONS)
        .map(|e| e.eigenvalues.min())
        .filter(|v| v.is_finite())
}

/// Outcome of Theorem 1 at one equilibrium.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Certificate {
    /// m0 of (25).
    pub m0: f64,
    /// `[p2, p1, p0]` of (22)–(24).
    pub p: [f64; 3],
    /// Roots `[m1, m2]` of p(m) (NaN when not real; ±∞ when p is affine).
    pub m_roots: [f64; 2],
    /// Whether some m > 0 makes Q(m) positive definite: global asymptotic stability.
    pub holds: bool,
    /// The open interval of such m.
    pub m_interval: Option<(f64, f64)>,
    /// One m in it.
    pub m_witness: Option<f64>,
    /// Smallest eigenvalue of Q at the witness (> 0 when the certificate holds); `None` without
    /// a witness or where it is not computable.
    pub min_eig_q: Option<f64>,
    /// Whether the terms of p(m) and m0 are finite; where they are not, the certificate does
    /// not hold.
    pub computable: bool,
}

#[cfg(test)]
mod tests {
    use super::super::branch::{equilibrium_currents, f};
    use super::super::closed_loop::tests::parameter_sets;
    use super::*;
    use ifoc_controller::DriveSettings;
    use ifoc_plant::MotorParams;
    use nalgebra::Vector4;

    /// A small deterministic generator for test points (xorshift).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    /// The reconstruction: V̇ computed along the nonlinear closed loop (8)–(11) equals −zᵀQz.
    #[test]
    fn lyapunov_derivative_along_the_nonlinear_loop_is_minus_zqz() {
        let mut rng = Rng(0x9E3779B97F4A7C15);
        for cl in parameter_sets() {
            let p = p1(&cl);
            for r in [0.05, 0.4, 1.2] {
                let xe = cl.equilibrium(r);
                let t_m = cl.load_for_r_star(f(cl.kappa, r));
                let terms = LyapunovTerms::new(&cl, r);
                for m in [0.0, 0.3, 7.0] {
                    let pm = p + p2() * m;
                    let q = terms.q(m);
                    for _ in 0..20 {
                        let z = Vector4::new(
                            rng.next(),
                            rng.next(),
                            30.0 * rng.next(),
                            5.0 * rng.next(),
                        );
                        let zdot = cl.rhs(&(xe + z), t_m);
                        let vdot = (z.transpose() * pm * zdot)[0];
                        let want = -(z.transpose() * q * z)[0];
                        assert!(
                            (vdot - want).abs() < 1e-9 * (1.0 + want.abs()),
                            "κ={} r={r} m={m}: {vdot} vs {want}",
                            cl.kappa
                        );
                    }
                }
                // V is positive definite for m > 0 and only semi-definite at m = 0.
                assert!(min_eigenvalue(&(p + p2() * 0.1)).unwrap() > 0.0);
                assert!(min_eigenvalue(&p).unwrap().abs() < 1e-9 * p.abs().max());
            }
        }
    }

    #[test]
    fn det_q_is_m_times_p_and_delta3_is_26() {
        for cl in parameter_sets() {
            for r in [0.05, 0.4, 1.2] {
                let t = LyapunovTerms::new(&cl, r);
                let (p2, p1, p0) = t.p();
                for m in [0.01, 0.5, 3.0, 40.0] {
                    let q = t.q(m);
                    let det = q.determinant();
                    let mp = m * (p2 * m * m + p1 * m + p0);
                    assert!(
                        (det - mp).abs() < 1e-9 * det.abs().max(mp.abs()).max(1e-300),
                        "{det} vs {mp}"
                    );
                    let d3 = q.fixed_view::<3, 3>(0, 0).determinant();
                    assert!((d3 - t.delta3(m)).abs() < 1e-9 * d3.abs().max(1e-300));
                }
                assert!(p2 <= 0.0, "p2 is never positive");
            }
        }
    }

    /// Direct search: is there an m > 0 with Q(m) ≻ 0? Log-spaced scan plus refinement.
    fn exists_pd_m(t: &LyapunovTerms) -> bool {
        (0..4000).any(|i| {
            let m = 10f64.powf(-6.0 + 14.0 * i as f64 / 4000.0);
            min_eigenvalue(&t.q(m)).unwrap() > 0.0
        })
    }

    #[test]
    fn certificate_agrees_with_direct_search_for_a_positive_definite_q() {
        let mut checked = [0usize; 2];
        for cl0 in parameter_sets() {
            for kappa in [0.2, 0.5, 0.8, 0.95, 1.0, 1.05, 1.3, 2.0, 3.0, 5.0] {
                let cl = ClosedLoop { kappa, ..cl0 };
                for r in [0.02, 0.2, 0.6] {
                    let t = LyapunovTerms::new(&cl, r);
                    let c = t.certificate();
                    let direct = exists_pd_m(&t);
                    // The scan is finite; the closed form can find intervals narrower than it.
                    if c.holds {
                        let m = c.m_witness.unwrap();
                        assert!(
                            m > 0.0 && min_eigenvalue(&t.q(m)).unwrap() > 0.0,
                            "witness fails"
                        );
                    } else {
                        assert!(
                            !direct,
                            "direct search finds a PD Q(m) the test missed: κ={kappa} r={r}"
                        );
                    }
                    checked[c.holds as usize] += 1;
                }
            }
        }
        assert!(
            checked[0] > 10 && checked[1] > 10,
            "both outcomes exercised: {checked:?}"
        );
    }

    /// Corollary 1: the tuned system is globally stable, at every load.
    #[test]
    fn tuned_system_is_certified_globally_stable() {
        for cl in parameter_sets() {
            let cl = ClosedLoop { kappa: 1.0, ..cl };
            for r in [0.0, 0.1, 0.5, 2.0, 10.0] {
                let c = LyapunovTerms::new(&cl, r).certificate();
                assert!(c.holds, "r={r}: {c:?}");
            }
        }
    }

    /// Global stability excludes a second equilibrium: wherever (38) has three roots, the
    /// certificate must fail at each of them.
    #[test]
    fn certificate_never_holds_where_equilibria_are_multiple() {
        let cl0 = ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings::DEFAULT,
            w_ref: 100.0,
            kappa: 1.0,
        };
        let mut seen = 0;
        for kappa in [3.2, 4.0, 6.0, 12.0] {
            let cl = ClosedLoop { kappa, ..cl0 };
            let (lo, hi) = super::super::branch::fold_loads(kappa).unwrap();
            for i in 1..20 {
                let r_star = lo + (hi - lo) * i as f64 / 20.0;
                let roots = equilibrium_currents(kappa, r_star);
                assert_eq!(roots.as_slice().len(), 3);
                for &r in roots.as_slice() {
                    assert!(!LyapunovTerms::new(&cl, r).certificate().holds);
                    seen += 1;
                }
            }
        }
        assert!(seen > 0);
    }
}
