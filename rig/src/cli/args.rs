//! Command-line pieces shared by the subcommands: the flags that describe a drive, their
//! validation, and how they combine with a scenario file.
//!
//! Precedence: built-in defaults (the paper's motor, [`DriveSettings::DEFAULT`], κ = 1,
//! w_ref = 100 rad/s, no load), then the scenario file (its values at t = 0), then flags.

use crate::experiment::scenario::Scenario;
use anyhow::Result;
use clap::Args;
use ifoc_controller::DriveSettings;
use ifoc_plant::MotorParams;
use ifoc_theory::ClosedLoop;
use std::path::{Path, PathBuf};

/// Parses a finite number > 0 (for clap); flags with a physical range use
/// [`crate::experiment::domain::parser`] instead.
pub fn positive(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be a finite number > 0, got {v}"))
    }
}

/// Parses any finite number (for clap).
pub fn finite(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("must be a finite number, got {v}"))
    }
}

/// Flags that fix a closed loop and a load.
#[derive(Args, Debug, Clone, Default)]
pub struct SystemArgs {
    /// Scenario file (TOML); its motor, drive and values at t = 0 are used, flags override them.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Inverse rotor time constant c1 (1/s) [default: 13.67].
    #[arg(long, value_parser = crate::experiment::domain::parser("c1"), allow_hyphen_values = true)]
    pub c1: Option<f64>,
    /// c2 (H/s) [default: 1.56].
    #[arg(long, value_parser = crate::experiment::domain::parser("c2"), allow_hyphen_values = true)]
    pub c2: Option<f64>,
    /// c3 (1/s) [default: 0.59].
    #[arg(long, value_parser = crate::experiment::domain::parser("c3"), allow_hyphen_values = true)]
    pub c3: Option<f64>,
    /// c4 (1/(kg m²)) [default: 1176].
    #[arg(long, value_parser = crate::experiment::domain::parser("c4"), allow_hyphen_values = true)]
    pub c4: Option<f64>,
    /// c5 [default: 2.86].
    #[arg(long, value_parser = crate::experiment::domain::parser("c5"), allow_hyphen_values = true)]
    pub c5: Option<f64>,
    /// Flux current u2⁰ (A) [default: 4].
    #[arg(long = "u2-0", value_parser = crate::experiment::domain::parser("u2_0"), allow_hyphen_values = true)]
    pub u2_0: Option<f64>,
    /// Proportional speed gain kp (A s/rad) [default: 0.1].
    #[arg(long, value_parser = crate::experiment::domain::parser("kp"), allow_hyphen_values = true)]
    pub kp: Option<f64>,
    /// Integral speed gain ki (A/rad) [default: 2].
    #[arg(long, value_parser = crate::experiment::domain::parser("ki"), allow_hyphen_values = true)]
    pub ki: Option<f64>,
    /// Speed reference w_ref (rad/s) [default: 100].
    #[arg(long = "w-ref", value_parser = crate::experiment::domain::parser("speed_ref"), allow_hyphen_values = true)]
    pub w_ref: Option<f64>,
    /// Degree of tuning κ = ĉ1/c1 [default: 1].
    #[arg(long, value_parser = crate::experiment::domain::parser("kappa"), allow_hyphen_values = true)]
    pub kappa: Option<f64>,
    /// Load torque T_m (N·m) [default: 0].
    #[arg(long, value_parser = crate::experiment::domain::parser("load"), allow_hyphen_values = true)]
    pub load: Option<f64>,
    /// Upper end of the load range scanned for Hopf points and drawn in plots (N·m) [default: 10].
    #[arg(long, value_parser = crate::experiment::domain::parser("load_max"), allow_hyphen_values = true)]
    pub load_max: Option<f64>,
}

/// A resolved, validated analysis setup.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The closed loop.
    pub system: ClosedLoop,
    /// Load torque (N·m).
    pub load_nm: f64,
    /// Hopf-scan and plot load range upper end (N·m).
    pub load_max_nm: f64,
    /// The scenario, if one was given.
    pub scenario: Option<Scenario>,
}

impl SystemArgs {
    /// Combines defaults, the scenario file and the flags.
    pub fn resolve(&self) -> Result<Setup> {
        let scenario = self
            .scenario
            .as_deref()
            .map(Scenario::from_file)
            .transpose()?;
        let (mut motor, mut drive, mut w_ref, mut kappa, mut load) = match &scenario {
            Some(s) => (
                s.motor,
                s.drive,
                s.speed_ref.initial,
                s.kappa.initial,
                s.load.initial,
            ),
            None => (
                MotorParams::PAPER_1CV,
                DriveSettings::DEFAULT,
                100.0,
                1.0,
                0.0,
            ),
        };
        let set = |dst: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        set(&mut motor.c1, self.c1);
        set(&mut motor.c2, self.c2);
        set(&mut motor.c3, self.c3);
        set(&mut motor.c4, self.c4);
        set(&mut motor.c5, self.c5);
        set(&mut drive.u2_0, self.u2_0);
        set(&mut drive.kp, self.kp);
        set(&mut drive.ki, self.ki);
        set(&mut w_ref, self.w_ref);
        set(&mut kappa, self.kappa);
        set(&mut load, self.load);
        motor.validate()?;
        drive.validate()?;
        let load_max_nm = self.load_max.unwrap_or(10.0).max(load);
        let system = ClosedLoop {
            motor,
            drive,
            w_ref,
            kappa,
        };
        crate::experiment::domain::check_r_star(&system, load).map_err(anyhow::Error::msg)?;
        crate::experiment::domain::check_r_star(&system, load_max_nm)
            .map_err(|e| anyhow::anyhow!("--load-max: {e}"))?;
        Ok(Setup {
            system,
            load_nm: load,
            load_max_nm,
            scenario,
        })
    }
}

/// The top of the branch diagram's r axis. With folds (κ > 3) the S between them is the
/// feature: twice the upper fold's current, so the fold region and the unstable branch fill a
/// third of the height and the upper branch is seen leaving it. Without folds, the current of
/// the largest load asked for.
pub fn branch_r_max(cl: &ifoc_theory::ClosedLoop, load_max_nm: f64) -> f64 {
    match ifoc_theory::fold_currents(cl.kappa) {
        Some((_, r2)) => 2.0 * r2,
        None => ifoc_theory::equilibrium_currents(cl.kappa, cl.r_star_for_load(load_max_nm))
            .as_slice()
            .last()
            .copied()
            .unwrap_or(2.0),
    }
}

/// Writes every plot of `rig plot` into `out`, returning the files written.
pub fn write_plots(setup: &Setup, out: &Path, kappa_max: f64, grid: usize) -> Result<Vec<PathBuf>> {
    let cl = &setup.system;
    let mut files = Vec::new();
    let p = out.join("fold_locus.svg");
    crate::cli::plot::fold_locus(&p, kappa_max.max(3.5), Some(cl))?;
    files.push(p);
    let nm = out.join("fold_locus_nm.svg");
    if nm.exists() {
        files.push(nm);
    }
    let r_max = branch_r_max(cl, setup.load_max_nm);
    let p = out.join("branch_diagram.svg");
    crate::cli::plot::branch_diagram(&p, cl, r_max)?;
    files.push(p);
    let p = out.join("certified_region.svg");
    crate::cli::plot::certified_region(&p, cl, (0.1, kappa_max), (0.0, setup.load_max_nm), grid)?;
    files.push(p);
    let p = out.join("hopf_locus.svg");
    crate::cli::plot::hopf_locus(&p, cl, (0.1, kappa_max), setup.load_max_nm, grid)?;
    files.push(p);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fig. 2 frames its S: at κ = 4 the fold currents 0.29 and 0.85 span a third of the r
    /// axis (not a twentieth, as the current at 10 N·m, r = 7.5, would give); without folds
    /// the axis reaches the largest load's current.
    #[test]
    fn the_branch_diagram_frames_the_fold_region() {
        let cl = |kappa| ifoc_theory::ClosedLoop {
            motor: ifoc_plant::MotorParams::PAPER_1CV,
            drive: ifoc_controller::DriveSettings {
                u2_0: 4.0,
                kp: 0.1,
                ki: 2.0,
                iq_limit: None,
            },
            w_ref: 100.0,
            kappa,
        };
        for kappa in [3.2, 4.0, 10.0] {
            let (r1, r2) = ifoc_theory::fold_currents(kappa).unwrap();
            let top = branch_r_max(&cl(kappa), 10.0);
            // The upper fold mid-height, the upper branch above it.
            assert!(
                (0.4..=0.6).contains(&(r2 / top)),
                "κ {kappa}: {r1} {r2} {top}"
            );
            if kappa == 4.0 {
                assert!((r2 - r1) / top > 0.3, "κ 4: {r1} {r2} {top}");
            }
        }
        let flat = cl(2.0);
        let top = branch_r_max(&flat, 10.0);
        let r = ifoc_theory::equilibrium_currents(2.0, flat.r_star_for_load(10.0));
        assert_eq!(Some(&top), r.as_slice().last());
    }
}
