//! Isolation on the bus: a node acts only on frames of its own run, a second rig refuses a bus
//! in use, and a babbling source on the command id drives the plant to its safe state without a
//! forged command ever being applied.

use super::{open, rig_run, BUS};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{
    CurrentCommand, E2eSender, FaultCode, Frame, Message, MessageKind, NodeState, RigCommand,
    RigControl,
};
use ifoc_rig::experiment::bus::{BusEvent, Transport};
use ifoc_tests::{rig_bin, temp_dir};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The command id, from the DBC.
fn command_id_hex() -> String {
    format!("{:X}", codec().id(MessageKind::CurrentCommand))
}

/// A short scenario without expectations on the speed (a run that lasts `duration` s).
fn scenario(dir: &std::path::Path, duration: f64) -> std::path::PathBuf {
    scenario_with(dir, duration, "")
}

/// The same with more TOML appended.
fn scenario_with(dir: &std::path::Path, duration: f64, more: &str) -> std::path::PathBuf {
    let p = dir.join("short.toml");
    std::fs::write(
        &p,
        format!("name = \"short\"\nduration = {duration}\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n[drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n{more}"),
    )
    .unwrap();
    p
}

/// Starts the `plant` process alone on the bus for run identity `run`, with the setup
/// `rig resolve` writes for the scenario.
fn plant_alone(scenario: &std::path::Path, run: u32, time_scale: f64) -> Child {
    let setups = scenario.with_extension("nodes");
    let o = Command::new(rig_bin())
        .arg("resolve")
        .arg(scenario)
        .arg("--out")
        .arg(&setups)
        .output()
        .expect("rig resolve");
    assert!(o.status.success(), "{o:?}");
    Command::new(rig_bin().with_file_name("plant"))
        .arg("--setup")
        .arg(setups.join("plant.json"))
        .args(["--bus", BUS, "--run-id", &run.to_string()])
        .args([
            "--time-scale",
            &time_scale.to_string(),
            "--start-timeout",
            "20",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the plant")
}

fn rig_control(
    tx: &mut ifoc_rig::realtime::socketcan::SocketCanBus,
    s: &mut E2eSender,
    cmd: RigCommand,
) {
    let mut f = codec()
        .encode(&Message::RigControl(RigControl {
            command: cmd,
            run_id: (s.run() & 0xFFFF) as u16,
            time_scale: 1.0,
        }))
        .frame;
    s.stamp(&mut f).unwrap();
    tx.send(&f).unwrap();
}

/// Waits for the plant's status frame with `state` (and returns its fault).
fn wait_for_plant_state(
    rx: &mut ifoc_rig::realtime::socketcan::SocketCanBus,
    state: NodeState,
    within: Duration,
) -> Option<FaultCode> {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        if let Some(BusEvent::Frame(f)) = rx.recv(Duration::from_millis(50)).unwrap() {
            if let Ok(Message::Status { status, .. }) = codec().decode(&f) {
                if status.state == state {
                    return Some(status.fault);
                }
            }
        }
    }
    None
}

fn plant_status_port() -> ifoc_rig::realtime::socketcan::SocketCanBus {
    let rx = open();
    rx.set_filters(&[codec().id(MessageKind::PlantStatus)])
        .unwrap();
    rx
}

/// The plant's closing JSON summary.
fn summary(child: Child) -> serde_json::Value {
    let out = child.wait_with_output().expect("plant output");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .last()
        .unwrap_or_else(|| panic!("no summary: {text}"));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn command(s: &mut E2eSender, c: CurrentCommand) -> Frame {
    let mut f = codec().encode(&Message::CurrentCommand(c)).frame;
    s.stamp(&mut f).unwrap();
    f
}

/// A plant of run A ignores a Start and commands stamped for run B (with A's `RunId` in the
/// Start), counts the commands as frames of another run and applies none of them.
#[test]
fn frames_of_another_run_are_rejected_and_counted() {
    let dir = temp_dir("vcan-iso-wrong-run");
    let (run_a, run_b) = (0x1111_2222u32, 0x3333_2222u32);
    let plant = plant_alone(&scenario(&dir, 1.0), run_a, 0.5);
    let mut status = plant_status_port();
    assert!(
        wait_for_plant_state(&mut status, NodeState::Ready, Duration::from_secs(10)).is_some(),
        "the plant never announced Ready"
    );
    let mut tx = open();
    // A Start of run B that carries the low 16 bits of A: the CRC under B does not hold for A.
    let mut start_b = codec().sender(MessageKind::RigControl).for_run(run_b);
    rig_control(&mut tx, &mut start_b, RigCommand::Start);
    assert!(
        wait_for_plant_state(&mut status, NodeState::Running, Duration::from_millis(600)).is_none(),
        "the plant started on a Start of another run"
    );
    let mut control = codec().sender(MessageKind::RigControl).for_run(run_a);
    rig_control(&mut tx, &mut control, RigCommand::Start);
    let mut foreign = codec().sender(MessageKind::CurrentCommand).for_run(run_b);
    let cmd = CurrentCommand {
        slip: 5.0,
        i_d: 4.0,
        i_q: 1.0,
    };
    // One every two periods of the plant's clock (4 ms wall at half real time).
    for _ in 0..200 {
        tx.send(&command(&mut foreign, cmd)).unwrap();
        std::thread::sleep(Duration::from_millis(4));
    }
    rig_control(&mut tx, &mut control, RigCommand::Stop);
    let s = summary(plant);
    assert_eq!(s["stopped_by_rig"], true, "{s}");
    let rx = &s["rx"];
    assert_eq!(rx["ok"], 0, "{rx}");
    assert_eq!(rx["lost"], 0, "{rx}");
    assert_eq!(rx["wrong_crc"], 1, "only the first foreign frame: {rx}");
    assert_eq!(rx["wrong_run"], 199, "{rx}");
    assert_eq!(s["command_guard"]["applied"], 0, "{s}");
}

fn node_count(name: &str) -> usize {
    let o = Command::new("pgrep")
        .args(["-x", name])
        .output()
        .expect("pgrep");
    String::from_utf8_lossy(&o.stdout).lines().count()
}

/// While one `rig run` is on the bus, a second one refuses with exit 3 naming what it heard,
/// starts no node and writes no run folder; the first run completes undisturbed.
#[test]
fn a_second_rig_run_on_a_busy_bus_refuses_and_starts_no_node() {
    let dir = temp_dir("vcan-iso-busy");
    let s = scenario(&dir, 6.0);
    let first_out = dir.join("first");
    let first = Command::new(rig_bin())
        .args([
            "run",
            s.to_str().unwrap(),
            "--bus",
            BUS,
            "--time-scale",
            "0.2",
        ])
        .args(["--out", first_out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("first rig run");
    // Its nodes are up once their status frames are on the bus.
    let mut status = plant_status_port();
    assert!(
        wait_for_plant_state(&mut status, NodeState::Running, Duration::from_secs(60)).is_some(),
        "the first run never started"
    );
    let (plants, controllers) = (node_count("plant"), node_count("controller"));
    assert_eq!((plants, controllers), (1, 1));
    let second_out = dir.join("second");
    let mut second = Command::new(rig_bin())
        .args([
            "run",
            s.to_str().unwrap(),
            "--bus",
            BUS,
            "--time-scale",
            "0.2",
        ])
        .args(["--out", second_out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("second rig run");
    // While it runs, no node beyond the first run's pair ever appears.
    let mut most = (0, 0);
    while second.try_wait().unwrap().is_none() {
        let n = (node_count("plant"), node_count("controller"));
        most = (most.0.max(n.0), most.1.max(n.1));
        std::thread::sleep(Duration::from_millis(50));
    }
    let second = second.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(
        second.status.code(),
        Some(ifoc_rig::experiment::exit::ENVIRONMENT.into()),
        "{err}"
    );
    assert!(err.contains("bus vcan0 is in use"), "{err}");
    assert!(err.contains("CurrentCommand"), "names what it heard: {err}");
    assert!(
        most.0 <= 1 && most.1 <= 1,
        "the second run started a node: {most:?}"
    );
    assert!(
        !second_out.exists(),
        "the second run wrote {}",
        second_out.display()
    );
    let first = first.wait_with_output().unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(first_out.join("report.json")).unwrap())
            .unwrap();
    assert_eq!(
        report["validity"]["complete"], true,
        "{}",
        report["validity"]
    );
    assert_eq!(
        report["extra"]["plant"]["command_guard"]["babbling_at"],
        serde_json::Value::Null
    );
    assert!(
        first.status.code().is_some(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
}

/// `cangen` flooding the command id (as fast as it can, random payloads, 8 bytes).
fn cangen_flood() -> Child {
    Command::new("cangen")
        .args([
            BUS,
            "-g",
            "0",
            "-I",
            &command_id_hex(),
            "-L",
            "8",
            "-p",
            "10",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("cangen (can-utils)")
}

fn stop(mut c: Child) {
    let _ = c.kill();
    let _ = c.wait();
}

/// A `cangen` flood on the command id during a `rig run`: the plant goes to its safe state
/// (event, status, fault `e2e_error`), the report says the run did not complete (exit 4) with
/// the detection in its reasons, and the currents the plant applied are only ever the
/// controller's (its d current is u2⁰ or zero, never a random value).
#[test]
fn a_cangen_flood_during_a_run_drives_the_plant_safe_and_the_run_is_reported_incomplete() {
    let dir = temp_dir("vcan-iso-flood-run");
    let s = scenario(&dir, 1.5);
    let out = dir.join("run");
    let watcher = std::thread::spawn(|| {
        // The flood starts once the run is on the bus (after the rig's busy-bus check).
        let mut status = plant_status_port();
        let started =
            wait_for_plant_state(&mut status, NodeState::Running, Duration::from_secs(60));
        std::thread::sleep(Duration::from_secs(3));
        (started, cangen_flood())
    });
    let (o, r) = rig_run(&s, &out, "0.1", &[]);
    let (started, flood) = watcher.join().unwrap();
    stop(flood);
    assert!(started.is_some(), "the run never started");
    assert_eq!(
        o.status.code(),
        Some(ifoc_rig::experiment::exit::INCOMPLETE.into())
    );
    let reasons = r["validity"]["incomplete"].to_string();
    assert!(
        reasons.contains("babbling source on the command id"),
        "{reasons}"
    );
    let plant = &r["extra"]["plant"];
    let events = plant["events"].to_string();
    assert!(
        events.contains("plant: babbling source on the command id"),
        "{events}"
    );
    let g = &plant["command_guard"];
    assert!(g["babbling_at"].as_f64().is_some(), "{g}");
    // Every d current the plant applied (trace, 1 kHz) is the controller's u2⁰ or zero.
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let u2 = header.iter().position(|h| *h == "u2_a").expect("u2 column");
    for l in lines {
        let v: f64 = l.split(',').nth(u2).unwrap().parse().unwrap();
        assert!(
            (v - 4.0).abs() < 1e-9 || v == 0.0,
            "applied d current {v} A: {l}"
        );
    }
}

/// The figure of `docs/benchmarks.md`: the test plays the controller, sending one genuine
/// command per period with constant values, while `cangen` floods the command id for
/// `IFOC_FLOOD_SECONDS` (default 10) wall seconds. Every applied command whose values differ
/// from the one before it is counted by the plant, so a forged command applied would show as
/// more than the one change from the initial command to the genuine one. Prints the figures as
/// one JSON line.
#[test]
fn a_cangen_flood_on_the_command_id_applies_no_forged_command() {
    let flood_s: f64 = std::env::var("IFOC_FLOOD_SECONDS")
        .ok()
        .map(|v| v.parse().expect("IFOC_FLOOD_SECONDS"))
        .unwrap_or(10.0);
    let dir = temp_dir("vcan-iso-flood");
    let time_scale = 0.1;
    let run = 0x0F0F_1234u32;
    // A command timeout of 0.5 s (5 s of wall time): a stall of this thread in a loaded VM
    // must not put the plant in its safe state before the flood does.
    let plant = plant_alone(
        &scenario_with(
            &dir,
            (flood_s + 4.0) * time_scale,
            "\n[safety]\ncommand_timeout = 0.5\nfeedback_timeout = 0.5\n",
        ),
        run,
        time_scale,
    );
    let mut status = plant_status_port();
    assert!(
        wait_for_plant_state(&mut status, NodeState::Ready, Duration::from_secs(10)).is_some(),
        "the plant never announced Ready"
    );
    let mut tx = open();
    let mut control = codec().sender(MessageKind::RigControl).for_run(run);
    rig_control(&mut tx, &mut control, RigCommand::Start);
    let mut genuine = codec().sender(MessageKind::CurrentCommand).for_run(run);
    let cmd = CurrentCommand {
        slip: 5.0,
        i_d: 4.0,
        i_q: 1.0,
    };
    let period = Duration::from_secs_f64(1e-3 / time_scale);
    let start = Instant::now();
    let mut flood = None;
    let mut next = start;
    let mut safe_fault = None;
    while start.elapsed().as_secs_f64() < flood_s + 2.0 {
        if flood.is_none() && start.elapsed() >= Duration::from_secs(1) {
            flood = Some(cangen_flood());
        }
        // The flood fills the interface's queue: a send may be refused now and then.
        let _ = tx.send(&command(&mut genuine, cmd));
        next += period;
        while let Some(BusEvent::Frame(f)) = status.recv(Duration::ZERO).unwrap() {
            if let Ok(Message::Status { status, .. }) = codec().decode(&f) {
                if status.state == NodeState::SafeStop {
                    safe_fault = Some(status.fault);
                }
            }
        }
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    stop(flood.expect("the flood ran"));
    std::thread::sleep(Duration::from_millis(100));
    rig_control(&mut tx, &mut control, RigCommand::Stop);
    let s = summary(plant);
    let g = &s["command_guard"];
    let rx = &s["rx"];
    let changes = g["value_changes"].as_u64().unwrap();
    let (onset, detected) = (
        g["onset_at"].as_f64().expect("an onset"),
        g["babbling_at"].as_f64().expect("babbling detected"),
    );
    let frames: u64 = [
        "ok",
        "lost",
        "wrong_crc",
        "wrong_run",
        "repeated_counter",
        "wrong_length",
    ]
    .iter()
    .map(|k| rx[k].as_u64().unwrap())
    .sum();
    eprintln!(
        "{}",
        serde_json::json!({
            "flood_wall_s": flood_s,
            "forged_applied": changes - 1,
            "applied": g["applied"],
            "detection_sim_s": detected - onset,
            "detection_periods": (detected - onset) / 1e-3,
            "command_id_frames_received": frames,
            "rx": rx,
        })
    );
    assert_eq!(changes, 1, "a forged command was applied: {s}");
    assert_eq!(safe_fault, Some(FaultCode::E2eError), "{s}");
    let events = s["events"].to_string();
    assert!(
        events.contains("babbling source on the command id"),
        "{events}"
    );
    assert!(
        g["applied"].as_u64().unwrap() > 10,
        "genuine commands applied before: {g}"
    );
}

/// The cantools witness computes the CRC under a run identity independently, and agrees with
/// the rig: the frame it encodes for run A is the rig's stamped frame, passes the check of run
/// A and fails that of run B.
#[test]
fn the_cantools_witness_computes_the_same_crc_under_a_run_identity() {
    let run_a = 0xDEAD_BEEFu32;
    let mut s = codec().sender(MessageKind::CurrentCommand).for_run(run_a);
    for (counter, slip) in [(0u8, 16.04), (1, -250.5), (2, 0.0)] {
        let rig = command(
            &mut s,
            CurrentCommand {
                slip,
                i_d: 4.0,
                i_q: 1.173,
            },
        );
        let o = Command::new(ifoc_tests::python())
            .arg(ifoc_tests::repo_root().join("scripts/crosscheck/cantools_witness.py"))
            .args(["encode", "CurrentCommand"])
            .arg(format!(
                "{{\"Slip\": {slip}, \"Id\": 4.0, \"Iq\": 1.173, \"CmdCounter\": {counter}}}"
            ))
            .arg(run_a.to_string())
            .output()
            .expect("the cantools witness");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout);
        let (id, hex) = text.trim().split_once('#').expect("ID#HEX");
        assert_eq!(u32::from_str_radix(id, 16).unwrap(), rig.id);
        let bytes: Vec<u8> = (0..8)
            .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
            .collect();
        assert_eq!(bytes, rig.data, "counter {counter}");
        assert!(ifoc_protocol::crc_matches(&rig, run_a));
        assert!(!ifoc_protocol::crc_matches(&rig, run_a ^ 1));
    }
}
