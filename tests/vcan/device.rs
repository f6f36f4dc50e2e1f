//! Bench mode against a device the rig did not write: `scripts/crosscheck/device_emulator.py`
//! (python-can, cantools, scipy) plays the example inverter of `profiles/` on vcan0, and
//! candump is the witness of what went over the bus.

use super::BUS;
use ifoc_tests::{python, repo_root, rig_bin, temp_dir};
use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Output, Stdio};
use std::time::Duration;

/// The example profile, as a slower device would keep it: commands and status every 5 ms (the emulator's
/// Python loop on the emulated machine keeps 5 ms, not 1 ms), a 50 ms timeout. Written beside
/// a copy of the DBC.
fn slow_profile(dir: &Path) -> PathBuf {
    let src = repo_root().join("profiles/example_inverter.toml");
    let text = std::fs::read_to_string(&src).unwrap();
    let slow = text
        .replace("period = 0.001", "period = 0.05")
        .replace("timeout = 0.02", "timeout = 1.0");
    assert_eq!(slow.matches("period = 0.05\n").count(), 2, "{slow}");
    assert!(slow.contains("timeout = 1.0\n"), "{slow}");
    std::fs::copy(
        repo_root().join("profiles/example_inverter.dbc"),
        dir.join("example_inverter.dbc"),
    )
    .unwrap();
    let p = dir.join("slow_inverter.toml");
    std::fs::write(&p, slow).unwrap();
    p
}

/// The emulator, once it says it is on the bus (importing scipy takes seconds on the emulated
/// machine), with the reader of the rest of its output.
fn emulator(seconds: f64, extra: &[&str]) -> (Child, BufReader<ChildStdout>) {
    let mut child = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/device_emulator.py"))
        .args(["--bus", BUS, "--period", "0.05", "--duration"])
        .arg(seconds.to_string())
        .arg("--dbc")
        .arg(repo_root().join("profiles/example_inverter.dbc"))
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python with python-can, cantools and scipy");
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), r#"{"ready": true}"#, "the emulator started");
    (child, out)
}

fn finished((mut child, mut out): (Child, BufReader<ChildStdout>)) -> Value {
    let mut rest = String::new();
    out.read_to_string(&mut rest).unwrap();
    let st = child.wait().unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(st.success(), "emulator: {err}");
    serde_json::from_str(rest.lines().last().expect("the emulator's summary")).unwrap()
}

fn check(profile: &Path, seconds: &str) -> (Output, Value) {
    let out = Command::new(rig_bin())
        .args(["bench", "check"])
        .arg(profile)
        .args(["--bus", BUS, "--duration", seconds, "--json"])
        .output()
        .unwrap();
    let report = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "rig bench check printed no JSON ({e}): {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out, report)
}

fn verdict<'a>(report: &'a Value, message: &str, check: &str) -> &'a Value {
    report["verdicts"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["message"] == message && v["check"] == check)
        .unwrap_or_else(|| panic!("no verdict {message} {check}: {report}"))
}

fn candump(log: &Path) -> Child {
    Command::new("candump")
        .args(["-L", "-r", "4194304", BUS])
        .stdout(std::fs::File::create(log).unwrap())
        .stderr(Stdio::piped())
        .spawn()
        .expect("candump (can-utils)")
}

fn stop(mut dump: Child) {
    let st = Command::new("kill")
        .args(["-INT", &dump.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    dump.wait().unwrap();
}

/// Listening transmits nothing: `rig bench check` passes the device, and `rig bench hold`
/// without `--arm` builds its frames and sends none, candump seeing only the device's frames
/// throughout.
#[test]
fn bench_check_passes_a_device_that_keeps_its_profile_and_listening_transmits_nothing() {
    let dir = temp_dir("vcan-bench-check");
    let profile = slow_profile(&dir);
    let log = dir.join("bus.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    // Long enough for both commands to start and listen on the emulated machine (a second or
    // two each to start).
    let device = emulator(12.0, &[]);
    std::thread::sleep(Duration::from_millis(300));
    let (out, report) = check(&profile, "2");
    let (held, listen) = hold(&profile, &["--seconds", "1"]);
    let summary = finished(device);
    std::thread::sleep(Duration::from_millis(200));
    stop(dump);
    assert_eq!(out.status.code(), Some(0), "{report:#}");
    assert_eq!(report["passed"], true);
    for c in [
        "present", "period", "length", "counter", "checksum", "range", "limits",
    ] {
        assert_eq!(
            verdict(&report, "INV_Status", c)["passed"],
            true,
            "{c}: {report:#}"
        );
    }
    assert_eq!(verdict(&report, "INV_Cmd", "free")["passed"], true);
    // The witness: every frame on the bus is one the device sent, none the rig's.
    let text = std::fs::read_to_string(&log).unwrap();
    let frames: Vec<&str> = text.lines().collect();
    let sent = summary["sent"].as_u64().unwrap();
    assert!(sent > 60, "the device sent {sent} frames");
    assert_eq!(
        frames.len() as u64,
        sent,
        "candump saw exactly the device's frames"
    );
    assert!(
        frames.iter().all(|l| l.contains(" vcan0 0CF20B02#")),
        "only INV_Status frames: {:?}",
        frames.iter().find(|l| !l.contains("0CF20B02#"))
    );
    // And the hold without --arm.
    assert_eq!(held.status.code(), Some(0), "{listen:#}");
    assert_eq!(listen["armed"], false);
    assert_eq!(listen["transmitted"], 0);
    assert!(listen["built"].as_u64().unwrap() > 15, "{listen:#}");
    assert!(listen["first_frames"][0]
        .as_str()
        .unwrap()
        .starts_with("vcan0 0CF20A01#"));
    assert_eq!(
        summary["received"], 0,
        "the device heard no command: {summary}"
    );
    assert!(commands(&log).is_empty(), "candump saw no command frame");
}

#[test]
fn bench_check_fails_a_device_whose_checksums_and_counters_break_its_profile() {
    let dir = temp_dir("vcan-bench-check-bad");
    let profile = slow_profile(&dir);
    let device = emulator(
        3.0,
        &["--bad-checksum-every", "10", "--skip-counter-every", "15"],
    );
    std::thread::sleep(Duration::from_millis(300));
    let (out, report) = check(&profile, "1.5");
    finished(device);
    assert_eq!(out.status.code(), Some(1), "{report:#}");
    assert_eq!(report["passed"], false);
    let cs = verdict(&report, "INV_Status", "checksum");
    assert_eq!(cs["passed"], false, "{cs}");
    let ct = verdict(&report, "INV_Status", "counter");
    assert_eq!(ct["passed"], false, "{ct}");
    assert!(ct["detail"].as_str().unwrap().contains("jumps"), "{ct}");
    // What the device did right still passes.
    assert_eq!(verdict(&report, "INV_Status", "range")["passed"], true);
}

#[test]
fn bench_check_of_a_device_that_never_answers_fails_and_says_which_message() {
    let dir = temp_dir("vcan-bench-check-silent");
    let profile = slow_profile(&dir);
    let (out, report) = check(&profile, "0.5");
    assert_eq!(out.status.code(), Some(1));
    let v = verdict(&report, "INV_Status", "present");
    assert_eq!(v["passed"], false);
    assert!(
        v["detail"]
            .as_str()
            .unwrap()
            .starts_with("0 frames of id 0CF20B02 (29-bit)"),
        "{v}"
    );
    assert_eq!(report["transmitted"], 0);
}

fn hold(profile: &Path, extra: &[&str]) -> (Output, Value) {
    let out = Command::new(rig_bin())
        .args(["bench", "hold"])
        .arg(profile)
        // κ = 1 slip for i_q = 0.1 A at i_d = 4 A: a torque that takes the unloaded motor
        // towards 260 rad/s, under the profile's 400 rad/s.
        .args([
            "--bus", BUS, "--slip", "0.34", "--i-d", "4", "--i-q", "0.1", "--json",
        ])
        .args(extra)
        .output()
        .unwrap();
    let report = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "rig bench hold printed no JSON ({e}): {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out, report)
}

/// The INV_Cmd frames of a candump log, decoded by the rig's DBC codec: (enable, i_d, i_q).
fn commands(log: &Path) -> Vec<(f64, f64, f64)> {
    let db = ifoc_protocol::dbc::DbcDatabase::from_dbc(
        &std::fs::read_to_string(repo_root().join("profiles/example_inverter.dbc")).unwrap(),
    )
    .unwrap();
    let m = db.message("INV_Cmd").unwrap();
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .filter_map(|l| l.split_once(" 0CF20A01#"))
        .map(|(_, hex)| {
            let mut d = [0u8; 8];
            for (i, b) in d.iter_mut().enumerate() {
                *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap();
            }
            let v = |n: &str| m.signal(n).unwrap().decode(&d);
            (v("INV_EnableCmd"), v("INV_IdRef"), v("INV_IqRef"))
        })
        .collect()
}

#[test]
fn bench_hold_armed_drives_the_device_and_ends_with_zero_current_then_disable() {
    let dir = temp_dir("vcan-bench-hold-armed");
    let profile = slow_profile(&dir);
    let log = dir.join("bus.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator(4.0, &[]);
    std::thread::sleep(Duration::from_millis(200));
    let (out, report) = hold(&profile, &["--seconds", "1.5", "--arm"]);
    let summary = finished(device);
    stop(dump);
    assert_eq!(out.status.code(), Some(0), "{report:#}");
    assert_eq!(report["cause"], "end");
    let sent = report["transmitted"].as_u64().unwrap();
    assert_eq!(sent, report["built"].as_u64().unwrap());
    // The device, in its own terms, accepted every frame: checksums and counters valid.
    assert_eq!(summary["accepted"].as_u64().unwrap(), sent, "{summary}");
    assert_eq!(summary["refused"], 0);
    assert_eq!(summary["state"], 1, "Ready after the disable: {summary}");
    assert!(
        summary["speed"].as_f64().unwrap() > 1.0,
        "the motor turned: {summary}"
    );
    let cmds = commands(&log);
    assert_eq!(cmds.len() as u64, sent, "candump saw every command");
    let n = cmds.len();
    assert_eq!(cmds[n - 2], (1.0, 0.0, 0.0), "zero current, still enabled");
    assert_eq!(cmds[n - 1], (0.0, 0.0, 0.0), "then the disable");
    let (_, i_d, i_q) = cmds[n - 3];
    assert!(
        (i_d - 4.0).abs() < 1e-9 && (i_q - 0.1).abs() < 1e-9,
        "the held command before: {:?}",
        cmds[n - 3]
    );
}

#[test]
fn bench_hold_trips_to_zero_current_when_the_device_falls_silent() {
    let dir = temp_dir("vcan-bench-hold-timeout");
    let profile = slow_profile(&dir);
    let log = dir.join("bus.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator(8.0, &["--silent-after", "3.0"]);
    std::thread::sleep(Duration::from_millis(200));
    let (out, report) = hold(&profile, &["--seconds", "10", "--arm"]);
    finished(device);
    stop(dump);
    assert_eq!(out.status.code(), Some(1), "{report:#}");
    assert_eq!(report["cause"], "timeout", "{report:#}");
    let at = report["trip_at_s"].as_f64().unwrap();
    assert!(report["feedback_valid"].as_u64().unwrap() > 0, "{report:#}");
    assert!(at > 1.0 && at < 6.0, "{report:#}");
    let cmds = commands(&log);
    let n = cmds.len();
    assert_eq!(cmds[n - 2], (1.0, 0.0, 0.0));
    assert_eq!(cmds[n - 1], (0.0, 0.0, 0.0));
}
