//! One controller evaluation (exact derivatives) and one 1 ms step of the reference plant, and the
//! numerical-differentiation mode for comparison. Goal: the controller within 2 µs (1/1000 of its
//! 1 ms period).

use criterion::{criterion_group, criterion_main, Criterion};
use flexjoint::control::{Controller, ControllerParams, Inputs, NumericalController};
use flexjoint::plant::{PlantParams, ReferencePlant};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let controller = Controller::new(ControllerParams::default()).unwrap();
    let x = Inputs {
        theta: [0.3, 1.4],
        dtheta: [0.2, -0.4],
        theta_m: [0.32, 1.35],
        dtheta_m: [0.5, -1.0],
        f: [1.0, 0.5],
        df: [3.0, -2.0],
    };
    c.bench_function("controller evaluate (exact derivatives)", |b| {
        b.iter(|| controller.evaluate(black_box(1.2), black_box(&x)).unwrap())
    });
    let mut numerical = NumericalController::new(ControllerParams::default(), 0.002).unwrap();
    c.bench_function("controller step (numerical mode)", |b| {
        b.iter(|| numerical.step(black_box(1.2), black_box(&x), 1e-3).unwrap())
    });
    let mut plant = ReferencePlant::new(PlantParams::default()).unwrap();
    c.bench_function("reference plant 1 ms step (RK4, default substeps)", |b| {
        b.iter(|| plant.step(black_box([0.1, 0.01]), black_box([0.0; 2]), 1e-3))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
