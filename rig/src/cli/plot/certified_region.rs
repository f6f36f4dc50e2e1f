//! Where Theorem 1 certifies global stability in the (κ, T_m) plane. The grid of certified cells
//! comes from [`ifoc_theory::figures::certified_region()`] and the fold curves from
//! [`ifoc_theory::figures::fold_locus`]; this file fills the cells and draws the curves over them.

use super::kit::*;
use ifoc_theory::closed_loop::ClosedLoop;
use ifoc_theory::figures;
use plotters::coord::combinators::BindKeyPoints;
use plotters::prelude::*;
use std::path::Path;

pub(super) const CERTIFIED: RGBColor = RGBColor(44, 160, 44);
const CERTIFIED_ALPHA: f64 = 0.55;

/// The Theorem-1 certified region in the (κ, T_m) plane: an `n × n` grid, κ log-spaced over
/// `kappa_range` and T_m linear over `load_range_nm`, each cell filled where the certificate holds
/// at the cell's centre (a unique equilibrium at which Q(m) ≻ 0 for some m > 0), as computed by
/// [`ifoc_theory::figures::certified_region()`]. The fold curves (κ > 3) are
/// drawn over it in N·m, and κ = 1 (exact tuning) is marked. `cl.kappa` is not used.
///
/// Needs `0 < kappa_range.0 < kappa_range.1`, `load_range_nm.0 < load_range_nm.1` and `n ≥ 1`.
pub fn certified_region(
    path: &Path,
    cl: &ClosedLoop,
    kappa_range: (f64, f64),
    load_range_nm: (f64, f64),
    n: usize,
) -> Result<(), PlotError> {
    check_loop(path, &ClosedLoop { kappa: 1.0, ..*cl })?;
    check_kappa_range(path, kappa_range, n)?;
    let (t0, t1) = load_range_nm;
    if !finite_range(t0, t1) {
        return Err(invalid(
            path,
            format!("load range ({t0}, {t1}) N·m must be finite with low < high"),
        ));
    }
    let (k0, k1) = kappa_range;
    let region = figures::certified_region(cl, kappa_range, load_range_nm, n)
        .map_err(|e| invalid(path, e.to_string()))?;
    let count = region.count;
    // One rectangle per vertical run of certified cells.
    let (k, t) = (&region.kappa_edges, &region.load_edges_nm);
    let cells: Vec<[(f64, f64); 2]> = region
        .runs()
        .iter()
        .map(|run| {
            [
                (k[run.kappa_cell], t[run.load_start]),
                (k[run.kappa_cell + 1], t[run.load_end]),
            ]
        })
        .collect();
    let locus = figures::fold_locus(k0, k1, LOCUS_SAMPLES);
    let (up, down) = fold_curves_nm(cl, &locus, kappa_range, load_range_nm);
    let caption = if count == 0 {
        format!("Nothing certified by Theorem 1 — {}", drive_label(cl))
    } else {
        format!("Theorem 1 certified region — {}", drive_label(cl))
    };
    let tuned = k0 < 1.0 && 1.0 < k1;

    let mut legend = Legend::default();
    legend.add(
        Swatch::Fill(CERTIFIED, CERTIFIED_ALPHA),
        format!(
            "certified: unique equilibrium, Q(m) ≻ 0 ({count} of {} cells)",
            n * n
        ),
    );
    legend_folds(&mut legend, &up, &down);
    if tuned {
        legend.add(Swatch::Dashed(BLACK, 2), "κ = 1 (exact tuning)");
    }
    let ticks = log_ticks(k0, k1);

    render(path, &legend, |root| {
        let mut chart = Frame::new(&caption, KAPPA_DESC, LOAD_DESC).chart(
            root,
            (k0..k1).log_scale().with_key_points(ticks),
            t0..t1,
        )?;
        chart.draw_series(
            cells
                .iter()
                .map(|&c| Rectangle::new(c, CERTIFIED.mix(CERTIFIED_ALPHA).filled())),
        )?;
        draw_fold_pieces(&mut chart, &up, &down)?;
        if tuned {
            chart.draw_series(DashedLineSeries::new(
                [(1.0, t0), (1.0, t1)],
                upx(8),
                upx(6),
                pen(BLACK, 2),
            ))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;

    #[test]
    fn certified_region_fills_one_rectangle_per_run_of_certified_cells() {
        let dir = tmp_dir("cert");
        let path = dir.join("cert.svg");
        let cl = paper(1.0);
        let n = 30;
        certified_region(&path, &cl, (0.3, 30.0), (-1.0, 8.0), n).unwrap();
        let svg = read_svg(&path);
        let data = figures::certified_region(&cl, (0.3, 30.0), (-1.0, 8.0), n).unwrap();
        assert!(data.count > 0 && data.count < n * n, "{}", data.count);
        let legend = format!(
            "certified: unique equilibrium, Q(m) ≻ 0 ({} of {} cells)",
            data.count,
            n * n
        );
        assert_texts(&svg, &[&legend]);
        assert_has(
            &svg,
            &[
                KAPPA_DESC,
                LOAD_DESC,
                "Theorem 1 certified region",
                "κ = 1 (exact tuning)",
                "upper fold T_m",
                "lower fold T_m",
            ],
        );
        // The legend swatch and one rectangle per run.
        assert_eq!(filled(&svg, "rect", CERTIFIED), data.runs().len() + 1);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn certified_region_says_when_nothing_is_certified_and_rejects_bad_ranges() {
        let dir = tmp_dir("cert-none");
        let path = dir.join("none.svg");
        let cl = paper(1.0);
        // Below κ = 1 the certificate fails at every load for this motor.
        certified_region(&path, &cl, (0.3, 0.6), (0.0, 5.0), 12).unwrap();
        let svg = read_svg(&path);
        assert_has(
            &svg,
            &["Nothing certified by Theorem 1", "(0 of 144 cells)"],
        );
        assert_eq!(filled(&svg, "rect", CERTIFIED), 1, "only the legend swatch");
        // No fold curve for κ < 3, and no κ = 1 line outside the range.
        assert!(!svg.contains("upper fold") && !svg.contains("exact tuning"));

        let bad = dir.join("bad.svg");
        for (k, t, n) in [
            ((0.0, 2.0), (0.0, 1.0), 5),
            ((2.0, 1.0), (0.0, 1.0), 5),
            ((0.5, 2.0), (1.0, 1.0), 5),
            ((0.5, 2.0), (0.0, f64::NAN), 5),
            ((0.5, 2.0), (0.0, 1.0), 0),
        ] {
            let err = certified_region(&bad, &cl, k, t, n).unwrap_err();
            assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
        }
        assert!(!bad.exists());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
