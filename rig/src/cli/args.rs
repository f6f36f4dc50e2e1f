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

/// A range `(lo, hi)` widened by `pad` of its width on each side (in log κ when `log`), within
/// `limits`.
fn padded(lo: f64, hi: f64, pad: f64, log: bool, limits: (f64, f64)) -> (f64, f64) {
    let to = |v: f64| if log { v.ln() } else { v };
    let from = |v: f64| if log { v.exp() } else { v };
    let (a, b) = (to(lo), to(hi));
    let w = if b > a { b - a } else { 0.3 * a.abs().max(1.0) };
    (
        from(a - pad * w).max(limits.0),
        from(b + pad * w).min(limits.1),
    )
}

/// The (κ, T_m) window of the certified-region plot: the box of the region's edge (the cells
/// whose certificate differs from a neighbour's) on a survey of `kappa_range` × `load_range_nm`,
/// widened by a tenth of its size on each side (κ in log) and kept inside the survey. Without
/// an edge in the survey (nothing or everything certified), the survey's ranges.
pub fn certified_window(
    cl: &ClosedLoop,
    kappa_range: (f64, f64),
    load_range_nm: (f64, f64),
    n: usize,
) -> Result<((f64, f64), (f64, f64))> {
    let survey = ifoc_theory::figures::certified_region(cl, kappa_range, load_range_nm, n)?;
    Ok(match edge_box(&survey) {
        Some([k0, k1, t0, t1]) => (
            padded(k0, k1, 0.1, true, kappa_range),
            padded(t0, t1, 0.1, false, load_range_nm),
        ),
        None => (kappa_range, load_range_nm),
    })
}

/// The box `[κ0, κ1, T0, T1]` of the edge of a certified region: the cells whose certificate
/// differs from their right or upper neighbour's, with that neighbour; `None` without an edge.
fn edge_box(survey: &ifoc_theory::figures::CertifiedRegion) -> Option<[f64; 4]> {
    let (k, t) = (&survey.kappa_edges, &survey.load_edges_nm);
    let n = k.len() - 1;
    let mut edge: Option<[f64; 4]> = None;
    for i in 0..n {
        for j in 0..n {
            let here = survey.is_certified(i, j);
            let differs = (i + 1 < n && survey.is_certified(i + 1, j) != here)
                || (j + 1 < n && survey.is_certified(i, j + 1) != here);
            if differs {
                let [k0, k1, t0, t1] = edge.get_or_insert([k[i], k[i + 1], t[j], t[j + 1]]);
                *k0 = k0.min(k[i]);
                *k1 = k1.max(k[(i + 2).min(n)]);
                *t0 = t0.min(t[j]);
                *t1 = t1.max(t[(j + 2).min(n)]);
            }
        }
    }
    edge
}

/// The κ range and load top (N·m) of the Hopf-locus plot: the box of the Hopf points found on
/// a survey of `kappa_range` up to `load_max_nm`, widened by a tenth of its log width on each
/// side in κ, the load axis reaching a quarter above the highest Hopf load (from the zero-torque
/// load), both kept inside the survey. Without a Hopf point, the survey's ranges.
pub fn hopf_window(
    cl: &ClosedLoop,
    kappa_range: (f64, f64),
    load_max_nm: f64,
    n: usize,
) -> Result<((f64, f64), f64)> {
    let survey = ifoc_theory::figures::hopf_locus(cl, kappa_range, load_max_nm, n)?;
    let pts = &survey.points;
    if pts.is_empty() {
        return Ok((kappa_range, load_max_nm));
    }
    let fold = |f: fn(f64, f64) -> f64, init: f64, v: fn(&ifoc_theory::hopf::HopfPoint) -> f64| {
        pts.iter().map(v).fold(init, f)
    };
    let (k0, k1) = (
        fold(f64::min, f64::INFINITY, |h| h.kappa),
        fold(f64::max, f64::NEG_INFINITY, |h| h.kappa),
    );
    let top = fold(f64::max, f64::NEG_INFINITY, |h| h.load_nm);
    let floor = cl.load_for_r_star(0.0);
    Ok((
        padded(k0, k1, 0.1, true, kappa_range),
        (top + 0.25 * (top - floor)).min(load_max_nm),
    ))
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
    let (kappas, loads) =
        certified_window(cl, (0.1, kappa_max), (0.0, setup.load_max_nm), grid.min(60))?;
    crate::cli::plot::certified_region(&p, cl, kappas, loads, grid)?;
    files.push(p);
    let p = out.join("hopf_locus.svg");
    let (kappas, load_max) = hopf_window(cl, (0.1, kappa_max), setup.load_max_nm, grid)?;
    crate::cli::plot::hopf_locus(&p, cl, kappas, load_max, grid)?;
    files.push(p);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper(kappa: f64) -> ClosedLoop {
        ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings {
                u2_0: 4.0,
                kp: 0.1,
                ki: 2.0,
                iq_limit: None,
            },
            w_ref: 100.0,
            kappa,
        }
    }

    /// The share of `(lo, hi)` that `(a, b)` covers (in log when `log`).
    fn share((a, b): (f64, f64), (lo, hi): (f64, f64), log: bool) -> f64 {
        if log {
            (b / a).ln() / (hi / lo).ln()
        } else {
            (b - a) / (hi - lo)
        }
    }

    /// The certified region's plot is framed on its edge: at `rig plot`'s default ranges the
    /// edge (κ ≈ 0.9 to 10 for the paper's drive) spans about half the log κ axis from 0.1;
    /// in the window it spans most of both axes, more than in the survey.
    #[test]
    fn the_certified_region_frames_its_edge() {
        let cl = paper(4.0);
        let (kappas, loads) = ((0.1, 10.0), (0.0, 10.0));
        let survey = ifoc_theory::figures::certified_region(&cl, kappas, loads, 60).unwrap();
        let [a0, a1, ..] = edge_box(&survey).unwrap();
        let (wk, wt) = certified_window(&cl, kappas, loads, 60).unwrap();
        let framed = ifoc_theory::figures::certified_region(&cl, wk, wt, 60).unwrap();
        let [k0, k1, t0, t1] = edge_box(&framed).unwrap();
        let (sk, st) = (share((k0, k1), wk, true), share((t0, t1), wt, false));
        assert!(sk > 0.75 && st > 0.75, "{wk:?} {wt:?}: {sk} {st}");
        assert!(sk > share((a0, a1), kappas, true) + 0.2, "{wk:?}: {sk}");
        // Nothing certified: no edge, the ranges as asked.
        let none = certified_window(&cl, (0.3, 0.6), (0.0, 5.0), 12).unwrap();
        assert_eq!(none, ((0.3, 0.6), (0.0, 5.0)));
    }

    /// The Hopf locus is framed on its points: they span most of the log κ axis and a third of
    /// the load axis (a tenth at the default load range up to 10 N·m).
    #[test]
    fn the_hopf_locus_frames_its_points() {
        let cl = paper(1.0);
        let box_of = |pts: &[ifoc_theory::hopf::HopfPoint],
                      f: fn(&ifoc_theory::hopf::HopfPoint) -> f64| {
            pts.iter()
                .map(f)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(v), b.max(v))
                })
        };
        let ((k0, k1), top) = hopf_window(&cl, (0.1, 10.0), 10.0, 60).unwrap();
        let data = ifoc_theory::figures::hopf_locus(&cl, (k0, k1), top, 60).unwrap();
        assert!(!data.points.is_empty());
        let floor = cl.load_for_r_star(0.0);
        let sk = share(box_of(&data.points, |h| h.kappa), (k0, k1), true);
        let st = share(box_of(&data.points, |h| h.load_nm), (floor, top), false);
        assert!(sk > 0.75 && st > 0.3, "κ {k0}–{k1}, T_m ≤ {top}: {sk} {st}");
        let survey = ifoc_theory::figures::hopf_locus(&cl, (0.1, 10.0), 10.0, 60).unwrap();
        let st0 = share(box_of(&survey.points, |h| h.load_nm), (floor, 10.0), false);
        assert!(st > 2.0 * st0, "{st} vs {st0}");
        // No Hopf point (κ ≤ 2.5 for this drive): the ranges as asked.
        assert_eq!(
            hopf_window(&cl, (0.5, 2.5), 5.0, 10).unwrap(),
            ((0.5, 2.5), 5.0)
        );
    }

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
