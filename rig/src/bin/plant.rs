//! The plant emulator process: the motor of the scenario on a real-time loop over SocketCAN.
//! Started by `rig run`; see `ifoc_rig::hil`.

use clap::Parser;
use ifoc_rig::hil::{run_plant, NodeArgs};
use std::process::ExitCode;

/// Command line shared by both node processes.
#[derive(Parser)]
#[command(
    name = "plant",
    version,
    about = "IFOC rig plant emulator (started by `rig run`)"
)]
struct Args {
    #[command(flatten)]
    node: ifoc_rig::hil::NodeCli,
}

fn main() -> ExitCode {
    // First: no node outlives the rig, whatever kills it.
    if let Err(e) = ifoc_rig::hil::die_with_parent() {
        eprintln!("plant: error: {e:#}");
        return ExitCode::from(ifoc_rig::exit::ENVIRONMENT);
    }
    let a = Args::parse();
    ifoc_rig::hil::exit_if_orphaned("plant", a.node.parent_pid);
    let args: NodeArgs = a.node.into();
    let run = ifoc_rig::hil::plant_publisher(&args).and_then(|publish| run_plant(&args, publish));
    ifoc_rig::hil::finish_process("plant", run)
}
