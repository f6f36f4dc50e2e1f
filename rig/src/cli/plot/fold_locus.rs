//! The paper's Fig. 1: the fold locus in the (κ, r*) plane and, for a given drive, in the
//! (κ, T_m) plane. The curves come from [`ifoc_theory::figures::fold_locus`]; this file frames
//! them, shades the region of three equilibria and places the labels.

use super::kit::*;
use ifoc_theory::closed_loop::ClosedLoop;
use ifoc_theory::figures::{self, FoldLocus, FoldPoint};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

const THREE_EQ: RGBColor = RGBColor(255, 127, 14);
const THREE_EQ_ALPHA: f64 = 0.25;

/// The path of the N·m companion of a fold-locus plot: `<stem>_nm.svg` next to `path`.
pub fn nm_path(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "fold_locus".to_owned());
    path.with_file_name(format!("{stem}_nm.svg"))
}

/// The labels that differ between the r* and the N·m versions of the fold locus.
struct LocusText {
    caption: String,
    y_desc: &'static str,
    up: String,
    down: String,
    asymptotes: String,
    cusp: String,
}

/// The paper's Fig. 1: the fold curves `r*_up = f(r1)` and `r*_down = f(r2)` in the (κ, r*) plane
/// for κ from 3 to `kappa_max`, with the region of three equilibria between them, the cusp
/// (κ = 3, r* = √3/3) and the large-κ asymptotes r* = 0.5 and r* = 0 (dashed).
///
/// If `drive` is given, a second SVG [`nm_path`]`(path)` (`<stem>_nm.svg`) shows the same locus
/// as load torque T_m (N·m), through `ClosedLoop { kappa, ..*drive }.load_for_r_star`.
///
/// `kappa_max` must be finite and > 3 (for κ ≤ 3 there is no fold).
pub fn fold_locus(
    path: &Path,
    kappa_max: f64,
    drive: Option<&ClosedLoop>,
) -> Result<(), PlotError> {
    if !(kappa_max.is_finite() && kappa_max > 3.0) {
        return Err(invalid(
            path,
            format!("kappa_max = {kappa_max}: must be finite and > 3 (no fold for κ ≤ 3)"),
        ));
    }
    if let Some(cl) = drive {
        check_loop(path, &ClosedLoop { kappa: 3.0, ..*cl })?;
    }
    let locus = figures::fold_locus(3.0, kappa_max, LOCUS_SAMPLES);
    let text = LocusText {
        caption: "Fold locus in the (κ, r*) plane (Fig. 1)".to_owned(),
        y_desc: R_STAR_DESC,
        up: "upper fold r*_up = f(r1)".to_owned(),
        down: "lower fold r*_down = f(r2)".to_owned(),
        asymptotes: "asymptotes r* = 0.5 and r* = 0".to_owned(),
        cusp: "cusp κ = 3, r* = √3/3 ≈ 0.577".to_owned(),
    };
    draw_locus(path, &locus, kappa_max, &|_, r_star| r_star, &text)?;
    if let Some(cl) = drive {
        let to_nm = |kappa: f64, r_star: f64| ClosedLoop { kappa, ..*cl }.load_for_r_star(r_star);
        let text = LocusText {
            caption: format!("Fold locus in load torque — {}", drive_label(cl)),
            y_desc: LOAD_DESC,
            up: "upper fold T_m at r*_up".to_owned(),
            down: "lower fold T_m at r*_down".to_owned(),
            asymptotes: format!(
                "asymptotes T_m = {} and {} N·m (r* = 0.5, 0)",
                num(to_nm(kappa_max, locus.asymptotes[0])),
                num(to_nm(kappa_max, locus.asymptotes[1]))
            ),
            cusp: format!(
                "cusp κ = 3, T_m = {:.3} N·m",
                to_nm(locus.cusp.kappa, locus.cusp.r_star_up)
            ),
        };
        draw_locus(&nm_path(path), &locus, kappa_max, &to_nm, &text)?;
    }
    Ok(())
}

/// `(r*_down, r*_up)` at κ, linearly interpolated on the sampled locus (sorted by κ), for
/// placing labels.
fn locus_at(locus: &[FoldPoint], kappa: f64) -> (f64, f64) {
    let i = locus.partition_point(|p| p.kappa < kappa);
    match (i.checked_sub(1).map(|j| locus[j]), locus.get(i)) {
        (Some(a), Some(b)) if b.kappa > a.kappa => {
            let t = (kappa - a.kappa) / (b.kappa - a.kappa);
            (
                a.r_star_down + t * (b.r_star_down - a.r_star_down),
                a.r_star_up + t * (b.r_star_up - a.r_star_up),
            )
        }
        (_, Some(b)) => (b.r_star_down, b.r_star_up),
        (Some(a), None) => (a.r_star_down, a.r_star_up),
        (None, None) => (f64::NAN, f64::NAN),
    }
}

/// Where to centre a label of `width_k` (in κ) between `lo(κ)` and `hi(κ)` (in r*): the κ in
/// `[k0, k1]` whose worst gap over the label's extent is largest, and the r* midway in that gap.
fn label_spot(
    (k0, k1): (f64, f64),
    width_k: f64,
    lo: &dyn Fn(f64) -> f64,
    hi: &dyn Fn(f64) -> f64,
) -> (f64, f64) {
    let half = (0.5 * width_k).min(0.5 * (k1 - k0));
    let mut best = (f64::NEG_INFINITY, 0.5 * (k0 + k1), 0.0);
    for i in 0..=40 {
        let c = k0 + half + (k1 - k0 - 2.0 * half) * i as f64 / 40.0;
        let (mut top, mut bottom) = (f64::INFINITY, f64::NEG_INFINITY);
        for j in 0..=8 {
            let k = c - half + 2.0 * half * j as f64 / 8.0;
            top = top.min(hi(k));
            bottom = bottom.max(lo(k));
        }
        if top - bottom > best.0 {
            best = (top - bottom, c, 0.5 * (top + bottom));
        }
    }
    (best.1, best.2)
}

/// Draws the fold locus into `path` with the load axis given by `to_y(κ, r*)`.
fn draw_locus(
    path: &Path,
    data: &FoldLocus,
    kappa_max: f64,
    to_y: &dyn Fn(f64, f64) -> f64,
    text: &LocusText,
) -> Result<(), PlotError> {
    // The r* window: the locus with a quarter of its height above and below, widened to hold the
    // asymptote r* = 0 as well when the lower curve gets near it (for a narrow κ range the
    // window zooms onto the cusp and the asymptotes may fall outside).
    let locus = data.points.as_slice();
    let cusp_r = data.cusp.r_star_up;
    let down_min = locus.iter().map(|p| p.r_star_down).fold(cusp_r, f64::min);
    let h = (cusp_r - down_min).max(1e-6);
    let (mut ra, rb) = (down_min - 0.25 * h, cusp_r + 0.25 * h);
    if ra < 0.15 {
        ra = -0.04;
    }
    let ys = [
        to_y(3.0, ra),
        to_y(3.0, rb),
        to_y(kappa_max, ra),
        to_y(kappa_max, rb),
    ];
    let y0 = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let y1 = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = kappa_max - 3.0;
    let x0 = 3.0 - 0.03 * span;
    let up: Vec<(f64, f64)> = locus
        .iter()
        .map(|p| (p.kappa, to_y(p.kappa, p.r_star_up)))
        .collect();
    let down: Vec<(f64, f64)> = locus
        .iter()
        .map(|p| (p.kappa, to_y(p.kappa, p.r_star_down)))
        .collect();
    let asymptotes: Vec<f64> = data
        .asymptotes
        .into_iter()
        .filter(|r| (ra..=rb).contains(r))
        .collect();

    // Region labels, each where its region is widest over the label's extent.
    let note_size = NOTE_SIZE + 3;
    let width_k = |s: &str| f64::from(text_px(s, note_size) + 10) / PLOT_PX * (kappa_max - x0);
    let floor = if ra < 0.0 { 0.0 } else { ra };
    let lower = |k: f64| locus_at(locus, k).0;
    let upper = |k: f64| locus_at(locus, k).1;
    let labels = [
        (
            "three equilibria",
            label_spot(
                (3.0, kappa_max),
                width_k("three equilibria"),
                &lower,
                &upper,
            ),
        ),
        (
            "one equilibrium",
            label_spot(
                (3.0, kappa_max),
                width_k("one equilibrium"),
                &upper,
                &|_| rb,
            ),
        ),
        (
            "one equilibrium",
            label_spot(
                (3.0, kappa_max),
                width_k("one equilibrium"),
                &|_| floor,
                &lower,
            ),
        ),
    ];

    let mut legend = Legend::default();
    legend.add(Swatch::Fill(THREE_EQ, THREE_EQ_ALPHA), "three equilibria");
    legend.add(Swatch::Line(UPPER, 3), text.up.as_str());
    legend.add(Swatch::Line(LOWER, 3), text.down.as_str());
    if !asymptotes.is_empty() {
        legend.add(Swatch::Dashed(GREY, 2), text.asymptotes.as_str());
    }
    legend.add(Swatch::Dot(BLACK), text.cusp.as_str());

    render(path, &legend, |root| {
        let mut chart = Frame::new(&text.caption, KAPPA_DESC, text.y_desc).chart(
            root,
            x0..kappa_max,
            y0..y1,
        )?;

        let mut region = up.clone();
        region.extend(down.iter().rev());
        chart.draw_series(std::iter::once(Polygon::new(
            region,
            THREE_EQ.mix(THREE_EQ_ALPHA).filled(),
        )))?;
        for &r_star in &asymptotes {
            let line: Vec<(f64, f64)> = [x0, 3.0, kappa_max]
                .iter()
                .map(|&k| (k, to_y(k.max(3.0), r_star)))
                .collect();
            chart.draw_series(DashedLineSeries::new(line, upx(8), upx(6), pen(GREY, 2)))?;
        }
        chart.draw_series(LineSeries::new(up.iter().copied(), pen(UPPER, 3)))?;
        chart.draw_series(LineSeries::new(down.iter().copied(), pen(LOWER, 3)))?;
        let cusp = (3.0, to_y(3.0, cusp_r));
        chart.draw_series(std::iter::once(Circle::new(cusp, upx(6), BLACK.filled())))?;

        let centred = font(note_size)
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center));
        for (label, (k, r_star)) in labels {
            chart.draw_series(std::iter::once(Text::new(
                label,
                (k, to_y(k, r_star)),
                centred.clone(),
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
    fn fold_locus_writes_the_r_star_and_newton_metre_plots() {
        let dir = tmp_dir("fold");
        let path = dir.join("fig1.svg");
        let cl = paper(1.0);
        fold_locus(&path, 20.0, Some(&cl)).unwrap();
        let svg = read_svg(&path);
        assert_has(
            &svg,
            &[
                KAPPA_DESC,
                R_STAR_DESC,
                "three equilibria",
                "one equilibrium",
                "upper fold r*_up = f(r1)",
                "lower fold r*_down = f(r2)",
                "cusp κ = 3, r* = √3/3",
                "asymptotes r* = 0.5 and r* = 0",
                "Fig. 1",
            ],
        );
        // Each fold curve is one polyline through every sample of the locus (the other one in
        // its colour is the legend swatch).
        for colour in [UPPER, LOWER] {
            let mut points: Vec<usize> = stroked_elements(&svg, colour)
                .map(polyline_points)
                .collect();
            points.sort_unstable();
            assert_eq!(points, [2, LOCUS_SAMPLES + 1], "{colour:?}");
        }
        let nm = read_svg(&dir.join("fig1_nm.svg"));
        let cusp = format!("T_m = {:.3} N·m", cl.load_for_r_star(3f64.sqrt() / 3.0));
        assert_has(
            &nm,
            &[
                LOAD_DESC,
                KAPPA_DESC,
                &cusp,
                "u2⁰ = 4 A",
                "three equilibria",
            ],
        );
        assert!(!nm.contains(R_STAR_DESC), "the N·m plot has a torque axis");
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// The flat tail of the upper fold curve (κ from 6.5 to 10, where it falls by about 0.01
    /// in r*, some 6 px) is drawn smooth: on-screen heights that are not whole pixels and second
    /// differences far below the ±1 px of a curve rounded to whole pixels.
    #[test]
    fn the_fold_curves_are_drawn_with_sub_pixel_coordinates() {
        let dir = tmp_dir("fold-smooth");
        let path = dir.join("fig1.svg");
        fold_locus(&path, 10.0, None).unwrap();
        let svg = read_svg(&path);
        let curve = longest_polyline(&svg, UPPER);
        assert_eq!(curve.len(), LOCUS_SAMPLES + 1);
        let tail = &curve[curve.len() / 2..];
        let fractional = tail
            .iter()
            .filter(|(_, y)| (y - y.round()).abs() > 1e-6)
            .count();
        assert!(
            fractional > tail.len() / 2,
            "{fractional} of {}",
            tail.len()
        );
        let bend = tail
            .windows(3)
            .map(|w| (w[2].1 - 2.0 * w[1].1 + w[0].1).abs())
            .fold(0.0, f64::max);
        assert!(bend < 0.35, "second difference {bend} px");
        for w in tail.windows(2) {
            assert!((w[1].1 - w[0].1).abs() < 1.0, "{w:?}");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn fold_locus_without_drive_writes_one_file() {
        let dir = tmp_dir("fold1");
        let path = dir.join("locus.svg");
        fold_locus(&path, 3.05, None).unwrap();
        read_svg(&path);
        assert!(!nm_path(&path).exists());
        assert_eq!(nm_path(&path), dir.join("locus_nm.svg"));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn fold_locus_rejects_kappa_max_without_folds() {
        let dir = tmp_dir("fold-bad");
        let path = dir.join("bad.svg");
        for k in [3.0, 2.0, -1.0, f64::NAN, f64::INFINITY] {
            let err = fold_locus(&path, k, Some(&paper(1.0))).unwrap_err();
            assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
            assert!(err.to_string().contains("bad.svg"), "{err}");
        }
        assert!(!path.exists());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
