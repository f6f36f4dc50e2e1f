//! Indirect field-oriented control (IFOC) with a PI speed loop, equations (4)–(6) of
//! Bazanella & Reginatto (IEEE TAC 2000), in discrete time.
//!
//! ```text
//! u1 = ĉ1 u3 / u2                                   (4)  slip frequency (rad/s)
//! u2 = u2⁰                                          (5)  d-axis current, sets the flux (A)
//! u3 = kp (w_ref − w) + ki ∫ (w_ref − w) dt         (6)  q-axis current (A)
//! ```
//!
//! The controller knows only its own estimate `ĉ1` of the inverse rotor time constant; it never
//! sees the motor's true parameters. The ratio κ = ĉ1 / c1 of (7) is something the rig arranges by
//! choosing `ĉ1`, not something the controller can know.
//!
//! Discretisation: at each sample k of period `T`, with e_k = w_ref − w_k,
//! `u3_k = kp e_k + ki I_k` and then `I_{k+1} = I_k + T e_k` (forward Euler on the integral), so
//! the command at sample k depends only on measurements up to k. An optional symmetric q-current
//! limit clamps `u3`; its anti-windup stops integrating while the output is saturated and the error
//! would drive it further into saturation (conditional integration). With no limit (the default),
//! the law is the paper's unbounded one.
//!
//! Pure code: no I/O, no allocation, fixed-size inputs and outputs.

use serde::{Deserialize, Serialize};

/// Drive settings of (4)–(6) apart from the rotor time-constant estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(deny_unknown_fields)]
pub struct DriveSettings {
    /// Flux-producing d-axis current `u2⁰` (A), > 0.
    pub u2_0: f64,
    /// Proportional speed gain `kp` (A·s/rad), > 0.
    pub kp: f64,
    /// Integral speed gain `ki` (A/rad), > 0.
    pub ki: f64,
    /// Optional symmetric q-current limit |u3| ≤ limit (A). `None`: unbounded, as in the paper.
    #[serde(default)]
    pub iq_limit: Option<f64>,
}

impl DriveSettings {
    /// A drive for the paper's 1-cv motor: 4 A of flux current puts the κ = 4 jump inside a
    /// 0 → 4 N·m load ramp; the PI gains give a well-damped speed loop of about 50 rad/s.
    pub const DEFAULT: DriveSettings = DriveSettings {
        u2_0: 4.0,
        kp: 0.1,
        ki: 2.0,
        iq_limit: None,
    };

    /// Checks every field, naming the first offending one.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        let check = |name: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(InvalidSetting { name, value })
            }
        };
        check("u2_0", self.u2_0)?;
        check("kp", self.kp)?;
        check("ki", self.ki)?;
        if let Some(l) = self.iq_limit {
            check("iq_limit", l)?;
        }
        Ok(())
    }
}

impl Default for DriveSettings {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// A drive setting that is not finite and strictly positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InvalidSetting {
    /// Which setting.
    pub name: &'static str,
    /// The offending value.
    pub value: f64,
}

impl std::fmt::Display for InvalidSetting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "drive setting {} = {} must be finite and > 0",
            self.name, self.value
        )
    }
}

impl std::error::Error for InvalidSetting {}

/// The control input `u = (u1, u2, u3)` of equations (4)–(6), in the controller's own units:
/// what goes out as the `CurrentCommand` frame (whose fields are named by the DBC's signals).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ControlInput {
    /// Slip frequency `u1` (rad/s).
    pub u1: f64,
    /// d-axis current `u2` (A).
    pub u2: f64,
    /// q-axis current `u3` (A).
    pub u3: f64,
}

/// Discrete IFOC controller with a PI speed loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ifoc {
    settings: DriveSettings,
    c1_hat: f64,
    period: f64,
    integral: f64,
    saturated: bool,
}

impl Ifoc {
    /// A controller with estimate `c1_hat` (1/s) sampling every `period` seconds, integral at 0.
    pub fn new(settings: DriveSettings, c1_hat: f64, period: f64) -> Self {
        Self {
            settings,
            c1_hat,
            period,
            integral: 0.0,
            saturated: false,
        }
    }

    /// The settings it runs with.
    pub fn settings(&self) -> &DriveSettings {
        &self.settings
    }

    /// Its estimate ĉ1 of the inverse rotor time constant (1/s).
    pub fn c1_hat(&self) -> f64 {
        self.c1_hat
    }

    /// Changes ĉ1 (an estimate updated at run time, or a scripted κ profile).
    pub fn set_c1_hat(&mut self, c1_hat: f64) {
        self.c1_hat = c1_hat;
    }

    /// Integral of the speed error ∫(w_ref − w) dt (rad).
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Sets the integral state, e.g. to start at an equilibrium where `u3 = ki · integral`.
    pub fn set_integral(&mut self, integral: f64) {
        self.integral = integral;
    }

    /// Whether the last command was clipped by the q-current limit.
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    /// One control sample: measured speed `w` and reference `w_ref` (rad/s) in, command out.
    #[inline]
    pub fn step(&mut self, w: f64, w_ref: f64) -> ControlInput {
        let s = &self.settings;
        let e = w_ref - w;
        let unclamped = s.kp * e + s.ki * self.integral;
        let (u3, sat) = match s.iq_limit {
            Some(l) if unclamped > l => (l, true),
            Some(l) if unclamped < -l => (-l, true),
            _ => (unclamped, false),
        };
        // Conditional integration: hold the integral while saturated and e pushes further out.
        if !(sat && e * unclamped > 0.0) {
            self.integral += self.period * e;
        }
        self.saturated = sat;
        ControlInput {
            u1: self.c1_hat * u3 / s.u2_0,
            u2: s.u2_0,
            u3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn law_follows_equations_4_to_6() {
        let s = DriveSettings {
            u2_0: 4.0,
            kp: 0.5,
            ki: 3.0,
            iq_limit: None,
        };
        let mut c = Ifoc::new(s, 20.0, 1e-3);
        c.set_integral(0.2);
        let cmd = c.step(90.0, 100.0);
        let u3 = 0.5 * 10.0 + 3.0 * 0.2;
        assert_eq!(cmd.u3, u3);
        assert_eq!(cmd.u2, 4.0);
        assert!((cmd.u1 - 20.0 * u3 / 4.0).abs() < 1e-12);
        assert!((c.integral() - (0.2 + 1e-3 * 10.0)).abs() < 1e-15);
    }

    #[test]
    fn limit_clamps_and_stops_windup() {
        let s = DriveSettings {
            u2_0: 4.0,
            kp: 1.0,
            ki: 10.0,
            iq_limit: Some(5.0),
        };
        let mut c = Ifoc::new(s, 13.67, 1e-3);
        for _ in 0..1000 {
            let cmd = c.step(0.0, 100.0);
            assert_eq!(cmd.u3, 5.0);
        }
        assert!(c.saturated());
        assert_eq!(
            c.integral(),
            0.0,
            "integral must not wind up while saturated"
        );
        // Error reverses into the linear range: integration resumes at once.
        let cmd = c.step(101.0, 100.0);
        assert_eq!(cmd.u3, -1.0);
        assert!(!c.saturated());
        assert!((c.integral() + 1e-3).abs() < 1e-15);
        // Saturated the other way with the error pushing out: held again.
        let cmd = c.step(300.0, 100.0);
        assert_eq!(cmd.u3, -5.0);
        assert!((c.integral() + 1e-3).abs() < 1e-15);
    }

    #[test]
    fn validation_names_the_field() {
        let mut s = DriveSettings::DEFAULT;
        s.u2_0 = 0.0;
        assert_eq!(s.validate().unwrap_err().name, "u2_0");
        s.u2_0 = 4.0;
        s.iq_limit = Some(-1.0);
        assert_eq!(s.validate().unwrap_err().name, "iq_limit");
    }
}
