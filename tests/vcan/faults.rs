//! Bus faults over SocketCAN: `rig run` puts `rig gateway` between the plant (vcan0) and the
//! controller (vcan1) and the faults happen there as they do in simulation — the same safe
//! state at the same time, the same short fault ridden through — and the two sides' bus logs
//! show what the gateway dropped. A gateway killed mid-run leaves both nodes in their safe
//! states, the run marked incomplete, and nothing behind.

use super::{no_node_process_left, no_process_left, rig_run, BUS};
use ifoc_tests::{rig, rig_bin, temp_dir};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A steady drive with two command drops: 10 ms (under the 20 ms command timeout: ridden
/// through) at 1 s, and 100 ms at 2 s (the plant must reach its safe state 20 ms in).
fn drops(dir: &Path) -> PathBuf {
    let p = dir.join("drops.toml");
    std::fs::write(
        &p,
        "name = \"drops\"\nduration = 3.0\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n\
         [drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n\n\
         [[fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 1.0\nduration = 0.01\n\n\
         [[fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 2.0\nduration = 0.1\n\n\
         [[expect]]\nkind = \"rides_through\"\nfault = 0\n\n\
         [[expect]]\nkind = \"safe_state\"\nfault = 1\nnode = \"plant\"\nwithin = 0.025\n\n\
         [[expect]]\nkind = \"detected\"\nfault = 1\nnode = \"plant\"\nclass = \"timeout\"\nwithin_periods = 25\n",
    )
    .unwrap();
    p
}

/// The times of the events whose text contains `what`.
fn event_times(events: &Value, what: &str) -> Vec<f64> {
    events
        .as_array()
        .unwrap_or_else(|| panic!("no events: {events}"))
        .iter()
        .filter(|e| e["what"].as_str().unwrap_or("").contains(what))
        .map(|e| e["t"].as_f64().unwrap())
        .collect()
}

fn no_gateway_left() {
    no_process_left(&["-f", "rig gateway"], "gateway");
}

#[test]
fn bus_faults_over_vcan_go_through_the_gateway_and_match_the_simulation() {
    let dir = temp_dir("vcan-faults-drops");
    let scenario = drops(&dir);
    // The same scenario in-process.
    let sim_out = dir.join("sim");
    let o = rig(&[
        "sim",
        scenario.to_str().unwrap(),
        "--out",
        sim_out.to_str().unwrap(),
    ]);
    assert!(o.status.code().is_some(), "{o:?}");
    let sim: Value =
        serde_json::from_str(&std::fs::read_to_string(sim_out.join("report.json")).unwrap())
            .unwrap();
    let sim_safe = event_times(&sim["extra"]["sim"]["events"], "plant: command timeout");
    assert_eq!(sim_safe.len(), 1, "{}", sim["extra"]["sim"]["events"]);
    assert!((2.019..2.023).contains(&sim_safe[0]), "{sim_safe:?}");

    let out = dir.join("run");
    let (o, r) = rig_run(&scenario, &out, "0.1", &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let gw = &r["extra"]["gateway"];
    assert!(!gw.is_null(), "no gateway in the report: {stderr}");
    assert_eq!(gw["plant_side"], BUS);
    assert_eq!(gw["controller_side"]["interface"], "vcan1");
    let summary = &gw["summary"];
    assert_eq!(summary["started"], true, "{summary}");
    // The plant went to its safe state once, at the time the simulation says (to within two
    // control periods): the 10 ms drop was ridden through.
    let run_safe = event_times(&r["extra"]["plant"]["events"], "plant: command timeout");
    assert_eq!(run_safe.len(), 1, "{}", r["extra"]["plant"]["events"]);
    assert!(
        (run_safe[0] - sim_safe[0]).abs() <= 0.002 + 1e-9,
        "safe state over vcan at {} s, in simulation at {} s",
        run_safe[0],
        sim_safe[0]
    );
    // The two sides' monitors: every command the gateway dropped is on the controller's side
    // and not on the plant's.
    let n = |v: &Value| v["CurrentCommand"].as_u64().unwrap_or(0);
    let controller_side = n(&gw["controller_side"]["by_message"]);
    let plant_side = n(&r["extra"]["bus"]["by_message"]);
    let dropped = summary["faults"]["dropped"].as_u64().unwrap();
    assert_eq!(gw["controller_side"]["bus_log_dropped"], 0);
    assert_eq!(r["extra"]["bus_log_dropped"], 0);
    assert_eq!(
        controller_side - plant_side,
        dropped,
        "controller side {controller_side}, plant side {plant_side}: {summary}"
    );
    // 10 + 100 commands at 1 kHz, give or take one at each window's edges.
    assert!((108..=112).contains(&dropped), "{summary}");
    for f in [
        "bus.log",
        "bus-controller.log",
        "gateway.json",
        "plant.json",
        "controller.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // The run covered its duration, and every fault reaction has the simulation's verdict,
    // its measured reaction time within two control periods of the simulation's.
    assert_eq!(r["validity"]["complete"], true, "{}", r["validity"]);
    let (run_e, sim_e) = (
        r["expectations"].as_array().unwrap(),
        sim["expectations"].as_array().unwrap(),
    );
    assert_eq!(run_e.len(), 3);
    for (a, b) in run_e.iter().zip(sim_e) {
        assert_eq!(a["pass"], b["pass"], "vcan {a}\nsim {b}");
        assert_eq!(a["pass"], true, "{a}");
    }
    let safe = |e: &Value| e["measured"].as_f64().unwrap();
    assert!(
        (safe(&run_e[1]) - safe(&sim_e[1])).abs() <= 0.002 + 1e-9,
        "{}\n{}",
        run_e[1],
        sim_e[1]
    );
    assert!(
        (safe(&run_e[2]) - safe(&sim_e[2])).abs() <= 2.0 + 1e-6,
        "{}\n{}",
        run_e[2],
        sim_e[2]
    );
    assert_eq!(r["passed"], true);
    no_node_process_left();
    no_gateway_left();
}

/// A steady drive with three faults the gateway carries out: a 10 ms command drop at 0.5 s, a
/// +5 rad/s offset on the speed feedback from 0.8 s for 0.2 s, and the feedback delayed by 5 ms
/// from 1.3 s for 0.1 s.
fn three_faults(dir: &Path) -> PathBuf {
    let p = dir.join("three_faults.toml");
    std::fs::write(
        &p,
        "name = \"three_faults\"\nduration = 2.0\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n\
         [drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n\n\
         [[fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 0.5\nduration = 0.01\n\n\
         [[fault]]\nkind = \"signal_offset\"\ntarget = \"SpeedFeedback.Speed\"\noffset = 5.0\nat = 0.8\nduration = 0.2\n\n\
         [[fault]]\nkind = \"delay_frames\"\ntarget = \"feedback\"\nat = 1.3\nduration = 0.1\ndelay = 0.005\n",
    )
    .unwrap();
    p
}

/// candump (can-utils) on both sides of the gateway is the witness of what it did: a script of
/// python-can and cantools that shares no code with the rig pairs the two logs frame by frame
/// and finds the dropped commands, the altered feedback with its +5 rad/s, and the delayed
/// feedback with its delay, in the numbers the gateway reports.
#[test]
fn candump_on_both_sides_of_the_gateway_shows_what_it_dropped_altered_and_delayed() {
    let dir = temp_dir("vcan-gateway-sides");
    let scenario = three_faults(&dir);
    let (log_a, log_b) = (dir.join("vcan0.log"), dir.join("vcan1.log"));
    let candump = |iface: &str, log: &Path| {
        Command::new("candump")
            // Kernel receive times, a 4 MiB socket buffer (a witness starved of the one CPU
            // must not miss frames), and its own drops reported.
            .args(["-L", "-d", "-r", "4194304", iface])
            .stdout(std::fs::File::create(log).unwrap())
            .stderr(Stdio::piped())
            .spawn()
            .expect("candump (can-utils)")
    };
    let mut dumps = [candump(BUS, &log_a), candump("vcan1", &log_b)];
    std::thread::sleep(Duration::from_millis(300));
    let out = dir.join("run");
    let scale = 0.1;
    let (o, r) = rig_run(&scenario, &out, &scale.to_string(), &[]);
    for d in dumps.iter_mut() {
        let st = Command::new("kill")
            .args(["-INT", &d.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success(), "kill -INT candump");
    }
    for d in dumps {
        let o = d.wait_with_output().unwrap();
        assert!(
            o.status.code().is_some() || o.status.success(),
            "candump: {o:?}"
        );
    }
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        r["validity"]["complete"], true,
        "{}\n{stderr}",
        r["validity"]
    );
    let counters = &r["extra"]["gateway"]["summary"]["faults"];
    assert!(
        counters.is_object(),
        "no gateway counters: {}",
        r["extra"]["gateway"]
    );
    let w = Command::new(ifoc_tests::python())
        .arg(ifoc_tests::repo_root().join("scripts/crosscheck/gateway_sides.py"))
        .args([
            "--dbc",
            ifoc_tests::repo_root()
                .join("protocol/ifoc.dbc")
                .to_str()
                .unwrap(),
        ])
        .args([
            "--side-a",
            log_a.to_str().unwrap(),
            "--side-b",
            log_b.to_str().unwrap(),
        ])
        .args([
            "--message",
            "CurrentCommand:b",
            "--message",
            "SpeedFeedback:a:PlantTime",
        ])
        .output()
        .expect("the gateway witness");
    assert!(w.status.success(), "{}", String::from_utf8_lossy(&w.stderr));
    let seen: Value = serde_json::from_slice(&w.stdout).unwrap();
    let (cmd, fb) = (&seen["CurrentCommand"], &seen["SpeedFeedback"]);
    // What a failure prints: the counts, without the per-frame lists.
    let brief = |v: &Value| {
        let mut v = v.clone();
        if let Some(o) = v.as_object_mut() {
            o.remove("delays");
            o.remove("timeline");
        }
        v
    };
    let (cmd_b, fb_b) = (brief(cmd), brief(fb));
    let n = |v: &Value| v.as_u64().unwrap();
    assert_eq!(
        seen["witness_drops"]["a"], 0,
        "candump missed frames on {BUS}"
    );
    assert_eq!(
        seen["witness_drops"]["b"], 0,
        "candump missed frames on vcan1"
    );
    // Nothing arrived that was not sent, on either message.
    assert_eq!(n(&cmd["extra"]), 0, "{cmd_b}");
    assert_eq!(n(&fb["extra"]), 0, "{fb_b}");
    // Dropped: the commands of the 10 ms window (1 kHz), the gateway's count exactly, and none
    // of the feedback; the dropped commands were sent together, within three times the
    // window in wall time (a loaded VM stretches it), not spread over the run.
    assert_eq!(
        n(&cmd["dropped"]),
        n(&counters["dropped"]),
        "{cmd_b}\n{counters}"
    );
    assert!((9..=11).contains(&n(&cmd["dropped"])), "{cmd_b}");
    let span = &cmd["dropped_span"];
    let width = span[1].as_f64().unwrap() - span[0].as_f64().unwrap();
    assert!(
        width <= 3.0 * 0.01 / scale,
        "dropped over {width} s of wall time: {cmd_b}"
    );
    assert_eq!(n(&fb["dropped"]), 0, "{fb_b}");
    // The feedback carries the plant's time (`PlantTime`), so each of its frames is placed in
    // or out of a fault's window by the witness's own decoding, on the run's clock.
    let timeline: Vec<(f64, f64, String)> = fb["timeline"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e[0].as_f64().unwrap(),
                e[1].as_f64().unwrap(),
                e[2].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let within = |t: f64, at: f64, d: f64| t >= at - 1e-9 && t < at + d - 1e-9;
    // Altered: exactly the feedback of the 200 ms window, the gateway's count, each with
    // cantools' Speed 5 rad/s above what the plant sent (to the signal's resolution) and no
    // other signal changed; no command altered.
    let altered: Vec<_> = timeline.iter().filter(|e| e.2 == "altered").collect();
    assert!(
        altered.iter().all(|e| within(e.0, 0.8, 0.2)),
        "altered outside the window: {altered:?}"
    );
    let in_window = timeline.iter().filter(|e| within(e.0, 0.8, 0.2)).count();
    assert_eq!(
        altered.len(),
        in_window,
        "every frame of the window altered"
    );
    assert_eq!(n(&fb["altered"]), n(&counters["altered"]), "{counters}");
    assert_eq!(altered.len(), 200);
    let diffs = fb["differences"].as_object().unwrap();
    assert_eq!(diffs.keys().collect::<Vec<_>>(), vec!["Speed"], "{diffs:?}");
    for q in ["min", "median", "max"] {
        let d = diffs["Speed"][q].as_f64().unwrap();
        assert!(
            (d - 5.0).abs() <= 0.0011,
            "Speed changed by {d} ({q}): {diffs:?}"
        );
    }
    assert_eq!(n(&cmd["altered"]), 0, "{}", cmd["differences"]);
    // Delayed: the feedback of the 100 ms window, the gateway's count, by the delay at the
    // median. The delay is on the run's clock: a frame the plant sent late (a loaded VM) is due
    // at its `PlantTime` plus the delay, so its delay in wall time is shorter, and one the
    // gateway forwarded late is longer; the median is the delay.
    let delay_wall = 0.005 / scale;
    let late: Vec<f64> = timeline
        .iter()
        .filter(|e| within(e.0, 1.3, 0.1))
        .map(|e| e.1)
        .collect();
    assert_eq!(late.len() as u64, n(&counters["delayed"]), "{counters}");
    assert_eq!(late.len(), 100);
    let mut sorted = late.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(
        (median - delay_wall).abs() <= 0.1 * delay_wall,
        "delayed frames took {} to {} s (median {median} s), the delay is {delay_wall} s",
        sorted[0],
        sorted[sorted.len() - 1]
    );
    let mut others: Vec<f64> = timeline
        .iter()
        .filter(|e| !within(e.0, 1.3, 0.1))
        .map(|e| e.1)
        .collect();
    others.sort_by(f64::total_cmp);
    assert!(
        others[others.len() / 2] < 0.1 * delay_wall,
        "feedback outside the window took {} s at the median",
        others[others.len() / 2]
    );
    // And the frames outside the windows went through untouched.
    assert_eq!(
        n(&fb["forwarded"]) + n(&fb["altered"]),
        n(&fb["sent"]),
        "{fb_b}"
    );
    assert_eq!(
        n(&cmd["forwarded"]) + n(&cmd["dropped"]),
        n(&cmd["sent"]),
        "{cmd_b}"
    );
    assert!(n(&cmd["sent"]) >= 2000, "{cmd_b}");
    no_node_process_left();
    no_gateway_left();
}

#[test]
fn a_gateway_killed_mid_run_leaves_both_nodes_safe_and_nothing_behind() {
    let dir = temp_dir("vcan-faults-kill-gateway");
    let scenario = drops(&dir);
    let out = dir.join("run");
    let child = Command::new(rig_bin())
        .args([
            "run",
            scenario.to_str().unwrap(),
            "--bus",
            BUS,
            "--time-scale",
            "0.1",
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig run");
    // Wait for the run to be under way (the controller sends commands only after the rig's
    // Start, which reaches it through the gateway), then kill the gateway.
    let mut listen = ifoc_rig::realtime::socketcan::SocketCanBus::open("vcan1").expect("vcan1");
    let command_id = ifoc_protocol::bundled_codec().id(ifoc_protocol::MessageKind::CurrentCommand);
    let until = Instant::now() + Duration::from_secs(120);
    loop {
        use ifoc_rig::experiment::bus::{BusEvent, Transport};
        if let Some(BusEvent::Frame(f)) = listen.recv(Duration::from_millis(100)).unwrap() {
            if f.id == command_id {
                break;
            }
        }
        assert!(Instant::now() < until, "the run never started");
    }
    drop(listen);
    let pid = loop {
        let o = Command::new("pgrep")
            .args(["-f", "rig gateway"])
            .output()
            .unwrap();
        if let Some(p) = String::from_utf8_lossy(&o.stdout).split_whitespace().next() {
            break p.to_string();
        }
        assert!(Instant::now() < until, "no gateway started");
        std::thread::sleep(Duration::from_millis(50));
    };
    // 2 s of wall time: 0.2 s into the run, before the scenario's first fault.
    std::thread::sleep(Duration::from_secs(2));
    assert!(Command::new("kill")
        .args(["-9", &pid])
        .status()
        .unwrap()
        .success());
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "an unscheduled death: {stderr}");
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let why = r["validity"].to_string();
    assert!(why.contains("gateway died"), "{why}");
    // Each node reached its safe state within its timeout of the gateway's death, and only
    // once.
    let plant = event_times(&r["extra"]["plant"]["events"], "plant: command timeout");
    let ctl = event_times(&r["extra"]["controller"]["events"], "feedback timeout");
    assert_eq!(plant.len(), 1, "{}", r["extra"]["plant"]);
    assert_eq!(ctl.len(), 1, "{}", r["extra"]["controller"]);
    assert!(
        (plant[0] - ctl[0]).abs() < 0.05,
        "plant {plant:?}, controller {ctl:?}"
    );
    // The recording is intact up to the end: the plant ran its whole duration.
    let rows = ifoc_rig::experiment::trace::read_csv(
        &std::fs::read_to_string(out.join("trace.csv")).unwrap(),
    )
    .unwrap();
    assert!(
        rows.last().unwrap().t > 2.9,
        "trace ends at {}",
        rows.last().unwrap().t
    );
    no_node_process_left();
    no_gateway_left();
}

/// Nine cases of the shipped fault campaign over SocketCAN, one per mechanism (fresh processes
/// per case, the gateway in with its 500 kbit/s wire model and the bus faults: a lost, a
/// corrupted, a repeated, a late, a cut frame, a killed process, a babbling node winning
/// arbitration, a manipulated signal re-protected, error frames) against the same cases in
/// simulation (the whole campaign runs in-process in `tests/integration/faults.rs`): every
/// verdict agrees,
/// and every measured reaction agrees to within two control periods (the controller reacts on
/// its own clock, which on a loaded machine may run up to a period or two behind the plant's,
/// on which the gateway applies the faults; the 1e-9 only absorbs rounding).
#[test]
fn fault_campaign_cases_over_vcan_agree_with_the_simulation() {
    let dir = temp_dir("vcan-fault-campaign");
    let file = ifoc_tests::repo_root().join("campaigns/faults.toml");
    let picked = [
        "drop_command_100ms",
        "corrupt_crc_feedback_100ms",
        "repeat_counter_command_100ms",
        "delay_command_30ms",
        "wrong_length_feedback_100ms",
        "kill_controller",
        "babbling_id0_100ms",
        "speed_offset_300ms",
        "error_frames_100ms",
    ];
    let run = |mode: &str, out: &Path| {
        let mut args = vec![
            "campaign".to_string(),
            file.to_str().unwrap().into(),
            "--out".into(),
            out.to_str().unwrap().into(),
            "--quiet".into(),
            "--mode".into(),
            mode.into(),
            // Half the speed of the other bus tests: nine fresh starts of three processes
            // each, and a start-up on the emulated machine can hold a process for 350 ms of
            // wall time, which at 0.1 is more than a 20 ms receive timeout of simulated time.
            "--time-scale".into(),
            "0.05".into(),
        ];
        for c in picked {
            args.extend(["--case".into(), c.into()]);
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = rig(&args);
        let v: Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("campaign.json"))
                .unwrap_or_else(|e| panic!("{mode}: {e}: {}", String::from_utf8_lossy(&o.stderr))),
        )
        .unwrap();
        (o, v)
    };
    let (_, sim) = run("sim", &dir.join("sim"));
    let (o, bus) = run("vcan", &dir.join("vcan"));
    assert_eq!(
        bus["run"].as_u64(),
        Some(picked.len() as u64),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(sim["passed"].as_u64(), Some(picked.len() as u64), "{sim}");
    let period = 1e-3;
    for (a, b) in bus["results"]
        .as_array()
        .unwrap()
        .iter()
        .zip(sim["results"].as_array().unwrap())
    {
        let name = a["case"]["name"].as_str().unwrap();
        assert_eq!(name, b["case"]["name"].as_str().unwrap());
        let read = |root: &str| -> Value {
            let p = dir
                .join(root)
                .join("cases")
                .join(a["case"]["folder"].as_str().unwrap())
                .join("report.json");
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
        };
        let (rb, rs) = (read("vcan"), read("sim"));
        assert_eq!(rb["mode"], "bus");
        for (eb, es) in rb["expectations"]
            .as_array()
            .unwrap()
            .iter()
            .zip(rs["expectations"].as_array().unwrap())
        {
            assert_eq!(eb["pass"], es["pass"], "{name}: vcan {eb}\nsim {es}");
            let (mb, ms) = (eb["measured"].as_f64(), es["measured"].as_f64());
            match eb["kind"].as_str().unwrap() {
                "safe_state" => {
                    let (mb, ms) = (mb.unwrap(), ms.unwrap());
                    assert!(
                        (mb - ms).abs() <= 2.0 * period + 1e-9,
                        "{name}: safe state after {mb} s over vcan, {ms} s in simulation"
                    );
                }
                "detected" => {
                    let (mb, ms) = (mb.unwrap(), ms.unwrap());
                    assert!(
                        (mb - ms).abs() <= 2.0 + 1e-6,
                        "{name}: detected after {mb} periods over vcan, {ms} in simulation"
                    );
                }
                _ => {}
            }
        }
        assert_eq!(a["passed"], b["passed"], "{name}: {a}\n{b}");
        // Every case went through the gateway (the base has a bitrate), whose wire model
        // carried the frames.
        let gw = &rb["extra"]["gateway"];
        assert!(!gw.is_null(), "{name}: no gateway");
        assert!(
            gw.to_string().contains("\"wire\":{") && gw.to_string().contains("\"load\""),
            "{name}: no wire figures in {gw}"
        );
    }
    no_node_process_left();
    no_gateway_left();
}
