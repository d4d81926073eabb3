//! The ImpedanceController FMU: the corrected law of docs/control-law.md (12)–(14) bound to the
//! FMI layer.
//!
//! The law has no state of its own: u is a pure function of the inputs, the parameters and the
//! communication point t (docs/control-law.md, "Derivatives: exact, not numerical"), so the
//! outputs are recomputed whenever an input, a parameter or t changed. Two options add state
//! between samples (docs/control-law.md (31)–(33)): the estimator of velocities and force rate,
//! and the filter through which changed gains reach the law. Both are evaluated at t as pure
//! functions of their committed state (outputs may be asked for again and again at one
//! communication point), committed in `do_step`, saved and restored with the FMU state and
//! cleared by fmi2Reset. Off (their defaults), `do_step` only advances t.
//!
//! The controller is not declared as a clocked (sampled) component: in Co-Simulation a
//! time-based clock needs Event Mode in the importer (`hasEventMode`, `eventModeUsed`), which
//! importers do not drive by default (fmpy's `simulate_fmu` instantiates with `eventModeUsed =
//! false`), and a master running the FMU at its 1 ms period gets that period from
//! `DefaultExperiment stepSize` exactly as with FMI 2.0. The law is evaluated at every
//! communication point either way.

use super::arm::{AXIS, JOINT};
use crate::control::stability::{Class, StabilityReport, MAX_DELAY_STEPS};
use crate::control::{
    Controller, ControllerParams, CosineLine, Estimator, EstimatorParams, GainFilter, Gains,
    Inputs, Path,
};
use crate::fmi::model::{self, Context, Model, ModelEntry, ModelError, Reader, StepOutcome};
use crate::fmi::table::{
    expect, fixed_parameter, pair, parameter, parameter_pair, LogCategory, ModelDescription,
    TableBuilder, Value, Variability, Vr,
};
use num_dual::Dual64;
use std::sync::OnceLock;

pub const ENTRY: ModelEntry = ModelEntry {
    description,
    build: build_description,
    instantiate: model::instantiate_default::<ControllerFmu>,
};

// Value references, in table order (checked when the table is built).
crate::vr_layout! {
    pub THETA: 2,
    pub DTHETA: 2,
    pub THETA_M: 2,
    pub DTHETA_M: 2,
    pub F: 2,
    pub DF: 2,
    pub U: 2,
    pub P: 2,
    pub P_D: 2,
    pub TAU_D: 2,
    pub E_TAU: 2,
    pub V: 1,
    pub SATURATED: 1,
    pub L: 2,
    pub M: 2,
    pub LC: 2,
    pub I: 2,
    pub M_ELBOW: 1,
    pub M_TIP: 1,
    pub G: 1,
    pub K: 2,
    pub I_M: 2,
    pub D_D: 2,
    pub K_D: 2,
    pub K_TAU: 2,
    pub K_THETA: 2,
    pub P_O: 2,
    pub P_F: 2,
    pub T_F: 1,
    pub U_MAX: 2,
    pub SAMPLING_RATIO: 2,
    pub ESTIMATE_VELOCITIES: 1,
    pub ESTIMATE_DF: 1,
    pub ESTIMATOR_CUTOFF_LINK: 1,
    pub ESTIMATOR_CUTOFF_MOTOR: 1,
    pub ESTIMATOR_CUTOFF_DF: 1,
    pub GAIN_TIME_CONSTANT: 1,
    pub STABILITY_RADIUS: 2,
    pub COUPLING_DELAY_STEPS: 1,
    pub SENSOR_DELAY_STEPS: 1,
    pub LOOP_DELAY_STEPS: 1,
    pub STRICT_STABILITY: 1,
}

/// The twelve inputs, `[THETA, U)`, in the order of [`Inputs::named`].
pub const INPUTS: std::ops::Range<Vr> = THETA..U;

/// Log categories of this model, besides the layer's standard ones.
pub const LOG_SAMPLING: &str = "logSampling";
pub const LOG_SATURATION: &str = "logSaturation";

pub fn description() -> &'static ModelDescription {
    static CELL: OnceLock<ModelDescription> = OnceLock::new();
    model::cached(&CELL, build_description)
}

/// The parameters the FMU ships with: the paper's experiment with [`Gains::shipped`].
pub fn default_params() -> ControllerParams {
    ControllerParams {
        gains: Gains::shipped(),
        ..ControllerParams::default()
    }
}

fn build_description() -> ModelDescription {
    let ctl = default_params();
    let (arm, gains) = (ctl.arm, ctl.gains);
    let Path::Cosine(line) = ctl.path else {
        unreachable!("the default path is the paper's cosine line")
    };
    let start = Inputs::default();
    let mut b = TableBuilder::new();
    let (axis, joint) = (AXIS, JOINT);

    pair(&mut b, THETA, "theta", |b, n, i| {
        b.real_input(
            n,
            "rad",
            start.theta[i],
            &format!("link angle q of {}", joint[i]),
        )
    });
    pair(&mut b, DTHETA, "dtheta", |b, n, i| {
        b.real_input(
            n,
            "rad/s",
            start.dtheta[i],
            &format!("link velocity of {}", joint[i]),
        )
    });
    pair(&mut b, THETA_M, "theta_m", |b, n, i| {
        let d = format!("motor angle after the gear of {}", joint[i]);
        b.real_input(n, "rad", start.theta_m[i], &d)
    });
    pair(&mut b, DTHETA_M, "dtheta_m", |b, n, i| {
        let d = format!("motor velocity after the gear of {}", joint[i]);
        b.real_input(n, "rad/s", start.dtheta_m[i], &d)
    });
    pair(&mut b, F, "F", |b, n, i| {
        let d = format!("force on the end effector, workspace {}", axis[i]);
        b.real_input(n, "N", start.f[i], &d)
    });
    pair(&mut b, DF, "dF", |b, n, i| {
        let d = format!(
            "rate of the end-effector force, workspace {}; 0 when unknown \
             (fmi2SetRealInputDerivatives of F[{}] sets it too)",
            axis[i],
            i + 1
        );
        b.real_input(n, "N/s", start.df[i], &d)
    });

    // Direct feedthrough (docs/control-law.md (20), (21)): u needs q̈ and q⃛, so every input; the
    // first law needs q and q̇ only; θ̇_Md needs q̈ (θ_M and F) but not θ̇_M or Ḟ.
    let range = |from: Vr, to: Vr| (from..to).collect::<Vec<_>>();
    let all = range(THETA, DF + 2);
    let q_only = range(THETA, THETA + 2);
    let q_qd = range(THETA, DTHETA + 2);
    let e_tau = range(THETA, THETA_M + 2);
    let lyapunov = range(THETA, F + 2);
    pair(&mut b, U, "u", |b, n, i| {
        let d = format!(
            "motor torque command of {}, within +-u_max[{}]",
            joint[i],
            i + 1
        );
        b.real_output(n, Some("N.m"), Some(all.clone()), &d)
    });
    pair(&mut b, P, "p", |b, n, i| {
        let d = format!("end-effector position P = f(q), workspace {}", axis[i]);
        b.real_output(n, Some("m"), Some(q_only.clone()), &d)
    });
    pair(&mut b, P_D, "p_d", |b, n, i| {
        let d = format!(
            "planned end-effector position P_d(t), workspace {}",
            axis[i]
        );
        b.real_output(n, Some("m"), Some(vec![]), &d)
    });
    pair(&mut b, TAU_D, "tau_d", |b, n, i| {
        let d = format!("desired spring torque (first law) of {}", joint[i]);
        b.real_output(n, Some("N.m"), Some(q_qd.clone()), &d)
    });
    pair(&mut b, E_TAU, "e_tau", |b, n, i| {
        let d = format!(
            "spring-torque error K(theta_m - theta) - tau_d of {}",
            joint[i]
        );
        b.real_output(n, Some("N.m"), Some(e_tau.clone()), &d)
    });
    expect(
        b.real_output(
            "V",
            None,
            Some(lyapunov),
            "value of the Lyapunov function (18); mixed units, compare it with itself only",
        ),
        V,
        "V",
    );
    expect(
        b.boolean_output(
            "saturated",
            Some(all),
            "true while a torque limit u_max is active on either joint",
        ),
        SATURATED,
        "saturated",
    );

    let fixed = Variability::Fixed;
    let tunable = Variability::Tunable;
    super::arm::declare(&mut b, L, &arm, &joint);
    parameter_pair(&mut b, D_D, "D_d", "N.s/m", gains.d_d, tunable, |i| {
        format!("desired workspace damping along {}", axis[i])
    });
    parameter_pair(&mut b, K_D, "K_d", "N/m", gains.k_d, tunable, |i| {
        format!("desired workspace stiffness along {}", axis[i])
    });
    parameter_pair(&mut b, K_TAU, "K_tau", "1/s", gains.k_tau, tunable, |i| {
        format!("spring-torque error gain of {} (second law)", joint[i])
    });
    parameter_pair(
        &mut b,
        K_THETA,
        "K_theta",
        "N.m.s/rad",
        gains.k_theta,
        tunable,
        |i| {
            format!(
                "motor-velocity error gain of {} (third law); its sampled loop's margin is \
                 stability_radius, and the caution names the largest stable K_theta",
                joint[i]
            )
        },
    );
    parameter_pair(&mut b, P_O, "p_o", "m", line.p_o, fixed, |i| {
        format!("start of the planned straight line, workspace {}", axis[i])
    });
    parameter_pair(&mut b, P_F, "p_f", "m", line.p_f, fixed, |i| {
        format!("end of the planned straight line, workspace {}", axis[i])
    });
    parameter(
        &mut b,
        T_F,
        "t_f",
        "s",
        line.t_f,
        fixed,
        "duration of the cosine blend; the path holds p_f after t_f",
    );
    parameter_pair(&mut b, U_MAX, "u_max", "N.m", ctl.u_max, tunable, |i| {
        format!("torque limit of {}; u is clipped to +-u_max", joint[i])
    });

    pair(&mut b, SAMPLING_RATIO, "sampling_ratio", |b, n, i| {
        let d = format!(
            "K_theta*h/I_M of {} at the last step size h (before the first step: the default \
             experiment's), the rotor-only measure of docs/control-law.md (24); the loop's \
             margin, estimator and delays included, is stability_radius (38)",
            joint[i]
        );
        b.real_output(n, Some("1"), Some(vec![]), &d)
    });

    declare_online(&mut b);
    declare_stability(&mut b);

    let mut d = super::arm::description(
        "ImpedanceController",
        "Backstepping impedance controller for a 2-link flexible-joint arm \
         (Jiang & Irie 2020, corrected)",
        &[
            &super::arm::UNITS[..],
            &["N.s/m", "N/m", "1/s", "N.m.s/rad", "s", "1"],
        ]
        .concat(),
        b,
        EQUATIONS_HTML,
    );
    d.log_categories.extend([
        LogCategory {
            name: LOG_SAMPLING,
            description: "sampled-data caution: K_theta*h/I_M of a joint crossed 1 or 2 at this \
                          step size (logged once per change, at Warning level; the call stays OK)",
        },
        LogCategory {
            name: LOG_SATURATION,
            description: "a torque limit u_max became active or was released",
        },
    ]);
    d.capabilities.can_interpolate_inputs = true;
    d.capabilities.can_get_and_set_fmu_state = true;
    d.capabilities.can_serialize_fmu_state = true;
    d.capabilities.provides_directional_derivative = true;
    d
}

/// The estimator and the gain smoothing (docs/control-law.md (31)–(33)), at the end of the
/// table; off and immediate by default, so the law is the pure function of its inputs it was.
fn declare_online(b: &mut TableBuilder) {
    let est = EstimatorParams::default();
    fixed_parameter(
        b,
        ESTIMATE_VELOCITIES,
        "estimate_velocities",
        Value::Boolean(est.velocities),
        None,
        "estimate the link and motor velocities from the sampled theta and theta_m (an \
         alpha-beta observer, docs/control-law.md (31)) and ignore the dtheta and dtheta_m \
         inputs: for robots that give only angles",
    );
    fixed_parameter(
        b,
        ESTIMATE_DF,
        "estimate_dF",
        Value::Boolean(est.force_rate),
        None,
        "estimate the force rate from the sampled F (docs/control-law.md (31)) and ignore \
         the dF input",
    );
    let h = STEP_SIZE;
    for (name, vr, value, what) in [
        (
            "estimator_cutoff_link",
            ESTIMATOR_CUTOFF_LINK,
            est.cutoff_link,
            "the link angles theta",
        ),
        (
            "estimator_cutoff_motor",
            ESTIMATOR_CUTOFF_MOTOR,
            est.cutoff_motor,
            "the motor angles theta_m; keep 2 pi f_o above K_theta/I_M of joint 2",
        ),
        (
            "estimator_cutoff_dF",
            ESTIMATOR_CUTOFF_DF,
            est.cutoff_force,
            "the force F",
        ),
    ] {
        let d = format!(
            "bandwidth f_o of the estimator on {what} (double pole at 2 pi f_o): its rates lag \
             a steadily accelerating signal by about 2/(2 pi f_o) - h/2 \
             (docs/control-law.md (32)); {:.2} ms at the default and h = {} ms",
            1e3 * crate::control::online::lag(value, h),
            1e3 * h
        );
        fixed_parameter(b, vr, name, Value::Real(value), Some("Hz"), &d).bounds(Some(1e-3), None);
    }
    fixed_parameter(
        b,
        GAIN_TIME_CONSTANT,
        "gain_time_constant",
        Value::Real(crate::control::DEFAULT_GAIN_TIME_CONSTANT),
        Some("s"),
        "time constant T_g of the first-order filter through which a change of the tunable \
         gains D_d, K_d, K_tau, K_theta reaches the law (docs/control-law.md (33)): the \
         first period after a step carries about h/T_g of it; 0: at once, a bump",
    )
    .bounds(Some(0.0), None);
}

/// The sampled motor loop's margin (docs/control-law.md (34)–(40)) and what it depends on that
/// the FMU cannot see: the master's coupling, the sensor's delay, an extra loop delay.
fn declare_stability(b: &mut TableBuilder) {
    pair(b, STABILITY_RADIUS, "stability_radius", |b, n, i| {
        let d = format!(
            "spectral radius of the sampled motor loop of {} as configured: gains, step h (the \
             last step's; before the first, the default experiment's), estimator, delays \
             (docs/control-law.md (38)); <= {} stable, below 1 poorly damped, 1 or more \
             unstable (39); the largest finite number where it cannot be computed",
            JOINT[i],
            crate::control::STABLE_RADIUS
        );
        b.real_output(n, Some("1"), Some(vec![]), &d)
    });
    fixed_parameter(
        b,
        COUPLING_DELAY_STEPS,
        "coupling_delay_steps",
        Value::Integer(1),
        None,
        "how the master feeds u to the plant: 0 in the same step (Gauss-Seidel, the declared \
         feedthrough honoured), 1 one step later (Jacobi: libcosim, fmpy's simulate_ssp, \
         OMSimulator's default); FMI gives the FMU no way to know, so the default is the safe 1 \
         (docs/coupling.md)",
    )
    .bounds(Some(0.0), Some(1.0));
    fixed_parameter(
        b,
        SENSOR_DELAY_STEPS,
        "sensor_delay_steps",
        Value::Integer(0),
        None,
        "periods by which the measurements arrive late (1 for the plant's sensor_delay = true), \
         for stability_radius",
    )
    .bounds(Some(0.0), Some(MAX_DELAY_STEPS as f64));
    fixed_parameter(
        b,
        LOOP_DELAY_STEPS,
        "loop_delay_steps",
        Value::Integer(0),
        None,
        "further delay of the loop in periods (an HIL session's agreed command delay), for \
         stability_radius",
    )
    .bounds(Some(0.0), Some(MAX_DELAY_STEPS as f64));
    fixed_parameter(
        b,
        STRICT_STABILITY,
        "strict_stability",
        Value::Boolean(false),
        None,
        "refuse (Error) to leave initialization, and any later step, while a joint's \
         stability_radius is 1 or more; the log line says which gain or cutoff to change",
    );
}

/// The equations, for `documentation/index.html` (docs/control-law.md (11)–(14)).
const EQUATIONS_HTML: &str = r#"<h2>Equations</h2>
<p>The corrected backstepping impedance law of Jiang &amp; Irie (2020). q = theta, P = f(q) the
end-effector position, J its Jacobian, M, C, g the link-side inertia, Coriolis (from the
Christoffel symbols of M) and gravity terms, K the joint stiffness, I_M the reflected motor
inertia, P_d the planned path.</p>
<pre>
Reference joint motion:  qdot_r = J^-1 Pdot_d,   qddot_r = J^-1 (Pddot_d - Jdot qdot_r)
First law:   tau_d = M qddot_r + C(q, qdot) qdot_r + g(q) - J^T (D_d dPdot + K_d dP),
             dP = P - P_d,  dPdot = Pdot - Pdot_d
Spring torque error:  e_tau = K (theta_m - q) - tau_d
Second law:  dtheta_md = qdot + K^-1 (taudot_d - K_tau e_tau - J^-1 dPdot)
Third law:   u = I_M dtheta_md' - K_theta e_theta + tau_d,   e_theta = dtheta_m - dtheta_md
Torque limit: u is clipped to [-u_max, u_max]; `saturated` tells when.
Lyapunov function (18): V = 1/2 dPdot^T M_P dPdot + 1/2 dP^T K_d dP + 1/2 e_tau^T e_tau
                           + 1/2 e_theta^T K I_M e_theta
Path: P_d = p_o + 1/2 (p_f - p_o)(1 - cos(pi t / t_f)) for t &lt; t_f, p_f afterwards.
</pre>
<p>Options for real signals (docs/control-law.md (31)-(33)): estimate_velocities and estimate_dF
replace the rate inputs by an alpha-beta observer on the sampled angles and force (bandwidths
estimator_cutoff_link, estimator_cutoff_motor, estimator_cutoff_dF); a change of the tunable gains reaches the law through a first-order filter of
time constant gain_time_constant. Both are part of the FMU state and are reset by fmi2Reset.</p>
<p>taudot_d and dtheta_md' are exact time derivatives along the model flow,
qddot = M^-1 (K (theta_m - q) + J^T F - C qdot - g), its derivative using dtheta_m and dF
(forward-mode automatic differentiation), not numerical differences. Every output is a pure
function of the inputs, the parameters and the communication point t: a master sets the inputs at
t, reads u at the same t, then calls fmi2DoStep(t, h).</p>
<p>Sampled-data caution: at step h the motor loop is stable only while K_theta h / I_M &lt; 2 and
well damped below 1; the FMU logs a warning (category logSampling) when a step exceeds it. With the
default I_M[2] = 0.003 and K_theta[2] = 4.5 at h = 1 ms the ratio is 1.5: stable when u reaches the
plant in the same step, divergent behind a one-step delay (a Jacobi master). K_theta[2] = 2 is
stable either way.</p>
"#;

/// One instance of the controller.
#[derive(Debug, Default)]
pub struct ControllerFmu {
    /// Built from the parameters by `parameters_changed`; its gains are the smoothed ones of the
    /// current communication point (the targets are in the values).
    controller: Option<Controller>,
    /// The estimator of velocities and force rate, and the gain filter (docs/control-law.md
    /// (31), (33)): built once from their fixed parameters, their state committed in `do_step`.
    estimator: Option<Estimator>,
    gain_filter: Option<GainFilter>,
    /// The communication step size of the last step (the default experiment's before the first),
    /// for `sampling_ratio`.
    h: Option<f64>,
    /// The sampled-data class of each joint last logged (0 well damped, 1 feedthrough only,
    /// 2 unstable), to log once per change and not once per step or per ulp of h.
    logged_class: Option<[u8; 2]>,
    /// Whether a torque limit was active at the last output update (to log changes only).
    was_saturated: bool,
    /// What the sampled motor loop's radius depends on besides gains and step: the estimator's
    /// motor bandwidth when it estimates rates, the delay in periods, strictness.
    loop_setup: LoopSetup,
    /// The last radii and the loops they were computed for, so that an unchanged loop costs
    /// nothing per step (docs/control-law.md (38)).
    radii: Option<([crate::control::MotorLoop; 2], [f64; 2])>,
}

#[derive(Debug, Default, Clone, Copy, PartialEq)]
struct LoopSetup {
    motor_cutoff: Option<f64>,
    delay_steps: usize,
    strict: bool,
}

fn loop_setup_from(ctx: &Context<'_>) -> Result<LoopSetup, ModelError> {
    let v = &*ctx.values;
    let est = estimator_params_from(ctx);
    let steps =
        [COUPLING_DELAY_STEPS, SENSOR_DELAY_STEPS, LOOP_DELAY_STEPS].map(|vr| v.integer(vr));
    let names = [
        "coupling_delay_steps",
        "sensor_delay_steps",
        "loop_delay_steps",
    ];
    for (n, x) in names.iter().zip(steps) {
        if x < 0 {
            return Err(refused(format!("{n} = {x} must be 0 or more")));
        }
    }
    if steps[0] > 1 {
        return Err(refused(format!(
            "coupling_delay_steps = {} must be 0 (same step) or 1 (one step later)",
            steps[0]
        )));
    }
    let delay_steps = steps.iter().map(|&x| x as usize).sum::<usize>();
    if delay_steps > MAX_DELAY_STEPS {
        return Err(refused(format!(
            "coupling_delay_steps + sensor_delay_steps + loop_delay_steps = {delay_steps} is \
             more than {MAX_DELAY_STEPS} periods"
        )));
    }
    Ok(LoopSetup {
        motor_cutoff: est.velocities.then_some(est.cutoff_motor),
        delay_steps,
        strict: v.boolean(STRICT_STABILITY),
    })
}

fn estimator_params_from(ctx: &Context<'_>) -> EstimatorParams {
    let v = &*ctx.values;
    EstimatorParams {
        velocities: v.boolean(ESTIMATE_VELOCITIES),
        force_rate: v.boolean(ESTIMATE_DF),
        cutoff_link: v.real(ESTIMATOR_CUTOFF_LINK),
        cutoff_motor: v.real(ESTIMATOR_CUTOFF_MOTOR),
        cutoff_force: v.real(ESTIMATOR_CUTOFF_DF),
    }
}

fn params_from(ctx: &Context<'_>) -> ControllerParams {
    let v = &*ctx.values;
    ControllerParams {
        arm: super::arm::read(v, L),
        gains: Gains {
            d_d: v.real2(D_D),
            k_d: v.real2(K_D),
            k_tau: v.real2(K_TAU),
            k_theta: v.real2(K_THETA),
        },
        path: Path::Cosine(CosineLine {
            p_o: v.real2(P_O),
            p_f: v.real2(P_F),
            t_f: v.real(T_F),
        }),
        u_max: v.real2(U_MAX),
        ..ControllerParams::default()
    }
}

fn inputs_from(ctx: &Context<'_>) -> Inputs {
    Inputs::from_array(std::array::from_fn(|i| ctx.values.real(THETA + i as Vr)))
}

fn refused(e: impl std::fmt::Display) -> ModelError {
    ModelError::error(
        model::category::ERROR,
        format!("{e}; set a valid value (docs/interface.md, section ImpedanceController)"),
    )
}

fn unchecked() -> ModelError {
    ModelError::error(
        model::category::ERROR,
        "the controller's parameters were never checked",
    )
}

impl ControllerFmu {
    /// The spectral radius of each joint's sampled motor loop (docs/control-law.md (38)),
    /// recomputed only when a gain, the step or the setup changed.
    fn radii(&mut self, loops: [crate::control::MotorLoop; 2]) -> [f64; 2] {
        match &self.radii {
            Some((l, r)) if *l == loops => *r,
            _ => {
                // No radius: the loop's eigenvalues cannot be computed (a gain, a rotor or a
                // step so far from any physical value that its matrix overflows or degenerates;
                // found by the fuzz target fmi_calls). Reported as unstable, the largest finite
                // number, since no output is ever non-finite (docs/status-policy.md).
                let r = loops.map(|l| l.radius().map_or(f64::MAX, |r| r.radius));
                self.radii = Some((loops, r));
                r
            }
        }
    }

    /// The loops of the current controller at step h.
    fn loops(c: &Controller, setup: &LoopSetup, h: f64) -> [crate::control::MotorLoop; 2] {
        c.motor_loops(h, setup.motor_cutoff, setup.delay_steps)
    }

    /// The controller with the gains of time t, and the inputs the law gets at t (estimated
    /// rates where the estimator is on).
    fn at(&mut self, ctx: &Context<'_>) -> Result<(&Controller, Inputs), ModelError> {
        let target = params_from(ctx).gains;
        let (Some(c), Some(e), Some(g)) = (
            self.controller.as_mut(),
            self.estimator.as_ref(),
            self.gain_filter.as_ref(),
        ) else {
            return Err(unchecked());
        };
        c.set_gains(g.current(ctx.time, &target));
        Ok((c, e.estimate(ctx.time, &inputs_from(ctx))))
    }
}

impl Model for ControllerFmu {
    fn parameters_changed(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let c = Controller::new(params_from(ctx)).map_err(refused)?;
        // Fixed parameters: these change only before initialization ends (or by a restored
        // state, which brings their state back afterwards); a tunable gain keeps their state.
        let est = estimator_params_from(ctx);
        let tg = ctx.values.real(GAIN_TIME_CONSTANT);
        let estimator = match self.estimator.take() {
            Some(e) if *e.params() == est => e,
            _ => Estimator::new(est).map_err(refused)?,
        };
        let gain_filter = match self.gain_filter.take() {
            Some(g) if g.time_constant() == tg => g,
            _ => GainFilter::new(tg).map_err(refused)?,
        };
        self.loop_setup = loop_setup_from(ctx)?;
        self.controller = Some(c);
        self.estimator = Some(estimator);
        self.gain_filter = Some(gain_filter);
        Ok(())
    }

    fn exit_initialization(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        if !self.loop_setup.strict {
            return Ok(());
        }
        // Before the first step the step size is the default experiment's (FMI gives the FMU
        // no other before doStep); a different step is checked again at every doStep.
        let h = self.h.unwrap_or(super::arm::EXPERIMENT.step_size);
        let setup = self.loop_setup;
        let (c, _) = self.at(ctx)?;
        let loops = Self::loops(c, &setup, h);
        let radii = self.radii(loops);
        match radii.iter().position(|&r| Class::of(r) == Class::Unstable) {
            Some(i) => Err(strict_refusal(i, loops[i], "initialization")),
            None => Ok(()),
        }
    }

    fn update_outputs(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let h = self.h.unwrap_or(super::arm::EXPERIMENT.step_size);
        let setup = self.loop_setup;
        let (c, x) = self.at(ctx)?;
        let out = c.evaluate(ctx.time, &x).map_err(|e| {
            ModelError::error(model::category::ERROR, format!("t = {}: {e}", ctx.time))
        })?;
        let ratios = c.sampling_ratios(h);
        let loops = Self::loops(c, &setup, h);
        let radii = self.radii(loops);
        let v = &mut *ctx.values;
        v.set_real2(U, out.u);
        v.set_real2(P, out.p);
        v.set_real2(P_D, out.p_d);
        v.set_real2(TAU_D, out.tau_d);
        v.set_real2(E_TAU, out.e_tau);
        v.set_real(V, out.v);
        v.set_boolean(SATURATED, out.saturated);
        v.set_real2(SAMPLING_RATIO, ratios);
        v.set_real2(STABILITY_RADIUS, radii);
        if out.saturated != self.was_saturated && ctx.log.enabled(LOG_SATURATION) {
            let msg = if out.saturated {
                format!(
                    "t = {}: torque limit active, u before the limit = ({:.4}, {:.4}) N.m",
                    ctx.time, out.u_unlimited[0], out.u_unlimited[1]
                )
            } else {
                format!("t = {}: torque limit released", ctx.time)
            };
            ctx.log.log(model::Status::Ok, LOG_SATURATION, &msg);
        }
        self.was_saturated = out.saturated;
        Ok(())
    }

    fn do_step(&mut self, ctx: &mut Context<'_>, h: f64) -> Result<StepOutcome, ModelError> {
        // The sample of t is committed as the step from t is taken: the estimator's channels
        // and the smoothed gains move on only here (docs/control-law.md (31), (33)).
        let target = params_from(ctx).gains;
        let raw = inputs_from(ctx);
        let before = self.logged_class.unwrap_or([0; 2]);
        let setup = self.loop_setup;
        let (c, _) = self.at(ctx)?;
        // An expected condition of the gains, the master's step and the loop's setup, not a
        // failure of the step: logged when a joint's class changes (a new step size, gains that
        // moved, smoothed or not), shown in stability_radius, and the step is OK unless the user
        // asked for strict_stability (docs/status-policy.md).
        let loops = Self::loops(c, &setup, h);
        let radii = self.radii(loops);
        let class = radii.map(|r| Class::of(r).code());
        for (i, (&now, &was)) in class.iter().zip(&before).enumerate() {
            if now == was {
                continue;
            }
            // The proposals (a bisection each) only when a class changed: not on every cycle.
            let line = match StabilityReport::of(i + 1, loops[i]) {
                Some(r) if r.class != Class::Stable => r.to_string(),
                _ => format!(
                    "the sampled motor loop of joint {} is stable again (spectral radius {:.4})",
                    i + 1,
                    radii[i]
                ),
            };
            let status = if now == Class::Stable.code() {
                model::Status::Ok
            } else {
                model::Status::Warning
            };
            ctx.log.log(
                status,
                LOG_SAMPLING,
                &format!("t = {}, step h = {h} s: {line}", ctx.time),
            );
        }
        if self.loop_setup.strict {
            if let Some(i) = class.iter().position(|&c| c == Class::Unstable.code()) {
                return Err(strict_refusal(
                    i,
                    loops[i],
                    &format!("t = {}, step h = {h} s", ctx.time),
                ));
            }
        }
        if let (Some(e), Some(g)) = (self.estimator.as_mut(), self.gain_filter.as_mut()) {
            e.commit(ctx.time, &raw);
            g.commit(ctx.time, &target);
        }
        self.logged_class = Some(class);
        self.h = Some(h);
        Ok(StepOutcome::Complete)
    }

    fn set_input_derivative(
        &mut self,
        ctx: &mut Context<'_>,
        vr: Vr,
        order: i32,
        value: f64,
    ) -> Result<(), ModelError> {
        // Only Ḟ enters the law (q⃛ needs it). The controller is evaluated at communication points
        // only, so derivatives of the other inputs (whose rates are inputs of their own) and
        // higher orders have nothing to interpolate: they are accepted and not used, as a master
        // that sends derivatives of every input expects.
        if (vr == F || vr == F2) && order == 1 {
            ctx.values.set_real(DF + (vr - F), value);
        }
        Ok(())
    }

    fn directional_derivative(
        &mut self,
        ctx: &mut Context<'_>,
        unknowns: &[Vr],
        knowns: &[Vr],
        dv_known: &[f64],
        dv_unknown: &mut [f64],
    ) -> Result<(), ModelError> {
        let raw = inputs_from(ctx);
        Controller::check_inputs(ctx.time, &raw)
            .map_err(|e| ModelError::error(model::category::ERROR, e.to_string()))?;
        let gains = self
            .estimator
            .as_ref()
            .map_or([0.0; 6], |e| e.rate_gains(ctx.time));
        let est = self.estimator.as_ref().map(|e| *e.params());
        let (c, x) = self.at(ctx)?;
        let mut seed = [0.0; 12];
        for (&vr, &dv) in knowns.iter().zip(dv_known) {
            if !INPUTS.contains(&vr) {
                return Err(ModelError::error(
                    model::category::ERROR,
                    format!("value reference {vr} is no input of the controller"),
                ));
            }
            seed[(vr - THETA) as usize] += dv;
        }
        // An estimated rate moves with its signal by ∂v̂/∂x = β/dt (docs/control-law.md (31))
        // and not with its ignored input.
        if let Some(est) = est {
            // (rate input, signal input, first estimator channel) of each pair.
            let follow = |seed: &mut [f64; 12], rate: usize, signal: usize, channel: usize| {
                for i in 0..2 {
                    seed[rate + i] = gains[channel + i] * seed[signal + i];
                }
            };
            if est.velocities {
                follow(&mut seed, 2, 0, 0);
                follow(&mut seed, 6, 4, 2);
            }
            if est.force_rate {
                follow(&mut seed, 10, 8, 4);
            }
        }
        let base = x.to_array();
        let xd = crate::control::InputsOf::from_array(std::array::from_fn(|i| {
            Dual64::new(base[i], seed[i])
        }));
        let terms = c.law(Dual64::from(ctx.time), &xd);
        let u_re = terms.u.0.map(|d| d.re);
        let (u_lim, _) = c.limit(u_re);
        for (out, &vr) in dv_unknown.iter_mut().zip(unknowns) {
            let j = |base: Vr| (vr - base) as usize;
            *out = match vr {
                // A clipped joint's torque does not move with the inputs.
                U | U2 if u_lim[j(U)] != u_re[j(U)] => 0.0,
                U | U2 => terms.u.0[j(U)].eps,
                P | P2 => terms.p.0[j(P)].eps,
                P_D | P_D2 => terms.p_d.0[j(P_D)].eps,
                TAU_D | TAU_D2 => terms.tau_d.0[j(TAU_D)].eps,
                E_TAU | E_TAU2 => terms.e_tau.0[j(E_TAU)].eps,
                V => terms.v.eps,
                // K_theta h / I_M: parameters and the step size only.
                SAMPLING_RATIO | SAMPLING_RATIO2 => 0.0,
                STABILITY_RADIUS | STABILITY_RADIUS2 => 0.0,
                _ => {
                    return Err(ModelError::error(
                        model::category::ERROR,
                        format!("value reference {vr} is no Real output of the controller"),
                    ))
                }
            };
        }
        Ok(())
    }

    fn restore_state(
        &mut self,
        ctx: &mut Context<'_>,
        r: &mut Reader<'_>,
    ) -> Result<(), ModelError> {
        let bad = |e: String| ModelError::error(model::category::ERROR, e);
        let corrupt =
            || bad("this FMU state cannot be restored: its controller part is corrupt".into());
        let flags = r.bytes(1).map_err(bad)?[0];
        let h = r.f64().map_err(bad)?;
        let class = r.bytes(2).map_err(bad)?;
        let mut numbers = [0.0; ONLINE_STATE];
        for x in &mut numbers {
            *x = r.f64().map_err(bad)?;
        }
        if flags > 0b111 || class.iter().any(|&c| c > 2) || !(h.is_nan() || h > 0.0) {
            return Err(corrupt());
        }
        let (est, filt) = numbers.split_at(ESTIMATOR_STATE);
        let est: [f64; ESTIMATOR_STATE] = est.try_into().expect("split");
        let filt: [f64; ONLINE_STATE - ESTIMATOR_STATE] = filt.try_into().expect("split");
        // A state is a time (NaN: no sample yet) and that many finite numbers.
        let valid = |s: &[f64]| {
            if s[0].is_nan() {
                s[1..].iter().all(|x| x.is_nan())
            } else {
                s.iter().all(|x| x.is_finite())
            }
        };
        // The smoothed gains are gains: positive, as the parameters' own check wants them
        // (a negative one would make the law's stability and its margin meaningless).
        let gains_ok = filt[0].is_nan() || filt[1..].iter().all(|g| *g > 0.0);
        if !valid(&est) || !valid(&filt) || !gains_ok {
            return Err(corrupt());
        }
        self.parameters_changed(ctx)?;
        if let (Some(e), Some(g)) = (self.estimator.as_mut(), self.gain_filter.as_mut()) {
            e.set_state(&est);
            g.set_state(&filt);
        }
        self.was_saturated = flags & 1 != 0;
        self.h = (flags & 2 != 0).then_some(h);
        self.logged_class = (flags & 4 != 0).then(|| [class[0], class[1]]);
        Ok(())
    }

    fn save_state(&self, out: &mut Vec<u8>) {
        let flags = u8::from(self.was_saturated)
            | u8::from(self.h.is_some()) << 1
            | u8::from(self.logged_class.is_some()) << 2;
        out.push(flags);
        out.extend_from_slice(&self.h.unwrap_or(f64::NAN).to_bits().to_le_bytes());
        out.extend_from_slice(&self.logged_class.unwrap_or([0; 2]));
        let est = self
            .estimator
            .as_ref()
            .map_or([f64::NAN; ESTIMATOR_STATE], Estimator::state);
        let filt = self.gain_filter.as_ref().map_or(
            [f64::NAN; ONLINE_STATE - ESTIMATOR_STATE],
            GainFilter::state,
        );
        for x in est.iter().chain(&filt) {
            out.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    }

    fn reset(&mut self, _: &mut Context<'_>) -> Result<(), ModelError> {
        *self = ControllerFmu::default();
        Ok(())
    }
}

/// The default experiment's communication step (s), the paper's 1 ms.
const STEP_SIZE: f64 = super::arm::EXPERIMENT.step_size;

/// How many numbers the estimator's and the gain filter's states take in the FMU state.
const ESTIMATOR_STATE: usize = 13;
const ONLINE_STATE: usize = ESTIMATOR_STATE + 9;

const F2: Vr = F + 1;
const U2: Vr = U + 1;
const P2: Vr = P + 1;
const P_D2: Vr = P_D + 1;
const TAU_D2: Vr = TAU_D + 1;
const E_TAU2: Vr = E_TAU + 1;
const SAMPLING_RATIO2: Vr = SAMPLING_RATIO + 1;
const STABILITY_RADIUS2: Vr = STABILITY_RADIUS + 1;

/// The refusal of strict_stability for joint `i` (0-based): what is unstable and what to change.
fn strict_refusal(i: usize, l: crate::control::MotorLoop, when: &str) -> ModelError {
    let what = StabilityReport::of(i + 1, l).map_or_else(
        || format!("the sampled motor loop of joint {} is unstable", i + 1),
        |r| r.to_string(),
    );
    ModelError::error(
        model::category::ERROR,
        format!(
            "{when}: strict_stability is set and {what}; change that setting, the coupling \
             (coupling_delay_steps) or the step, or set strict_stability = false"
        ),
    )
}
