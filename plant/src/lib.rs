//! The current-fed induction motor of Bazanella & Reginatto (IEEE TAC 2000), equations (1)–(3).
//!
//! The model is written in a reference frame rotating at synchronous speed. Its state is the rotor
//! flux, split into a quadrature-axis component `x1` and a direct-axis component `x2` (Wb), and the
//! rotor speed `w` (rad/s). The inverter is current-controlled, so the inputs are the slip
//! frequency `u1` (rad/s) and the stator current components `u2` (d-axis, A) and `u3` (q-axis, A).
//! The load torque `T_m` (N·m) is an external input.
//!
//! ```text
//! ẋ1 = −c1 x1 − u1 x2 + c2 u3                       (1)
//! ẋ2 = −c1 x2 + u1 x1 + c2 u2                       (2)
//! ẇ  = −c3 w + c4 [c5 (x2 u3 − x1 u2) − T_m]         (3)
//! ```
//!
//! Everything here is pure arithmetic on `f64` in SI units: no I/O, no allocation, no panics on
//! finite input. The integrator is a fixed-step classical Runge–Kutta (RK4) scheme with the inputs
//! held constant over the step (zero-order hold), which is what a sampled current command does to
//! a real motor.

use serde::{Deserialize, Serialize};

/// Motor parameters `c1 … c5` of (1)–(3). All are strictly positive for a physical motor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(deny_unknown_fields)]
pub struct MotorParams {
    /// Inverse rotor time constant `c1 = R_r / L_r` (1/s).
    pub c1: f64,
    /// Flux gain `c2 = L_m R_r / L_r` (H/s, i.e. Wb per ampere-second).
    pub c2: f64,
    /// Viscous friction over inertia `c3` (1/s).
    pub c3: f64,
    /// Inverse inertia `c4 = 1 / J` (1/(kg·m²)).
    pub c4: f64,
    /// Torque constant `c5` (dimensionless in the paper's scaling: T_e = c5 (x2 u3 − x1 u2)).
    pub c5: f64,
}

impl MotorParams {
    /// The 1-cv squirrel-cage motor of the paper's Section V.
    pub const PAPER_1CV: MotorParams = MotorParams {
        c1: 13.67,
        c2: 1.56,
        c3: 0.59,
        c4: 1176.0,
        c5: 2.86,
    };

    /// The names and values, in order, for validation and reporting.
    pub fn named(&self) -> [(&'static str, f64); 5] {
        [
            ("c1", self.c1),
            ("c2", self.c2),
            ("c3", self.c3),
            ("c4", self.c4),
            ("c5", self.c5),
        ]
    }

    /// Checks that every parameter is finite and strictly positive.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        for (name, value) in self.named() {
            if !value.is_finite() || value <= 0.0 {
                return Err(InvalidParam { name, value });
            }
        }
        Ok(())
    }
}

impl Default for MotorParams {
    fn default() -> Self {
        Self::PAPER_1CV
    }
}

/// A motor parameter that is not finite and strictly positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InvalidParam {
    /// Which parameter (`c1` … `c5`).
    pub name: &'static str,
    /// The offending value.
    pub value: f64,
}

impl std::fmt::Display for InvalidParam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "motor parameter {} = {} must be finite and > 0",
            self.name, self.value
        )
    }
}

impl std::error::Error for InvalidParam {}

/// Motor state in the synchronous frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct MotorState {
    /// Quadrature-axis rotor flux `x1` (Wb).
    pub x1: f64,
    /// Direct-axis rotor flux `x2` (Wb).
    pub x2: f64,
    /// Rotor speed `w` (rad/s).
    pub w: f64,
}

/// Inputs applied to the motor by a current-controlled inverter.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct MotorInputs {
    /// Slip frequency `u1` (rad/s).
    pub u1: f64,
    /// Direct-axis stator current `u2` (A).
    pub u2: f64,
    /// Quadrature-axis stator current `u3` (A).
    pub u3: f64,
}

impl MotorInputs {
    /// No current, no slip: the safe state of a current-fed drive (no electrical torque).
    pub const ZERO: MotorInputs = MotorInputs {
        u1: 0.0,
        u2: 0.0,
        u3: 0.0,
    };
}

/// Electrical torque `T_e = c5 (x2 u3 − x1 u2)` (N·m), the bracket of (3).
#[inline]
pub fn electrical_torque(p: &MotorParams, x: &MotorState, u: &MotorInputs) -> f64 {
    p.c5 * (x.x2 * u.u3 - x.x1 * u.u2)
}

/// The right-hand side of (1)–(3): the state derivative for inputs `u` and load torque `t_m` (N·m).
#[inline]
pub fn derivative(p: &MotorParams, x: &MotorState, u: &MotorInputs, t_m: f64) -> MotorState {
    MotorState {
        x1: -p.c1 * x.x1 - u.u1 * x.x2 + p.c2 * u.u3,
        x2: -p.c1 * x.x2 + u.u1 * x.x1 + p.c2 * u.u2,
        w: -p.c3 * x.w + p.c4 * (electrical_torque(p, x, u) - t_m),
    }
}

#[inline]
fn axpy(x: &MotorState, h: f64, d: &MotorState) -> MotorState {
    MotorState {
        x1: x.x1 + h * d.x1,
        x2: x.x2 + h * d.x2,
        w: x.w + h * d.w,
    }
}

/// One classical RK4 step of length `h` (s) with `u` and `t_m` held over the step.
#[inline]
pub fn rk4_step(p: &MotorParams, x: &MotorState, u: &MotorInputs, t_m: f64, h: f64) -> MotorState {
    let k1 = derivative(p, x, u, t_m);
    let k2 = derivative(p, &axpy(x, 0.5 * h, &k1), u, t_m);
    let k3 = derivative(p, &axpy(x, 0.5 * h, &k2), u, t_m);
    let k4 = derivative(p, &axpy(x, h, &k3), u, t_m);
    let s = h / 6.0;
    MotorState {
        x1: x.x1 + s * (k1.x1 + 2.0 * k2.x1 + 2.0 * k3.x1 + k4.x1),
        x2: x.x2 + s * (k1.x2 + 2.0 * k2.x2 + 2.0 * k3.x2 + k4.x2),
        w: x.w + s * (k1.w + 2.0 * k2.w + 2.0 * k3.w + k4.w),
    }
}

/// One RK4 step of (1)–(3) as an affine map, for inputs held over the step.
///
/// With `u` fixed, (1)–(3) is affine in the state: `ẋ = A x + b0 + bT T_m` with
/// `A = [[−c1, −u1, 0], [u1, −c1, 0], [−c4 c5 u2, c4 c5 u3, −c3]]`, `b0 = [c2 u3, c2 u2, 0]` and
/// `bT = [0, 0, −c4]`. For such a system the classical RK4 step is exactly
/// `x⁺ = P x + Q (b0 + bT T_m)` with `P = Σ_{j≤4} (hA)^j / j!` and `Q = h Σ_{j≤3} (hA)^j / (j+1)!`,
/// so building `P` and `Q` once per input change (the control rate) and applying them at every
/// plant step gives the same result as [`rk4_step`] (to rounding) for a fraction of the cost.
///
/// The rotor fluxes do not depend on the speed, so `A` — and with it every power of `hA`, `P`
/// and `Q` — is block lower triangular: entries (0,2) and (1,2) are zero. The map is built and
/// applied on the seven other entries only, `Q` by Horner's rule
/// (`Q/h = I + M(I/2 + M(I/6 + M/24))`, `P = I + M Q/h`, `M = hA`), which about halves the
/// arithmetic of an input change and of a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rk4Map {
    /// `P`; entries (0,2) and (1,2) are zero.
    p: [[f64; 3]; 3],
    /// `Q b0`.
    c: [f64; 3],
    /// `Q bT`: only its last entry is nonzero.
    d2: f64,
}

/// `a b` for block lower triangular 3×3 matrices (zero entries (0,2) and (1,2)); the product
/// is one too.
#[inline]
fn lbt_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
            0.0,
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
            0.0,
        ],
        [
            a[2][0] * b[0][0] + a[2][1] * b[1][0] + a[2][2] * b[2][0],
            a[2][0] * b[0][1] + a[2][1] * b[1][1] + a[2][2] * b[2][1],
            a[2][2] * b[2][2],
        ],
    ]
}

/// `k I + m` for a block lower triangular `m`.
#[inline]
fn plus_identity(k: f64, mut m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    for (i, row) in m.iter_mut().enumerate() {
        row[i] += k;
    }
    m
}

impl Rk4Map {
    /// The map of one step of `h` seconds with inputs `u`.
    pub fn new(params: &MotorParams, u: &MotorInputs, h: f64) -> Self {
        let k = params.c4 * params.c5;
        let m = [
            [-params.c1 * h, -u.u1 * h, 0.0],
            [u.u1 * h, -params.c1 * h, 0.0],
            [-k * u.u2 * h, k * u.u3 * h, -params.c3 * h],
        ];
        // S = I/6 + M/24, then S = I/2 + M S, then S = I + M S = Q/h.
        let mut s = m;
        for row in s.iter_mut() {
            for v in row.iter_mut() {
                *v *= 1.0 / 24.0;
            }
        }
        let s = plus_identity(1.0 / 6.0, s);
        let s = plus_identity(0.5, lbt_mul(&m, &s));
        let s = plus_identity(1.0, lbt_mul(&m, &s));
        let p = plus_identity(1.0, lbt_mul(&m, &s));
        // Q b0 with b0 = [c2 u3, c2 u2, 0], and Q bT with bT = [0, 0, −c4].
        let (b0, b1) = (params.c2 * u.u3, params.c2 * u.u2);
        Self {
            p,
            c: [
                h * (s[0][0] * b0 + s[0][1] * b1),
                h * (s[1][0] * b0 + s[1][1] * b1),
                h * (s[2][0] * b0 + s[2][1] * b1),
            ],
            d2: -h * s[2][2] * params.c4,
        }
    }

    /// One step from `x` with load torque `t_m` (N·m) held over the step.
    #[inline]
    pub fn apply(&self, x: &MotorState, t_m: f64) -> MotorState {
        let p = &self.p;
        MotorState {
            x1: p[0][0] * x.x1 + p[0][1] * x.x2 + self.c[0],
            x2: p[1][0] * x.x1 + p[1][1] * x.x2 + self.c[1],
            w: p[2][0] * x.x1 + p[2][1] * x.x2 + p[2][2] * x.w + self.c[2] + self.d2 * t_m,
        }
    }
}

/// The motor as a stateful object: parameters, state and the time it has been integrated to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motor {
    /// True motor parameters (known to the plant only).
    pub params: MotorParams,
    /// Current state.
    pub state: MotorState,
    /// Simulated time (s).
    pub time: f64,
}

impl Motor {
    /// A motor at `state` at time zero.
    pub fn new(params: MotorParams, state: MotorState) -> Self {
        Self {
            params,
            state,
            time: 0.0,
        }
    }

    /// Integrates one step of `h` seconds with `u` and `t_m` held.
    #[inline]
    pub fn step(&mut self, u: &MotorInputs, t_m: f64, h: f64) {
        self.state = rk4_step(&self.params, &self.state, u, t_m, h);
        self.time += h;
    }

    /// Electrical torque (N·m) for the present state and inputs `u`.
    #[inline]
    pub fn torque(&self, u: &MotorInputs) -> f64 {
        electrical_torque(&self.params, &self.state, u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With the currents constant and w decoupled, (1)–(2) is linear: check RK4 against the
    /// exact solution of the flux subsystem, and the fourth-order convergence rate.
    #[test]
    fn rk4_matches_exact_flux_solution_with_fourth_order_error() {
        let p = MotorParams::PAPER_1CV;
        let u = MotorInputs {
            u1: 5.0,
            u2: 4.0,
            u3: 2.0,
        };
        // Steady state of the linear flux system: A x + b = 0 with A = [[-c1, -u1], [u1, -c1]].
        let det = p.c1 * p.c1 + u.u1 * u.u1;
        let (b1, b2) = (p.c2 * u.u3, p.c2 * u.u2);
        let xs1 = (p.c1 * b1 - u.u1 * b2) / det;
        let xs2 = (u.u1 * b1 + p.c1 * b2) / det;
        // Deviation decays as e^{-c1 t} rotated by u1 t.
        let exact = |t: f64| {
            let (e1, e2) = (-xs1, -xs2);
            let (c, s) = ((u.u1 * t).cos(), (u.u1 * t).sin());
            let d = (-p.c1 * t).exp();
            (xs1 + d * (c * e1 - s * e2), xs2 + d * (s * e1 + c * e2))
        };
        let err = |h: f64| {
            let mut x = MotorState::default();
            let n = (0.5 / h).round() as usize;
            for _ in 0..n {
                x = rk4_step(&p, &x, &u, 0.0, h);
            }
            let (e1, e2) = exact(0.5);
            ((x.x1 - e1).powi(2) + (x.x2 - e2).powi(2)).sqrt()
        };
        let (ea, eb) = (err(1e-2), err(5e-3));
        assert!(ea < 1e-7, "RK4 error at h=1e-2: {ea}");
        let order = (ea / eb).log2();
        assert!((order - 4.0).abs() < 0.3, "observed order {order}");
    }

    /// The affine map equals the RK4 step (to rounding) for many inputs, states and loads.
    #[test]
    fn rk4_map_equals_rk4_step() {
        let p = MotorParams::PAPER_1CV;
        for (u1, u2, u3) in [
            (0.0, 4.0, 0.0),
            (16.0, 4.0, 1.17),
            (-40.0, 2.5, -9.0),
            (300.0, 30.0, 30.0),
        ] {
            let u = MotorInputs { u1, u2, u3 };
            for h in [1e-4, 1e-3] {
                let map = Rk4Map::new(&p, &u, h);
                for (x1, x2, w, t_m) in [
                    (0.0, 0.45, 100.0, 0.0),
                    (0.2, -0.1, -30.0, 3.5),
                    (-1.0, 2.0, 900.0, -2.0),
                ] {
                    let x = MotorState { x1, x2, w };
                    let a = rk4_step(&p, &x, &u, t_m, h);
                    let b = map.apply(&x, t_m);
                    let scale = 1.0 + x1.abs() + x2.abs() + w.abs();
                    for (va, vb) in [(a.x1, b.x1), (a.x2, b.x2), (a.w, b.w)] {
                        assert!(
                            (va - vb).abs() < 1e-12 * scale,
                            "u=({u1},{u2},{u3}) h={h}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn torque_and_speed_equation_follow_equation_3() {
        let p = MotorParams::PAPER_1CV;
        let x = MotorState {
            x1: 0.1,
            x2: 0.4,
            w: 50.0,
        };
        let u = MotorInputs {
            u1: 1.0,
            u2: 4.0,
            u3: 3.0,
        };
        let te = electrical_torque(&p, &x, &u);
        assert!((te - 2.86 * (0.4 * 3.0 - 0.1 * 4.0)).abs() < 1e-12);
        let d = derivative(&p, &x, &u, 1.0);
        assert!((d.w - (-0.59 * 50.0 + 1176.0 * (te - 1.0))).abs() < 1e-9);
        assert!((d.x1 - (-13.67 * 0.1 - 1.0 * 0.4 + 1.56 * 3.0)).abs() < 1e-12);
        assert!((d.x2 - (-13.67 * 0.4 + 1.0 * 0.1 + 1.56 * 4.0)).abs() < 1e-12);
    }

    #[test]
    fn zero_current_gives_zero_torque_and_decaying_flux() {
        let p = MotorParams::PAPER_1CV;
        let mut m = Motor::new(
            p,
            MotorState {
                x1: 0.2,
                x2: 0.5,
                w: 100.0,
            },
        );
        assert_eq!(m.torque(&MotorInputs::ZERO), 0.0);
        for _ in 0..10_000 {
            m.step(&MotorInputs::ZERO, 0.0, 1e-4);
        }
        assert!(m.state.x2 < 0.5 * (-13.67f64).exp() * 1.001);
        assert!(m.state.w < 100.0 && m.state.w > 0.0);
    }

    #[test]
    fn invalid_parameters_are_named() {
        let mut p = MotorParams::PAPER_1CV;
        p.c3 = -1.0;
        let e = p.validate().unwrap_err();
        assert_eq!(e.name, "c3");
        p.c3 = f64::NAN;
        assert!(p.validate().is_err());
        assert!(MotorParams::PAPER_1CV.validate().is_ok());
    }
}
