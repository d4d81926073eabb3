//! The Rapier plant against the exact reference plant (issue 4): replayed torques, energy of the
//! free arm, the wall and its force sensor, and snapshot/restore. Run in release:
//! `cargo test --release --test plant`.

use flexjoint::closed_loop::replay::{paper_experiment, paper_samples, replay, ReplayReport};
use flexjoint::closed_loop::{self, LoopConfig, Sample};
use flexjoint::control::{Controller, ControllerParams, CosineLine, Inputs};
use flexjoint::model::{Mat2, Vec2};
use flexjoint::plant::{ArmState, PlantParams, RapierPlant, Wall};
use std::sync::OnceLock;

const H: f64 = 1e-3;

fn samples() -> &'static [Sample] {
    static CELL: OnceLock<Vec<Sample>> = OnceLock::new();
    CELL.get_or_init(|| paper_samples().expect("the reference loop runs"))
}

fn replay_at(substeps: u32) -> ReplayReport {
    let params = PlantParams {
        substeps,
        ..paper_experiment().plant
    };
    replay(params, samples(), H).expect("valid plant")
}

#[test]
fn replayed_torques_track_the_reference_at_the_default_substeps() {
    let r = replay_at(PlantParams::default().substeps);
    println!("{r:?}");
    assert!(r.max_theta <= 5e-4, "max |Δθ| = {:.3e} rad", r.max_theta);
    assert!(
        r.max_deflection <= 1e-4,
        "max |Δ(θ_M − θ)| = {:.3e} rad",
        r.max_deflection
    );
}

#[test]
fn replay_error_falls_as_substeps_grow() {
    let reports: Vec<ReplayReport> = [2, 4, 8, 16].map(replay_at).to_vec();
    for r in &reports {
        println!(
            "substeps {:3}: max |Δθ| {:.3e} rad, max |Δ(θ_M − θ)| {:.3e} rad",
            r.substeps, r.max_theta, r.max_deflection
        );
    }
    for w in reports.windows(2) {
        // Rapier's semi-implicit Coriolis terms keep the link angles first order (the springs
        // alone are second order): doubling the substeps about halves the error.
        assert!(
            w[1].max_theta < 0.6 * w[0].max_theta,
            "Δθ did not fall from {} to {} substeps: {:.3e} → {:.3e}",
            w[0].substeps,
            w[1].substeps,
            w[0].max_theta,
            w[1].max_theta
        );
        assert!(
            w[1].max_deflection < 0.6 * w[0].max_deflection,
            "Δ(θ_M − θ) did not fall from {} to {} substeps",
            w[0].substeps,
            w[1].substeps
        );
    }
}

#[test]
fn motor_friction_matches_the_reference() {
    // The fitted motor viscous friction of docs/control-law.md ("Defaults"; unmodelled by the law)
    // on both plants: the reference loop with it, its torques replayed into the Rapier plant.
    let plant = PlantParams {
        b_m: [4.0, 1.5],
        ..PlantParams::default()
    };
    let cfg = LoopConfig {
        plant,
        ..paper_experiment()
    };
    let samples = closed_loop::run(&cfg).expect("reference loop");
    let r = replay(plant, &samples, H).expect("valid plant");
    println!("{r:?}");
    assert!(r.max_theta <= 5e-4, "max |Δθ| = {:.3e} rad", r.max_theta);
    assert!(
        r.max_deflection <= 1e-4,
        "max |Δ(θ_M − θ)| = {:.3e}",
        r.max_deflection
    );
    // Without friction in the Rapier plant the same torques end elsewhere: friction is applied.
    let frictionless = replay(PlantParams::default(), &samples, H).expect("valid plant");
    assert!(frictionless.max_theta > 10.0 * r.max_theta);
}

/// A free oscillation: deflected springs, moving links, no torque, 5 s.
fn free_oscillation(params: PlantParams) -> (f64, Vec<f64>) {
    let mut plant = RapierPlant::new(params).expect("valid plant");
    let q = params.theta_0;
    plant.set_state(&ArmState {
        q,
        qd: [0.5, -0.8],
        theta_m: [q[0] + 0.15, q[1] - 0.2],
        dtheta_m: [0.0, 1.0],
    });
    let e0 = plant.energy();
    let energies = (0..5000)
        .map(|_| {
            plant.step([0.0; 2], [0.0; 2], H);
            plant.energy()
        })
        .collect();
    (e0, energies)
}

/// Largest relative excess of the energy over its start, and the relative change after 5 s.
fn energy_excess_and_change(params: PlantParams) -> (f64, f64) {
    let (e0, e) = free_oscillation(params);
    let max = e.iter().copied().fold(f64::MIN, f64::max);
    let last = *e.last().expect("energies");
    // No drift: the last second never rises above the first.
    let first_second = e[..1000].iter().copied().fold(f64::MIN, f64::max);
    let last_second = e[4000..].iter().copied().fold(f64::MIN, f64::max);
    assert!(
        last_second <= first_second * (1.0 + 1e-6),
        "energy drifts up: {first_second} in the first second, {last_second} in the last"
    );
    (max / e0 - 1.0, last / e0 - 1.0)
}

fn check_energy(params: PlantParams) {
    let (excess, change) = energy_excess_and_change(params);
    println!(
        "substeps {}: max excess {excess:+.2e}, after 5 s {change:+.2e}",
        params.substeps
    );
    // The leapfrog conserves a nearby ("shadow") energy exactly; the model energy of the reported
    // state only wobbles around it by the splitting's O((ω dt)²), and never drifts: no growth
    // beyond that bound, nothing like the ×1000 that torques held across Rapier's internal
    // substeps inject, and a loss far below 0.1 % over 5 s.
    assert!(excess <= 5e-5, "energy grew by {excess:.2e}");
    assert!(change >= -1e-3, "lost more than 0.1 %: {change:.2e}");
    // The wobble is the splitting's: twice the substeps, a quarter of it (ask for a third).
    let (finer, _) = energy_excess_and_change(PlantParams {
        substeps: 2 * params.substeps,
        ..params
    });
    assert!(
        finer <= excess / 3.0,
        "wobble {excess:.2e} → {finer:.2e} at twice the substeps"
    );
}

#[test]
fn free_oscillation_keeps_its_energy() {
    check_energy(PlantParams::default());
}

#[test]
fn free_oscillation_of_the_complete_model_keeps_its_energy() {
    check_energy(PlantParams {
        rotor2_on_link1: true,
        ..PlantParams::default()
    });
}

#[test]
fn the_complete_model_differs_from_the_reduced_one() {
    // Rotor 2 on link 1 couples its spin to link 1's: the same torques move the arm otherwise.
    let reduced = replay_at(PlantParams::default().substeps);
    let complete = replay(
        PlantParams {
            rotor2_on_link1: true,
            ..paper_experiment().plant
        },
        samples(),
        H,
    )
    .expect("valid plant");
    assert!(complete.max_theta > 10.0 * reduced.max_theta.max(1e-4));
}

fn wall_params() -> PlantParams {
    PlantParams {
        wall: Some(Wall::default()),
        ..PlantParams::default()
    }
}

/// Time, tip position and sensor force at one communication point.
type TraceRow = (f64, [f64; 2], [f64; 2]);

/// The paper's controller closed around the Rapier plant at 1 ms (direct feedthrough): its path
/// (x from 0.343 to 0.15 m) runs into the default wall at x = 0.25 m; held after t_f = 5 s.
fn press_into_the_wall(duration: f64) -> (RapierPlant, Vec<TraceRow>) {
    let controller = Controller::new(paper_numbers()).expect("valid controller");
    let mut plant = RapierPlant::new(wall_params()).expect("valid plant");
    let mut trace = Vec::new();
    for k in 0..(duration / H).round() as usize {
        let t = k as f64 * H;
        let x = plant.state();
        let f = plant.sensor_force([0.0; 2]);
        let inputs = Inputs {
            theta: x.q,
            dtheta: x.qd,
            theta_m: x.theta_m,
            dtheta_m: x.dtheta_m,
            f,
            df: [0.0; 2],
        };
        let u = controller.evaluate(t, &inputs).expect("finite torques").u;
        trace.push((t, plant.tip(), f));
        plant.step(u, [0.0; 2], H);
    }
    (plant, trace)
}

#[test]
fn the_wall_force_is_zero_out_of_contact_and_balances_the_springs_in_a_static_press() {
    let (plant, trace) = press_into_the_wall(9.0);
    let wall = Wall::default();
    // Out of contact the sensor reads exactly zero; in contact it pushes the robot out (+x).
    let mut touched = false;
    for (t, p, f) in &trace {
        if wall.depth(*p) < -1e-3 {
            assert_eq!(*f, [0.0; 2], "force {f:?} out of contact at t = {t}");
        }
        touched |= f[0] > 0.0;
    }
    assert!(touched, "the tip never reached the wall");

    // At rest: the link side of eq. 1 is K(θ_M − q) + Jᵀ F = 0, so F = −J⁻ᵀ K (θ_M − q).
    let x = plant.state();
    let arm = plant.params().arm;
    let f = plant.sensor_force([0.0; 2]);
    let tau = Vec2([
        arm.k[0] * (x.theta_m[0] - x.q[0]),
        arm.k[1] * (x.theta_m[1] - x.q[1]),
    ]);
    let jt: Mat2<f64> = arm.jacobian(&Vec2(x.q)).transpose();
    let expected = jt.solve(&(-tau)).0;
    let norm = expected[0].hypot(expected[1]);
    println!("static press: F = {f:?}, −J⁻ᵀK(θ_M − θ) = {expected:?}");
    assert!(norm > 1.0, "not pressing: {expected:?}");
    for i in 0..2 {
        assert!(
            (f[i] - expected[i]).abs() <= 0.01 * norm,
            "F = {f:?}, −J⁻ᵀK(θ_M − θ) = {expected:?}"
        );
    }
}

#[test]
fn a_tip_driven_into_the_wall_stops_at_the_depth_its_stiffness_predicts() {
    let (plant, _) = press_into_the_wall(9.0);
    let wall = Wall::default();
    let depth = wall.depth(plant.tip());
    let reported = plant.contact_depth().expect("in contact");
    // The impedance K_d ΔP = F (docs/control-law.md (10)) in series with the wall k d = F along x,
    // the planned point x_d = 0.15 m behind the wall plane x = 0.25 m.
    let k_d = ControllerParams::default().gains.k_d[0];
    let x_d = CosineLine::default().p_f[0];
    let predicted = k_d * (wall.point[0] - x_d) / (wall.k + k_d);
    let f = plant.sensor_force([0.0; 2]);
    println!(
        "depth {depth:.6} m (narrow phase {reported:.6}), predicted {predicted:.6} m, F {f:?}"
    );
    assert!(
        (reported - depth).abs() <= 1e-9,
        "narrow phase {reported} vs geometry {depth}"
    );
    assert!((depth - predicted).abs() <= 0.01 * predicted);
    assert!((f[0] - wall.k * depth).abs() <= 0.01 * f[0]);
}

#[test]
fn the_reference_and_the_rapier_plant_press_alike() {
    // The same experiment on the exact reference loop: the same final tip, within 0.1 mm.
    let cfg = LoopConfig {
        plant: wall_params(),
        duration: 9.0,
        ..LoopConfig::default()
    };
    let samples = closed_loop::run(&cfg).expect("reference loop");
    let last = samples.last().expect("samples");
    let (plant, _) = press_into_the_wall(9.0);
    let p_ref = last.outputs.p;
    let p = plant.tip();
    assert!(
        (p[0] - p_ref[0]).hypot(p[1] - p_ref[1]) < 1e-4,
        "{p:?} vs {p_ref:?}"
    );
}

#[test]
fn snapshot_and_restore_are_exact() {
    let controller = Controller::new(paper_numbers()).expect("valid controller");
    let drive = |plant: &mut RapierPlant, from: usize, n: usize| -> Vec<[f64; 12]> {
        (from..from + n)
            .map(|k| {
                let t = k as f64 * H;
                let x = plant.state();
                let f = plant.sensor_force([0.5, 0.0]);
                let inputs = Inputs {
                    theta: x.q,
                    dtheta: x.qd,
                    theta_m: x.theta_m,
                    dtheta_m: x.dtheta_m,
                    f,
                    df: [0.0; 2],
                };
                let u = controller.evaluate(t, &inputs).expect("finite").u;
                plant.step(u, [0.5, 0.0], H);
                let x = plant.state();
                let f = plant.sensor_force([0.5, 0.0]);
                [
                    x.q[0],
                    x.q[1],
                    x.qd[0],
                    x.qd[1],
                    x.theta_m[0],
                    x.theta_m[1],
                    x.dtheta_m[0],
                    x.dtheta_m[1],
                    f[0],
                    f[1],
                    plant.tip()[0],
                    plant.time(),
                ]
            })
            .collect()
    };
    let mut plant = RapierPlant::new(wall_params()).expect("valid plant");
    // Into contact (the wall is reached near t = 2.4 s), then snapshot.
    drive(&mut plant, 0, 3000);
    let saved = plant.save_state();
    let ahead = drive(&mut plant, 3000, 500);
    assert!(
        ahead.iter().any(|r| r[8] != 0.5),
        "the run must touch the wall"
    );

    // Back in the same plant, and in a fresh one.
    plant.restore_state(&saved).expect("restore");
    assert_eq!(drive(&mut plant, 3000, 500), ahead);
    let mut fresh = RapierPlant::new(wall_params()).expect("valid plant");
    fresh.restore_state(&saved).expect("restore");
    assert_eq!(drive(&mut fresh, 3000, 500), ahead);

    // A state of other parameters is refused.
    let mut other = RapierPlant::new(PlantParams::default()).expect("valid plant");
    assert!(other.restore_state(&saved).is_err());
    assert!(other.restore_state(b"not a state").is_err());
}

#[test]
fn rotors_keep_counting_past_a_turn() {
    // Constant torques spin the arm through several turns: the angles stay continuous (a body's
    // rotation alone only knows them modulo 2π) and follow the reference.
    let params = PlantParams::default();
    let mut reference = flexjoint::plant::ReferencePlant::new(params).expect("valid plant");
    let mut plant = RapierPlant::new(params).expect("valid plant");
    let u = [0.6, 0.08];
    for _ in 0..3000 {
        reference.step(u, [0.0; 2], H);
        plant.step(u, [0.0; 2], H);
    }
    let (r, x) = (reference.state(), plant.state());
    println!(
        "after 3 s: θ_M = {:?}, reference {:?}",
        x.theta_m, r.theta_m
    );
    assert!(x.theta_m[0] > std::f64::consts::TAU, "{:?}", x.theta_m);
    for i in 0..2 {
        assert!((x.theta_m[i] - r.theta_m[i]).abs() < 1e-3 * r.theta_m[i].abs().max(1.0));
        assert!((x.q[i] - r.q[i]).abs() < 1e-3 * r.q[i].abs().max(1.0));
    }
}

#[test]
fn starts_at_rest_in_its_initial_pose() {
    let theta_0 = [0.3, 1.2];
    let plant = RapierPlant::new(PlantParams {
        theta_0,
        ..PlantParams::default()
    })
    .expect("valid plant");
    assert_eq!(plant.state(), ArmState::at_rest(theta_0));
    let arm = plant.params().arm;
    let p = arm.tip(&Vec2(theta_0)).0;
    let tip = plant.tip();
    assert!((tip[0] - p[0]).abs() < 1e-12 && (tip[1] - p[1]).abs() < 1e-12);
    assert!(RapierPlant::new(PlantParams {
        substeps: 0,
        ..PlantParams::default()
    })
    .is_err());
}

/// The law with the paper's torque limits (25 N.m), as before the drives' limits became the
/// controller's default: these experiments are about the plant and the link, not the drives.
fn paper_numbers() -> ControllerParams {
    ControllerParams {
        u_max: flexjoint::control::PAPER_U_MAX,
        ..ControllerParams::default()
    }
}
