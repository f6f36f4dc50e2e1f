//! The SocketCAN suite: real sockets on vcan0, can-utils and cantools as witnesses.
//!
//! Every test opens vcan0 and fails if it cannot: there is no skip. `scripts/test.sh` runs this
//! binary natively where the kernel has vcan, otherwise inside the VM of `scripts/vm/run.sh`,
//! one test at a time (they share the bus).

use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{
    CurrentCommand, E2eStatus, FaultCode, Frame, Message, MessageKind, Node, NodeState, NodeStatus,
    RigCommand, RigControl, SpeedFeedback,
};
use ifoc_rig::experiment::bus::{BusEvent, Transport};
use ifoc_rig::realtime::socketcan::SocketCanBus;
use ifoc_tests::{python, repo_root, rig_bin, temp_dir};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod device;
mod faults;
mod isolation;
mod lifecycle;

const BUS: &str = "vcan0";

fn open() -> SocketCanBus {
    SocketCanBus::open(BUS).unwrap_or_else(|e| panic!("the SocketCAN suite needs {BUS}: {e}"))
}

/// Receives the next data frame within 2 s, skipping nothing else.
fn next_frame(port: &mut SocketCanBus) -> Frame {
    match port.recv(Duration::from_secs(2)).expect("recv") {
        Some(BusEvent::Frame(f)) => f,
        other => panic!("expected a frame, got {other:?}"),
    }
}

fn messages() -> Vec<Message> {
    vec![
        Message::CurrentCommand(CurrentCommand {
            slip: 16.04,
            i_d: 4.0,
            i_q: 1.173,
        }),
        Message::CurrentCommand(CurrentCommand {
            slip: -250.5,
            i_d: 0.0,
            i_q: -31.9,
        }),
        Message::SpeedFeedback(SpeedFeedback {
            speed: 99.987,
            plant_time: 30.4002,
            cmd_echo: 9,
        }),
        Message::SpeedFeedback(SpeedFeedback {
            speed: -1234.567,
            plant_time: 0.0,
            cmd_echo: 15,
        }),
        Message::Status {
            node: Node::Plant,
            status: NodeStatus {
                state: NodeState::SafeStop,
                fault: FaultCode::CommandTimeout,
                crc_errors: 3,
                lost_frames: 7,
                timeouts: 1,
                overruns: 250,
            },
        },
        Message::Status {
            node: Node::Controller,
            status: NodeStatus {
                state: NodeState::Running,
                fault: FaultCode::None,
                crc_errors: 0,
                lost_frames: 0,
                timeouts: 0,
                overruns: 0,
            },
        },
        Message::RigControl(RigControl {
            command: RigCommand::Start,
            run_id: 4242,
            time_scale: 0.125,
        }),
    ]
}

fn close(a: &Message, b: &Message) -> bool {
    let near = |x: f64, y: f64, step: f64| (x - y).abs() <= 0.5 * step + 1e-12;
    match (a, b) {
        (Message::CurrentCommand(x), Message::CurrentCommand(y)) => {
            near(x.slip, y.slip, 0.01) && near(x.i_d, y.i_d, 0.001) && near(x.i_q, y.i_q, 0.001)
        }
        (Message::SpeedFeedback(x), Message::SpeedFeedback(y)) => {
            near(x.speed, y.speed, 0.001)
                && near(x.plant_time, y.plant_time, 1e-4)
                && x.cmd_echo == y.cmd_echo
        }
        (Message::RigControl(x), Message::RigControl(y)) => {
            x.command == y.command
                && x.run_id == y.run_id
                && near(x.time_scale, y.time_scale, 0.001)
        }
        _ => a == b,
    }
}

#[test]
fn every_message_round_trips_over_vcan() {
    let (mut tx, mut rx) = (open(), open());
    let c = codec();
    for m in messages() {
        let mut sender = c.sender(m.kind());
        let mut receiver = c.receiver(m.kind(), 1.0);
        let mut f = c.encode(&m).frame;
        sender.stamp(&mut f).unwrap();
        tx.send(&f).unwrap();
        let got = next_frame(&mut rx);
        assert_eq!(got, f, "the frame arrives bit for bit");
        assert_eq!(receiver.check(&got, 0.0), E2eStatus::Ok);
        let back = c.decode(&got).unwrap();
        assert!(close(&m, &back), "{m:?} came back as {back:?}");
    }
}

#[test]
fn injected_bad_frames_are_classified() {
    let (mut tx, mut rx) = (open(), open());
    let c = codec();
    let kind = MessageKind::CurrentCommand;
    let mut sender = c.sender(kind);
    let mut receiver = c.receiver(kind, 10.0);
    let cmd = c
        .encode(&Message::CurrentCommand(CurrentCommand {
            slip: 1.0,
            i_d: 4.0,
            i_q: 0.5,
        }))
        .frame;
    let stamped = |s: &mut ifoc_protocol::E2eSender| {
        let mut f = cmd;
        s.stamp(&mut f).unwrap();
        f
    };
    let good0 = stamped(&mut sender);
    let good1 = stamped(&mut sender);
    let mut bad_crc = stamped(&mut sender); // counter 2
    bad_crc.data[7] ^= 0x01;
    let _skipped = stamped(&mut sender); // counter 3, never sent
    let good4 = stamped(&mut sender); // counter 4: after 2 was rejected and 3 lost
    let short = Frame::from_payload(c.id(kind), &good4.data[..7]).unwrap();
    let unknown = Frame::new(0x555, [0; 8]);
    let plan: Vec<(Frame, E2eStatus)> = vec![
        (good0, E2eStatus::Ok),
        (good1, E2eStatus::Ok),
        (good1, E2eStatus::RepeatedCounter),
        (bad_crc, E2eStatus::WrongCrc),
        (good4, E2eStatus::Lost { missed: 2 }),
        (short, E2eStatus::WrongLength),
        (unknown, E2eStatus::UnknownId),
    ];
    for (f, _) in &plan {
        tx.send(f).unwrap();
    }
    for (i, (sent, want)) in plan.iter().enumerate() {
        let got = next_frame(&mut rx);
        assert_eq!(&got, sent, "frame {i}");
        assert_eq!(receiver.check(&got, i as f64 * 1e-3), *want, "frame {i}");
    }
    let s = receiver.stats();
    assert_eq!(
        (
            s.ok,
            s.repeated_counter,
            s.wrong_crc,
            s.lost,
            s.missed,
            s.wrong_length,
            s.unknown_id
        ),
        (2, 1, 1, 1, 2, 1, 1)
    );
}

#[test]
fn receive_timeout_is_detected_once() {
    let (mut tx, mut rx) = (open(), open());
    let c = codec();
    let kind = MessageKind::SpeedFeedback;
    let mut sender = c.sender(kind);
    let timeout = 0.05;
    let mut receiver = c.receiver(kind, timeout);
    let start = Instant::now();
    let now = || start.elapsed().as_secs_f64();
    receiver.reset(now());
    for _ in 0..5 {
        let mut f = c
            .encode(&Message::SpeedFeedback(SpeedFeedback {
                speed: 100.0,
                plant_time: 0.0,
                cmd_echo: 0,
            }))
            .frame;
        sender.stamp(&mut f).unwrap();
        tx.send(&f).unwrap();
        let got = next_frame(&mut rx);
        assert!(receiver.check(&got, now()).is_accepted());
        assert!(!receiver.check_timeout(now()));
    }
    // Silence on the bus: nothing arrives, and the receiver times out.
    assert!(rx
        .recv(Duration::from_secs_f64(3.0 * timeout))
        .unwrap()
        .is_none());
    assert!(receiver.check_timeout(now()));
    assert!(receiver.check_timeout(now()));
    assert_eq!(receiver.stats().timeouts, 1);
}

/// A node's socket under arrival pacing delivers only what the kernel had received by the
/// cut-off, in order, holding back the rest without losing it; without a cut-off it delivers
/// everything again. (The steps a late node loop makes up each read what had arrived by their
/// own deadline.)
#[test]
fn a_paced_socket_delivers_only_what_arrived_by_the_cutoff() {
    use ifoc_rig::realtime::rt::now_ns;
    let (mut tx, mut rx) = (open(), open());
    rx.enable_arrival_times().unwrap();
    let frame = |n: u8| {
        let mut f = codec()
            .encode(&Message::SpeedFeedback(SpeedFeedback {
                speed: f64::from(n),
                plant_time: 0.0,
                cmd_echo: n,
            }))
            .frame;
        codec()
            .sender(MessageKind::SpeedFeedback)
            .stamp(&mut f)
            .unwrap();
        f
    };
    let speed = |ev: Option<BusEvent>| match ev {
        Some(BusEvent::Frame(f)) => match codec().decode(&f) {
            Ok(Message::SpeedFeedback(m)) => m.cmd_echo,
            other => panic!("expected speed feedback, got {other:?}"),
        },
        other => panic!("expected a frame, got {other:?}"),
    };
    for n in 0..3 {
        tx.send(&frame(n)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(20));
    let cutoff = now_ns();
    std::thread::sleep(Duration::from_millis(20));
    for n in 3..6 {
        tx.send(&frame(n)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(20));
    rx.deliver_arrived_by(Some(cutoff));
    let early: Vec<u8> = (0..3)
        .map(|_| speed(rx.recv(Duration::ZERO).unwrap()))
        .collect();
    assert_eq!(early, [0, 1, 2]);
    // What came after the cut-off stays queued, also when asked again or asked to wait.
    assert!(rx.recv(Duration::ZERO).unwrap().is_none());
    assert!(rx.recv(Duration::from_millis(50)).unwrap().is_none());
    rx.deliver_arrived_by(Some(now_ns()));
    assert_eq!(speed(rx.recv(Duration::ZERO).unwrap()), 3);
    rx.deliver_arrived_by(None);
    let late: Vec<u8> = (0..2)
        .map(|_| speed(rx.recv(Duration::ZERO).unwrap()))
        .collect();
    assert_eq!(late, [4, 5]);
    assert!(rx.recv(Duration::from_millis(20)).unwrap().is_none());
}

/// Runs `cmd` in the background and keeps sending `frame` every 20 ms until it exits (so no
/// sleep has to guess when a listener is ready); returns its output.
fn send_until_exit(mut child: std::process::Child, frames: &[Frame]) -> std::process::Output {
    let mut tx = open();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut i = 0;
    while child.try_wait().expect("try_wait").is_none() {
        assert!(Instant::now() < deadline, "the listener never finished");
        tx.send(&frames[i % frames.len()]).unwrap();
        i += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("output")
}

fn protected(m: &Message, counter_from: u8, n: usize) -> Vec<Frame> {
    let c = codec();
    let mut s = c.sender(m.kind());
    let base = c.encode(m).frame;
    let mut out = Vec::new();
    for k in 0..(counter_from as usize + n) {
        let mut f = base;
        s.stamp(&mut f).unwrap();
        if k >= counter_from as usize {
            out.push(f);
        }
    }
    out
}

#[test]
fn candump_records_what_the_rig_sends_and_the_rig_reads_it_back() {
    let dir = temp_dir("vcan-candump");
    let m = Message::CurrentCommand(CurrentCommand {
        slip: 16.04,
        i_d: 4.0,
        i_q: 1.173,
    });
    let frames = protected(&m, 0, 16);
    let candump = Command::new("candump")
        .args(["-L", "-n", "8", BUS])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("candump (can-utils)");
    let out = send_until_exit(candump, &frames);
    assert!(
        out.status.success(),
        "candump: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = dir.join("rig.log");
    std::fs::write(&log, &out.stdout).unwrap();
    let lines = String::from_utf8_lossy(&out.stdout).lines().count();
    assert_eq!(lines, 8, "candump logged 8 frames");

    // The rig's decoder reads candump's log with the values sent.
    let dec = Command::new(rig_bin())
        .args(["can", "decode", log.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&dec.stdout);
    let objs: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(objs.len(), 8);
    for o in &objs {
        assert_eq!(o["message"], "CurrentCommand");
        assert_eq!(o["values"]["Slip"], 16.04);
        assert_eq!(o["values"]["Id"], 4.0);
        assert_eq!(o["values"]["Iq"], 1.173);
    }
    // The frames candump saw in a row passed the E2E check (the first may start anywhere).
    assert!(objs.iter().all(|o| o["e2e"] == "Ok"), "{text}");

    // cantools decodes the same log, from the DBC alone, to the same physical values.
    let ct = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/cantools_witness.py"))
        .arg("decode")
        .arg(&log)
        .output()
        .unwrap();
    assert!(
        ct.status.success(),
        "cantools: {}",
        String::from_utf8_lossy(&ct.stderr)
    );
    let cts: Vec<serde_json::Value> = String::from_utf8_lossy(&ct.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(cts.len(), 8);
    for (a, b) in objs.iter().zip(&cts) {
        for k in ["Slip", "Id", "Iq"] {
            let (x, y) = (
                a["values"][k].as_f64().unwrap(),
                b["values"][k].as_f64().unwrap(),
            );
            assert!((x - y).abs() < 1e-9, "{k}: rig {x} vs cantools {y}");
        }
        assert_eq!(
            a["counter"].as_f64().unwrap(),
            b["values"]["CmdCounter"].as_f64().unwrap()
        );
    }
}

/// Starts `rig can listen --count 1` and sends `spec` with `cansend` every 50 ms until it exits
/// (no sleep has to guess when the listener is ready); returns the listener's output.
fn cansend_until_the_rig_hears_it(spec: &str) -> std::process::Output {
    let mut listener = Command::new(rig_bin())
        .args([
            "can",
            "listen",
            "--bus",
            BUS,
            "--count",
            "1",
            "--json",
            "--timeout",
            "30",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while listener.try_wait().unwrap().is_none() {
        assert!(
            Instant::now() < deadline,
            "rig can listen never got the frame"
        );
        let st = Command::new("cansend")
            .args([BUS, spec])
            .status()
            .expect("cansend (can-utils)");
        assert!(st.success());
        std::thread::sleep(Duration::from_millis(50));
    }
    listener.wait_with_output().unwrap()
}

#[test]
fn a_frame_sent_with_cansend_is_decoded_by_the_rig() {
    let m = Message::SpeedFeedback(SpeedFeedback {
        speed: 98.765,
        plant_time: 12.5,
        cmd_echo: 11,
    });
    let f = protected(&m, 0, 1)[0];
    let hex: String = f.payload().iter().map(|b| format!("{b:02X}")).collect();
    let spec = format!("{:03X}#{hex}", f.id);
    let out = cansend_until_the_rig_hears_it(&spec);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let o: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().next().unwrap()).unwrap();
    assert_eq!(o["message"], "SpeedFeedback");
    assert_eq!(o["e2e"], "Ok");
    assert_eq!(o["values"]["Speed"], 98.765);
    assert_eq!(o["values"]["PlantTime"], 12.5);
    assert_eq!(o["values"]["CmdEcho"], 11);
}

#[test]
fn the_rig_decodes_frames_that_cantools_encodes() {
    let ct = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/cantools_witness.py"))
        .args([
            "encode",
            "CurrentCommand",
            r#"{"Slip": -42.42, "Id": 3.5, "Iq": 2.75, "CmdCounter": 5}"#,
        ])
        .output()
        .unwrap();
    assert!(
        ct.status.success(),
        "cantools: {}",
        String::from_utf8_lossy(&ct.stderr)
    );
    let spec = String::from_utf8(ct.stdout).unwrap().trim().to_string();
    let out = cansend_until_the_rig_hears_it(&spec);
    let o: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().next().unwrap()).unwrap();
    assert_eq!(
        o["e2e"], "Ok",
        "the CRC cantools' side computed matches the rig's: {o}"
    );
    assert_eq!(o["counter"], 5);
    assert_eq!(o["values"]["Slip"], -42.42);
    assert_eq!(o["values"]["Id"], 3.5);
    assert_eq!(o["values"]["Iq"], 2.75);
}

#[test]
fn rig_vcan_reports_an_existing_interface() {
    let out = Command::new(rig_bin())
        .args(["vcan", "up", BUS])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("is up"));
    let out = Command::new(rig_bin())
        .args(["can", "listen", "--bus", "vcan9", "--count", "1"])
        .output()
        .unwrap();
    // A missing interface is the environment's lack, not bad input (`rig/src/experiment/exit.rs`).
    assert_eq!(out.status.code(), Some(3));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no CAN interface named \"vcan9\""),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `rig vcan up|down` over rtnetlink: an interface it creates carries frames, a second `up`
/// finds it, `down` deletes it, and a second `down` says there is none (the kernel's ENODEV).
#[test]
fn rig_vcan_creates_brings_up_and_deletes_an_interface() {
    let iface = "ifocnl0";
    let rig = |args: &[&str]| Command::new(rig_bin()).args(args).output().unwrap();
    let text = |o: &std::process::Output| {
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    };
    // Left over from an interrupted run: start from none.
    let _ = rig(&["vcan", "down", iface]);
    let up = rig(&["vcan", "up", iface]);
    assert!(up.status.success(), "{}", text(&up));
    assert_eq!(text(&up).trim(), format!("{iface} is up"));
    let mut a = SocketCanBus::open(iface).expect("a socket on the new interface");
    let mut b = SocketCanBus::open(iface).unwrap();
    let f = Frame::new(0x123, [7; 8]);
    a.send(&f).unwrap();
    assert_eq!(
        next_frame(&mut b),
        f,
        "the new interface is up and carries frames"
    );
    drop((a, b));
    let again = rig(&["vcan", "up", iface]);
    assert!(again.status.success(), "{}", text(&again));
    assert_eq!(text(&again).trim(), format!("{iface} is up (it existed)"));
    let down = rig(&["vcan", "down", iface]);
    assert!(down.status.success(), "{}", text(&down));
    assert_eq!(text(&down).trim(), format!("{iface} deleted"));
    assert!(SocketCanBus::open(iface).is_err(), "deleted");
    let twice = rig(&["vcan", "down", iface]);
    assert!(!twice.status.success());
    assert!(
        text(&twice).contains(&format!("there is no interface {iface} to delete")),
        "{}",
        text(&twice)
    );
}

#[test]
fn filters_pass_only_their_ids_and_an_fd_socket_receives_classic_frames() {
    let mut tx = open();
    let mut filtered = open();
    filtered.set_filters(&[0x101]).unwrap();
    let mut fd = SocketCanBus::open_fd(BUS).expect("CAN FD socket on vcan0 (MTU 72)");
    let cmd = Frame::new(0x100, [1; 8]);
    let fb = Frame::new(0x101, [2; 8]);
    tx.send(&cmd).unwrap();
    tx.send(&fb).unwrap();
    assert_eq!(next_frame(&mut filtered), fb, "0x100 was filtered out");
    assert!(filtered.recv(Duration::from_millis(200)).unwrap().is_none());
    assert_eq!(next_frame(&mut fd), cmd);
    assert_eq!(next_frame(&mut fd), fb);
    // And the FD socket sends classic frames the classic one receives.
    let mut rx = open();
    fd.send(&cmd).unwrap();
    assert_eq!(next_frame(&mut rx), cmd);
}

#[test]
fn a_logging_socket_stamps_every_frame_and_counts_what_its_full_queue_drops() {
    let mut tx = open();
    let mut log = open();
    log.enable_logging(1 << 20).unwrap();
    let before = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i64;
    let frames: Vec<Frame> = (0..5u8)
        .map(|i| Frame::new(0x100 + u32::from(i), [i; 8]))
        .collect();
    for f in &frames {
        tx.send(f).unwrap();
    }
    std::thread::sleep(Duration::from_millis(50));
    let after = before + 10_000_000_000;
    let mut last = before;
    for f in &frames {
        let st = log.try_recv_stamped().unwrap().expect("a queued frame");
        assert_eq!(st.event, BusEvent::Frame(*f));
        assert!(
            st.t_ns >= last && st.t_ns < after,
            "kernel time {} after {last}",
            st.t_ns
        );
        assert_eq!(st.dropped, None, "nothing was dropped");
        last = st.t_ns;
    }
    assert!(
        log.try_recv_stamped().unwrap().is_none(),
        "the queue is empty"
    );

    // The smallest queue the kernel grants holds a handful of frames: the rest are dropped. The
    // kernel puts the count on the next frame it queues after a drop, so with one more frame
    // after the flood, what was received plus what was dropped is what was sent.
    let mut small = open();
    small.enable_logging(1).unwrap();
    let sent = 500u32;
    let numbered = |i: u32| Frame::from_payload(0x200, &i.to_le_bytes()).unwrap();
    for i in 0..sent {
        tx.send(&numbered(i)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(50));
    let mut got = 0u32;
    let mut prev = None::<u32>;
    while let Some(st) = small.try_recv_stamped().unwrap() {
        let BusEvent::Frame(f) = st.event else {
            panic!("not a frame")
        };
        let n = u32::from_le_bytes(f.payload().try_into().unwrap());
        assert!(prev.is_none_or(|p| n > p), "in order");
        prev = Some(n);
        got += 1;
    }
    assert!(got > 0 && got < sent, "the queue held {got} of {sent}");
    tx.send(&numbered(sent)).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let last = small
        .try_recv_stamped()
        .unwrap()
        .expect("the frame after the flood");
    assert_eq!(last.event, BusEvent::Frame(numbered(sent)));
    assert_eq!(last.dropped, Some(u64::from(sent - got)), "received {got}");
}

#[test]
fn a_capture_by_the_rig_replays_with_canplayer() {
    let dir = temp_dir("vcan-canplayer");
    let log = dir.join("capture.log");
    let m = Message::SpeedFeedback(SpeedFeedback {
        speed: 77.125,
        plant_time: 3.0,
        cmd_echo: 3,
    });
    let frames = protected(&m, 0, 16);
    // The rig records 5 frames.
    let rec = Command::new(rig_bin())
        .args([
            "can",
            "listen",
            "--bus",
            BUS,
            "--count",
            "5",
            "--timeout",
            "30",
            "--json",
            "--log",
            log.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = send_until_exit(rec, &frames);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(text.lines().count(), 5, "{text}");
    // canplayer replays it on vcan1; candump there sees the same frames.
    let dump = Command::new("candump")
        .args(["-L", "-n", "5", "vcan1"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("candump");
    std::thread::sleep(Duration::from_millis(500));
    let play = Command::new("canplayer")
        .args(["-I", log.to_str().unwrap(), "vcan1=vcan0"])
        .status()
        .expect("canplayer (can-utils)");
    assert!(play.success());
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut dump = dump;
    while dump.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = dump.kill();
            panic!("candump on vcan1 did not see the replayed frames");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let replayed = String::from_utf8(dump.wait_with_output().unwrap().stdout).unwrap();
    let payload = |l: &str| l.split_whitespace().nth(2).unwrap_or("").to_string();
    let a: Vec<String> = text.lines().map(payload).collect();
    let b: Vec<String> = replayed.lines().map(payload).collect();
    assert_eq!(a, b, "replayed frames differ");
}

/// Runs `rig run` and returns its report.json.
fn rig_run(
    scenario: &std::path::Path,
    out: &std::path::Path,
    scale: &str,
    extra: &[&str],
) -> (std::process::Output, serde_json::Value) {
    rig_run_under(&[], scenario, out, scale, extra)
}

/// Runs `rig run` through `prefix` (a command that runs its arguments, such as `chrt`).
fn rig_run_under(
    prefix: &[&str],
    scenario: &std::path::Path,
    out: &std::path::Path,
    scale: &str,
    extra: &[&str],
) -> (std::process::Output, serde_json::Value) {
    let mut cmd = match prefix.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(rig_bin());
            c
        }
        None => Command::new(rig_bin()),
    };
    let o = cmd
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
        .args(extra)
        .output()
        .expect("rig run");
    let report = std::fs::read_to_string(out.join("report.json"))
        .unwrap_or_else(|e| panic!("no report ({e}): {}", String::from_utf8_lossy(&o.stderr)));
    (o, serde_json::from_str(&report).unwrap())
}

/// Fails if a process matching `pgrep ARGS` (the process `what`) is still running.
fn no_process_left(args: &[&str], what: &str) {
    let st = Command::new("pgrep").args(args).output().expect("pgrep");
    assert!(
        st.stdout.is_empty(),
        "a {what} process is still running: {}",
        String::from_utf8_lossy(&st.stdout)
    );
}

fn no_node_process_left() {
    for name in ["plant", "controller"] {
        no_process_left(&["-x", name], name);
    }
}

/// The paper's Fig. 4 on the plant and controller processes over vcan0, at a tenth of real time
/// (the emulated VM wakes up about ten times slower than hardware): the jump matches the
/// in-process engine within 1 %, the expectations hold, no telemetry sample is lost, and no
/// process or shared-memory segment is left behind.
#[test]
fn fig4_over_vcan_matches_the_simulation() {
    let dir = temp_dir("vcan-run-fig4").join("out");
    let (o, r) = rig_run(
        &repo_root().join("scenarios/fig4_kappa4_ramp.toml"),
        &dir,
        "0.1",
        &[],
    );
    assert!(
        o.status.success(),
        "rig run failed: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(r["passed"], true, "{}", r["expectations"]);
    let t = &r["extra"]["telemetry"];
    assert_eq!(t["plant_lost"], 0, "{t}");
    assert_eq!(t["controller_lost"], 0, "{t}");
    assert_eq!(t["plant_received"], 470_001, "{t}");
    // Free-running, every command is answered by a later feedback that echoes it.
    let rt = &r["extra"]["can_round_trip_us"];
    assert!(rt["count"].as_u64().unwrap() > 40_000, "{rt}");
    let cmp = &r["extra"]["hil_vs_sim"]["jumps"][0];
    let rel = cmp["relative_difference"]
        .as_f64()
        .expect("a jump in both runs");
    assert!(
        rel < 0.01,
        "HIL jump {} vs simulation {} N·m",
        cmp["hil_load_nm"],
        cmp["sim_load_nm"]
    );
    for f in [
        "trace.csv",
        "telemetry.mcap",
        "bus.log",
        "timeseries.svg",
        "summary.md",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    no_node_process_left();
    let shm: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("iox2"))
        .collect();
    assert!(shm.is_empty(), "shared memory left behind: {shm:?}");
}

/// Killing the controller mid-run puts the plant in its safe state within its command timeout;
/// the rig reports it and the recording up to that point is intact.
#[test]
fn a_killed_controller_leaves_the_plant_safe_and_the_recording_intact() {
    let dir = temp_dir("vcan-run-kill");
    let scenario = dir.join("kill.toml");
    std::fs::write(
        &scenario,
        "name = \"kill\"\nduration = 4.0\nkappa = 1.0\nspeed_ref = 100.0\nload = 1.0\n\n[drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n\n[[fault]]\nkind = \"kill_process\"\ntarget = \"controller\"\nat = 2.0\n\n[[expect]]\nkind = \"speed_error\"\nmax = 0.5\nafter = 1.0\n",
    )
    .unwrap();
    // The results go to a folder of their own: the rig replaces only folders it wrote.
    let out = dir.join("out");
    let (_, r) = rig_run(&scenario, &out, "0.1", &[]);
    let exits = r["extra"]["exits"].to_string();
    assert!(exits.contains("controller killed by the rig"), "{exits}");
    let events = r["extra"]["plant"]["events"]
        .as_array()
        .expect("the plant's summary")
        .clone();
    let safe = events
        .iter()
        .find(|e| e["what"].as_str().unwrap_or("").contains("safe state"))
        .unwrap_or_else(|| panic!("no safe state: {events:?}"));
    let t_safe = safe["t"].as_f64().unwrap();
    // Killed at 2.0 s of simulated time (±1 control period of wall jitter), timeout 20 ms.
    assert!(
        (2.0..2.0 + 0.02 + 0.05).contains(&t_safe),
        "safe state at {t_safe} s"
    );
    // The speed expectation fails: with zero current the loaded motor slows down.
    assert_eq!(r["passed"], false);
    // The recording covers the whole run and shows zero current after the safe state.
    let rows = ifoc_rig::experiment::trace::read_csv(
        &std::fs::read_to_string(out.join("trace.csv")).unwrap(),
    )
    .unwrap();
    assert!(
        rows.last().unwrap().t > 3.9,
        "trace ends at {}",
        rows.last().unwrap().t
    );
    assert!(rows
        .iter()
        .filter(|x| x.t > t_safe + 0.01)
        .all(|x| x.u3 == 0.0 && x.u2 == 0.0));
    assert_eq!(r["extra"]["telemetry"]["plant_lost"], 0);
    no_node_process_left();
}

/// Lockstep over vcan0: the plant answers each command at once, the controller measures every
/// round trip, the run passes its expectations and loses no telemetry, and the bus monitor pairs
/// commands with the feedback that echoes them.
#[test]
fn a_lockstep_run_measures_every_round_trip() {
    let dir = temp_dir("vcan-run-lockstep");
    let scenario = dir.join("lockstep.toml");
    std::fs::write(
        &scenario,
        "name = \"lockstep\"\nduration = 3.0\nkappa = 1.0\nspeed_ref = 100.0\n\
         load = { initial = 1.0, segment = [\n\
           { from = 0.0, until = 1.5, kind = \"hold\" },\n\
           { from = 1.5, until = 1.5, kind = \"step\", to = 2.5 },\n\
           { from = 1.5, until = 3.0, kind = \"hold\" },\n] }\n\n\
         [drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n\n\
         [[expect]]\nkind = \"no_jump\"\n\n\
         [[expect]]\nkind = \"speed_error\"\nmax = 15.0\nafter = 1.0\n",
    )
    .unwrap();
    // Started under a real-time policy, as from a benchmark's loop: the rig leaves it, so its
    // own threads never compete with the nodes, which take the priority they are given.
    let (o, r) = rig_run_under(
        &["chrt", "-f", "70"],
        &scenario,
        &dir.join("out"),
        "0.1",
        &["--lockstep", "--rt-priority", "60"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(r["passed"], true, "{}", r["expectations"]);
    let e = &r["extra"];
    assert_eq!(e["lockstep"], true);
    assert_eq!(e["rig_started_under"], "SCHED_FIFO 70");
    assert_eq!(e["rig_policy"], "SCHED_OTHER");
    assert_eq!(e["controller"]["policy"], "SCHED_FIFO 60");
    assert_eq!(e["plant"]["policy"], "SCHED_FIFO 60");
    let periods = e["controller"]["steps"].as_u64().unwrap();
    let rt = &e["controller"]["round_trip_us"];
    let measured = rt["count"].as_u64().unwrap();
    assert!(
        measured * 10 >= periods * 9,
        "{measured} of {periods} round trips measured (late: {})",
        e["controller"]["round_trip_late"]
    );
    assert!(rt["p50"].as_f64().unwrap() > 0.0);
    assert!(rt["p99"].as_f64().unwrap() >= rt["p50"].as_f64().unwrap());
    assert!(e["plant"]["answer_us"]["count"].as_u64().unwrap() >= measured);
    assert!(e["can_round_trip_us"]["count"].as_u64().unwrap() * 10 >= periods * 9);
    assert_eq!(e["telemetry"]["plant_lost"], 0);
    assert_eq!(e["telemetry"]["controller_lost"], 0);
    assert_eq!(
        e["telemetry"]["controller_received"].as_u64().unwrap(),
        periods
    );
    no_node_process_left();
}
