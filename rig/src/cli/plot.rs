//! SVG plots of the theory engine ([`crate::theory`]) and of run traces, drawn with `plotters`.
//!
//! Each theory plot computes what it draws from the closed forms of the theory engine, renders
//! an 800 × 600 SVG in memory and writes it to the given path; writing the file is the only side
//! effect (the same holds for the 900 × 900 time series of a run). Text is written as SVG
//! `<text>` elements, so no font files are needed. The legend of every plot sits in a strip under
//! its chart, so it never hides data.
//!
//! - [`fold_locus`]: the paper's Fig. 1, the fold curves in the (κ, r*) plane (and, for a given
//!   drive, in the (κ, T_m) plane).
//! - [`branch_diagram`]: the paper's Fig. 2, the equilibrium branch r ↦ r* = f(κ, r) with its
//!   local stability, folds and Hopf points.
//! - [`certified_region`]: where Theorem 1 certifies global stability in the (κ, T_m) plane.
//! - [`hopf_locus`]: the Hopf points of the branch in the (κ, T_m) plane.
//! - [`run_timeseries`]: the paper's Figs. 3–4, speed, currents and torques of a run against
//!   time, with the predicted folds and the detected jumps.

use ifoc_theory::branch::{equilibrium_currents, f, fold_currents, fold_loads};
use ifoc_theory::closed_loop::ClosedLoop;
use ifoc_theory::hopf::{classify, hopf_points, HopfPoint, Stability};
use ifoc_theory::predict::certified;
use plotters::coord::combinators::BindKeyPoints;
use plotters::coord::Shift;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// Width of every theory plot (pixels).
pub const WIDTH: u32 = 800;
/// Height of every theory plot (pixels).
pub const HEIGHT: u32 = 600;

/// Why a plot could not be written. Every variant names the file concerned.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The inputs do not define the plot (empty or reversed range, κ ≤ 3 for a fold plot, …).
    #[error("{}: cannot plot: {reason}", .path.display())]
    InvalidInput {
        /// The file that was to be written.
        path: PathBuf,
        /// What is wrong with the inputs.
        reason: String,
    },
    /// `plotters` failed while drawing.
    #[error("{}: drawing failed: {reason}", .path.display())]
    Draw {
        /// The file that was to be written.
        path: PathBuf,
        /// The drawing error.
        reason: String,
    },
    /// The SVG could not be written to disk.
    #[error("{}: cannot write: {source}", .path.display())]
    Io {
        /// The file that was to be written.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// The path of the N·m companion of a fold-locus plot: `<stem>_nm.svg` next to `path`.
pub fn nm_path(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "fold_locus".to_owned());
    path.with_file_name(format!("{stem}_nm.svg"))
}

// ---------------------------------------------------------------------------------------------
// Plumbing: rendering, legend strip, ticks, clipping
// ---------------------------------------------------------------------------------------------

/// A drawing failure inside a render closure, turned into [`PlotError::Draw`] by [`render`].
struct Fail(String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for Fail {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        Fail(e.to_string())
    }
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// Renders the chart with `draw` above the legend strip into an in-memory SVG of
/// [`WIDTH`] × [`HEIGHT`] and writes it to `path`.
fn render(
    path: &Path,
    legend: &Legend,
    draw: impl FnOnce(&Area<'_>) -> Result<(), Fail>,
) -> Result<(), PlotError> {
    write_svg(path, (WIDTH, HEIGHT), |root| {
        let (chart, strip) = root.split_vertically(HEIGHT - legend.height(WIDTH));
        draw(&chart)?;
        legend.draw(&strip, WIDTH)
    })
}

/// Renders `draw` on a white canvas of `size` pixels into an in-memory SVG and writes it to
/// `path`.
fn write_svg(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), Fail>,
) -> Result<(), PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        let drawn = (|| {
            root.fill(&WHITE)?;
            draw(&root)?;
            root.present()?;
            Ok(())
        })();
        drawn.map_err(|Fail(reason)| PlotError::Draw {
            path: path.to_owned(),
            reason,
        })?;
    }
    std::fs::write(path, svg).map_err(|source| PlotError::Io {
        path: path.to_owned(),
        source,
    })
}

fn invalid(path: &Path, reason: impl Into<String>) -> PlotError {
    PlotError::InvalidInput {
        path: path.to_owned(),
        reason: reason.into(),
    }
}

const STABLE: RGBColor = RGBColor(31, 119, 180);
const UNSTABLE: RGBColor = RGBColor(214, 39, 40);
const UPPER: RGBColor = RGBColor(214, 39, 40);
const LOWER: RGBColor = RGBColor(31, 119, 180);
const THREE_EQ: RGBColor = RGBColor(255, 127, 14);
const CERTIFIED: RGBColor = RGBColor(44, 160, 44);
const HOPF_LOSE: RGBColor = RGBColor(255, 127, 14);
const HOPF_GAIN: RGBColor = RGBColor(148, 103, 189);
const HOPF_SADDLE: RGBColor = RGBColor(140, 86, 75);
const GREY: RGBColor = RGBColor(110, 110, 110);
const THREE_EQ_ALPHA: f64 = 0.25;
const CERTIFIED_ALPHA: f64 = 0.55;

const FONT: &str = "sans-serif";
const CAPTION_SIZE: u32 = 19;
const DESC_SIZE: u32 = 18;
const LABEL_SIZE: u32 = 15;
const NOTE_SIZE: u32 = 15;

/// Chart layout shared by all plots (pixels).
const MARGIN: u32 = 15;
const X_AREA: u32 = 50;
const Y_AREA: u32 = 65;
/// Approximate width of the plotting area, for label placement and tick spacing.
const PLOT_PX: f64 = (WIDTH - 2 * MARGIN - Y_AREA) as f64;

const KAPPA_DESC: &str = "degree of tuning κ = ĉ1/c1";
const R_STAR_DESC: &str = "normalised load r*";
const LOAD_DESC: &str = "load torque T_m (N·m)";
const R_DESC: &str = "r = u3/u2⁰";

/// Rough rendered width (pixels) of `s` in the sans-serif font at `size`: a layout estimate only.
fn text_px(s: &str, size: u32) -> i32 {
    (s.chars().count() as f64 * f64::from(size) * 0.58).ceil() as i32
}

/// What a legend entry shows next to its label.
#[derive(Debug, Clone, Copy)]
enum Swatch {
    Line(RGBColor, u32),
    Dashed(RGBColor, u32),
    Fill(RGBColor, f64),
    Dot(RGBColor),
    Triangle(RGBColor),
    Cross(RGBColor),
}

/// A legend laid out in rows under the chart.
#[derive(Default)]
struct Legend(Vec<(Swatch, String)>);

const LEGEND_ROW: i32 = 22;
const SWATCH_W: i32 = 26;
const ENTRY_GAP: i32 = 30;

impl Legend {
    fn add(&mut self, swatch: Swatch, label: impl Into<String>) {
        self.0.push((swatch, label.into()));
    }

    fn entry_px(label: &str) -> i32 {
        SWATCH_W + 8 + text_px(label, LABEL_SIZE)
    }

    /// Entries grouped into rows that fit a strip `width` pixels wide, in order.
    fn rows(&self, width: u32) -> Vec<Vec<usize>> {
        let avail = width as i32 - 40;
        let mut rows: Vec<Vec<usize>> = Vec::new();
        let mut used = 0;
        for (i, (_, label)) in self.0.iter().enumerate() {
            let w = Self::entry_px(label);
            match rows.last_mut() {
                Some(row) if used + ENTRY_GAP + w <= avail => {
                    row.push(i);
                    used += ENTRY_GAP + w;
                }
                _ => {
                    rows.push(vec![i]);
                    used = w;
                }
            }
        }
        rows
    }

    /// Height of the strip (pixels) when it is `width` pixels wide.
    fn height(&self, width: u32) -> u32 {
        match self.rows(width).len() {
            0 => 0,
            n => n as u32 * LEGEND_ROW as u32 + 12,
        }
    }

    /// Draws the strip, centred, into `area` of width `strip_w` pixels.
    fn draw(&self, area: &Area<'_>, strip_w: u32) -> Result<(), Fail> {
        let font = (FONT, LABEL_SIZE).into_font().color(&BLACK);
        for (k, row) in self.rows(strip_w).iter().enumerate() {
            let width: i32 = row
                .iter()
                .map(|&i| Self::entry_px(&self.0[i].1))
                .sum::<i32>()
                + ENTRY_GAP * (row.len() as i32 - 1);
            let mut x = ((strip_w as i32 - width) / 2).max(5);
            let y = 6 + LEGEND_ROW / 2 + LEGEND_ROW * k as i32;
            for &i in row {
                let (swatch, label) = &self.0[i];
                let mid = (x + SWATCH_W / 2, y);
                match *swatch {
                    Swatch::Line(c, w) => area.draw(&PathElement::new(
                        vec![(x, y), (x + SWATCH_W, y)],
                        c.stroke_width(w),
                    ))?,
                    Swatch::Dashed(c, w) => area.draw(&DashedPathElement::new(
                        vec![(x, y), (x + SWATCH_W, y)],
                        6,
                        4,
                        c.stroke_width(w),
                    ))?,
                    Swatch::Fill(c, a) => area.draw(&Rectangle::new(
                        [(x, y - 7), (x + SWATCH_W, y + 7)],
                        c.mix(a).filled(),
                    ))?,
                    Swatch::Dot(c) => area.draw(&Circle::new(mid, 5, c.filled()))?,
                    Swatch::Triangle(c) => area.draw(&TriangleMarker::new(mid, 8, c.filled()))?,
                    Swatch::Cross(c) => area.draw(&Cross::new(mid, 6, c.stroke_width(3)))?,
                }
                area.draw(&Text::new(
                    label.as_str(),
                    (x + SWATCH_W + 8, y),
                    font.clone().pos(Pos::new(HPos::Left, VPos::Center)),
                ))?;
                x += Self::entry_px(label) + ENTRY_GAP;
            }
        }
        Ok(())
    }
}

/// The drive and speed reference, for titles.
fn drive_label(cl: &ClosedLoop) -> String {
    format!(
        "u2⁰ = {} A, kp = {}, ki = {}, w_ref = {} rad/s",
        cl.drive.u2_0, cl.drive.kp, cl.drive.ki, cl.w_ref
    )
}

/// A number with at most four decimals and no trailing zeros (titles and tick labels).
fn num(x: f64) -> String {
    if x != 0.0 && !(1e-3..1e6).contains(&x.abs()) {
        return format!("{x:.1e}");
    }
    let s = format!("{x:.4}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    };
    if s == "-0" {
        "0".to_owned()
    } else {
        s
    }
}

fn finite_range(lo: f64, hi: f64) -> bool {
    lo.is_finite() && hi.is_finite() && lo < hi
}

/// `n` points from `a` to `b` inclusive, geometrically spaced (`a`, `b` > 0).
fn geomspace(a: f64, b: f64, n: usize) -> Vec<f64> {
    if n <= 1 {
        return vec![a];
    }
    let (la, lb) = (a.ln(), b.ln());
    (0..n)
        .map(|i| (la + (lb - la) * i as f64 / (n - 1) as f64).exp())
        .collect()
}

/// Evenly spaced ticks at a "nice" step (1, 2 or 5 × 10ᵏ), about five over `[lo, hi]`.
fn linear_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// `m × 10ᵈ`, rounded as the decimal literal would be (`decimal(3.0, -1)` is `0.3`).
fn decimal(m: f64, d: i32) -> f64 {
    if d >= 0 {
        m * 10f64.powi(d)
    } else {
        m / 10f64.powi(-d)
    }
}

/// Tick positions for a log axis over `[lo, hi]` (0 < lo < hi): the densest of the mantissa sets
/// {1..9}, {1, 2, 3, 5}, {1, 2, 5}, {1, 3}, {1}, then every k-th decade, whose neighbouring ticks
/// are at least 45 px apart; linear nice ticks if fewer than two would fall in the range.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let per_decade = PLOT_PX / (hi / lo).log10();
    let (d0, d1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let in_range = |t: &f64| *t >= lo * (1.0 - 1e-9) && *t <= hi * (1.0 + 1e-9);
    let spaced = |ticks: &[f64]| {
        ticks.len() >= 2
            && ticks
                .windows(2)
                .all(|w| (w[1] / w[0]).log10() * per_decade >= 45.0)
    };
    let sets: [&[f64]; 5] = [
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
        &[1.0, 2.0, 3.0, 5.0],
        &[1.0, 2.0, 5.0],
        &[1.0, 3.0],
        &[1.0],
    ];
    for set in sets {
        let ticks: Vec<f64> = (d0..=d1)
            .flat_map(|d| set.iter().map(move |&m| decimal(m, d)))
            .filter(in_range)
            .collect();
        if ticks.len() < 2 {
            return linear_ticks(lo, hi);
        }
        if spaced(&ticks) {
            return ticks;
        }
    }
    for step in 2..=(d1 - d0).max(2) {
        let ticks: Vec<f64> = (d0..=d1)
            .filter(|d| d.rem_euclid(step) == 0)
            .map(|d| decimal(1.0, d))
            .filter(in_range)
            .collect();
        if spaced(&ticks) || ticks.len() <= 2 {
            return ticks;
        }
    }
    vec![lo, hi]
}

/// A point of the fold locus: `(κ, r*_down, r*_up)`.
type FoldPoint = (f64, f64, f64);

/// The fold loads for κ in `[lo, hi]` (only κ ≥ 3 kept), sampled densely near the cusp κ = 3,
/// where both curves have a square-root singularity. Includes the cusp itself if `lo ≤ 3`.
fn fold_curve(lo: f64, hi: f64, n: usize) -> Vec<FoldPoint> {
    let a = lo.max(3.0);
    if hi <= a {
        return Vec::new();
    }
    let cusp = 3f64.sqrt() / 3.0;
    (0..=n)
        .filter_map(|i| {
            let s = i as f64 / n as f64;
            let kappa = a + (hi - a) * s * s;
            if kappa <= 3.0 {
                Some((3.0, cusp, cusp))
            } else {
                fold_loads(kappa).map(|(down, up)| (kappa, down, up))
            }
        })
        .collect()
}

/// Polyline pieces.
type Pieces = Vec<Vec<(f64, f64)>>;

/// The parts of the polyline `pts` inside the box `[x0, x1] × [y0, y1]`, each segment clipped
/// (Liang–Barsky): `plotters` does not clip, so this keeps curves inside the plotting area.
fn clip(pts: &[(f64, f64)], (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> Pieces {
    let mut out: Pieces = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    let flush = |current: &mut Vec<(f64, f64)>, out: &mut Pieces| {
        if current.len() > 1 {
            out.push(std::mem::take(current));
        }
        current.clear();
    };
    for w in pts.windows(2) {
        let ((ax, ay), (bx, by)) = (w[0], w[1]);
        let (dx, dy) = (bx - ax, by - ay);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let mut visible = [ax, ay, bx, by].iter().all(|v| v.is_finite());
        for (p, q) in [(-dx, ax - x0), (dx, x1 - ax), (-dy, ay - y0), (dy, y1 - ay)] {
            if p == 0.0 {
                visible &= q >= 0.0;
            } else if p < 0.0 {
                t0 = t0.max(q / p);
            } else {
                t1 = t1.min(q / p);
            }
        }
        if !visible || t0 > t1 {
            flush(&mut current, &mut out);
            continue;
        }
        if t0 > 0.0 || current.is_empty() {
            flush(&mut current, &mut out);
            current.push((ax + t0 * dx, ay + t0 * dy));
        }
        current.push((ax + t1 * dx, ay + t1 * dy));
        if t1 < 1.0 {
            flush(&mut current, &mut out);
        }
    }
    flush(&mut current, &mut out);
    out
}

/// Checks the parameters every closed-loop plot relies on.
fn check_loop(path: &Path, cl: &ClosedLoop) -> Result<(), PlotError> {
    if !(cl.kappa.is_finite() && cl.kappa > 0.0) {
        return Err(invalid(
            path,
            format!("κ = {} must be finite and > 0", cl.kappa),
        ));
    }
    let scale = cl.torque_scale();
    if !(scale.is_finite() && scale > 0.0 && cl.load_for_r_star(0.0).is_finite()) {
        return Err(invalid(
            path,
            format!("torque scale c5 c2 (u2⁰)² / c1 = {scale} must be finite and > 0"),
        ));
    }
    Ok(())
}

/// Checks a κ range for a log axis and a grid size.
fn check_kappa_range(path: &Path, (k0, k1): (f64, f64), n: usize) -> Result<(), PlotError> {
    if !(finite_range(k0, k1) && k0 > 0.0) {
        return Err(invalid(
            path,
            format!("κ range ({k0}, {k1}) must be finite with 0 < low < high"),
        ));
    }
    if n == 0 {
        return Err(invalid(path, "grid size n must be ≥ 1"));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 1. Fold locus (Fig. 1)
// ---------------------------------------------------------------------------------------------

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
    let locus = fold_curve(3.0, kappa_max, 600);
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
                num(to_nm(kappa_max, 0.5)),
                num(to_nm(kappa_max, 0.0))
            ),
            cusp: format!("cusp κ = 3, T_m = {:.3} N·m", to_nm(3.0, 3f64.sqrt() / 3.0)),
        };
        draw_locus(&nm_path(path), &locus, kappa_max, &to_nm, &text)?;
    }
    Ok(())
}

/// `(r*_down, r*_up)` at κ, linearly interpolated on the sampled locus (sorted by κ).
fn locus_at(locus: &[FoldPoint], kappa: f64) -> (f64, f64) {
    let i = locus.partition_point(|p| p.0 < kappa);
    match (i.checked_sub(1).map(|j| locus[j]), locus.get(i)) {
        (Some(a), Some(b)) if b.0 > a.0 => {
            let t = (kappa - a.0) / (b.0 - a.0);
            (a.1 + t * (b.1 - a.1), a.2 + t * (b.2 - a.2))
        }
        (_, Some(b)) => (b.1, b.2),
        (Some(a), None) => (a.1, a.2),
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
    locus: &[FoldPoint],
    kappa_max: f64,
    to_y: &dyn Fn(f64, f64) -> f64,
    text: &LocusText,
) -> Result<(), PlotError> {
    // The r* window: the locus with a quarter of its height above and below, widened to hold the
    // asymptote r* = 0 as well when the lower curve gets near it (for a narrow κ range the
    // window zooms onto the cusp and the asymptotes may fall outside).
    let cusp_r = 3f64.sqrt() / 3.0;
    let down_min = locus.iter().map(|p| p.1).fold(cusp_r, f64::min);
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
    let up: Vec<(f64, f64)> = locus.iter().map(|&(k, _, u)| (k, to_y(k, u))).collect();
    let down: Vec<(f64, f64)> = locus.iter().map(|&(k, d, _)| (k, to_y(k, d))).collect();
    let asymptotes: Vec<f64> = [0.5, 0.0]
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
        let mut chart = ChartBuilder::on(root)
            .caption(text.caption.as_str(), (FONT, CAPTION_SIZE))
            .margin(MARGIN)
            .x_label_area_size(X_AREA)
            .y_label_area_size(Y_AREA)
            .build_cartesian_2d(x0..kappa_max, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(KAPPA_DESC)
            .y_desc(text.y_desc)
            .axis_desc_style((FONT, DESC_SIZE))
            .label_style((FONT, LABEL_SIZE))
            .x_label_formatter(&|v| num(*v))
            .y_label_formatter(&|v| num(*v))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;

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
            chart.draw_series(DashedLineSeries::new(line, 8, 6, GREY.stroke_width(2)))?;
        }
        chart.draw_series(LineSeries::new(up.iter().copied(), UPPER.stroke_width(3)))?;
        chart.draw_series(LineSeries::new(down.iter().copied(), LOWER.stroke_width(3)))?;
        let cusp = (3.0, to_y(3.0, cusp_r));
        chart.draw_series(std::iter::once(Circle::new(cusp, 6, BLACK.filled())))?;

        let centred = (FONT, note_size)
            .into_font()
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

// ---------------------------------------------------------------------------------------------
// 2. Branch diagram (Fig. 2)
// ---------------------------------------------------------------------------------------------

/// The paper's Fig. 2: the equilibrium branch in the (r*, r) plane, `r* = f(κ, r)` for r in
/// `(0, r_max]`, stable segments solid blue and unstable ones dashed red (classified from the
/// eigenvalues of the Jacobian (49) by [`classify`]), the folds (κ > 3) marked and annotated with
/// their load torques, and Hopf points (from [`hopf_points`], 4000 scan intervals) marked and
/// annotated if there are any. A change of stability at neither a fold nor a located Hopf point
/// (a crossing the Hopf scan missed) is marked with a cross. The top axis gives the load as T_m
/// (N·m); the title gives κ and the drive.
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
    let folds: Vec<(f64, &str)> = fold_currents(kappa)
        .map(|(r1, r2)| vec![(r1, "upper fold"), (r2, "lower fold")])
        .unwrap_or_default()
        .into_iter()
        .filter(|&(r, _)| r <= r_max)
        .collect();
    let hopf = hopf_points(cl, r_max, 4000).map_err(|e| invalid(path, e.to_string()))?;

    let n = 2000;
    let mut rs: Vec<f64> = std::iter::once(r_max * 1e-4)
        .chain((1..=n).map(|i| r_max * i as f64 / n as f64))
        .chain(folds.iter().map(|&(r, _)| r))
        .chain(hopf.iter().map(|h| h.r))
        .collect();
    rs.sort_by(f64::total_cmp);
    rs.dedup();

    // Runs of equal stability; consecutive runs share their boundary point.
    let mut runs: Vec<(bool, Vec<(f64, f64)>)> = Vec::new();
    for &r in &rs {
        let p = (f(kappa, r), r);
        let stable = match classify(&cl.jacobian(r)).map_err(|e| invalid(path, e.to_string()))? {
            Stability::Stable => true,
            Stability::Unstable => false,
            Stability::Critical => runs.last().is_none_or(|run| run.0),
        };
        match runs.last_mut() {
            Some((s, pts)) if *s == stable => pts.push(p),
            _ => {
                let mut pts = Vec::new();
                if let Some(&q) = runs.last().and_then(|run| run.1.last()) {
                    pts.push(q);
                }
                pts.push(p);
                runs.push((stable, pts));
            }
        }
    }

    // Stability changes that are neither a fold nor a located Hopf point: the Hopf scan can
    // miss a crossing (see the module doc of `ifoc_theory::hopf`), so they are shown, not hidden.
    let tol = 3.0 * r_max / n as f64;
    let unlocated: Vec<(f64, f64)> = runs
        .iter()
        .skip(1)
        .filter_map(|run| run.1.first().copied())
        .filter(|&(_, r)| {
            !folds.iter().any(|&(rf, _)| (rf - r).abs() <= tol)
                && !hopf.iter().any(|h| (h.r - r).abs() <= tol)
        })
        .collect();

    // Annotations, two lines each: the upper fold's to its right, the lower fold's and the Hopf
    // points' to their left (the branch continues to the right of both).
    let fold_text: Vec<(f64, [String; 2])> = folds
        .iter()
        .map(|&(r, name)| {
            let t = cl.load_for_r_star(f(kappa, r));
            (r, [name.to_owned(), format!("T_m = {t:.3} N·m")])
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

    let x_max = rs
        .iter()
        .map(|&r| f(kappa, r))
        .fold(0.0, f64::max)
        .max(1e-9);
    let (mut x0, mut x1) = (-0.03 * x_max, 1.05 * x_max);
    // Widen the r* range until the annotations fit inside the plotting area.
    let phi_r = f64::from(right_px) / PLOT_PX;
    let phi_l = f64::from(left_px) / PLOT_PX;
    for _ in 0..4 {
        if let Some((r, _)) = fold_text.iter().find(|(_, t)| t[0] == "upper fold") {
            x1 = x1.max((f(kappa, *r) - phi_r * x0) / (1.0 - phi_r));
        }
        let leftmost = fold_text
            .iter()
            .filter(|(_, t)| t[0] == "lower fold")
            .map(|(r, _)| f(kappa, *r))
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
    if runs.iter().any(|run| !run.0) {
        legend.add(
            Swatch::Dashed(UNSTABLE, 3),
            "unstable equilibrium (some Re λ > 0)",
        );
    }
    if !folds.is_empty() {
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
        let mut chart = ChartBuilder::on(root)
            .caption(caption, (FONT, CAPTION_SIZE))
            .margin(MARGIN)
            .x_label_area_size(X_AREA)
            .top_x_label_area_size(X_AREA)
            .y_label_area_size(Y_AREA)
            .build_cartesian_2d(x0..x1, y0..y1)?
            .set_secondary_coord(cl.load_for_r_star(x0)..cl.load_for_r_star(x1), y0..y1);
        chart
            .configure_mesh()
            .x_desc(R_STAR_DESC)
            .y_desc(R_DESC)
            .axis_desc_style((FONT, DESC_SIZE))
            .label_style((FONT, LABEL_SIZE))
            .x_label_formatter(&|v| num(*v))
            .y_label_formatter(&|v| num(*v))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        chart
            .configure_secondary_axes()
            .x_desc(LOAD_DESC)
            .axis_desc_style((FONT, DESC_SIZE))
            .label_style((FONT, LABEL_SIZE))
            .x_label_formatter(&|v| num(*v))
            .draw()?;

        for (stable, pts) in &runs {
            if *stable {
                chart.draw_series(LineSeries::new(pts.iter().copied(), STABLE.stroke_width(3)))?;
            } else {
                chart.draw_series(DashedLineSeries::new(
                    pts.iter().copied(),
                    9,
                    6,
                    UNSTABLE.stroke_width(3),
                ))?;
            }
        }

        let note = (FONT, NOTE_SIZE).into_font().color(&BLACK);
        for (r, lines) in &fold_text {
            let right = lines[0] == "upper fold";
            // The upper fold's text sits above its right (the lower branch arrives from the
            // left just below it); the lower fold's is centred on its left.
            let (dx, dy, anchor) = if right {
                (12, -11, HPos::Left)
            } else {
                (-12, 0, HPos::Right)
            };
            let style = note.clone().pos(Pos::new(anchor, VPos::Center));
            let marker = EmptyElement::at((f(kappa, *r), *r))
                + Circle::new((0, 0), 6, BLACK.filled())
                + Text::new(lines[0].clone(), (dx, dy - 9), style.clone())
                + Text::new(lines[1].clone(), (dx, dy + 9), style);
            chart.draw_series(std::iter::once(marker))?;
        }
        let style = note.clone().pos(Pos::new(HPos::Right, VPos::Center));
        for (i, (h, lines)) in hopf.iter().zip(&hopf_text).enumerate() {
            let dy = -44 - 40 * i as i32;
            let marker = EmptyElement::at((h.r_star, h.r))
                + TriangleMarker::new((0, 0), 9, HOPF_LOSE.filled())
                + Text::new(lines[0].clone(), (-14, dy), style.clone())
                + Text::new(lines[1].clone(), (-14, dy + 18), style.clone());
            chart.draw_series(std::iter::once(marker))?;
        }
        chart.draw_series(
            unlocated
                .iter()
                .map(|&p| Cross::new(p, 7, BLACK.stroke_width(3))),
        )?;
        if folds.is_empty() && hopf.is_empty() {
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

// ---------------------------------------------------------------------------------------------
// 3. Theorem-1 certified region
// ---------------------------------------------------------------------------------------------

/// The fold curves as load torque (N·m) for κ in `(k0, k1)`, clipped to the `(κ, T_m)` box:
/// `(upper pieces, lower pieces)`.
fn fold_curves_nm(cl: &ClosedLoop, (k0, k1): (f64, f64), (t0, t1): (f64, f64)) -> (Pieces, Pieces) {
    let locus = fold_curve(k0, k1, 600);
    let nm = |kappa: f64, r_star: f64| ClosedLoop { kappa, ..*cl }.load_for_r_star(r_star);
    let up: Vec<(f64, f64)> = locus.iter().map(|&(k, _, u)| (k, nm(k, u))).collect();
    let down: Vec<(f64, f64)> = locus.iter().map(|&(k, d, _)| (k, nm(k, d))).collect();
    (
        clip(&up, (k0, k1), (t0, t1)),
        clip(&down, (k0, k1), (t0, t1)),
    )
}

/// Adds the legend entries of the fold curves that are visible.
fn legend_folds(legend: &mut Legend, up: &Pieces, down: &Pieces) {
    if !up.is_empty() {
        legend.add(Swatch::Line(UPPER, 3), "upper fold T_m(r*_up)");
    }
    if !down.is_empty() {
        legend.add(Swatch::Line(LOWER, 3), "lower fold T_m(r*_down)");
    }
}

/// Draws clipped fold curves on a (κ, T_m) chart.
fn draw_fold_pieces<CT>(
    chart: &mut ChartContext<'_, SVGBackend<'_>, CT>,
    up: &Pieces,
    down: &Pieces,
) -> Result<(), Fail>
where
    CT: CoordTranslate<From = (f64, f64)>,
{
    for (pieces, colour) in [(up, UPPER), (down, LOWER)] {
        for piece in pieces {
            chart.draw_series(LineSeries::new(
                piece.iter().copied(),
                colour.stroke_width(3),
            ))?;
        }
    }
    Ok(())
}

/// The Theorem-1 certified region in the (κ, T_m) plane: an `n × n` grid, κ log-spaced over
/// `kappa_range` and T_m linear over `load_range_nm`, each cell filled where
/// [`certified`]`(&ClosedLoop { kappa, ..*cl }, cl.r_star_for_load(t_m))` holds at the cell's
/// centre (a unique equilibrium at which Q(m) ≻ 0 for some m > 0). The fold curves (κ > 3) are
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
    let k_edges = geomspace(k0, k1, n + 1);
    let t_edge = |j: usize| t0 + (t1 - t0) * j as f64 / n as f64;
    // One rectangle per vertical run of certified cells.
    let mut cells: Vec<[(f64, f64); 2]> = Vec::new();
    let mut count = 0usize;
    for i in 0..n {
        let at = ClosedLoop {
            kappa: (k_edges[i] * k_edges[i + 1]).sqrt(),
            ..*cl
        };
        let mut run_start: Option<usize> = None;
        for j in 0..=n {
            let ok = j < n && certified(&at, cl.r_star_for_load(0.5 * (t_edge(j) + t_edge(j + 1))));
            count += usize::from(ok);
            match (ok, run_start) {
                (true, None) => run_start = Some(j),
                (false, Some(s)) => {
                    cells.push([(k_edges[i], t_edge(s)), (k_edges[i + 1], t_edge(j))]);
                    run_start = None;
                }
                _ => {}
            }
        }
    }
    let (up, down) = fold_curves_nm(cl, kappa_range, load_range_nm);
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
        let mut chart = ChartBuilder::on(root)
            .caption(caption, (FONT, CAPTION_SIZE))
            .margin(MARGIN)
            .x_label_area_size(X_AREA)
            .y_label_area_size(Y_AREA)
            .build_cartesian_2d((k0..k1).log_scale().with_key_points(ticks), t0..t1)?;
        chart
            .configure_mesh()
            .x_desc(KAPPA_DESC)
            .y_desc(LOAD_DESC)
            .axis_desc_style((FONT, DESC_SIZE))
            .label_style((FONT, LABEL_SIZE))
            .x_label_formatter(&|v| num(*v))
            .y_label_formatter(&|v| num(*v))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        chart.draw_series(
            cells
                .iter()
                .map(|&c| Rectangle::new(c, CERTIFIED.mix(CERTIFIED_ALPHA).filled())),
        )?;
        draw_fold_pieces(&mut chart, &up, &down)?;
        if tuned {
            chart.draw_series(DashedLineSeries::new(
                [(1.0, t0), (1.0, t1)],
                8,
                6,
                BLACK.stroke_width(2),
            ))?;
        }
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------
// 4. Hopf locus
// ---------------------------------------------------------------------------------------------

/// Hopf points of one kind: colour, legend label and (κ, T_m) positions.
type HopfGroup = (RGBColor, &'static str, Vec<(f64, f64)>);

/// The upper end of the r scan for `cl` so that the branch's load reaches `r_star_max`: the
/// largest root of (38) at that load, and at least 1.5 × the lower-fold current r2 (as in
/// `predict`).
fn r_max_for(cl: &ClosedLoop, r_star_max: f64) -> f64 {
    equilibrium_currents(cl.kappa, r_star_max)
        .as_slice()
        .last()
        .copied()
        .unwrap_or(1.0)
        .max(fold_currents(cl.kappa).map_or(0.0, |(_, r2)| 1.5 * r2))
}

/// The Hopf points of the branch for `n` log-spaced κ in `kappa_range`, in the (κ, T_m) plane:
/// for each κ the branch is scanned by [`hopf_points`] (4000 intervals) for r up to where its
/// load reaches `load_max_nm`, and the points with `T_m ≤ load_max_nm` are drawn, coloured by
/// whether stability is lost or regained as r rises. The fold curves are drawn for reference,
/// with a note of how close the Hopf loads are to the lower fold. `cl.kappa` is not used. Only
/// the crossings [`hopf_points`] locates are drawn: it can miss one whose scan interval also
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
    let r_star_max = cl.r_star_for_load(load_max_nm);
    if !(load_max_nm.is_finite() && r_star_max > 0.0) {
        return Err(invalid(
            path,
            format!(
                "load_max_nm = {load_max_nm} must be finite and above the zero-torque load \
                 {t0:.4} N·m"
            ),
        ));
    }
    let mut points: Vec<HopfPoint> = Vec::new();
    for kappa in geomspace(kappa_range.0, kappa_range.1, n) {
        let at = ClosedLoop { kappa, ..*cl };
        points.extend(
            hopf_points(&at, r_max_for(&at, r_star_max), 4000)
                .map_err(|e| invalid(path, e.to_string()))?
                .into_iter()
                .filter(|h| h.load_nm <= load_max_nm),
        );
    }
    let found = !points.is_empty();
    let pad = 0.03 * (load_max_nm - t0);
    let (y0, y1) = (t0 - pad, load_max_nm + pad);
    let (k0, k1) = kappa_range;
    let (up, down) = fold_curves_nm(cl, kappa_range, (y0, y1));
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
    let fold_gap = points
        .iter()
        .filter_map(|h| {
            let (down, _) = fold_loads(h.kappa)?;
            Some(
                (h.load_nm
                    - ClosedLoop {
                        kappa: h.kappa,
                        ..*cl
                    }
                    .load_for_r_star(down))
                .abs(),
            )
        })
        .reduce(f64::max);
    let mut legend = Legend::default();
    for (colour, label, pts) in &groups {
        if !pts.is_empty() {
            legend.add(Swatch::Dot(*colour), *label);
        }
    }
    legend_folds(&mut legend, &up, &down);
    let ticks = log_ticks(k0, k1);

    render(path, &legend, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(caption, (FONT, CAPTION_SIZE))
            .margin(MARGIN)
            .x_label_area_size(X_AREA)
            .y_label_area_size(Y_AREA)
            .build_cartesian_2d((k0..k1).log_scale().with_key_points(ticks), y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(KAPPA_DESC)
            .y_desc(LOAD_DESC)
            .axis_desc_style((FONT, DESC_SIZE))
            .label_style((FONT, LABEL_SIZE))
            .x_label_formatter(&|v| num(*v))
            .y_label_formatter(&|v| num(*v))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        draw_fold_pieces(&mut chart, &up, &down)?;
        for (colour, _, pts) in &groups {
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
        }
        if let Some(gap) = fold_gap {
            chart.draw_series(std::iter::once(
                EmptyElement::at((k0, y1))
                    + Text::new(
                        format!("Hopf loads within {gap:.1e} N·m of the lower fold"),
                        (8, 6),
                        (FONT, NOTE_SIZE)
                            .into_font()
                            .color(&BLACK)
                            .pos(Pos::new(HPos::Left, VPos::Top)),
                    ),
            ))?;
        }
        if !found {
            chart.draw_series(std::iter::once(Text::new(
                format!("no Hopf point for T_m ≤ {} N·m", num(load_max_nm)),
                ((k0 * k1).sqrt(), y0 + 0.5 * (y1 - y0)),
                (FONT, NOTE_SIZE + 3)
                    .into_font()
                    .color(&BLACK)
                    .pos(Pos::new(HPos::Center, VPos::Center)),
            )))?;
        }
        Ok(())
    })?;
    Ok(found)
}

// ---------------------------------------------------------------------------------------------
// 5. Time series of a run (Figs. 3–4)
// ---------------------------------------------------------------------------------------------

/// Size of the time-series figure (pixels).
const TS_WIDTH: u32 = 900;
const TS_HEIGHT: u32 = 900;
/// Height of the figure's title band (pixels).
const TS_CAPTION: u32 = 36;
/// Width of the value-label area left of each panel: wider than [`Y_AREA`], as a speed held
/// near its reference gets tick labels such as "99.965".
const TS_Y_AREA: u32 = 82;
/// Space above each panel's plotting area, and the tick-mark strip under the upper two panels.
const TS_GAP: u32 = 8;
/// At most this many points are drawn per series (see [`min_max_indices`]).
const MAX_SERIES_POINTS: usize = 4000;
/// Jump annotations written out; further jumps get their marker line and a summary line.
const MAX_JUMP_LABELS: usize = 4;
/// Height of one jump annotation line (pixels).
const JUMP_LABEL_ROW: u32 = 21;

const SPEED: RGBColor = RGBColor(31, 119, 180);
const IQ: RGBColor = RGBColor(214, 39, 40);
const ID: RGBColor = RGBColor(44, 160, 44);
const TORQUE_E: RGBColor = RGBColor(255, 127, 14);
const JUMP: RGBColor = RGBColor(148, 103, 189);

const TIME_DESC: &str = "time t (s)";
const SPEED_DESC: &str = "speed (rad/s)";
const CURRENT_DESC: &str = "stator currents (A)";
const TORQUE_DESC: &str = "torque (N·m)";

/// Indices of the samples of `ys` to draw, in increasing order, so that at most about
/// `max_points` remain: every finite sample if there are few enough; otherwise the first and the
/// last finite sample and, in each of `max_points / 2` runs of consecutive samples of (nearly)
/// equal length, the one with the smallest and the one with the largest value, or only the first
/// finite one if they differ by no more than `tol` (less than a pixel: drawing both would only
/// add a zigzag whose line joins stick out as spikes). Extremes further apart are kept, so a
/// spike or a jump narrower than a run is drawn at its full height. Non-finite samples are never
/// picked.
fn min_max_indices(ys: &[f64], max_points: usize, tol: f64) -> Vec<usize> {
    let finite = |i: &usize| ys[*i].is_finite();
    if ys.len() <= max_points.max(2) {
        return (0..ys.len()).filter(finite).collect();
    }
    let buckets = (max_points / 2).max(1);
    let mut out: Vec<usize> = Vec::with_capacity(2 * buckets + 2);
    out.extend((0..ys.len()).find(finite));
    for b in 0..buckets {
        let (lo, hi) = (b * ys.len() / buckets, (b + 1) * ys.len() / buckets);
        let mut extremes: Option<(usize, usize, usize)> = None;
        for i in (lo..hi).filter(finite) {
            extremes = Some(match extremes {
                None => (i, i, i),
                Some((first, mn, mx)) => (
                    first,
                    if ys[i] < ys[mn] { i } else { mn },
                    if ys[i] > ys[mx] { i } else { mx },
                ),
            });
        }
        match extremes {
            Some((first, mn, mx)) if ys[mx] - ys[mn] <= tol => out.push(first),
            Some((_, mn, mx)) => {
                out.push(mn.min(mx));
                out.push(mn.max(mx));
            }
            None => {}
        }
    }
    out.extend((0..ys.len()).rev().find(finite));
    out.dedup();
    out
}

/// A value range holding every finite value, padded by 6 % of its span (or ±0.5 around a
/// constant, ±1 when there is no finite value).
fn padded_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    if span <= 1e-12 * lo.abs().max(1.0) {
        let half = 0.5f64.max(0.05 * lo.abs());
        return (lo - half, hi + half);
    }
    (lo - 0.06 * span, hi + 0.06 * span)
}

/// One drawn curve of a panel.
struct Curve {
    points: Vec<(f64, f64)>,
    colour: RGBColor,
    width: u32,
    dashed: bool,
}

/// One panel of the time-series figure.
struct Panel {
    y_desc: &'static str,
    y_range: (f64, f64),
    curves: Vec<Curve>,
    /// Horizontal dashed lines: value and colour.
    levels: Vec<(f64, RGBColor)>,
    legend: Legend,
    /// Whether the jump annotations are written in this panel.
    jump_labels: bool,
}

/// A time series of a run in the style of the paper's Figs. 3–4: three panels stacked over a
/// shared time axis t (s), 900 × 900 px:
///
/// 1. speed: the rotor speed w and the speed reference w_ref (dashed), in rad/s;
/// 2. stator currents (A): the q-axis current u3 and the d-axis current u2;
/// 3. torque (N·m): the load T_m and the electrical torque T_e, with the predicted folds of
///    `folds` (if given) as horizontal dashed lines, the upper fold (where a rising load makes
///    the drive jump up) and the lower fold (where a falling load makes it jump down).
///
/// Every jump of `jumps` inside the trace's time span is marked by a vertical line at its
/// instant `t_jump` through all three panels and annotated in the torque panel with its
/// direction and load ("jump up at T_m = 2.781 N·m"; at most four annotations, then a count).
/// Each panel has its own legend under it; `title` is the figure's title.
///
/// Long traces are decimated: each series is drawn with at most about 4000 points, keeping the
/// smallest and largest sample of every run of consecutive samples (only one where they are less
/// than a pixel apart), so fast transients such as jumps keep their full height. Non-finite
/// values are left out. The value ranges hold all
/// samples, so nothing is cut off.
///
/// Needs at least two rows, with finite non-decreasing times spanning a positive interval;
/// otherwise [`PlotError::InvalidInput`] and no file is written.
pub fn run_timeseries(
    path: &Path,
    rows: &[crate::experiment::trace::TraceRow],
    folds: Option<&crate::experiment::checks::PredictedFolds>,
    jumps: &[crate::experiment::analysis::Jump],
    title: &str,
) -> Result<(), PlotError> {
    use crate::experiment::analysis::Direction;

    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        return Err(invalid(path, "the trace has no rows"));
    };
    if let Some(i) = rows.iter().position(|r| !r.t.is_finite()) {
        return Err(invalid(
            path,
            format!("row {i}: time t = {} is not finite", rows[i].t),
        ));
    }
    if let Some(i) = rows.windows(2).position(|w| w[1].t < w[0].t) {
        return Err(invalid(
            path,
            format!(
                "row {}: time goes backwards ({} s after {} s)",
                i + 1,
                rows[i + 1].t,
                rows[i].t
            ),
        ));
    }
    let (t0, t1) = (first.t, last.t);
    if t1 <= t0 {
        return Err(invalid(
            path,
            format!(
                "the trace must span a positive time ({} row(s), t = {t0} … {t1} s)",
                rows.len()
            ),
        ));
    }

    // Jumps in the time span, in time order, with their annotations.
    let mut shown: Vec<&crate::experiment::analysis::Jump> = jumps
        .iter()
        .filter(|j| j.t_jump.is_finite() && (t0..=t1).contains(&j.t_jump))
        .collect();
    shown.sort_by(|a, b| a.t_jump.total_cmp(&b.t_jump));
    let mut notes: Vec<(f64, String)> = shown
        .iter()
        .take(MAX_JUMP_LABELS)
        .map(|j| {
            let dir = match j.direction {
                Direction::Up => "up",
                Direction::Down => "down",
            };
            (
                j.t_jump,
                format!("jump {dir} at T_m = {:.3} N·m", j.load_nm),
            )
        })
        .collect();
    if shown.len() > MAX_JUMP_LABELS {
        notes.push((
            f64::NAN,
            format!(
                "… and {} more jumps (lines only)",
                shown.len() - MAX_JUMP_LABELS
            ),
        ));
    }

    type Field = fn(&crate::experiment::trace::TraceRow) -> f64;

    let mut speed_legend = Legend::default();
    speed_legend.add(Swatch::Line(SPEED, 3), "rotor speed w");
    speed_legend.add(Swatch::Dashed(BLACK, 2), "speed reference w_ref");

    let mut current_legend = Legend::default();
    current_legend.add(Swatch::Line(IQ, 2), "q-axis current u3 (torque)");
    current_legend.add(Swatch::Line(ID, 2), "d-axis current u2 (flux)");

    let mut levels: Vec<(f64, RGBColor)> = Vec::new();
    let mut torque_legend = Legend::default();
    torque_legend.add(Swatch::Line(BLACK, 2), "load torque T_m");
    torque_legend.add(Swatch::Line(TORQUE_E, 3), "electrical torque T_e");
    if let Some(f) = folds {
        if f.load_up_nm.is_finite() {
            levels.push((f.load_up_nm, UPPER));
            torque_legend.add(
                Swatch::Dashed(UPPER, 2),
                format!("predicted upper fold, jump up ({:.3} N·m)", f.load_up_nm),
            );
        }
        if f.load_down_nm.is_finite() {
            levels.push((f.load_down_nm, LOWER));
            torque_legend.add(
                Swatch::Dashed(LOWER, 2),
                format!(
                    "predicted lower fold, jump down ({:.3} N·m)",
                    f.load_down_nm
                ),
            );
        }
    }
    if !shown.is_empty() {
        torque_legend.add(Swatch::Line(JUMP, 2), "detected jump (current halfway)");
    }

    // Equal plotting heights: what is left after the title, the gaps, the time axis and the
    // legend strips, shared by three.
    let strips: u32 = [&speed_legend, &current_legend, &torque_legend]
        .iter()
        .map(|l| l.height(TS_WIDTH))
        .sum();
    let fixed = TS_CAPTION + 3 * TS_GAP + 2 * TS_GAP + X_AREA + strips;
    let plot_h = TS_HEIGHT.saturating_sub(fixed) / 3;

    // A panel's value range holds all its samples (and levels); its curves are decimated with a
    // tolerance of about a pixel of that range.
    let panel =
        |y_desc, legend, fields: &[(Field, RGBColor, u32, bool)], levels: Vec<(f64, RGBColor)>| {
            let y_range = padded_range(
                rows.iter()
                    .flat_map(|r| fields.iter().map(move |f| (f.0)(r)))
                    .chain(levels.iter().map(|l| l.0)),
            );
            let tol = 0.8 * (y_range.1 - y_range.0) / f64::from(plot_h.max(1));
            let curves = fields
                .iter()
                .map(|&(y, colour, width, dashed)| {
                    let ys: Vec<f64> = rows.iter().map(y).collect();
                    Curve {
                        points: min_max_indices(&ys, MAX_SERIES_POINTS, tol)
                            .into_iter()
                            .map(|i| (rows[i].t, ys[i]))
                            .collect(),
                        colour,
                        width,
                        dashed,
                    }
                })
                .collect();
            Panel {
                y_desc,
                y_range,
                curves,
                levels,
                legend,
                jump_labels: false,
            }
        };
    let speed = panel(
        SPEED_DESC,
        speed_legend,
        &[(|r| r.w, SPEED, 3, false), (|r| r.w_ref, BLACK, 2, true)],
        Vec::new(),
    );
    let currents = panel(
        CURRENT_DESC,
        current_legend,
        &[(|r| r.u2, ID, 2, false), (|r| r.u3, IQ, 2, false)],
        Vec::new(),
    );
    let mut torque = panel(
        TORQUE_DESC,
        torque_legend,
        &[
            (|r| r.t_e, TORQUE_E, 3, false),
            (|r| r.t_m, BLACK, 2, false),
        ],
        levels,
    );
    // Headroom in the torque panel for the jump annotations, so they never cover a curve.
    if !notes.is_empty() {
        torque.jump_labels = true;
        let band = 6 + JUMP_LABEL_ROW * notes.len() as u32;
        let (lo, hi) = torque.y_range;
        let frac = f64::from(band) / f64::from(plot_h.max(band + 40) - band);
        torque.y_range = (lo, hi + (hi - lo) * frac);
    }
    let panels = [speed, currents, torque];
    let plot_w = f64::from(TS_WIDTH - 2 * MARGIN - TS_Y_AREA);

    write_svg(path, (TS_WIDTH, TS_HEIGHT), |root| {
        let (head, mut rest) = root.split_vertically(TS_CAPTION);
        head.draw(&Text::new(
            title,
            (TS_WIDTH as i32 / 2, TS_CAPTION as i32 / 2 + 2),
            (FONT, CAPTION_SIZE)
                .into_font()
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Center)),
        ))?;
        for (k, panel) in panels.iter().enumerate() {
            let bottom = k + 1 == panels.len();
            let x_area = if bottom { X_AREA } else { TS_GAP };
            let strip = panel.legend.height(TS_WIDTH);
            let (area, below) = rest.split_vertically(TS_GAP + plot_h + x_area + strip);
            rest = below;
            let (chart_area, legend_area) = area.split_vertically(TS_GAP + plot_h + x_area);
            let (ya, yb) = panel.y_range;
            let mut chart = ChartBuilder::on(&chart_area)
                .margin_top(TS_GAP)
                .margin_left(MARGIN)
                .margin_right(MARGIN)
                .x_label_area_size(x_area)
                .y_label_area_size(TS_Y_AREA)
                .build_cartesian_2d(t0..t1, ya..yb)?;
            let mut mesh = chart.configure_mesh();
            mesh.y_desc(panel.y_desc)
                .axis_desc_style((FONT, DESC_SIZE))
                .label_style((FONT, LABEL_SIZE))
                .y_label_formatter(&|v| num(*v))
                .light_line_style(WHITE.mix(0.0));
            if bottom {
                mesh.x_desc(TIME_DESC).x_label_formatter(&|v| num(*v));
            } else {
                mesh.x_label_formatter(&|_| String::new());
            }
            mesh.draw()?;

            for &(level, colour) in &panel.levels {
                chart.draw_series(DashedLineSeries::new(
                    [(t0, level), (t1, level)],
                    10,
                    6,
                    colour.stroke_width(2),
                ))?;
            }
            for c in &panel.curves {
                if c.dashed {
                    chart.draw_series(DashedLineSeries::new(
                        c.points.iter().copied(),
                        8,
                        6,
                        c.colour.stroke_width(c.width),
                    ))?;
                } else {
                    chart.draw_series(LineSeries::new(
                        c.points.iter().copied(),
                        c.colour.stroke_width(c.width),
                    ))?;
                }
            }
            for j in &shown {
                chart.draw_series(LineSeries::new(
                    [(j.t_jump, ya), (j.t_jump, yb)],
                    JUMP.stroke_width(2),
                ))?;
            }
            if panel.jump_labels {
                let font = (FONT, NOTE_SIZE).into_font().color(&BLACK);
                for (i, (t, note)) in notes.iter().enumerate() {
                    let dy = 4 + (JUMP_LABEL_ROW * i as u32) as i32;
                    let w = text_px(note, NOTE_SIZE);
                    // The backdrop: a narrower estimate than `text_px`, which errs wide.
                    let bw = (note.chars().count() as f64 * f64::from(NOTE_SIZE) * 0.5) as i32;
                    // Beside its line, on the side with room; the summary line at the left.
                    let (at, dx, anchor) = if !t.is_finite() {
                        (t0, 6, HPos::Left)
                    } else if (t - t0) / (t1 - t0) * plot_w > f64::from(w + 12) {
                        (*t, -6, HPos::Right)
                    } else {
                        (*t, 6, HPos::Left)
                    };
                    let (x0, x1) = if matches!(anchor, HPos::Right) {
                        (dx - bw - 3, dx + 3)
                    } else {
                        (dx - 3, dx + bw + 3)
                    };
                    let label = EmptyElement::at((at, yb))
                        + Rectangle::new(
                            [(x0, dy), (x1, dy + JUMP_LABEL_ROW as i32 - 2)],
                            WHITE.mix(0.85).filled(),
                        )
                        + Text::new(
                            note.clone(),
                            (dx, dy + (JUMP_LABEL_ROW as i32 - 2) / 2),
                            font.clone().pos(Pos::new(anchor, VPos::Center)),
                        );
                    chart.draw_series(std::iter::once(label))?;
                }
            }
            panel.legend.draw(&legend_area, TS_WIDTH)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ifoc_controller::DriveSettings;
    use ifoc_plant::MotorParams;

    /// A fresh directory under the system temp dir, unique to this test and process.
    fn tmp_dir(name: &str) -> PathBuf {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let dir = std::env::temp_dir().join(format!(
            "ifoc-rig-plot-{}-{name}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Reads a written plot and checks that it looks like an SVG document.
    fn read_svg(path: &Path) -> String {
        assert!(path.is_file(), "{} was not written", path.display());
        let s = std::fs::read_to_string(path).unwrap();
        let head = s.trim_start();
        assert!(
            head.starts_with("<svg") || head.starts_with("<?xml"),
            "not SVG: {}",
            &s[..s.len().min(80)]
        );
        assert!(s.trim_end().ends_with("</svg>"), "truncated SVG");
        s
    }

    /// The contents of the SVG's `<text>` elements, trimmed and unescaped.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let body = &t[t.find('>')? + 1..];
                let end = body.find("</text>")?;
                Some(
                    body[..end]
                        .trim()
                        .replace("&lt;", "<")
                        .replace("&gt;", ">")
                        .replace("&amp;", "&"),
                )
            })
            .collect()
    }

    /// Asserts that each of `what` is the whole content of some `<text>` element.
    fn assert_texts(svg: &str, what: &[&str]) {
        let all = texts(svg);
        for w in what {
            assert!(
                all.iter().any(|t| t == w),
                "no text element {w:?} in {all:?}"
            );
        }
    }

    fn assert_has(svg: &str, what: &[&str]) {
        for w in what {
            assert!(svg.contains(w), "missing {w:?}");
        }
    }

    fn paper(kappa: f64) -> ClosedLoop {
        ClosedLoop {
            motor: MotorParams::PAPER_1CV,
            drive: DriveSettings::DEFAULT,
            w_ref: 100.0,
            kappa,
        }
    }

    /// A drive whose branch has Hopf points for κ around 6–10 (see `ifoc_theory::hopf` tests).
    fn hopf_drive(kappa: f64) -> ClosedLoop {
        ClosedLoop {
            drive: DriveSettings {
                u2_0: 2.5,
                kp: 0.4,
                ki: 9.0,
                iq_limit: None,
            },
            ..paper(kappa)
        }
    }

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

    #[test]
    fn branch_diagram_marks_folds_with_their_loads() {
        let dir = tmp_dir("branch");
        let path = dir.join("fig2.svg");
        let cl = paper(4.0);
        branch_diagram(&path, &cl, 3.0).unwrap();
        let svg = read_svg(&path);
        let (down, up) = fold_loads(4.0).unwrap();
        let up_text = format!("T_m = {:.3} N·m", cl.load_for_r_star(up));
        let down_text = format!("T_m = {:.3} N·m", cl.load_for_r_star(down));
        assert_ne!(up_text, down_text);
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
                &up_text,
                &down_text,
                "stable equilibrium (all Re λ < 0)",
                "unstable equilibrium (some Re λ > 0)",
                R_STAR_DESC,
                R_DESC,
                LOAD_DESC,
            ],
        );
        // κ = 4 with the default drive has no Hopf point (ifoc_theory::hopf tests).
        assert!(!svg.contains("Hopf"));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn branch_diagram_marks_hopf_points_and_handles_no_fold() {
        let dir = tmp_dir("branch-hopf");
        let path = dir.join("hopf.svg");
        let cl = hopf_drive(6.0);
        let hopf = hopf_points(&cl, 3.0, 4000).unwrap();
        assert!(!hopf.is_empty());
        branch_diagram(&path, &cl, 3.0).unwrap();
        let svg = read_svg(&path);
        let text = format!("Hopf: T_m = {:.3} N·m", hopf[0].load_nm);
        assert_has(&svg, &[&text, "Hopf point: a complex pair", "κ = 6 —"]);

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

    /// Every stability change on the branch is explained in the plot: at a fold, at a located
    /// Hopf point, or by the "stability change at no fold or located Hopf point" marker (the
    /// Hopf scan misses the crossing just past the lower fold for this drive at κ = 20).
    #[test]
    fn branch_diagram_marks_every_stability_change() {
        let dir = tmp_dir("branch-cross");
        let path = dir.join("k20.svg");
        let cl = hopf_drive(20.0);
        branch_diagram(&path, &cl, 3.0).unwrap();
        let svg = read_svg(&path);
        let (_, r2) = fold_currents(20.0).unwrap();
        // Just past the lower fold the branch is unstable (a complex pair in the right
        // half-plane) and it is stable again by r = 1.1.
        assert_eq!(
            classify(&cl.jacobian(r2 * 1.001)).unwrap(),
            Stability::Unstable
        );
        assert_eq!(classify(&cl.jacobian(1.1)).unwrap(), Stability::Stable);
        let located = hopf_points(&cl, 3.0, 4000)
            .unwrap()
            .iter()
            .any(|h| h.r > r2 && h.r < 1.1);
        let marker = "stability change at no fold or located Hopf point";
        if located {
            assert_has(&svg, &["Hopf point: a complex pair"]);
            assert!(!svg.contains(marker));
        } else {
            assert_has(&svg, &[marker]);
        }
        // κ = 4, default drive: every change is a fold, so no marker.
        branch_diagram(&path, &paper(4.0), 3.0).unwrap();
        assert!(!read_svg(&path).contains(marker));
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// Number of cells the plot reports as certified, read back from its legend.
    fn certified_count(svg: &str) -> usize {
        let i = svg.find("Q(m) ≻ 0 (").expect("certified legend") + "Q(m) ≻ 0 (".len();
        svg[i..].split(' ').next().unwrap().parse().unwrap()
    }

    #[test]
    fn certified_region_fills_the_certified_cells() {
        let dir = tmp_dir("cert");
        let path = dir.join("cert.svg");
        let cl = paper(1.0);
        let n = 30;
        certified_region(&path, &cl, (0.3, 30.0), (-1.0, 8.0), n).unwrap();
        let svg = read_svg(&path);
        assert_has(
            &svg,
            &[
                KAPPA_DESC,
                LOAD_DESC,
                "Theorem 1 certified region",
                "κ = 1 (exact tuning)",
                "upper fold T_m",
                "lower fold T_m",
                "#2CA02C",
            ],
        );
        // The reported count is the grid's, recomputed here cell by cell.
        let k = geomspace(0.3, 30.0, n + 1);
        let want: usize = (0..n)
            .map(|i| {
                let at = ClosedLoop {
                    kappa: (k[i] * k[i + 1]).sqrt(),
                    ..cl
                };
                (0..n)
                    .filter(|&j| {
                        let t = -1.0 + 9.0 * (j as f64 + 0.5) / n as f64;
                        certified(&at, cl.r_star_for_load(t))
                    })
                    .count()
            })
            .sum();
        assert!(want > 0 && want < n * n, "{want}");
        assert_eq!(certified_count(&svg), want);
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
        assert_has(&svg, &["Nothing certified by Theorem 1"]);
        assert_eq!(certified_count(&svg), 0);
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

    #[test]
    fn hopf_locus_reports_whether_hopf_points_exist() {
        let dir = tmp_dir("hopf");
        let with = dir.join("with.svg");
        assert!(hopf_locus(&with, &hopf_drive(1.0), (3.2, 20.0), 3.0, 25).unwrap());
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
            ],
        );
        assert!(!svg.contains("no Hopf point"));

        let without = dir.join("without.svg");
        assert!(!hopf_locus(&without, &paper(1.0), (0.5, 2.5), 5.0, 10).unwrap());
        let svg = read_svg(&without);
        assert_has(&svg, &["no Hopf point in range", LOAD_DESC]);
        assert!(!svg.contains("Hopf point, stability"));

        let bad = dir.join("bad.svg");
        assert!(hopf_locus(&bad, &paper(1.0), (1.0, 5.0), -1.0, 10).is_err());
        assert!(hopf_locus(&bad, &paper(1.0), (1.0, 5.0), f64::NAN, 10).is_err());
        assert!(hopf_locus(&bad, &paper(1.0), (1.0, 5.0), 3.0, 0).is_err());
        assert!(!bad.exists());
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

    #[test]
    fn fold_curve_starts_at_the_cusp_and_follows_fold_loads() {
        let c = fold_curve(3.0, 20.0, 200);
        let cusp = 3f64.sqrt() / 3.0;
        assert_eq!(c[0], (3.0, cusp, cusp));
        let &(k, d, u) = c.last().unwrap();
        assert_eq!((k, (d, u)), (20.0, fold_loads(20.0).unwrap()));
        for w in c.windows(2) {
            assert!(w[1].0 > w[0].0, "κ increasing");
            assert!(
                w[1].1 < w[0].1 && w[1].2 <= w[0].2 + 1e-12,
                "both curves fall"
            );
            assert!(w[1].1 < w[1].2, "lower below upper");
        }
        assert!(fold_curve(1.0, 2.5, 10).is_empty());
        assert_eq!(fold_curve(4.0, 5.0, 10)[0].0, 4.0);
    }

    #[test]
    fn log_ticks_are_in_range_and_spaced() {
        for (lo, hi) in [
            (0.2, 50.0),
            (0.3, 2.5),
            (3.2, 20.0),
            (1e-3, 1e6),
            (1.5, 2.5),
            (0.1, 100.0),
        ] {
            let t = log_ticks(lo, hi);
            assert!(t.len() >= 2, "({lo}, {hi}): {t:?}");
            assert!(
                t.iter()
                    .all(|&v| v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9)),
                "{t:?}"
            );
            assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
        }
        assert_eq!(log_ticks(0.3, 2.5), vec![0.3, 0.5, 1.0, 2.0]);
        assert_eq!(num(2.0), "2");
        assert_eq!(num(0.25), "0.25");
        assert_eq!(num(-0.00001), "-1.0e-5");
    }

    #[test]
    fn clip_keeps_curves_inside_the_box() {
        let pts = [(0.0, 0.0), (1.0, 2.0), (2.0, 0.0), (3.0, 0.5)];
        let pieces = clip(&pts, (0.0, 3.0), (0.0, 1.0));
        assert_eq!(pieces.len(), 2, "{pieces:?}");
        assert_eq!(pieces[0], vec![(0.0, 0.0), (0.5, 1.0)]);
        assert_eq!(pieces[1], vec![(1.5, 1.0), (2.0, 0.0), (3.0, 0.5)]);
        for p in pieces.iter().flatten() {
            assert!((0.0..=1.0).contains(&p.1));
        }
        assert!(clip(&[(0.0, 5.0), (1.0, 6.0)], (0.0, 1.0), (0.0, 1.0)).is_empty());
    }

    // -- time series ---------------------------------------------------------------------------

    use crate::experiment::analysis::{Direction, Jump};
    use crate::experiment::checks::PredictedFolds;
    use crate::experiment::trace::TraceRow;

    /// A slow load ramp 0 → 4 N·m over 40 s sampled every `dt`, with a jump of the q-current
    /// from about 2 A to 6 A (and a speed dip) centred at t = 30 s.
    fn ramp_rows(dt: f64) -> Vec<TraceRow> {
        let n = (40.0 / dt).round() as usize;
        (0..=n)
            .map(|i| {
                let t = i as f64 * dt;
                let t_m = 0.1 * t;
                let s = 1.0 / (1.0 + (-(t - 30.0) / 0.05).exp());
                let bump = (-((t - 30.0) / 0.2).powi(2)).exp();
                let u3 = 0.6 * t_m + 1.0 + 4.0 * s;
                TraceRow {
                    t,
                    w: 100.0 - 3.0 * bump,
                    w_ref: 100.0,
                    u2: 4.0,
                    u3,
                    t_m,
                    t_e: t_m + 0.8 * bump,
                    kappa: 4.0,
                    r: u3 / 4.0,
                    ..Default::default()
                }
            })
            .collect()
    }

    fn jump_at(t_jump: f64, direction: Direction, load_nm: f64) -> Jump {
        Jump {
            direction,
            t_start: t_jump - 0.1,
            t_jump,
            t_end: t_jump + 0.1,
            load_nm,
            load_rate_nm_s: 0.1,
            r_before: 0.5,
            r_after: 1.5,
            iq_before: 2.0,
            iq_after: 6.0,
            kappa: 4.0,
            w_ref: 100.0,
        }
    }

    const FOLDS: PredictedFolds = PredictedFolds {
        kappa: 4.0,
        load_up_nm: 2.75,
        load_down_nm: 2.385,
        quantization_nm: 1e-3,
    };

    /// How many `<polyline>`/`<line>` elements are stroked in `colour`.
    fn stroked(svg: &str, colour: RGBColor) -> usize {
        let hex = format!(
            "stroke=\"#{:02X}{:02X}{:02X}\"",
            colour.0, colour.1, colour.2
        );
        svg.split('<')
            .filter(|e| (e.starts_with("polyline") || e.starts_with("line")) && e.contains(&hex))
            .count()
    }

    #[test]
    fn run_timeseries_draws_three_panels_folds_and_jump_markers() {
        let dir = tmp_dir("ts");
        let path = dir.join("run.svg");
        let rows = ramp_rows(1e-3);
        let jumps = [jump_at(30.0, Direction::Up, 3.0012)];
        run_timeseries(&path, &rows, Some(&FOLDS), &jumps, "κ = 4, slow load ramp").unwrap();
        let svg = read_svg(&path);
        assert!(svg.contains("width=\"900\"") && svg.contains("height=\"900\""));
        assert_texts(
            &svg,
            &[
                "κ = 4, slow load ramp",
                SPEED_DESC,
                CURRENT_DESC,
                TORQUE_DESC,
                TIME_DESC,
                "rotor speed w",
                "speed reference w_ref",
                "q-axis current u3 (torque)",
                "d-axis current u2 (flux)",
                "load torque T_m",
                "electrical torque T_e",
                "predicted upper fold, jump up (2.750 N·m)",
                "predicted lower fold, jump down (2.385 N·m)",
                "detected jump (current halfway)",
                "jump up at T_m = 3.001 N·m",
            ],
        );
        // The time axis is labelled once, under the bottom panel.
        assert_eq!(texts(&svg).iter().filter(|t| *t == TIME_DESC).count(), 1);
        // One marker line per panel, plus the legend swatch.
        assert_eq!(stroked(&svg, JUMP), 3 + 1);
        // Each fold: a dashed level line (several dashes) plus its dashed legend swatch.
        assert!(stroked(&svg, UPPER) >= 10, "{}", stroked(&svg, UPPER));
        // 40 001 rows are decimated: six series of at most ~4000 points each, these smooth
        // ones mostly one point per run (2000 runs); w_ref is drawn as separate dashes.
        let points: usize = svg
            .split("points=\"")
            .skip(1)
            .map(|p| p[..p.find('"').unwrap()].split_whitespace().count())
            .sum();
        assert!(
            points < 6 * (MAX_SERIES_POINTS + 2) + 2000,
            "{points} points drawn"
        );
        assert!(
            points >= 5 * (MAX_SERIES_POINTS / 2),
            "{points} points drawn"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn run_timeseries_without_folds_or_jumps_draws_neither() {
        let dir = tmp_dir("ts-plain");
        let path = dir.join("plain.svg");
        let rows = ramp_rows(0.05);
        // A jump outside the trace's time span is not drawn.
        let outside = [jump_at(99.0, Direction::Down, 1.0)];
        run_timeseries(&path, &rows, None, &outside, "plain").unwrap();
        let svg = read_svg(&path);
        assert_texts(
            &svg,
            &[SPEED_DESC, CURRENT_DESC, TORQUE_DESC, "load torque T_m"],
        );
        assert!(
            !svg.contains("predicted") && !svg.contains("jump"),
            "fold or jump drawn"
        );
        assert_eq!(stroked(&svg, JUMP), 0);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn run_timeseries_labels_up_and_down_jumps_and_caps_the_annotations() {
        let dir = tmp_dir("ts-many");
        let path = dir.join("many.svg");
        let rows = ramp_rows(0.01);
        let mut jumps = vec![
            jump_at(12.0, Direction::Down, 1.2),
            jump_at(2.0, Direction::Up, 0.25),
        ];
        run_timeseries(&path, &rows, Some(&FOLDS), &jumps, "two").unwrap();
        let svg = read_svg(&path);
        assert_texts(
            &svg,
            &["jump up at T_m = 0.250 N·m", "jump down at T_m = 1.200 N·m"],
        );
        assert_eq!(stroked(&svg, JUMP), 2 * 3 + 1);

        jumps.extend((0..5).map(|i| jump_at(20.0 + i as f64, Direction::Up, 2.0)));
        run_timeseries(&path, &rows, Some(&FOLDS), &jumps, "seven").unwrap();
        let svg = read_svg(&path);
        let notes = texts(&svg)
            .into_iter()
            .filter(|t| t.starts_with("jump "))
            .count();
        assert_eq!(notes, MAX_JUMP_LABELS);
        assert_texts(&svg, &["… and 3 more jumps (lines only)"]);
        assert_eq!(stroked(&svg, JUMP), 7 * 3 + 1);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn run_timeseries_rejects_traces_without_a_time_span() {
        let dir = tmp_dir("ts-bad");
        let path = dir.join("bad.svg");
        let row = |t: f64| TraceRow {
            t,
            ..Default::default()
        };
        let cases: [Vec<TraceRow>; 4] = [
            Vec::new(),
            vec![row(1.0)],
            vec![row(0.0), row(f64::NAN), row(2.0)],
            vec![row(0.0), row(2.0), row(1.0)],
        ];
        for rows in cases {
            let err = run_timeseries(&path, &rows, Some(&FOLDS), &[], "bad").unwrap_err();
            assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
            assert!(err.to_string().contains("bad.svg"), "{err}");
        }
        assert!(!path.exists());
        // Non-finite values (not times) are only left out.
        let mut rows = ramp_rows(0.1);
        rows[5].w = f64::NAN;
        rows[6].t_e = f64::INFINITY;
        run_timeseries(&path, &rows, None, &[], "gaps").unwrap();
        assert!(!read_svg(&path).contains("NaN"));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn min_max_decimation_keeps_spikes_and_bounds_the_count() {
        let n = 1_000_003;
        let mut ys: Vec<f64> = (0..n).map(|i| (i as f64 * 1e-4).sin()).collect();
        ys[123_457] = 50.0;
        ys[765_433] = -50.0;
        ys[10] = f64::NAN;
        let idx = min_max_indices(&ys, 4000, 0.0);
        assert!(idx.len() <= 4002, "{}", idx.len());
        assert!(idx.len() >= 3000, "{}", idx.len());
        assert!(idx.windows(2).all(|w| w[0] < w[1]), "in order, no repeats");
        assert_eq!((idx[0], *idx.last().unwrap()), (0, n - 1));
        assert!(idx.contains(&123_457) && idx.contains(&765_433));
        assert!(!idx.contains(&10));
        // Runs whose extremes are within `tol` give one point, the others still two.
        let ramp: Vec<f64> = (0..n).map(|i| i as f64 * 1e-6).collect();
        assert!(min_max_indices(&ramp, 4000, 0.0).len() > 3900);
        let mut ramp_spike = ramp.clone();
        ramp_spike[500_001] = 3.0;
        let idx = min_max_indices(&ramp_spike, 4000, 0.01);
        assert!(idx.len() <= 2003, "{}", idx.len());
        assert!(idx.contains(&500_001));
        // Short series are drawn whole (less the non-finite samples).
        let short = [1.0, f64::NAN, 3.0, 2.0];
        assert_eq!(min_max_indices(&short, 4000, 0.0), vec![0, 2, 3]);
        assert!(min_max_indices(&[f64::NAN; 5000], 4000, 0.0).is_empty());
        assert_eq!(padded_range([2.0, 2.0]), (1.5, 2.5));
        assert_eq!(padded_range([f64::NAN]), (-1.0, 1.0));
        let (lo, hi) = padded_range([0.0, 10.0, f64::INFINITY]);
        assert!((lo + 0.6).abs() < 1e-12 && (hi - 10.6).abs() < 1e-12);
    }
}
