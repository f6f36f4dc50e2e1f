//! The theory engine: closed forms of Bazanella & Reginatto (IEEE TAC 2000) for the closed loop
//! (8)–(11), each checked in tests against a numerical computation on the model itself.
//!
//! Pure code: no I/O, and total: every iterative computation (eigenvalues, roots, bisections,
//! scans) is bounded, and input that is not finite or overflows gives a [`TheoryError`]
//! ([`error`]) instead of a hang or a NaN answer. Corrections to the printed text are stated
//! where each formula lives: (32) and (51) in [`closed_loop`], (42) in [`branch`], P1, P2,
//! Q(4,4) and the m > 0 condition of Theorem 1 in [`lyapunov`]. The data of the rig's theory
//! figures is computed in [`figures`].

pub mod branch;
pub mod closed_loop;
pub mod error;
pub mod examples;
pub mod figures;
pub mod hopf;
pub mod lyapunov;
pub mod predict;

pub use branch::{equilibrium_currents, f, fold_currents, fold_loads};
pub use closed_loop::ClosedLoop;
pub use error::TheoryError;
pub use predict::{predict, Prediction};
