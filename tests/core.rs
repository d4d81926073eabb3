//! The core's claims as properties: the arm model, the corrected law's closed-loop identities
//! (which prove the derivatives exact), and the paper scenario on the exact reference loop.

use flexjoint::closed_loop::{self, Coupling, LoopConfig, Push, Sample};
use flexjoint::control::{
    ControlError, Controller, ControllerParams, FirstLaw, Inputs, InputsOf, NumericalController,
};
use flexjoint::model::{ArmParams, Mat2, Vec2};
use flexjoint::plant::{ArmState, PlantParams, ReferencePlant};
use num_dual::Dual64;
use proptest::prelude::*;
use proptest::strategy::ValueTree;

fn pose() -> impl Strategy<Value = [f64; 2]> {
    // q2 away from the stretched and folded arm, where J is singular.
    [-3.0..3.0f64, 0.3..2.8f64]
}

fn d(re: f64, eps: f64) -> Dual64 {
    Dual64::new(re, eps)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn mass_matrix_is_symmetric_positive_definite(q in [-3.2..3.2f64, -3.2..3.2f64]) {
        let m = ArmParams::default().mass(&Vec2(q)).0;
        prop_assert_eq!(m[0][1], m[1][0]);
        prop_assert!(m[0][0] > 0.0);
        prop_assert!(m[0][0] * m[1][1] - m[0][1] * m[1][0] > 0.0);
    }

    #[test]
    fn mdot_minus_2c_is_skew(q in pose(), qd in [-5.0..5.0f64, -5.0..5.0f64]) {
        let arm = ArmParams { g: 9.81, ..ArmParams::default() };
        // Ṁ along q̇ from a dual-number evaluation of M itself.
        let qdual = Vec2([d(q[0], qd[0]), d(q[1], qd[1])]);
        let mdot = arm.mass(&qdual).0.map(|r| r.map(|x| x.eps));
        let c = arm.coriolis(&Vec2(q), &Vec2(qd)).0;
        let n: [[f64; 2]; 2] = std::array::from_fn(|i| std::array::from_fn(|j| mdot[i][j] - 2.0 * c[i][j]));
        prop_assert!(n[0][0].abs() < 1e-10 && n[1][1].abs() < 1e-10);
        prop_assert!((n[0][1] + n[1][0]).abs() < 1e-10);
    }

    #[test]
    fn jacobian_is_the_derivative_of_the_tip(q in pose(), qd in [-3.0..3.0f64, -3.0..3.0f64]) {
        let arm = ArmParams::default();
        let j = arm.jacobian(&Vec2(q)).0;
        let h = 1e-6;
        for k in 0..2 {
            let mut qp = q;
            let mut qm = q;
            qp[k] += h;
            qm[k] -= h;
            let (pp, pm) = (arm.tip(&Vec2(qp)).0, arm.tip(&Vec2(qm)).0);
            for i in 0..2 {
                prop_assert!(((pp[i] - pm[i]) / (2.0 * h) - j[i][k]).abs() < 1e-8);
            }
        }
        // J̇ equals the dual-number time derivative of J along q̇.
        let jd = arm.jacobian_dot(&Vec2(q), &Vec2(qd)).0;
        let jdual = arm.jacobian(&Vec2([d(q[0], qd[0]), d(q[1], qd[1])])).0;
        for i in 0..2 {
            for k in 0..2 {
                prop_assert!((jdual[i][k].eps - jd[i][k]).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn reference_plant_conserves_energy() {
    for g in [0.0, 9.81] {
        let params = PlantParams {
            arm: ArmParams {
                g,
                ..ArmParams::default()
            },
            ..PlantParams::default()
        };
        let mut plant = ReferencePlant::new(params).unwrap();
        plant.set_state(ArmState {
            q: [0.3, 1.2],
            qd: [1.0, -2.0],
            theta_m: [0.5, 0.9],
            dtheta_m: [-3.0, 4.0],
        });
        let e0 = plant.energy();
        let mut worst: f64 = 0.0;
        for _ in 0..5000 {
            plant.step([0.0; 2], [0.0; 2], 1e-3);
            worst = worst.max((plant.energy() - e0).abs() / e0.abs());
        }
        assert!(worst < 1e-8, "g = {g}: relative energy drift {worst:e}");
        // The state really moved: this is not a plant at rest.
        assert!(plant.state().q != [0.3, 1.2]);
    }
}

/// A random state with the controller's u, and the model's true time derivatives of every input.
struct Flow {
    t: f64,
    x: Inputs,
    controller: Controller,
}

impl Flow {
    fn new(first_law: FirstLaw, t: f64, x: Inputs) -> Self {
        let params = ControllerParams {
            first_law,
            ..ControllerParams::default()
        };
        Flow {
            t,
            x,
            controller: Controller::new(params).unwrap(),
        }
    }

    /// Inputs as duals whose derivative parts are the true flow under the unclipped u.
    fn seeded(&self) -> InputsOf<Dual64> {
        let arm = &self.controller.params().arm;
        let x = &self.x;
        let u = self.controller.law(self.t, &x.lift::<f64>()).u;
        let qdd = arm.link_acceleration(
            &Vec2(x.theta),
            &Vec2(x.dtheta),
            &Vec2(x.theta_m),
            &Vec2(x.f),
        );
        let thdd = arm.motor_acceleration(
            &Vec2(x.theta),
            &Vec2(x.theta_m),
            &Vec2(x.dtheta_m),
            &u,
            [0.0; 2],
        );
        let v = |a: [f64; 2], b: [f64; 2]| Vec2([d(a[0], b[0]), d(a[1], b[1])]);
        InputsOf {
            q: v(x.theta, x.dtheta),
            qd: v(x.dtheta, qdd.0),
            theta_m: v(x.theta_m, x.dtheta_m),
            dtheta_m: v(x.dtheta_m, thdd.0),
            f: v(x.f, x.df),
            df: v(x.df, [0.0; 2]),
        }
    }

    /// Residuals of the three identities of docs/control-law.md (16), (17), (19),
    /// each relative to the size of its terms, and the V̇ residual relative to the
    /// link's dissipation ΔṖᵀD_dΔṖ alone.
    fn residuals(&self) -> [f64; 4] {
        let p = self.controller.params();
        let (arm, g) = (&p.arm, &p.gains);
        let terms = self.controller.law(d(self.t, 1.0), &self.seeded());
        let re = |v: &Vec2<Dual64>| v.0.map(|x| x.re);
        let eps = |v: &Vec2<Dual64>| v.0.map(|x| x.eps);
        let (e_tau, de_tau) = (re(&terms.e_tau), eps(&terms.e_tau));
        let (e_th, de_th) = (re(&terms.e_theta), eps(&terms.e_theta));
        let dpd = re(&terms.dpd);
        let jinv_dpd = arm.jacobian(&Vec2(self.x.theta)).solve(&Vec2(dpd)).0;
        let mut r = [0.0f64; 4];
        for i in 0..2 {
            // ė_τ + K_τ e_τ − K e_θ + J⁻¹ΔṖ = 0
            let a = [
                de_tau[i],
                g.k_tau[i] * e_tau[i],
                -arm.k[i] * e_th[i],
                jinv_dpd[i],
            ];
            r[0] = r[0].max(a.iter().sum::<f64>().abs() / a.iter().map(|x| x.abs()).sum::<f64>());
            // I_M ė_θ + K_θ e_θ + e_τ = 0
            let b = [arm.i_m[i] * de_th[i], g.k_theta[i] * e_th[i], e_tau[i]];
            r[1] = r[1].max(b.iter().sum::<f64>().abs() / b.iter().map(|x| x.abs()).sum::<f64>());
        }
        // V̇ = −ΔṖᵀD_dΔṖ − e_τᵀK_τe_τ − e_θᵀKK_θe_θ + ΔṖᵀF
        let vdot = terms.v.eps;
        let parts: Vec<f64> = (0..2)
            .flat_map(|i| {
                [
                    -g.d_d[i] * dpd[i] * dpd[i],
                    -g.k_tau[i] * e_tau[i] * e_tau[i],
                    -arm.k[i] * g.k_theta[i] * e_th[i] * e_th[i],
                    dpd[i] * self.x.f[i],
                ]
            })
            .collect();
        let scale = vdot.abs() + parts.iter().map(|x| x.abs()).sum::<f64>();
        let residual = (vdot - parts.iter().sum::<f64>()).abs();
        r[2] = residual / scale;
        r[3] = residual / (parts[0] + parts[4]).abs();
        r
    }
}

fn random_state() -> impl Strategy<Value = (f64, Inputs)> {
    (
        0.0..4.9f64,
        pose(),
        [-2.0..2.0f64, -2.0..2.0f64],
        [-0.3..0.3f64, -0.3..0.3f64],
        [-5.0..5.0f64, -5.0..5.0f64],
        [-5.0..5.0f64, -5.0..5.0f64],
        [-20.0..20.0f64, -20.0..20.0f64],
    )
        .prop_map(|(t, q, qd, defl, thd, f, df)| {
            (
                t,
                Inputs {
                    theta: q,
                    dtheta: qd,
                    theta_m: [q[0] + defl[0], q[1] + defl[1]],
                    dtheta_m: thd,
                    f,
                    df,
                },
            )
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn closed_loop_identities_hold_at_random_states((t, x) in random_state()) {
        let r = Flow::new(FirstLaw::Corrected, t, x).residuals();
        prop_assert!(r[0] < 1e-9, "ė_τ identity residual {:e}", r[0]);
        prop_assert!(r[1] < 1e-9, "ė_θ identity residual {:e}", r[1]);
        prop_assert!(r[2] < 1e-9, "V̇ identity residual {:e}", r[2]);
    }
}

#[test]
fn paper_printed_first_law_breaks_the_lyapunov_identity() {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let strategy = random_state();
    let mut broken = 0;
    let mut worst: f64 = 0.0;
    let n = 200;
    for _ in 0..n {
        let (t, x) = strategy.new_tree(&mut runner).unwrap().current();
        let corrected = Flow::new(FirstLaw::Corrected, t, x).residuals();
        let printed = Flow::new(FirstLaw::PaperPrinted, t, x).residuals();
        assert!(corrected[2] < 1e-9);
        // The printed law keeps ė_τ and ė_θ (they follow from whatever τ_d is)...
        assert!(printed[0] < 1e-9 && printed[1] < 1e-9);
        // ...but V̇ gains a term of the size of the link's own dissipation.
        if printed[3] > 1e-3 {
            broken += 1;
        }
        worst = worst.max(printed[3]);
    }
    eprintln!(
        "printed law: {broken} of {n} states break V̇ by > 0.1 % of ΔṖᵀD_dΔṖ, worst {worst:.3}"
    );
    assert!(worst > 0.1);
    // The extra term −wᵀ(M J⁻¹ J̇ q̇_r + C w), w = J⁻¹ΔṖ, vanishes only where q̇_r and q̇2 do.
    assert!(broken > n * 8 / 10, "only {broken} of {n} states break V̇");
}

#[test]
fn first_law_joint_form_equals_workspace_form() {
    // τ_d = Jᵀ [M_P P̈_d + μ Ṗ_d + g_P − D_d ΔṖ − K_d ΔP], μ = J⁻ᵀ (C − M J⁻¹ J̇) J⁻¹
    // (docs/control-law.md (8), (12)).
    let controller = Controller::new(ControllerParams {
        arm: ArmParams {
            g: 9.81,
            ..ArmParams::default()
        },
        ..ControllerParams::default()
    })
    .unwrap();
    let p = controller.params();
    let (arm, g) = (&p.arm, &p.gains);
    let t = 1.7;
    let x = Inputs {
        theta: [0.4, 1.3],
        dtheta: [0.7, -1.1],
        theta_m: [0.45, 1.2],
        ..Inputs::default()
    };
    let out = controller.evaluate(t, &x).unwrap();
    let pd = p.path.eval(t);
    let (q, qd) = (Vec2(x.theta), Vec2(x.dtheta));
    let j = arm.jacobian(&q);
    let jinv = j.inverse();
    let jinv_t = jinv.transpose();
    let m = arm.mass(&q);
    let mu = jinv_t * (arm.coriolis(&q, &qd) - m * jinv * arm.jacobian_dot(&q, &qd)) * jinv;
    let m_p = jinv_t * m * jinv;
    let g_p = jinv_t * arm.gravity(&q);
    let dp = arm.tip(&q) - pd[0];
    let dpd = j * qd - pd[1];
    let ws = j.transpose() * (m_p * pd[2] + mu * pd[1] + g_p - dpd.scale(g.d_d) - dp.scale(g.k_d));
    for i in 0..2 {
        assert!((ws[i] - out.tau_d[i]).abs() < 1e-12 * (1.0 + ws[i].abs()));
    }
    // And Ṁ_P − 2μ is skew (erratum 1).
    let qdual = Vec2([d(q[0], qd[0]), d(q[1], qd[1])]);
    let jd = arm.jacobian(&qdual).inverse();
    let mp_dot = (jd.transpose() * arm.mass(&qdual) * jd)
        .0
        .map(|r| r.map(|v| v.eps));
    let n = Mat2(mp_dot) - mu * 2.0;
    assert!(n.0[0][0].abs() < 1e-9 && n.0[1][1].abs() < 1e-9);
    assert!((n.0[0][1] + n.0[1][0]).abs() < 1e-9);
}

fn dp(s: &Sample) -> [f64; 2] {
    [
        s.outputs.p[0] - s.outputs.p_d[0],
        s.outputs.p[1] - s.outputs.p_d[1],
    ]
}

fn at(samples: &[Sample], t: f64) -> &Sample {
    samples.iter().find(|s| s.t >= t - 1e-9).unwrap()
}

#[test]
fn paper_scenario_tracks_the_path_within_1mm() {
    let samples = closed_loop::run(&LoopConfig::default()).unwrap();
    assert_eq!(samples.len(), 5000);
    let err = closed_loop::max_tracking_error(&samples, 0.0, 5.0);
    assert!(err < 1e-3, "max tracking error {err:e} m");
    // The tip really travelled the path.
    let end = samples.last().unwrap().outputs.p;
    assert!((end[0] - 0.15).abs() < 2e-3 && (end[1] - 0.40).abs() < 2e-3);
    assert!(samples.iter().all(|s| !s.outputs.saturated));
}

#[test]
fn a_constant_push_gives_the_desired_compliance_and_the_tip_returns() {
    let k_d = 35.0;
    for axis in 0..2 {
        let mut force = [0.0; 2];
        force[axis] = 3.0;
        let cfg = LoopConfig {
            push: Push::constant(force, 1.0, 3.0),
            ..LoopConfig::default()
        };
        let samples = closed_loop::run(&cfg).unwrap();
        let target = 3.0 / k_d;
        let held = dp(at(&samples, 2.999))[axis];
        assert!(
            (held - target).abs() < 0.02 * target,
            "axis {axis}: ΔP = {held:.5} m after 2 s, K_d⁻¹F = {target:.5} m"
        );
        // The other axis stays put (diagonal K_d).
        assert!(dp(at(&samples, 2.999))[1 - axis].abs() < 0.05 * target);
        // Released at 3 s, it returns to the path: back within 2 mm (a few % of the push).
        let late = closed_loop::max_tracking_error(&samples, 4.9, 5.0);
        assert!(
            late < 2e-3,
            "axis {axis}: still {late:e} m off the path at 4.9 s"
        );
        let before = closed_loop::max_tracking_error(&samples, 0.0, 1.0);
        assert!(before < 1e-3);
    }
}

fn try_run_with(
    coupling: Coupling,
    k_theta2: f64,
    u_max: f64,
) -> Result<Vec<Sample>, closed_loop::LoopError> {
    let mut cfg = LoopConfig {
        coupling,
        ..LoopConfig::default()
    };
    cfg.controller.gains.k_theta[1] = k_theta2;
    cfg.controller.u_max = [u_max; 2];
    closed_loop::run(&cfg)
}

fn run_with(coupling: Coupling, k_theta2: f64, u_max: f64) -> Vec<Sample> {
    try_run_with(coupling, k_theta2, u_max).unwrap()
}

fn peak_e_theta(samples: &[Sample]) -> f64 {
    samples
        .iter()
        .map(|s| s.outputs.e_theta[0].abs().max(s.outputs.e_theta[1].abs()))
        .fold(0.0, f64::max)
}

#[test]
fn sampled_data_caution_is_reproduced() {
    // The paper's K_θ2 = 4.5: K_θ h / I_M2 = 1.5. Stable with direct feedthrough...
    let direct = run_with(Coupling::DirectFeedthrough, 4.5, 25.0);
    assert!(peak_e_theta(&direct) < 0.5);
    assert!(direct.iter().all(|s| !s.outputs.saturated));
    // ...divergent behind a one-step delay: without a torque limit the state overflows within
    // 0.2 s and the controller refuses the non-finite measurement,
    match try_run_with(Coupling::OneStepDelay, 4.5, 1e300) {
        Err(closed_loop::LoopError::Control { t, source }) => {
            assert!(t < 0.2, "diverged only at {t} s");
            assert!(matches!(source, ControlError::NonFiniteInput { .. }));
        }
        other => panic!(
            "the delayed loop did not diverge: {:?}",
            other.map(|s| peak_e_theta(&s))
        ),
    }
    // and with the 25 N·m limit the motor chatters between the limits.
    let limited = run_with(Coupling::OneStepDelay, 4.5, 25.0);
    let saturated = limited.iter().filter(|s| s.outputs.saturated).count();
    assert!(
        saturated > limited.len() / 2,
        "saturated {saturated} of {}",
        limited.len()
    );
    // K_θ2 = 2 (ratio 0.67) is stable with either coupling.
    for coupling in [Coupling::DirectFeedthrough, Coupling::OneStepDelay] {
        let s = run_with(coupling, 2.0, 25.0);
        assert!(peak_e_theta(&s) < 0.5, "{coupling:?}");
        assert!(
            closed_loop::max_tracking_error(&s, 0.0, 5.0) < 1e-3,
            "{coupling:?}"
        );
    }
    // The controller warns about exactly this case.
    let c = Controller::new(ControllerParams::default()).unwrap();
    let w = c.sampling_check(1e-3);
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].joint, 2);
    assert!((w[0].ratio - 1.5).abs() < 1e-12 && !w[0].unstable);
    assert!(w[0].to_string().contains("K_theta[2]"));
    assert!(c.sampling_check(1e-4).is_empty());
    assert!(c.sampling_check(3e-3).iter().any(|w| w.unstable));
}

#[test]
fn saturation_clips_and_flags() {
    let controller = Controller::new(ControllerParams {
        u_max: [0.5, 0.05],
        ..ControllerParams::default()
    })
    .unwrap();
    let x = Inputs {
        theta_m: [0.3, 1.2],
        dtheta_m: [2.0, -3.0],
        ..Inputs::default()
    };
    let out = controller.evaluate(0.5, &x).unwrap();
    assert!(out.saturated);
    for i in 0..2 {
        assert!(out.u[i].abs() <= [0.5, 0.05][i]);
        assert_eq!(
            out.u[i],
            out.u_unlimited[i].clamp(-[0.5, 0.05][i], [0.5, 0.05][i])
        );
    }
    assert!(out.u_unlimited[1].abs() > 0.05);
    let default = Controller::new(ControllerParams::default()).unwrap();
    let calm = default.evaluate(0.0, &Inputs::default()).unwrap();
    assert!(!calm.saturated);
    assert_eq!(calm.u, calm.u_unlimited);
}

#[test]
fn singular_poses_give_finite_flagged_outputs() {
    let controller = Controller::new(ControllerParams::default()).unwrap();
    for q2 in [0.0, 1e-9, -0.01, std::f64::consts::PI, 0.04] {
        let x = Inputs {
            theta: [0.2, q2],
            dtheta: [0.5, -0.5],
            theta_m: [0.25, q2 + 0.01],
            dtheta_m: [1.0, 1.0],
            f: [1.0, -2.0],
            df: [0.0; 2],
        };
        let out = controller.evaluate(2.0, &x).unwrap();
        assert!(out.singular, "q2 = {q2}");
        assert!(out
            .u
            .iter()
            .chain(&out.tau_d)
            .chain(&out.e_tau)
            .all(|v| v.is_finite()));
        assert!(out.v.is_finite());
    }
    // Just outside the threshold the plain inverse is used, and the outputs are continuous.
    let edge = |q2: f64| {
        let x = Inputs {
            theta: [0.2, q2],
            theta_m: [0.2, q2],
            ..Inputs::default()
        };
        controller.evaluate(2.0, &x).unwrap()
    };
    let s = flexjoint::control::SINGULAR_SIN_Q2.asin();
    let (inside, outside) = (edge(s - 1e-9), edge(s + 1e-9));
    assert!(inside.singular && !outside.singular);
    for i in 0..2 {
        assert!((inside.u[i] - outside.u[i]).abs() < 1e-6);
    }
}

#[test]
fn non_finite_inputs_give_an_error_never_a_torque() {
    let controller = Controller::new(ControllerParams::default()).unwrap();
    for k in 0..12 {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut a = Inputs::default().to_array();
            a[k] = bad;
            let err = controller
                .evaluate(1.0, &Inputs::from_array(a))
                .unwrap_err();
            let ControlError::NonFiniteInput { name, .. } = err else {
                panic!("{err}");
            };
            assert_eq!(name, Inputs::default().named()[k].0);
        }
    }
    assert!(matches!(
        controller.evaluate(f64::NAN, &Inputs::default()),
        Err(ControlError::NonFiniteTime(_))
    ));
    // A finite but absurd state that overflows is refused, not passed on.
    let huge = Inputs {
        dtheta: [1e200, -1e200],
        ..Inputs::default()
    };
    assert!(matches!(
        controller.evaluate(1.0, &huge),
        Err(ControlError::NonFiniteOutput { .. })
    ));
}

#[test]
fn invalid_parameters_are_named() {
    let cases: Vec<(ControllerParams, &str)> = vec![
        {
            let mut p = ControllerParams::default();
            p.arm.k[1] = -4.0;
            (p, "K[2]")
        },
        {
            let mut p = ControllerParams::default();
            p.arm.l[0] = f64::NAN;
            (p, "l[1]")
        },
        {
            let mut p = ControllerParams::default();
            p.gains.k_theta[0] = 0.0;
            (p, "K_theta[1]")
        },
        {
            let mut p = ControllerParams::default();
            p.u_max[1] = -1.0;
            (p, "u_max[2]")
        },
        {
            let mut p = ControllerParams::default();
            p.arm.m_tip = -0.1;
            (p, "m_tip")
        },
        {
            let mut p = ControllerParams::default();
            if let flexjoint::control::Path::Cosine(line) = &mut p.path {
                line.p_f = [2.0, 0.0];
            }
            (p, "p_f[1]")
        },
    ];
    for (params, name) in cases {
        let err = Controller::new(params).unwrap_err();
        assert_eq!(err.name, name);
        assert!(err.to_string().contains(name));
    }
    let mut plant = PlantParams::default();
    plant.b_m[0] = -1.0;
    assert_eq!(ReferencePlant::new(plant).unwrap_err().name, "b_m[1]");
}

#[test]
fn numerical_differentiation_mode_reproduces_the_paper_loop() {
    // The paper's way, kept for comparison: filtered differences in place of exact derivatives.
    let cfg = LoopConfig::default();
    let mut controller = NumericalController::new(cfg.controller.clone(), 0.002).unwrap();
    let mut plant = ReferencePlant::new(cfg.plant).unwrap();
    let exact = closed_loop::run(&cfg).unwrap();
    let mut worst: f64 = 0.0;
    let mut du: f64 = 0.0;
    for (k, reference) in exact.iter().enumerate() {
        let t = k as f64 * 1e-3;
        let x = closed_loop::measure(&plant, [0.0; 2], [0.0; 2]);
        let out = controller.step(t, &x, 1e-3).unwrap();
        worst = worst.max((out.p[0] - out.p_d[0]).hypot(out.p[1] - out.p_d[1]));
        if t > 0.1 {
            du = du.max((out.u[1] - reference.outputs.u[1]).abs());
        }
        plant.step(out.u, [0.0; 2], 1e-3);
    }
    assert!(worst < 1e-3, "numerical mode: {worst:e} m");
    // The filtered differences lag the exact derivatives: the torques differ, a little.
    assert!(du > 1e-6 && du < 0.05, "max |Δu2| = {du:e} N·m");
}

#[test]
fn directional_derivatives_match_finite_differences() {
    // Limits the state below does not reach: clipped, a torque has no slope to compare.
    let controller = Controller::new(ControllerParams {
        u_max: flexjoint::control::PAPER_U_MAX,
        ..ControllerParams::default()
    })
    .unwrap();
    let x = Inputs {
        theta: [0.3, 1.4],
        dtheta: [0.2, -0.4],
        theta_m: [0.32, 1.35],
        dtheta_m: [0.5, -1.0],
        f: [1.0, 0.5],
        df: [3.0, -2.0],
    };
    let base = x.to_array();
    for k in 0..12 {
        let seeded: [Dual64; 12] =
            std::array::from_fn(|i| Dual64::new(base[i], if i == k { 1.0 } else { 0.0 }));
        let exact = controller
            .law(Dual64::from(1.2), &InputsOf::from_array(seeded))
            .u;
        let h = 1e-6;
        let eval = |s: f64| {
            let mut a = base;
            a[k] += s;
            controller.evaluate(1.2, &Inputs::from_array(a)).unwrap().u
        };
        let (up, um) = (eval(h), eval(-h));
        for i in 0..2 {
            let fd = (up[i] - um[i]) / (2.0 * h);
            let e = exact[i].eps;
            assert!(
                (fd - e).abs() < 1e-5 * (1.0 + e.abs()),
                "du{i}/dx{k}: {e} vs {fd}"
            );
            assert_eq!(
                exact[i].re,
                controller.evaluate(1.2, &x).unwrap().u_unlimited[i]
            );
        }
    }
}
