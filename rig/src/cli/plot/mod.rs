//! SVG plots of the theory and of run traces, drawn with `plotters`. This module owns drawing
//! only: the data of each theory figure comes from [`ifoc_theory::figures`] (fold locus, branch
//! diagram, certified region, Hopf locus) and is tested there as numbers; the time series draws a
//! trace with the predicted folds of [`crate::experiment::checks`] and the jumps of
//! [`crate::experiment::analysis`]. No root finding, stability classification or certificate
//! evaluation happens here; the tests here check what is drawn (valid SVG, labels, the number
//! of series and points), not the theory.
//!
//! Each theory plot renders an 800 × 600 SVG in memory and writes it to the given path; writing
//! the file is the only side effect (the same holds for the time series of a run, 900 × 900, or
//! wider by a zoom column per jump shown). Every plot is drawn on a canvas [`kit::SCALE`] times
//! its display size, so its coordinates have sub-pixel resolution (see [`kit`]).
//! Text is written as SVG `<text>` elements, so no font files are needed. The legend of every
//! plot sits in a strip under its chart, so it never hides data.
//!
//! - [`kit`]: what every plot shares — errors, palette, fonts, layout, the legend strip, the chart
//!   frame (`kit::Frame`: caption, axes, ticks, labels), tick positions and clipping.
//! - [`fold_locus`](fn@fold_locus): the paper's Fig. 1, the fold curves in the (κ, r*) plane
//!   (and, for a given drive, in the (κ, T_m) plane).
//! - [`branch_diagram`](fn@branch_diagram): the paper's Fig. 2, the equilibrium branch
//!   r ↦ r* = f(κ, r) with its local stability, folds and Hopf points.
//! - [`certified_region`](fn@certified_region): where Theorem 1 certifies global stability in
//!   the (κ, T_m) plane.
//! - [`hopf_locus`](fn@hopf_locus): the Hopf points of the branch in the (κ, T_m) plane.
//! - [`run_timeseries`]: the paper's Figs. 3–4, speed, currents and torques of a run against
//!   time, with the predicted folds and the detected jumps.

mod branch_diagram;
mod certified_region;
mod fold_locus;
mod hopf_locus;
pub mod kit;
mod timeseries;

#[cfg(test)]
mod test_support;

pub use branch_diagram::branch_diagram;
pub use certified_region::certified_region;
pub use fold_locus::{fold_locus, nm_path};
pub use hopf_locus::hopf_locus;
pub use kit::{PlotError, HEIGHT, WIDTH};
pub use timeseries::run_timeseries;
