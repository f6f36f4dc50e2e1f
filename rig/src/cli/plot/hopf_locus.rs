//! The Hopf points of the branch in the (κ, T_m) plane. The points come from
//! [`ifoc_theory::figures::hopf_locus()`] and the fold curves from
//! [`ifoc_theory::figures::fold_locus`]; this file colours the points by kind and draws them.

use super::kit::*;
use ifoc_theory::closed_loop::ClosedLoop;
use ifoc_theory::figures;
use ifoc_theory::hopf::HopfPoint;
use plotters::coord::combinators::BindKeyPoints;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

pub(super) const HOPF_GAIN: RGBColor = RGBColor(148, 103, 189);
pub(super) const HOPF_SADDLE: RGBColor = RGBColor(140, 86, 75);

/// Hopf points of one kind: colour, legend label and (κ, T_m) positions.
type HopfGroup = (RGBColor, &'static str, Vec<(f64, f64)>);

/// The Hopf points of the branch for `n` log-spaced κ in `kappa_range`, in the (κ, T_m) plane
/// ([`ifoc_theory::figures::hopf_locus()`]): for each κ the branch is scanned by
/// [`ifoc_theory::hopf::hopf_points`] (4000 intervals) for r up to where its
/// load reaches `load_max_nm`, and the points with `T_m ≤ load_max_nm` are drawn, coloured by
/// whether stability is lost or regained as r rises. The fold curves are drawn for reference,
/// with a note of how close the Hopf loads are to the lower fold. `cl.kappa` is not used. Only
/// the crossings `hopf_points` locates are drawn: it can miss one whose scan interval also
/// holds a sign change of the coefficient a3 (seen just past the lower fold).
///
/// Returns whether any Hopf point was found; the plot is written either way, its title saying
/// "no Hopf point in range" when there is none. Needs `0 < kappa_range.0 < kappa_range.1`,
/// `n ≥ 1`, and `load_max_nm` above the zero-torque load `−(c3/c4) w_ref`.
pub fn hopf_locus(
    path: &Path,
    cl: &ClosedLoop,
    kappa_range: (f64, f64),
    load_max_nm: f64,
    n: usize,
) -> Result<bool, PlotError> {
    check_loop(path, &ClosedLoop { kappa: 1.0, ..*cl })?;
    check_kappa_range(path, kappa_range, n)?;
    let t0 = cl.load_for_r_star(0.0);
    if !(load_max_nm.is_finite() && cl.r_star_for_load(load_max_nm) > 0.0) {
        return Err(invalid(
            path,
            format!(
                "load_max_nm = {load_max_nm} must be finite and above the zero-torque load \
                 {t0:.4} N·m"
            ),
        ));
    }
    let data = figures::hopf_locus(cl, kappa_range, load_max_nm, n)
        .map_err(|e| invalid(path, e.to_string()))?;
    let points = &data.points;
    let found = !points.is_empty();
    let pad = 0.03 * (load_max_nm - t0);
    let (y0, y1) = (t0 - pad, load_max_nm + pad);
    let (k0, k1) = kappa_range;
    let locus = figures::fold_locus(k0, k1, LOCUS_SAMPLES);
    let (up, down) = fold_curves_nm(cl, &locus, kappa_range, (y0, y1));
    let caption = if found {
        format!("Hopf points on the branch — {}", drive_label(cl))
    } else {
        format!("no Hopf point in range — {}", drive_label(cl))
    };
    // Crossings that change stability, by direction, and those on the unstable middle branch.
    type Kind = fn(&HopfPoint) -> bool;
    let kinds: [(Kind, RGBColor, &'static str); 3] = [
        (
            |h| h.changes_stability && h.pair_enters_rhp_with_rising_r,
            HOPF_LOSE,
            "Hopf point, stability lost as r rises",
        ),
        (
            |h| h.changes_stability && !h.pair_enters_rhp_with_rising_r,
            HOPF_GAIN,
            "Hopf point, stability regained as r rises",
        ),
        (
            |h| !h.changes_stability,
            HOPF_SADDLE,
            "complex pair crossing on an unstable equilibrium",
        ),
    ];
    let groups: Vec<HopfGroup> = kinds
        .into_iter()
        .map(|(kind, colour, label)| {
            let pts = points
                .iter()
                .filter(|h| kind(h))
                .map(|h| (h.kappa, h.load_nm))
                .collect();
            (colour, label, pts)
        })
        .collect();

    // How far the Hopf loads are from the lower fold at the same κ (they hug it).
    let fold_gap = data.fold_gap_nm;
    let mut legend = Legend::default();
    for (colour, label, pts) in &groups {
        if !pts.is_empty() {
            legend.add(Swatch::Dot(*colour), *label);
        }
    }
    legend_folds(&mut legend, &up, &down);
    let ticks = log_ticks(k0, k1);

    render(path, &legend, |root| {
        let mut chart = Frame::new(&caption, KAPPA_DESC, LOAD_DESC).chart(
            root,
            (k0..k1).log_scale().with_key_points(ticks),
            y0..y1,
        )?;
        draw_fold_pieces(&mut chart, &up, &down)?;
        for (colour, _, pts) in &groups {
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, upx(4), colour.filled())))?;
        }
        if let Some(gap) = fold_gap {
            chart.draw_series(std::iter::once(
                EmptyElement::at((k0, y1))
                    + Text::new(
                        format!("Hopf loads within {gap:.1e} N·m of the lower fold"),
                        (px(8), px(6)),
                        font(NOTE_SIZE)
                            .color(&BLACK)
                            .pos(Pos::new(HPos::Left, VPos::Top)),
                    ),
            ))?;
        }
        if !found {
            chart.draw_series(std::iter::once(Text::new(
                format!("no Hopf point for T_m ≤ {} N·m", num(load_max_nm)),
                ((k0 * k1).sqrt(), y0 + 0.5 * (y1 - y0)),
                font(NOTE_SIZE + 3)
                    .color(&BLACK)
                    .pos(Pos::new(HPos::Center, VPos::Center)),
            )))?;
        }
        Ok(())
    })?;
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;

    /// Hopf points drawn: filled circles of radius 4 px (the legend's dots have radius 5 px).
    fn dots(svg: &str) -> usize {
        let r = format!("r=\"{}\"", upx(4));
        svg.split('<')
            .filter(|e| e.starts_with("circle") && e.contains(&r))
            .count()
    }

    #[test]
    fn hopf_locus_draws_every_point_and_reports_whether_there_are_any() {
        let dir = tmp_dir("hopf");
        let with = dir.join("with.svg");
        let cl = hopf_drive(1.0);
        assert!(hopf_locus(&with, &cl, (3.2, 20.0), 3.0, 25).unwrap());
        let svg = read_svg(&with);
        assert_has(
            &svg,
            &[
                KAPPA_DESC,
                LOAD_DESC,
                "Hopf points on the branch",
                "Hopf point, stability",
                "upper fold T_m",
                "u2⁰ = 2.5 A",
                "of the lower fold",
            ],
        );
        assert!(!svg.contains("no Hopf point"));
        let data = figures::hopf_locus(&cl, (3.2, 20.0), 3.0, 25).unwrap();
        assert!(!data.points.is_empty());
        assert_eq!(dots(&svg), data.points.len());

        let without = dir.join("without.svg");
        assert!(!hopf_locus(&without, &paper(1.0), (0.5, 2.5), 5.0, 10).unwrap());
        let svg = read_svg(&without);
        assert_has(&svg, &["no Hopf point in range", LOAD_DESC]);
        assert!(!svg.contains("Hopf point, stability"));
        assert_eq!(dots(&svg), 0);

        let bad = dir.join("bad.svg");
        assert!(hopf_locus(&bad, &paper(1.0), (1.0, 5.0), -1.0, 10).is_err());
        assert!(hopf_locus(&bad, &paper(1.0), (1.0, 5.0), f64::NAN, 10).is_err());
        assert!(hopf_locus(&bad, &paper(1.0), (1.0, 5.0), 3.0, 0).is_err());
        assert!(!bad.exists());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
