//! The closed loop (8)–(11): the motor (1)–(3) under the IFOC law (4)–(6), with
//! `x3 = w_ref − w` (rad/s) and `x4 = u3` (A).
//!
//! ```text
//! ẋ1 = −c1 x1 + c2 x4 − (κ c1 / u2⁰) x2 x4                                   (8)
//! ẋ2 = −c1 x2 + c2 u2⁰ + (κ c1 / u2⁰) x1 x4                                  (9)
//! ẋ3 = −c3 x3 − c4 [c5 (x2 x4 − u2⁰ x1) − T_m − (c3/c4) w_ref]               (10)
//! ẋ4 = (ki − kp c3) x3 − kp c4 [c5 (x2 x4 − u2⁰ x1) − T_m − (c3/c4) w_ref]   (11)
//! ```
//!
//! The printed text defines `x4 ≜ w2`; from (6) it is `x4 = u3`, the q-axis current, which is
//! what (8)–(11) follow from (checked by `rhs_matches_plant_and_controller` below).
//!
//! Equilibria are parameterised by the dimensionless current `r = x4 / u2⁰` (the paper's (39)).
//! Correction: (32) prints the right-hand side of the flux equations as `[r/(c2 u2⁰), c2 u2⁰]`;
//! from (28)–(29) it is `[c2 u2⁰ r, c2 u2⁰]`. With that, (33)–(34) follow as printed (checked by
//! `closed_form_equilibrium_zeroes_the_rhs`).
//!
//! This module holds the closed forms in r — equilibrium (33)–(35), Jacobian (49), determinant
//! (50) — and the raw right-hand side they are checked against.

use super::error::{finite, TheoryError};
use ifoc_controller::DriveSettings;
use ifoc_plant::MotorParams;
use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

/// A motor, a drive setting, a speed reference and a degree of tuning κ: everything that fixes
/// the closed loop (8)–(11) except the load.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ClosedLoop {
    /// The motor's true parameters.
    pub motor: MotorParams,
    /// Flux current and PI gains (the current limit is ignored: the theory is unbounded).
    pub drive: DriveSettings,
    /// Constant speed reference `w_ref` (rad/s).
    pub w_ref: f64,
    /// Degree of tuning κ = ĉ1 / c1 of (7), > 0.
    pub kappa: f64,
}

impl ClosedLoop {
    /// Checks that every parameter is finite, κ > 0 and u2⁰ ≠ 0, and that the scales derived
    /// from them (g, the torque scale, the Jacobian's largest entry) do not overflow: the
    /// condition for every computation of the theory engine on this loop to have an answer.
    pub fn validate(&self) -> Result<(), TheoryError> {
        let m = &self.motor;
        let d = &self.drive;
        for (what, v) in [
            ("c1", m.c1),
            ("c2", m.c2),
            ("c3", m.c3),
            ("c4", m.c4),
            ("c5", m.c5),
            ("u2⁰", d.u2_0),
            ("kp", d.kp),
            ("ki", d.ki),
            ("w_ref", self.w_ref),
            ("κ", self.kappa),
        ] {
            finite(what, v)?;
        }
        if self.kappa <= 0.0 {
            return Err(TheoryError::OutOfDomain {
                what: "κ",
                value: self.kappa,
                domain: "κ > 0",
            });
        }
        if d.u2_0 == 0.0 {
            return Err(TheoryError::OutOfDomain {
                what: "u2⁰",
                value: d.u2_0,
                domain: "u2⁰ ≠ 0",
            });
        }
        finite("g = κ c1 / u2⁰", self.g())?;
        finite("the torque scale c5 c2 (u2⁰)² / c1", self.torque_scale())?;
        finite(
            "the zero-torque load (c3/c4) w_ref",
            self.load_for_r_star(0.0),
        )?;
        // The Jacobian's entries are largest in kp c4 c5 u2⁰ and its products with r.
        finite(
            "the Jacobian (49) entry kp c4 c5 u2⁰",
            d.kp * m.c4 * m.c5 * d.u2_0,
        )?;
        Ok(())
    }

    /// `g = κ c1 / u2⁰`, the coefficient of the bilinear terms of (8)–(9) (1/(A·s)).
    #[inline]
    pub fn g(&self) -> f64 {
        self.kappa * self.motor.c1 / self.drive.u2_0
    }

    /// Steady-state electrical torque `T_e = T_m + (c3/c4) w_ref` (N·m) of (36).
    #[inline]
    pub fn electrical_torque_for_load(&self, t_m: f64) -> f64 {
        t_m + self.motor.c3 / self.motor.c4 * self.w_ref
    }

    /// The torque scale `c5 c2 (u2⁰)² / c1` (N·m): `T_e = r* × scale`.
    #[inline]
    pub fn torque_scale(&self) -> f64 {
        let m = &self.motor;
        m.c5 * m.c2 * self.drive.u2_0 * self.drive.u2_0 / m.c1
    }

    /// Normalised load `r* = T_e c1 / (c5 c2 (u2⁰)²)` for a load torque `t_m` (N·m).
    #[inline]
    pub fn r_star_for_load(&self, t_m: f64) -> f64 {
        self.electrical_torque_for_load(t_m) / self.torque_scale()
    }

    /// Load torque `T_m` (N·m) at which the normalised load is `r_star`.
    #[inline]
    pub fn load_for_r_star(&self, r_star: f64) -> f64 {
        r_star * self.torque_scale() - self.motor.c3 / self.motor.c4 * self.w_ref
    }

    /// The right-hand side of (8)–(11) at state `x` and load `t_m`, written from the equations
    /// as printed (no use of the equilibrium parameterisation).
    pub fn rhs(&self, x: &Vector4<f64>, t_m: f64) -> Vector4<f64> {
        let m = &self.motor;
        let d = &self.drive;
        let g = self.g();
        let bracket = m.c5 * (x[1] * x[3] - d.u2_0 * x[0]) - t_m - m.c3 / m.c4 * self.w_ref;
        Vector4::new(
            -m.c1 * x[0] + m.c2 * x[3] - g * x[1] * x[3],
            -m.c1 * x[1] + m.c2 * d.u2_0 + g * x[0] * x[3],
            -m.c3 * x[2] - m.c4 * bracket,
            (d.ki - d.kp * m.c3) * x[2] - d.kp * m.c4 * bracket,
        )
    }

    /// Central finite-difference Jacobian of [`ClosedLoop::rhs`] (a numerical reference).
    pub fn jacobian_fd(&self, x: &Vector4<f64>, t_m: f64) -> Matrix4<f64> {
        let mut j = Matrix4::zeros();
        for k in 0..4 {
            let h = 1e-6 * x[k].abs().max(1.0);
            let mut xp = *x;
            let mut xm = *x;
            xp[k] += h;
            xm[k] -= h;
            let col = (self.rhs(&xp, t_m) - self.rhs(&xm, t_m)) / (2.0 * h);
            j.set_column(k, &col);
        }
        j
    }

    /// The equilibrium (39) for a given `r`: fluxes (33)–(34), `x3 = 0` (35), `x4 = u2⁰ r`.
    pub fn equilibrium(&self, r: f64) -> Vector4<f64> {
        let m = &self.motor;
        let u = self.drive.u2_0;
        let k = self.kappa;
        let flux = m.c2 / m.c1 * u;
        let den = 1.0 + k * k * r * r;
        Vector4::new(
            flux * (1.0 - k) * r / den,
            flux * (1.0 + k * r * r) / den,
            0.0,
            u * r,
        )
    }

    /// The Jacobian (49) of (8)–(11) at the equilibrium of `r` (it is independent of T_m).
    pub fn jacobian(&self, r: f64) -> Matrix4<f64> {
        let m = &self.motor;
        let d = &self.drive;
        let k = self.kappa;
        let u = d.u2_0;
        let den = 1.0 + k * k * r * r;
        let a = m.c4 * m.c5 * u;
        let x2_term = m.c4 * m.c5 * m.c2 / m.c1 * u * (1.0 + k * r * r) / den;
        Matrix4::new(
            -m.c1,
            -m.c1 * k * r,
            0.0,
            m.c2 * (1.0 - k) / den,
            m.c1 * k * r,
            -m.c1,
            0.0,
            m.c2 * k * (1.0 - k) * r / den,
            a,
            -a * r,
            -m.c3,
            -x2_term,
            d.kp * a,
            -d.kp * a * r,
            d.ki - d.kp * m.c3,
            -d.kp * x2_term,
        )
    }

    /// The determinant (50) of the Jacobian:
    /// `c1 c2 c4 c5 u2⁰ ki κ (κ² r⁴ + (3 − κ²) r² + 1) / (1 + κ² r²)`.
    pub fn det_jacobian(&self, r: f64) -> f64 {
        let m = &self.motor;
        let k = self.kappa;
        m.c1 * m.c2 * m.c4 * m.c5 * self.drive.u2_0 * self.drive.ki * k * fold_polynomial(k, r)
            / (1.0 + k * k * r * r)
    }
}

/// The quartic of (46)–(47), whose sign is that of f′(r) and of det J:
/// `κ² r⁴ + (3 − κ²) r² + 1`.
///
/// Correction: (51) prints the middle coefficient as `(3 − κ)`. Expanding the numerator of (44)
/// gives `(3 − κ²)`, which is also the factor of the determinant (50); the tests check the sign of
/// this polynomial against a finite-difference derivative of f and a numerical det of (49).
#[inline]
pub fn fold_polynomial(kappa: f64, r: f64) -> f64 {
    let r2 = r * r;
    kappa * kappa * r2 * r2 + (3.0 - kappa * kappa) * r2 + 1.0
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use ifoc_controller::Ifoc;
    use ifoc_plant::{derivative, MotorInputs, MotorState};

    /// Parameter sets used across the theory tests: the paper's motor plus two others with
    /// different scales, several drive settings and κ values on both sides of 3.
    pub(crate) fn parameter_sets() -> Vec<ClosedLoop> {
        let motors = [
            MotorParams::PAPER_1CV,
            MotorParams {
                c1: 5.2,
                c2: 0.8,
                c3: 0.1,
                c4: 250.0,
                c5: 1.7,
            },
            MotorParams {
                c1: 31.0,
                c2: 4.4,
                c3: 1.3,
                c4: 3000.0,
                c5: 0.9,
            },
        ];
        let drives = [
            DriveSettings::DEFAULT,
            crate::examples::hopf_drive(1.0).drive,
        ];
        let mut out = Vec::new();
        for motor in motors {
            for drive in drives {
                for kappa in [0.4, 1.0, 2.5, 4.0, 7.5] {
                    out.push(ClosedLoop {
                        motor,
                        drive,
                        w_ref: 80.0,
                        kappa,
                    });
                }
            }
        }
        out
    }

    /// (8)–(11) must be the plant (1)–(3) driven by the controller law (4)–(6).
    #[test]
    fn rhs_matches_plant_and_controller() {
        for cl in parameter_sets() {
            let x = Vector4::new(0.13, 0.41, -3.0, 2.2);
            let t_m = 0.7;
            let w = cl.w_ref - x[2];
            let u = MotorInputs {
                u1: cl.kappa * cl.motor.c1 * x[3] / cl.drive.u2_0,
                u2: cl.drive.u2_0,
                u3: x[3],
            };
            let d = derivative(
                &cl.motor,
                &MotorState {
                    x1: x[0],
                    x2: x[1],
                    w,
                },
                &u,
                t_m,
            );
            // x3 = w_ref − w, x4 = u3 = kp x3 + ki ∫x3, so ẋ4 = kp ẋ3 + ki x3.
            let x3_dot = -d.w;
            let x4_dot = cl.drive.kp * x3_dot + cl.drive.ki * x[2];
            let rhs = cl.rhs(&x, t_m);
            let want = Vector4::new(d.x1, d.x2, x3_dot, x4_dot);
            assert!((rhs - want).norm() < 1e-9 * want.norm(), "{rhs} vs {want}");
            // And the controller crate computes the same slip frequency.
            let mut c = Ifoc::new(cl.drive, cl.kappa * cl.motor.c1, 1e-3);
            c.set_integral((x[3] - cl.drive.kp * x[2]) / cl.drive.ki);
            let cmd = c.step(w, cl.w_ref);
            assert!((cmd.u3 - x[3]).abs() < 1e-12);
            assert!((cmd.u1 - u.u1).abs() < 1e-12);
        }
    }

    #[test]
    fn closed_form_equilibrium_zeroes_the_rhs() {
        for cl in parameter_sets() {
            for r in [0.05, 0.3, 0.9, 2.0] {
                let x = cl.equilibrium(r);
                let r_star = crate::f(cl.kappa, r);
                let t_m = cl.load_for_r_star(r_star);
                let res = cl.rhs(&x, t_m);
                assert!(res.norm() < 1e-9 * (1.0 + x.norm()), "residual {res}");
            }
        }
    }

    /// (49) against a central finite-difference Jacobian of the raw right-hand side.
    #[test]
    fn jacobian_49_matches_finite_differences() {
        for cl in parameter_sets() {
            for r in [0.01, 0.2, 0.6, 1.5, 3.0] {
                let x = cl.equilibrium(r);
                let t_m = cl.load_for_r_star(crate::f(cl.kappa, r));
                let fd = cl.jacobian_fd(&x, t_m);
                let cf = cl.jacobian(r);
                let err = (fd - cf).abs().max();
                assert!(
                    err < 1e-5 * (1.0 + cf.abs().max()),
                    "κ={} r={r}: {err}",
                    cl.kappa
                );
            }
        }
    }

    /// (50) against the numerical determinant of the finite-difference Jacobian.
    #[test]
    fn determinant_50_matches_numerical_determinant() {
        for cl in parameter_sets() {
            for r in [0.01, 0.2, 0.6, 1.5, 3.0] {
                let x = cl.equilibrium(r);
                let t_m = cl.load_for_r_star(crate::f(cl.kappa, r));
                let num = cl.jacobian_fd(&x, t_m).determinant();
                let cf = cl.det_jacobian(r);
                assert!(
                    (num - cf).abs() < 1e-5 * cf.abs().max(1.0),
                    "κ={} r={r}: {num} vs {cf}",
                    cl.kappa
                );
            }
        }
    }

    /// The paper: det J(1, r) > 0 for all r (tuned: the quartic is (r² + 1)²), checked on the
    /// numerical determinant too.
    #[test]
    fn tuned_determinant_is_positive_for_all_r() {
        for cl in parameter_sets() {
            let cl = ClosedLoop { kappa: 1.0, ..cl };
            for i in 0..400 {
                let r = -10.0 + 0.05 * i as f64;
                assert!(cl.det_jacobian(r) > 0.0);
                assert!(
                    cl.jacobian_fd(&cl.equilibrium(r), 0.0).determinant() > 0.0,
                    "r={r}"
                );
            }
        }
    }

    /// The printed (51) with `(3 − κ)` disagrees with the determinant where the corrected
    /// `(3 − κ²)` agrees: at κ = 4, r = 0.5 the two have opposite signs.
    #[test]
    fn printed_51_is_wrong_and_corrected_form_is_right() {
        let cl = ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings::DEFAULT,
            w_ref: 100.0,
            kappa: 4.0,
        };
        let r: f64 = 0.5;
        let printed = 16.0 * r.powi(4) + (3.0 - 4.0) * r * r + 1.0;
        let num = cl.jacobian_fd(&cl.equilibrium(r), 0.0).determinant();
        assert!(
            printed > 0.0 && num < 0.0,
            "printed {printed}, numerical det {num}"
        );
        assert!(fold_polynomial(4.0, r) < 0.0);
    }
}
