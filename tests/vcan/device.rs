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

/// The example profile, as a slower device would keep it: commands and status every 50 ms (the
/// emulator's Python loop on the emulated machine stalls for tens of milliseconds, up to about a
/// second at worst), a 1 s timeout. Written beside a copy of the DBC.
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
        // The device's own command timeout, as the profile's: 1 s (commands every 50 ms).
        .args(["--bus", BUS, "--period", "0.05", "--command-timeout", "1.0"])
        .arg("--duration")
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

/// The emulator's summary, after it ends early on SIGTERM.
fn ended(device: (Child, BufReader<ChildStdout>)) -> Value {
    let st = Command::new("kill")
        .args(["-TERM", &device.0.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    finished(device)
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
    // Line-buffered (coreutils' stdbuf): a test that waits for a frame reads the log as it goes.
    Command::new("stdbuf")
        .args(["-oL", "candump", "-L", "-r", "4194304", BUS])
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

/// The example DBC, read by the rig's codec.
fn example_dbc() -> ifoc_protocol::dbc::DbcDatabase {
    ifoc_protocol::dbc::DbcDatabase::from_dbc(
        &std::fs::read_to_string(repo_root().join("profiles/example_inverter.dbc")).unwrap(),
    )
    .unwrap()
}

/// The frames of id `id` (candump's spelling) in a `candump -L` log: kernel receive time (s,
/// the realtime clock) and data.
fn frames_at(log: &Path, id: &str) -> Vec<(f64, [u8; 8])> {
    let pat = format!(" {id}#");
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let (head, hex) = l.split_once(&pat)?;
            let t: f64 = head
                .trim_start_matches('(')
                .split(')')
                .next()?
                .parse()
                .ok()?;
            let mut d = [0u8; 8];
            for (i, b) in d.iter_mut().enumerate().take(hex.len() / 2) {
                *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap();
            }
            Some((t, d))
        })
        .collect()
}

/// The INV_Cmd frames of a candump log, decoded by the rig's DBC codec: (time, enable, i_d,
/// i_q).
fn commands_at(log: &Path) -> Vec<(f64, f64, f64, f64)> {
    let db = example_dbc();
    let m = db.message("INV_Cmd").unwrap();
    frames_at(log, "0CF20A01")
        .into_iter()
        .map(|(t, d)| {
            let v = |n: &str| m.signal(n).unwrap().decode(&d);
            (t, v("INV_EnableCmd"), v("INV_IdRef"), v("INV_IqRef"))
        })
        .collect()
}

/// The INV_Cmd frames of a candump log: (enable, i_d, i_q).
fn commands(log: &Path) -> Vec<(f64, f64, f64)> {
    commands_at(log)
        .into_iter()
        .map(|(_, e, d, q)| (e, d, q))
        .collect()
}

/// The speeds (rad/s) of the INV_Status frames of page 0 in a candump log, with their times.
fn speeds_at(log: &Path) -> Vec<(f64, f64)> {
    let db = example_dbc();
    let m = db.message("INV_Status").unwrap();
    let speed = m.signal("INV_SpeedRpm").unwrap();
    frames_at(log, "0CF20B02")
        .into_iter()
        .filter(|(_, d)| m.is_present(speed, d))
        .map(|(t, d)| (t, speed.decode(&d) * std::f64::consts::PI / 30.0))
        .collect()
}

/// The watchdog's report among a hold's standard error.
fn watchdog_report(out: &Output) -> Value {
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err
        .lines()
        .find(|l| l.starts_with(r#"{"watchdog""#))
        .unwrap_or_else(|| panic!("no watchdog report: {err}"));
    serde_json::from_str::<Value>(line).unwrap()["watchdog"].clone()
}

fn now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// An armed hold started in the background, its JSON report read at the end.
fn spawn_hold(profile: &Path, seconds: &str) -> Child {
    Command::new(rig_bin())
        .args(["bench", "hold"])
        .arg(profile)
        .args([
            "--bus",
            BUS,
            "--slip",
            "0.34",
            "--i-d",
            "4",
            "--i-q",
            "0.1",
            "--json",
            "--arm",
            "--seconds",
            seconds,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until candump has logged an INV_Cmd frame with the device enabled after `since`.
fn wait_for_enabled_command(log: &Path, since: f64) {
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !commands_at(log)
        .iter()
        .any(|c| c.0 > since && c.1 == 1.0 && c.2 == 4.0)
    {
        assert!(
            std::time::Instant::now() < deadline,
            "the hold sent no enabled command within 30 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The first zero-current command (enable still on) after `t0` and the disable after it, as
/// candump logged them.
fn trip_frames_after(log: &Path, t0: f64) -> (f64, f64) {
    let cmds = commands_at(log);
    let k = cmds
        .iter()
        .position(|c| c.0 >= t0 && (c.1, c.2, c.3) == (1.0, 0.0, 0.0))
        .unwrap_or_else(|| panic!("no zero-current command after {t0}: {cmds:?}"));
    let off = cmds[k + 1..]
        .first()
        .unwrap_or_else(|| panic!("no disable after the zero-current command"));
    assert_eq!((off.1, off.2, off.3), (0.0, 0.0, 0.0), "then the disable");
    (cmds[k].0, off.0)
}

fn p99(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() as f64 * 0.99).ceil() as usize).clamp(1, v.len()) - 1]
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
    // Silent 3 s after the hold first enabled it (or at its end, 8 s after its start).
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
    // Not before the timeout: the zero current follows the device's last frame by at least
    // the profile's 1 s (less the hold's reading of it after candump's kernel stamp).
    let zero = commands_at(&log)[n - 2].0;
    let last = frames_at(&log, "0CF20B02")
        .into_iter()
        .map(|f| f.0)
        .filter(|t| *t < zero)
        .fold(f64::NAN, f64::max);
    assert!(
        zero - last >= 1.0 - 0.005,
        "tripped {} s after the last frame",
        zero - last
    );
    eprintln!(
        "timeout to zero current on the bus: {:.3} ms after the 1 s timeout",
        (zero - last - 1.0) * 1e3
    );
}

/// kill -9 of an armed hold: it cannot send anything, and its watchdog, a process of its own,
/// sees it gone with the device enabled and sends the zero-current command and the disable,
/// continuing its alive counter: the device accepts them and ends disabled.
#[test]
fn an_armed_hold_killed_with_sigkill_is_tripped_by_its_watchdog() {
    let dir = temp_dir("vcan-bench-hold-kill9");
    let profile = slow_profile(&dir);
    let log = dir.join("bus.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator(10.0, &[]);
    std::thread::sleep(Duration::from_millis(200));
    let started = now_s();
    let mut h = spawn_hold(&profile, "30");
    wait_for_enabled_command(&log, started);
    std::thread::sleep(Duration::from_millis(500));
    let t_kill = now_s();
    h.kill().unwrap();
    // Its standard error is the watchdog's too: this returns when the watchdog has ended.
    let out = h.wait_with_output().unwrap();
    let summary = finished(device);
    stop(dump);
    assert_eq!(out.status.code(), None, "killed by a signal");
    assert!(out.stdout.is_empty(), "the killed hold reported nothing");
    let w = watchdog_report(&out);
    assert_eq!(w["verdict"], "rig_gone", "{w}");
    assert_eq!(w["sent"], 2, "{w}");
    let (zero, off) = trip_frames_after(&log, t_kill);
    assert!(off >= zero);
    let cmds = commands_at(&log);
    let before: Vec<_> = cmds.iter().filter(|c| c.0 < t_kill).collect();
    assert_eq!(
        (before.last().unwrap().2, before.last().unwrap().3),
        (4.0, 0.1),
        "the held command until the kill"
    );
    assert_eq!(
        cmds.iter().filter(|c| c.0 >= t_kill).count(),
        2,
        "after the kill, the watchdog's two frames and nothing else: {cmds:?}"
    );
    // The device, in its own terms, accepted them: counters continued, checksums valid.
    assert_eq!(summary["refused"], 0, "{summary}");
    assert_eq!(summary["accepted"].as_u64().unwrap(), cmds.len() as u64);
    assert_eq!(summary["state"], 1, "Ready after the disable: {summary}");
    eprintln!(
        "kill -9 to zero current on the bus: {:.3} ms",
        (zero - t_kill) * 1e3
    );
}

/// Trip to zero current, over repeated trials on one device (IFOC_TRIP_TRIALS each, default
/// 3): Ctrl-C (SIGINT to the hold), a limit breach (a profile whose speed limit, set just above
/// the speed of the moment, the motor passes) and kill -9 of the hold (its watchdog). Each trial must end in the zero-current
/// command and the disable, from the right party; the times from the trip to the
/// zero-current frame on the bus (candump's kernel times) are printed, with their p99, and not
/// asserted.
#[test]
fn every_trip_ends_in_zero_current_then_disable_over_repeated_trials() {
    let trials: usize = std::env::var("IFOC_TRIP_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let dir = temp_dir("vcan-bench-trips");
    let profile = slow_profile(&dir);
    let text = std::fs::read_to_string(&profile).unwrap();
    let limited = dir.join("slow_inverter_limited.toml");
    assert!(text.contains("speed = 400.0"));
    let log = dir.join("bus.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator(600.0, &[]);
    std::thread::sleep(Duration::from_millis(200));
    let mut times: [(&str, Vec<f64>); 3] =
        [("ctrl_c", vec![]), ("limit", vec![]), ("kill_9", vec![])];
    for _ in 0..trials {
        // Ctrl-C.
        let started = now_s();
        let h = spawn_hold(&profile, "30");
        wait_for_enabled_command(&log, started);
        // The signal sent from here (a `kill` process takes tens of milliseconds to start on
        // the emulated machine, which would count as the hold's).
        let t0 = now_s();
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(h.id() as i32),
            nix::sys::signal::Signal::SIGINT,
        )
        .unwrap();
        let out = h.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(4), "interrupted");
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(r["cause"], "interrupted", "{r}");
        assert_eq!(watchdog_report(&out)["verdict"], "stand_down");
        let (zero, _) = trip_frames_after(&log, t0);
        eprintln!(
            "ctrl-c: signal at {t0:.6}, zero current on the bus at {zero:.6}; the hold's own figure {} µs",
            r["trip_to_zero_current_us"]
        );
        times[0].1.push(zero - t0);
        // A limit breach: a speed limit 0.5 rad/s above the speed now, which the motor passes
        // while the hold drives it.
        let now = speeds_at(&log).last().expect("the device's speed").1;
        let limit = now.abs() + 0.5;
        std::fs::write(
            &limited,
            text.replace("speed = 400.0", &format!("speed = {limit:.6}")),
        )
        .unwrap();
        let started = now_s();
        let out = spawn_hold(&limited, "30").wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(1), "a trip");
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(r["cause"], "limit", "{r}");
        assert_eq!(watchdog_report(&out)["verdict"], "stand_down");
        let enabled = commands_at(&log)
            .into_iter()
            .find(|c| c.0 > started && c.1 == 1.0 && c.2 == 4.0)
            .expect("the hold drove the device before the breach")
            .0;
        let breach = speeds_at(&log)
            .into_iter()
            .find(|(t, w)| *t > enabled && w.abs() > limit)
            .expect("a speed beyond the limit on the bus")
            .0;
        let (zero, _) = trip_frames_after(&log, breach);
        assert!(
            commands_at(&log)
                .iter()
                .any(|c| c.0 > started && c.0 < zero && c.2 == 4.0),
            "the limit tripped only after the hold drove the device (limit {limit} rad/s, the speed was {now} rad/s)"
        );
        times[1].1.push(zero - breach);
        // kill -9: the watchdog.
        let started = now_s();
        let mut h = spawn_hold(&profile, "30");
        wait_for_enabled_command(&log, started);
        let t0 = now_s();
        h.kill().unwrap();
        let out = h.wait_with_output().unwrap();
        assert_eq!(watchdog_report(&out)["verdict"], "rig_gone");
        let (zero, _) = trip_frames_after(&log, t0);
        times[2].1.push(zero - t0);
    }
    let summary = ended(device);
    stop(dump);
    assert_eq!(summary["state"], 1, "Ready at the end: {summary}");
    let mut figures = serde_json::Map::new();
    for (what, v) in times.iter_mut() {
        assert_eq!(v.len(), trials);
        assert!(v.iter().all(|t| *t >= 0.0), "{what}: {v:?}");
        let max = v.iter().cloned().fold(0.0, f64::max);
        figures.insert(
            what.to_string(),
            serde_json::json!({ "trials": v.len(), "p99_ms": p99(v) * 1e3, "max_ms": max * 1e3 }),
        );
    }
    eprintln!(
        "trip to zero current on the bus: {}",
        Value::Object(figures)
    );
}

/// The example profile at 20 ms (a command every 20 ms, status every 20 ms) with a 1 s receive
/// timeout: the rate of `scenarios/fig4_device.toml`'s controller, and room for the
/// emulator's pauses on the emulated machine.
fn profile_20ms(dir: &Path) -> PathBuf {
    let src = repo_root().join("profiles/example_inverter.toml");
    let text = std::fs::read_to_string(&src).unwrap();
    let p10 = text
        .replace("period = 0.001", "period = 0.02")
        .replace("timeout = 0.02", "timeout = 1.0");
    assert_eq!(p10.matches("period = 0.02\n").count(), 2, "{p10}");
    std::fs::copy(
        repo_root().join("profiles/example_inverter.dbc"),
        dir.join("example_inverter.dbc"),
    )
    .unwrap();
    let p = dir.join("inverter_20ms.toml");
    std::fs::write(&p, p10).unwrap();
    p
}

/// The emulator at a status period of `period` s, playing `scenario`'s motor and load.
fn emulator_playing(
    period: f64,
    seconds: f64,
    scenario: &Path,
    extra: &[&str],
) -> (Child, BufReader<ChildStdout>) {
    let mut args: Vec<String> = vec!["--scenario".into(), scenario.display().to_string()];
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut child = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/device_emulator.py"))
        .args(["--bus", BUS, "--command-timeout", "1.0"])
        .args(["--period", &period.to_string(), "--time-scale", TIME_SCALE])
        .args(["--duration", &seconds.to_string()])
        .arg("--dbc")
        .arg(repo_root().join("profiles/example_inverter.dbc"))
        .args(&args)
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

/// The rig's own bus in a run against the device (the device is on vcan0, its own).
const RIG_BUS: &str = "vcan1";

/// The time scale of the runs against the emulated device: `scenarios/fig4_device.toml`'s
/// 500 Hz controller then commands every 20 ms of wall time, which the emulator keeps up with.
const TIME_SCALE: &str = "0.1";

fn run_external(scenario: &Path, profile: &Path, out: &Path, arm: bool) -> (Output, Value) {
    let mut cmd = Command::new(rig_bin());
    cmd.arg("run")
        .arg(scenario)
        .args(["--time-scale", TIME_SCALE])
        .args(["--bus", RIG_BUS, "--external", "plant", "--device-bus", BUS])
        .arg("--profile")
        .arg(profile)
        .arg("--out")
        .arg(out);
    if arm {
        cmd.arg("--arm");
    }
    let o = cmd.output().unwrap();
    let report = std::fs::read_to_string(out.join("report.json"))
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(Value::Null);
    (o, report)
}

/// A short run of `seconds` at `scenarios/fig4_device.toml`'s rates and drive, the load held at
/// 0.5 N·m: for the safety paths.
fn short_scenario(dir: &Path, seconds: f64) -> PathBuf {
    let text = format!(
        "name = \"device_hold\"\nduration = {seconds}\nkappa = 4.0\nspeed_ref = 100.0\nload = 0.5\n\n\
         [rates]\nplant_hz = 10000.0\ncontrol_hz = 500.0\nfeedback_hz = 500.0\n\n\
         [safety]\ncommand_timeout = 0.1\nfeedback_timeout = 0.4\n\n\
         [drive]\nu2_0 = 4.0\nkp = 0.02\nki = 0.4\n\n[[expect]]\nkind = \"no_jump\"\n"
    );
    let p = dir.join("short.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Through its profile, the rig's controller against the emulated inverter (its own DBC, its
/// motor integrated by scipy): the Fig. 4 jump up at the upper fold within the tolerance
/// `rig sim` is held to; the fluxes and the electrical torque are not measured and say so; the
/// device ends with zero current, then disabled.
#[test]
fn a_run_against_an_external_plant_reproduces_the_fig4_jump() {
    let dir = temp_dir("vcan-external-plant-fig4");
    let profile = profile_20ms(&dir);
    let scenario = repo_root().join("scenarios/fig4_device.toml");
    let log = dir.join("device.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator_playing(0.02, 200.0, &scenario, &[]);
    let out = dir.join("run");
    let (o, report) = run_external(&scenario, &profile, &out, true);
    let summary = ended(device);
    stop(dump);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{stdout}\n{stderr}\n{report:#}");
    assert_eq!(report["passed"], true);
    let e = &report["expectations"][0];
    assert_eq!(e["kind"], "jump_up");
    assert_eq!(e["pass"], true, "{e:#}");
    let measured = e["measured"].as_f64().unwrap();
    let [lo, hi] = [
        e["accepted"][0].as_f64().unwrap(),
        e["accepted"][1].as_f64().unwrap(),
    ];
    assert!(measured >= lo && measured <= hi, "{e:#}");
    // The same scenario in-process lands within the same tolerance.
    let sim = report["extra"]["hil_vs_sim"]["jumps"][0]["sim_load_nm"]
        .as_f64()
        .unwrap();
    assert!(sim >= lo && sim <= hi, "sim {sim} outside [{lo}, {hi}]");
    eprintln!("jump up through the device at {measured:.4} N·m, in-process {sim:.4} N·m, accepted [{lo:.4}, {hi:.4}]");
    assert_eq!(
        report["validity"]["unmeasured"],
        serde_json::json!(["x1_wb", "x2_wb", "t_e_nm"])
    );
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let row: Vec<&str> = trace.lines().nth(10).unwrap().split(',').collect();
    assert_eq!((row[1], row[2], row[11]), ("", "", ""), "{row:?}");
    let device_side = &report["extra"]["plant"]["device"];
    assert_eq!(device_side["armed"], true);
    let sent = device_side["transmitted"].as_u64().unwrap();
    // The device accepted every frame the rig sent, in its own terms.
    assert_eq!(
        summary["accepted"].as_u64().unwrap(),
        sent,
        "{summary} {device_side:#}"
    );
    let cmds = commands(&log);
    assert_eq!(cmds.len() as u64, sent, "candump saw every command");
    let n = cmds.len();
    assert_eq!(cmds[n - 2], (1.0, 0.0, 0.0), "zero current, still enabled");
    assert_eq!(cmds[n - 1], (0.0, 0.0, 0.0), "then the disable");
    assert_eq!(device_side["trip"]["cause"], "end", "{device_side:#}");
    // The device's bus is in the run folder too, frame for frame.
    let logged = std::fs::read_to_string(out.join("bus-device.log")).unwrap();
    assert!(logged.lines().filter(|l| l.contains(" 0CF20A01#")).count() as u64 == sent);
}

/// Without --arm the rig only listens: it decodes and relays the device's traffic and builds
/// every frame it would send, candump sees none of them, and the run is not judged (exit 4,
/// incomplete, saying why).
#[test]
fn a_run_against_an_external_plant_without_arm_transmits_nothing() {
    let dir = temp_dir("vcan-external-plant-listen");
    let profile = profile_20ms(&dir);
    let scenario = short_scenario(&dir, 1.0);
    let log = dir.join("device.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator_playing(0.02, 60.0, &scenario, &[]);
    let out = dir.join("run");
    let (o, report) = run_external(&scenario, &profile, &out, false);
    let summary = ended(device);
    stop(dump);
    assert_eq!(
        o.status.code(),
        Some(4),
        "{}{report:#}",
        String::from_utf8_lossy(&o.stderr)
    );
    let why = report["validity"]["incomplete"].to_string();
    assert!(why.contains("listen-only"), "{why}");
    let device_side = &report["extra"]["plant"]["device"];
    assert_eq!(device_side["transmitted"], 0);
    assert!(
        device_side["counts"]["device_frames"].as_u64().unwrap() > 10,
        "{device_side:#}"
    );
    assert!(!device_side["first_frames"].as_array().unwrap().is_empty());
    assert!(
        device_side["counts"]["speed_relayed"].as_u64().unwrap() > 10,
        "{device_side:#}"
    );
    assert!(commands(&log).is_empty(), "candump saw a command");
    assert_eq!(summary["received"], 0, "{summary}");
}

/// The device falls silent mid-run: after its profile's timeout the rig sends the zero-current
/// command, then the disable, and the run is marked incomplete with the reason.
#[test]
fn a_run_against_an_external_plant_trips_when_the_device_falls_silent() {
    let dir = temp_dir("vcan-external-plant-silent");
    let profile = profile_20ms(&dir);
    // The emulator falls silent 1.5 s of wall time after the rig first enabled it (the run's
    // start): the rig, however long it takes to start on the emulated CPU, has heard it by
    // then, and its 20 s run (2 s at time scale 0.1) is still going. The rig trips 1 s later,
    // 0.25 s into the scenario: early, since on a loaded emulated machine the feedback of this
    // scenario's slow speed loop comes late enough (10-15 ms of run time) to make it
    // oscillate with growing swings after a few tenths of a second of run time.
    let scenario = short_scenario(&dir, 2.0);
    let log = dir.join("device.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator_playing(0.02, 60.0, &scenario, &["--silent-after", "1.5"]);
    let out = dir.join("run");
    let (o, report) = run_external(&scenario, &profile, &out, true);
    ended(device);
    stop(dump);
    assert_eq!(
        o.status.code(),
        Some(4),
        "{}{report:#}",
        String::from_utf8_lossy(&o.stderr)
    );
    let device_side = &report["extra"]["plant"]["device"];
    assert_eq!(
        device_side["trip"]["cause"], "device_silent",
        "{device_side:#}"
    );
    assert!(report["validity"]["incomplete"]
        .to_string()
        .contains("DeviceSilent"));
    let cmds = commands(&log);
    let n = cmds.len();
    assert_eq!(cmds[n - 2], (1.0, 0.0, 0.0), "zero current, still enabled");
    assert_eq!(cmds[n - 1], (0.0, 0.0, 0.0), "then the disable");
    let zero = commands_at(&log)[n - 2].0;
    let last = frames_at(&log, "0CF20B02")
        .into_iter()
        .map(|f| f.0)
        .filter(|t| *t < zero)
        .fold(f64::NAN, f64::max);
    assert!(
        zero - last >= 1.0 - 0.005,
        "tripped {} s after the last frame",
        zero - last
    );
}

/// No device on its bus: the rig says which device never answered and exits 3 (the
/// environment lacks it), having sent nothing.
#[test]
fn a_run_against_an_external_plant_that_never_answers_sends_nothing() {
    let dir = temp_dir("vcan-external-plant-absent");
    let profile = profile_20ms(&dir);
    let scenario = short_scenario(&dir, 1.0);
    let log = dir.join("device.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let (o, _) = run_external(&scenario, &profile, &dir.join("run"), true);
    stop(dump);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(
        err.contains("never answered") && err.contains("example_inverter"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&log).unwrap().lines().count(), 0);
}

/// The example drive controller's profile at 20 ms (its commands and the speed it is sent),
/// with a 1 s receive timeout, beside a copy of its DBC.
fn ecu_profile_20ms(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(repo_root().join("profiles/example_ecu.toml")).unwrap();
    let p10 = text
        .replace("period = 0.001", "period = 0.02")
        .replace("timeout = 0.02", "timeout = 1.0");
    assert_eq!(p10.matches("period = 0.02\n").count(), 2, "{p10}");
    std::fs::copy(
        repo_root().join("profiles/example_ecu.dbc"),
        dir.join("example_ecu.dbc"),
    )
    .unwrap();
    let p = dir.join("ecu_20ms.toml");
    std::fs::write(&p, p10).unwrap();
    p
}

/// `scripts/crosscheck/controller_emulator.py` (python-can, cantools; the IFOC law of the
/// scenario) on vcan0 at a 20 ms period, once it says it is on the bus.
fn ecu_emulator(seconds: f64, scenario: &Path, extra: &[&str]) -> (Child, BufReader<ChildStdout>) {
    let mut child = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/controller_emulator.py"))
        .args(["--bus", BUS, "--period", "0.02", "--time-scale", TIME_SCALE])
        .args([
            "--feedback-timeout",
            "1.0",
            "--duration",
            &seconds.to_string(),
        ])
        .arg("--dbc")
        .arg(repo_root().join("profiles/example_ecu.dbc"))
        .arg("--scenario")
        .arg(scenario)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python with python-can and cantools");
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(
        line.trim(),
        r#"{"ready": true}"#,
        "the controller emulator started"
    );
    (child, out)
}

fn run_external_controller(
    scenario: &Path,
    profile: &Path,
    out: &Path,
    arm: bool,
) -> (Output, Value) {
    let mut cmd = Command::new(rig_bin());
    cmd.arg("run")
        .arg(scenario)
        .args(["--time-scale", TIME_SCALE])
        .args([
            "--bus",
            RIG_BUS,
            "--external",
            "controller",
            "--device-bus",
            BUS,
        ])
        .arg("--profile")
        .arg(profile)
        .arg("--out")
        .arg(out);
    if arm {
        cmd.arg("--arm");
    }
    let o = cmd.output().unwrap();
    let report = std::fs::read_to_string(out.join("report.json"))
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(Value::Null);
    (o, report)
}

/// The ECU_Feedback frames (the speed the rig sent the controller) of a candump log.
fn ecu_feedback_frames(log: &Path) -> usize {
    frames_at(log, "18FF1081").len()
}

/// The rig's plant emulator for a drive controller it did not write, through that
/// controller's profile: the Fig. 4 jump up within the tolerance `rig sim` is held to; the
/// controller's integral is not measured and says so; the controller accepted every speed
/// frame the rig sent it.
#[test]
fn a_run_against_an_external_controller_reproduces_the_fig4_jump() {
    let dir = temp_dir("vcan-external-controller-fig4");
    let profile = ecu_profile_20ms(&dir);
    let scenario = repo_root().join("scenarios/fig4_device.toml");
    let log = dir.join("device.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = ecu_emulator(200.0, &scenario, &[]);
    let out = dir.join("run");
    let (o, report) = run_external_controller(&scenario, &profile, &out, true);
    let summary = ended(device);
    stop(dump);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{stdout}\n{stderr}\n{report:#}");
    let e = &report["expectations"][0];
    assert_eq!(
        (e["kind"].as_str(), e["pass"].as_bool()),
        (Some("jump_up"), Some(true)),
        "{e:#}"
    );
    let measured = e["measured"].as_f64().unwrap();
    let [lo, hi] = [
        e["accepted"][0].as_f64().unwrap(),
        e["accepted"][1].as_f64().unwrap(),
    ];
    let sim = report["extra"]["hil_vs_sim"]["jumps"][0]["sim_load_nm"]
        .as_f64()
        .unwrap();
    assert!(sim >= lo && sim <= hi, "sim {sim} outside [{lo}, {hi}]");
    eprintln!("jump up with the external controller at {measured:.4} N·m, in-process {sim:.4} N·m, accepted [{lo:.4}, {hi:.4}]");
    assert_eq!(
        report["validity"]["unmeasured"],
        serde_json::json!(["integral_rad"])
    );
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let row: Vec<&str> = trace.lines().nth(10).unwrap().split(',').collect();
    assert_eq!(row[6], "", "{row:?}");
    let device_side = &report["extra"]["controller"]["device"];
    let sent = device_side["transmitted"].as_u64().unwrap();
    assert!(sent > 100, "{device_side:#}");
    assert_eq!(
        summary["accepted"].as_u64().unwrap(),
        sent,
        "{summary} {device_side:#}"
    );
    assert_eq!(summary["refused"], 0);
    assert_eq!(
        ecu_feedback_frames(&log) as u64,
        sent,
        "candump saw every speed frame"
    );
    assert!(
        device_side["counts"]["commands_forwarded"]
            .as_u64()
            .unwrap()
            > 100
    );
    assert_eq!(device_side["trip"]["cause"], "end", "{device_side:#}");
}

/// Without --arm the rig sends the controller nothing: candump sees no speed frame, the
/// controller never starts, and the run is not judged (exit 4).
#[test]
fn a_run_against_an_external_controller_without_arm_transmits_nothing() {
    let dir = temp_dir("vcan-external-controller-listen");
    let profile = ecu_profile_20ms(&dir);
    let scenario = short_scenario(&dir, 1.0);
    let log = dir.join("device.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = ecu_emulator(60.0, &scenario, &[]);
    let (o, report) = run_external_controller(&scenario, &profile, &dir.join("run"), false);
    let summary = ended(device);
    stop(dump);
    assert_eq!(
        o.status.code(),
        Some(4),
        "{}{report:#}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(report["validity"]["incomplete"]
        .to_string()
        .contains("listen-only"));
    let device_side = &report["extra"]["controller"]["device"];
    assert_eq!(device_side["transmitted"], 0);
    assert!(
        device_side["counts"]["device_frames"].as_u64().unwrap() > 10,
        "{device_side:#}"
    );
    assert_eq!(ecu_feedback_frames(&log), 0, "candump saw a speed frame");
    assert_eq!(summary["received"], 0, "{summary}");
}

/// A controller that suddenly asks 45 A more: the rig refuses the command (the profile's
/// limits), sends its plant zero current at once, and the plant's own command timeout then
/// holds it in its safe state; the run is marked incomplete with the reason.
#[test]
fn a_run_against_an_external_controller_beyond_the_limits_trips_to_zero_current() {
    let dir = temp_dir("vcan-external-controller-limit");
    let profile = ecu_profile_20ms(&dir);
    let scenario = short_scenario(&dir, 1.5);
    let device = ecu_emulator(
        60.0,
        &scenario,
        &["--iq-step-at", "2.5", "--iq-step", "45.0"],
    );
    let (o, report) = run_external_controller(&scenario, &profile, &dir.join("run"), true);
    ended(device);
    assert_eq!(
        o.status.code(),
        Some(4),
        "{}{report:#}",
        String::from_utf8_lossy(&o.stderr)
    );
    let device_side = &report["extra"]["controller"]["device"];
    assert_eq!(device_side["trip"]["cause"], "limit", "{device_side:#}");
    assert!(report["validity"]["incomplete"]
        .to_string()
        .contains("Limit"));
    let plant_events = report["extra"]["plant"]["events"].to_string();
    assert!(
        plant_events.contains("plant: command timeout, safe state"),
        "{plant_events}"
    );
    assert!(
        device_side["trip_to_zero_current_us"].as_f64().is_some(),
        "{device_side:#}"
    );
}

/// kill -9 of the rig in the middle of an armed run against a real plant: its bridge is told
/// by the kernel (the parent-death signal) and ends the run as a stop, with the zero-current
/// command and the disable; the device accepts both and ends disabled.
#[test]
fn a_rig_killed_with_sigkill_during_an_external_plant_run_leaves_the_device_disabled() {
    let dir = temp_dir("vcan-external-plant-sigkill");
    let profile = profile_20ms(&dir);
    let scenario = short_scenario(&dir, 3.0);
    let log = dir.join("device.log");
    let dump = candump(&log);
    std::thread::sleep(Duration::from_millis(300));
    let device = emulator_playing(0.02, 120.0, &scenario, &[]);
    let since = now_s();
    let mut rig = Command::new(rig_bin())
        .arg("run")
        .arg(&scenario)
        .args(["--time-scale", TIME_SCALE])
        .args([
            "--bus",
            RIG_BUS,
            "--external",
            "plant",
            "--device-bus",
            BUS,
            "--arm",
        ])
        .arg("--profile")
        .arg(&profile)
        .arg("--out")
        .arg(dir.join("run"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_enabled_command(&log, since);
    std::thread::sleep(Duration::from_millis(500));
    let killed = now_s();
    rig.kill().unwrap();
    rig.wait().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let summary = ended(device);
    stop(dump);
    let (zero, off) = trip_frames_after(&log, killed);
    assert!(off >= zero);
    assert!(
        commands_at(&log).iter().all(|c| c.0 <= off),
        "nothing after the disable"
    );
    assert_eq!(summary["state"], 1, "Ready after the disable: {summary}");
    assert_eq!(summary["refused"], 0, "{summary}");
    eprintln!(
        "kill -9 of the rig to zero current on the bus: {:.1} ms",
        (zero - killed) * 1e3
    );
}
