//! The `rig` command.
//!
//! Two steps, as in ripgrep: clap parses and validates what the user typed (every number is
//! checked where it is read, so an error names the flag), then the real objects are built from
//! it and the subcommand runs. Library errors are typed; this file turns them into messages, and
//! `ifoc_rig::experiment::exit` into exit codes (0 passed, 1 a check failed, 2 bad input, 3 the
//! environment lacks something, 4 the run did not complete).

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use ifoc_rig::cli::args::{self, SystemArgs};
use ifoc_rig::experiment::domain;
use ifoc_rig::experiment::exit;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "rig",
    version,
    about = "IFOC hardware-in-the-loop rig: theory, simulation and checks"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// More log on standard error: -v info, -vv debug, -vvv trace (RUST_LOG, when set, decides).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Errors only on standard error; no progress bar.
    #[arg(short, long, global = true)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Predict equilibria, folds, the Theorem-1 certificate and Hopf points for one drive.
    Predict {
        #[command(flatten)]
        system: SystemArgs,
        /// Print JSON (schema in docs/predict-schema.md) instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Write SVG plots: fold locus (Fig. 1), branch diagram (Fig. 2), certified region, Hopf locus.
    Plot(PlotArgs),
    /// Run a scenario in-process (plant and controller in lockstep, codec in the loop), detect
    /// jumps, check its expectations and write a report folder.
    Sim(SimArgs),
    /// Run one scenario at several load-ramp rates, fit the slow-passage delay law and
    /// extrapolate the jump load to zero rate.
    Sweep(SweepArgs),
    /// Forward frames between the plant's and the controller's CAN interfaces, applying a
    /// scenario's bus faults and wire model on the run's time (started by `rig run` when the
    /// scenario has bus faults or a `[bus] bitrate`; see `rig/src/realtime/gateway.rs`).
    Gateway(GatewayArgs),
    /// Play the plant node on the rig's bus for a real device on its own bus, through the
    /// device's profile (started by `rig run --external plant`; see
    /// `rig/src/realtime/bridge.rs`).
    Bridge(BridgeArgs),
    /// Resolve a scenario into what each node process is given (`plant.json`: motor, load,
    /// rates, timeouts; `controller.json`: drive settings and its estimate ĉ1(t), never the
    /// motor), as `rig run` does; for starting a node by hand (`plant --setup plant.json`).
    Resolve(ResolveArgs),
    /// The JSON Schemas (draft 2020-12) of every JSON document the rig writes, generated from
    /// its types: one by name on standard output, the list without a name, or all of them as
    /// `<name>.schema.json` files into `--out` (as `docs/schemas/` ships them).
    Schema {
        /// The document (`rig schema` lists them).
        name: Option<String>,
        /// Write every schema into this folder instead.
        #[arg(long, conflicts_with = "name")]
        out: Option<PathBuf>,
    },
    /// Run a campaign (a grid or list of variations of a base scenario) in parallel, or one
    /// shard of it; write campaign.json, summary.md, junit.xml, report.html and manifest.json.
    /// Exit code 1 if any expectation fails. `rig campaign list` shows the cases and their ids,
    /// `rig campaign merge` makes shards' folders into the whole campaign's.
    Campaign(CampaignCmd),
    /// Run a scenario on the real plant and controller processes over SocketCAN (vcan0 or a
    /// real bus), then check it like `rig sim`. Without SocketCAN, says why and exits 3 (or runs
    /// in-process with --allow-sim).
    Run(RunArgs),
    /// Measure the real-time path against baselines on the same machine: wake-up jitter beside
    /// cyclictest, round trip beside a raw-socket echo (see docs/benchmarks.md).
    Bench {
        #[command(subcommand)]
        action: BenchAction,
    },
    /// Create or delete a local vcan interface (needs root).
    Vcan {
        #[command(subcommand)]
        action: VcanAction,
    },
    /// Talk to a CAN bus with the rig's message set: listen and decode, send, decode a log, convert logs.
    Can {
        #[command(subcommand)]
        action: CanAction,
    },
}

#[derive(Args)]
struct RunArgs {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// CAN interface the nodes talk on (the plant's, when a gateway is put in).
    #[arg(long, default_value = "vcan0")]
    bus: String,
    /// The controller's CAN interface when the scenario has bus faults or a bitrate: `rig
    /// gateway` then forwards between `--bus` (the plant) and this one, applying them.
    #[arg(long, default_value = "vcan1")]
    controller_bus: String,
    /// Simulated seconds per wall second (slow down on a slow or emulated machine), in [1e-3, 1e3].
    #[arg(long, default_value_t = 1.0, value_parser = domain::parser("time_scale"))]
    time_scale: f64,
    /// Folder for the run's files (default: `out/<scenario name>-run`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// SCHED_FIFO priority for both node loops (refusals are reported).
    #[arg(long)]
    rt_priority: Option<u8>,
    /// Lock the nodes' memory (mlockall).
    #[arg(long)]
    lock_memory: bool,
    /// Run the scenario in-process (as `rig sim`) when SocketCAN is unavailable, instead of
    /// exiting 3. The report then says `mode: sim`.
    #[arg(long)]
    allow_sim: bool,
    /// Run the nodes in lockstep: the plant answers each command at once after integrating one
    /// control period, and the controller measures the command-to-feedback round trip.
    #[arg(long)]
    lockstep: bool,
    /// A side played by a real device instead of the rig's own process: `plant` (a
    /// current-fed inverter and motor; the rig runs its controller against it) or `controller`
    /// (a drive controller under test; the rig runs its plant emulator for it).
    #[arg(long, value_enum, requires_all = ["profile", "device_bus"])]
    external: Option<ExternalSide>,
    /// The device's profile (TOML, see profiles/), with --external.
    #[arg(long)]
    profile: Option<PathBuf>,
    /// The device's CAN interface, with --external (not the rig's --bus).
    #[arg(long)]
    device_bus: Option<String>,
    /// Transmit to the device. Without it the rig only listens: it builds, counts and shows
    /// every frame it would send, sends none, and the run is not judged.
    #[arg(long, requires = "external")]
    arm: bool,
    /// Print the run's report (report.json, docs/report-schema.md) on standard output instead
    /// of its summary.
    #[arg(long)]
    json: bool,
}

/// MCAP chunk compression, as the command line names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum McapCompressionArg {
    /// Stored as written.
    None,
    /// zstd.
    Zstd,
}

/// Which side of the loop a real device plays.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ExternalSide {
    /// The plant: the rig runs its controller against the device.
    Plant,
    /// The controller: the rig runs its plant emulator for the device.
    Controller,
}

#[derive(Args)]
struct BridgeArgs {
    #[command(flatten)]
    node: ifoc_rig::realtime::node_process::NodeCli,
    /// The device's profile (TOML).
    #[arg(long)]
    profile: PathBuf,
    /// The device's CAN interface.
    #[arg(long)]
    device_bus: String,
    /// Transmit to the device (otherwise listen only).
    #[arg(long)]
    arm: bool,
    /// Forward every this many frames to the device (commands to a plant, feedback to a
    /// controller).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    every: u64,
    /// The node the device plays.
    #[arg(long, value_enum, default_value = "plant")]
    role: ExternalSide,
}

#[derive(Subcommand)]
enum BenchAction {
    /// cyclictest, a raw-socket echo and a `rig run --lockstep`, one after the other at the same
    /// period and priority; prints the comparison and writes report.json and summary.md.
    Rt {
        /// CAN interface.
        #[arg(long, default_value = "vcan0")]
        bus: String,
        /// Scenario of the rig's run.
        #[arg(long, default_value = "scenarios/bench_rt.toml")]
        scenario: PathBuf,
        /// Cycles of cyclictest and of the raw echo [default: the scenario's control periods].
        #[arg(long, value_parser = clap::value_parser!(u64).range(100..))]
        cycles: Option<u64>,
        /// SCHED_FIFO priority of every measured loop.
        #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=99))]
        rt_priority: u8,
        /// Simulated seconds per wall second of the rig's run (sets the loop period).
        #[arg(long, default_value_t = 1.0, value_parser = domain::parser("time_scale"))]
        time_scale: f64,
        /// Largest accepted p99 ratio against each baseline.
        #[arg(long, default_value_t = 1.5, value_parser = domain::parser("floor"))]
        floor: f64,
        /// Output folder.
        #[arg(long, default_value = "out/bench-rt")]
        out: PathBuf,
    },
    /// The telemetry recorder against a publisher process at plant and controller rates:
    /// samples lost and the recorder's share of a core, with MCAP and the trace written.
    Telemetry {
        /// Plant samples per second.
        #[arg(long, default_value_t = 10_000.0, value_parser = domain::parser("sample_hz"))]
        plant_hz: f64,
        /// Controller samples per second.
        #[arg(long, default_value_t = 1_000.0, value_parser = domain::parser("sample_hz"))]
        controller_hz: f64,
        /// Seconds of publishing.
        #[arg(long, default_value_t = 10.0, value_parser = domain::parser("seconds"))]
        seconds: f64,
        /// Output folder (telemetry.mcap, trace.csv, report.json).
        #[arg(long, default_value = "out/bench-telemetry")]
        out: PathBuf,
        /// The MCAP file's chunk compression: zstd (as `rig run` writes) or none.
        #[arg(long, value_enum, default_value = "zstd")]
        compression: McapCompressionArg,
    },
    /// Checks a device profile against the device's live traffic, without transmitting: each
    /// message present at its period, its length, alive counter and checksum valid, its values
    /// within the DBC's ranges and the profile's limits; and nobody else sending what the rig
    /// would send. Exit 0 when every check passes, 1 when one fails.
    Check {
        /// The device profile (TOML, beside its DBC; see profiles/).
        profile: PathBuf,
        /// CAN interface the device is on.
        #[arg(long, default_value = "can0")]
        bus: String,
        /// Seconds to listen.
        #[arg(long, default_value_t = 2.0, value_parser = domain::parser("seconds"))]
        duration: f64,
        /// Print the report as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Holds a constant current command on a device that plays the plant, through its profile:
    /// the enable sequence, the command at the profile's period for SECONDS, then the
    /// zero-current command and the disable (also on Ctrl-C, a feedback timeout, a limit or the
    /// device tripping). Listen-only unless --arm: every frame is built and shown, none sent.
    /// Exit 0 when it held its time, 1 on a trip, 4 when interrupted.
    Hold {
        /// The device profile.
        profile: PathBuf,
        /// CAN interface the device is on.
        #[arg(long, default_value = "can0")]
        bus: String,
        /// Slip frequency (rad/s).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        slip: f64,
        /// Flux current (A).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        i_d: f64,
        /// Torque current (A).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        i_q: f64,
        /// Seconds to hold the command.
        #[arg(long, default_value_t = 1.0, value_parser = domain::parser("seconds"))]
        seconds: f64,
        /// Transmit. Without it nothing is sent.
        #[arg(long)]
        arm: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// The watchdog of a device the rig commands (started by an armed `rig bench hold`; also
    /// usable beside other tools): listens to the command message of the profile and, when
    /// the process PARENT_PID is gone or its commands stop for SILENCE seconds with the device
    /// enabled, sends the zero-current command and the disable, continuing the alive counter.
    /// Prints `ready` once it listens. Exit 0 when it stood down, 1 when it tripped the device.
    Watchdog {
        /// The device profile.
        profile: PathBuf,
        /// CAN interface the device is on.
        #[arg(long, default_value = "can0")]
        bus: String,
        /// The process whose commands it watches; it must be the watchdog's parent.
        #[arg(long)]
        parent_pid: u32,
        /// Seconds without a valid command, the device enabled, before it trips
        /// [default: the profile's shortest receive timeout, at least three command periods].
        #[arg(long, value_parser = domain::parser("seconds"))]
        silence: Option<f64>,
    },
    /// The telemetry benchmark's publishing side (started by `rig bench telemetry`).
    #[command(hide = true)]
    TelemetryPublisher {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        run_name: String,
        #[arg(long)]
        plant_hz: f64,
        #[arg(long)]
        controller_hz: f64,
        #[arg(long)]
        seconds: f64,
    },
    /// The raw echo's answering side (started by `rig bench rt`).
    #[command(hide = true)]
    RawEchoServer {
        #[arg(long)]
        bus: String,
        #[arg(long)]
        rt_priority: Option<u8>,
    },
}

#[derive(Subcommand)]
enum VcanAction {
    /// Create the interface (if missing) and bring it up.
    Up {
        /// Interface name.
        #[arg(default_value = "vcan0")]
        name: String,
    },
    /// Delete the interface.
    Down {
        /// Interface name.
        #[arg(default_value = "vcan0")]
        name: String,
    },
}

/// A CAN log format.
#[derive(Clone, Copy, clap::ValueEnum)]
enum LogFormat {
    /// can-utils' candump log.
    Candump,
    /// Vector ASC.
    Asc,
    /// Vector BLF.
    Blf,
}

impl From<LogFormat> for ifoc_rig::realtime::canlog::Format {
    fn from(f: LogFormat) -> Self {
        match f {
            LogFormat::Candump => Self::Candump,
            LogFormat::Asc => Self::Asc,
            LogFormat::Blf => Self::Blf,
        }
    }
}

#[derive(Subcommand)]
enum CanAction {
    /// Receive frames, check their E2E protection and print the decoded physical values.
    Listen {
        /// Interface.
        #[arg(long, default_value = "vcan0")]
        bus: String,
        /// Stop after this many frames.
        #[arg(long)]
        count: Option<u64>,
        /// Stop when no frame arrived for this long (s).
        #[arg(long, default_value_t = 5.0, value_parser = domain::parser("listen_timeout"))]
        timeout: f64,
        /// One JSON object per line instead of text.
        #[arg(long)]
        json: bool,
        /// Also record the raw frames to this candump log (replayable with canplayer).
        #[arg(long)]
        log: Option<PathBuf>,
        /// The run identity the frames are protected under: a live `rig run`'s (its report's
        /// `extra.run_id`), or 0, the tools' own.
        #[arg(long, default_value_t = 0)]
        run_id: u32,
    },
    /// Encode one message (values in SI units, by DBC signal name), protect it and send it.
    Send {
        /// Interface.
        #[arg(long, default_value = "vcan0")]
        bus: String,
        /// Message name as in the DBC: CurrentCommand, SpeedFeedback, RigControl.
        message: String,
        /// Signal values, e.g. Slip=1.5 Id=4 Iq=0.7.
        values: Vec<String>,
        /// Send this many frames (alive counter 0, 1, 2, …), one per `period`.
        #[arg(long, default_value_t = 1)]
        count: u64,
        /// Time between frames (s).
        #[arg(long, default_value_t = 0.001, value_parser = domain::parser("period"))]
        period: f64,
        /// The run identity the frames are protected under: a live `rig run`'s (its report's
        /// `extra.run_id`), or 0, the tools' own.
        #[arg(long, default_value_t = 0)]
        run_id: u32,
    },
    /// Decode a log with the rig's codec and E2E checks: candump (`.log`, `candump -l`), Vector
    /// ASC (`.asc`) or BLF (`.blf`), by the extension or else the content.
    Decode {
        /// The log file.
        log: PathBuf,
        /// One JSON object per line instead of text.
        #[arg(long)]
        json: bool,
        /// The run identity the frames are protected under: a live `rig run`'s (its report's
        /// `extra.run_id`), or 0, the tools' own.
        #[arg(long, default_value_t = 0)]
        run_id: u32,
        /// The run's simulated seconds per wall second (`rig run --time-scale`): the receive
        /// timeouts are judged on the run's time, not the log's wall time.
        #[arg(long, default_value_t = 1.0, value_parser = domain::parser("time_scale"))]
        time_scale: f64,
    },
    /// Convert a CAN log between candump (`.log`), Vector ASC (`.asc`) and BLF (`.blf`):
    /// absolute times, channels, standard and extended ids, remote, CAN FD (BRS, ESI), error
    /// frames and directions kept where the target holds them; what it cannot hold is counted on
    /// stderr, and exit code 1 says frames were lost. OUT is written whole or not at all.
    Convert {
        /// The input log.
        input: PathBuf,
        /// The output log (never the input).
        output: PathBuf,
        /// The input's format (default: by its extension, else its content).
        #[arg(long, value_enum)]
        from: Option<LogFormat>,
        /// The output's format (default: by its extension).
        #[arg(long, value_enum)]
        to: Option<LogFormat>,
    },
}

/// `rig campaign FILE` runs it; `rig campaign list|merge` are the other actions.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct CampaignCmd {
    #[command(subcommand)]
    action: Option<CampaignAction>,
    #[command(flatten)]
    run: CampaignArgs,
}

#[derive(Subcommand)]
enum CampaignAction {
    /// Run the campaign (the same as `rig campaign FILE`).
    Run(CampaignArgs),
    /// List the cases (position, stable id, shard, name, folder) without running them.
    List(CampaignListArgs),
    /// Merge the folders of a campaign's shards into the folder of the whole campaign; refused
    /// unless they are shards 1/N … N/N of one campaign file, run by one rig with one setting.
    Merge(CampaignMergeArgs),
}

#[derive(Args)]
struct CampaignListArgs {
    /// Campaign file (TOML).
    campaign: PathBuf,
    /// Only this shard's cases (as `rig campaign --shard`).
    #[arg(long, value_name = "K/N|ENGINE")]
    shard: Option<ifoc_rig::cli::campaign::ShardSpec>,
    /// Only the case of this name (repeat for more).
    #[arg(long = "case", value_name = "NAME")]
    cases: Vec<String>,
    /// Largest number of cases the campaign may have.
    #[arg(long, default_value_t = domain::DEFAULT_MAX_CASES, value_parser = clap::value_parser!(u64).range(1..))]
    max_cases: u64,
    /// One JSON object per case (JSON Lines: position, id, shard, case) instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct CampaignMergeArgs {
    /// The shards' output folders.
    #[arg(required = true, num_args = 1..)]
    shards: Vec<PathBuf>,
    /// Output folder (default: `out/campaign/<name>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the merged campaign.json on standard output instead of the summary.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct CampaignArgs {
    /// Campaign file (TOML).
    #[arg(required = true)]
    campaign: Option<PathBuf>,
    /// Output folder (default: `out/campaign/<name>`, for a shard `out/campaign/<name>-shard-K-of-N`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only one shard of the cases, picked by their stable ids: `K/N` (K from 1 to N), or
    /// the engine whose variables say which: `slurm` (a job array), `kubernetes/N` (an Indexed
    /// Job of N completions), `gitlab` (`parallel:`), `bazel` (a sharded test).
    #[arg(long, value_name = "K/N|ENGINE")]
    shard: Option<ifoc_rig::cli::campaign::ShardSpec>,
    /// Worker threads [default: all cores].
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=1024))]
    threads: Option<u16>,
    /// Trace one row every N plant steps (the jump detector needs ≤ 10 at 10 kHz).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
    decimation: u32,
    /// Largest number of cases the campaign may have (a guard against a grid far larger than
    /// meant).
    #[arg(long, default_value_t = domain::DEFAULT_MAX_CASES, value_parser = clap::value_parser!(u64).range(1..))]
    max_cases: u64,
    /// Where the cases run: in-process (`sim`, in parallel) or on the node processes over
    /// SocketCAN (`vcan`: one after another, each on fresh processes and a bus checked idle, a
    /// gateway in where a case has bus faults or a bitrate).
    #[arg(long, value_enum, default_value_t = CampaignMode::Sim)]
    mode: CampaignMode,
    /// `--mode vcan`: the CAN interface of the nodes (the plant's, with a gateway).
    #[arg(long, default_value = "vcan0")]
    bus: String,
    /// `--mode vcan`: the controller's interface when a case has bus faults or a bitrate.
    #[arg(long, default_value = "vcan1")]
    controller_bus: String,
    /// `--mode vcan`: simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0, value_parser = domain::parser("time_scale"))]
    time_scale: f64,
    /// Run only the case of this name (repeat for more), in the order given.
    #[arg(long = "case", value_name = "NAME")]
    cases: Vec<String>,
    /// Which cases keep their trace and plot (over the bus also their recording and bus logs)
    /// beside report.json and summary.md.
    #[arg(long, value_enum, default_value_t = KeepArg::Failed)]
    keep: KeepArg,
    /// Print campaign.json (docs/report-schema.md) on standard output instead of the summary.
    #[arg(long)]
    json: bool,
}

/// `--keep`: which campaign cases keep their artefacts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum KeepArg {
    /// Those that failed or are not valid.
    Failed,
    /// Every case.
    All,
    /// None.
    None,
}

impl From<KeepArg> for ifoc_rig::cli::campaign::Keep {
    fn from(k: KeepArg) -> Self {
        match k {
            KeepArg::Failed => Self::Failed,
            KeepArg::All => Self::All,
            KeepArg::None => Self::None,
        }
    }
}

/// Where a campaign's cases run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum CampaignMode {
    /// In-process, in parallel.
    Sim,
    /// On the node processes over SocketCAN, one case after another.
    Vcan,
}

#[derive(Args)]
struct SweepArgs {
    /// Scenario file (TOML) with a load ramp through a fold.
    scenario: PathBuf,
    /// Ramp rates (N·m/s), comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [0.4, 0.2, 0.1, 0.05, 0.025, 0.0125], value_parser = domain::parser("ramp_rate"))]
    rates: Vec<f64>,
    /// Which jump to follow: the first jump up (rising load) or down (falling load).
    #[arg(long, value_enum, default_value_t = JumpDirection::Up)]
    direction: JumpDirection,
    /// Worker threads [default: all cores].
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=1024))]
    threads: Option<u16>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum JumpDirection {
    Up,
    Down,
}

#[derive(Args)]
struct SimArgs {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// Folder for the run's files (default: `out/<scenario name>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Trace one row every N plant steps.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
    decimation: u32,
    /// Print the run's report (report.json, docs/report-schema.md) on standard output instead
    /// of its summary.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct GatewayArgs {
    /// The plant's CAN interface (the rig's control frames come from this side).
    #[arg(long)]
    plant_side: String,
    /// The controller's CAN interface.
    #[arg(long)]
    controller_side: String,
    /// The gateway's setup (JSON: `{"faults": [...]}`, as `rig run` writes it).
    #[arg(long)]
    setup: PathBuf,
    /// The run identity (the rig draws one per run).
    #[arg(long)]
    run_id: u32,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0, value_parser = ifoc_rig::experiment::domain::parser("time_scale"))]
    time_scale: f64,
    /// SCHED_FIFO priority (1–99); refused without the right, and reported.
    #[arg(long)]
    rt_priority: Option<u8>,
    /// Lock memory (mlockall).
    #[arg(long)]
    lock_memory: bool,
    /// The pid of the rig that started this process (see the node processes).
    #[arg(long)]
    parent_pid: Option<u32>,
}

#[derive(Args)]
struct ResolveArgs {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// Folder to write `plant.json` and `controller.json` into.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct PlotArgs {
    #[command(flatten)]
    system: SystemArgs,
    /// Folder to write the SVG files into (created if missing).
    #[arg(long, default_value = "out/plots")]
    out: PathBuf,
    /// Upper end of κ in the fold-locus and region plots.
    #[arg(long, default_value_t = 10.0, value_parser = domain::parser("kappa_max"))]
    kappa_max: f64,
    /// Grid points per axis of the certified-region and Hopf-locus plots.
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u32).range(4..=2000))]
    grid: u32,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    ifoc_rig::realtime::logging::init(ifoc_rig::realtime::logging::level(cli.quiet, cli.verbose));
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            exit::code(exit::of_error(&e))
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    let quiet = cli.quiet;
    match cli.command {
        Command::Predict { system, json } => {
            let setup = system.resolve()?;
            let p = ifoc_theory::predict(&setup.system, setup.load_nm, setup.load_max_nm)?;
            if json {
                ifoc_rig::outln!("{}", serde_json::to_string_pretty(&p)?)?;
            } else {
                ifoc_rig::out!("{}", ifoc_rig::cli::report::prediction_table(&p))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Plot(args) => {
            let setup = args.system.resolve()?;
            std::fs::create_dir_all(&args.out)
                .with_context(|| format!("cannot create {}", args.out.display()))?;
            let written = args::write_plots(&setup, &args.out, args.kappa_max, args.grid as usize)?;
            for f in written {
                ifoc_rig::outln!("{}", f.display())?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Gateway(args) => {
            ifoc_rig::realtime::node_process::die_with_parent()?;
            ifoc_rig::realtime::node_process::exit_if_orphaned("gateway", args.parent_pid);
            let setup: ifoc_rig::realtime::gateway::GatewaySetup =
                ifoc_rig::realtime::node_process::read_setup(&args.setup)?;
            for line in ifoc_rig::realtime::rt::apply(&ifoc_rig::realtime::rt::RtSettings {
                fifo_priority: args.rt_priority,
                lock_memory: args.lock_memory,
                cpu: None,
            }) {
                eprintln!("gateway: {line}");
            }
            let stop = ifoc_rig::realtime::gateway::stop_on_stdin_eof();
            let opts = ifoc_rig::realtime::gateway::GatewayOptions {
                plant_side: args.plant_side,
                controller_side: args.controller_side,
                run_id: args.run_id,
                time_scale: args.time_scale,
                stop_grace: std::time::Duration::from_secs(1),
            };
            let summary = ifoc_rig::realtime::gateway::run(&setup, &opts, &stop)?;
            ifoc_rig::outln!("{}", serde_json::to_string(&summary)?)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bridge(args) => {
            // The rig's death is a SIGTERM here, handled as a stop: zero current, then disable.
            nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
                .map_err(|e| anyhow::anyhow!("cannot ask for a signal at the rig's death: {e}"))?;
            let parent_pid = args.node.parent_pid;
            ifoc_rig::realtime::node_process::exit_if_orphaned("bridge", parent_pid);
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))
                    .context("cannot handle SIGINT and SIGTERM")?;
            }
            let bargs = ifoc_rig::realtime::bridge::BridgeArgs {
                node: args.node.into(),
                profile: args.profile,
                device_bus: args.device_bus,
                arm: args.arm,
                every: args.every,
                parent_pid,
            };
            Ok(match args.role {
                ExternalSide::Plant => {
                    let run = ifoc_rig::realtime::node_process::plant_publisher(&bargs.node)
                        .and_then(|publish| {
                            ifoc_rig::realtime::bridge::run_bridge(&bargs, &stop, publish)
                        });
                    ifoc_rig::realtime::node_process::finish_process("plant", run)
                }
                ExternalSide::Controller => {
                    let run =
                        ifoc_rig::realtime::node_process::controller_sample_publisher(&bargs.node)
                            .and_then(|publish| {
                                ifoc_rig::realtime::bridge::run_controller_bridge(
                                    &bargs, &stop, publish,
                                )
                            });
                    ifoc_rig::realtime::node_process::finish_process("controller", run)
                }
            })
        }
        Command::Schema { name, out } => {
            let docs = ifoc_rig::cli::schema::all();
            if let Some(dir) = out {
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
                for d in &docs {
                    let path = dir.join(format!("{}.schema.json", d.name));
                    std::fs::write(&path, ifoc_rig::cli::schema::text(d))
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    tracing::info!(path = %path.display(), "schema written");
                }
                return Ok(ExitCode::SUCCESS);
            }
            match name {
                None => {
                    for d in &docs {
                        ifoc_rig::outln!("{:<18} {}", d.name, d.written_by)?;
                    }
                }
                Some(n) => {
                    let Some(d) = docs.iter().find(|d| d.name == n) else {
                        let names: Vec<&str> = docs.iter().map(|d| d.name).collect();
                        anyhow::bail!("no schema named {n:?}; there are: {}", names.join(", "));
                    };
                    ifoc_rig::out!("{}", ifoc_rig::cli::schema::text(d))?;
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Resolve(args) => {
            let scenario = ifoc_rig::experiment::scenario::Scenario::from_file(&args.scenario)?;
            let r = ifoc_rig::experiment::nodes::resolve(&scenario);
            std::fs::create_dir_all(&args.out)
                .with_context(|| format!("cannot create {}", args.out.display()))?;
            for (name, text) in [
                ("plant.json", serde_json::to_string_pretty(&r.plant)?),
                (
                    "controller.json",
                    serde_json::to_string_pretty(&r.controller)?,
                ),
            ] {
                let p = args.out.join(name);
                std::fs::write(&p, text)
                    .with_context(|| format!("cannot write {}", p.display()))?;
                ifoc_rig::outln!("{}", p.display())?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Sim(args) => {
            let scenario = ifoc_rig::experiment::scenario::Scenario::from_file(&args.scenario)?;
            let dir = args
                .out
                .unwrap_or_else(|| PathBuf::from("out").join(&scenario.name));
            let report = ifoc_rig::cli::run_folder::run_sim(&scenario, args.decimation, &dir)?;
            report_outcome(&report, &dir, args.json)
        }
        Command::Campaign(cmd) => match cmd.action {
            None => campaign_run(cmd.run, quiet),
            Some(CampaignAction::Run(args)) => campaign_run(args, quiet),
            Some(CampaignAction::List(args)) => campaign_list(args),
            Some(CampaignAction::Merge(args)) => campaign_merge(args, quiet),
        },
        Command::Run(args) => {
            let scenario = ifoc_rig::experiment::scenario::Scenario::from_file(&args.scenario)?;
            let dir = args
                .out
                .unwrap_or_else(|| PathBuf::from("out").join(format!("{}-run", scenario.name)));
            // Never a silent fallback: a run asked for on the bus runs there, or says why not
            // (exit 3), unless the in-process run is asked for too.
            if let Err(e) = ifoc_rig::realtime::socketcan::SocketCanBus::open(&args.bus) {
                if !args.allow_sim {
                    return Err(anyhow::Error::new(e).context(format!(
                        "rig run needs SocketCAN on {bus}: on Linux with CAN, `sudo rig vcan up {bus}` (or bring up a real interface); `rig sim` or `rig run --allow-sim` runs the scenario in-process",
                        bus = args.bus
                    )));
                }
                eprintln!("rig run: the SocketCAN path is unavailable: {e}");
                eprintln!(
                    "rig run: --allow-sim: running the scenario in-process (mode sim in the report)"
                );
                let report = ifoc_rig::cli::run_folder::run_sim(&scenario, 10, &dir)?;
                return report_outcome(&report, &dir, args.json);
            }
            let opts = ifoc_rig::realtime::supervise::RunOptions {
                bus: args.bus.clone(),
                time_scale: args.time_scale,
                rt: ifoc_rig::realtime::supervise::RtRequest {
                    fifo_priority: args.rt_priority,
                    lock_memory: args.lock_memory,
                },
                lockstep: args.lockstep,
                out: dir.clone(),
                controller_bus: args.controller_bus.clone(),
                external: args
                    .external
                    .map(|side| ifoc_rig::realtime::supervise::ExternalDevice {
                        role: match side {
                            ExternalSide::Plant => ifoc_rig::experiment::device::DeviceRole::Plant,
                            ExternalSide::Controller => {
                                ifoc_rig::experiment::device::DeviceRole::Controller
                            }
                        },
                        profile: args.profile.clone().expect("clap requires it"),
                        device_bus: args.device_bus.clone().expect("clap requires it"),
                        arm: args.arm,
                    }),
            };
            let report = ifoc_rig::cli::run_folder::run_bus(&scenario, &opts)?;
            report_outcome(&report, &dir, args.json)
        }
        Command::Bench { action } => match action {
            BenchAction::Hold {
                profile,
                bus,
                slip,
                i_d,
                i_q,
                seconds,
                arm,
                json,
            } => {
                use ifoc_rig::realtime::device::{hold, HoldOptions, TripCause};
                let profile = ifoc_rig::experiment::device::DeviceProfile::from_file(&profile)?;
                let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
                for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                    signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))
                        .context("cannot handle SIGINT and SIGTERM")?;
                }
                let opts = HoldOptions {
                    bus,
                    slip,
                    i_d,
                    i_q,
                    seconds,
                    arm,
                };
                let r = hold(&profile, &opts, &stop)?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&r)?);
                } else {
                    println!(
                        "{}: {} frames {} on {}; ended: {:?} ({}) at {:.3} s, zero current {:.0} µs later",
                        r.profile,
                        r.built,
                        if r.armed { "sent" } else { "built, none sent (listen-only: --arm to send)" },
                        r.bus,
                        r.cause,
                        r.detail,
                        r.trip_at_s,
                        r.trip_to_zero_current_us
                    );
                    for f in &r.first_frames {
                        println!("  {f}");
                    }
                }
                Ok(exit::code(match r.cause {
                    TripCause::End => exit::PASSED,
                    TripCause::Interrupted => exit::INCOMPLETE,
                    _ => exit::FAILED,
                }))
            }
            BenchAction::Watchdog {
                profile,
                bus,
                parent_pid,
                silence,
            } => {
                use ifoc_rig::experiment::device::watchdog::Verdict;
                use ifoc_rig::realtime::device::{watchdog, watchdog_silence, WatchdogOptions};
                let profile = ifoc_rig::experiment::device::DeviceProfile::from_file(&profile)?;
                if nix::unistd::getppid().as_raw() as u32 != parent_pid {
                    anyhow::bail!(
                        "--parent-pid {parent_pid} is not this watchdog's parent ({}): it would never see that process end",
                        nix::unistd::getppid()
                    );
                }
                let opts = WatchdogOptions {
                    bus,
                    parent_pid,
                    silence: silence.unwrap_or_else(|| watchdog_silence(&profile)),
                };
                let r = watchdog(&profile, &opts, || {
                    use std::io::Write;
                    let mut out = std::io::stdout();
                    let _ = writeln!(out, "ready");
                    let _ = out.flush();
                })?;
                match r.verdict {
                    Verdict::StandDown => eprintln!(
                        "rig bench watchdog: the rig ended with {} disabled; stood down",
                        r.profile
                    ),
                    v => eprintln!(
                        "rig bench watchdog: {} on {}: zero current and disable sent ({})",
                        r.profile,
                        r.bus,
                        if v == Verdict::RigGone {
                            "the rig is gone with the device enabled"
                        } else {
                            "the rig's commands stopped with the device enabled"
                        }
                    ),
                }
                eprintln!(
                    "{}",
                    serde_json::to_string(&serde_json::json!({ "watchdog": r }))?
                );
                Ok(exit::code(if r.verdict == Verdict::StandDown {
                    exit::PASSED
                } else {
                    exit::FAILED
                }))
            }
            BenchAction::Check {
                profile,
                bus,
                duration,
                json,
            } => {
                let profile = ifoc_rig::experiment::device::DeviceProfile::from_file(&profile)?;
                let report = ifoc_rig::realtime::device::check_live(
                    &profile,
                    &bus,
                    std::time::Duration::from_secs_f64(duration),
                )
                .with_context(|| format!("cannot listen on {bus}"))?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&report)?);
                } else {
                    print!("{}", report.table());
                }
                Ok(exit::code(exit::of_check(report.passed)))
            }
            BenchAction::Rt {
                bus,
                scenario,
                cycles,
                rt_priority,
                time_scale,
                floor,
                out,
            } => {
                let exe = std::env::current_exe().context("cannot find the rig executable")?;
                let opts = ifoc_rig::realtime::bench::rt::RtBenchOptions {
                    bus,
                    cycles,
                    priority: rt_priority,
                    scenario,
                    time_scale,
                    out: out.clone(),
                    floor,
                };
                let r = ifoc_rig::realtime::bench::rt::run(&exe, &opts)?;
                let md = ifoc_rig::realtime::bench::rt::markdown(&r);
                std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&r)?)?;
                std::fs::write(out.join("summary.md"), &md)?;
                ifoc_rig::out!("{md}")?;
                ifoc_rig::outln!("\nwritten to {}", out.display())?;
                Ok(exit::code(exit::of_check(
                    r.jitter.within && r.round_trip.within,
                )))
            }
            BenchAction::Telemetry {
                plant_hz,
                controller_hz,
                seconds,
                out,
                compression,
            } => {
                use ifoc_rig::realtime::bench::telemetry::{run, TelemetryBenchOptions};
                let exe = std::env::current_exe().context("cannot find the rig executable")?;
                let opts = TelemetryBenchOptions {
                    plant_hz,
                    controller_hz,
                    seconds,
                    out_dir: out.clone(),
                    compression: match compression {
                        McapCompressionArg::None => {
                            ifoc_rig::realtime::telemetry::McapCompression::None
                        }
                        McapCompressionArg::Zstd => {
                            ifoc_rig::realtime::telemetry::McapCompression::Zstd
                        }
                    },
                };
                let r = run(&opts, &exe, &[])?;
                let json = serde_json::to_string_pretty(&r)?;
                std::fs::write(out.join("report.json"), &json)?;
                ifoc_rig::outln!("{json}")?;
                ifoc_rig::outln!(
                    "\n{} plant + {} controller samples recorded, {} lost; recorder thread {:.2} % of one core; MCAP ({:?}) {} bytes, {:.0} bytes per second of samples",
                    r.plant.received,
                    r.controller.received,
                    r.lost,
                    100.0 * r.recorder_cpu_share,
                    opts.compression,
                    r.mcap_bytes,
                    r.mcap_bytes as f64 / seconds
                )?;
                Ok(exit::code(exit::of_check(r.lost == 0)))
            }
            BenchAction::TelemetryPublisher {
                dir,
                run_name,
                plant_hz,
                controller_hz,
                seconds,
            } => {
                let opts = ifoc_rig::realtime::bench::telemetry::TelemetryBenchOptions {
                    plant_hz,
                    controller_hz,
                    seconds,
                    out_dir: PathBuf::new(),
                    compression: Default::default(),
                };
                ifoc_rig::realtime::bench::telemetry::run_publisher_process(
                    &dir, &run_name, &opts,
                )?;
                Ok(ExitCode::SUCCESS)
            }
            BenchAction::RawEchoServer { bus, rt_priority } => {
                let rt = ifoc_rig::realtime::rt::RtSettings {
                    fifo_priority: rt_priority,
                    lock_memory: true,
                    cpu: None,
                };
                ifoc_rig::realtime::bench::rt::raw_echo_server(&bus, &rt)?;
                Ok(ExitCode::SUCCESS)
            }
        },
        Command::Vcan { action } => {
            let msg = match action {
                VcanAction::Up { name } => ifoc_rig::realtime::netlink::vcan(&name, true)?,
                VcanAction::Down { name } => ifoc_rig::realtime::netlink::vcan(&name, false)?,
            };
            ifoc_rig::outln!("{msg}")?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Can { action } => match action {
            CanAction::Listen {
                bus,
                count,
                timeout,
                json,
                log,
                run_id,
            } => {
                ifoc_rig::cli::cantool::listen(&bus, count, timeout, json, log.as_deref(), run_id)?;
                Ok(ExitCode::SUCCESS)
            }
            CanAction::Send {
                bus,
                message,
                values,
                count,
                period,
                run_id,
            } => {
                ifoc_rig::cli::cantool::send(&bus, &message, &values, count, period, run_id)?;
                Ok(ExitCode::SUCCESS)
            }
            CanAction::Decode {
                log,
                json,
                run_id,
                time_scale,
            } => {
                let bad = ifoc_rig::cli::cantool::decode_log(&log, json, run_id, time_scale)?;
                Ok(exit::code(exit::of_check(bad == 0)))
            }
            CanAction::Convert {
                input,
                output,
                from,
                to,
            } => {
                let code = ifoc_rig::cli::canconvert::convert(
                    &input,
                    &output,
                    from.map(Into::into),
                    to.map(Into::into),
                )?;
                Ok(exit::code(code))
            }
        },
        Command::Sweep(args) => {
            let scenario = ifoc_rig::experiment::scenario::Scenario::from_file(&args.scenario)?;
            let direction = match args.direction {
                JumpDirection::Up => ifoc_rig::experiment::analysis::Direction::Up,
                JumpDirection::Down => ifoc_rig::experiment::analysis::Direction::Down,
            };
            let threads = args
                .threads
                .map_or_else(ifoc_rig::experiment::parallel::default_threads, usize::from);
            for &rate in &args.rates {
                let s = ifoc_rig::experiment::sweep::at_rate(&scenario, rate);
                domain::plant_steps(s.duration, s.rates.plant_hz).map_err(|e| {
                    anyhow::anyhow!(
                        "--rates {rate}: the stretched run is {:.1} s long: {e}",
                        s.duration
                    )
                })?;
            }
            let r = ifoc_rig::experiment::sweep::sweep(&scenario, &args.rates, direction, threads);
            if args.json {
                ifoc_rig::outln!("{}", serde_json::to_string_pretty(&r)?)?;
            } else {
                ifoc_rig::out!("{}", ifoc_rig::cli::report::sweep_table(&r))?;
            }
            Ok(exit::code(exit::of_check(
                r.extrapolation_error
                    .is_some_and(|e| e <= ifoc_rig::experiment::sweep::EXTRAPOLATION_TOLERANCE),
            )))
        }
    }
}

/// Prints a run's summary and where its folder is; the exit code says how it ended
/// ([`ifoc_rig::experiment::exit`]).
/// Ctrl-C, SIGTERM or SIGHUP set `stop` (the running cases finish, no new one starts); a second
/// one ends the process at once.
fn stop_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        // Checked before the flag is set: only a second signal ends it at once.
        signal_hook::flag::register_conditional_shutdown(
            sig,
            i32::from(exit::INCOMPLETE),
            std::sync::Arc::clone(&stop),
        )
        .and_then(|_| signal_hook::flag::register(sig, std::sync::Arc::clone(&stop)))
        .context("cannot handle SIGINT, SIGTERM and SIGHUP")?;
    }
    Ok(stop)
}

/// Reads a campaign, its `--case` selection and its `--shard`, saying which shard and why.
fn campaign_of(
    file: &std::path::Path,
    max_cases: u64,
    cases: &[String],
    shard: Option<&ifoc_rig::cli::campaign::ShardSpec>,
    quiet: bool,
) -> Result<ifoc_rig::cli::campaign::Campaign> {
    let c = ifoc_rig::cli::campaign::Campaign::from_file_limited(file, max_cases)?;
    let c = if cases.is_empty() {
        c
    } else {
        c.select(cases).map_err(anyhow::Error::msg)?
    };
    let Some(spec) = shard else {
        return Ok(c);
    };
    let shard = spec
        .resolve(|k| std::env::var(k).ok())
        .map_err(anyhow::Error::msg)?;
    if *spec == ifoc_rig::cli::campaign::ShardSpec::Bazel {
        // Bazel's sign that the test runner knows sharding.
        if let Ok(f) = std::env::var("TEST_SHARD_STATUS_FILE") {
            std::fs::write(&f, b"").with_context(|| format!("cannot touch {f}"))?;
        }
    }
    let c = c.shard(shard);
    let msg = format!(
        "shard {} ({}): {} of the campaign's {} cases",
        c.shard.label(),
        c.shard.source,
        c.len(),
        c.unsharded_len()
    );
    tracing::info!("{msg}");
    if !quiet {
        eprintln!("rig campaign: {msg}");
    }
    Ok(c)
}

fn campaign_run(args: CampaignArgs, quiet: bool) -> Result<ExitCode> {
    let file = args.campaign.clone().context("a campaign file is needed")?;
    let c = campaign_of(
        &file,
        args.max_cases,
        &args.cases,
        args.shard.as_ref(),
        quiet,
    )?;
    let dir = args.out.clone().unwrap_or_else(|| {
        let name = if c.shard.count > 1 {
            format!("{}-shard-{}-of-{}", c.name, c.shard.index, c.shard.count)
        } else {
            c.name.clone()
        };
        PathBuf::from("out/campaign").join(name)
    });
    let threads = args
        .threads
        .map_or_else(ifoc_rig::experiment::parallel::default_threads, usize::from);
    let staging = ifoc_rig::cli::run_folder::Staging::new(&dir)?;
    let out = ifoc_rig::cli::campaign::Folder {
        path: staging.path(),
        shown: staging.final_path(),
    };
    // Ctrl-C or SIGTERM: start no new case, keep the finished ones; a second one ends
    // the process at once (the partial folder stays behind under its hidden name).
    let stop = stop_flag()?;
    let bar = progress_bar(c.len(), quiet);
    let r = match args.mode {
        CampaignMode::Sim => ifoc_rig::cli::campaign::run(
            &c,
            threads,
            args.decimation,
            args.keep.into(),
            out,
            &stop,
            || bar.inc(1),
        )?,
        CampaignMode::Vcan => {
            // No silent fallback: a campaign asked to run on the bus runs there.
            ifoc_rig::realtime::socketcan::SocketCanBus::open(&args.bus)?;
            let opts = ifoc_rig::realtime::supervise::RunOptions {
                bus: args.bus.clone(),
                time_scale: args.time_scale,
                rt: Default::default(),
                lockstep: false,
                out: PathBuf::new(),
                controller_bus: args.controller_bus.clone(),
                external: None,
            };
            ifoc_rig::cli::campaign::run_on_bus(&c, &opts, args.keep.into(), out, &stop, || {
                bar.inc(1)
            })?
        }
    };
    bar.finish_and_clear();
    staging.commit()?;
    campaign_outcome(&r, &dir, args.json)
}

/// Prints a campaign's outcome (its digest, or `campaign.json` with `--json`) and gives its exit
/// code.
fn campaign_outcome(
    r: &ifoc_rig::cli::campaign::CampaignReport,
    dir: &std::path::Path,
    json: bool,
) -> Result<ExitCode> {
    if json {
        // The file itself: what is printed is what was written.
        let p = dir.join("campaign.json");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
        ifoc_rig::out!("{text}")?;
        eprintln!("written to {}", dir.display());
    } else {
        ifoc_rig::out!("{}", r.digest)?;
        ifoc_rig::outln!("\nwritten to {}", dir.display())?;
    }
    if let Some(why) = &r.aborted {
        eprintln!(
            "rig campaign: aborted: {} of {} cases did not run: {why}",
            r.not_run, r.cases
        );
        // A campaign knows its failed case's code; a merge of an aborted shard does not.
        let code = if r.aborted_code == 0 {
            exit::INCOMPLETE
        } else {
            r.aborted_code
        };
        return Ok(exit::code(code));
    }
    if r.interrupted {
        eprintln!(
            "rig campaign: interrupted: {} of {} cases did not run",
            r.not_run, r.cases
        );
    }
    Ok(exit::code(exit::of_campaign(r.interrupted, r.all_passed())))
}

/// The campaign's progress on standard error: cases done, rate and time left (hidden with
/// `--quiet`, and by indicatif when standard error is no terminal).
fn progress_bar(cases: usize, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    indicatif::ProgressBar::new(cases as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {human_pos}/{human_len} cases  {per_sec}  {elapsed} elapsed, {eta} left",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    )
}

fn campaign_list(args: CampaignListArgs) -> Result<ExitCode> {
    let c = campaign_of(
        &args.campaign,
        args.max_cases,
        &args.cases,
        args.shard.as_ref(),
        true,
    )?;
    let n = c.shard.count;
    if !args.json {
        ifoc_rig::outln!(
            "# campaign {}: {} cases{}",
            c.name,
            c.len(),
            if n > 1 {
                format!(
                    " of {} in shard {} ({})",
                    c.unsharded_len(),
                    c.shard.label(),
                    c.shard.source
                )
            } else {
                String::new()
            }
        )?;
        ifoc_rig::outln!("position\tid\tshard\tname\tfolder")?;
    }
    for i in 0..c.len() {
        let case = c.case(i);
        let id = c.id(&case);
        let shard = ifoc_rig::cli::campaign::shard::shard_of(&id, n) + 1;
        if args.json {
            let line = ifoc_rig::cli::campaign::ListedCase {
                position: c.position(i),
                id,
                shard,
                shards: n,
                case,
            };
            ifoc_rig::outln!("{}", serde_json::to_string(&line)?)?;
        } else {
            ifoc_rig::outln!(
                "{}\t{id}\t{shard}/{n}\t{}\t{}",
                c.position(i),
                case.name.replace(['\t', '\n'], " "),
                case.folder
            )?;
        }
    }
    Ok(exit::code(exit::PASSED))
}

fn campaign_merge(args: CampaignMergeArgs, quiet: bool) -> Result<ExitCode> {
    let first = ifoc_rig::cli::campaign::manifest_head(&args.shards[0])?;
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/campaign").join(&first.campaign.name));
    let canon = |p: &std::path::Path| std::fs::canonicalize(p).ok();
    if let Some(d) = canon(&dir) {
        if let Some(s) = args.shards.iter().find(|s| canon(s) == Some(d.clone())) {
            anyhow::bail!(
                "the output folder {} is one of the shards ({}): give another --out",
                dir.display(),
                s.display()
            );
        }
    }
    let staging = ifoc_rig::cli::run_folder::Staging::new(&dir)?;
    let out = ifoc_rig::cli::campaign::Folder {
        path: staging.path(),
        shown: staging.final_path(),
    };
    let r = ifoc_rig::cli::campaign::merge(&args.shards, out)?;
    staging.commit()?;
    if !quiet {
        eprintln!(
            "rig campaign merge: {} shards, {} of {} cases ran",
            args.shards.len(),
            r.run,
            r.cases
        );
    }
    campaign_outcome(&r, &dir, args.json)
}

fn report_outcome(
    report: &ifoc_rig::experiment::checks::RunReport,
    dir: &std::path::Path,
    json: bool,
) -> Result<ExitCode> {
    if json {
        // The file itself: what is printed is what was written.
        let p = dir.join("report.json");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
        ifoc_rig::outln!("{}", text.trim_end())?;
        eprintln!("written to {}", dir.display());
    } else {
        ifoc_rig::out!("{}", ifoc_rig::cli::run_folder::summary_markdown(report))?;
        ifoc_rig::outln!("\nwritten to {}", dir.display())?;
    }
    if let Some(why) = report.invalid_reason() {
        eprintln!("rig: the run is not valid: {why}");
    }
    Ok(exit::code(exit::of_report(report)))
}
