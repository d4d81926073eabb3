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
    try_growth(x, from, to, w, floor).expect("too few windows above the floor")
}

fn try_growth(x: &[f64], from: usize, to: usize, w: usize, floor: f64) -> Option<f64> {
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
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let (sx, sy) = pts.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (sx / n, sy / n);
    let (num, den) = pts.iter().fold((0.0, 0.0), |(a, b), p| {
        (a + (p.0 - mx) * (p.1 - my), b + (p.0 - mx) * (p.0 - mx))
    });
    Some((num / den).exp())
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

// ---------------------------------------------------------------------------------------------
// Through the FMUs: the controller FMU's output, strictness, and the class against what the
// co-simulated loop does.

use flexjoint::runner::cosim::{Slave, Value};
use flexjoint::runner::scenario::{Backend, RunSpec, Scenario};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The FMUs as `cargo run --release -- fmu` packages them, once per test binary.
fn fmus() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir =
            std::env::temp_dir().join(format!("flexjoint-stability-fmus-{}", std::process::id()));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
            .args(["fmu", "--fmu-dir"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
}

fn controller_with(params: &[(&str, Value)]) -> (Slave, Result<(), String>) {
    let mut c = Slave::load(&fmus().join("ImpedanceController.fmu"), "controller").unwrap();
    let p: Vec<(String, Value)> = params.iter().map(|(n, v)| (n.to_string(), *v)).collect();
    c.setup(&p, 1.0).unwrap();
    let r = c.exit_init().map_err(|e| e.to_string());
    (c, r)
}

#[test]
fn the_controller_fmu_outputs_its_radius_and_strict_stability_refuses() {
    let paper_estimated = [
        ("K_theta[2]", Value::Real(4.5)),
        ("estimate_velocities", Value::Boolean(true)),
    ];
    // The default coupling is the safe one, a period of delay: radius of (38) with n = 1.
    for (coupling, delay) in [(None, 1), (Some(0), 0), (Some(1), 1)] {
        let mut p = paper_estimated.to_vec();
        if let Some(c) = coupling {
            p.push(("coupling_delay_steps", Value::Integer(c)));
        }
        let (mut c, r) = controller_with(&p);
        r.unwrap();
        let vrs = c
            .vrs(&["stability_radius[1]", "stability_radius[2]"])
            .unwrap();
        let mut got = [0.0; 2];
        c.get(&vrs, &mut got, 0.0).unwrap();
        let want = joint2(4.5, Some(150.0), delay).radius().unwrap().radius;
        assert!(
            (got[1] - want).abs() < 1e-12,
            "{coupling:?}: {got:?} vs {want}"
        );
        assert!(got[0] < STABLE_RADIUS, "joint 1: {got:?}");
        c.terminate();
    }
    // A sensor delay and an extra loop delay add up.
    let mut p = paper_estimated.to_vec();
    p.extend([
        ("coupling_delay_steps", Value::Integer(0)),
        ("sensor_delay_steps", Value::Integer(1)),
        ("loop_delay_steps", Value::Integer(2)),
    ]);
    let (mut c, r) = controller_with(&p);
    r.unwrap();
    let vr = c.vrs(&["stability_radius[2]"]).unwrap();
    let mut got = [0.0];
    c.get(&vr, &mut got, 0.0).unwrap();
    assert!((got[0] - joint2(4.5, Some(150.0), 3).radius().unwrap().radius).abs() < 1e-12);
    c.terminate();
    // Strict: unstable refuses initialization; the shipped gains with measured rates pass.
    let mut p = paper_estimated.to_vec();
    p.push(("strict_stability", Value::Boolean(true)));
    let (_, r) = controller_with(&p);
    assert!(
        r.is_err(),
        "strict initialization of an unstable loop succeeded"
    );
    let (_, r) = controller_with(&[("strict_stability", Value::Boolean(true))]);
    r.unwrap();
    // Out of range: refused with the parameter's name.
    let (_, r) = controller_with(&[("coupling_delay_steps", Value::Integer(2))]);
    assert!(r.is_err());
}

/// The per-step growth of the fast part of u2 in a run, without knowing the radius: over the
/// whole run while it grows; while it decays, over the windows that still fall (until the link's
/// slow motion, or rounding, is all that is left).
fn observed_growth(u: &[f64]) -> f64 {
    // The fourth difference: the slow modes (the link's, the motor stage's slow one at a few
    // tens of rad/s) drop out to order (s h)⁴, the fast ones stay (×16 at the alternating pole).
    let mut d = vec![0.0; u.len()];
    for k in 2..u.len() - 2 {
        d[k] = u[k + 2] - 4.0 * u[k + 1] + 6.0 * u[k] - 4.0 * u[k - 1] + u[k - 2];
    }
    let envelope = |w: usize| -> Vec<f64> {
        d[5..u.len() - 1]
            .chunks(w)
            .filter(|c| c.len() == w)
            .map(|c| c.iter().fold(0.0_f64, |m, v| m.max(v.abs())))
            .collect()
    };
    let env = envelope(4);
    let peak = env.iter().copied().fold(0.0_f64, f64::max);
    let tail = env[env.len() / 2..].iter().copied().fold(0.0_f64, f64::max);
    // Growing, or decaying so slowly that the run's second half still carries it: the whole run.
    if env[env.len() - 1] > env[1] || tail > 1e-3 * peak {
        // Growing: from the start's perturbation on (the first windows carry the faster modes
        // too, which the fit outweighs over the rest).
        return [(10, 4), (4, 2), (2, 1)]
            .into_iter()
            .find_map(|(from, w)| try_growth(&d, from, u.len() - 2, w, 0.0))
            .expect("a growth over a few periods");
    }
    // Decaying: over six decades from the start's peak (the link's slow motion leaves about
    // 1e-10 N·m in the fourth difference, ten decades down) and above ten times what is left in
    // the run's second half, in windows of 4 periods, since a fast decay gets there within a few
    // dozen.
    let floor = (1e-6 * peak).max(10.0 * tail);
    // A decay faster than that leaves too few windows of 4: take shorter ones.
    [4, 2, 1]
        .into_iter()
        .find_map(|w| try_growth(&d, 2, u.len() - 2, w, floor))
        // Gone within three periods: as good as deadbeat.
        .unwrap_or(0.0)
}

/// One configuration through the FMUs: joint 2's predicted radius and its observed growth.
fn through_the_fmus(
    k2: f64,
    cutoff: Option<f64>,
    coupling: Coupling,
    sensor_delay: bool,
) -> (f64, f64) {
    let mut spec: RunSpec = Scenario::from_file(&repo().join("scenarios/paper.toml")).unwrap();
    spec.backend = Backend::Fmu;
    spec.duration = 0.6;
    spec.push = closed_loop::Push::none();
    spec.coupling = coupling;
    spec.controller.gains.k_theta[1] = k2;
    spec.controller.u_max = [1e6; 2];
    spec.sensor.delay = sensor_delay;
    if let Some(f) = cutoff {
        spec.estimator = EstimatorParams {
            velocities: true,
            cutoff_motor: f,
            ..EstimatorParams::default()
        };
    }
    let out = flexjoint::runner::simulate(&spec, fmus());
    // Up to where the torque leaves any plausible range (a growing loop, before the limit).
    let u: Vec<f64> = out
        .records
        .iter()
        .map(|r| r.u[1])
        .take_while(|u| u.abs() < 1e3)
        .collect();
    let delay = usize::from(coupling == Coupling::OneStepDelay) + usize::from(sensor_delay);
    let l = Controller::new(spec.controller.clone())
        .unwrap()
        .motor_loops(spec.step, cutoff, delay)[1];
    (l.radius().unwrap().radius, observed_growth(&u))
}

#[test]
fn the_class_agrees_with_the_co_simulated_loop() {
    for (k2, cutoff, coupling, delay) in [
        (4.5, Some(150.0), Coupling::DirectFeedthrough, false),
        (4.5, None, Coupling::DirectFeedthrough, false),
        (4.5, None, Coupling::OneStepDelay, false),
        (2.0, Some(150.0), Coupling::DirectFeedthrough, false),
        (2.0, Some(150.0), Coupling::OneStepDelay, false),
        (2.0, None, Coupling::DirectFeedthrough, true),
    ] {
        let (radius, seen) = through_the_fmus(k2, cutoff, coupling, delay);
        eprintln!(
            "K_θ2 {k2}, cutoff {cutoff:?}, {coupling:?}, sensor delay {delay}: radius {radius:.4} \
             ({:?}), observed {seen:.4} ({:?})",
            Class::of(radius),
            Class::of(seen)
        );
        assert_eq!(
            Class::of(radius),
            Class::of(seen),
            "K_θ2 {k2} {cutoff:?} {coupling:?} {delay}"
        );
        assert!(
            (radius - seen).abs() < 0.02 * radius.max(0.5),
            "{radius} vs {seen}"
        );
    }
}

/// The study of docs/control-law.md, "The margin of the sampled loop": 192 configurations
/// through the FMUs (K_θ2, the motor rates, the coupling, a sensor delay), the class of the
/// radius against the class of what the co-simulated loop did. About a minute on 2 cores:
/// `cargo test --release --test stability -- --ignored --nocapture`.
#[test]
#[ignore]
fn study_the_class_agrees_across_configurations() {
    let mut rows = Vec::new();
    for k2 in [0.5, 1.0, 2.0, 2.5, 3.0, 3.5, 4.5, 6.0] {
        for cutoff in [
            None,
            Some(80.0),
            Some(150.0),
            Some(250.0),
            Some(400.0),
            Some(50.0),
        ] {
            for coupling in [Coupling::DirectFeedthrough, Coupling::OneStepDelay] {
                for delay in [false, true] {
                    let (radius, seen) = through_the_fmus(k2, cutoff, coupling, delay);
                    rows.push((k2, cutoff, coupling, delay, radius, seen));
                }
            }
        }
    }
    let mut agree = 0;
    let mut clear = 0;
    let mut clear_agree = 0;
    println!(
        "| K_θ2 | motor rates | coupling | sensor delay | radius | class | observed | class |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for &(k2, cutoff, coupling, delay, radius, seen) in &rows {
        let rates = cutoff.map_or("measured".to_string(), |f| format!("estimated, {f} Hz"));
        let same = Class::of(radius) == Class::of(seen);
        println!(
            "| {k2} | {rates} | {} | {} | {radius:.4} | {} | {seen:.4} | {}{} |",
            if coupling == Coupling::DirectFeedthrough {
                "direct"
            } else {
                "delayed"
            },
            if delay { "1" } else { "0" },
            Class::of(radius).name(),
            Class::of(seen).name(),
            if same { "" } else { " (differs)" }
        );
        agree += usize::from(same);
        // Away from the class boundaries by more than the fit's resolution.
        let near = |x: f64| (radius - x).abs() < 0.005;
        if !near(1.0) && !near(STABLE_RADIUS) {
            clear += 1;
            clear_agree += usize::from(same);
        }
    }
    println!(
        "{agree} of {} classes agree; {clear_agree} of the {clear} away from a boundary",
        rows.len()
    );
}
