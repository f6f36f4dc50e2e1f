//! The Hopf points of the equilibrium branch over a range of κ, in the (κ, T_m) plane: for each κ
//! the branch is scanned by [`hopf_points`] up to the current where its load reaches the upper
//! end of the load range. Only the crossings [`hopf_points`] locates are found: it can miss one
//! whose scan interval also holds a sign change of the coefficient a3 (seen just past the lower
//! fold).

use super::HOPF_SCAN_INTERVALS;
use super::{check_kappa_range, geomspace};
use crate::branch::{equilibrium_currents, fold_currents, fold_loads};
use crate::closed_loop::ClosedLoop;
use crate::error::TheoryError;
use crate::hopf::{hopf_points, HopfPoint};

/// The Hopf points over a κ range.
#[derive(Debug, Clone, PartialEq)]
pub struct HopfLocus {
    /// The κ values scanned, log-spaced.
    pub kappas: Vec<f64>,
    /// The Hopf points with T_m ≤ the upper end of the load range, by κ and then by r.
    pub points: Vec<HopfPoint>,
    /// The largest distance (N·m) of a Hopf point's load from the lower fold at its κ; `None`
    /// if no Hopf point has a fold (κ ≤ 3) or there is no Hopf point.
    pub fold_gap_nm: Option<f64>,
}

/// The upper end of the r scan for `cl` so that the branch's load reaches `r_star_max`: the
/// largest root of (38) at that load, and at least 1.5 × the lower-fold current r2 (as in
/// [`crate::predict()`]).
pub fn hopf_scan_r_max(cl: &ClosedLoop, r_star_max: f64) -> f64 {
    equilibrium_currents(cl.kappa, r_star_max)
        .as_slice()
        .last()
        .copied()
        .unwrap_or(1.0)
        .max(fold_currents(cl.kappa).map_or(0.0, |(_, r2)| 1.5 * r2))
}

/// The Hopf points of the branch of `cl` (whose κ is not used) for `n` log-spaced κ in
/// `kappa_range`, with loads up to `load_max_nm`. An error for a κ range that is not finite with
/// `0 < low < high`, n = 0, a `load_max_nm` not above the zero-torque load `−(c3/c4) w_ref`, or a
/// Hopf scan that is not computable.
pub fn hopf_locus(
    cl: &ClosedLoop,
    kappa_range: (f64, f64),
    load_max_nm: f64,
    n: usize,
) -> Result<HopfLocus, TheoryError> {
    ClosedLoop { kappa: 1.0, ..*cl }.validate()?;
    check_kappa_range(kappa_range, n)?;
    let r_star_max = cl.r_star_for_load(load_max_nm);
    if !(load_max_nm.is_finite() && r_star_max > 0.0) {
        return Err(TheoryError::OutOfDomain {
            what: "the upper end of the load range",
            value: load_max_nm,
            domain: "finite and above the zero-torque load −(c3/c4) w_ref",
        });
    }
    let kappas = geomspace(kappa_range.0, kappa_range.1, n);
    let mut points: Vec<HopfPoint> = Vec::new();
    for &kappa in &kappas {
        let at = ClosedLoop { kappa, ..*cl };
        points.extend(
            hopf_points(&at, hopf_scan_r_max(&at, r_star_max), HOPF_SCAN_INTERVALS)?
                .into_iter()
                .filter(|h| h.load_nm <= load_max_nm),
        );
    }
    let fold_gap_nm = points
        .iter()
        .filter_map(|h| {
            let (down, _) = fold_loads(h.kappa)?;
            let at = ClosedLoop {
                kappa: h.kappa,
                ..*cl
            };
            Some((h.load_nm - at.load_for_r_star(down)).abs())
        })
        .reduce(f64::max);
    Ok(HopfLocus {
        kappas,
        points,
        fold_gap_nm,
    })
}

#[cfg(test)]
mod tests {
    use super::super::tests::{hopf_drive, paper};
    use super::*;
    use crate::branch::f;
    use crate::hopf::eigenvalues;

    #[test]
    fn every_point_is_a_complex_pair_on_the_imaginary_axis() {
        let cl = hopf_drive(1.0);
        let locus = hopf_locus(&cl, (3.2, 20.0), 3.0, 25).unwrap();
        assert_eq!(locus.kappas.len(), 25);
        assert!(!locus.points.is_empty());
        for h in &locus.points {
            assert!(locus.kappas.contains(&h.kappa));
            assert!(h.load_nm <= 3.0);
            let at = ClosedLoop {
                kappa: h.kappa,
                ..cl
            };
            assert_eq!(h.r_star, f(h.kappa, h.r));
            assert!((h.load_nm - at.load_for_r_star(h.r_star)).abs() < 1e-12);
            // The eigenvalues at the located current hold ±iω.
            let ev = eigenvalues(&at.jacobian(h.r)).unwrap();
            let scale = ev.iter().map(|z| z.norm()).fold(0.0, f64::max);
            for w in [h.omega, -h.omega] {
                let d = ev
                    .iter()
                    .map(|z| (z.re.powi(2) + (z.im - w).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min);
                assert!(d < 1e-6 * scale, "κ = {}: no eigenvalue near {w}i", h.kappa);
            }
        }
        // The same points as the per-κ scans, the loads capped.
        let k = locus.kappas[10];
        let at = ClosedLoop { kappa: k, ..cl };
        let want: Vec<HopfPoint> = hopf_points(
            &at,
            hopf_scan_r_max(&at, cl.r_star_for_load(3.0)),
            HOPF_SCAN_INTERVALS,
        )
        .unwrap()
        .into_iter()
        .filter(|h| h.load_nm <= 3.0)
        .collect();
        let got: Vec<HopfPoint> = locus
            .points
            .iter()
            .copied()
            .filter(|h| h.kappa == k)
            .collect();
        assert_eq!(got, want);
        // The gap to the lower fold is the largest over the points.
        let gap = locus
            .points
            .iter()
            .filter_map(|h| {
                let (down, _) = fold_loads(h.kappa)?;
                Some(
                    (h.load_nm
                        - ClosedLoop {
                            kappa: h.kappa,
                            ..cl
                        }
                        .load_for_r_star(down))
                    .abs(),
                )
            })
            .fold(0.0, f64::max);
        assert_eq!(locus.fold_gap_nm, Some(gap));
    }

    #[test]
    fn the_scan_reaches_the_load_and_past_the_lower_fold() {
        let cl = paper(4.0);
        let r_star = cl.r_star_for_load(8.0);
        let r = hopf_scan_r_max(&cl, r_star);
        assert!(f(4.0, r) >= r_star * (1.0 - 1e-12));
        assert!(r >= 1.5 * fold_currents(4.0).unwrap().1);
    }

    #[test]
    fn no_hopf_point_near_exact_tuning_and_bad_input_is_an_error() {
        let locus = hopf_locus(&paper(1.0), (0.5, 2.5), 5.0, 10).unwrap();
        assert!(locus.points.is_empty() && locus.fold_gap_nm.is_none());
        let cl = paper(1.0);
        assert!(hopf_locus(&cl, (1.0, 5.0), -1.0, 10).is_err());
        assert!(hopf_locus(&cl, (1.0, 5.0), f64::NAN, 10).is_err());
        assert!(hopf_locus(&cl, (1.0, 5.0), 3.0, 0).is_err());
        assert!(hopf_locus(&cl, (5.0, 1.0), 3.0, 10).is_err());
    }
}
