//! One controller evaluation (exact derivatives) and one 1 ms step of the reference plant, and the
//! numerical-differentiation mode for comparison. Goal: the controller within 2 µs (1/1000 of its
//! 1 ms period).
//!
//! The options for real signals, per 1 ms cycle as the FMU runs them (docs/control-law.md
//! (31)–(33)): the estimator's estimate and commit alone, the gain filter's, and a whole cycle of
//! the law on estimated rates beside the same law on measured ones. The sensor model's sample
//! (src/plant/sensor.rs) is the plant's cost, shown for the paper's robot.

use criterion::{criterion_group, criterion_main, Criterion};
use flexjoint::control::{
    Controller, ControllerParams, Estimator, EstimatorParams, GainFilter, Gains, Inputs,
    NumericalController,
};
use flexjoint::plant::sensor::Truth;
use flexjoint::plant::{PlantParams, ReferencePlant, Sensor, SensorParams};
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
    online(c, &controller, &x);
    let mut plant = ReferencePlant::new(PlantParams::default()).unwrap();
    c.bench_function("reference plant 1 ms step (RK4, default substeps)", |b| {
        b.iter(|| plant.step(black_box([0.1, 0.01]), black_box([0.0; 2]), 1e-3))
    });
}

/// The samples move by a few counts per cycle, as on the paper's path, so that the estimator
/// never sees a repeated input; t advances by 1 ms per iteration.
fn online(c: &mut Criterion, controller: &Controller, x: &Inputs) {
    let on = EstimatorParams {
        velocities: true,
        force_rate: true,
        ..EstimatorParams::default()
    };
    let moved = |k: u64| {
        let s = k as f64 * 1e-3;
        let mut y = *x;
        y.theta = [x.theta[0] + 0.2 * s, x.theta[1] - 0.1 * s];
        y.theta_m = [x.theta_m[0] + 0.2 * s, x.theta_m[1] - 0.1 * s];
        y.f = [x.f[0] + 0.01 * (s * 50.0).sin(), x.f[1]];
        (s, y)
    };
    let mut estimator = Estimator::new(on).unwrap();
    let mut k = 0u64;
    c.bench_function("estimator cycle (estimate + commit, 6 channels)", |b| {
        b.iter(|| {
            k += 1;
            let (t, y) = moved(k);
            let out = estimator.estimate(black_box(t), black_box(&y));
            estimator.commit(t, &y);
            out
        })
    });
    let mut filter = GainFilter::new(0.05).unwrap();
    let target = Gains {
        k_d: [100.0, 100.0],
        ..Gains::paper()
    };
    let mut k = 0u64;
    c.bench_function("gain filter cycle (current + commit)", |b| {
        b.iter(|| {
            k += 1;
            let t = k as f64 * 1e-3;
            let g = filter.current(black_box(t), black_box(&target));
            filter.commit(t, &target);
            g
        })
    });
    let mut law = controller.clone();
    let mut estimator = Estimator::new(on).unwrap();
    let mut filter = GainFilter::new(0.05).unwrap();
    let mut k = 0u64;
    c.bench_function("controller cycle with estimator and gain filter", |b| {
        b.iter(|| {
            k += 1;
            let (t, y) = moved(k);
            law.set_gains(filter.current(t, &target));
            let u = law.evaluate(black_box(t), &estimator.estimate(t, black_box(&y)));
            estimator.commit(t, &y);
            filter.commit(t, &target);
            u.unwrap()
        })
    });
    let mut k = 0u64;
    c.bench_function(
        "controller cycle on measured rates (the same inputs)",
        |b| {
            b.iter(|| {
                k += 1;
                let (t, y) = moved(k);
                controller.evaluate(black_box(t), black_box(&y)).unwrap()
            })
        },
    );
    let mut sensor =
        Sensor::new(SensorParams::paper_robot(), PlantParams::default().theta_0).unwrap();
    let mut k = 0u64;
    c.bench_function("sensor model sample (the paper's robot)", |b| {
        b.iter(|| {
            k += 1;
            let (t, y) = moved(k);
            let truth = Truth {
                state: flexjoint::plant::ArmState {
                    q: y.theta,
                    qd: y.dtheta,
                    theta_m: y.theta_m,
                    dtheta_m: y.dtheta_m,
                },
                f: y.f,
                df: y.df,
            };
            sensor.sample(black_box(t), black_box(&truth))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
