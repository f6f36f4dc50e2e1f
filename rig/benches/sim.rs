#![allow(missing_docs)] // criterion_group! generates undocumented items
//! The in-process engine on the paper's Fig. 4 scenario (47 s simulated; plant RK4 at 10 kHz,
//! control and feedback at 1 kHz, CAN codec and E2E in the loop). Criterion reports the wall time
//! of one whole run; simulated seconds per wall second = 47 s / that time.
//!
//! `cargo bench -p ifoc-rig --bench sim`

use criterion::{criterion_group, criterion_main, Criterion};
use ifoc_rig::experiment::scenario::Scenario;
use ifoc_rig::experiment::sim::{simulate, SimOptions};
use std::hint::black_box;
use std::path::Path;

fn fig4(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml");
    let s = Scenario::from_file(&path).expect("scenario");
    let mut g = c.benchmark_group("sim_fig4_47s");
    g.sample_size(20);
    g.bench_function("trace_discarded", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            simulate(black_box(&s), &SimOptions { decimation: 10 }, |r| {
                acc += r.w
            });
            acc
        })
    });
    g.bench_function("trace_kept_1khz", |b| {
        b.iter(|| {
            let mut rows = Vec::with_capacity(47_002);
            simulate(black_box(&s), &SimOptions { decimation: 10 }, |r| {
                rows.push(*r)
            });
            rows.len()
        })
    });
    g.finish();
}

criterion_group!(benches, fig4);
criterion_main!(benches);
