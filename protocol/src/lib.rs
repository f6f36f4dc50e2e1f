//! Messages between controller and plant.
