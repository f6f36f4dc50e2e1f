//! Why a theory computation has no answer.
//!
//! Every iterative computation of the engine (eigenvalues, roots, bisections, scans) is bounded
//! and checks its inputs and results for finiteness: a value that is infinite or NaN, or that
//! overflows on the way (a gain of 1e305 makes Jacobian entries infinite), gives one of these
//! errors instead of a hang or a NaN passed on as an answer.

use thiserror::Error;

/// A theory computation that cannot be carried out on its input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TheoryError {
    /// An input, or a value computed from it, is infinite or NaN.
    #[error("not computable: {what} is not finite ({value})")]
    NonFinite {
        /// What the value is, in the paper's terms.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// An input is outside the domain of the formulas (κ ≤ 0, u2⁰ = 0, …).
    #[error("not computable: {what} = {value} is outside the domain ({domain})")]
    OutOfDomain {
        /// What the value is.
        what: &'static str,
        /// The offending value.
        value: f64,
        /// The domain the formulas need.
        domain: &'static str,
    },
    /// An iterative method did not converge within its iteration bound.
    #[error("not computable: {what} did not converge within {iterations} iterations")]
    NoConvergence {
        /// The computation.
        what: &'static str,
        /// The bound that was reached.
        iterations: usize,
    },
}

/// `Ok(v)` if `v` is finite, else [`TheoryError::NonFinite`] naming `what`.
pub fn finite(what: &'static str, v: f64) -> Result<f64, TheoryError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(TheoryError::NonFinite { what, value: v })
    }
}
