//! The real-time side: what runs a scenario on a real bus.
//!
//! It owns the node processes ([`node_process`]: the `plant` and `controller` binaries, each a
//! periodic loop on absolute deadlines), the gateway between two interfaces that applies the
//! faults on the bus ([`gateway`]), the supervisor of a bus run ([`supervise`]: starts and stops
//! the processes, records) with its bus monitor ([`bus_monitor`]), SocketCAN, vcan interfaces over
//! rtnetlink and the candump log format ([`socketcan`], [`netlink`], [`candump`]), the listening socket of a
//! device and `rig bench check` ([`device`]), the process's real-time settings ([`rt`]), its log ([`logging`]), telemetry over
//! iceoryx2 and its MCAP recording ([`telemetry`]) and the benchmarks of this path ([`mod@bench`]).
//!
//! It builds on the experiment core ([`crate::experiment`]) for everything a run means — the
//! nodes, their loops, the faults, the checks — and adds only I/O and time. It must not use the
//! command line ([`crate::cli`]): reports, plots and the run folder are written above it.

pub mod bench;
pub mod bridge;
pub mod bus_monitor;
pub mod candump;
pub mod canlog;
pub mod device;
pub mod gateway;
pub mod logging;
pub mod netlink;
pub mod node_process;
pub mod rt;
pub mod socketcan;
pub mod supervise;
pub mod telemetry;
