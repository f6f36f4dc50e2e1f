//! The fold locus (the paper's Fig. 1): for each κ > 3 the loads r*_down = f(r2) and
//! r*_up = f(r1) of the two folds ([`fold_loads`]), between which the load has three equilibria.
//! Both curves start at the cusp (κ = 3, r* = √3/3), where they have a square-root singularity,
//! and tend to r*_up → 0.5 and r*_down → 0 as κ grows.

use crate::branch::fold_loads;

/// One sample of the fold locus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoldPoint {
    /// Degree of tuning κ.
    pub kappa: f64,
    /// Normalised load of the lower fold f(r2): the jump down on a falling load.
    pub r_star_down: f64,
    /// Normalised load of the upper fold f(r1): the jump up on a rising load.
    pub r_star_up: f64,
}

/// The fold locus over a κ range.
#[derive(Debug, Clone, PartialEq)]
pub struct FoldLocus {
    /// Samples by increasing κ (only κ ≥ 3), the first at the cusp if the range reaches down to
    /// κ = 3; empty if the range holds no κ > 3.
    pub points: Vec<FoldPoint>,
    /// The cusp κ = 3, r*_down = r*_up = √3/3, where the two folds meet.
    pub cusp: FoldPoint,
    /// The large-κ asymptotes `[lim r*_up, lim r*_down] = [0.5, 0]`.
    pub asymptotes: [f64; 2],
}

/// The fold locus for κ in `[kappa_lo, kappa_hi]` (only κ ≥ 3 kept) with `n + 1` samples,
/// spaced quadratically from the lower end (κ = max(kappa_lo, 3) + (kappa_hi − that)·s², s = i/n)
/// so that they are dense near the cusp. A sample at κ = 3 is the cusp itself.
pub fn fold_locus(kappa_lo: f64, kappa_hi: f64, n: usize) -> FoldLocus {
    let cusp_r = 3f64.sqrt() / 3.0;
    let cusp = FoldPoint {
        kappa: 3.0,
        r_star_down: cusp_r,
        r_star_up: cusp_r,
    };
    let a = kappa_lo.max(3.0);
    let points = if kappa_hi > a && n > 0 {
        (0..=n)
            .filter_map(|i| {
                let s = i as f64 / n as f64;
                let kappa = a + (kappa_hi - a) * s * s;
                if kappa <= 3.0 {
                    Some(cusp)
                } else {
                    fold_loads(kappa).map(|(down, up)| FoldPoint {
                        kappa,
                        r_star_down: down,
                        r_star_up: up,
                    })
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    FoldLocus {
        points,
        cusp,
        asymptotes: [0.5, 0.0],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::branch::equilibrium_currents;

    /// The discriminant of the cubic (38), `κ r³ − r* κ² r² + κ r − r* = 0`, relative to the
    /// size of its terms: zero where two roots merge (a fold), positive with three real roots,
    /// negative with one. Computed from the coefficients alone, not from the fold formulas.
    fn discriminant(kappa: f64, r_star: f64) -> f64 {
        let (a, b, c, d) = (kappa, -r_star * kappa * kappa, kappa, -r_star);
        let terms = [
            18.0 * a * b * c * d,
            -4.0 * b * b * b * d,
            b * b * c * c,
            -4.0 * a * c * c * c,
            -27.0 * a * a * d * d,
        ];
        terms.iter().sum::<f64>() / terms.iter().map(|t| t.abs()).sum::<f64>()
    }

    #[test]
    fn every_point_is_a_fold_of_the_cubic() {
        let locus = fold_locus(3.0, 40.0, 300);
        assert_eq!(locus.points.len(), 301);
        for p in &locus.points[1..] {
            for r_star in [p.r_star_down, p.r_star_up] {
                let d = discriminant(p.kappa, r_star);
                assert!(
                    d.abs() < 1e-9,
                    "κ = {}: discriminant {d} at r* = {r_star}",
                    p.kappa
                );
            }
            // Three equilibria strictly between the folds, one just outside.
            let mid = 0.5 * (p.r_star_down + p.r_star_up);
            assert!(discriminant(p.kappa, mid) > 0.0, "κ = {}", p.kappa);
            assert_eq!(equilibrium_currents(p.kappa, mid).as_slice().len(), 3);
            let width = p.r_star_up - p.r_star_down;
            for outside in [p.r_star_up + 0.1 * width, p.r_star_down - 0.1 * width] {
                assert!(discriminant(p.kappa, outside) < 0.0, "κ = {}", p.kappa);
                assert_eq!(equilibrium_currents(p.kappa, outside).as_slice().len(), 1);
            }
        }
    }

    #[test]
    fn the_locus_starts_at_the_cusp_and_both_curves_fall_towards_the_asymptotes() {
        let locus = fold_locus(3.0, 20.0, 200);
        let cusp = 3f64.sqrt() / 3.0;
        assert_eq!(locus.points[0], locus.cusp);
        assert_eq!((locus.cusp.kappa, locus.cusp.r_star_up), (3.0, cusp));
        // Just past the cusp both folds are near √3/3 (the cubic has a triple root there).
        let near = fold_locus(3.0 + 1e-8, 3.0 + 2e-8, 1).points[0];
        assert!((near.r_star_down - cusp).abs() < 1e-3 && (near.r_star_up - cusp).abs() < 1e-3);
        let last = locus.points.last().unwrap();
        assert_eq!(
            (last.kappa, (last.r_star_down, last.r_star_up)),
            (20.0, fold_loads(20.0).unwrap())
        );
        for w in locus.points.windows(2) {
            assert!(w[1].kappa > w[0].kappa, "κ increasing");
            assert!(w[1].r_star_down < w[0].r_star_down, "the lower fold falls");
            assert!(
                w[1].r_star_up <= w[0].r_star_up + 1e-12,
                "the upper fold falls"
            );
            assert!(w[1].r_star_down < w[1].r_star_up, "lower below upper");
        }
        // Samples are dense near the cusp: the first step is far shorter than the last.
        let p = &locus.points;
        assert!(p[1].kappa - p[0].kappa < 0.01 * (p[200].kappa - p[199].kappa));
        // Large κ: r*_up → 0.5, r*_down → 0.
        let far = fold_locus(1e5, 1e6, 1).points[1];
        assert!(
            (far.r_star_up - locus.asymptotes[0]).abs() < 1e-3,
            "{far:?}"
        );
        assert!(
            (far.r_star_down - locus.asymptotes[1]).abs() < 1e-3,
            "{far:?}"
        );
    }

    #[test]
    fn ranges_without_folds_give_no_points() {
        assert!(fold_locus(1.0, 2.5, 10).points.is_empty());
        assert!(fold_locus(1.0, 3.0, 10).points.is_empty());
        assert!(fold_locus(3.0, 5.0, 0).points.is_empty());
        let l = fold_locus(4.0, 5.0, 10);
        assert_eq!(l.points[0].kappa, 4.0);
        assert_eq!(l.points.len(), 11);
        // A range from below 3 starts at the cusp.
        assert_eq!(fold_locus(0.5, 5.0, 10).points[0], l.cusp);
    }
}
