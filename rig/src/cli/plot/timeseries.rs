//! The time series of a run (the paper's Figs. 3–4): speed, currents and torques against time,
//! with the predicted folds and the detected jumps. The data is the trace itself, the folds of
//! [`crate::experiment::checks::PredictedFolds`] and the jumps of
//! [`crate::experiment::analysis`]; this file only decimates the series for drawing (at most
//! about 4000 points each, keeping spikes) and lays out the three panels.

use super::kit::*;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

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
/// Jumps shown again in a zoom column right of the panels, each over [`zoom_window`].
const MAX_ZOOMS: usize = 2;
/// Width of one zoom column (pixels) and of its value-label area.
const ZOOM_W: u32 = 300;
const ZOOM_Y_AREA: u32 = 60;

/// The time window of a jump's zoom: its transition `t_start … t_end` (from the analysis) with
/// as much again on each side, so the transition fills the middle third; at least 0.2 s wide
/// around `t_jump`, and inside the trace's `(t0, t1)`.
fn zoom_window(j: &crate::experiment::analysis::Jump, (t0, t1): (f64, f64)) -> (f64, f64) {
    let (a, b) = if j.t_start.is_finite() && j.t_end.is_finite() && j.t_end > j.t_start {
        (j.t_start, j.t_end)
    } else {
        (j.t_jump, j.t_jump)
    };
    let d = (b - a).max(0.1);
    let (lo, hi) = ((a - d).max(t0), (b + d).min(t1));
    if hi > lo {
        (lo, hi)
    } else {
        (t0, t1)
    }
}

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

/// A column of a trace row drawn as a curve.
type Field = fn(&crate::experiment::trace::TraceRow) -> f64;
/// A series of a panel: its column, colour, line width (px) and whether it is dashed.
type Series = (Field, RGBColor, u32, bool);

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
    /// Per zoom column, the value range and curves over its window.
    zooms: Vec<((f64, f64), Vec<Curve>)>,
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
/// Each panel has its own legend under it; `title` is the figure's title. The first two jumps
/// are shown again in zoom columns (300 px each, the figure widening to 1200 or 1500 px) right
/// of the panels, over their transition `t_start … t_end` with as much again on each side, each
/// panel's value range refitted to the window; the time series of a run without a jump stays
/// 900 px wide.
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
    let panel = |y_desc, legend, fields: &[Series], levels: Vec<(f64, RGBColor)>| {
        let y_range = padded_range(
            rows.iter()
                .flat_map(|r| fields.iter().map(move |f| (f.0)(r)))
                .chain(levels.iter().map(|l| l.0)),
        );
        let tol = 0.8 * (y_range.1 - y_range.0) / f64::from(plot_h.max(1));
        let curves = curves_of(rows, fields, tol);
        Panel {
            y_desc,
            y_range,
            zooms: Vec::new(),
            curves,
            levels,
            legend,
            jump_labels: false,
        }
    };
    let speed_fields: [Series; 2] = [(|r| r.w, SPEED, 3, false), (|r| r.w_ref, BLACK, 2, true)];
    let current_fields: [Series; 2] = [(|r| r.u2, ID, 2, false), (|r| r.u3, IQ, 2, false)];
    let torque_fields: [Series; 2] = [
        (|r| r.t_e, TORQUE_E, 3, false),
        (|r| r.t_m, BLACK, 2, false),
    ];
    let speed = panel(SPEED_DESC, speed_legend, &speed_fields, Vec::new());
    let currents = panel(CURRENT_DESC, current_legend, &current_fields, Vec::new());
    let mut torque = panel(TORQUE_DESC, torque_legend, &torque_fields, levels);
    // Headroom in the torque panel for the jump annotations, so they never cover a curve.
    if !notes.is_empty() {
        torque.jump_labels = true;
        let band = 6 + JUMP_LABEL_ROW * notes.len() as u32;
        let (lo, hi) = torque.y_range;
        let frac = f64::from(band) / f64::from(plot_h.max(band + 40) - band);
        torque.y_range = (lo, hi + (hi - lo) * frac);
    }
    let mut panels = [speed, currents, torque];
    let windows: Vec<(f64, f64)> = shown
        .iter()
        .take(MAX_ZOOMS)
        .map(|j| zoom_window(j, (t0, t1)))
        .collect();
    for (panel, fields) in
        panels
            .iter_mut()
            .zip([&speed_fields[..], &current_fields, &torque_fields])
    {
        panel.zooms = windows
            .iter()
            .map(|&(za, zb)| {
                let (lo, hi) = (
                    rows.partition_point(|r| r.t < za),
                    rows.partition_point(|r| r.t <= zb),
                );
                let window = &rows[lo..hi];
                let y_range = padded_range(
                    window
                        .iter()
                        .flat_map(|r| fields.iter().map(move |f| (f.0)(r))),
                );
                let tol = 0.8 * (y_range.1 - y_range.0) / f64::from(plot_h.max(1));
                (y_range, curves_of(window, fields, tol))
            })
            .collect();
    }
    let zoom_w = ZOOM_W * windows.len() as u32;
    let zoom_titles: Vec<String> = shown
        .iter()
        .zip(&windows)
        .map(|(j, _)| {
            let dir = match j.direction {
                Direction::Up => "up",
                Direction::Down => "down",
            };
            format!("zoom: jump {dir} at t = {:.2} s", j.t_jump)
        })
        .collect();
    let plot_w = f64::from(TS_WIDTH - 2 * MARGIN - TS_Y_AREA);

    write_svg(path, (TS_WIDTH + zoom_w, TS_HEIGHT), |root| {
        let (head, mut rest) = root.split_vertically(upx(TS_CAPTION));
        for (i, t) in zoom_titles.iter().enumerate() {
            let x = TS_WIDTH + ZOOM_W * i as u32 + ZOOM_W / 2;
            head.draw(&Text::new(
                t.as_str(),
                (px(x as i32), px(TS_CAPTION as i32 / 2 + 2)),
                font(NOTE_SIZE)
                    .color(&BLACK)
                    .pos(Pos::new(HPos::Center, VPos::Center)),
            ))?;
        }
        head.draw(&Text::new(
            title,
            (px(TS_WIDTH as i32 / 2), px(TS_CAPTION as i32 / 2 + 2)),
            font(CAPTION_SIZE)
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Center)),
        ))?;
        for (k, panel) in panels.iter().enumerate() {
            let bottom = k + 1 == panels.len();
            let x_area = if bottom { X_AREA } else { TS_GAP };
            let strip = panel.legend.height(TS_WIDTH);
            let (area, below) = rest.split_vertically(upx(TS_GAP + plot_h + x_area + strip));
            rest = below;
            let (chart_area, legend_area) = area.split_vertically(upx(TS_GAP + plot_h + x_area));
            let (chart_area, mut zoom_area) = chart_area.split_horizontally(upx(TS_WIDTH));
            for (i, ((za, zb), (ya, yb))) in windows
                .iter()
                .zip(&panel.zooms)
                .map(|(w, z)| (*w, z.0))
                .enumerate()
            {
                let (here, right) = zoom_area.split_horizontally(upx(ZOOM_W));
                zoom_area = right;
                let frame = Frame {
                    caption: None,
                    x_desc: bottom.then_some(TIME_DESC),
                    y_desc: "",
                    x_labels: bottom,
                    margin: [TS_GAP, 0, 0, MARGIN],
                    x_area,
                    top_x_area: 0,
                    y_area: ZOOM_Y_AREA,
                };
                let mut chart = frame.chart(&here, za..zb, ya..yb)?;
                for &(level, colour) in panel.levels.iter().filter(|l| (ya..=yb).contains(&l.0)) {
                    chart.draw_series(DashedLineSeries::new(
                        [(za, level), (zb, level)],
                        upx(10),
                        upx(6),
                        pen(colour, 2),
                    ))?;
                }
                draw_curves(&mut chart, &panel.zooms[i].1)?;
                for j in shown.iter().filter(|j| (za..=zb).contains(&j.t_jump)) {
                    chart.draw_series(LineSeries::new(
                        [(j.t_jump, ya), (j.t_jump, yb)],
                        pen(JUMP, 2),
                    ))?;
                }
            }
            let (ya, yb) = panel.y_range;
            let frame = Frame {
                caption: None,
                x_desc: bottom.then_some(TIME_DESC),
                y_desc: panel.y_desc,
                x_labels: bottom,
                margin: [TS_GAP, 0, MARGIN, MARGIN],
                x_area,
                top_x_area: 0,
                y_area: TS_Y_AREA,
            };
            let mut chart = frame.chart(&chart_area, t0..t1, ya..yb)?;

            for &(level, colour) in &panel.levels {
                chart.draw_series(DashedLineSeries::new(
                    [(t0, level), (t1, level)],
                    upx(10),
                    upx(6),
                    pen(colour, 2),
                ))?;
            }
            draw_curves(&mut chart, &panel.curves)?;
            for j in &shown {
                chart.draw_series(LineSeries::new(
                    [(j.t_jump, ya), (j.t_jump, yb)],
                    pen(JUMP, 2),
                ))?;
            }
            if panel.jump_labels {
                let font = font(NOTE_SIZE).color(&BLACK);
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
                            [
                                (px(x0), px(dy)),
                                (px(x1), px(dy + JUMP_LABEL_ROW as i32 - 2)),
                            ],
                            WHITE.mix(0.85).filled(),
                        )
                        + Text::new(
                            note.clone(),
                            (px(dx), px(dy + (JUMP_LABEL_ROW as i32 - 2) / 2)),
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

/// The curves of `fields` over `rows`, each decimated with tolerance `tol`.
fn curves_of(
    rows: &[crate::experiment::trace::TraceRow],
    fields: &[Series],
    tol: f64,
) -> Vec<Curve> {
    fields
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
        .collect()
}

/// Draws `curves` on `chart`, the dashed ones dashed.
fn draw_curves<CT>(
    chart: &mut ChartContext<'_, SVGBackend<'_>, CT>,
    curves: &[Curve],
) -> Result<(), Fail>
where
    CT: CoordTranslate<From = (f64, f64)>,
{
    for c in curves {
        if c.dashed {
            chart.draw_series(DashedLineSeries::new(
                c.points.iter().copied(),
                upx(8),
                upx(6),
                pen(c.colour, c.width),
            ))?;
        } else {
            chart.draw_series(LineSeries::new(
                c.points.iter().copied(),
                pen(c.colour, c.width),
            ))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {

    use super::super::test_support::*;
    use super::*;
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

    #[test]
    fn run_timeseries_draws_three_panels_folds_and_jump_markers() {
        let dir = tmp_dir("ts");
        let path = dir.join("run.svg");
        let rows = ramp_rows(1e-3);
        let jumps = [jump_at(30.0, Direction::Up, 3.0012)];
        run_timeseries(&path, &rows, Some(&FOLDS), &jumps, "κ = 4, slow load ramp").unwrap();
        let svg = read_svg(&path);
        // One jump: one zoom column right of the 900 px panels.
        assert!(svg.contains("width=\"1200\"") && svg.contains("height=\"900\""));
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
                "zoom: jump up at t = 30.00 s",
            ],
        );
        // The time axis is labelled once under the bottom panel and once under the zoom's.
        assert_eq!(texts(&svg).iter().filter(|t| *t == TIME_DESC).count(), 2);
        // One marker line per panel and per zoomed panel, plus the legend swatch.
        assert_eq!(stroked(&svg, JUMP), 3 + 3 + 1);
        // Each fold: a dashed level line (several dashes) plus its dashed legend swatch.
        assert!(stroked(&svg, UPPER) >= 10, "{}", stroked(&svg, UPPER));
        // 40 001 rows are decimated: six series of at most ~4000 points each, these smooth
        // ones mostly one point per run (2000 runs); w_ref is drawn as separate dashes. The
        // zoom draws the same six series over its window's rows.
        let (za, zb) = zoom_window(&jumps[0], (0.0, 40.0));
        let zoomed = rows.iter().filter(|r| (za..=zb).contains(&r.t)).count();
        let points: usize = svg
            .split("points=\"")
            .skip(1)
            .map(|p| p[..p.find('"').unwrap()].split_whitespace().count())
            .sum();
        assert!(
            points < 6 * (MAX_SERIES_POINTS + 2) + 2000 + 6 * zoomed.min(MAX_SERIES_POINTS + 2),
            "{points} points drawn"
        );
        assert!(
            points >= 5 * (MAX_SERIES_POINTS / 2),
            "{points} points drawn"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// The slow load ramp (0.1 N·m/s, about 5 px per second on screen) is drawn as a straight
    /// line, not as stair steps of whole pixels: its on-screen points take fractional values,
    /// successive points differ by less than a pixel, and none is further than 0.2 px from the
    /// line through them (rounding to whole pixels puts points up to 0.5 px off it).
    #[test]
    fn a_slow_ramp_is_drawn_with_sub_pixel_coordinates() {
        let dir = tmp_dir("ts-smooth");
        let path = dir.join("ramp.svg");
        run_timeseries(&path, &ramp_rows(0.02), None, &[], "ramp").unwrap();
        let svg = read_svg(&path);
        // The load T_m, the longest black polyline (w_ref is drawn as dashes).
        let ramp = longest_polyline(&svg, BLACK);
        assert!(ramp.len() > 1000, "{} points", ramp.len());
        let fractional = ramp
            .iter()
            .filter(|(_, y)| (y - y.round()).abs() > 1e-6)
            .count();
        assert!(
            fractional > ramp.len() / 2,
            "{fractional} of {} on-screen heights are not whole pixels",
            ramp.len()
        );
        for w in ramp.windows(2) {
            let (dx, dy) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
            assert!(dx > 0.0 && dx < 1.0 && dy.abs() < 1.0, "{w:?}");
        }
        let off = max_off_line(&ramp);
        assert!(off < 0.2, "a point {off} px off the ramp's line");
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// Where the 10 %–90 % rise of a rising or falling curve lies on screen: the x (display px)
    /// at which it first passes 10 % and 90 % of its change from first to last point.
    fn rise(pts: &[(f64, f64)]) -> (f64, f64) {
        let (y0, y1) = (pts[0].1, pts.last().unwrap().1);
        let at = |f: f64| {
            let level = y0 + f * (y1 - y0);
            pts.iter()
                .find(|p| (p.1 - level) * (y1 - y0).signum() >= 0.0)
                .unwrap()
                .0
        };
        (at(0.1), at(0.9))
    }

    /// The zoom frames the jump: the q-current's rise (0.22 s of a 40 s trace, a pixel in the
    /// main panel) spans a quarter of the zoom panel, whose time scale is over ten times the
    /// main panel's; the zoom's window holds the jump's transition from the analysis.
    #[test]
    fn the_zoom_frames_the_jump() {
        let dir = tmp_dir("ts-zoom");
        let path = dir.join("zoom.svg");
        let rows = ramp_rows(1e-3);
        let jumps = [jump_at(30.0, Direction::Up, 3.0)];
        run_timeseries(&path, &rows, Some(&FOLDS), &jumps, "zoom").unwrap();
        let svg = read_svg(&path);
        let curves: Vec<Vec<(f64, f64)>> = stroked_elements(&svg, IQ)
            .map(|e| polyline_xy(&svg, e))
            .filter(|p| p.len() > 10)
            .collect();
        let edge = f64::from(TS_WIDTH);
        let main = curves.iter().find(|p| p[0].0 < edge).unwrap();
        let zoom = curves.iter().find(|p| p[0].0 > edge).unwrap();
        let (z10, z90) = rise(zoom);
        let panel_w = f64::from(ZOOM_W - ZOOM_Y_AREA - MARGIN);
        assert!((z90 - z10) / panel_w > 0.25, "{z10}–{z90} of {panel_w} px");
        // Pixels per second: each curve runs from its first to its last row.
        let (za, zb) = zoom_window(&jumps[0], (0.0, 40.0));
        assert!(za < jumps[0].t_start && jumps[0].t_end < zb, "{za}–{zb}");
        let in_zoom: Vec<f64> = rows
            .iter()
            .map(|r| r.t)
            .filter(|t| (za..=zb).contains(t))
            .collect();
        let span = |p: &[(f64, f64)]| p.last().unwrap().0 - p[0].0;
        let zoom_px_s = span(zoom) / (in_zoom.last().unwrap() - in_zoom[0]);
        let main_px_s = span(main) / 40.0;
        assert!(
            zoom_px_s > 10.0 * main_px_s,
            "{zoom_px_s} vs {main_px_s} px/s"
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
        // No jump in the span: no zoom column.
        assert!(svg.contains("width=\"900\"") && !svg.contains("zoom"));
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
        // Both jumps zoomed, each zoom window holding its own jump only.
        assert_texts(
            &svg,
            &[
                "zoom: jump up at t = 2.00 s",
                "zoom: jump down at t = 12.00 s",
            ],
        );
        assert_eq!(stroked(&svg, JUMP), 2 * 3 + 1 + 2 * 3);

        jumps.extend((0..5).map(|i| jump_at(20.0 + i as f64, Direction::Up, 2.0)));
        run_timeseries(&path, &rows, Some(&FOLDS), &jumps, "seven").unwrap();
        let svg = read_svg(&path);
        let notes = texts(&svg)
            .into_iter()
            .filter(|t| t.starts_with("jump "))
            .count();
        assert_eq!(notes, MAX_JUMP_LABELS);
        assert_texts(&svg, &["… and 3 more jumps (lines only)"]);
        // Only the first two jumps get a zoom column.
        assert_eq!(stroked(&svg, JUMP), 7 * 3 + 1 + MAX_ZOOMS * 3);
        assert!(svg.contains("width=\"1500\""));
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
