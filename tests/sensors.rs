//! The sensor model held to its statistics (docs/control-law.md (27)–(30)), the estimator to its
//! stated lag (31)–(32), the gain filter to its time constant (33), and a stiffness step whose
//! largest torque change per period is bounded.

use flexjoint::closed_loop::{self, GainStep, LoopConfig, Push};
use flexjoint::control::online::{alpha_beta, lag};
use flexjoint::control::{
    ControllerParams, Estimator, EstimatorParams, GainFilter, Gains, Inputs,
    DEFAULT_GAIN_TIME_CONSTANT,
};
use flexjoint::plant::sensor::{quantize, Truth};
use flexjoint::plant::{ArmState, Sensor, SensorParams};
use std::f64::consts::TAU;

const H: f64 = 1e-3;
const ZERO: [f64; 2] = [0.0, std::f64::consts::FRAC_PI_2];

fn truth(q: [f64; 2], qd: [f64; 2], f: [f64; 2]) -> Truth {
    Truth {
        state: ArmState {
            q,
            qd,
            theta_m: q,
            dtheta_m: qd,
        },
        f,
        df: [0.5, -0.25],
    }
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|y| (y - m) * (y - m)).sum::<f64>() / (n - 1.0);
    (m, v.sqrt())
}

#[test]
fn ideal_sensors_read_the_truth_bit_for_bit() {
    let mut s = Sensor::new(SensorParams::ideal(), ZERO).unwrap();
    for k in 0..100 {
        let t = k as f64 * H;
        let x = truth(
            [0.3 * t.sin(), 1.5 + 0.1 * t],
            [0.3 * t.cos(), 0.1],
            [t, -2.0 * t],
        );
        let r = s.sample(t, &x);
        assert_eq!((r.theta, r.dtheta), (x.state.q, x.state.qd));
        assert_eq!((r.theta_m, r.dtheta_m), (x.state.theta_m, x.state.dtheta_m));
        assert_eq!((r.f, r.df), (x.f, x.df));
    }
}

#[test]
fn encoders_quantize_to_their_step_within_half_a_count() {
    let p = SensorParams {
        link_counts: [4096.0, 1000.0],
        motor_counts: [40960.0, 20000.0],
        ..SensorParams::ideal()
    };
    let (dl, dm) = p.steps();
    assert_eq!(dl, [TAU / 4096.0, TAU / 1000.0]);
    let mut s = Sensor::new(p, ZERO).unwrap();
    let mut err = Vec::new();
    // A slow sweep over many counts.
    for k in 0..20_000 {
        let t = k as f64 * H;
        let q = [0.2 * t + 0.01 * (7.0 * t).sin(), ZERO[1] - 0.13 * t];
        let r = s.sample(t, &truth(q, [0.0; 2], [0.0; 2]));
        for i in 0..2 {
            for (meas, step) in [(r.theta[i], dl[i]), (r.theta_m[i], dm[i])] {
                let e = meas - q[i];
                assert!(e.abs() <= 0.5 * step * (1.0 + 1e-9), "error {e} > step/2");
                // On the grid through the zero pose.
                let n = (meas - ZERO[i]) / step;
                assert!((n - n.round()).abs() < 1e-6, "off the grid: {n}");
            }
        }
        err.push((r.theta[0] - q[0]) / dl[0]);
    }
    // Uniform over one count: standard deviation 1/√12 of a count, mean 0.
    let (m, sd) = mean_std(&err);
    assert!(m.abs() < 0.01, "mean {m}");
    assert!((sd - 12f64.sqrt().recip()).abs() < 0.01, "std {sd} counts");
    // The start pose reads exactly.
    let s = Sensor::new(p, ZERO).unwrap();
    assert_eq!(s.measure(0.0, &truth(ZERO, [0.0; 2], [0.0; 2])).theta, ZERO);
    assert_eq!(quantize(1.0, 0.0, 0.0), 1.0);
}

#[test]
fn velocities_from_counts_are_differences_of_the_quantized_angles() {
    let p = SensorParams {
        link_counts: [4096.0; 2],
        motor_counts: [40960.0; 2],
        velocity_from_counts: true,
        ..SensorParams::ideal()
    };
    let mut s = Sensor::new(p, ZERO).unwrap();
    let mut last: Option<(f64, [f64; 2], [f64; 2])> = None;
    let mut moved = 0;
    for k in 0..500 {
        let t = k as f64 * H;
        let q = [0.5 * t * t, ZERO[1] + 0.3 * t];
        let r = s.sample(t, &truth(q, [t, 0.3], [0.0; 2]));
        match last {
            None => assert_eq!((r.dtheta, r.dtheta_m), ([0.0; 2], [0.0; 2])),
            Some((lt, lq, lm)) => {
                // Over the interval between the sample times, which k H rounds.
                let dt = t - lt;
                for i in 0..2 {
                    assert_eq!(r.dtheta[i], (r.theta[i] - lq[i]) / dt);
                    assert_eq!(r.dtheta_m[i], (r.theta_m[i] - lm[i]) / dt);
                    // A velocity from counts is a whole number of counts per interval.
                    let counts = r.dtheta[i] * dt / (TAU / 4096.0);
                    assert!((counts - counts.round()).abs() < 1e-6, "{counts}");
                    moved += usize::from(counts.round() != 0.0);
                }
            }
        }
        last = Some((t, r.theta, r.theta_m));
    }
    assert!(moved > 100, "the angles crossed counts only {moved} times");
}

#[test]
fn force_noise_and_bias_have_their_stated_statistics() {
    let (sigma, bias) = (0.02, [0.05, -0.03]);
    for bandwidth in [0.0, 100.0] {
        let p = SensorParams {
            force_noise: sigma,
            force_bias: bias,
            force_bandwidth: bandwidth,
            seed: 7,
            ..SensorParams::ideal()
        };
        let mut s = Sensor::new(p, ZERO).unwrap();
        let n = 40_000;
        let mut fx = Vec::with_capacity(n);
        let mut fy = Vec::with_capacity(n);
        let mut lag1 = 0.0;
        for k in 0..n {
            let r = s.sample(k as f64 * H, &truth(ZERO, [0.0; 2], [0.0; 2]));
            fx.push(r.f[0]);
            fy.push(r.f[1]);
            // A noisy channel gives no rate.
            assert_eq!(r.df, [0.0; 2]);
        }
        for k in 1..n {
            lag1 += (fx[k] - bias[0]) * (fx[k - 1] - bias[0]);
        }
        let (mx, sx) = mean_std(&fx);
        let (my, sy) = mean_std(&fy);
        // Means within 4 standard errors, standard deviations within 2 %.
        let se = sigma / (n as f64).sqrt();
        assert!((mx - bias[0]).abs() < 4.0 * se, "mean x {mx}");
        assert!((my - bias[1]).abs() < 4.0 * se, "mean y {my}");
        assert!((sx / sigma - 1.0).abs() < 0.02, "std x {sx}");
        assert!((sy / sigma - 1.0).abs() < 0.02, "std y {sy}");
        // White: independent between samples.
        let rho = lag1 / (n as f64 - 1.0) / (sx * sx);
        assert!(rho.abs() < 0.02, "lag-1 correlation {rho}");
    }
}

#[test]
fn the_force_sensor_has_its_stated_bandwidth() {
    // τ = 1/(2π f) = 10 samples.
    let f_c = 1.0 / (TAU * 10.0 * H);
    let p = SensorParams {
        force_bandwidth: f_c,
        ..SensorParams::ideal()
    };
    let mut s = Sensor::new(p, ZERO).unwrap();
    let step = [3.0, -2.0];
    let mut r = s.sample(0.0, &truth(ZERO, [0.0; 2], [0.0; 2]));
    assert_eq!(r.f, [0.0; 2]);
    for k in 1..=60 {
        r = s.sample(k as f64 * H, &truth(ZERO, [0.0; 2], step));
        // (29): 1 − e^{−k h / τ} of the step after k samples of it.
        let want = 1.0 - (-(k as f64) / 10.0).exp();
        for ((&f, &df), &x) in r.f.iter().zip(&r.df).zip(&step) {
            assert!((f / x - want).abs() < 1e-12, "k = {k}: {:?}", r.f);
            // (30): the rate of the filtered signal, 2π f (F − y).
            let rate = TAU * f_c * (x - f);
            assert!((df - rate).abs() < 1e-9 * rate.abs().max(1.0));
        }
        if k == 10 {
            assert!((r.f[0] / step[0] - (1.0 - (-1f64).exp())).abs() < 1e-12);
        }
    }
}

#[test]
fn a_delayed_sensor_reads_one_sample_late() {
    let p = SensorParams {
        link_counts: [4096.0; 2],
        force_noise: 0.01,
        delay: true,
        seed: 3,
        ..SensorParams::ideal()
    };
    let prompt = SensorParams { delay: false, ..p };
    let (mut late, mut now) = (
        Sensor::new(p, ZERO).unwrap(),
        Sensor::new(prompt, ZERO).unwrap(),
    );
    let mut previous = None;
    for k in 0..200 {
        let t = k as f64 * H;
        let x = truth([0.4 * t, ZERO[1] + t], [0.4, 1.0], [t, 0.0]);
        let a = late.sample(t, &x);
        let b = now.sample(t, &x);
        assert_eq!(a, previous.unwrap_or(b), "k = {k}");
        previous = Some(b);
    }
}

#[test]
fn the_noise_is_reproducible_and_survives_a_saved_state() {
    let p = SensorParams::paper_robot();
    let run = |seed: u64, n: usize| {
        let mut s = Sensor::new(SensorParams { seed, ..p }, ZERO).unwrap();
        (0..n)
            .map(|k| s.sample(k as f64 * H, &truth(ZERO, [0.0; 2], [1.0, 0.0])).f)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1, 300), run(1, 300));
    assert_ne!(run(1, 300), run(2, 300));
    let mut s = Sensor::new(p, ZERO).unwrap();
    let x = truth(ZERO, [0.0; 2], [1.0, 0.0]);
    for k in 0..100 {
        s.sample(k as f64 * H, &x);
    }
    let image = s.save_state();
    let rest: Vec<_> = (100..300).map(|k| s.sample(k as f64 * H, &x)).collect();
    let mut again = Sensor::new(p, ZERO).unwrap();
    again.restore_state(&image).unwrap();
    let replay: Vec<_> = (100..300).map(|k| again.sample(k as f64 * H, &x)).collect();
    assert_eq!(rest, replay);
    assert!(again.restore_state(&image[..image.len() - 1]).is_err());
    // Measuring is pure: asking twice at one sample changes nothing.
    let t = 0.3;
    assert_eq!(again.measure(t, &x), again.measure(t, &x));
}

fn inputs(q: [f64; 2], theta_m: [f64; 2], f: [f64; 2]) -> Inputs {
    Inputs {
        theta: q,
        dtheta: [9.0; 2],
        theta_m,
        dtheta_m: [9.0; 2],
        f,
        df: [9.0; 2],
    }
}

#[test]
fn the_estimator_lags_by_its_stated_lag() {
    for cutoff in [50.0, 150.0, 300.0] {
        // Each kind of channel at its own bandwidth: the link at the cutoff, the motor at twice
        // it, the force at half.
        let p = EstimatorParams {
            velocities: true,
            force_rate: true,
            cutoff_link: cutoff,
            cutoff_motor: 2.0 * cutoff,
            cutoff_force: 0.5 * cutoff,
        };
        let mut e = Estimator::new(p).unwrap();
        let stated = p.lags(H);
        // (32): ≈ 2/ω_o − h/2 while ω_o h is small (below 1 here; not at 600 Hz, ω_o h = 3.8,
        // where the first-order form no longer holds).
        for (&f, &lag) in p.cutoffs().iter().zip(&stated) {
            let w = TAU * f;
            if w * H < 1.0 {
                assert!(
                    (lag - (2.0 / w - H / 2.0)).abs() < 0.1 * lag,
                    "{f} Hz: {lag}"
                );
            }
        }
        // Constant acceleration on every channel: x = ½ a t².
        let a = [2.0, -1.0, 3.0, 0.5, 40.0, -10.0];
        let mut last = None;
        for k in 0..3000 {
            let t = k as f64 * H;
            let x = |i: usize| 0.5 * a[i] * t * t;
            let s = inputs([x(0), x(1)], [x(2), x(3)], [x(4), x(5)]);
            let y = e.estimate(t, &s);
            e.commit(t, &s);
            last = Some((t, y));
        }
        let (t, y) = last.unwrap();
        let rates = [
            y.dtheta[0],
            y.dtheta[1],
            y.dtheta_m[0],
            y.dtheta_m[1],
            y.df[0],
            y.df[1],
        ];
        for i in 0..6 {
            let measured = t - rates[i] / a[i];
            assert!(
                (measured - stated[i]).abs() < 1e-9,
                "cutoff {cutoff}, channel {i}: lag {measured} s, stated {} s",
                stated[i]
            );
        }
        // The signals themselves pass unchanged.
        assert_eq!(y.theta, [0.5 * a[0] * t * t, 0.5 * a[1] * t * t]);
    }
    // Exact formula of (32) from the α-β gains of (31).
    let (al, be) = alpha_beta(150.0, H);
    assert!((lag(150.0, H) - H * (al - 0.5 * be) / be).abs() < 1e-15);
}

#[test]
fn the_estimator_tracks_a_ramp_without_error_and_is_pure() {
    let p = EstimatorParams {
        velocities: true,
        force_rate: false,
        ..EstimatorParams::default()
    };
    let mut e = Estimator::new(p).unwrap();
    let v = [0.7, -0.2, 1.1, 0.4];
    let mut y = Inputs::default();
    for k in 0..500 {
        let t = k as f64 * H;
        let s = inputs([v[0] * t, v[1] * t], [v[2] * t, v[3] * t], [1.0, 2.0]);
        y = e.estimate(t, &s);
        assert_eq!(y, e.estimate(t, &s));
        e.commit(t, &s);
        // Off for the force rate: the input passes.
        assert_eq!(y.df, [9.0; 2]);
    }
    for (got, want) in [y.dtheta, y.dtheta_m].concat().iter().zip(v) {
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }
    // Off altogether: the inputs pass as they are.
    let off = Estimator::new(EstimatorParams::default()).unwrap();
    let s = inputs([0.1, 0.2], [0.3, 0.4], [0.5, 0.6]);
    assert_eq!(off.estimate(0.0, &s), s);
}

#[test]
fn the_gain_filter_has_its_time_constant() {
    let base = Gains::paper();
    let target = Gains {
        k_d: [100.0, 100.0],
        ..base
    };
    let tg = 0.05;
    let mut f = GainFilter::new(tg).unwrap();
    f.commit(0.0, &base);
    for k in 1..=200 {
        let t = k as f64 * H;
        let g = f.current(t, &target);
        // (33): 1 − e^{−t/T_g} of the step.
        let want = 35.0 + 65.0 * (1.0 - (-t / tg).exp());
        assert!((g.k_d[0] - want).abs() < 1e-9, "t = {t}: {}", g.k_d[0]);
        assert_eq!(g.d_d, base.d_d);
        f.commit(t, &target);
    }
    let mut now = GainFilter::new(0.0).unwrap();
    now.commit(0.0, &base);
    assert_eq!(now.current(H, &target), target);
}

/// The paper's experiment with the 3 N push held, and K_d stepped from 35 to 100 N/m at t = 2 s,
/// mid-push (ΔP ≈ 85 mm, where a change of stiffness moves τ_d most): the largest change of u
/// from one period to the next from the step on, and before it.
fn stiffness_step(time_constant: f64) -> (f64, f64, Vec<closed_loop::Sample>) {
    let mut controller = ControllerParams {
        // The paper's numbers: with the drives' 0.82 N.m joint 2 saturates under 3 N.
        u_max: flexjoint::control::PAPER_U_MAX,
        ..ControllerParams::default()
    };
    controller.gains.k_theta[1] = 2.0;
    let cfg = LoopConfig {
        controller,
        push: Push::constant([3.0, 0.0], 1.0, 4.0),
        duration: 4.0,
        gain_time_constant: time_constant,
        gain_schedule: vec![GainStep {
            t: 2.0,
            gains: Gains {
                k_d: [100.0, 100.0],
                k_theta: [4.5, 2.0],
                ..Gains::paper()
            },
        }],
        ..LoopConfig::default()
    };
    let samples = closed_loop::run(&cfg).unwrap();
    let du = |from: f64, to: f64| {
        samples
            .windows(2)
            .filter(|w| w[1].t >= from && w[1].t < to)
            .map(|w| {
                (0..2)
                    .map(|i| (w[1].outputs.u[i] - w[0].outputs.u[i]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    };
    (du(2.0 - 1e-9, 2.5), du(1.5, 2.0 - 1e-9), samples)
}

#[test]
fn a_stiffness_step_mid_push_is_smoothed_by_the_gain_filter() {
    let (at_once, before, _) = stiffness_step(0.0);
    assert!(at_once > 1.0, "the step at once is a bump: {at_once} N.m");
    for tg in [0.05, DEFAULT_GAIN_TIME_CONSTANT, 0.2] {
        let (smoothed, quiet, samples) = stiffness_step(tg);
        // (33): the first period carries 1 − e^{−h/T_g} of the step, and the law is nearly
        // linear in K_d over one period, so the largest change of u is that share of the jump
        // at once (within 10 %), and later periods carry less.
        let share = -(-H / tg).exp_m1();
        eprintln!(
            "K_d 35 -> 100 N/m at t = 2 s under 3 N: largest |du| per 1 ms period {at_once:.4} \
             N.m at once, {smoothed:.4} N.m through T_g = {tg} s ({share:.4} of it: \
             {:.4}); {quiet:.5} N.m before the step",
            share * at_once
        );
        assert_eq!(quiet, before);
        assert!(
            smoothed <= 1.1 * share * at_once,
            "T_g = {tg}: {smoothed} N.m > 1.1 x {share} x {at_once}"
        );
        assert!(
            smoothed >= 0.9 * share * at_once,
            "T_g = {tg}: {smoothed} N.m"
        );
        // The new stiffness holds: the tip settles at K_d⁻¹F = 30 mm.
        let end = samples.last().unwrap();
        let dx = end.outputs.p[0] - end.outputs.p_d[0];
        assert!((dx - 0.03).abs() < 0.03 * 0.05, "ΔP_x = {dx}");
    }
    // Smooth before the step: the bump is the step's.
    assert!(before < 1e-3, "{before} N.m before the step");
}

/// The HIL driver's simulated robot reads through the same sensor model as the plant FMU: the
/// angles it reports are on the encoders' grid, and its velocities the differences of counts.
#[test]
fn the_simulated_robot_reads_through_the_sensor_model() {
    use flexjoint::hil::driver::RobotDriver;
    use flexjoint::hil::sim::SimRobot;
    use flexjoint::plant::{PlantParams, ReferencePlant};
    let plant = PlantParams::default();
    let params = SensorParams {
        link_counts: [4096.0; 2],
        motor_counts: [40960.0; 2],
        velocity_from_counts: true,
        ..SensorParams::ideal()
    };
    let (dl, dm) = params.steps();
    let mut robot = SimRobot::with_sensor(
        ReferencePlant::new(plant).unwrap(),
        Sensor::new(params, plant.theta_0).unwrap(),
    );
    let mut twin = Sensor::new(params, plant.theta_0).unwrap();
    let mut shadow = ReferencePlant::new(plant).unwrap();
    robot.enable().unwrap();
    let mut moved = false;
    // The robot's sample times are its periods summed, as here.
    let mut t = 0.0;
    for _ in 0..300 {
        let r = robot.read().unwrap();
        let want = twin.sample(t, &shadow.truth([0.0; 2]));
        for i in 0..2 {
            for (x, step) in [(r.theta[i], dl[i]), (r.theta_m[i], dm[i])] {
                let n = (x - plant.theta_0[i]) / step;
                assert!((n - n.round()).abs() < 1e-6, "off the grid: {n}");
            }
        }
        assert_eq!(
            (r.theta, r.dtheta, r.theta_m, r.dtheta_m),
            (want.theta, want.dtheta, want.theta_m, want.dtheta_m)
        );
        moved |= r.dtheta != [0.0; 2];
        robot.write_torque([0.3, 0.05]).unwrap();
        robot.advance(H);
        shadow.step([0.3, 0.05], [0.0; 2], H);
        t += H;
    }
    assert!(moved, "the arm never crossed a count");
}
