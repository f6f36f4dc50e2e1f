//! Where Theorem 1 certifies global stability in the (κ, T_m) plane: an n × n grid of cells, κ
//! log-spaced and T_m linear, each certified where [`certified`] holds at its centre (a unique
//! equilibrium at which Q(m) ≻ 0 for some m > 0).

use super::{check_kappa_range, geomspace};
use crate::closed_loop::ClosedLoop;
use crate::error::{finite, TheoryError};
use crate::predict::certified;

/// The certified cells of a (κ, T_m) grid.
#[derive(Debug, Clone, PartialEq)]
pub struct CertifiedRegion {
    /// The n + 1 cell edges in κ, geometrically spaced.
    pub kappa_edges: Vec<f64>,
    /// The n + 1 cell edges in T_m (N·m), evenly spaced.
    pub load_edges_nm: Vec<f64>,
    /// `certified[i * n + j]`: the cell of κ column i and load row j.
    certified: Vec<bool>,
    /// How many cells are certified.
    pub count: usize,
}

/// A vertical run of certified cells: κ column `kappa_cell`, load rows `load_start..load_end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellRun {
    /// The κ column.
    pub kappa_cell: usize,
    /// First certified load row.
    pub load_start: usize,
    /// One past the last certified load row.
    pub load_end: usize,
}

impl CertifiedRegion {
    /// Cells per axis.
    pub fn n(&self) -> usize {
        self.kappa_edges.len() - 1
    }

    /// The centre `(κ, T_m)` of cell (i, j): κ geometric, T_m arithmetic mean of the edges.
    pub fn centre(&self, i: usize, j: usize) -> (f64, f64) {
        (
            (self.kappa_edges[i] * self.kappa_edges[i + 1]).sqrt(),
            0.5 * (self.load_edges_nm[j] + self.load_edges_nm[j + 1]),
        )
    }

    /// Whether cell (i, j) is certified.
    pub fn is_certified(&self, i: usize, j: usize) -> bool {
        self.certified[i * self.n() + j]
    }

    /// The certified cells as vertical runs, by column and then by load.
    pub fn runs(&self) -> Vec<CellRun> {
        let n = self.n();
        let mut out = Vec::new();
        for i in 0..n {
            let mut start: Option<usize> = None;
            for j in 0..=n {
                match (j < n && self.is_certified(i, j), start) {
                    (true, None) => start = Some(j),
                    (false, Some(s)) => {
                        out.push(CellRun {
                            kappa_cell: i,
                            load_start: s,
                            load_end: j,
                        });
                        start = None;
                    }
                    _ => {}
                }
            }
        }
        out
    }
}

/// The certified region of `cl` (whose κ is not used) on an `n × n` grid over `kappa_range`
/// (log-spaced, `0 < low < high`) and `load_range_nm` (linear, `low < high`). An error for a range
/// that is not finite or not increasing, n = 0, or a loop that does not validate at κ = 1.
pub fn certified_region(
    cl: &ClosedLoop,
    kappa_range: (f64, f64),
    load_range_nm: (f64, f64),
    n: usize,
) -> Result<CertifiedRegion, TheoryError> {
    ClosedLoop { kappa: 1.0, ..*cl }.validate()?;
    check_kappa_range(kappa_range, n)?;
    let (t0, t1) = load_range_nm;
    finite("the low end of the load range", t0)?;
    finite("the high end of the load range", t1)?;
    if t1 <= t0 {
        return Err(TheoryError::OutOfDomain {
            what: "the high end of the load range",
            value: t1,
            domain: "above the low end",
        });
    }
    let mut region = CertifiedRegion {
        kappa_edges: geomspace(kappa_range.0, kappa_range.1, n + 1),
        load_edges_nm: (0..=n)
            .map(|j| t0 + (t1 - t0) * j as f64 / n as f64)
            .collect(),
        certified: Vec::with_capacity(n * n),
        count: 0,
    };
    for i in 0..n {
        for j in 0..n {
            let (kappa, t_m) = region.centre(i, j);
            let at = ClosedLoop { kappa, ..*cl };
            region
                .certified
                .push(certified(&at, cl.r_star_for_load(t_m)));
        }
    }
    region.count = region.certified.iter().filter(|&&c| c).count();
    Ok(region)
}

#[cfg(test)]
mod tests {
    use super::super::tests::paper;
    use super::*;
    use crate::branch::equilibrium_currents;
    use crate::lyapunov::{min_eigenvalue, LyapunovTerms};

    /// Theorem 1 evaluated directly at one point: a unique equilibrium, and some m > 0 on a
    /// dense log grid at which Q(m) is positive definite by its smallest eigenvalue.
    fn direct(cl: &ClosedLoop, t_m: f64) -> bool {
        let roots = equilibrium_currents(cl.kappa, cl.r_star_for_load(t_m));
        let [r] = roots.as_slice() else {
            return false;
        };
        let terms = LyapunovTerms::new(cl, *r);
        (0..=1200).any(|k| {
            let m = 10f64.powf(-6.0 + 12.0 * k as f64 / 1200.0);
            let q = terms.q(m);
            let scale = q.iter().map(|v| v.abs()).fold(0.0, f64::max);
            min_eigenvalue(&q).is_some_and(|e| e > 1e-12 * scale)
        })
    }

    #[test]
    fn the_grid_agrees_with_a_direct_evaluation_of_theorem_1() {
        let cl = paper(1.0);
        let n = 16;
        let region = certified_region(&cl, (0.3, 30.0), (-1.0, 8.0), n).unwrap();
        assert_eq!(region.n(), n);
        let (mut agree, mut yes) = (0, 0);
        for i in 0..n {
            for j in 0..n {
                let (kappa, t_m) = region.centre(i, j);
                let at = ClosedLoop { kappa, ..cl };
                let want = direct(&at, t_m);
                // The m grid can miss a very narrow interval, never find one that is not there.
                if want {
                    assert!(region.is_certified(i, j), "κ = {kappa}, T_m = {t_m}");
                }
                agree += usize::from(want == region.is_certified(i, j));
                yes += usize::from(want);
            }
        }
        assert!(yes > 0 && yes < n * n, "{yes}");
        assert!(agree >= n * n - 2, "{agree} of {}", n * n);
        let count = (0..n)
            .flat_map(|i| (0..n).map(move |j| (i, j)))
            .filter(|&(i, j)| region.is_certified(i, j))
            .count();
        assert_eq!(region.count, count);
    }

    #[test]
    fn the_grid_is_the_certificate_at_the_cell_centres() {
        let cl = paper(1.0);
        let n = 30;
        let region = certified_region(&cl, (0.3, 30.0), (-1.0, 8.0), n).unwrap();
        let k = geomspace(0.3, 30.0, n + 1);
        assert_eq!(region.kappa_edges, k);
        assert_eq!(region.load_edges_nm[0], -1.0);
        assert_eq!(region.load_edges_nm[n], 8.0);
        let mut want = 0;
        for i in 0..n {
            let at = ClosedLoop {
                kappa: (k[i] * k[i + 1]).sqrt(),
                ..cl
            };
            for j in 0..n {
                let t = -1.0 + 9.0 * (j as f64 + 0.5) / n as f64;
                let c = certified(&at, cl.r_star_for_load(t));
                assert_eq!(region.is_certified(i, j), c, "cell ({i}, {j})");
                want += usize::from(c);
            }
        }
        assert!(want > 0 && want < n * n, "{want}");
        assert_eq!(region.count, want);
        // κ = 1, exact tuning, is certified at every load of the range.
        let tuned = (0..n).find(|&i| k[i] <= 1.0 && 1.0 < k[i + 1]).unwrap();
        assert!((0..n).all(|j| region.is_certified(tuned, j)));
        // The runs cover exactly the certified cells.
        let runs = region.runs();
        let covered: usize = runs.iter().map(|r| r.load_end - r.load_start).sum();
        assert_eq!(covered, region.count);
        for r in &runs {
            assert!((r.load_start..r.load_end).all(|j| region.is_certified(r.kappa_cell, j)));
            if r.load_start > 0 {
                assert!(!region.is_certified(r.kappa_cell, r.load_start - 1));
            }
            if r.load_end < n {
                assert!(!region.is_certified(r.kappa_cell, r.load_end));
            }
        }
    }

    #[test]
    fn below_kappa_1_nothing_is_certified_and_bad_ranges_are_errors() {
        let cl = paper(1.0);
        let region = certified_region(&cl, (0.3, 0.6), (0.0, 5.0), 12).unwrap();
        assert_eq!(region.count, 0);
        assert!(region.runs().is_empty());
        for (k, t, n) in [
            ((0.0, 2.0), (0.0, 1.0), 5),
            ((2.0, 1.0), (0.0, 1.0), 5),
            ((0.5, 2.0), (1.0, 1.0), 5),
            ((0.5, 2.0), (0.0, f64::NAN), 5),
            ((0.5, 2.0), (0.0, 1.0), 0),
        ] {
            assert!(certified_region(&cl, k, t, n).is_err(), "{k:?} {t:?} {n}");
        }
    }
}
