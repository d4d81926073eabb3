//! One 1 ms communication step of the Rapier plant at the default substeps, with and without the
//! wall in contact; then the tables of accuracy against cost (replays against the exact
//! reference, issues 4 and 17): the paper loop and the wall case against substeps, with the
//! observed order, and steps of 1 s and 10 s against the same span in 1 ms steps (issue 12).
//! Goal: at least 25 times faster than real time (40 µs per 1 ms step). `cargo bench --bench
//! plant_step`. To compare with the plant of another commit, run this bench there and here back
//! to back: only figures measured in one sitting compare.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use flexjoint::closed_loop::replay::{paper_experiment, paper_samples, replay, ReplayReport};
use flexjoint::closed_loop::{self, LoopConfig, Sample};
use flexjoint::control::{Controller, ControllerParams, Inputs};
use flexjoint::plant::{ArmState, PlantParams, RapierPlant, Wall};
use std::hint::black_box;
use std::time::Instant;

const H: f64 = 1e-3;
/// Timed runs of every replay, taken round-robin so that a busy spell of the machine spreads
/// over all rows; the fastest counts (each run's cost is its undisturbed mean step,
/// `flexjoint::closed_loop::replay::undisturbed_mean`).
const RUNS: usize = 7;

fn wall_params() -> PlantParams {
    PlantParams {
        wall: Some(Wall::default()),
        ..PlantParams::default()
    }
}

/// Replays of `samples` into the plant at each of `substeps`, best of [`RUNS`] each.
fn replays(base: PlantParams, samples: &[Sample], substeps: &[u32]) -> Vec<ReplayReport> {
    let mut best: Vec<Option<ReplayReport>> = vec![None; substeps.len()];
    for _ in 0..RUNS {
        for (b, &n) in best.iter_mut().zip(substeps) {
            let params = PlantParams {
                substeps: n,
                ..base
            };
            let r = replay(params, samples, H).expect("valid plant");
            if b.is_none_or(|b| r.undisturbed < b.undisturbed) {
                *b = Some(r);
            }
        }
    }
    best.into_iter().map(|r| r.expect("runs")).collect()
}

fn order(coarse: f64, fine: f64) -> String {
    format!("{:.2}", (coarse / fine).log2())
}

fn print_table(title: &str, reports: &[ReplayReport], force: bool) {
    println!();
    println!("{title}");
    println!(
        "{:>9} {:>12} {:>6} {:>17} {:>6} {:>14} {:>12} {:>10} {:>11} {:>14}",
        "substeps",
        "max|Δθ| rad",
        "order",
        "max|Δ(θ_M−θ)| rad",
        "order",
        "max|Δθ̇| rad/s",
        if force { "max|ΔF| N" } else { "" },
        "µs / 1 ms",
        "× real time",
        "µs, all steps"
    );
    for (k, r) in reports.iter().enumerate() {
        let (o1, o2) = match k.checked_sub(1).map(|j| &reports[j]) {
            Some(p) if p.substeps * 2 == r.substeps => (
                order(p.max_theta, r.max_theta),
                order(p.max_deflection, r.max_deflection),
            ),
            _ => (String::new(), String::new()),
        };
        let mark = if r.substeps == PlantParams::default().substeps {
            "  (default)"
        } else {
            ""
        };
        let f = if force {
            format!("{:.3e}", r.max_force)
        } else {
            String::new()
        };
        println!(
            "{:>9} {:>12.3e} {:>6} {:>17.3e} {:>6} {:>14.3e} {:>12} {:>10.2} {:>11.1} {:>14.2}{mark}",
            r.substeps,
            r.max_theta,
            o1,
            r.max_deflection,
            o2,
            r.max_dtheta,
            f,
            r.undisturbed * 1e6,
            H / r.undisturbed,
            r.per_step() * 1e6
        );
    }
}

/// One step of `span` against `span / 1 ms` steps, both from `start` with u and F_ext held:
/// the largest state difference, and the cost of each per simulated millisecond (wall clock of
/// the whole span, best of 3: on a busy machine, preemptions included).
fn long_step(params: PlantParams, start: &ArmState, u: [f64; 2], span: f64) -> (f64, f64, f64) {
    let run = |h: f64| {
        let mut best = (f64::INFINITY, ArmState::default());
        for _ in 0..3 {
            let mut plant = RapierPlant::new(params).expect("valid plant");
            plant.set_state(start);
            let t0 = Instant::now();
            for _ in 0..(span / h).round() as usize {
                plant.try_step(u, [0.0; 2], h).expect("a step");
            }
            let s = t0.elapsed().as_secs_f64();
            if s < best.0 {
                best = (s, plant.state());
            }
        }
        best
    };
    let ((t_long, long), (t_short, short)) = (run(span), run(H));
    let (a, b) = (long.to_array(), short.to_array());
    let d = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let per_ms = |t: f64| t / (span / H) * 1e6;
    (d, per_ms(t_long), per_ms(t_short))
}

fn bench(c: &mut Criterion) {
    let samples = paper_samples().expect("the reference loop runs");
    // A mid-run state: the replay's first 2.5 s (moving, pushed).
    let mut plant = RapierPlant::new(PlantParams::default()).expect("valid plant");
    for s in &samples[..2500] {
        plant.step(s.applied, s.f_ext, H);
    }
    let mid = plant.state();
    let u = samples[2500].applied;
    c.bench_function("rapier plant 1 ms step (default substeps)", |b| {
        b.iter(|| plant.step(black_box(u), black_box([0.0; 2]), H))
    });

    // Pressed into the wall: the paper's controller drives the tip into the default wall
    // (x = 0.25 m) for 4 s; every timed step starts again from that snapshot.
    let controller = Controller::new(ControllerParams::default()).expect("valid controller");
    let mut pressed = RapierPlant::new(wall_params()).expect("valid plant");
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
                    let mut p = RapierPlant::new(wall_params()).expect("valid plant");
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

    print_table(
        "replay of the paper loop's torques (5 s, 1 ms): Rapier plant (RK4 on Rapier's \
         accelerations) against the exact reference",
        &replays(paper_experiment().plant, &samples, &[1, 2, 4, 8]),
        false,
    );

    // The paper loop without its push, closed on the reference with the default wall: one
    // touch-down at t = 2.44 s, then pressed up to 3.4 N.
    let wall_loop = closed_loop::run(&LoopConfig {
        plant: wall_params(),
        ..LoopConfig::default()
    })
    .expect("the reference loop runs");
    print_table(
        "replay of the wall case (paper loop without push, default wall; reference with the \
         contact switches located)",
        &replays(wall_params(), &wall_loop, &[1, 2, 4]),
        true,
    );

    println!();
    println!("long steps, u and F_ext held: one step of the span against 1 ms steps");
    println!(
        "{:>28} {:>8} {:>14} {:>22} {:>22}",
        "from", "span s", "max |Δx|", "µs / ms, one step", "µs / ms, 1 ms steps"
    );
    let rest = ArmState::at_rest(PlantParams::default().theta_0);
    for (name, params, start, u) in [
        (
            "paper replay at 2.5 s, u=0",
            PlantParams::default(),
            mid,
            [0.0; 2],
        ),
        (
            "paper replay at 2.5 s",
            PlantParams::default(),
            mid,
            [0.3, -0.05],
        ),
        (
            "rest, pushed into the wall",
            wall_params(),
            rest,
            [0.6, 0.0],
        ),
    ] {
        for span in [1.0, 10.0] {
            let (d, long, short) = long_step(params, &start, u, span);
            println!("{name:>28} {span:>8} {d:>14.3e} {long:>22.2} {short:>22.2}");
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
