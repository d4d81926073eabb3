//! The Rapier plant against the exact reference plant (issues 4, 12 and 17): replayed torques
//! with and without the wall, the order of the scheme, Rapier's accelerations against the model's
//! equations, energy of the free arm, steps of any length, the wall and its force sensor, and
//! snapshot/restore; the same replays through the plant FMU's C ABI. Run in release:
//! `cargo test --release --test plant`.
//!
//! The exact model is paper eq. 1–2 (docs/control-law.md, "Plant model"); its oracle is the
//! reference plant, RK4 at 0.2 ms with the wall's switches located, within 1e-11 rad of itself at
//! 40 steps per millisecond (checked here for the wall case).

use flexjoint::closed_loop::replay::{paper_experiment, paper_samples, replay, ReplayReport};
use flexjoint::closed_loop::{self, LoopConfig, Sample};
use flexjoint::control::{Controller, ControllerParams, CosineLine, Inputs};
use flexjoint::fmi::package;
use flexjoint::model::{ArmParams, Mat2, Vec2};
use flexjoint::plant::{ArmState, PlantParams, RapierPlant, ReferencePlant, StepError, Wall};
use flexjoint::runner::cosim::{plant_parameters, Slave};
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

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
fn replayed_torques_track_the_exact_model_at_the_default_substeps() {
    let r = replay_at(PlantParams::default().substeps);
    println!("{r:?}");
    // Measured: 9.0e-10 rad, 9.2e-10 rad, 6.3e-9 rad/s (the reference's own floor is 1e-11).
    assert!(r.max_theta <= 1e-8, "max |Δθ| = {:.3e} rad", r.max_theta);
    assert!(
        r.max_deflection <= 1e-8,
        "max |Δ(θ_M − θ)| = {:.3e} rad",
        r.max_deflection
    );
    assert!(r.max_dtheta <= 1e-7, "max |Δθ̇| = {:.3e}", r.max_dtheta);
}

#[test]
fn the_replay_error_is_fourth_order_in_the_step() {
    // Halving the step divides a fourth-order error by 16; ask for 11 (an order of 3.5). At 4
    // steps per millisecond the error (1e-11) is at the reference's own floor.
    let [r1, r2] = [1, 2].map(replay_at);
    let order = |a: f64, b: f64| (a / b).log2();
    println!(
        "substeps 1 → 2: Δθ {:.3e} → {:.3e} (order {:.2}), Δ(θ_M − θ) {:.3e} → {:.3e} (order {:.2})",
        r1.max_theta,
        r2.max_theta,
        order(r1.max_theta, r2.max_theta),
        r1.max_deflection,
        r2.max_deflection,
        order(r1.max_deflection, r2.max_deflection)
    );
    assert!(r2.max_theta * 11.0 <= r1.max_theta, "{r1:?} → {r2:?}");
    assert!(
        r2.max_deflection * 11.0 <= r1.max_deflection,
        "{r1:?} → {r2:?}"
    );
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
    assert!(r.max_theta <= 1e-8, "max |Δθ| = {:.3e} rad", r.max_theta);
    // The friction makes motor 2 a fast decay, b_m / I_M = 500 /s: at λh = 0.5 RK4's error on
    // the motor side is larger (measured 4.4e-8 rad; 2.8e-9 at 2 steps per millisecond).
    assert!(
        r.max_deflection <= 1e-7,
        "max |Δ(θ_M − θ)| = {:.3e}",
        r.max_deflection
    );
    // Without friction in the Rapier plant the same torques end elsewhere: friction is applied.
    let frictionless = replay(PlantParams::default(), &samples, H).expect("valid plant");
    assert!(frictionless.max_theta > 1e-3);
}

/// A deterministic stream of numbers in [lo, hi).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }
}

#[test]
fn rapiers_accelerations_are_the_models_equations() {
    // What RK4 integrates is Rapier's: its accelerations must be paper eq. 1–2, whatever Rapier
    // version computes them (a release that changed when or how `generalized_acceleration` is
    // computed, or the multibody's damping or armature, shows here). Gravity, friction, a push
    // and the wall's contact are all on.
    let params = PlantParams {
        arm: ArmParams {
            g: 9.81,
            ..ArmParams::default()
        },
        b_m: [0.7, 0.3],
        wall: Some(Wall::default()),
        ..PlantParams::default()
    };
    let arm = params.arm;
    let wall = Wall::default();
    let mut plant = RapierPlant::new(params).expect("valid plant");
    let mut rng = Lcg(17);
    let (mut worst, mut largest, mut in_contact) = (0.0_f64, 0.0_f64, 0);
    for k in 0..200 {
        // Half the states put the tip into the wall (x < 0.25 m): q1 about 0.5 rad there.
        let q1 = if k % 2 == 0 {
            rng.next(-1.0, 1.0)
        } else {
            rng.next(0.35, 0.6)
        };
        let s = ArmState {
            q: [q1, rng.next(1.2, 1.9)],
            qd: [rng.next(-2.0, 2.0), rng.next(-3.0, 3.0)],
            theta_m: [q1 + rng.next(-0.2, 0.2), rng.next(1.0, 2.1)],
            dtheta_m: [rng.next(-5.0, 5.0), rng.next(-5.0, 5.0)],
        };
        let u = [rng.next(-2.0, 2.0), rng.next(-0.8, 0.8)];
        let f_ext = [rng.next(-3.0, 3.0), rng.next(-3.0, 3.0)];
        plant.set_state(&s);
        let rate = plant.rate_at_state(u, f_ext);
        assert_eq!(plant.state(), s, "reading the rates leaves the state");
        let q = Vec2(s.q);
        let v = arm.jacobian(&q) * Vec2(s.qd);
        let fc = wall.force_at_depth(wall.depth(arm.tip(&q).0), v.0);
        in_contact += (fc != [0.0; 2]) as usize;
        let f = Vec2([fc[0] + f_ext[0], fc[1] + f_ext[1]]);
        let th = Vec2(s.theta_m);
        // Paper eq. 1 and 2 (with the plant's motor friction), as the reference evaluates them.
        let qdd = arm.link_acceleration(&q, &Vec2(s.qd), &th, &f).0;
        let thdd = arm
            .motor_acceleration(&q, &th, &Vec2(s.dtheta_m), &Vec2(u), params.b_m)
            .0;
        let expected = [s.qd, qdd, s.dtheta_m, thdd].concat();
        let got = rate.to_array();
        let got = [
            got[0], got[1], got[2], got[3], got[4], got[5], got[6], got[7],
        ];
        for (g, e) in got.iter().zip(&expected) {
            worst = worst.max((g - e).abs());
            largest = largest.max(e.abs());
        }
    }
    println!("200 states ({in_contact} in contact): max |Δẋ| {worst:.3e}, max |ẋ| {largest:.3e}");
    assert!(in_contact >= 50, "only {in_contact} states in contact");
    // Rapier's kinematics, mass matrix and forces without a physics step: round-off.
    assert!(
        worst <= 1e-10 * largest.max(1.0),
        "max |Δẋ| = {worst:e} (max |ẋ| = {largest:e})"
    );
}

/// A free oscillation: deflected springs, moving links, no torque, 5 s.
fn free_oscillation(params: PlantParams) -> (f64, Vec<f64>) {
    let mut plant = RapierPlant::new(params).expect("valid plant");
    plant.set_state(&moving_state(params.theta_0));
    let e0 = plant.energy();
    let energies = (0..5000)
        .map(|_| {
            plant.step([0.0; 2], [0.0; 2], H);
            plant.energy()
        })
        .collect();
    (e0, energies)
}

fn moving_state(q: [f64; 2]) -> ArmState {
    ArmState {
        q,
        qd: [0.5, -0.8],
        theta_m: [q[0] + 0.15, q[1] - 0.2],
        dtheta_m: [0.0, 1.0],
    }
}

/// The energy of the reported state may exceed its start by its own round-off: the sum of a
/// few terms of about e0, each within an ulp or two. 1e-14 · e0 is about 45 ulps of it.
const ENERGY_ROUNDOFF: f64 = 1e-14;

fn check_energy(params: PlantParams) {
    let (e0, e) = free_oscillation(params);
    let max = e.iter().copied().fold(f64::MIN, f64::max);
    let last = *e.last().expect("energies");
    let (excess, change) = (max / e0 - 1.0, last / e0 - 1.0);
    println!(
        "substeps {}: e0 {e0:.6} J, max excess {excess:+.2e}, after 5 s {change:+.2e}",
        params.substeps
    );
    // RK4 damps an undamped oscillation a little (|R(iωh)| < 1) and never pumps it: the energy
    // never rises above its start, and 5 s lose far less than the old leapfrog's wobble (1e-5).
    assert!(
        excess <= ENERGY_ROUNDOFF,
        "energy rose above its start by {excess:.2e}"
    );
    assert!(change >= -1e-6, "lost {change:.2e} of the energy in 5 s");
}

#[test]
fn free_oscillation_never_gains_energy() {
    check_energy(PlantParams::default());
}

#[test]
fn free_oscillation_of_the_complete_model_never_gains_energy() {
    check_energy(PlantParams {
        rotor2_on_link1: true,
        ..PlantParams::default()
    });
}

#[test]
fn the_complete_model_differs_from_the_reduced_one() {
    // Rotor 2 on link 1 couples its spin to link 1's: the same torques move the arm otherwise.
    let complete = replay(
        PlantParams {
            rotor2_on_link1: true,
            ..paper_experiment().plant
        },
        samples(),
        H,
    )
    .expect("valid plant");
    assert!(complete.max_theta > 1e-4, "{complete:?}");
}

fn wall_params() -> PlantParams {
    PlantParams {
        wall: Some(Wall::default()),
        ..PlantParams::default()
    }
}

/// The paper loop without its push, closed on the reference plant with the default wall: the
/// tip touches the wall once (t = 2.44 s) and is pressed up to 3.4 N.
fn wall_loop(substeps: u32) -> Vec<Sample> {
    let cfg = LoopConfig {
        plant: PlantParams {
            substeps,
            ..wall_params()
        },
        ..LoopConfig::default()
    };
    closed_loop::run(&cfg).expect("reference loop")
}

fn wall_samples() -> &'static [Sample] {
    static CELL: OnceLock<Vec<Sample>> = OnceLock::new();
    CELL.get_or_init(|| wall_loop(1))
}

#[test]
fn the_reference_is_exact_at_the_wall() {
    // The oracle of the wall case is converged: its default (RK4 at 0.2 ms, switches located)
    // against 40 steps per millisecond. Without the location it was 4.5e-6 rad off.
    let fine = wall_loop(40);
    let coarse = wall_samples();
    let (mut dq, mut df) = (0.0_f64, 0.0_f64);
    for (a, b) in coarse.iter().zip(&fine) {
        for i in 0..2 {
            dq = dq.max((a.inputs.theta[i] - b.inputs.theta[i]).abs());
            df = df.max((a.inputs.f[i] - b.inputs.f[i]).abs());
        }
    }
    let peak = coarse.iter().map(|s| s.inputs.f[0]).fold(0.0, f64::max);
    println!(
        "reference at 5 vs 40 steps per ms: Δθ {dq:.3e} rad, ΔF {df:.3e} N (peak {peak:.2} N)"
    );
    assert!(peak > 3.0, "the tip must press on the wall: {peak} N");
    assert!(dq <= 1e-10 && df <= 1e-8, "Δθ {dq:e} rad, ΔF {df:e} N");
}

#[test]
fn replayed_torques_into_the_wall_track_the_exact_model() {
    let r = replay(wall_params(), wall_samples(), H).expect("valid plant");
    println!("{r:?}");
    // Measured: 3.3e-10 rad and 9.2e-8 N; without the location, 1.2e-5 rad and 3.6e-3 N.
    assert!(r.max_theta <= 1e-8, "max |Δθ| = {:.3e} rad", r.max_theta);
    assert!(r.max_deflection <= 1e-8, "{r:?}");
    assert!(r.max_force <= 1e-6, "max |ΔF| = {:.3e} N", r.max_force);
}

/// A state 2.5 s into the paper replay: moving and pushed.
fn mid_replay_state() -> ArmState {
    let s = &samples()[2500].inputs;
    ArmState {
        q: s.theta,
        qd: s.dtheta,
        theta_m: s.theta_m,
        dtheta_m: s.dtheta_m,
    }
}

fn max_difference(a: &ArmState, b: &ArmState) -> f64 {
    let (a, b) = (a.to_array(), b.to_array());
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// The plant after `span` seconds of held u and F_ext, in steps of `h`, and the largest contact
/// force it reported at the communication points.
fn held_run(
    params: PlantParams,
    start: &ArmState,
    u: [f64; 2],
    span: f64,
    h: f64,
) -> (RapierPlant, f64) {
    let mut plant = RapierPlant::new(params).expect("valid plant");
    plant.set_state(start);
    // A push too, but where it would hold the tip off the wall.
    let f_ext = if params.wall.is_some() {
        [0.0; 2]
    } else {
        [0.5, -0.3]
    };
    let mut peak: f64 = 0.0;
    for _ in 0..(span / h).round() as usize {
        plant.try_step(u, f_ext, h).expect("a step");
        peak = peak.max(plant.contact_force()[0]);
    }
    (plant, peak)
}

#[test]
fn one_long_step_is_the_same_span_in_1_ms_steps() {
    // Issue 12: the internal step never exceeds 1 ms / substeps, whatever h. With u = 0 from a
    // moving state, one 1 s step once took the energy from 0.036 J to 4.6e4 J.
    let params = PlantParams::default();
    let start = mid_replay_state();
    for span in [1.0, 10.0] {
        for u in [[0.0; 2], [0.3, -0.05]] {
            let (long, _) = held_run(params, &start, u, span, span);
            let (short, _) = held_run(params, &start, u, span, H);
            let d = max_difference(&long.state(), &short.state());
            let mut reference = ReferencePlant::new(params).expect("valid plant");
            reference.set_state(start);
            reference.step(u, [0.5, -0.3], span);
            let dr = max_difference(&long.state(), reference.state());
            println!(
                "{span} s, u = {u:?}: one step vs 1 ms steps {d:.3e}, vs the reference {dr:.3e}"
            );
            // The same internal steps: equal to the bit, so both are as far from the exact model
            // as the plant is (that distance grows over 10 s of free oscillation, RK4's phase
            // error on motor 2's 36 rad/s: printed, not a property of the long step).
            assert_eq!(long.time(), span);
            assert!(d <= 1e-12, "{span} s in one step differs by {d:e}");
        }
    }
    // The same into the wall: from the wall case 40 ms before its touch-down, its torque held,
    // the tip lands on the wall within the step (and leaves it, and lands again).
    let s = &wall_samples()[2400];
    let start = ArmState {
        q: s.inputs.theta,
        qd: s.inputs.dtheta,
        theta_m: s.inputs.theta_m,
        dtheta_m: s.inputs.dtheta_m,
    };
    assert_eq!(s.inputs.f, [0.0; 2], "not yet in contact");
    let (long, _) = held_run(wall_params(), &start, s.applied, 1.0, 1.0);
    let (short, peak) = held_run(wall_params(), &start, s.applied, 1.0, H);
    let d = max_difference(&long.state(), &short.state());
    println!("1 s into the wall: one step vs 1 ms steps {d:.3e}; peak F {peak:.3} N on the way");
    assert!(peak > 0.5, "the tip must press on the wall: {peak} N");
    assert!(d <= 1e-12, "1 s into the wall in one step differs by {d:e}");
}

#[test]
fn a_long_free_step_keeps_the_energy() {
    let mut plant = RapierPlant::new(PlantParams::default()).expect("valid plant");
    plant.set_state(&moving_state(PlantParams::default().theta_0));
    let e0 = plant.energy();
    plant.try_step([0.0; 2], [0.0; 2], 1.0).expect("a 1 s step");
    let e1 = plant.energy();
    println!("one 1 s step, u = 0: {e0:.6} J → {e1:.6} J");
    assert!(e1 <= e0 * (1.0 + ENERGY_ROUNDOFF) && e1 >= e0 * (1.0 - 1e-6));
}

#[test]
fn a_step_that_cannot_be_taken_is_refused_and_leaves_the_plant() {
    let mut plant = RapierPlant::new(wall_params()).expect("valid plant");
    for _ in 0..100 {
        plant.try_step([0.3, 0.0], [0.0; 2], H).expect("a step");
    }
    let (before, t) = (plant.state(), plant.time());
    let snapshot = plant.save_state();
    let err = plant.try_step([1e308, 0.0], [0.0; 2], H).unwrap_err();
    assert!(matches!(err, StepError::NonFinite { .. }), "{err}");
    println!("{err}");
    let err = plant.try_step([f64::NAN, 0.0], [0.0; 2], H).unwrap_err();
    assert!(matches!(err, StepError::Inputs { .. }), "{err}");
    for h in [0.0, -1e-3, f64::INFINITY, f64::NAN] {
        assert!(matches!(
            plant.try_step([0.0; 2], [0.0; 2], h),
            Err(StepError::Length(_))
        ));
    }
    assert!(matches!(
        plant.try_step([0.0; 2], [0.0; 2], 1e6),
        Err(StepError::TooLong { .. })
    ));
    assert_eq!((plant.state(), plant.time()), (before, t));
    // And it goes on as if nothing had been asked.
    let mut twin = RapierPlant::new(wall_params()).expect("valid plant");
    twin.restore_state(&snapshot).expect("own snapshot");
    for _ in 0..50 {
        plant.try_step([0.3, 0.0], [0.0; 2], H).expect("a step");
        twin.try_step([0.3, 0.0], [0.0; 2], H).expect("a step");
    }
    let d = max_difference(&plant.state(), &twin.state());
    assert!(d <= 1e-15, "{d:e}");
}

#[test]
fn set_state_reads_the_contact_where_the_state_is() {
    // Teleported into the wall from far out: the narrow phase detects at the new pose, and the
    // plant takes the contact mode of that state.
    let mut plant = RapierPlant::new(wall_params()).expect("valid plant");
    let arm = ArmParams::default();
    let wall = Wall::default();
    let q = [0.45, 1.57];
    let depth = wall.depth(arm.tip(&Vec2(q)).0);
    assert!(depth > 0.0, "the pose must be inside the wall: {depth}");
    plant.set_state(&ArmState::at_rest(q));
    let reported = plant.contact_depth().expect("in contact");
    assert!((reported - depth).abs() <= 1e-12, "{reported} vs {depth}");
    assert!(plant.contact_force()[0] > 0.0);
}

// ---------------------------------------------------------------------------------------------
// The wall, its sensor, snapshots
// ---------------------------------------------------------------------------------------------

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
        // The contact's rate as the plant FMU's dF gives it (docs/control-law.md (30)), as the
        // reference loop does.
        let inputs = Inputs {
            theta: x.q,
            dtheta: x.qd,
            theta_m: x.theta_m,
            dtheta_m: x.dtheta_m,
            f,
            df: plant.sensor_force_rate([0.0; 2]),
        };
        let u = controller.evaluate(t, &inputs).expect("finite torques").u;
        trace.push((t, plant.tip(), f));
        plant.try_step(u, [0.0; 2], H).expect("a step");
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
        (reported - depth).abs() <= 1e-12,
        "narrow phase {reported} vs geometry {depth}"
    );
    assert!((depth - predicted).abs() <= 0.01 * predicted);
    assert!((f[0] - wall.k * depth).abs() <= 0.01 * f[0]);
}

#[test]
fn the_reference_and_the_rapier_plant_press_alike() {
    // The same experiment closed on the exact reference loop: the same final tip, now within a
    // nanometre (0.1 mm before the plant was fourth order).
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
    let d = (p[0] - p_ref[0]).hypot(p[1] - p_ref[1]);
    println!("final tip {p:?} vs {p_ref:?}: {d:.3e} m");
    assert!(d < 1e-9, "{p:?} vs {p_ref:?}");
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
                plant.try_step(u, [0.5, 0.0], H).expect("a step");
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
    let mut reference = ReferencePlant::new(params).expect("valid plant");
    let mut plant = RapierPlant::new(params).expect("valid plant");
    let u = [0.6, 0.08];
    for _ in 0..3000 {
        reference.step(u, [0.0; 2], H);
        plant.try_step(u, [0.0; 2], H).expect("a step");
    }
    let (r, x) = (reference.state(), plant.state());
    let d = max_difference(&x, r);
    println!(
        "after 3 s: θ_M = {:?}, reference {:?}; max difference {d:.3e}",
        x.theta_m, r.theta_m
    );
    assert!(x.theta_m[0] > std::f64::consts::TAU, "{:?}", x.theta_m);
    // Measured 8e-7 (a rate; the angles within 3e-8): spinning up accumulates RK4's phase error.
    assert!(d <= 1e-5, "{x:?} vs {r:?}");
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

// ---------------------------------------------------------------------------------------------
// Through the plant FMU's C ABI (FMI 2.0), as a co-simulation tool imports it
// ---------------------------------------------------------------------------------------------

/// Every log line of the process: (instance name, message). The fmi crate's C logger hands
/// the FMU's messages to the `log` facade, which lands here.
static LOGS: Mutex<Vec<(String, String)>> = Mutex::new(Vec::new());

struct Capture;
impl log::Log for Capture {
    fn enabled(&self, _: &log::Metadata) -> bool {
        true
    }
    fn log(&self, r: &log::Record) {
        LOGS.lock()
            .expect("log lock")
            .push((r.target().to_owned(), r.args().to_string()));
    }
    fn flush(&self) {}
}

/// The packaged plant FMU of this build, once per process.
fn plant_fmu() -> &'static PathBuf {
    static CELL: OnceLock<PathBuf> = OnceLock::new();
    CELL.get_or_init(|| {
        static CAPTURE: Capture = Capture;
        let _ = log::set_logger(&CAPTURE);
        log::set_max_level(log::LevelFilter::Trace);
        let dir = std::env::temp_dir().join(format!("flexjoint-plant-{}", std::process::id()));
        let lib = package::built_library().expect("the cdylib beside the test binary");
        package::write_fmu(&flexjoint::fmus::plant::ENTRY, &lib, &dir).expect("packaged")
    })
}

const STATE: [&str; 8] = [
    "theta[1]",
    "theta[2]",
    "dtheta[1]",
    "dtheta[2]",
    "theta_m[1]",
    "theta_m[2]",
    "dtheta_m[1]",
    "dtheta_m[2]",
];

fn fmu_instance(name: &str, params: &PlantParams) -> Slave {
    let mut fmu = Slave::load(plant_fmu(), name).expect("the plant FMU loads");
    // The FMU's own defaults, but the wall: as a tool that sets only what it changes.
    let mut set = vec![];
    if params.wall.is_some() {
        set = plant_parameters(params);
    }
    fmu.setup(&set, 20.0).expect("setup");
    fmu.exit_init().expect("initialized");
    fmu
}

/// Max |Δθ| and |ΔF| of the FMU replaying the samples' inputs against their reference state.
fn fmu_replay(name: &str, params: &PlantParams, samples: &[Sample]) -> (f64, f64) {
    let mut fmu = fmu_instance(name, params);
    let inputs = fmu
        .vrs(&["u[1]", "u[2]", "F_ext[1]", "F_ext[2]"])
        .expect("inputs");
    let outputs = fmu
        .vrs(&[STATE[0], STATE[1], "F[1]", "F[2]"])
        .expect("outputs");
    let (mut dq, mut df) = (0.0_f64, 0.0_f64);
    let mut y = [0.0; 4];
    for s in samples {
        let x = [s.applied[0], s.applied[1], s.f_ext[0], s.f_ext[1]];
        fmu.put(&inputs, &x, s.t).expect("set inputs");
        fmu.get(&outputs, &mut y, s.t).expect("get outputs");
        for i in 0..2 {
            dq = dq.max((y[i] - s.inputs.theta[i]).abs());
            df = df.max((y[2 + i] - s.inputs.f[i]).abs());
        }
        fmu.step(s.t, H).expect("a step");
    }
    fmu.terminate();
    (dq, df)
}

#[test]
fn the_plant_fmu_replays_the_paper_loop_at_the_exact_models_accuracy() {
    let (dq, df) = fmu_replay("replay", &PlantParams::default(), samples());
    println!("FMU, paper replay: max |Δθ| {dq:.3e} rad, max |ΔF| {df:.3e} N");
    assert!(dq <= 1e-8, "max |Δθ| = {dq:e} rad");
    assert!(df <= 1e-12, "the sensor is the push there: {df:e} N");
    let (dq, df) = fmu_replay("wall replay", &wall_params(), wall_samples());
    println!("FMU, wall replay: max |Δθ| {dq:.3e} rad, max |ΔF| {df:.3e} N");
    assert!(dq <= 1e-8, "max |Δθ| = {dq:e} rad");
    assert!(df <= 1e-6, "max |ΔF| = {df:e} N");
}

#[test]
fn the_plant_fmu_takes_a_10_s_step_as_10000_steps_of_1_ms() {
    let state = |fmu: &mut Slave, t: f64| {
        let vrs = fmu.vrs(&STATE).expect("state");
        let mut y = [0.0; 8];
        fmu.get(&vrs, &mut y, t).expect("get");
        y
    };
    let drive = |name: &str, h: f64| {
        let mut fmu = fmu_instance(name, &PlantParams::default());
        let u = fmu.vrs(&["u[1]", "u[2]"]).expect("u");
        fmu.put(&u, &[0.3, -0.05], 0.0).expect("set u");
        let n = (10.0 / h).round() as usize;
        for k in 0..n {
            fmu.step(k as f64 * h, h).expect("a step");
        }
        let y = state(&mut fmu, 10.0);
        fmu.terminate();
        y
    };
    let (long, short) = (drive("long", 10.0), drive("short", H));
    let d = long
        .iter()
        .zip(&short)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!("FMU: one 10 s step vs 10 000 steps of 1 ms: {d:.3e}");
    assert!(d <= 1e-12, "{long:?} vs {short:?}");
}

#[test]
fn the_plant_fmu_discards_a_step_it_cannot_take_and_logs_why() {
    let name = "beyond range";
    let mut fmu = fmu_instance(name, &PlantParams::default());
    let u = fmu.vrs(&["u[1]", "u[2]"]).expect("u");
    fmu.put(&u, &[1e308, 0.0], 0.0).expect("set u");
    let err = fmu.step(0.0, H).unwrap_err().to_string();
    println!("{err}");
    assert!(err.contains("Discard"), "{err}");
    let logs: Vec<String> = LOGS
        .lock()
        .expect("log lock")
        .iter()
        .filter(|(n, _)| n == name)
        .map(|(_, m)| m.clone())
        .collect();
    assert!(
        logs.iter()
            .any(|m| m.contains("was not taken") && m.contains("no longer be finite")),
        "{logs:?}"
    );
    fmu.terminate();
}
