//! Trace rows from the two streams: each (decimated) plant sample paired with the controller's
//! latest sample at or before its time.

use super::sample::{ControllerSample, PlantSample};
use crate::experiment::trace::TraceRow;
use std::collections::VecDeque;

/// How the recorder builds trace rows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceOptions {
    /// One row per this many plant steps: rows at the plant samples with `seq % decimation == 0`
    /// (0 counts as 1).
    pub decimation: u64,
    /// The drive's flux current u2⁰ (A), for `r = u3 / u2⁰`.
    pub u2_0: f64,
    /// The motor's true c1 (1/s), for `kappa = ĉ1 / c1`.
    pub c1: f64,
}

/// A cap on samples held back while pairing: a stream that stops makes the other's samples go
/// out with what is known instead of piling up.
const MAX_PENDING: usize = 1 << 16;

/// Pairs each (decimated) plant sample with the latest controller sample at or before its time.
#[derive(Debug)]
pub(super) struct TracePairer {
    pub(super) opts: TraceOptions,
    plant: VecDeque<PlantSample>,
    controller: VecDeque<ControllerSample>,
    current: Option<ControllerSample>,
}

impl TracePairer {
    pub(super) fn new(opts: TraceOptions) -> Self {
        TracePairer {
            opts,
            plant: VecDeque::new(),
            controller: VecDeque::new(),
            current: None,
        }
    }

    pub(super) fn push_plant(&mut self, p: PlantSample) {
        if p.seq.is_multiple_of(self.opts.decimation.max(1)) {
            self.plant.push_back(p);
        }
    }

    pub(super) fn push_controller(&mut self, c: ControllerSample) {
        self.controller.push_back(c);
    }

    /// Moves out every row whose controller value is known: one controller sample later than
    /// the row has arrived, or `all` (the streams have ended).
    pub(super) fn drain(&mut self, out: &mut Vec<TraceRow>, all: bool) {
        while let Some(p) = self.plant.front().copied() {
            while self.controller.front().is_some_and(|c| c.t <= p.t) {
                self.current = self.controller.pop_front();
            }
            if self.controller.is_empty() && !all && self.plant.len() <= MAX_PENDING {
                break;
            }
            out.push(trace_row(&p, self.current.as_ref(), &self.opts));
            self.plant.pop_front();
        }
        while self.controller.len() > MAX_PENDING {
            self.current = self.controller.pop_front();
        }
    }
}

/// One trace row from a plant sample and the controller's latest sample at or before it
/// (`None`: the controller had not run yet, and its columns are 0).
fn trace_row(p: &PlantSample, c: Option<&ControllerSample>, opts: &TraceOptions) -> TraceRow {
    let c = c.copied().unwrap_or_default();
    TraceRow {
        t: p.t,
        x1: p.x1,
        x2: p.x2,
        w: p.w,
        w_ref: c.w_ref,
        speed_error: c.w_ref - c.w_meas,
        integral: c.integral,
        u1: p.u1,
        u2: p.u2,
        u3: p.u3,
        t_m: p.t_m,
        t_e: p.t_e,
        kappa: c.c1_hat / opts.c1,
        r: p.u3 / opts.u2_0,
    }
}

/// The trace rows of a run from its samples (each stream in `seq` order, as recorded): a row for
/// each plant sample with `seq % decimation == 0`, with the values of the latest controller
/// sample at or before its time (0 before the first one).
pub fn to_trace_rows(
    plant: &[PlantSample],
    controller: &[ControllerSample],
    opts: TraceOptions,
) -> Vec<TraceRow> {
    let mut pairer = TracePairer::new(opts);
    let mut rows = Vec::new();
    for c in controller {
        pairer.push_controller(*c);
    }
    for p in plant {
        pairer.push_plant(*p);
        pairer.drain(&mut rows, false);
    }
    pairer.drain(&mut rows, true);
    rows
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::telemetry::test_support::*;

    #[test]
    fn telemetry_trace_rows_pair_plant_with_latest_controller() {
        let plant: Vec<_> = (0..100).map(|k| plant(k, 1e-4)).collect();
        // The controller starts at 0.5 ms: rows before have zeros for its columns.
        let controller: Vec<_> = (0..10)
            .map(|k| ControllerSample {
                t: 5e-4 + k as f64 * 1e-3,
                ..controller(k, 1e-3)
            })
            .collect();
        let opts = TraceOptions {
            decimation: 2,
            u2_0: 4.0,
            c1: C1,
        };
        let rows = to_trace_rows(&plant, &controller, opts);
        assert_eq!(rows.len(), 50);
        for row in &rows {
            let latest = controller.iter().rev().find(|c| c.t <= row.t);
            assert_eq!(row.w_ref, latest.map_or(0.0, |c| c.w_ref), "t = {}", row.t);
            assert_eq!(row.kappa, latest.map_or(0.0, |c| c.c1_hat / C1));
            assert_eq!(row.w, -row.t);
        }
        assert!(rows.iter().any(|r| r.kappa == 0.0) && rows.iter().any(|r| r.kappa == 2.0));
    }
}
