//! The spectral radius of the sampled motor loop (docs/control-law.md (34)–(40)): its closed
//! forms, an independent simulation of the loop it models, and the nonlinear sampled loop on the
//! reference plant, whose per-step growth or decay it must predict.

use flexjoint::closed_loop::{self, Coupling, LoopConfig};
use flexjoint::control::{
    Class, Controller, ControllerParams, Estimator, EstimatorParams, Inputs, MotorLoop,
    STABLE_RADIUS,
};
use std::collections::VecDeque;

/// The bare velocity loop of (24) for joint 2 of the defaults (I_M2 = 0.003 kg·m²,
/// K_τ2 = 3.8 /s) at 1 ms: velocity gain K_θ + I_M K_τ, no position gain, no spring.
fn bare(k_theta: f64, motor_cutoff: Option<f64>, delay_steps: usize) -> MotorLoop {
    MotorLoop {
        i_m: 0.003,
        k: 0.0,
        k_theta,
        b0: 0.003 * 3.8,
        c1: 0.0,
        a0: 0.0,
        h: 1e-3,
        motor_cutoff,
        delay_steps,
    }
}

/// Joint 2's loop as the controller computes it, with the paper's gains but K_θ2.
fn joint2(k_theta: f64, motor_cutoff: Option<f64>, delay_steps: usize) -> MotorLoop {
    let mut p = ControllerParams::default();
    p.gains.k_theta[1] = k_theta;
    Controller::new(p)
        .unwrap()
        .motor_loops(1e-3, motor_cutoff, delay_steps)[1]
}

#[test]
fn the_radius_has_the_closed_forms_of_24() {
    // Measured rates: direct, the pole 1 − r; behind one period, z² − z + r = 0, |z| = √r for
    // r > 1/4 (24), with r = b h / I_M and b = K_θ + I_M K_τ (35).
    for k in [0.5, 1.0, 2.0, 3.0, 4.5, 5.5, 7.0] {
        let l = bare(k, None, 0);
        let r = l.velocity_gain() * l.h / l.i_m;
        let direct = l.radius().unwrap().radius;
        assert!(
            (direct - (1.0 - r).abs()).abs() < 1e-12,
            "K_θ {k}: {direct}"
        );
        let delayed = bare(k, None, 1).radius().unwrap().radius;
        let want = if r > 0.25 {
            r.sqrt()
        } else {
            (1.0 + (1.0 - 4.0 * r).sqrt()) / 2.0
        };
        assert!(
            (delayed - want).abs() < 1e-9,
            "K_θ {k}: {delayed} vs {want}"
        );
    }
}

#[test]
fn the_radius_reproduces_the_issue_figures() {
    // The paper's K_θ2 = 4.5 at h = 1 ms, direct feedthrough: measured rates 0.504 (the pole
    // 1 − r of (24), r = 1.504), estimated rates at the default 150 Hz: unstable, 1.004 near
    // 133 Hz, although K_θ h / I_M = 1.5 < 2.
    let measured = bare(4.5, None, 0).radius().unwrap();
    assert!((measured.radius - 0.5038).abs() < 1e-4, "{measured:?}");
    assert!((measured.frequency - 500.0).abs() < 1e-6);
    let estimated = bare(4.5, Some(150.0), 0).radius().unwrap();
    assert!((estimated.radius - 1.004).abs() < 1e-3, "{estimated:?}");
    assert!((estimated.frequency - 133.0).abs() < 2.0, "{estimated:?}");
    assert_eq!(Class::of(estimated.radius), Class::Unstable);
    // The law's own motor stage adds a position gain through q̈ (20) in θ̇_Md and θ̈_Md (35),
    // and that moves the pole further out: the figures the controller reports.
    let measured = joint2(4.5, None, 0).radius().unwrap();
    let estimated = joint2(4.5, Some(150.0), 0).radius().unwrap();
    eprintln!("law's loop: measured {measured:?}, estimated {estimated:?}");
    assert!((measured.radius - 0.52).abs() < 0.02, "{measured:?}");
    assert!((estimated.radius - 1.022).abs() < 3e-3, "{estimated:?}");
    assert!((estimated.frequency - 135.0).abs() < 3.0, "{estimated:?}");
    // The shipped K_θ2 = 2: stable with either kind of rate when the master feeds through; with
    // estimated rates behind a Jacobi master's period, unstable too.
    assert_eq!(
        Class::of(joint2(2.0, None, 1).radius().unwrap().radius),
        Class::Stable
    );
    assert_eq!(
        Class::of(joint2(2.0, Some(150.0), 0).radius().unwrap().radius),
        Class::Stable
    );
    assert_eq!(
        Class::of(joint2(2.0, Some(150.0), 1).radius().unwrap().radius),
        Class::Unstable
    );
}

#[test]
fn the_proposals_sit_on_the_margin() {
    // The largest stable K_θ and the smallest stable cutoff are where the radius crosses the
    // margin (40): stable with margin at the proposal, not just beyond it.
    for (cut, delay) in [
        (None, 0),
        (None, 1),
        (Some(150.0), 0),
        (Some(150.0), 1),
        (Some(60.0), 0),
    ] {
        let l = joint2(4.5, cut, delay);
        let k = l.largest_stable_k_theta().unwrap();
        let at = |k: f64| MotorLoop { k_theta: k, ..l }.radius().unwrap().radius;
        assert!(
            at(k) <= STABLE_RADIUS && at(k * 1.001) > STABLE_RADIUS,
            "{cut:?} {delay}: {k}"
        );
    }
    // Measured, direct: 1 − r = −0.95, r = 1.95, K_θ = 1.95 I_M/h − I_M K_τ.
    let k = bare(4.5, None, 0).largest_stable_k_theta().unwrap();
    assert!((k - (1.95 * 3.0 - 0.003 * 3.8)).abs() < 1e-9, "{k}");
    let l = joint2(4.5, Some(150.0), 0);
    let f = l.smallest_stable_cutoff().unwrap();
    let at = |f: f64| {
        MotorLoop {
            motor_cutoff: Some(f),
            ..l
        }
        .radius()
        .unwrap()
        .radius
    };
    assert!(
        f > 150.0 && at(f) <= STABLE_RADIUS && at(f * 0.999) > STABLE_RADIUS,
        "{f}"
    );
    // The proposal printed is itself stable.
    let report = flexjoint::control::StabilityReport::of(2, l).unwrap();
    let text = report.to_string();
    assert!(text.contains("unstable"), "{text}");
    // The printed numbers are themselves stable with margin.
    let number_after = |key: &str| -> f64 {
        let rest = &text[text.find(key).unwrap_or_else(|| panic!("{key} in {text}")) + key.len()..];
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    let k = number_after("K_theta[2] <= ");
    let f = number_after("estimator_cutoff_motor >= ");
    assert!(
        MotorLoop { k_theta: k, ..l }.radius().unwrap().radius <= STABLE_RADIUS,
        "{text}"
    );
    assert!(
        MotorLoop {
            motor_cutoff: Some(f),
            ..l
        }
        .radius()
        .unwrap()
        .radius
            <= STABLE_RADIUS,
        "{text}"
    );
}

/// The per-step growth of `x[from..to]`, fitted by least squares on the log of its envelope
/// (the largest |x| of each window of `w` samples), up to the first window below `floor`.
fn growth(x: &[f64], from: usize, to: usize, w: usize, floor: f64) -> f64 {
    let pts: Vec<(f64, f64)> = (from..to.min(x.len()))
        .step_by(w)
        .filter(|&k| k + w <= to.min(x.len()))
        .map(|k| {
            let env = x[k..k + w].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            ((k + w / 2) as f64, env)
        })
        .take_while(|p| p.1 > floor)
        .map(|(k, e)| (k, e.ln()))
        .collect();
    assert!(
        pts.len() >= 3,
        "too few windows above the floor: {}",
        pts.len()
    );
    let n = pts.len() as f64;
    let (sx, sy) = pts.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (sx / n, sy / n);
    let (num, den) = pts.iter().fold((0.0, 0.0), |(a, b), p| {
        (a + (p.0 - mx) * (p.1 - my), b + (p.0 - mx) * (p.0 - mx))
    });
    (num / den).exp()
}

/// The loop of (36) simulated directly: a rotor integrated exactly under the held command, the
/// project's own `Estimator` on its angle, a delay line; returns u at every step.
fn simulate_rotor(l: &MotorLoop, steps: usize) -> Vec<f64> {
    let est = Estimator::new(EstimatorParams {
        velocities: true,
        cutoff_motor: l.motor_cutoff.unwrap_or(150.0),
        ..EstimatorParams::default()
    })
    .unwrap();
    let mut est = est;
    let (mut theta, mut omega) = (0.0, 1.0);
    let mut line: VecDeque<f64> = VecDeque::from(vec![0.0; l.delay_steps]);
    let (b, a) = (l.velocity_gain(), l.position_gain());
    // The rotor on its spring, integrated in 100 substeps per period (error far below the fit's).
    let sub = 100;
    let dt = l.h / sub as f64;
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * l.h;
        let x = Inputs {
            theta_m: [0.0, theta],
            dtheta_m: [0.0, omega],
            ..Inputs::default()
        };
        let rate = match l.motor_cutoff {
            Some(_) => est.estimate(t, &x).dtheta_m[1],
            None => omega,
        };
        est.commit(t, &x);
        let u = -b * rate - a * theta;
        out.push(u);
        line.push_back(u);
        let applied = line.pop_front().unwrap();
        for _ in 0..sub {
            let acc = (applied - l.k * theta) / l.i_m;
            theta += dt * omega + 0.5 * dt * dt * acc;
            omega += dt * (applied - l.k * (theta - 0.5 * dt * omega)) / l.i_m;
        }
    }
    out
}

#[test]
fn the_radius_is_the_growth_of_the_loop_it_models() {
    for (k, cut, delay) in [
        (4.5, Some(150.0), 0),
        (2.0, Some(150.0), 0),
        (2.0, Some(150.0), 1),
        (4.5, None, 1),
        (2.0, None, 1),
        (3.0, Some(80.0), 0),
        (1.0, Some(150.0), 2),
    ] {
        let l = joint2(k, cut, delay);
        let want = l.radius().unwrap().radius;
        let u = simulate_rotor(&l, 400);
        // The fast part of u (its second difference) until the slow mode's share dominates.
        let d: Vec<f64> = (0..u.len())
            .map(|k| {
                if k == 0 || k + 1 == u.len() {
                    0.0
                } else {
                    u[k + 1] - 2.0 * u[k] + u[k - 1]
                }
            })
            .collect();
        let (from, to) = if want > 0.99 { (60, 400) } else { (5, 60) };
        let got = growth(&d, from, to, 10, 1e-7 * d[1].abs());
        eprintln!("K_θ {k}, cutoff {cut:?}, delay {delay}: radius {want:.5}, measured {got:.5}");
        // Growth is fitted over 300 periods, a fast decay over a few dozen (to 1.5 %).
        let tol = if want > 0.99 { 1e-3 } else { 0.015 * want };
        assert!(
            (got - want).abs() < tol,
            "K_θ {k} {cut:?} {delay}: {got} vs {want}"
        );
    }
}

/// The second difference of joint 2's command, u_{k+1} − 2u_k + u_{k−1}: the fast motor loop's
/// motion, with the link's slow motion (a few hertz) removed to order (2π f h)².
fn fast_part(samples: &[closed_loop::Sample]) -> Vec<f64> {
    let u: Vec<f64> = samples.iter().map(|s| s.outputs.u[1]).collect();
    let mut d = vec![0.0; u.len()];
    for k in 1..u.len() - 1 {
        d[k] = u[k + 1] - 2.0 * u[k] + u[k - 1];
    }
    d
}

#[test]
fn the_radius_predicts_the_reference_loop() {
    // The nonlinear law on the reference plant, ideal sensors, no torque limit: the fast part
    // of u2 grows (or decays) per step by the radius. Unstable loops from the start's
    // perturbation, stable ones down to the link motion's floor.
    for (k, est, coupling, from, to) in [
        (4.5, true, Coupling::DirectFeedthrough, 200, 1200),
        (2.0, true, Coupling::OneStepDelay, 200, 1200),
        (4.5, false, Coupling::OneStepDelay, 20, 120),
        (2.0, true, Coupling::DirectFeedthrough, 5, 60),
        (2.0, false, Coupling::OneStepDelay, 5, 50),
    ] {
        let mut cfg = LoopConfig {
            coupling,
            duration: to as f64 * 1e-3 + 0.01,
            ..LoopConfig::default()
        };
        cfg.controller.gains.k_theta[1] = k;
        cfg.controller.u_max = [1e9; 2];
        if est {
            cfg.estimator = EstimatorParams {
                velocities: true,
                ..EstimatorParams::default()
            };
        }
        let (samples, _) = closed_loop::run_partial(&cfg);
        let d = fast_part(&samples);
        let delay = usize::from(coupling == Coupling::OneStepDelay);
        let l = joint2(k, est.then_some(150.0), delay);
        let want = l.radius().unwrap().radius;
        let got = growth(&d, from, to, 10, 1e-9);
        eprintln!("K_θ2 {k}, estimated {est}, {coupling:?}: radius {want:.4}, measured {got:.4}");
        assert!(
            (got - want).abs() < 0.01 * want.max(0.5),
            "K_θ2 {k}, {est}, {coupling:?}: {got} vs {want}"
        );
    }
}
