//! The kit every plot is drawn with: the file and its errors, the palette, fonts and layout, the
//! legend strip under a chart, the chart frame (caption, axes, ticks and labels: `Frame`), tick
//! positions, number labels, clipping, the fold curves drawn over a (κ, T_m) chart, and the
//! checks of the inputs every plot shares. Drawing is done by `plotters` into an in-memory SVG,
//! written to disk in one go.
//!
//! `plotters`' SVG backend takes whole-pixel coordinates, which would draw a slowly varying curve
//! as stair steps. So every plot is drawn on a canvas [`SCALE`] times its display size, with every
//! length (font sizes, stroke widths, margins, label areas, tick marks, marker sizes, dashes,
//! offsets) scaled by [`SCALE`] here (`px`, `upx`, `font`, `pen`), and the SVG root keeps
//! the display size as `width`/`height` with a `viewBox` of the canvas: coordinates then have a
//! resolution of 1/[`SCALE`] pixel on screen while fonts, line weights and layout stay those of
//! the display size. Layout constants and `Frame` fields are in display pixels.

use ifoc_theory::closed_loop::ClosedLoop;
use ifoc_theory::figures::FoldLocus;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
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
/// Canvas pixels per display pixel: the resolution of the drawn coordinates is 1/`SCALE` px.
pub const SCALE: u32 = 10;

/// A length in display pixels as canvas pixels.
pub(super) const fn px(v: i32) -> i32 {
    v * SCALE as i32
}

/// A length in display pixels as canvas pixels (unsigned).
pub(super) const fn upx(v: u32) -> u32 {
    v * SCALE
}

/// The plots' font at `size` display pixels.
pub(super) fn font(size: u32) -> FontDesc<'static> {
    (FONT, f64::from(upx(size))).into_font()
}

/// A line of `colour` `width` display pixels wide.
pub(super) fn pen<C: Color>(colour: C, width: u32) -> ShapeStyle {
    colour.stroke_width(upx(width))
}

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

/// A drawing failure inside a render closure, turned into [`PlotError::Draw`] by [`render`].
pub(super) struct Fail(String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for Fail {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        Fail(e.to_string())
    }
}

pub(super) type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// Renders the chart with `draw` above the legend strip into an in-memory SVG of
/// [`WIDTH`] × [`HEIGHT`] display pixels and writes it to `path`.
pub(super) fn render(
    path: &Path,
    legend: &Legend,
    draw: impl FnOnce(&Area<'_>) -> Result<(), Fail>,
) -> Result<(), PlotError> {
    write_svg(path, (WIDTH, HEIGHT), |root| {
        let (chart, strip) = root.split_vertically(upx(HEIGHT - legend.height(WIDTH)));
        draw(&chart)?;
        legend.draw(&strip, WIDTH)
    })
}

/// Renders `draw` on a white canvas of `size` display pixels (the area `draw` gets is
/// [`SCALE`] times larger) into an in-memory SVG and writes it to `path`, the root's
/// `width`/`height` the display size and its `viewBox` the canvas.
pub(super) fn write_svg(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), Fail>,
) -> Result<(), PlotError> {
    let mut svg = String::new();
    let canvas = (upx(size.0), upx(size.1));
    {
        let root = SVGBackend::with_string(&mut svg, canvas).into_drawing_area();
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
    let drawn = format!("<svg width=\"{}\" height=\"{}\" ", canvas.0, canvas.1);
    let shown = format!("<svg width=\"{}\" height=\"{}\" ", size.0, size.1);
    if !svg.starts_with(&drawn) {
        return Err(PlotError::Draw {
            path: path.to_owned(),
            reason: format!("unexpected SVG root: {}", &svg[..svg.len().min(80)]),
        });
    }
    let svg = svg.replacen(&drawn, &shown, 1);
    std::fs::write(path, svg).map_err(|source| PlotError::Io {
        path: path.to_owned(),
        source,
    })
}

pub(super) fn invalid(path: &Path, reason: impl Into<String>) -> PlotError {
    PlotError::InvalidInput {
        path: path.to_owned(),
        reason: reason.into(),
    }
}

pub(super) const STABLE: RGBColor = RGBColor(31, 119, 180);
pub(super) const UNSTABLE: RGBColor = RGBColor(214, 39, 40);
pub(super) const UPPER: RGBColor = RGBColor(214, 39, 40);
pub(super) const LOWER: RGBColor = RGBColor(31, 119, 180);
pub(super) const HOPF_LOSE: RGBColor = RGBColor(255, 127, 14);
pub(super) const GREY: RGBColor = RGBColor(110, 110, 110);

pub(super) const FONT: &str = "sans-serif";
pub(super) const CAPTION_SIZE: u32 = 19;
pub(super) const DESC_SIZE: u32 = 18;
pub(super) const LABEL_SIZE: u32 = 15;
pub(super) const NOTE_SIZE: u32 = 15;

/// Chart layout shared by all plots (display pixels).
pub(super) const MARGIN: u32 = 15;
/// Length of the tick marks (display pixels; `plotters`' default at display size).
pub(super) const TICK: i32 = 5;
pub(super) const X_AREA: u32 = 50;
pub(super) const Y_AREA: u32 = 65;
/// Approximate width of the plotting area, for label placement and tick spacing.
pub(super) const PLOT_PX: f64 = (WIDTH - 2 * MARGIN - Y_AREA) as f64;

/// Samples of the fold locus drawn, in every plot that shows it.
pub(super) const LOCUS_SAMPLES: usize = 600;

pub(super) const KAPPA_DESC: &str = "degree of tuning κ = ĉ1/c1";
pub(super) const R_STAR_DESC: &str = "normalised load r*";
pub(super) const LOAD_DESC: &str = "load torque T_m (N·m)";

/// Rough rendered width (pixels) of `s` in the sans-serif font at `size`: a layout estimate only.
pub(super) fn text_px(s: &str, size: u32) -> i32 {
    (s.chars().count() as f64 * f64::from(size) * 0.58).ceil() as i32
}

/// What a legend entry shows next to its label.
#[derive(Debug, Clone, Copy)]
pub(super) enum Swatch {
    Line(RGBColor, u32),
    Dashed(RGBColor, u32),
    Fill(RGBColor, f64),
    Dot(RGBColor),
    Triangle(RGBColor),
    Cross(RGBColor),
}

/// A legend laid out in rows under the chart.
#[derive(Default)]
pub(super) struct Legend(Vec<(Swatch, String)>);

const LEGEND_ROW: i32 = 22;
const SWATCH_W: i32 = 26;
const ENTRY_GAP: i32 = 30;

impl Legend {
    pub(super) fn add(&mut self, swatch: Swatch, label: impl Into<String>) {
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
    pub(super) fn height(&self, width: u32) -> u32 {
        match self.rows(width).len() {
            0 => 0,
            n => n as u32 * LEGEND_ROW as u32 + 12,
        }
    }

    /// Draws the strip, centred, into `area` of width `strip_w` display pixels.
    pub(super) fn draw(&self, area: &Area<'_>, strip_w: u32) -> Result<(), Fail> {
        let font = font(LABEL_SIZE).color(&BLACK);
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
                let at = |dx: i32, dy: i32| (px(x + dx), px(y + dy));
                let line = vec![at(0, 0), at(SWATCH_W, 0)];
                let mid = at(SWATCH_W / 2, 0);
                match *swatch {
                    Swatch::Line(c, w) => area.draw(&PathElement::new(line, pen(c, w)))?,
                    Swatch::Dashed(c, w) => {
                        area.draw(&DashedPathElement::new(line, upx(6), upx(4), pen(c, w)))?
                    }
                    Swatch::Fill(c, a) => area.draw(&Rectangle::new(
                        [at(0, -7), at(SWATCH_W, 7)],
                        c.mix(a).filled(),
                    ))?,
                    Swatch::Dot(c) => area.draw(&Circle::new(mid, upx(5), c.filled()))?,
                    Swatch::Triangle(c) => {
                        area.draw(&TriangleMarker::new(mid, upx(8), c.filled()))?
                    }
                    Swatch::Cross(c) => area.draw(&Cross::new(mid, upx(6), pen(c, 3)))?,
                }
                area.draw(&Text::new(
                    label.as_str(),
                    at(SWATCH_W + 8, 0),
                    font.clone().pos(Pos::new(HPos::Left, VPos::Center)),
                ))?;
                x += Self::entry_px(label) + ENTRY_GAP;
            }
        }
        Ok(())
    }
}

/// The drive and speed reference, for titles.
pub(super) fn drive_label(cl: &ClosedLoop) -> String {
    format!(
        "u2⁰ = {} A, kp = {}, ki = {}, w_ref = {} rad/s",
        cl.drive.u2_0, cl.drive.kp, cl.drive.ki, cl.w_ref
    )
}

/// A number with at most four decimals and no trailing zeros (titles and tick labels).
pub(super) fn num(x: f64) -> String {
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

pub(super) fn finite_range(lo: f64, hi: f64) -> bool {
    lo.is_finite() && hi.is_finite() && lo < hi
}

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
pub(super) fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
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

/// Polyline pieces.
pub(super) type Pieces = Vec<Vec<(f64, f64)>>;

/// The parts of the polyline `pts` inside the box `[x0, x1] × [y0, y1]`, each segment clipped
/// (Liang–Barsky): `plotters` does not clip, so this keeps curves inside the plotting area.
pub(super) fn clip(pts: &[(f64, f64)], (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> Pieces {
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
pub(super) fn check_loop(path: &Path, cl: &ClosedLoop) -> Result<(), PlotError> {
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
pub(super) fn check_kappa_range(
    path: &Path,
    (k0, k1): (f64, f64),
    n: usize,
) -> Result<(), PlotError> {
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

/// The frame of a chart: its caption, margins, label areas, axis descriptions and tick labels,
/// all sizes in display pixels. [`Frame::new`] is the frame of the 800 × 600 theory plots; the
/// time series changes fields.
pub(super) struct Frame<'t> {
    /// The caption above the chart, if any.
    pub caption: Option<&'t str>,
    /// The description of the x axis, if any.
    pub x_desc: Option<&'t str>,
    /// The description of the y axis.
    pub y_desc: &'t str,
    /// Whether the x ticks are labelled.
    pub x_labels: bool,
    /// Margins around the chart: top, bottom, left, right (pixels).
    pub margin: [u32; 4],
    /// Height of the label area under the chart (pixels).
    pub x_area: u32,
    /// Height of the label area above the chart, for a secondary x axis (pixels; 0 for none).
    pub top_x_area: u32,
    /// Width of the label area left of the chart (pixels).
    pub y_area: u32,
}

fn tick_label(v: &f64) -> String {
    num(*v)
}

fn no_tick_label(_: &f64) -> String {
    String::new()
}

impl<'t> Frame<'t> {
    /// The frame of a theory plot: `caption` above, the axes described by `x_desc` and
    /// `y_desc`, numbers at the ticks, no grid lines.
    pub(super) fn new(caption: &'t str, x_desc: &'t str, y_desc: &'t str) -> Self {
        Frame {
            caption: Some(caption),
            x_desc: Some(x_desc),
            y_desc,
            x_labels: true,
            margin: [MARGIN; 4],
            x_area: X_AREA,
            top_x_area: 0,
            y_area: Y_AREA,
        }
    }

    /// Builds the chart over `x` × `y` in `area` and draws its frame: caption, axes, ticks and
    /// their labels, axis descriptions.
    #[allow(clippy::type_complexity)]
    pub(super) fn chart<'a, 'b, X, Y>(
        &self,
        area: &'a Area<'b>,
        x: X,
        y: Y,
    ) -> Result<
        ChartContext<'a, SVGBackend<'b>, Cartesian2d<X::CoordDescType, Y::CoordDescType>>,
        Fail,
    >
    where
        X: AsRangedCoord<Value = f64>,
        Y: AsRangedCoord<Value = f64>,
        X::CoordDescType: ValueFormatter<f64>,
        Y::CoordDescType: ValueFormatter<f64>,
    {
        let mut chart = self.build(area, x, y)?;
        self.draw_axes(&mut chart)?;
        Ok(chart)
    }

    /// Builds the chart over `x` × `y` in `area` with the caption drawn, but not the axes: for a
    /// chart that gets a secondary coordinate system before [`Frame::draw_axes`] (drawn before
    /// it, the primary axis would be labelled in the top label area as well).
    #[allow(clippy::type_complexity)]
    pub(super) fn build<'a, 'b, X, Y>(
        &self,
        area: &'a Area<'b>,
        x: X,
        y: Y,
    ) -> Result<
        ChartContext<'a, SVGBackend<'b>, Cartesian2d<X::CoordDescType, Y::CoordDescType>>,
        Fail,
    >
    where
        X: AsRangedCoord<Value = f64>,
        Y: AsRangedCoord<Value = f64>,
    {
        let [top, bottom, left, right] = self.margin.map(upx);
        let mut top = top;
        if let Some(caption) = self.caption {
            // Drawn as `ChartBuilder::caption` would at display size: centred inside the
            // margins, `min(h/2, 5 px)` below the top margin and as far above the chart
            // (`plotters` caps that padding at 5 canvas pixels, which would squeeze the title
            // band on the larger canvas).
            let style: TextStyle = font(CAPTION_SIZE).into();
            let (_, h) = area.estimate_text_size(caption, &style)?;
            let pad = (h / 2).min(upx(5));
            let (w, _) = area.dim_in_pixel();
            area.draw(&Text::new(
                caption,
                ((left + (w - left - right) / 2) as i32, (top + pad) as i32),
                style.pos(Pos::new(HPos::Center, VPos::Top)),
            ))?;
            top += 2 * pad + h;
        }
        let mut builder = ChartBuilder::on(area);
        builder
            .margin_top(top)
            .margin_bottom(bottom)
            .margin_left(left)
            .margin_right(right)
            .x_label_area_size(upx(self.x_area))
            .y_label_area_size(upx(self.y_area));
        if self.top_x_area > 0 {
            builder.top_x_label_area_size(upx(self.top_x_area));
        }
        Ok(builder.build_cartesian_2d(x, y)?)
    }

    /// Draws the primary axes of `chart`: ticks, their labels and the axis descriptions, no grid
    /// lines.
    pub(super) fn draw_axes<X, Y>(
        &self,
        chart: &mut ChartContext<'_, SVGBackend<'_>, Cartesian2d<X, Y>>,
    ) -> Result<(), Fail>
    where
        X: Ranged<ValueType = f64> + ValueFormatter<f64>,
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(self.y_desc)
            .axis_desc_style(font(DESC_SIZE))
            .label_style(font(LABEL_SIZE))
            .y_label_formatter(&tick_label)
            .axis_style(pen(BLACK, 1))
            .bold_line_style(pen(BLACK.mix(0.2), 1))
            .set_all_tick_mark_size(px(TICK))
            .light_line_style(WHITE.mix(0.0));
        if let Some(desc) = self.x_desc {
            mesh.x_desc(desc);
        }
        if self.x_labels {
            mesh.x_label_formatter(&tick_label);
        } else {
            mesh.x_label_formatter(&no_tick_label);
        }
        mesh.draw()?;
        Ok(())
    }
}

/// The fold curves of `locus` as load torque (N·m) of `cl`'s drive, clipped to the box
/// `(k0, k1) × (t0, t1)` of a (κ, T_m) chart: `(upper pieces, lower pieces)`.
pub(super) fn fold_curves_nm(
    cl: &ClosedLoop,
    locus: &FoldLocus,
    (k0, k1): (f64, f64),
    (t0, t1): (f64, f64),
) -> (Pieces, Pieces) {
    let nm = |kappa: f64, r_star: f64| ClosedLoop { kappa, ..*cl }.load_for_r_star(r_star);
    let up: Vec<(f64, f64)> = locus
        .points
        .iter()
        .map(|p| (p.kappa, nm(p.kappa, p.r_star_up)))
        .collect();
    let down: Vec<(f64, f64)> = locus
        .points
        .iter()
        .map(|p| (p.kappa, nm(p.kappa, p.r_star_down)))
        .collect();
    (
        clip(&up, (k0, k1), (t0, t1)),
        clip(&down, (k0, k1), (t0, t1)),
    )
}

/// Adds the legend entries of the fold curves that are visible.
pub(super) fn legend_folds(legend: &mut Legend, up: &Pieces, down: &Pieces) {
    if !up.is_empty() {
        legend.add(Swatch::Line(UPPER, 3), "upper fold T_m(r*_up)");
    }
    if !down.is_empty() {
        legend.add(Swatch::Line(LOWER, 3), "lower fold T_m(r*_down)");
    }
}

/// Draws clipped fold curves on a (κ, T_m) chart.
pub(super) fn draw_fold_pieces<CT>(
    chart: &mut ChartContext<'_, SVGBackend<'_>, CT>,
    up: &Pieces,
    down: &Pieces,
) -> Result<(), Fail>
where
    CT: CoordTranslate<From = (f64, f64)>,
{
    for (pieces, colour) in [(up, UPPER), (down, LOWER)] {
        for piece in pieces {
            chart.draw_series(LineSeries::new(piece.iter().copied(), pen(colour, 3)))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
