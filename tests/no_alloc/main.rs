//! Nothing allocates on the heap in the nodes' loop bodies: the pure plant and controller nodes
//! (receive, step, tick, encode, E2E), the node loops the processes run (generic over the
//! transport, here on the in-process bus with its wire and fault models), the wake-up latency
//! histogram and the telemetry publish. dhat's testing mode counts every
//! heap block this process allocates; each check runs a warm-up first, then asserts that the
//! steady state allocated no block at all.
//!
//! One test function: dhat's profiler is process-wide, so the checks run one after the other,
//! on the main thread, without libtest's harness (`harness = false`), whose own thread would
//! be counted too.

use ifoc_rig::experiment::bus::inproc::InProcessBus;
use ifoc_rig::experiment::node_loop::{ControllerLoop, Every, Flow, PlantLoop};
use ifoc_rig::experiment::nodes::{ControllerNode, PlantNode};
use ifoc_rig::experiment::scenario::{Fault, FaultKind, Scenario};
use ifoc_rig::realtime::telemetry::{
    PlantSample, Recorder, RecorderOptions, TelemetryConfig, TelemetryPublisher,
};
use std::path::Path;
use std::time::Duration;

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

/// Heap blocks allocated so far by the whole process.
fn blocks() -> u64 {
    dhat::HeapStats::get().total_blocks
}

fn scenario() -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml");
    Scenario::from_file(&p).unwrap()
}

fn main() {
    let name = "the_loop_bodies_allocate_nothing";
    println!("\nrunning 1 test");
    match std::panic::catch_unwind(the_loop_bodies_allocate_nothing) {
        Ok(()) => {
            println!("test {name} ... ok\n");
            println!("test result: ok. 1 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out");
        }
        Err(_) => {
            println!("test {name} ... FAILED\n");
            println!(
                "test result: FAILED. 0 passed; 1 failed; 0 ignored; 0 measured; 0 filtered out"
            );
            std::process::exit(101);
        }
    }
}

fn the_loop_bodies_allocate_nothing() {
    let _profiler = dhat::Profiler::builder().testing().build();

    // The counter itself sees allocations, so a zero below means something.
    let before = blocks();
    let v: Vec<u64> = std::hint::black_box(vec![1, 2, 3]);
    drop(v);
    assert_eq!(blocks() - before, 1, "dhat does not count allocations");

    // Plant and controller nodes exchanging frames, as the processes' loops do each period.
    let s = scenario();
    let resolved = ifoc_rig::experiment::nodes::resolve(&s);
    let mut plant = PlantNode::new(resolved.plant.config.clone(), 0.0);
    let mut ctl = ControllerNode::new(resolved.controller.config.clone(), 0.0);
    let h = 1.0 / s.rates.plant_hz;
    let per = resolved.plant.schedule.control_every;
    let mut k = 0u64;
    let mut period = |plant: &mut PlantNode, ctl: &mut ControllerNode| {
        let t = k as f64 * h;
        let (cmd, _) = ctl.tick(t);
        plant.on_frame(&cmd, t);
        for i in 0..per {
            plant.step((k + i) as f64 * h);
        }
        k += per;
        let fb = plant.feedback();
        ctl.on_frame(&fb, t);
    };
    for _ in 0..100 {
        period(&mut plant, &mut ctl);
    }
    let before = blocks();
    for _ in 0..5_000 {
        period(&mut plant, &mut ctl);
    }
    assert_eq!(
        blocks() - before,
        0,
        "5 000 control periods of the nodes allocated"
    );

    // The node loops as the processes run them (`PlantLoop::step`, `ControllerLoop::period`),
    // here on the in-process bus with the wire model at 500 kbit/s and a seeded random loss:
    // the same generic code the processes run on SocketCAN.
    let faults = [Fault {
        probability: Some(0.05),
        seed: Some(7),
        ..Fault::new(
            FaultKind::RandomLoss,
            Some("feedback"),
            0.0,
            Some(s.duration),
        )
    }];
    let run = resolved.plant.config.run;
    let bus = InProcessBus::new(&faults, run, Some(500_000));
    let mut plant = PlantLoop::new(&resolved.plant, bus.endpoint());
    let mut ctl = ControllerLoop::new(&resolved.controller, bus.endpoint());
    let mut log: Vec<(f64, &'static str)> = Vec::with_capacity(1024);
    let mut control = Every::new(resolved.plant.schedule.control_every);
    let mut step = |plant: &mut PlantLoop<_>, ctl: &mut ControllerLoop<_>, log: &mut Vec<_>| {
        bus.set_time(plant.t());
        if control.due() {
            assert_eq!(ctl.period(0, log).unwrap(), Flow::Go);
        }
        assert_eq!(plant.step(0, log, |_, _| {}).unwrap(), Flow::Go);
    };
    for _ in 0..1_000 {
        step(&mut plant, &mut ctl, &mut log);
    }
    let before = blocks();
    for _ in 0..50_000 {
        step(&mut plant, &mut ctl, &mut log);
    }
    assert_eq!(
        blocks() - before,
        0,
        "50 000 plant steps of the node loops allocated"
    );
    assert!(
        bus.counters().dropped > 0,
        "the random loss dropped frames in the counted window"
    );
    assert!(
        plant.node.rx_stats().ok > 1000,
        "commands reached the plant"
    );

    // The wake-up latency histogram the processes' loops record into every period (its bounds
    // are allocated when it is made, never after), across its whole range and the overflow.
    let mut hist = ifoc_rig::realtime::rt::LatencyHistogram::default();
    let before = blocks();
    for i in 0..50_000i64 {
        hist.record((i * 7_919) % 30_000_000 - 1_000);
        hist.record_many(i * 401, (i % 3) as u64);
    }
    assert_eq!(
        blocks() - before,
        0,
        "100 000 latency histogram records allocated"
    );
    assert!(hist.count() > 50_000 && hist.quantile_us(0.99).is_some());

    // The telemetry publish. The recorder drains in its own thread, but only between the
    // counted windows, so what is counted is the publishing thread's alone. Each window stays
    // below the recorder's queue, so every sample is delivered.
    let dir = std::env::temp_dir().join(format!("ifoc-no-alloc-{}", std::process::id()));
    let cfg = TelemetryConfig::new(&dir, "no-alloc");
    let (drain_tx, drain_rx) = std::sync::mpsc::channel::<bool>();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let rec = {
        let cfg = cfg.clone();
        std::thread::spawn(move || {
            let mut r = Recorder::open(&cfg, &RecorderOptions::default()).unwrap();
            done_tx.send(()).unwrap();
            while let Ok(true) = drain_rx.recv() {
                while r.poll().unwrap() > 0 {}
                done_tx.send(()).unwrap();
            }
            r.finish().unwrap().counts
        })
    };
    done_rx.recv().unwrap();
    let mut publisher = TelemetryPublisher::<PlantSample>::open(&cfg).unwrap();
    assert!(publisher.wait_for_subscribers(1, Duration::from_secs(10)));
    let window = (cfg.buffer_size / 2) as u64;
    let mut sample = PlantSample::default();
    let mut seq = 0u64;
    let mut counted = 0u64;
    for round in 0..6 {
        let before = blocks();
        for _ in 0..window {
            sample.seq = seq;
            sample.t = seq as f64 * 1e-4;
            publisher.publish(&sample).unwrap();
            seq += 1;
        }
        if round > 0 {
            counted += blocks() - before;
        }
        drain_tx.send(true).unwrap();
        done_rx.recv().unwrap();
    }
    drain_tx.send(false).unwrap();
    let counts = rec.join().unwrap();
    let _ = ifoc_rig::realtime::telemetry::cleanup(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(counts.plant_lost, 0);
    assert_eq!(
        counts.plant_received, seq,
        "every sample reached the recorder"
    );
    assert_eq!(
        counted,
        0,
        "{} telemetry publishes allocated {counted} heap blocks",
        5 * window
    );
}
