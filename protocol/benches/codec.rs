#![allow(missing_docs)]
//! Time to encode and decode one frame of the 1 kHz messages, and to stamp and check its E2E
//! fields. Run with `cargo bench -p ifoc-protocol --bench codec`.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use ifoc_protocol::{Codec, CurrentCommand, Message, MessageKind, SpeedFeedback};

fn codec(c: &mut Criterion) {
    let codec = Codec::new();
    let command = Message::CurrentCommand(CurrentCommand {
        slip: 2.345,
        i_d: 4.0,
        i_q: -1.234,
    });
    let feedback = Message::SpeedFeedback(SpeedFeedback {
        speed: 104.719_755,
        plant_time: 12.3456,
        cmd_echo: 5,
    });
    let command_frame = codec.encode(&command).frame;
    let feedback_frame = codec.encode(&feedback).frame;

    c.bench_function("encode CurrentCommand", |b| {
        b.iter(|| codec.encode(black_box(&command)))
    });
    c.bench_function("decode CurrentCommand", |b| {
        b.iter(|| codec.decode(black_box(&command_frame)))
    });
    c.bench_function("encode SpeedFeedback", |b| {
        b.iter(|| codec.encode(black_box(&feedback)))
    });
    c.bench_function("decode SpeedFeedback", |b| {
        b.iter(|| codec.decode(black_box(&feedback_frame)))
    });

    let mut tx = codec.sender(MessageKind::CurrentCommand);
    let mut rx = codec.receiver(MessageKind::CurrentCommand, 0.005);
    let mut now = 0.0;
    c.bench_function("encode+stamp+check+decode CurrentCommand", |b| {
        b.iter(|| {
            let mut out = codec.encode(black_box(&command));
            tx.stamp(&mut out.frame).ok();
            now += 0.001;
            let status = rx.check(&out.frame, now);
            (status, codec.decode(&out.frame))
        })
    });
}

criterion_group!(benches, codec);
criterion_main!(benches);
