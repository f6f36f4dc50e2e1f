//! Jump detection from traces alone, and the hysteresis width; the checks of a run against the
//! theory are in [`crate::experiment::checks`].
//!
//! A *jump* is the operating point leaving its branch of equilibria for another one: the
//! current level `r = u3/u2⁰` changes fast and by much while the load barely moves and κ and the
//! speed reference stay put. The detector never looks at the prediction; it sees the trace and the
//! drive's torque scale (to express load changes as r*).
//!
//! Algorithm: smooth r with a centred moving average (`smooth_s`), differentiate it over the same
//! window, mark samples where |dr/dt| exceeds `rate_threshold`, merge marks closer than
//! `merge_gap_s`, widen each interval to where the rate falls below a quarter of the threshold,
//! and keep intervals with |Δr| ≥ `min_step` and |Δr| ≥ `slope_ratio` · |Δr*| during which κ and
//! w_ref are constant (from `settle_s` before). The jump instant is where r crosses halfway
//! between its levels before and after; the jump load is T_m at that instant. This instant lies
//! after the fold on a rising load: at the fold r is still at the fold current r1, below halfway.

use crate::experiment::trace::TraceRow;
use serde::Serialize;

/// Tuning of the jump detector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct JumpConfig {
    /// Moving-average window for r (s).
    pub smooth_s: f64,
    /// |dr/dt| above which r is moving fast (1/s).
    pub rate_threshold: f64,
    /// Smallest |Δr| that counts as a jump.
    pub min_step: f64,
    /// A jump moves r at least this many times more than the load moves r*.
    pub slope_ratio: f64,
    /// Fast intervals closer than this are one transition (s).
    pub merge_gap_s: f64,
    /// κ and w_ref must have been constant this long before a transition (s).
    pub settle_s: f64,
}

impl Default for JumpConfig {
    fn default() -> Self {
        JumpConfig {
            smooth_s: 0.01,
            rate_threshold: 0.5,
            min_step: 0.1,
            slope_ratio: 5.0,
            merge_gap_s: 0.2,
            settle_s: 1.0,
        }
    }
}

/// Direction of a jump.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// To a higher current level.
    Up,
    /// To a lower current level.
    Down,
}

/// A detected jump.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Jump {
    /// Up or down.
    pub direction: Direction,
    /// Start of the fast transition (s).
    pub t_start: f64,
    /// The jump instant: r halfway between before and after (s).
    pub t_jump: f64,
    /// End of the fast transition (s).
    pub t_end: f64,
    /// Load torque at the jump instant (N·m).
    pub load_nm: f64,
    /// Rate of change of the load at the jump (N·m/s).
    pub load_rate_nm_s: f64,
    /// r before and after.
    pub r_before: f64,
    /// r after the transition.
    pub r_after: f64,
    /// q-current before (A).
    pub iq_before: f64,
    /// q-current after (A).
    pub iq_after: f64,
    /// κ in force at the jump instant (the first sample at or after it).
    pub kappa: f64,
    /// Speed reference in force at the jump instant (rad/s).
    pub w_ref: f64,
}

/// Centred moving average over `half` samples each side (fewer at the ends). Each window is
/// summed on its own, in order, so a value depends only on the samples of its window: the same
/// whichever stretch of the trace it is computed in (a running prefix sum would carry the
/// rounding of everything before, and move threshold decisions between stretches).
fn moving_average(x: &[f64], half: usize) -> Vec<f64> {
    (0..x.len())
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(x.len());
            x[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect()
}

fn interp_at(rows: &[TraceRow], i: usize, frac: f64, f: impl Fn(&TraceRow) -> f64) -> f64 {
    if i + 1 >= rows.len() {
        return f(&rows[rows.len() - 1]);
    }
    f(&rows[i]) + frac * (f(&rows[i + 1]) - f(&rows[i]))
}

/// Finds the jumps in a trace. `torque_scale_nm` is c5 c2 (u2⁰)² / c1 (N·m per unit of r*).
pub fn detect_jumps(rows: &[TraceRow], torque_scale_nm: f64, cfg: &JumpConfig) -> Vec<Jump> {
    match rows.first() {
        Some(first) => detect_jumps_in(rows, first.t, torque_scale_nm, cfg),
        None => Vec::new(),
    }
}

/// [`detect_jumps`] on a stretch of a trace that began at `origin` (s): the settling time is
/// counted from the trace's start, not the stretch's.
fn detect_jumps_in(
    rows: &[TraceRow],
    origin: f64,
    torque_scale_nm: f64,
    cfg: &JumpConfig,
) -> Vec<Jump> {
    if rows.len() < 8 {
        return Vec::new();
    }
    let dt = (rows[rows.len() - 1].t - rows[0].t) / (rows.len() - 1) as f64;
    if dt.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Vec::new();
    }
    let half = ((cfg.smooth_s / dt / 2.0).round() as usize).max(1);
    let r: Vec<f64> = rows.iter().map(|x| x.r).collect();
    let rs = moving_average(&r, half);
    let n = rs.len();
    let rate: Vec<f64> = (0..n)
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half).min(n - 1);
            if hi == lo {
                0.0
            } else {
                (rs[hi] - rs[lo]) / (rows[hi].t - rows[lo].t)
            }
        })
        .collect();
    // Fast intervals, merged across short gaps.
    let gap = (cfg.merge_gap_s / dt).round() as usize;
    let mut intervals: Vec<(usize, usize)> = Vec::new();
    for (i, v) in rate.iter().enumerate() {
        if v.abs() > cfg.rate_threshold {
            match intervals.last_mut() {
                Some((_, end)) if i <= *end + gap => *end = i,
                _ => intervals.push((i, i)),
            }
        }
    }
    let mut out = Vec::new();
    for (mut a, mut b) in intervals {
        while a > 0 && rate[a - 1].abs() > cfg.rate_threshold / 4.0 {
            a -= 1;
        }
        while b + 1 < n && rate[b + 1].abs() > cfg.rate_threshold / 4.0 {
            b += 1;
        }
        let (r0, r1) = (rs[a], rs[b]);
        let dr = r1 - r0;
        let dr_star = (rows[b].t_m - rows[a].t_m) / torque_scale_nm;
        if dr.abs() < cfg.min_step || dr.abs() < cfg.slope_ratio * dr_star.abs() {
            continue;
        }
        // κ and w_ref constant from settle_s before the transition to its end.
        let t_from = rows[a].t - cfg.settle_s;
        let window = rows.iter().take(b + 1).filter(|x| x.t >= t_from);
        let (k0, w0) = (rows[b].kappa, rows[b].w_ref);
        let mut steady = true;
        for x in window {
            if (x.kappa - k0).abs() > 1e-9 * k0.abs()
                || (x.w_ref - w0).abs() > 1e-9 * w0.abs().max(1.0)
            {
                steady = false;
                break;
            }
        }
        if !steady || rows[a].t - origin < cfg.settle_s {
            continue;
        }
        let mid = 0.5 * (r0 + r1);
        let Some(k) =
            (a..b).find(|&k| (rs[k] - mid) * (rs[k + 1] - mid) <= 0.0 && rs[k] != rs[k + 1])
        else {
            continue;
        };
        let frac = (mid - rs[k]) / (rs[k + 1] - rs[k]);
        let t_jump = interp_at(rows, k, frac, |x| x.t);
        let load_nm = interp_at(rows, k, frac, |x| x.t_m);
        let span = (2.0 * cfg.merge_gap_s / dt).round() as usize;
        let (p, q) = (k.saturating_sub(span), (k + span).min(n - 1));
        let load_rate_nm_s = (rows[q].t_m - rows[p].t_m) / (rows[q].t - rows[p].t);
        // The first sample at or after the jump instant.
        let at = &rows[if frac > 0.0 { k + 1 } else { k }];
        out.push(Jump {
            direction: if dr > 0.0 {
                Direction::Up
            } else {
                Direction::Down
            },
            t_start: rows[a].t,
            t_jump,
            t_end: rows[b].t,
            load_nm,
            load_rate_nm_s,
            r_before: r0,
            r_after: r1,
            iq_before: rows[a].u3,
            iq_after: rows[b].u3,
            kappa: at.kappa,
            w_ref: at.w_ref,
        });
    }
    out
}

/// The jump detector over a trace that arrives row by row, in bounded memory: it holds a window
/// of the trace (a few tens of seconds of it), runs [`detect_jumps`]'s algorithm on the window,
/// keeps the jumps whose instant falls in the window's core, and slides on keeping an overlap
/// of [`StreamingJumps::OVERLAP_S`] on each side of the core. Every window computation at a
/// core sample sees the same samples as the whole-trace detector would (the moving average,
/// the rate, the merge gap, the settling time and the load-rate span all reach less than the
/// overlap, and each moving-average window is summed on its own), so the jumps are exactly
/// those of [`detect_jumps`] on the whole trace, except for a
/// fast transition lasting longer than the overlap, which no drive of the rig's range makes
/// (a test compares both on the shipped scenarios and on synthetic traces).
#[derive(Debug, Clone)]
pub struct StreamingJumps {
    cfg: JumpConfig,
    torque_scale_nm: f64,
    buf: Vec<TraceRow>,
    origin: Option<f64>,
    /// Rows held before a window is processed (0: not yet known, needs the sample interval).
    window_rows: usize,
    min_window_rows: usize,
    overlap_rows: usize,
    /// Jumps before this instant are already reported (s).
    done_until: f64,
    jumps: Vec<Jump>,
}

impl StreamingJumps {
    /// Overlap kept on each side of a window's core (s): the settling time, the merge gap and
    /// load-rate span, the smoothing windows, and 10 s for a transition's widening.
    pub const OVERLAP_S: f64 = 12.0;

    /// A detector for a drive of torque scale `torque_scale_nm`.
    pub fn new(torque_scale_nm: f64, cfg: JumpConfig) -> Self {
        Self::with_min_window(torque_scale_nm, cfg, 1 << 16)
    }

    /// The same with windows of at least `min_window_rows` rows (small in tests, to slide often).
    pub fn with_min_window(torque_scale_nm: f64, cfg: JumpConfig, min_window_rows: usize) -> Self {
        StreamingJumps {
            cfg,
            torque_scale_nm,
            buf: Vec::new(),
            origin: None,
            window_rows: 0,
            min_window_rows: min_window_rows.max(16),
            overlap_rows: 0,
            done_until: f64::NEG_INFINITY,
            jumps: Vec::new(),
        }
    }

    /// Takes the next row (times non-decreasing).
    pub fn push(&mut self, row: &TraceRow) {
        self.origin.get_or_insert(row.t);
        self.buf.push(*row);
        if self.buf.len() >= self.window_rows.max(self.min_window_rows) {
            self.slide();
        }
    }

    fn slide(&mut self) {
        if self.window_rows == 0 {
            let n = self.buf.len();
            let dt = (self.buf[n - 1].t - self.buf[0].t) / (n - 1) as f64;
            if !(dt.is_finite() && dt > 0.0) {
                // No time base yet (or a broken one): keep a bounded tail and wait.
                let keep = self.min_window_rows / 2;
                self.buf.drain(..n - keep);
                return;
            }
            let overlap = (Self::OVERLAP_S / dt).ceil();
            self.overlap_rows = if overlap < 1e9 {
                overlap as usize
            } else {
                1 << 30
            };
            self.window_rows = (4 * self.overlap_rows).max(self.min_window_rows);
            if self.buf.len() < self.window_rows {
                return;
            }
        }
        let n = self.buf.len();
        let core_end = self.buf[n - self.overlap_rows].t;
        self.take(core_end);
        self.buf.drain(..n - 2 * self.overlap_rows);
    }

    fn take(&mut self, core_end: f64) {
        let origin = self.origin.unwrap_or(0.0);
        for j in detect_jumps_in(&self.buf, origin, self.torque_scale_nm, &self.cfg) {
            if j.t_jump >= self.done_until && j.t_jump < core_end {
                self.jumps.push(j);
            }
        }
        self.done_until = core_end;
    }

    /// Every jump of the trace, in time order.
    pub fn finish(mut self) -> Vec<Jump> {
        self.take(f64::INFINITY);
        self.jumps
    }
}

/// Width of the hysteresis loop: the first jump up's load minus the next jump down's (N·m).
pub fn hysteresis_width(jumps: &[Jump]) -> Option<f64> {
    let up = jumps.iter().position(|j| j.direction == Direction::Up)?;
    let down = jumps[up..]
        .iter()
        .find(|j| j.direction == Direction::Down)?;
    Some(jumps[up].load_nm - down.load_nm)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(jump_at: Option<f64>, kappa_step_at: Option<f64>) -> Vec<TraceRow> {
        (0..20_000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                let t_m = 0.2 * t;
                let mut r = 0.1 + 0.02 * t;
                if let Some(tj) = jump_at {
                    // A smooth, fast rise of 0.8 centred at tj.
                    r += 0.8 / (1.0 + (-(t - tj) / 0.05).exp());
                }
                let kappa = match kappa_step_at {
                    Some(tk) if t >= tk => 2.5,
                    _ => 1.0,
                };
                TraceRow {
                    t,
                    t_m,
                    r,
                    u3: 4.0 * r,
                    kappa,
                    w_ref: 100.0,
                    ..Default::default()
                }
            })
            .collect()
    }

    #[test]
    fn finds_a_jump_up_at_its_halfway_instant() {
        let j = detect_jumps(&synthetic(Some(12.0), None), 5.0, &JumpConfig::default());
        assert_eq!(j.len(), 1, "{j:?}");
        assert_eq!(j[0].direction, Direction::Up);
        assert!((j[0].t_jump - 12.0).abs() < 0.02, "{:?}", j[0]);
        assert!((j[0].load_nm - 2.4).abs() < 0.005);
        assert!((j[0].load_rate_nm_s - 0.2).abs() < 1e-6);
    }

    #[test]
    fn a_smooth_ramp_has_no_jump() {
        assert!(detect_jumps(&synthetic(None, None), 5.0, &JumpConfig::default()).is_empty());
    }

    #[test]
    fn a_fast_change_after_a_kappa_step_is_not_a_jump() {
        let j = detect_jumps(
            &synthetic(Some(12.2), Some(12.0)),
            5.0,
            &JumpConfig::default(),
        );
        assert!(j.is_empty(), "{j:?}");
    }

    #[test]
    fn a_change_that_follows_the_load_is_not_a_jump() {
        // r follows a load step of the same size in r* units.
        let rows: Vec<TraceRow> = (0..10_000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                let s = 1.0 / (1.0 + (-(t - 5.0) / 0.02).exp());
                TraceRow {
                    t,
                    t_m: 5.0 * 0.5 * s,
                    r: 0.5 * s,
                    kappa: 1.0,
                    w_ref: 100.0,
                    ..Default::default()
                }
            })
            .collect();
        assert!(detect_jumps(&rows, 5.0, &JumpConfig::default()).is_empty());
    }

    fn streamed(rows: &[TraceRow], window: usize) -> Vec<Jump> {
        let mut d = StreamingJumps::with_min_window(5.0, JumpConfig::default(), window);
        for r in rows {
            d.push(r);
        }
        d.finish()
    }

    #[test]
    fn the_streaming_detector_finds_what_the_whole_trace_detector_finds() {
        // Jumps up and down every 20 s over 200 s of a 1 kHz trace, some near window edges.
        let rows: Vec<TraceRow> = (0..200_000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                let mut r = 0.1 + 0.001 * t;
                for k in 0..10 {
                    let tj = 7.0 + 20.0 * k as f64 + 0.37 * k as f64;
                    let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
                    r += sign * 0.8 / (1.0 + (-(t - tj) / 0.05).exp());
                }
                TraceRow {
                    t,
                    t_m: 0.01 * t,
                    r,
                    u3: 4.0 * r,
                    kappa: 4.0,
                    w_ref: 100.0,
                    ..Default::default()
                }
            })
            .collect();
        let whole = detect_jumps(&rows, 5.0, &JumpConfig::default());
        assert_eq!(whole.len(), 10, "{whole:?}");
        for window in [16, 1000, 30_000, 1 << 16, 1 << 20] {
            assert_eq!(streamed(&rows, window), whole, "window {window}");
        }
        // A trace too short for a window is detected at the end.
        let short = &rows[..30_000];
        assert_eq!(
            streamed(short, 1 << 16),
            detect_jumps(short, 5.0, &JumpConfig::default())
        );
    }

    #[test]
    fn hysteresis_is_up_load_minus_down_load() {
        let mut rows = synthetic(Some(8.0), None);
        // Fall back down at t = 16 s.
        for x in rows.iter_mut() {
            x.r -= 0.8 / (1.0 + (-(x.t - 16.0) / 0.05).exp());
        }
        let j = detect_jumps(&rows, 5.0, &JumpConfig::default());
        assert_eq!(j.len(), 2, "{j:?}");
        assert_eq!(j[1].direction, Direction::Down);
        let w = hysteresis_width(&j).unwrap();
        assert!((w - (1.6 - 3.2)).abs() < 0.01, "{w}");
    }
}
