//! `rig run` never passes a run that did not run, and leaves nothing behind, whatever kills
//! what: a node killed from outside, SIGINT and SIGTERM of the rig (stopped in order, exit 4),
//! `kill -9` of the rig (the nodes die with it, the previous results stay, the partial folder
//! holds whole bus-log lines and a readable recording, the next run removes the dead run's
//! shared memory).

use super::{no_node_process_left, BUS};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::MessageKind;
use ifoc_tests::{python, repo_root, rig_bin, temp_dir};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// How long anything here may take before the test gives up: far beyond what any step needs
/// (no timing is checked, only that it happens at all).
const EVENTUALLY: Duration = Duration::from_secs(180);

/// A scenario of `duration` simulated seconds with no expectation: without the checks of a
/// run's validity such a run would pass whatever happened to it.
fn scenario(dir: &Path, duration: f64) -> PathBuf {
    let p = dir.join("life.toml");
    std::fs::write(
        &p,
        format!(
            "name = \"life\"\nduration = {duration}\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n[drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n"
        ),
    )
    .unwrap();
    p
}

fn spawn_rig(scenario: &Path, out: &Path, scale: &str) -> Child {
    Command::new(rig_bin())
        .args([
            "run",
            scenario.to_str().unwrap(),
            "--bus",
            BUS,
            "--time-scale",
            scale,
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig run")
}

/// Polls `f` until it gives a value.
fn eventually<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let until = Instant::now() + EVENTUALLY;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < until, "never happened: {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `(state, ppid, comm)` of a process, `None` if there is none.
fn stat(pid: u32) -> Option<(char, u32, String)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let open = s.find('(')?;
    let close = s.rfind(')')?;
    let comm = s[open + 1..close].to_string();
    let mut f = s[close + 1..].split_whitespace();
    let state = f.next()?.chars().next()?;
    let ppid = f.next()?.parse().ok()?;
    Some((state, ppid, comm))
}

/// Whether a process is gone: no such pid, or dead and not yet reaped.
fn gone(pid: u32) -> bool {
    stat(pid).is_none_or(|(state, _, _)| matches!(state, 'Z' | 'X'))
}

/// The pid of the rig's child process `name`.
fn child_named(rig: u32, name: &str) -> Option<u32> {
    std::fs::read_dir("/proc")
        .ok()?
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .find(|pid| stat(*pid).is_some_and(|(_, ppid, comm)| ppid == rig && comm == name))
}

/// The hidden folder `rig run` writes its results into until the end.
fn partial(out: &Path, rig: u32) -> PathBuf {
    let name = out.file_name().unwrap().to_string_lossy();
    out.parent().unwrap().join(format!(".{name}.partial-{rig}"))
}

/// Waits until both nodes of the rig `rig` run and the controller has sent 200 commands
/// (the run is under way, past the start); returns the plant's and the controller's pids.
fn wait_running(out: &Path, rig: u32) -> (u32, u32) {
    let command = format!(" {:03X}#", codec().id(MessageKind::CurrentCommand));
    let log = partial(out, rig).join("bus.log");
    let pids = eventually("both nodes started", || {
        Some((child_named(rig, "plant")?, child_named(rig, "controller")?))
    });
    eventually("200 commands on the bus", || {
        let text = std::fs::read_to_string(&log).ok()?;
        (text.matches(&command).count() >= 200).then_some(())
    });
    pids
}

fn signal(pid: u32, sig: &str) {
    let st = Command::new("kill")
        .args(["-s", sig, &pid.to_string()])
        .status()
        .expect("kill");
    assert!(st.success(), "kill -s {sig} {pid}");
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("report.json"))
        .unwrap()
}

/// Shared-memory segments whose name starts with `prefix`.
fn segments(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// Every line of the bus log is whole and decodes; returns the frame count.
fn bus_log_is_whole(dir: &Path) -> usize {
    let path = dir.join("bus.log");
    let bytes = std::fs::read(&path).expect("bus.log");
    let log = ifoc_rig::realtime::candump::read_log_tolerant(&bytes[..])
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(log.cut, None, "{} ends in a cut line", path.display());
    assert!(log.frames.len() > 200, "{} frames", log.frames.len());
    let o = Command::new(rig_bin())
        .args(["can", "decode", path.to_str().unwrap()])
        .output()
        .expect("rig can decode");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("cut off"), "{err}");
    log.frames.len()
}

/// The MCAP file of `dir` read with the Python `mcap` library's reader that needs no footer,
/// as far as it goes: messages per topic, and whether each topic's `seq` runs 0, 1, 2, …
fn python_reads_mcap(dir: &Path) -> serde_json::Value {
    let script = r#"
import json, sys
from mcap.reader import NonSeekingReader
from mcap_ros2.decoder import DecoderFactory
counts, gaps, error = {}, 0, None
with open(sys.argv[1], "rb") as f:
    reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
    try:
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            n = counts.get(channel.topic, 0)
            gaps += msg.seq != n
            counts[channel.topic] = n + 1
    except Exception as e:
        error = type(e).__name__
print(json.dumps({"messages": counts, "seq_gaps": gaps, "stopped_by": error}))
"#;
    let o = Command::new(python())
        .args(["-c", script])
        .arg(dir.join("telemetry.mcap"))
        .output()
        .expect("python");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// `kill -9` of the plant mid-run, which no fault scheduled: the run is incomplete (exit 4),
/// fails, and says why; without that check the run would pass (it has no expectation).
#[test]
fn a_plant_killed_from_outside_fails_the_run_as_incomplete() {
    let dir = temp_dir("vcan-life-plant");
    let out = dir.join("out");
    let rig = spawn_rig(&scenario(&dir, 4.0), &out, "0.2");
    let (plant, _) = wait_running(&out, rig.id());
    signal(plant, "KILL");
    let o = rig.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "{err}");
    let r = report(&out);
    assert_eq!(r["passed"], false);
    assert_eq!(r["validity"]["complete"], false);
    let why = r["validity"]["incomplete"].to_string();
    assert!(
        why.contains("plant died") && why.contains("no kill_process fault"),
        "{why}"
    );
    assert!(err.contains("plant died"), "{err}");
    no_node_process_left();
}

/// The controller held by the host (SIGSTOP) for 300 ms of wall time, 30 ms of simulated time
/// at this time scale, then let go: on the bus no command came for longer than the plant's
/// 20 ms command timeout, so the plant enters its safe state; the feedback, though, never
/// stopped, and the steps the controller makes up each read what had arrived by their own
/// deadline, so the controller sees no feedback timeout (had the first made-up step taken all
/// the queued frames, the others would have seen none and 20 of them a timeout).
#[test]
fn a_controller_held_by_the_host_makes_up_its_steps_on_the_feedback_that_arrived_meanwhile() {
    let dir = temp_dir("vcan-life-stall");
    let out = dir.join("out");
    let rig = spawn_rig(&scenario(&dir, 2.0), &out, "0.1");
    let (_, controller) = wait_running(&out, rig.id());
    signal(controller, "STOP");
    std::thread::sleep(Duration::from_millis(300));
    signal(controller, "CONT");
    let o = rig.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    let r = report(&out);
    assert_eq!(r["validity"]["complete"], true, "{err}");
    let events = |node: &str| r["extra"][node]["events"].to_string();
    assert!(
        events("plant").contains("command timeout, safe state"),
        "plant: {}",
        events("plant")
    );
    assert!(
        !events("controller").contains("feedback timeout"),
        "controller: {}",
        events("controller")
    );
    let overruns = r["extra"]["controller"]["overruns"].as_u64().unwrap();
    assert!(overruns >= 25, "the controller made up {overruns} steps");
    no_node_process_left();
}

/// SIGINT and SIGTERM of `rig run`: stopped in order, exit 4, the report says by what; both
/// nodes gone, no shared memory of the run left, every bus-log line decodes, and the recording
/// is whole (the witness reads it with its footer and checks it against the trace).
#[test]
fn an_interrupted_rig_stops_in_order_and_leaves_nothing() {
    for sig in ["INT", "TERM"] {
        let dir = temp_dir(&format!("vcan-life-{sig}"));
        let out = dir.join("out");
        let rig = spawn_rig(&scenario(&dir, 4.0), &out, "0.2");
        let rig_pid = rig.id();
        let (plant, controller) = wait_running(&out, rig_pid);
        signal(rig_pid, sig);
        let o = rig.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(4), "SIG{sig}: {err}");
        let r = report(&out);
        assert_eq!(r["passed"], false);
        assert_eq!(r["extra"]["interrupted_by"], format!("SIG{sig}"));
        let why = r["validity"]["incomplete"].to_string();
        assert!(why.contains(&format!("interrupted by SIG{sig}")), "{why}");
        // Stopped in order: each node got the Stop and said so.
        for node in ["plant", "controller"] {
            assert_eq!(r["extra"][node]["stopped_by_rig"], true, "{node}: {r}");
        }
        for pid in [plant, controller] {
            assert!(gone(pid), "SIG{sig}: node {pid} still runs");
        }
        no_node_process_left();
        let t = &r["extra"]["telemetry"];
        let state = PathBuf::from(t["state_dir"].as_str().unwrap());
        assert!(!state.exists(), "{} left", state.display());
        let prefix = t["shm_prefix"].as_str().unwrap();
        assert!(prefix.starts_with("ifoc_"), "{prefix}");
        assert_eq!(segments(prefix), Vec::<String>::new(), "SIG{sig}");
        assert!(
            !partial(&out, rig_pid).exists(),
            "the folder was moved into place"
        );
        bus_log_is_whole(&out);
        let witness = Command::new(python())
            .arg(repo_root().join("scripts/crosscheck/mcap_witness.py"))
            .arg(&out)
            // The bus log on the MCAP's clock: a feedback frame stamped after the plant time it
            // carries, and by less than 1 s of run time. Under emulation the plant's first steps
            // run up to ~0.1 s of run time late (made up back to back); a bus log or a recording
            // on another clock would be off by decades.
            .args(["--max-lag", "1.0"])
            .output()
            .unwrap();
        let w = String::from_utf8_lossy(&witness.stdout);
        assert!(witness.status.success(), "SIG{sig}: {w}");
        let w: serde_json::Value = serde_json::from_str(w.trim()).unwrap();
        assert_eq!(w["messages"]["/plant"], t["plant_received"], "{w}");
        assert!(w["rows_checked"].as_u64().unwrap() > 0, "{w}");
        // A bus run's time base: the wall clock of its Start, at 1 / time scale.
        let tb = &r["extra"]["time_base"];
        assert!(
            tb["epoch_unix_ns"].as_u64().unwrap() > 1_600_000_000_000_000_000,
            "{tb}"
        );
        let k = tb["wall_per_sim_s"].as_f64().unwrap();
        let scale = r["extra"]["time_scale"].as_f64().unwrap();
        assert!((k * scale - 1.0).abs() < 1e-12, "{tb}");
        assert!(
            w["bus_log"]["feedback_checked"].as_u64().unwrap() > 0,
            "{w}"
        );
    }
}

/// `kill -9` of `rig run`: both nodes die with it; the previous results folder is intact; the
/// partial folder holds a bus log of whole lines and a recording readable up to the kill; the
/// dead run's shared memory stays until the next `rig run`, which removes it and says so.
#[test]
fn a_killed_rig_takes_its_nodes_along_and_the_next_run_cleans_up() {
    let dir = temp_dir("vcan-life-rig-kill9");
    let out = dir.join("out");
    // The previous results: a folder the rig wrote.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join(".ifoc-rig"), b"").unwrap();
    std::fs::write(out.join("report.json"), b"{\"previous\": true}").unwrap();
    let mut rig = spawn_rig(&scenario(&dir, 4.0), &out, "0.2");
    let rig_pid = rig.id();
    let (plant, controller) = wait_running(&out, rig_pid);
    signal(rig_pid, "KILL");
    rig.wait().unwrap();
    eventually("both nodes gone after the rig's death", || {
        (gone(plant) && gone(controller)).then_some(())
    });
    no_node_process_left();
    assert_eq!(
        std::fs::read_to_string(out.join("report.json")).unwrap(),
        "{\"previous\": true}",
        "the previous results are intact"
    );
    assert!(!out.join("bus.log").exists());
    let part = partial(&out, rig_pid);
    assert!(part.exists(), "{} missing", part.display());
    bus_log_is_whole(&part);
    let bytes = std::fs::read(part.join("telemetry.mcap")).unwrap();
    let rust = ifoc_rig::realtime::telemetry::read_mcap_tolerant(&bytes);
    assert!(rust.cut, "no footer after a kill -9: {rust:?}");
    assert!(rust.plant > 1000 && rust.controller > 100, "{rust:?}");
    let py = python_reads_mcap(&part);
    assert_eq!(py["messages"]["/plant"], rust.plant, "{py}");
    assert_eq!(py["messages"]["/controller"], rust.controller, "{py}");
    assert_eq!(py["seq_gaps"], 0, "{py}");
    // The dead run's state is still there: its folder and its segments.
    let root = ifoc_rig::realtime::telemetry::runs_root();
    let state = std::fs::read_dir(&root)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(&format!("run-{rig_pid}-"))
        })
        .expect("the dead run's state folder");
    let prefix = ifoc_rig::realtime::telemetry::TelemetryConfig::new(&state, "x")
        .prefix()
        .unwrap();
    assert!(!segments(&prefix).is_empty(), "segments of the dead run");
    // The next run removes them and says so.
    let next = dir.join("next");
    let rig = spawn_rig(&scenario(&dir, 0.5), &next, "0.2");
    let o = rig.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains(&format!("a dead run (rig pid {rig_pid})")),
        "{err}"
    );
    let r = report(&next);
    let removed = r["extra"]["telemetry"]["stale_runs_removed"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["rig_pid"] == rig_pid)
        .unwrap_or_else(|| panic!("{}", r["extra"]["telemetry"]))
        .clone();
    assert!(removed["shm_segments"].as_u64().unwrap() > 0, "{removed}");
    assert!(!state.exists());
    assert_eq!(segments(&prefix), Vec::<String>::new());
    no_node_process_left();
}
