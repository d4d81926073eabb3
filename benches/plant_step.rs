//! One 1 ms communication step of the Rapier plant at the default substeps, with and without the
//! wall in contact; then the table of accuracy (replay against the exact reference, issue 4)
//! versus substeps and cost. Goal: at least 25 times faster than real time (40 µs per 1 ms step)
//! at the default accuracy. `cargo bench --bench plant_step`.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use flexjoint::closed_loop::replay::{paper_experiment, paper_samples, replay};
use flexjoint::control::{Controller, ControllerParams, Inputs};
use flexjoint::plant::{PlantParams, RapierPlant, Wall};
use std::hint::black_box;

const H: f64 = 1e-3;

fn bench(c: &mut Criterion) {
    let samples = paper_samples().expect("the reference loop runs");
    // A mid-run state: the replay's first 2.5 s (moving, pushed).
    let mut plant = RapierPlant::new(PlantParams::default()).expect("valid plant");
    for s in &samples[..2500] {
        plant.step(s.applied, s.f_ext, H);
    }
    let u = samples[2500].applied;
    c.bench_function("rapier plant 1 ms step (default substeps)", |b| {
        b.iter(|| plant.step(black_box(u), black_box([0.0; 2]), H))
    });

    // Pressed into the wall: the paper's controller drives the tip into the default wall
    // (x = 0.25 m) for 4 s; every timed step starts again from that snapshot.
    let wall_params = PlantParams {
        wall: Some(Wall::default()),
        ..PlantParams::default()
    };
    let controller = Controller::new(ControllerParams::default()).expect("valid controller");
    let mut pressed = RapierPlant::new(wall_params).expect("valid plant");
    let mut u = [0.0; 2];
    for k in 0..4000 {
        let x = pressed.state();
        let inputs = Inputs {
            theta: x.q,
            dtheta: x.qd,
            theta_m: x.theta_m,
            dtheta_m: x.dtheta_m,
            f: pressed.sensor_force([0.0; 2]),
            df: [0.0; 2],
        };
        u = controller
            .evaluate(k as f64 * H, &inputs)
            .expect("finite")
            .u;
        pressed.step(u, [0.0; 2], H);
    }
    assert!(
        pressed.contact_force()[0] > 1.0,
        "the tip must press on the wall"
    );
    let snapshot = pressed.save_state();
    c.bench_function(
        "rapier plant 1 ms step (default substeps, pressing on the wall)",
        |b| {
            b.iter_batched(
                || {
                    let mut p = RapierPlant::new(wall_params).expect("valid plant");
                    p.restore_state(&snapshot).expect("own snapshot");
                    p
                },
                |mut p| {
                    p.step(black_box(u), black_box([0.0; 2]), H);
                    p
                },
                BatchSize::SmallInput,
            )
        },
    );

    let params = paper_experiment().plant;
    println!();
    println!(
        "replay of the paper loop's torques (5 s, 1 ms): Rapier plant against the exact reference"
    );
    println!(
        "{:>9} {:>14} {:>18} {:>14} {:>12} {:>10}",
        "substeps",
        "max|Δθ| rad",
        "max|Δ(θ_M−θ)| rad",
        "max|Δθ̇| rad/s",
        "µs per step",
        "× real time"
    );
    for n in [1, 2, 3, 4, 5, 6, 8, 10, 16, 20] {
        // Best of three, so that the cost is the plant's, not the machine's neighbours'.
        let r = (0..3)
            .map(|_| {
                replay(
                    PlantParams {
                        substeps: n,
                        ..params
                    },
                    &samples,
                    H,
                )
                .expect("valid")
            })
            .min_by(|a, b| a.seconds.total_cmp(&b.seconds))
            .expect("three runs");
        let mark = if n == PlantParams::default().substeps {
            "  (default)"
        } else {
            ""
        };
        println!(
            "{:>9} {:>14.3e} {:>18.3e} {:>14.3e} {:>12.2} {:>10.1}{mark}",
            n,
            r.max_theta,
            r.max_deflection,
            r.max_dtheta,
            r.per_step() * 1e6,
            H / r.per_step()
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
