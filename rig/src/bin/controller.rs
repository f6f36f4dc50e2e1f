//! The controller process: the IFOC law of the scenario's drive on a real-time loop over
//! SocketCAN. Started by `rig run`; see `ifoc_rig::realtime::node_process`.

use clap::Parser;
use ifoc_rig::realtime::node_process::{run_controller, NodeArgs};
use std::process::ExitCode;

/// Command line shared by both node processes.
#[derive(Parser)]
#[command(
    name = "controller",
    version,
    about = "IFOC rig controller (started by `rig run`)"
)]
struct Args {
    #[command(flatten)]
    node: ifoc_rig::realtime::node_process::NodeCli,
}

fn main() -> ExitCode {
    // First: no node outlives the rig, whatever kills it.
    if let Err(e) = ifoc_rig::realtime::node_process::die_with_parent() {
        eprintln!("controller: error: {e:#}");
        return ExitCode::from(ifoc_rig::experiment::exit::ENVIRONMENT);
    }
    let a = Args::parse();
    // The rig's level comes through RUST_LOG.
    ifoc_rig::realtime::logging::init("warn");
    ifoc_rig::realtime::node_process::exit_if_orphaned("controller", a.node.parent_pid);
    let args: NodeArgs = a.node.into();
    let run = ifoc_rig::realtime::node_process::controller_publisher(&args)
        .and_then(|publish| run_controller(&args, publish));
    ifoc_rig::realtime::node_process::finish_process("controller", run)
}
