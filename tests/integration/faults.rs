//! Faults as scenario data in the in-process simulation: what the nodes do when frames go
//! missing, arrive corrupted or repeated, the bus goes silent or a process dies.

use ifoc_rig::experiment::scenario::Scenario;
use ifoc_rig::experiment::sim::{simulate, SimOptions, SimOutcome};
use ifoc_rig::experiment::trace::TraceRow;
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
        !out.events.iter().any(|e| e.what.contains("safe")),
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
    assert!(
        !out.events.iter().any(|e| e.what.contains("safe")),
        "{:?}",
        out.events
    );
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

/// Fault reactions as expectations: the four kinds, each reported with its measured and
/// accepted values, passing where the drive reacts as required and failing where it does not.
#[test]
fn fault_reactions_are_checked_with_measured_and_accepted_values() {
    let s = scenario(
        "[[fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 1.0\nduration = 0.01\n\n\
         [[fault]]\nkind = \"corrupt_crc\"\ntarget = \"feedback\"\nat = 1.5\nduration = 0.005\n\n\
         [[fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 2.0\nduration = 0.1\n\n\
         [[expect]]\nkind = \"rides_through\"\nfault = 0\n\n\
         [[expect]]\nkind = \"detected\"\nfault = 1\nnode = \"controller\"\nclass = \"wrong_crc\"\nwithin_periods = 2\n\n\
         [[expect]]\nkind = \"recovers\"\nfault = 0\nmax = 0.5\nwithin = 0.3\n\n\
         [[expect]]\nkind = \"safe_state\"\nfault = 2\nnode = \"plant\"\nwithin = 0.025\n\n\
         [[expect]]\nkind = \"detected\"\nfault = 2\nnode = \"plant\"\nclass = \"timeout\"\nwithin_periods = 25\n\n\
         [[expect]]\nkind = \"rides_through\"\nfault = 2\n\n\
         [[expect]]\nkind = \"safe_state\"\nfault = 2\nnode = \"plant\"\nwithin = 0.015\n\n\
         [[expect]]\nkind = \"safe_state\"\nfault = 0\nnode = \"controller\"\nwithin = 0.5\n\n\
         [[expect]]\nkind = \"detected\"\nfault = 0\nnode = \"plant\"\nclass = \"wrong_crc\"\nwithin_periods = 5\n",
    );
    let mut eval = ifoc_rig::experiment::checks::Evaluator::new(&s);
    let out = simulate(&s, &SimOptions { decimation: 10 }, |r| eval.push(r));
    eval.sim_events(&out.events);
    let r = eval.finish(
        ifoc_rig::experiment::checks::RunMode::Sim,
        serde_json::json!({}),
    );
    let pass: Vec<bool> = r.expectations.iter().map(|e| e.pass).collect();
    assert_eq!(
        pass,
        [true, true, true, true, true, false, false, false, false],
        "{:#?}",
        r.expectations
    );
    // The measured values: the safe state 19 ms after the drop began (the last command came at
    // 1.999 s, the timeout is 20 ms), detected within the same control period for the CRC.
    let e = &r.expectations;
    assert!((e[3].measured.unwrap() - 0.019).abs() < 1e-6, "{:?}", e[3]);
    assert_eq!(e[3].accepted, Some([0.0, 0.025]));
    assert!(e[1].measured.unwrap() < 1.0, "{:?}", e[1]);
    assert!(
        e[2].measured.unwrap() < 0.5 && e[2].detail.contains("samples"),
        "{:?}",
        e[2]
    );
    assert!(e[5].detail.contains("command timeout"), "{:?}", e[5]);
    assert!(
        e[7].detail.contains("no safe state of the Controller"),
        "{:?}",
        e[7]
    );
    assert!(e[8].detail.contains("never counted WrongCrc"), "{:?}", e[8]);
    assert!(!r.passed);
}

#[test]
fn fault_reactions_are_refused_where_they_do_not_fit() {
    let base = "duration = 3.0\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n\
                [[fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 1.0\nduration = 0.1\n\n\
                [[fault]]\nkind = \"kill_process\"\ntarget = \"controller\"\nat = 2.0\n\n[[expect]]\n";
    for (expect, message) in [
        ("kind = \"safe_state\"\nfault = 2\nnode = \"plant\"\nwithin = 0.1\n", "fault = 2, but the scenario has 2 [[fault]] entries"),
        ("kind = \"safe_state\"\nfault = 0\nwithin = 0.1\n", "safe_state needs `node`"),
        ("kind = \"safe_state\"\nfault = 0\nnode = \"plant\"\n", "safe_state needs `within`"),
        ("kind = \"safe_state\"\nfault = 0\nnode = \"plant\"\nwithin = 0.1\nclass = \"timeout\"\n", "`class` does not belong to safe_state"),
        ("kind = \"detected\"\nfault = 0\nnode = \"plant\"\nclass = \"timeout\"\n", "detected needs `within_periods`"),
        ("kind = \"detected\"\nfault = 0\nnode = \"plant\"\nclass = \"late\"\nwithin_periods = 3\n", "unknown variant `late`"),
        ("kind = \"safe_state\"\nfault = 0.5\nnode = \"plant\"\nwithin = 0.1\n", "fault must be an integer"),
        ("kind = \"safe_state\"\nfault = -1\nnode = \"plant\"\nwithin = 0.1\n", "fault must be in"),
        ("kind = \"recovers\"\nfault = 1\nmax = 1.0\nwithin = 0.1\n", "recovers needs a fault that ends"),
        ("kind = \"recovers\"\nfault = 0\nmax = 1.0\nwithin = 5.0\n", "nothing of the run"),
        ("kind = \"rides_through\"\nfault = 0\nwithin = 0.1\n", "`within` does not belong to rides_through"),
        ("kind = \"no_jump\"\nfault = 0\n", "`fault` does not belong to no_jump (it belongs to the fault reactions"),
        ("kind = \"safe_state\"\nfault = 0\nnode = \"gateway\"\nwithin = 0.1\n", "unknown variant `gateway`"),
    ] {
        let text = format!("{base}{expect}");
        let e = Scenario::from_str_at(&text, Path::new("r.toml")).unwrap_err();
        assert!(e.message.contains(message), "{expect:?}: {e}");
        assert!(e.line >= 12, "located at the [[expect]]: {e}");
    }
}

/// A replayed frame arriving in the very step a receive timeout elapses must not clear it:
/// the receiver takes any counter after a timeout, so the nodes latch their safe state on the
/// timeout before they check the frame. Before, a 100 ms `repeat_counter` fault kept the
/// controller out of its safe stop for good and the plant for 59 ms.
#[test]
fn a_replay_at_the_timeout_does_not_hide_it() {
    for (target, what) in [
        ("command", "plant: command timeout"),
        ("feedback", "controller: feedback timeout"),
    ] {
        let s = scenario(&format!(
            "[[fault]]\nkind = \"repeat_counter\"\ntarget = \"{target}\"\nat = 1.0\nduration = 0.1\n"
        ));
        let (_, out) = run(&s);
        let t = event_time(&out, what).unwrap_or_else(|| panic!("{what}: {:?}", out.events));
        assert!(
            (1.0..=1.021).contains(&t),
            "{what} at {t} s: {:?}",
            out.events
        );
    }
}

/// The shipped fault campaign passes in full in simulation: every fault kind on every message
/// it can target, short and long, each with its reaction.
#[test]
fn the_fault_campaign_passes_in_full_in_simulation() {
    let dir = ifoc_tests::temp_dir("fault-campaign");
    let file = ifoc_tests::repo_root().join("campaigns/faults.toml");
    let o = ifoc_tests::rig(&[
        "campaign",
        file.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/campaign.json")).unwrap())
            .unwrap();
    let n_cases = std::fs::read_to_string(&file)
        .unwrap()
        .matches("[[case]]")
        .count();
    assert!(n_cases >= 20, "{n_cases}");
    assert_eq!(v["cases"].as_u64(), Some(n_cases as u64));
    assert_eq!(v["passed"], v["cases"]);
    let kinds = [
        "drop_frames",
        "delay_frames",
        "corrupt_crc",
        "repeat_counter",
        "bus_off",
        "kill_process",
    ];
    for r in v["results"].as_array().unwrap() {
        let reactions = r["expectations"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| {
                ["safe_state", "detected", "recovers", "rides_through"]
                    .contains(&e["kind"].as_str().unwrap())
            })
            .count();
        assert!(reactions >= 1, "{r}");
    }
    let text = std::fs::read_to_string(&file).unwrap();
    for k in kinds {
        assert!(
            text.contains(&format!("kind = \"{k}\"")),
            "{k} is not in the campaign"
        );
    }
}

/// The wire model decides who gets the bus: a flood at id 0 faster than 500 kbit/s carries
/// starves the drive (both nodes time out), the same flood at 0x7FF loses every arbitration
/// and the drive rides through; each frame's delay is its stuffed length's time or more.
#[test]
fn a_babbling_node_starves_every_higher_id_and_loses_to_every_lower_one() {
    let flood = |id: u32| {
        scenario(&format!(
            "[bus]\nbitrate = 500000\n\n[[fault]]\nkind = \"babbling\"\nid = {id}\nrate = 5000.0\nat = 2.0\nduration = 0.1\n"
        ))
    };
    let (_, low) = run(&flood(0));
    let plant = event_time(&low, "plant: command timeout, safe state (currents zero)");
    let ctrl = event_time(&low, "controller: feedback timeout, safe stop");
    assert!(
        plant.is_some_and(|t| t > 2.0 && t < 2.03),
        "{:?}",
        low.events
    );
    assert!(
        ctrl.is_some_and(|t| t > 2.0 && t < 2.03),
        "{:?}",
        low.events
    );
    let (_, high) = run(&flood(0x7FF));
    assert!(
        !high.events.iter().any(|e| e.what.contains("safe")),
        "{:?}",
        high.events
    );
    let (wl, wh) = (low.wire.unwrap(), high.wire.unwrap());
    // An 8-byte frame takes at least 44 + 64 bits to its EOF (no stuffing), 216 µs at
    // 500 kbit/s; with the flood above every id nobody (the flood's own frames included)
    // waits more than a few frames' time.
    assert!(
        wh.p50_us.unwrap() >= 216.0 && wh.max_us.unwrap() < 2000.0,
        "{wh:?}"
    );
    assert!(
        wl.max_us.unwrap() > 90_000.0,
        "starved for the flood: {wl:?}"
    );
    assert_eq!(low.bus.injected, high.bus.injected);
    assert!(wl.load > wh.load * 0.9 && wl.load < 1.0, "{wl:?} {wh:?}");
}

/// A speed-sensor offset the E2E protection cannot see: the controller regulates the speed it
/// is told, so the true speed settles `offset` below the reference while it lasts.
#[test]
fn a_speed_offset_moves_the_true_speed_and_no_check_sees_it() {
    let s = scenario(
        "[[fault]]\nkind = \"signal_offset\"\ntarget = \"SpeedFeedback.Speed\"\noffset = 5.0\nat = 2.0\nduration = 3.0\n",
    );
    let (rows, out) = run(&s);
    let at = |t: f64| rows.iter().find(|r| r.t >= t).unwrap();
    assert!((at(1.9).w - 100.0).abs() < 0.05, "{}", at(1.9).w);
    assert!(
        (at(4.9).w - 95.0).abs() < 0.2,
        "true speed {} while told +5",
        at(4.9).w
    );
    assert!((at(7.9).w - 100.0).abs() < 0.2, "back after: {}", at(7.9).w);
    assert_eq!(
        out.controller_rx[1..].iter().sum::<u64>(),
        0,
        "{:?}",
        out.controller_rx
    );
    assert!(out.events.is_empty(), "{:?}", out.events);
    assert_eq!(out.bus.altered, 3000);
}

/// Random loss is reproducible from its seed and changes with it.
#[test]
fn random_loss_is_the_same_for_the_same_seed() {
    let lossy = |seed: u64| {
        scenario(&format!(
            "[[fault]]\nkind = \"random_loss\"\ntarget = \"feedback\"\nprobability = 0.2\nseed = {seed}\nat = 1.0\nduration = 2.0\n"
        ))
    };
    let (_, a) = run(&lossy(5));
    let (_, b) = run(&lossy(5));
    let (_, c) = run(&lossy(6));
    assert_eq!(a.controller_rx, b.controller_rx);
    assert_ne!(a.controller_rx, c.controller_rx);
    let lost = a.bus.dropped as f64 / 2000.0;
    assert!((lost - 0.2).abs() < 0.03, "{lost}");
}

#[test]
fn an_unknown_case_name_is_refused_before_anything_runs() {
    let out = ifoc_tests::temp_dir("unknown-case");
    let o = ifoc_tests::rig(&[
        "campaign",
        ifoc_tests::repo_root()
            .join("campaigns/faults.toml")
            .to_str()
            .unwrap(),
        "--case",
        "no_such_case",
        "--out",
        out.join("c").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no_such_case"), "{err}");
    assert!(!out.join("c").exists(), "nothing written");
}
