//! Real devices on the bus: device profiles ([`profile`]), which say how a device's own DBC
//! carries the rig's quantities, the frames for the device and from it
//! ([`command`]: limits, counter, checksum, enable sequence, trip) and the checks of a device's
//! traffic against its profile ([`check`]); the watchdog that trips the device when the rig dies
//! ([`watchdog`]); the plant's side of a run against a device ([`link`]). Pure: frames and times in, verdicts out; the sockets are the real-time side's.

pub mod check;
pub mod command;
pub mod link;
pub mod profile;
pub mod watchdog;

pub use link::DeviceSilent;
pub use profile::{DeviceProfile, DeviceRole, Direction, ProfileError};
