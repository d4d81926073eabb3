//! The ImpedanceController FMU: the corrected law of docs/control-law.md (12)–(14) bound to the
//! FMI layer.
//!
//! The controller has no state of its own: u is a pure function of the inputs, the parameters and
//! the communication point t (docs/control-law.md, "Derivatives: exact, not
//! numerical"), so the outputs are recomputed whenever an input, a parameter or t
//! changed, and `do_step` only advances t.
//!
//! The controller is not declared as a clocked (sampled) component: in Co-Simulation a
//! time-based clock needs Event Mode in the importer (`hasEventMode`, `eventModeUsed`), which
//! importers do not drive by default (fmpy's `simulate_fmu` instantiates with `eventModeUsed =
//! false`), and a master running the FMU at its 1 ms period gets that period from
//! `DefaultExperiment stepSize` exactly as with FMI 2.0. The law is evaluated at every
//! communication point either way.

use super::arm::{AXIS, JOINT};
use crate::control::{Controller, ControllerParams, CosineLine, Gains, Inputs, Path};
use crate::fmi::model::{
    self, Context, InstanceArgs, Logger, Model, ModelEntry, ModelError, Reader, StepOutcome,
};
use crate::fmi::table::{
    expect, pair, units, Capabilities, DefaultExperiment, LogCategory, ModelDescription,
    TableBuilder, Variability, Vr,
};
use num_dual::Dual64;
use std::sync::OnceLock;

pub const ENTRY: ModelEntry = ModelEntry {
    description,
    instantiate,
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
    let one = |b: &mut TableBuilder, want: Vr, n: &str, unit, x: f64, var, d: &str| {
        expect(b.real_parameter(n, unit, x, var, d), want, n);
    };
    pair(&mut b, D_D, "D_d", |b, n, i| {
        let d = format!("desired workspace damping along {}", axis[i]);
        b.real_parameter(n, "N.s/m", gains.d_d[i], tunable, &d)
    });
    pair(&mut b, K_D, "K_d", |b, n, i| {
        let d = format!("desired workspace stiffness along {}", axis[i]);
        b.real_parameter(n, "N/m", gains.k_d[i], tunable, &d)
    });
    pair(&mut b, K_TAU, "K_tau", |b, n, i| {
        let d = format!("spring-torque error gain of {} (second law)", joint[i]);
        b.real_parameter(n, "1/s", gains.k_tau[i], tunable, &d)
    });
    pair(&mut b, K_THETA, "K_theta", |b, n, i| {
        let d = format!(
            "motor-velocity error gain of {} (third law); keep K_theta*h/I_M below 1 \
             (sampling_ratio); the paper's 4.5 for joint 2 needs direct feedthrough at 1 ms",
            joint[i]
        );
        b.real_parameter(n, "N.m.s/rad", gains.k_theta[i], tunable, &d)
    });
    pair(&mut b, P_O, "p_o", |b, n, i| {
        let d = format!("start of the planned straight line, workspace {}", axis[i]);
        b.real_parameter(n, "m", line.p_o[i], fixed, &d)
    });
    pair(&mut b, P_F, "p_f", |b, n, i| {
        let d = format!("end of the planned straight line, workspace {}", axis[i]);
        b.real_parameter(n, "m", line.p_f[i], fixed, &d)
    });
    one(
        &mut b,
        T_F,
        "t_f",
        "s",
        line.t_f,
        fixed,
        "duration of the cosine blend; the path holds p_f after t_f",
    );
    pair(&mut b, U_MAX, "u_max", |b, n, i| {
        let d = format!("torque limit of {}; u is clipped to +-u_max", joint[i]);
        b.real_parameter(n, "N.m", ctl.u_max[i], tunable, &d)
    });

    pair(&mut b, SAMPLING_RATIO, "sampling_ratio", |b, n, i| {
        let d = format!(
            "K_theta*h/I_M of {} at the last step size h (before the first step: the default \
             experiment's): below 1 well damped, 1 to 2 stable only with direct feedthrough, \
             2 or more unstable (docs/control-law.md (24))",
            joint[i]
        );
        b.real_output(n, Some("1"), Some(vec![]), &d)
    });

    let units = units(&[
        "rad",
        "rad/s",
        "N",
        "N/s",
        "N.m",
        "m",
        "kg",
        "kg.m2",
        "m/s2",
        "N.m/rad",
        "N.s/m",
        "N/m",
        "1/s",
        "N.m.s/rad",
        "s",
        "1",
    ]);

    let mut log_categories = model::standard_log_categories();
    log_categories.push(LogCategory {
        name: LOG_SAMPLING,
        description: "sampled-data caution: K_theta*h/I_M of a joint crossed 1 or 2 at this step \
                      size (logged once per change, at Warning level; the call stays OK)",
    });
    log_categories.push(LogCategory {
        name: LOG_SATURATION,
        description: "a torque limit u_max became active or was released",
    });

    ModelDescription {
        model_name: "ImpedanceController",
        model_identifier: "ImpedanceController",
        description: "Backstepping impedance controller for a 2-link flexible-joint arm \
                      (Jiang & Irie 2020, corrected)",
        guid: String::new(),
        units,
        log_categories,
        default_experiment: DefaultExperiment {
            start_time: 0.0,
            stop_time: 5.0,
            step_size: 0.001,
        },
        capabilities: Capabilities {
            can_handle_variable_communication_step_size: true,
            can_interpolate_inputs: true,
            max_output_derivative_order: 0,
            can_get_and_set_fmu_state: true,
            can_serialize_fmu_state: true,
            provides_directional_derivative: true,
            can_be_instantiated_only_once_per_process: false,
        },
        variables: b.into_variables(),
        equations_html: EQUATIONS_HTML,
    }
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

fn instantiate(_: &InstanceArgs<'_>, _: &dyn Logger) -> Result<Box<dyn Model>, ModelError> {
    Ok(Box::new(ControllerFmu::default()))
}

/// One instance of the controller.
#[derive(Debug, Default)]
pub struct ControllerFmu {
    /// Built from the parameters by `parameters_changed`.
    controller: Option<Controller>,
    /// The communication step size of the last step (the default experiment's before the first),
    /// for `sampling_ratio`.
    h: Option<f64>,
    /// The sampled-data class of each joint last logged (0 well damped, 1 feedthrough only,
    /// 2 unstable), to log once per change and not once per step or per ulp of h.
    logged_class: Option<[u8; 2]>,
    /// Whether a torque limit was active at the last output update (to log changes only).
    was_saturated: bool,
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

impl ControllerFmu {
    fn controller(&self) -> Result<&Controller, ModelError> {
        self.controller.as_ref().ok_or_else(|| {
            ModelError::error(
                model::category::ERROR,
                "the controller's parameters were never checked",
            )
        })
    }
}

impl Model for ControllerFmu {
    fn parameters_changed(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let c = Controller::new(params_from(ctx)).map_err(|e| {
            ModelError::error(
                model::category::ERROR,
                format!("{e}; set a valid value (docs/interface.md, section ImpedanceController)"),
            )
        })?;
        self.controller = Some(c);
        Ok(())
    }

    fn update_outputs(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let c = self.controller()?;
        let out = c.evaluate(ctx.time, &inputs_from(ctx)).map_err(|e| {
            ModelError::error(model::category::ERROR, format!("t = {}: {e}", ctx.time))
        })?;
        let v = &mut *ctx.values;
        v.set_real2(U, out.u);
        v.set_real2(P, out.p);
        v.set_real2(P_D, out.p_d);
        v.set_real2(TAU_D, out.tau_d);
        v.set_real2(E_TAU, out.e_tau);
        v.set_real(V, out.v);
        v.set_boolean(SATURATED, out.saturated);
        let h = self.h.unwrap_or(description().default_experiment.step_size);
        v.set_real2(SAMPLING_RATIO, c.sampling_ratios(h));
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
        // An expected condition of the gains and the master's step, not a failure of the step:
        // logged when a joint's class changes, shown in sampling_ratio, and the step is OK
        // (docs/status-policy.md).
        let c = self.controller()?;
        let class = c
            .sampling_ratios(h)
            .map(|r| u8::from(r > 1.0) + u8::from(r >= 2.0));
        let before = self.logged_class.unwrap_or([0; 2]);
        let warnings = c.sampling_check(h);
        for (i, (&now, &was)) in class.iter().zip(&before).enumerate() {
            if now == was {
                continue;
            }
            match warnings.iter().find(|w| w.joint == i + 1) {
                Some(w) => ctx.log.log(
                    model::Status::Warning,
                    LOG_SAMPLING,
                    &format!("t = {}, step h = {h} s: {w}", ctx.time),
                ),
                None => ctx.log.log(
                    model::Status::Ok,
                    LOG_SAMPLING,
                    &format!(
                        "t = {}, step h = {h} s: the sampled motor loop of joint {} is well \
                         damped again",
                        ctx.time,
                        i + 1
                    ),
                ),
            }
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
        let c = self.controller()?;
        let x = inputs_from(ctx);
        Controller::check_inputs(ctx.time, &x)
            .map_err(|e| ModelError::error(model::category::ERROR, e.to_string()))?;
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
        let flags = r.bytes(1).map_err(bad)?[0];
        let h = r.f64().map_err(bad)?;
        let class = r.bytes(2).map_err(bad)?;
        if flags > 0b111 || class.iter().any(|&c| c > 2) || !(h.is_nan() || h > 0.0) {
            return Err(bad(
                "this FMU state cannot be restored: its controller part is \
                            corrupt"
                    .into(),
            ));
        }
        self.parameters_changed(ctx)?;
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
    }

    fn reset(&mut self, _: &mut Context<'_>) -> Result<(), ModelError> {
        *self = ControllerFmu::default();
        Ok(())
    }
}

const F2: Vr = F + 1;
const U2: Vr = U + 1;
const P2: Vr = P + 1;
const P_D2: Vr = P_D + 1;
const TAU_D2: Vr = TAU_D + 1;
const E_TAU2: Vr = E_TAU + 1;
const SAMPLING_RATIO2: Vr = SAMPLING_RATIO + 1;
