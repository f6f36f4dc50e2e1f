//! The paper's Fig. 2: the equilibrium branch in the (r*, r) plane with its stability, folds and
//! Hopf points. The branch comes from [`ifoc_theory::figures::branch_diagram()`]; this file frames
//! it (widening the r* range so the annotations fit), draws the runs and writes the annotations.

use super::kit::*;
use ifoc_theory::closed_loop::ClosedLoop;
use ifoc_theory::figures::{self, FoldKind};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// Samples of the branch drawn.
const BRANCH_SAMPLES: usize = 2000;
const R_DESC: &str = "r = u3/u2⁰";

/// The paper's Fig. 2: the equilibrium branch in the (r*, r) plane, `r* = f(κ, r)` for r in
/// `(0, r_max]`, stable segments solid blue and unstable ones dashed red (by the eigenvalues of
/// the Jacobian (49)), the folds (κ > 3) marked and annotated with their load torques, and Hopf
/// points (4000 scan intervals) marked and annotated if there are any. A change of stability at
/// neither a fold nor a located Hopf point (a crossing the Hopf scan missed) is marked with a
/// cross. The top axis gives the load as T_m (N·m); the title gives κ and the drive. The data is
/// [`ifoc_theory::figures::branch_diagram()`] with 2000 samples.
///
/// `r_max` must be finite and > 0.
pub fn branch_diagram(path: &Path, cl: &ClosedLoop, r_max: f64) -> Result<(), PlotError> {
    check_loop(path, cl)?;
    if !(r_max.is_finite() && r_max > 0.0) {
        return Err(invalid(
            path,
            format!("r_max = {r_max} must be finite and > 0"),
        ));
    }
    let kappa = cl.kappa;
    let data = figures::branch_diagram(cl, r_max, BRANCH_SAMPLES)
        .map_err(|e| invalid(path, e.to_string()))?;
    let (runs, hopf, unlocated) = (&data.runs, &data.hopf, &data.unlocated);
    let fold_name = |kind| match kind {
        FoldKind::Upper => "upper fold",
        FoldKind::Lower => "lower fold",
    };

    // Annotations, two lines each: the upper fold's to its right, the lower fold's and the Hopf
    // points' to their left (the branch continues to the right of both). A fold's annotation
    // is kept with its position (r*, r).
    let fold_text: Vec<((f64, f64), [String; 2])> = data
        .folds
        .iter()
        .map(|p| {
            (
                (p.r_star, p.r),
                [
                    fold_name(p.kind).to_owned(),
                    format!("T_m = {:.3} N·m", p.load_nm),
                ],
            )
        })
        .collect();
    let hopf_text: Vec<[String; 2]> = hopf
        .iter()
        .map(|h| {
            [
                format!("Hopf: T_m = {:.3} N·m", h.load_nm),
                format!("ω = {:.2} rad/s", h.omega),
            ]
        })
        .collect();
    let width = |lines: &[String; 2]| {
        lines
            .iter()
            .map(|l| text_px(l, NOTE_SIZE))
            .max()
            .unwrap_or(0)
            + 24
    };
    let right_px = fold_text
        .iter()
        .filter(|(_, t)| t[0] == "upper fold")
        .map(|(_, t)| width(t))
        .max()
        .unwrap_or(0);
    let left_px = fold_text
        .iter()
        .filter(|(_, t)| t[0] == "lower fold")
        .map(|(_, t)| width(t))
        .chain(hopf_text.iter().map(width))
        .max()
        .unwrap_or(0);

    let x_max = data.r_star_max().max(1e-9);
    let (mut x0, mut x1) = (-0.03 * x_max, 1.05 * x_max);
    // Widen the r* range until the annotations fit inside the plotting area.
    let phi_r = f64::from(right_px) / PLOT_PX;
    let phi_l = f64::from(left_px) / PLOT_PX;
    for _ in 0..4 {
        if let Some(((r_star, _), _)) = fold_text.iter().find(|(_, t)| t[0] == "upper fold") {
            x1 = x1.max((r_star - phi_r * x0) / (1.0 - phi_r));
        }
        let leftmost = fold_text
            .iter()
            .filter(|(_, t)| t[0] == "lower fold")
            .map(|((r_star, _), _)| *r_star)
            .chain(hopf.iter().map(|h| h.r_star))
            .fold(f64::INFINITY, f64::min);
        if leftmost.is_finite() {
            x0 = x0.min((leftmost - phi_l * x1) / (1.0 - phi_l));
        }
    }
    let (y0, y1) = (0.0, 1.04 * r_max);
    let caption = format!(
        "Equilibrium branch (Fig. 2), κ = {} — {}",
        num(kappa),
        drive_label(cl)
    );

    let mut legend = Legend::default();
    legend.add(Swatch::Line(STABLE, 3), "stable equilibrium (all Re λ < 0)");
    if runs.iter().any(|run| !run.stable) {
        legend.add(
            Swatch::Dashed(UNSTABLE, 3),
            "unstable equilibrium (some Re λ > 0)",
        );
    }
    if !data.folds.is_empty() {
        legend.add(
            Swatch::Dot(BLACK),
            "fold (saddle-node): a real eigenvalue crosses 0",
        );
    }
    if !hopf.is_empty() {
        legend.add(
            Swatch::Triangle(HOPF_LOSE),
            "Hopf point: a complex pair crosses the imaginary axis",
        );
    }

    if !unlocated.is_empty() {
        legend.add(
            Swatch::Cross(BLACK),
            "stability change at no fold or located Hopf point",
        );
    }

    render(path, &legend, |root| {
        let frame = Frame {
            top_x_area: X_AREA,
            ..Frame::new(&caption, R_STAR_DESC, R_DESC)
        };
        let mut chart = frame
            .build(root, x0..x1, y0..y1)?
            .set_secondary_coord(cl.load_for_r_star(x0)..cl.load_for_r_star(x1), y0..y1);
        frame.draw_axes(&mut chart)?;
        chart
            .configure_secondary_axes()
            .x_desc(LOAD_DESC)
            .axis_desc_style(font(DESC_SIZE))
            .label_style(font(LABEL_SIZE))
            .axis_style(pen(BLACK, 1))
            .set_all_tick_mark_size(px(TICK))
            .x_label_formatter(&|v| num(*v))
            .draw()?;

        for run in runs {
            let pts = &run.points;
            if run.stable {
                chart.draw_series(LineSeries::new(pts.iter().copied(), pen(STABLE, 3)))?;
            } else {
                chart.draw_series(DashedLineSeries::new(
                    pts.iter().copied(),
                    upx(9),
                    upx(6),
                    pen(UNSTABLE, 3),
                ))?;
            }
        }

        let note = font(NOTE_SIZE).color(&BLACK);
        for (at, lines) in &fold_text {
            let right = lines[0] == "upper fold";
            // The upper fold's text sits above its right (the lower branch arrives from the
            // left just below it); the lower fold's is centred on its left.
            let (dx, dy, anchor) = if right {
                (12, -11, HPos::Left)
            } else {
                (-12, 0, HPos::Right)
            };
            let style = note.clone().pos(Pos::new(anchor, VPos::Center));
            let marker = EmptyElement::at(*at)
                + Circle::new((0, 0), upx(6), BLACK.filled())
                + Text::new(lines[0].clone(), (px(dx), px(dy - 9)), style.clone())
                + Text::new(lines[1].clone(), (px(dx), px(dy + 9)), style);
            chart.draw_series(std::iter::once(marker))?;
        }
        let style = note.clone().pos(Pos::new(HPos::Right, VPos::Center));
        for (i, (h, lines)) in hopf.iter().zip(&hopf_text).enumerate() {
            let dy = -44 - 40 * i as i32;
            let marker = EmptyElement::at((h.r_star, h.r))
                + TriangleMarker::new((0, 0), upx(9), HOPF_LOSE.filled())
                + Text::new(lines[0].clone(), (px(-14), px(dy)), style.clone())
                + Text::new(lines[1].clone(), (px(-14), px(dy + 18)), style.clone());
            chart.draw_series(std::iter::once(marker))?;
        }
        chart.draw_series(
            unlocated
                .iter()
                .map(|&p| Cross::new(p, upx(7), pen(BLACK, 3))),
        )?;
        if data.folds.is_empty() && hopf.is_empty() {
            let msg = if kappa <= 3.0 {
                "κ ≤ 3: no fold, one equilibrium at every load"
            } else {
                "no fold for r ≤ r_max"
            };
            chart.draw_series(std::iter::once(Text::new(
                msg,
                (x0 + 0.6 * (x1 - x0), y0 + 0.12 * (y1 - y0)),
                note.clone().pos(Pos::new(HPos::Center, VPos::Center)),
            )))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;

    #[test]
    fn branch_diagram_draws_the_runs_and_marks_the_folds_with_their_loads() {
        let dir = tmp_dir("branch");
        let path = dir.join("fig2.svg");
        let cl = paper(4.0);
        branch_diagram(&path, &cl, 3.0).unwrap();
        let svg = read_svg(&path);
        let data = figures::branch_diagram(&cl, 3.0, BRANCH_SAMPLES).unwrap();
        assert_eq!(data.folds.len(), 2);
        let loads: Vec<String> = data
            .folds
            .iter()
            .map(|p| format!("T_m = {:.3} N·m", p.load_nm))
            .collect();
        assert_has(
            &svg,
            &[
                R_STAR_DESC,
                R_DESC,
                LOAD_DESC,
                "κ = 4 —",
                "u2⁰ = 4 A, kp = 0.1, ki = 2, w_ref = 100 rad/s",
                "stable equilibrium",
                "unstable equilibrium",
                "fold (saddle-node)",
            ],
        );
        assert_texts(
            &svg,
            &[
                "upper fold",
                "lower fold",
                &loads[0],
                &loads[1],
                "stable equilibrium (all Re λ < 0)",
                "unstable equilibrium (some Re λ > 0)",
                R_STAR_DESC,
                R_DESC,
                LOAD_DESC,
            ],
        );
        // One solid polyline per stable run, through all its samples, plus the legend swatch.
        let mut drawn: Vec<usize> = stroked_elements(&svg, STABLE)
            .map(polyline_points)
            .collect();
        drawn.sort_unstable();
        let mut want: Vec<usize> = data
            .runs
            .iter()
            .filter(|r| r.stable)
            .map(|r| r.points.len())
            .chain([2])
            .collect();
        want.sort_unstable();
        assert_eq!(drawn, want);
        // κ = 4 with the default drive has no Hopf point (ifoc_theory::hopf tests).
        assert!(!svg.contains("Hopf"));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn branch_diagram_marks_hopf_points_and_handles_no_fold() {
        let dir = tmp_dir("branch-hopf");
        let path = dir.join("hopf.svg");
        let cl = hopf_drive(6.0);
        let data = figures::branch_diagram(&cl, 3.0, BRANCH_SAMPLES).unwrap();
        assert!(!data.hopf.is_empty());
        branch_diagram(&path, &cl, 3.0).unwrap();
        let svg = read_svg(&path);
        for h in &data.hopf {
            let text = format!("Hopf: T_m = {:.3} N·m", h.load_nm);
            assert_has(&svg, &[&text]);
        }
        assert_has(&svg, &["Hopf point: a complex pair", "κ = 6 —"]);

        let flat = dir.join("flat.svg");
        branch_diagram(&flat, &paper(0.5), 2.0).unwrap();
        let svg = read_svg(&flat);
        assert_has(&svg, &["κ ≤ 3: no fold", "stable equilibrium", "κ = 0.5 —"]);
        assert!(!svg.contains("unstable equilibrium") && !svg.contains("upper fold"));

        for r_max in [0.0, -1.0, f64::NAN] {
            let err = branch_diagram(&flat, &paper(4.0), r_max).unwrap_err();
            assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
        }
        assert!(branch_diagram(&flat, &paper(f64::NAN), 1.0).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// The stability changes the data has at no fold or located Hopf point are drawn as crosses
    /// and named in the legend; where there are none, neither is drawn.
    #[test]
    fn branch_diagram_marks_the_unlocated_stability_changes() {
        let dir = tmp_dir("branch-cross");
        let path = dir.join("k20.svg");
        let marker = "stability change at no fold or located Hopf point";
        for cl in [hopf_drive(20.0), paper(4.0)] {
            branch_diagram(&path, &cl, 3.0).unwrap();
            let svg = read_svg(&path);
            let data = figures::branch_diagram(&cl, 3.0, BRANCH_SAMPLES).unwrap();
            assert_eq!(svg.contains(marker), !data.unlocated.is_empty());
            // A cross is two lines; the legend's is one more cross.
            let width = format!("stroke-width=\"{}\"", upx(3));
            let crosses = svg
                .split('<')
                .filter(|e| {
                    e.starts_with("line") && e.contains("stroke=\"#000000\"") && e.contains(&width)
                })
                .count();
            let legend = usize::from(!data.unlocated.is_empty());
            assert_eq!(
                crosses,
                2 * (data.unlocated.len() + legend),
                "κ = {}",
                cl.kappa
            );
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn write_errors_name_the_file() {
        let path = std::env::temp_dir()
            .join(format!("ifoc-rig-plot-missing-{}", std::process::id()))
            .join("no")
            .join("such.svg");
        let err = branch_diagram(&path, &paper(4.0), 2.0).unwrap_err();
        assert!(matches!(err, PlotError::Io { .. }), "{err}");
        assert!(err.to_string().contains("such.svg"), "{err}");
    }
}
