//! Faults as scenario data in the in-process simulation: what the nodes do when frames go
//! missing, arrive corrupted or repeated, the bus goes silent or a process dies.

use ifoc_rig::scenario::Scenario;
use ifoc_rig::sim::{simulate, SimOptions, SimOutcome};
use ifoc_rig::trace::TraceRow;
use std::path::Path;

fn scenario(faults: &str) -> Scenario {
    let text = format!(
        "duration = 8.0\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n[drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n\n{faults}"
    );
    Scenario::from_str_at(&text, Path::new("faults.toml")).unwrap()
}

fn run(s: &Scenario) -> (Vec<TraceRow>, SimOutcome) {
    let mut rows = Vec::new();
    let out = simulate(s, &SimOptions { decimation: 1 }, |r| rows.push(*r));
    (rows, out)
}

fn event_time(out: &SimOutcome, what: &str) -> Option<f64> {
    out.events
        .iter()
        .find(|e| e.what.contains(what))
        .map(|e| e.t)
}

#[test]
fn dropped_commands_put_the_plant_in_its_safe_state_after_the_timeout() {
    let s = scenario(
        "[[fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 5.0\nduration = 0.05\n",
    );
    let (rows, out) = run(&s);
    let t = event_time(&out, "plant: command timeout").expect("safe state");
    // Last command at 4.999 s, timeout 20 ms: safe state in the step after 5.019 s.
    assert!(t > 5.019 && t <= 5.0202, "safe state at {t}");
    assert!(out.bus.dropped == 50, "{:?}", out.bus);
    // Latched: zero current from then on, even after commands return at 5.05 s.
    for r in rows.iter().filter(|r| r.t > t + 1e-3) {
        assert_eq!((r.u1, r.u2, r.u3), (0.0, 0.0, 0.0), "t = {}", r.t);
        assert!(
            r.t_e.abs() < 1e-12,
            "no electrical torque in the safe state"
        );
    }
    assert!(
        rows.last().unwrap().w < 90.0,
        "the motor slows down under load"
    );
    assert!(
        event_time(&out, "controller").is_none(),
        "the controller still had feedback"
    );
}

#[test]
fn a_killed_controller_leaves_the_plant_safe_within_its_timeout() {
    let s = scenario("[[fault]]\nkind = \"kill_process\"\ntarget = \"controller\"\nat = 3.0\n");
    let (_, out) = run(&s);
    let killed = event_time(&out, "controller process killed").unwrap();
    let safe = event_time(&out, "plant: command timeout").unwrap();
    assert!(
        safe - killed <= s.safety.command_timeout + 2e-4,
        "{killed} → {safe}"
    );
    assert!(safe > killed);
}

#[test]
fn short_crc_corruption_is_counted_and_tolerated() {
    let s = scenario(
        "[[fault]]\nkind = \"corrupt_crc\"\ntarget = \"feedback\"\nat = 2.0\nduration = 0.01\n",
    );
    let (_, out) = run(&s);
    assert_eq!(
        out.controller_rx[1], 10,
        "wrong CRC count: {:?}",
        out.controller_rx
    );
    assert!(
        out.events.is_empty(),
        "10 ms is within the 20 ms timeout: {:?}",
        out.events
    );
}

#[test]
fn repeated_counters_are_rejected() {
    let s = scenario(
        "[[fault]]\nkind = \"repeat_counter\"\ntarget = \"command\"\nat = 2.0\nduration = 0.005\n",
    );
    let (_, out) = run(&s);
    assert_eq!(
        out.plant_rx[2], 5,
        "repeated counter count: {:?}",
        out.plant_rx
    );
    // The first frame after the window skips the counters that were replaced.
    assert_eq!(out.plant_rx[3], 5, "missed: {:?}", out.plant_rx);
}

#[test]
fn bus_off_stops_both_nodes() {
    let s = scenario("[[fault]]\nkind = \"bus_off\"\nat = 4.0\nduration = 0.1\n");
    let (_, out) = run(&s);
    assert!(
        event_time(&out, "plant: command timeout").is_some(),
        "{:?}",
        out.events
    );
    assert!(
        event_time(&out, "controller: feedback timeout").is_some(),
        "{:?}",
        out.events
    );
}

#[test]
fn delayed_feedback_within_the_timeout_keeps_the_drive_running() {
    let s = scenario("[[fault]]\nkind = \"delay_frames\"\ntarget = \"feedback\"\nat = 2.0\nduration = 1.0\ndelay = 0.005\n");
    let (rows, out) = run(&s);
    assert!(out.events.is_empty(), "{:?}", out.events);
    assert_eq!(out.bus.delayed, 1000);
    let max_err = rows
        .iter()
        .filter(|r| r.t > 2.0 && r.t < 3.0)
        .map(|r| (r.w_ref - r.w).abs())
        .fold(0.0, f64::max);
    assert!(
        max_err < 1.0,
        "5 ms of extra latency barely disturbs the speed: {max_err}"
    );
}
