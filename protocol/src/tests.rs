//! Crate-wide tests: the bundled DBC, round trips, saturation, decoding of arbitrary frames and
//! the errors of `Codec::from_dbc`.

use proptest::prelude::*;

use crate::layout::{field, Role};
use crate::*;

fn codec() -> &'static Codec {
    bundled_codec()
}

fn round_trip(message: &Message) -> (Message, Saturated) {
    let encoded = codec().encode(message);
    let decoded = codec()
        .decode(&encoded.frame)
        .expect("an encoded frame decodes");
    (decoded, encoded.saturated)
}

/// Asserts `|decoded − sent| ≤ step / 2`, with a little room for the decimal factors.
fn assert_within_half_step(decoded: f64, sent: f64, step: f64, what: &str) {
    assert!(
        (decoded - sent).abs() <= step / 2.0 * (1.0 + 1e-9),
        "{what}: sent {sent}, decoded {decoded}, step {step}"
    );
}

fn command(slip: f64, i_d: f64, i_q: f64) -> Message {
    Message::CurrentCommand(CurrentCommand { slip, i_d, i_q })
}

fn feedback(speed: f64, plant_time: f64) -> Message {
    Message::SpeedFeedback(SpeedFeedback {
        speed,
        plant_time,
        cmd_echo: 0,
    })
}

fn rig(command: RigCommand, run_id: u16, time_scale: f64) -> Message {
    Message::RigControl(RigControl {
        command,
        run_id,
        time_scale,
    })
}

// ---------------------------------------------------------------- the bundled DBC

#[test]
fn bundled_dbc_builds_with_the_agreed_ids_and_periods() {
    let c = Codec::from_dbc(BUNDLED_DBC).expect("bundled DBC");
    let expected = [
        (MessageKind::CurrentCommand, 0x100, 0.001),
        (MessageKind::SpeedFeedback, 0x101, 0.001),
        (MessageKind::ControllerStatus, 0x110, 0.1),
        (MessageKind::PlantStatus, 0x111, 0.1),
        (MessageKind::RigControl, 0x120, 0.1),
    ];
    for (kind, id, period) in expected {
        let layout = c.layout(kind);
        assert_eq!(layout.id(), id, "{kind:?}");
        assert_eq!(layout.size(), 8, "{kind:?}");
        assert_eq!(layout.period_s(), Some(period), "{kind:?}");
        assert_eq!(c.kind_of(id), Some(kind));
    }
    assert_eq!(c.kind_of(0x102), None);
    assert!((c.plant_time_period() - 1677.7216).abs() < 1e-9);
}

#[test]
fn a_few_positions_guard_against_accidental_edits() {
    let c = codec();
    let at = |kind: MessageKind, name: &str| {
        let s = c.layout(kind).signal(name).expect(name);
        (s.start_bit(), s.bits(), s.is_signed())
    };
    assert_eq!(at(MessageKind::CurrentCommand, "Slip"), (0, 16, true));
    assert_eq!(at(MessageKind::CurrentCommand, "Iq"), (32, 16, true));
    assert_eq!(
        at(MessageKind::CurrentCommand, "CmdCounter"),
        (48, 4, false)
    );
    assert_eq!(at(MessageKind::SpeedFeedback, "Speed"), (0, 24, true));
    assert_eq!(at(MessageKind::SpeedFeedback, "PlantTime"), (24, 24, false));
    for kind in MessageKind::ALL {
        let crc = c.layout(kind).crc();
        assert_eq!((crc.start_bit(), crc.bits()), (56, 8), "{kind:?}");
    }
}

/// The table of resolutions and ranges in the crate documentation, row by row, against the
/// layouts read from the DBC; and every DBC signal has its row.
#[test]
fn quantization_table_in_crate_doc_matches_the_dbc() {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0);
    let mut rows = 0;
    for line in include_str!("lib.rs").lines() {
        let Some(row) = line.strip_prefix("//! |") else {
            continue;
        };
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        let Some(kind) = MessageKind::ALL.into_iter().find(|k| k.name() == cells[0]) else {
            continue;
        };
        assert_eq!(cells.len(), 8, "{line}");
        let signal = codec()
            .layout(kind)
            .signal(cells[1])
            .unwrap_or_else(|| panic!("{line}: no such signal in the DBC"));
        let number = |i: usize| cells[i].parse::<f64>().expect(line);
        assert!(close(signal.factor(), number(3)), "{line}: resolution");
        assert!(
            close(signal.min(), number(4)),
            "{line}: min {}",
            signal.min()
        );
        assert!(
            close(signal.max(), number(5)),
            "{line}: max {}",
            signal.max()
        );
        rows += 1;
    }
    let signals: usize = MessageKind::ALL
        .iter()
        .map(|&k| codec().layout(k).signals().len())
        .sum();
    assert_eq!(rows, signals, "one row per signal");
}

// ---------------------------------------------------------------- round trips and saturation

#[test]
fn current_command_round_trips_within_half_a_step() {
    let values = [
        (0.0, 0.0, 0.0),
        (1.23, 4.0, -2.5),
        (0.004_999, 0.000_499, -0.000_499),
        (-12.345_678, 31.999_9, -31.999_9),
        (327.67, 32.767, 32.767),
        (-327.68, -32.768, -32.768),
        (std::f64::consts::PI, -std::f64::consts::E, 1e-12),
    ];
    for (slip, id, iq) in values {
        let (decoded, saturated) = round_trip(&command(slip, id, iq));
        assert_eq!(saturated, Saturated::NONE, "{slip} {id} {iq}");
        let Message::CurrentCommand(c) = decoded else {
            panic!("{decoded:?}")
        };
        assert_within_half_step(c.slip, slip, 0.01, "slip");
        assert_within_half_step(c.i_d, id, 0.001, "id");
        assert_within_half_step(c.i_q, iq, 0.001, "iq");
    }
}

#[test]
fn speed_feedback_round_trips_within_half_a_step() {
    let values = [
        (0.0, 0.0),
        (104.719_755, 12.345_6),
        (-377.0, 0.000_04),
        (8388.607, 1677.7215),
        (-8388.608, 999.999_95),
    ];
    for (speed, plant_time) in values {
        let (decoded, saturated) = round_trip(&feedback(speed, plant_time));
        assert_eq!(saturated, Saturated::NONE, "{speed} {plant_time}");
        let Message::SpeedFeedback(f) = decoded else {
            panic!("{decoded:?}")
        };
        assert_within_half_step(f.speed, speed, 0.001, "speed");
        assert_within_half_step(f.plant_time, plant_time, 0.0001, "plant_time");
    }
}

#[test]
fn the_command_echo_carries_every_counter_value_and_clamps_beyond() {
    let c = Codec::new();
    for echo in 0..=15u8 {
        let m = Message::SpeedFeedback(SpeedFeedback {
            speed: 1.0,
            plant_time: 2.0,
            cmd_echo: echo,
        });
        let Message::SpeedFeedback(f) = c.decode(&c.encode(&m).frame).unwrap() else {
            panic!()
        };
        assert_eq!(f.cmd_echo, echo);
    }
    let m = Message::SpeedFeedback(SpeedFeedback {
        speed: 1.0,
        plant_time: 2.0,
        cmd_echo: 200,
    });
    let Message::SpeedFeedback(f) = c.decode(&c.encode(&m).frame).unwrap() else {
        panic!()
    };
    assert_eq!(
        f.cmd_echo, 15,
        "an out-of-range echo must not spill into other signals"
    );
    assert_eq!(f.speed, 1.0);
}

#[test]
fn status_round_trips_for_both_nodes_and_every_state_and_fault() {
    let states = [
        NodeState::Init,
        NodeState::Ready,
        NodeState::Running,
        NodeState::Fault,
        NodeState::SafeStop,
    ];
    let faults = [
        FaultCode::None,
        FaultCode::CommandTimeout,
        FaultCode::FeedbackTimeout,
        FaultCode::E2eError,
        FaultCode::DeadlineOverrun,
        FaultCode::StoppedByRig,
        FaultCode::DeviceTrip,
    ];
    for node in [Node::Controller, Node::Plant] {
        for (i, &state) in states.iter().enumerate() {
            for (j, &fault) in faults.iter().enumerate() {
                let count = [0u8, 1, 254, 255][(i + j) % 4];
                let status = NodeStatus {
                    state,
                    fault,
                    crc_errors: count,
                    lost_frames: count.wrapping_add(1),
                    timeouts: count.wrapping_add(2),
                    overruns: count.wrapping_add(3),
                };
                let message = Message::Status { node, status };
                assert_eq!(round_trip(&message), (message, Saturated::NONE));
            }
        }
    }
}

#[test]
fn rig_control_round_trips_and_time_scale_saturates() {
    let commands = [
        RigCommand::None,
        RigCommand::Prepare,
        RigCommand::Start,
        RigCommand::Stop,
    ];
    for command in commands {
        for run_id in [0, 1, 4242, u16::MAX] {
            for time_scale in [0.0, 0.001, 0.5, 1.0, 10.0, 65.535] {
                let (decoded, saturated) = round_trip(&rig(command, run_id, time_scale));
                assert_eq!(saturated, Saturated::NONE);
                let Message::RigControl(r) = decoded else {
                    panic!("{decoded:?}")
                };
                assert_eq!((r.command, r.run_id), (command, run_id));
                assert_within_half_step(r.time_scale, time_scale, 0.001, "time_scale");
            }
        }
    }
    let (decoded, saturated) = round_trip(&rig(RigCommand::Start, 7, 100.0));
    assert_eq!(saturated, Saturated::TIME_SCALE);
    assert_eq!(decoded, rig(RigCommand::Start, 7, 65.535));
    let (decoded, saturated) = round_trip(&rig(RigCommand::Start, 7, -1.0));
    assert_eq!(saturated, Saturated::TIME_SCALE);
    assert_eq!(decoded, rig(RigCommand::Start, 7, 0.0));
}

#[test]
fn out_of_range_values_saturate_at_the_range_ends_and_never_wrap() {
    // Just inside: rounds onto the end, no flag.
    let (decoded, saturated) = round_trip(&command(327.674, 32.7674, -32.7684));
    assert_eq!(saturated, Saturated::NONE);
    assert_eq!(decoded, command(327.67, 32.767, -32.768));

    // Just outside (more than half a step past the end) and far outside.
    for (over, under) in [
        (327.676, -327.686),
        (1e9, -1e9),
        (f64::INFINITY, f64::NEG_INFINITY),
    ] {
        let (decoded, saturated) = round_trip(&command(over, under / 10.0, over / 10.0));
        assert_eq!(
            saturated,
            Saturated::SLIP | Saturated::ID | Saturated::IQ,
            "{over}"
        );
        assert_eq!(decoded, command(327.67, -32.768, 32.767), "{over}");
        let (decoded, saturated) = round_trip(&command(under, 0.0, 0.0));
        assert_eq!(saturated, Saturated::SLIP);
        assert_eq!(decoded, command(-327.68, 0.0, 0.0));
    }

    let (decoded, saturated) = round_trip(&feedback(9000.0, 1.0));
    assert_eq!(saturated, Saturated::SPEED);
    assert!(saturated.contains(Saturated::SPEED) && !saturated.contains(Saturated::SLIP));
    assert_eq!(decoded, feedback(8388.607, 1.0));
    let (decoded, saturated) = round_trip(&feedback(-9000.0, 1.0));
    assert_eq!(saturated, Saturated::SPEED);
    assert_eq!(decoded, feedback(-8388.608, 1.0));
}

#[test]
fn nan_is_flagged_and_sent_as_zero() {
    let (decoded, saturated) = round_trip(&command(f64::NAN, 1.0, f64::NAN));
    assert_eq!(saturated, Saturated::SLIP | Saturated::IQ);
    assert_eq!(decoded, command(0.0, 1.0, 0.0));
    let (decoded, saturated) = round_trip(&feedback(f64::NAN, f64::NAN));
    assert_eq!(saturated, Saturated::SPEED | Saturated::PLANT_TIME);
    assert_eq!(decoded, feedback(0.0, 0.0));
}

#[test]
fn plant_time_wraps_modulo_its_period() {
    let period = codec().plant_time_period();
    for t in [
        0.0,
        0.5,
        1677.7215,
        1677.7216,
        1700.25,
        10.0 * 1677.7216 + 3.0,
        1e6,
    ] {
        let (decoded, saturated) = round_trip(&feedback(0.0, t));
        assert_eq!(saturated, Saturated::NONE, "{t}");
        let Message::SpeedFeedback(f) = decoded else {
            panic!("{decoded:?}")
        };
        let expected = t.rem_euclid(period);
        // Within half a step, modulo the period (1677.72159 may round up onto 0).
        let err = (f.plant_time - expected).abs();
        assert!(
            err.min(period - err) <= 0.00005 * (1.0 + 1e-6),
            "{t}: {}",
            f.plant_time
        );
        assert!((0.0..period).contains(&f.plant_time));
    }
    // Time does not run backwards: a negative time is clamped to 0 and flagged.
    let (decoded, saturated) = round_trip(&feedback(0.0, -1.0));
    assert_eq!(saturated, Saturated::PLANT_TIME);
    assert_eq!(decoded, feedback(0.0, 0.0));
    let (_, saturated) = round_trip(&feedback(0.0, f64::INFINITY));
    assert_eq!(saturated, Saturated::PLANT_TIME);
}

/// Sweeps every scaled signal over its whole range: the decoded value is never more than half a
/// step from the value sent.
#[test]
fn quantization_error_is_at_most_half_a_step_over_every_range() {
    type Setter = fn(f64) -> Message;
    type Getter = fn(&Message) -> f64;
    let cases: [(MessageKind, usize, Setter, Getter); 6] = [
        (
            MessageKind::CurrentCommand,
            field::SLIP,
            |v| command(v, 0.0, 0.0),
            |m| match m {
                Message::CurrentCommand(c) => c.slip,
                _ => f64::NAN,
            },
        ),
        (
            MessageKind::CurrentCommand,
            field::ID,
            |v| command(0.0, v, 0.0),
            |m| match m {
                Message::CurrentCommand(c) => c.i_d,
                _ => f64::NAN,
            },
        ),
        (
            MessageKind::CurrentCommand,
            field::IQ,
            |v| command(0.0, 0.0, v),
            |m| match m {
                Message::CurrentCommand(c) => c.i_q,
                _ => f64::NAN,
            },
        ),
        (
            MessageKind::SpeedFeedback,
            field::SPEED,
            |v| feedback(v, 0.0),
            |m| match m {
                Message::SpeedFeedback(f) => f.speed,
                _ => f64::NAN,
            },
        ),
        (
            MessageKind::SpeedFeedback,
            field::PLANT_TIME,
            |v| feedback(0.0, v),
            |m| match m {
                Message::SpeedFeedback(f) => f.plant_time,
                _ => f64::NAN,
            },
        ),
        (
            MessageKind::RigControl,
            field::TIME_SCALE,
            |v| rig(RigCommand::None, 0, v),
            |m| match m {
                Message::RigControl(r) => r.time_scale,
                _ => f64::NAN,
            },
        ),
    ];
    for (kind, index, set, get) in cases {
        let signal = *codec().layout(kind).at(index);
        let (lo, hi, step) = (signal.min(), signal.max(), signal.factor());
        let n = 20_000;
        for i in 0..=n {
            // An irrational fraction of a step keeps the points off the grid.
            let v = (lo + (hi - lo) * f64::from(i) / f64::from(n)
                - std::f64::consts::FRAC_1_PI * step)
                .max(lo);
            let (decoded, saturated) = round_trip(&set(v));
            assert!(!saturated.any(), "{} = {v}", signal.name());
            assert_within_half_step(get(&decoded), v, step, signal.name());
        }
    }
}

#[test]
fn frames_match_those_of_an_independent_dbc_tool() {
    // Payloads from Python `cantools` loading the same ifoc.dbc, with the E2E CRC computed by a
    // separate bitwise implementation of CRC-8 SAE J1850 over the data id of run identity 0
    // (as scripts/crosscheck/cantools_witness.py computes it).
    let c = codec();
    let cases: [(Message, u8, [u8; 8]); 7] = [
        (
            command(1.23, 4.0, -2.5),
            0,
            [0x7B, 0x00, 0xA0, 0x0F, 0x3C, 0xF6, 0x00, 0x6B],
        ),
        (
            command(-327.68, 32.767, -0.001),
            3,
            [0x00, 0x80, 0xFF, 0x7F, 0xFF, 0xFF, 0x03, 0x1D],
        ),
        (
            feedback(104.719, 12.3456),
            0,
            [0x0F, 0x99, 0x01, 0x40, 0xE2, 0x01, 0x00, 0x21],
        ),
        (
            feedback(-8388.608, 1677.7215),
            0,
            [0x00, 0x00, 0x80, 0xFF, 0xFF, 0xFF, 0x00, 0x6E],
        ),
        (
            Message::Status {
                node: Node::Controller,
                status: NodeStatus {
                    state: NodeState::Running,
                    fault: FaultCode::None,
                    crc_errors: 1,
                    lost_frames: 2,
                    timeouts: 3,
                    overruns: 255,
                },
            },
            0,
            [0x02, 0x00, 0x01, 0x02, 0x03, 0xFF, 0x00, 0x43],
        ),
        (
            Message::Status {
                node: Node::Plant,
                status: NodeStatus {
                    state: NodeState::SafeStop,
                    fault: FaultCode::StoppedByRig,
                    crc_errors: 0,
                    lost_frames: 17,
                    timeouts: 0,
                    overruns: 4,
                },
            },
            0,
            [0x04, 0x05, 0x00, 0x11, 0x00, 0x04, 0x00, 0xCB],
        ),
        (
            rig(RigCommand::Start, 4242, 1.0),
            0,
            [0x02, 0x92, 0x10, 0xE8, 0x03, 0x00, 0x00, 0x83],
        ),
    ];
    for (message, counter, expected) in cases {
        let mut tx = c.sender(message.kind());
        let mut out = c.encode(&message);
        for _ in 0..counter {
            tx.stamp(&mut out.frame).unwrap();
        }
        assert_eq!(tx.stamp(&mut out.frame), Ok(counter));
        assert_eq!(out.frame.data, expected, "{message:?}");
        assert_eq!(out.frame.id, c.id(message.kind()));
        let mut rx = c.receiver(message.kind(), 0.005);
        assert_eq!(rx.check(&out.frame, 0.0), E2eStatus::Ok);
    }
}

// ---------------------------------------------------------------- decoding bad frames

#[test]
fn decode_rejects_unknown_id_wrong_length_and_values_outside_the_dbc() {
    let c = codec();
    assert_eq!(
        c.decode(&Frame::new(0x7FF, [0; 8])),
        Err(DecodeError::UnknownId { id: 0x7FF })
    );
    let mut short = Frame::new(0x100, [0; 8]);
    short.len = 7;
    assert_eq!(
        c.decode(&short),
        Err(DecodeError::WrongLength { id: 0x100, len: 7 })
    );
    // State 5..15 is outside [0|4]; FaultCode 7 is outside [0|6]; Command 4 outside [0|3].
    let mut status = [0u8; 8];
    status[0] = 5;
    assert_eq!(
        c.decode(&Frame::new(0x110, status)),
        Err(DecodeError::OutOfRange {
            signal: "State",
            raw: 5
        })
    );
    status[0] = 0;
    status[1] = 7;
    assert_eq!(
        c.decode(&Frame::new(0x111, status)),
        Err(DecodeError::OutOfRange {
            signal: "FaultCode",
            raw: 7
        })
    );
    assert_eq!(
        c.decode(&Frame::new(0x120, [4, 0, 0, 0, 0, 0, 0, 0])),
        Err(DecodeError::OutOfRange {
            signal: "Command",
            raw: 4
        })
    );
    // The bits in a status frame between State and FaultCode are unused and ignored.
    assert!(c
        .decode(&Frame::new(0x110, [0xF0, 0, 0, 0, 0, 0, 0, 0]))
        .is_ok());
}

/// Inputs tried by [`decode_never_panics_on_100_000_arbitrary_frames`].
const ARBITRARY_FRAMES: u32 = 100_000;

fn arbitrary_frame() -> impl Strategy<Value = Frame> {
    let id = prop_oneof![
        3 => prop::sample::select(vec![0x100u32, 0x101, 0x110, 0x111, 0x120]),
        1 => any::<u32>(),
    ];
    let len = prop_oneof![3 => Just(8u8), 1 => any::<u8>()];
    (id, len, any::<[u8; 8]>()).prop_map(|(id, len, data)| Frame { id, len, data })
}

/// Bits of a message's payload that carry data signals (not counter, CRC or unused bits).
fn data_mask(kind: MessageKind) -> u64 {
    let signals = codec().layout(kind).signals();
    signals[..signals.len() - 2]
        .iter()
        .map(|s| ((1u64 << s.bits()) - 1) << s.start_bit())
        .fold(0, |a, b| a | b)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(ARBITRARY_FRAMES))]

    /// 100 000 frames of arbitrary id (three in four of them a known one), length and payload:
    /// decoding never panics; whatever decodes re-encodes to the same data bits; the E2E receiver
    /// classifies every frame and counts each exactly once.
    #[test]
    fn decode_never_panics_on_100_000_arbitrary_frames(frame in arbitrary_frame()) {
        let c = codec();
        match c.decode(&frame) {
            Ok(message) => {
                let kind = message.kind();
                prop_assert_eq!(c.id(kind), frame.id);
                let again = c.encode(&message);
                prop_assert!(!again.saturated.any());
                let mask = data_mask(kind);
                prop_assert_eq!(
                    u64::from_le_bytes(again.frame.data) & mask,
                    u64::from_le_bytes(frame.data) & mask
                );
            }
            Err(DecodeError::UnknownId { .. }) => prop_assert_eq!(c.kind_of(frame.id), None),
            Err(DecodeError::WrongLength { len, .. }) => prop_assert_ne!(len, 8),
            Err(DecodeError::OutOfRange { .. } | DecodeError::UnknownValue { .. }) => {}
        }
        for kind in MessageKind::ALL {
            let mut rx = c.receiver(kind, 0.005);
            let status = rx.check(&frame, 0.0);
            let stats = *rx.stats();
            let classified = stats.ok + stats.wrong_crc + stats.repeated_counter + stats.lost
                + stats.wrong_length + stats.unknown_id;
            prop_assert_eq!(classified, 1);
            if status.is_accepted() {
                prop_assert_eq!(frame.id, c.id(kind));
            }
        }
    }

    /// Any in-range command and feedback decodes within half a step of what was sent.
    #[test]
    fn in_range_values_round_trip_within_half_a_step(
        slip in -327.68f64..=327.67,
        id in -32.768f64..=32.767,
        iq in -32.768f64..=32.767,
        speed in -8388.608f64..=8388.607,
        plant_time in 0.0f64..1677.72,
    ) {
        let (decoded, saturated) = round_trip(&command(slip, id, iq));
        prop_assert!(!saturated.any());
        let Message::CurrentCommand(c) = decoded else { panic!("{decoded:?}") };
        assert_within_half_step(c.slip, slip, 0.01, "slip");
        assert_within_half_step(c.i_d, id, 0.001, "id");
        assert_within_half_step(c.i_q, iq, 0.001, "iq");
        let (decoded, saturated) = round_trip(&feedback(speed, plant_time));
        prop_assert!(!saturated.any());
        let Message::SpeedFeedback(f) = decoded else { panic!("{decoded:?}") };
        assert_within_half_step(f.speed, speed, 0.001, "speed");
        assert_within_half_step(f.plant_time, plant_time, 0.0001, "plant_time");
    }
}

// ---------------------------------------------------------------- Codec::from_dbc errors

/// The bundled DBC without one message: its `BO_` block and every line that refers to its id.
fn without_message(id: u32) -> String {
    let head = format!("BO_ {id} ");
    let refs = format!(" {id} ");
    let mut out = String::new();
    let mut in_block = false;
    for line in BUNDLED_DBC.lines() {
        if line.starts_with(&head) {
            in_block = true;
            continue;
        }
        if in_block && line.trim_start().starts_with("SG_") {
            continue;
        }
        in_block = false;
        if line.contains(&refs) {
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

fn edited(from: &str, to: &str) -> String {
    assert!(BUNDLED_DBC.contains(from), "{from}");
    BUNDLED_DBC.replacen(from, to, 1)
}

#[test]
fn from_dbc_names_a_missing_message() {
    let text = without_message(0x120);
    assert!(!text.contains("RigControl"));
    assert_eq!(
        Codec::from_dbc(&text),
        Err(FromDbcError::MissingMessage {
            message: "RigControl"
        })
    );
    assert_eq!(
        Codec::from_dbc(&without_message(0x101)),
        Err(FromDbcError::MissingMessage {
            message: "SpeedFeedback"
        })
    );
    let err = Codec::from_dbc(&text).unwrap_err().to_string();
    assert_eq!(err, "message RigControl is missing");
}

#[test]
fn from_dbc_names_a_missing_signal() {
    let text = edited(
        " SG_ Iq : 32|16@1- (0.001,0) [-32.768|32.767] \"A\" PLANT\n",
        "",
    );
    assert_eq!(
        Codec::from_dbc(&text),
        Err(FromDbcError::MissingSignal {
            message: "CurrentCommand",
            signal: "Iq"
        })
    );
    let text = edited(" SG_ PsCounter", " SG_ PsCount");
    assert_eq!(
        Codec::from_dbc(&text),
        Err(FromDbcError::UnexpectedSignal {
            message: "PlantStatus",
            signal: "PsCount".into()
        })
    );
}

#[test]
fn from_dbc_rejects_overlapping_signals() {
    let text = edited("SG_ Iq : 32|16", "SG_ Iq : 30|16");
    assert_eq!(
        Codec::from_dbc(&text),
        Err(FromDbcError::Overlap {
            message: "CurrentCommand",
            first: "Id",
            second: "Iq"
        })
    );
}

#[test]
fn from_dbc_rejects_misplaced_e2e_fields_and_bad_shapes() {
    let crc_moved = edited("SG_ FbCrc : 56|8", "SG_ FbCrc : 52|8");
    assert!(matches!(
        Codec::from_dbc(&crc_moved),
        Err(FromDbcError::Shape {
            message: "SpeedFeedback",
            signal: "FbCrc",
            ..
        })
    ));
    let wide_counter = edited("SG_ CmdCounter : 48|4", "SG_ CmdCounter : 48|5");
    assert!(matches!(
        Codec::from_dbc(&wide_counter),
        Err(FromDbcError::Shape {
            signal: "CmdCounter",
            ..
        })
    ));
    let big_endian = edited("SG_ Slip : 0|16@1-", "SG_ Slip : 7|16@0-");
    assert_eq!(
        Codec::from_dbc(&big_endian),
        Err(FromDbcError::BigEndian {
            message: "CurrentCommand",
            signal: "Slip"
        })
    );
    let short = edited("BO_ 257 SpeedFeedback: 8", "BO_ 257 SpeedFeedback: 6");
    assert_eq!(
        Codec::from_dbc(&short),
        Err(FromDbcError::FrameSize {
            message: "SpeedFeedback",
            size: 6
        })
    );
    let same_id = edited("BO_ 273 PlantStatus", "BO_ 272 PlantStatus");
    assert!(matches!(
        Codec::from_dbc(&same_id),
        Err(FromDbcError::DuplicateId { id: 0x110, .. })
    ));
}

#[test]
fn from_dbc_checks_value_tables_against_the_enumerations() {
    let missing = edited(
        " 4 \"safe_stop\" ;\nVAL_ 272 FaultCode",
        " ;\nVAL_ 272 FaultCode",
    );
    assert_eq!(
        Codec::from_dbc(&missing),
        Err(FromDbcError::MissingValue {
            message: "ControllerStatus",
            signal: "State",
            value: "safe_stop"
        })
    );
    let unknown = edited("3 \"stop\" ;", "3 \"stop\" 4 \"abort\" ;");
    assert!(matches!(
        Codec::from_dbc(&unknown),
        Err(FromDbcError::UnexpectedValue {
            message: "RigControl",
            signal: "Command",
            raw: 4,
            ..
        })
    ));
    let out_of_range = edited("3 \"stop\" ;", "9 \"stop\" ;");
    assert!(matches!(
        Codec::from_dbc(&out_of_range),
        Err(FromDbcError::ValueOutOfRange {
            value: "stop",
            raw: 9,
            ..
        })
    ));
}

#[test]
fn from_dbc_rejects_text_that_is_not_dbc() {
    assert!(matches!(
        Codec::from_dbc("BO_ this is not a DBC file"),
        Err(FromDbcError::Parse(_))
    ));
}

/// Positions come from the DBC alone: swapping `Id` and `Iq` in the file swaps them on the wire,
/// and enumeration values follow their `VAL_` entries.
#[test]
fn layout_follows_the_dbc_when_a_signal_moves() {
    let text =
        edited("SG_ Id : 16|16", "SG_ Id : 32|16").replacen("SG_ Iq : 32|16", "SG_ Iq : 16|16", 1);
    let moved = Codec::from_dbc(&text).expect("swapped DBC");
    let message = command(0.0, 1.0, -1.0);
    let a = codec().encode(&message).frame.data;
    let b = moved.encode(&message).frame.data;
    assert_eq!(a[2..4], b[4..6]);
    assert_eq!(a[4..6], b[2..4]);
    assert_eq!(moved.decode(&Frame::new(0x100, b)), Ok(message));

    let renumbered = BUNDLED_DBC.replacen(
        "VAL_ 288 Command 0 \"none\" 1 \"prepare\" 2 \"start\" 3 \"stop\"",
        "VAL_ 288 Command 0 \"none\" 1 \"start\" 2 \"prepare\" 3 \"stop\"",
        1,
    );
    assert_ne!(renumbered, BUNDLED_DBC);
    let renumbered = Codec::from_dbc(&renumbered).expect("renumbered DBC");
    let start = rig(RigCommand::Start, 1, 1.0);
    assert_eq!(codec().encode(&start).frame.data[0], 2);
    assert_eq!(renumbered.encode(&start).frame.data[0], 1);
    assert_eq!(
        renumbered.decode(&renumbered.encode(&start).frame),
        Ok(start)
    );
}

#[test]
fn enum_signals_carry_their_value_maps() {
    for kind in MessageKind::ALL {
        for s in codec().layout(kind).signals() {
            let is_enum = matches!(s.role, Role::Enum(_));
            assert_eq!(
                is_enum,
                matches!(s.name(), "State" | "FaultCode" | "Command"),
                "{}",
                s.name()
            );
        }
    }
}

#[test]
fn a_signal_reads_and_writes_by_name_as_the_codec_encodes_it() {
    let c = codec();
    let fb = SpeedFeedback {
        speed: 123.456,
        plant_time: 1.5,
        cmd_echo: 3,
    };
    let mut f = c.encode(&Message::SpeedFeedback(fb)).frame;
    let layout = c.layout(MessageKind::SpeedFeedback);
    let speed = layout.signal("Speed").unwrap();
    assert!((speed.read(&f) - 123.456).abs() < 1e-9);
    assert!(!speed.write(&mut f, -42.0015));
    // Rounded to its step as the encoder rounds, the other signals untouched.
    match c.decode(&f).unwrap() {
        Message::SpeedFeedback(got) => {
            let want = c.encode(&Message::SpeedFeedback(SpeedFeedback {
                speed: -42.0015,
                ..fb
            }));
            assert_eq!(got.speed, speed.read(&want.frame));
            assert_eq!((got.plant_time, got.cmd_echo), (fb.plant_time, fb.cmd_echo));
        }
        m => panic!("{m:?}"),
    }
    assert!(speed.write(&mut f, 1e9), "clamped at its range");
    assert_eq!(speed.read(&f), speed.max());
    assert!(layout.counter().is_e2e() && layout.crc().is_e2e() && !speed.is_e2e());
}

#[test]
fn states_and_faults_read_back_from_their_u8() {
    for (s, _) in <NodeState as crate::message::ValueTable>::VARIANTS {
        assert_eq!(NodeState::try_from(*s as u8), Ok(*s));
    }
    for (f, _) in <FaultCode as crate::message::ValueTable>::VARIANTS {
        assert_eq!(FaultCode::try_from(*f as u8), Ok(*f));
    }
    assert_eq!(NodeState::try_from(5), Err(5));
    assert_eq!(FaultCode::try_from(7), Err(7));
    assert_eq!(FaultCode::try_from(200), Err(200));
}
