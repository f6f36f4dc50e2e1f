//! The data of the rig's theory figures, as plain numbers: what `rig plot` draws, computed here
//! from the closed forms of this crate and tested here against them, so that drawing does no
//! theory and a figure's content is checked as numbers, not read back out of an SVG.
//!
//! - [`fold_locus()`]: the fold curves r*_up(κ), r*_down(κ) of the paper's Fig. 1, with the cusp
//!   and the large-κ asymptotes.
//! - [`branch_diagram()`]: the equilibrium branch r ↦ r* = f(κ, r) of Fig. 2 in runs of equal local
//!   stability, its folds, its Hopf points and any stability change at neither.
//! - [`certified_region()`]: the (κ, T_m) grid of cells where Theorem 1 certifies global stability.
//! - [`hopf_locus()`]: the Hopf points of the branch over a range of κ, in the (κ, T_m) plane.
//!
//! Sampling densities are arguments: they are choices of the figure, not of the theory.

pub mod branch_diagram;
pub mod certified_region;
pub mod fold_locus;
pub mod hopf_locus;

pub use branch_diagram::{branch_diagram, BranchDiagram, BranchFold, FoldKind, StabilityRun};
pub use certified_region::{certified_region, CellRun, CertifiedRegion};
pub use fold_locus::{fold_locus, FoldLocus, FoldPoint};
pub use hopf_locus::{hopf_locus, hopf_scan_r_max, HopfLocus};

use super::error::TheoryError;

/// Scan intervals of each Hopf search along a branch (as in [`crate::predict()`]).
pub const HOPF_SCAN_INTERVALS: usize = 4000;

/// `n` points from `a` to `b` inclusive, geometrically spaced (`a`, `b` > 0); `[a]` for n ≤ 1.
pub fn geomspace(a: f64, b: f64, n: usize) -> Vec<f64> {
    if n <= 1 {
        return vec![a];
    }
    let (la, lb) = (a.ln(), b.ln());
    (0..n)
        .map(|i| (la + (lb - la) * i as f64 / (n - 1) as f64).exp())
        .collect()
}

/// Checks a κ range for a log-spaced grid (finite, `0 < low < high`) and a grid size `n ≥ 1`.
fn check_kappa_range((k0, k1): (f64, f64), n: usize) -> Result<(), TheoryError> {
    super::error::finite("the low end of the κ range", k0)?;
    super::error::finite("the high end of the κ range", k1)?;
    if k0 <= 0.0 {
        return Err(TheoryError::OutOfDomain {
            what: "the low end of the κ range",
            value: k0,
            domain: "κ > 0",
        });
    }
    if k1 <= k0 {
        return Err(TheoryError::OutOfDomain {
            what: "the high end of the κ range",
            value: k1,
            domain: "above the low end",
        });
    }
    if n == 0 {
        return Err(TheoryError::OutOfDomain {
            what: "the grid size n",
            value: 0.0,
            domain: "n ≥ 1",
        });
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) use crate::examples::{hopf_drive, paper};

    #[test]
    fn geomspace_spans_the_range_at_a_constant_ratio() {
        let g = geomspace(0.1, 10.0, 5);
        assert_eq!(g.len(), 5);
        assert!((g[0] - 0.1).abs() < 1e-15 && (g[4] - 10.0).abs() < 1e-12);
        for w in g.windows(2) {
            assert!((w[1] / w[0] - 10f64.sqrt()).abs() < 1e-12, "{g:?}");
        }
        assert_eq!(geomspace(2.0, 5.0, 1), vec![2.0]);
    }

    #[test]
    fn kappa_ranges_are_checked() {
        assert!(check_kappa_range((0.5, 2.0), 3).is_ok());
        for (r, n) in [
            ((0.0, 2.0), 3),
            ((2.0, 1.0), 3),
            ((f64::NAN, 2.0), 3),
            ((0.5, f64::INFINITY), 3),
            ((0.5, 2.0), 0),
        ] {
            assert!(check_kappa_range(r, n).is_err(), "{r:?} {n}");
        }
    }
}
