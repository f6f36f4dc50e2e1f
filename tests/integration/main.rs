//! End-to-end tests of the rig: one test binary made of modules.

mod predict_cli;
