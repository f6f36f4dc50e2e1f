//! The equilibrium branch of the paper's Fig. 2: `r* = f(κ, r)` for r in `(0, r_max]`, split into
//! runs of equal local stability (from the eigenvalues of the Jacobian (49), [`classify`]), with
//! the folds (κ > 3), the Hopf points ([`hopf_points`]) and every stability change at neither —
//! a crossing the Hopf scan missed (see the module doc of [`crate::hopf`]), shown rather than
//! hidden.

use super::HOPF_SCAN_INTERVALS;
use crate::branch::{f, fold_currents};
use crate::closed_loop::ClosedLoop;
use crate::error::{finite, TheoryError};
use crate::hopf::{classify, hopf_points, HopfPoint, Stability};

/// A run of consecutive samples of the branch with the same local stability.
#[derive(Debug, Clone, PartialEq)]
pub struct StabilityRun {
    /// All eigenvalues in the open left half-plane (a critical sample counts as the run before
    /// it, or as stable at the start).
    pub stable: bool,
    /// Samples `(r*, r)` by increasing r; a run starts at the last sample of the run before it.
    pub points: Vec<(f64, f64)>,
}

/// Which fold of the branch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FoldKind {
    /// At r1, the local maximum of f: the jump up on a rising load.
    Upper,
    /// At r2, the local minimum of f: the drop back on a falling load.
    Lower,
}

/// A fold on the branch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BranchFold {
    /// Which fold.
    pub kind: FoldKind,
    /// Fold current r (r1 or r2 of (48)).
    pub r: f64,
    /// Its load r* = f(κ, r).
    pub r_star: f64,
    /// Its load torque T_m (N·m).
    pub load_nm: f64,
}

/// The branch of one closed loop for r in `(0, r_max]`.
#[derive(Debug, Clone, PartialEq)]
pub struct BranchDiagram {
    /// κ of the branch.
    pub kappa: f64,
    /// Upper end of the current r.
    pub r_max: f64,
    /// Runs of equal stability by increasing r; together they hold every sample.
    pub runs: Vec<StabilityRun>,
    /// The folds with r ≤ r_max, upper (r1) first; none for κ ≤ 3.
    pub folds: Vec<BranchFold>,
    /// The Hopf points with r ≤ r_max ([`HOPF_SCAN_INTERVALS`] scan intervals).
    pub hopf: Vec<HopfPoint>,
    /// The first sample `(r*, r)` of every run after the first that is within three sample
    /// steps of neither a fold nor a Hopf point.
    pub unlocated: Vec<(f64, f64)>,
}

impl BranchDiagram {
    /// The largest load r* among the samples (at least 0).
    pub fn r_star_max(&self) -> f64 {
        self.runs
            .iter()
            .flat_map(|run| run.points.iter())
            .map(|p| p.0)
            .fold(0.0, f64::max)
    }
}

/// The branch of `cl` sampled at r = r_max·10⁻⁴, r_max·i/samples (i = 1 … samples), the fold
/// currents and the Hopf points. An error if `cl` does not validate, `r_max` is not finite and
/// positive, `samples` is 0, or a Jacobian's eigenvalues are not computable.
pub fn branch_diagram(
    cl: &ClosedLoop,
    r_max: f64,
    samples: usize,
) -> Result<BranchDiagram, TheoryError> {
    cl.validate()?;
    finite("the upper end r_max of the branch", r_max)?;
    if r_max <= 0.0 || samples == 0 {
        return Err(TheoryError::OutOfDomain {
            what: if samples == 0 { "samples" } else { "r_max" },
            value: if samples == 0 { 0.0 } else { r_max },
            domain: "r_max > 0 and samples ≥ 1",
        });
    }
    let kappa = cl.kappa;
    let folds: Vec<BranchFold> = fold_currents(kappa)
        .map(|(r1, r2)| vec![(FoldKind::Upper, r1), (FoldKind::Lower, r2)])
        .unwrap_or_default()
        .into_iter()
        .filter(|&(_, r)| r <= r_max)
        .map(|(kind, r)| {
            let r_star = f(kappa, r);
            BranchFold {
                kind,
                r,
                r_star,
                load_nm: cl.load_for_r_star(r_star),
            }
        })
        .collect();
    let hopf = hopf_points(cl, r_max, HOPF_SCAN_INTERVALS)?;

    let mut rs: Vec<f64> = std::iter::once(r_max * 1e-4)
        .chain((1..=samples).map(|i| r_max * i as f64 / samples as f64))
        .chain(folds.iter().map(|p| p.r))
        .chain(hopf.iter().map(|h| h.r))
        .collect();
    rs.sort_by(f64::total_cmp);
    rs.dedup();

    let mut runs: Vec<StabilityRun> = Vec::new();
    for &r in &rs {
        let p = (f(kappa, r), r);
        let stable = match classify(&cl.jacobian(r))? {
            Stability::Stable => true,
            Stability::Unstable => false,
            Stability::Critical => runs.last().is_none_or(|run| run.stable),
        };
        match runs.last_mut() {
            Some(run) if run.stable == stable => run.points.push(p),
            _ => {
                let mut points = Vec::new();
                if let Some(&q) = runs.last().and_then(|run| run.points.last()) {
                    points.push(q);
                }
                points.push(p);
                runs.push(StabilityRun { stable, points });
            }
        }
    }

    let tol = 3.0 * r_max / samples as f64;
    let unlocated = runs
        .iter()
        .skip(1)
        .filter_map(|run| run.points.first().copied())
        .filter(|&(_, r)| {
            !folds.iter().any(|p| (p.r - r).abs() <= tol)
                && !hopf.iter().any(|h| (h.r - r).abs() <= tol)
        })
        .collect();
    Ok(BranchDiagram {
        kappa,
        r_max,
        runs,
        folds,
        hopf,
        unlocated,
    })
}

#[cfg(test)]
mod tests {
    use super::super::tests::{hopf_drive, paper};
    use super::*;
    use crate::branch::fold_loads;
    use crate::hopf::eigenvalues;

    /// The largest real part of the Jacobian's eigenvalues at r, straight from the eigenvalues.
    fn max_re(cl: &ClosedLoop, r: f64) -> f64 {
        eigenvalues(&cl.jacobian(r))
            .unwrap()
            .iter()
            .map(|z| z.re)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Every sample lies on r* = f(κ, r), runs join end to start, r increases, and each run's
    /// stability is that of the eigenvalues at its interior samples.
    fn check_runs(cl: &ClosedLoop, d: &BranchDiagram) {
        for (k, run) in d.runs.iter().enumerate() {
            for &(r_star, r) in &run.points {
                assert_eq!(r_star, f(cl.kappa, r));
            }
            assert!(run.points.windows(2).all(|w| w[1].1 > w[0].1));
            if k > 0 {
                assert_eq!(run.points[0], *d.runs[k - 1].points.last().unwrap());
                assert_ne!(run.stable, d.runs[k - 1].stable, "runs alternate");
            }
            let n = run.points.len();
            if n > 2 {
                for &(_, r) in &run.points[1..n - 1] {
                    let m = max_re(cl, r);
                    if m.abs() > 1e-6 {
                        assert_eq!(run.stable, m < 0.0, "r = {r}: max Re λ = {m}");
                    }
                }
            }
        }
    }

    #[test]
    fn kappa_4_has_two_folds_where_fold_loads_puts_them_and_an_unstable_middle() {
        let cl = paper(4.0);
        let d = branch_diagram(&cl, 3.0, 600).unwrap();
        check_runs(&cl, &d);
        let (down, up) = fold_loads(4.0).unwrap();
        let (r1, r2) = fold_currents(4.0).unwrap();
        assert_eq!(d.folds.len(), 2);
        assert_eq!((d.folds[0].kind, d.folds[0].r), (FoldKind::Upper, r1));
        assert_eq!((d.folds[1].kind, d.folds[1].r), (FoldKind::Lower, r2));
        assert!((d.folds[0].r_star - up).abs() < 1e-15);
        assert!((d.folds[1].r_star - down).abs() < 1e-15);
        assert_eq!(d.folds[0].load_nm, cl.load_for_r_star(up));
        // The paper's drive at κ = 4: the folds at 2.750 and 2.385 N·m (the fig4 scenario).
        assert_eq!(format!("{:.3}", d.folds[0].load_nm), "2.750");
        assert_eq!(format!("{:.3}", d.folds[1].load_nm), "2.385");
        // Stable, unstable between the folds, stable: the runs change exactly at r1 and r2.
        let stable: Vec<bool> = d.runs.iter().map(|r| r.stable).collect();
        assert_eq!(stable, [true, false, true]);
        assert_eq!(d.runs[1].points[0].1, r1);
        assert_eq!(d.runs[2].points[0].1, r2);
        assert!(d.hopf.is_empty() && d.unlocated.is_empty());
        // Every sample is in a run: 1 + samples + 2 folds, plus the two shared boundaries.
        let total: usize = d.runs.iter().map(|r| r.points.len()).sum();
        assert_eq!(total, 1 + 600 + 2 + 2);
        assert_eq!(d.r_star_max(), f(4.0, 3.0));
    }

    #[test]
    fn below_kappa_3_the_branch_is_one_stable_run_without_folds() {
        let cl = paper(0.5);
        let d = branch_diagram(&cl, 2.0, 200).unwrap();
        check_runs(&cl, &d);
        assert_eq!(d.runs.len(), 1);
        assert!(d.runs[0].stable && d.folds.is_empty() && d.hopf.is_empty());
        // A fold beyond r_max is left out.
        let (r1, _) = fold_currents(4.0).unwrap();
        let short =
            branch_diagram(&paper(4.0), 0.5 * (r1 + fold_currents(4.0).unwrap().1), 200).unwrap();
        assert_eq!(short.folds.len(), 1);
        assert_eq!(short.folds[0].kind, FoldKind::Upper);
    }

    #[test]
    fn hopf_points_split_the_runs() {
        let cl = hopf_drive(6.0);
        let d = branch_diagram(&cl, 3.0, 600).unwrap();
        check_runs(&cl, &d);
        assert_eq!(d.hopf, hopf_points(&cl, 3.0, HOPF_SCAN_INTERVALS).unwrap());
        assert!(!d.hopf.is_empty());
        // Each stability-changing Hopf point is where a run starts.
        for h in d.hopf.iter().filter(|h| h.changes_stability) {
            assert!(
                d.runs.iter().skip(1).any(|run| run.points[0].1 == h.r),
                "Hopf point at r = {} starts no run",
                h.r
            );
            assert!(max_re(&cl, h.r).abs() < 1e-6);
        }
    }

    /// Every stability change is a fold, a located Hopf point or listed as unlocated (the Hopf
    /// scan misses the crossing just past the lower fold for this drive at κ = 20).
    #[test]
    fn every_stability_change_is_explained() {
        for cl in [hopf_drive(20.0), hopf_drive(6.0), paper(4.0), paper(8.0)] {
            let d = branch_diagram(&cl, 3.0, 2000).unwrap();
            check_runs(&cl, &d);
            let tol = 3.0 * 3.0 / 2000.0;
            for run in d.runs.iter().skip(1) {
                let (r_star, r) = run.points[0];
                let explained = d.folds.iter().any(|p| (p.r - r).abs() <= tol)
                    || d.hopf.iter().any(|h| (h.r - r).abs() <= tol)
                    || d.unlocated.contains(&(r_star, r));
                assert!(explained, "κ = {}: change at r = {r}", cl.kappa);
            }
        }
        let cl = hopf_drive(20.0);
        let (_, r2) = fold_currents(20.0).unwrap();
        assert!(max_re(&cl, r2 * 1.001) > 0.0 && max_re(&cl, 1.1) < 0.0);
        let d = branch_diagram(&cl, 3.0, 2000).unwrap();
        let located = d.hopf.iter().any(|h| h.r > r2 && h.r < 1.1);
        let unlocated = d.unlocated.iter().any(|&(_, r)| r > r2 && r < 1.1);
        assert!(located != unlocated, "{:?} {:?}", d.hopf, d.unlocated);
    }

    #[test]
    fn bad_input_is_an_error() {
        for r_max in [0.0, -1.0, f64::NAN] {
            assert!(branch_diagram(&paper(4.0), r_max, 100).is_err());
        }
        assert!(branch_diagram(&paper(4.0), 1.0, 0).is_err());
        assert!(branch_diagram(&paper(f64::NAN), 1.0, 100).is_err());
    }
}
