#![allow(missing_docs)] // criterion_group! generates undocumented items
//! Benchmarks of the physics and the theory engine.
//!
//! `cargo bench -p ifoc-theory --bench theory` — one RK4 plant step, the whole Fig. 1 fold locus at
//! 10 000 κ values, and a complete `rig predict` analysis.

use criterion::{criterion_group, criterion_main, Criterion};
use ifoc_controller::DriveSettings;
use ifoc_plant::{rk4_step, MotorInputs, MotorParams, MotorState, Rk4Map};
use ifoc_theory::{fold_loads, predict, ClosedLoop};
use std::hint::black_box;

fn rk4(c: &mut Criterion) {
    let p = MotorParams::PAPER_1CV;
    let u = MotorInputs {
        u1: 9.8,
        u2: 4.0,
        u3: 0.7,
    };
    let x = MotorState {
        x1: 0.1,
        x2: 0.45,
        w: 100.0,
    };
    c.bench_function("plant_rk4_step", |b| {
        b.iter(|| {
            rk4_step(
                black_box(&p),
                black_box(&x),
                black_box(&u),
                black_box(1.0),
                1e-4,
            )
        })
    });
    // The same step as the affine map the plant node uses between input changes.
    let map = Rk4Map::new(&p, &u, 1e-4);
    c.bench_function("plant_rk4_map_apply", |b| {
        b.iter(|| black_box(&map).apply(black_box(&x), black_box(1.0)))
    });
    c.bench_function("plant_rk4_map_build", |b| {
        b.iter(|| Rk4Map::new(black_box(&p), black_box(&u), 1e-4))
    });
}

fn fig1(c: &mut Criterion) {
    c.bench_function("fig1_locus_10000_kappa", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for i in 0..10_000 {
                let kappa = 3.0 + 1e-9 + 97.0 * i as f64 / 9_999.0;
                if let Some((lo, hi)) = fold_loads(black_box(kappa)) {
                    acc += lo + hi;
                }
            }
            acc
        })
    });
}

fn full_prediction(c: &mut Criterion) {
    let cl = ClosedLoop {
        motor: MotorParams::PAPER_1CV,
        drive: DriveSettings::DEFAULT,
        w_ref: 100.0,
        kappa: 4.0,
    };
    c.bench_function("predict_kappa4", |b| {
        b.iter(|| predict(black_box(&cl), 2.5, 10.0).unwrap())
    });
}

criterion_group!(benches, rk4, fig1, full_prediction);
criterion_main!(benches);
