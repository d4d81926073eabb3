//! The FlexibleJointArm FMU: the Rapier plant ([`RapierPlant`]) bound to the FMI layer, with the
//! variables of docs/interface.md (section FlexibleJointArm).
//!
//! Outputs at t depend on the state only, except the sensor force F, which includes the push
//! F_ext applied at t (declared); u acts over the step that follows, never within the same
//! communication point. The FMU state is the whole Rapier world plus the plant's own state.

use super::arm::{AXIS, JOINT};
use crate::fmi::model::{self, Context, Model, ModelEntry, ModelError, Reader, StepOutcome};
use crate::fmi::table::{
    fixed_parameter, pair, parameter, parameter_pair, ModelDescription, TableBuilder, Value,
    Variability,
};
use crate::model::ArmParams;
use crate::plant::{PlantParams, RapierPlant, Sensor, SensorParams, Wall};
use std::sync::OnceLock;

pub const ENTRY: ModelEntry = ModelEntry {
    description,
    build: build_description,
    instantiate: model::instantiate_default::<PlantFmu>,
};

pub use super::arm::io::{DF, DTHETA, DTHETA_M, F, F_EXT, P, THETA, THETA_M, U};

// Value references, in table order after the plant interface.
crate::vr_layout! {
    from super::arm::io::END;
    pub L: super::arm::COUNT,
    pub THETA_0: 2,
    pub B_M: 2,
    pub WALL: 1,
    pub WALL_P: 2,
    pub WALL_N: 2,
    pub WALL_K: 1,
    pub WALL_C: 1,
    pub SUBSTEPS: 1,
    pub ROTOR2_ON_LINK1: 1,
    pub ENC_LINK: 2,
    pub ENC_MOTOR: 2,
    pub VELOCITY_FROM_COUNTS: 1,
    pub F_NOISE: 1,
    pub F_BIAS: 2,
    pub F_BANDWIDTH: 1,
    pub SENSOR_DELAY: 1,
    pub SENSOR_SEED: 1,
}

pub fn description() -> &'static ModelDescription {
    static CELL: OnceLock<ModelDescription> = OnceLock::new();
    model::cached(&CELL, build_description)
}

fn build_description() -> ModelDescription {
    let arm = ArmParams::default();
    let plant = PlantParams::default();
    let wall = Wall::default();
    let mut b = TableBuilder::new();
    let (axis, joint) = (AXIS, JOINT);
    super::arm::io::declare(&mut b, &|name, i| match name {
        "u" => format!("motor torque of {}, held over the step", joint[i]),
        "F_ext" => format!(
            "a push at the end effector (a hand on the sensor), workspace {}, held over the step",
            axis[i]
        ),
        "theta" => format!("link angle q of {}", joint[i]),
        "dtheta" => format!("link velocity of {}", joint[i]),
        "theta_m" => format!("motor angle after the gear of {}", joint[i]),
        "dtheta_m" => format!("motor velocity after the gear of {}", joint[i]),
        "F" => format!(
            "end-effector force sensor, workspace {}: wall contact plus F_ext, acting on the robot",
            axis[i]
        ),
        "dF" => format!(
            "rate of the sensor force F, workspace {}, where the sensor model gives one: exact \
             for an ideal force channel (the contact's rate; F_ext is held over the step, so it \
             has none), the rate of the filtered signal for a noiseless band-limited one, 0 \
             (unknown) for a noisy one",
            axis[i]
        ),
        _ => format!(
            "end-effector position, workspace {} (the true tip, not from the encoders)",
            axis[i]
        ),
    });

    let fixed = Variability::Fixed;
    super::arm::declare(&mut b, L, &arm, &joint);
    parameter_pair(
        &mut b,
        THETA_0,
        "theta_0",
        "rad",
        plant.theta_0,
        fixed,
        |i| {
            format!(
                "initial link angle of {}; the motor starts there at rest, spring relaxed",
                joint[i]
            )
        },
    );
    parameter_pair(&mut b, B_M, "b_m", "N.m.s/rad", plant.b_m, fixed, |i| {
        format!(
            "motor viscous friction of {} (not modelled by the controller)",
            joint[i]
        )
    });
    fixed_parameter(
        &mut b,
        WALL,
        "wall",
        Value::Boolean(false),
        None,
        "a wall (a half-plane through wall_p with outward normal wall_n) the tip touches",
    );
    parameter_pair(&mut b, WALL_P, "wall_p", "m", wall.point, fixed, |i| {
        format!("a point of the wall surface, workspace {}", axis[i])
    });
    parameter_pair(&mut b, WALL_N, "wall_n", "1", wall.normal, fixed, |i| {
        format!(
            "outward normal of the wall (toward free space), workspace {}; normalised",
            axis[i]
        )
    });
    parameter(
        &mut b,
        WALL_K,
        "wall_k",
        "N/m",
        wall.k,
        fixed,
        "contact stiffness of the wall (penalty on the penetration depth)",
    );
    parameter(
        &mut b,
        WALL_C,
        "wall_c",
        "N.s/m",
        wall.c,
        fixed,
        "contact damping of the wall; the contact never pulls",
    );
    // No min/max on this Integer: the layer's XML writes bounds as Reals ("1.0"), which the
    // schema refuses for an Integer; PlantParams::validate checks 1..=100000 instead.
    fixed_parameter(
        &mut b,
        SUBSTEPS,
        "substeps",
        Value::Integer(plant.substeps as i32),
        None,
        "RK4 steps per millisecond (accuracy against cost), 1 to 100000: a step of length h \
         takes ceil(h / (1 ms / substeps)) equal RK4 steps, each split where the wall's \
         contact switches, so no internal step exceeds 1 ms / substeps",
    );
    fixed_parameter(
        &mut b,
        ROTOR2_ON_LINK1,
        "rotor2_on_link1",
        Value::Boolean(plant.rotor2_on_link1),
        None,
        "rotor 2 carried by link 1, as on the physical arm (the complete model, whose \
         coupling the controller ignores); false: the reduced model of the controller",
    );

    declare_sensor(&mut b, &SensorParams::default(), &axis, &joint);

    let mut d = super::arm::description(
        "FlexibleJointArm",
        "2-link flexible-joint arm in Rapier: link and rotor bodies, motor-link torsional \
         springs, an end-effector collider against an optional wall, and a force sensor",
        &[&super::arm::UNITS[..], &["N.m.s/rad", "N/m", "N.s/m", "1"]].concat(),
        b,
        EQUATIONS_HTML,
    );
    d.capabilities.can_get_and_set_fmu_state = true;
    d.capabilities.can_serialize_fmu_state = true;
    d
}

/// The sensor model's parameters (src/plant/sensor.rs, docs/control-law.md (27)–(30)), at the
/// end of the table; ideal by default.
fn declare_sensor(b: &mut TableBuilder, s: &SensorParams, axis: &[&str; 2], joint: &[&str; 2]) {
    let fixed = Variability::Fixed;
    // Counts per revolution, 0 for an ideal encoder: never negative.
    let encoder =
        |b: &mut TableBuilder, vr, name, counts: [f64; 2], describe: &dyn Fn(usize) -> String| {
            pair(b, vr, name, |b, n, i| {
                let vr = b.real_parameter(n, "1", counts[i], fixed, &describe(i));
                b.bounds(Some(0.0), None);
                vr
            })
        };
    encoder(b, ENC_LINK, "enc_link", s.link_counts, &|i| {
        format!(
            "resolution of the link encoder of {}, counts per revolution, zeroed at theta_0 \
             (docs/control-law.md (27)); 0: ideal",
            joint[i]
        )
    });
    encoder(b, ENC_MOTOR, "enc_motor", s.motor_counts, &|i| {
        format!(
            "resolution of the motor encoder of {}, counts per revolution after the gear \
             (motor counts times gear ratio), zeroed at theta_0; 0: ideal",
            joint[i]
        )
    });
    fixed_parameter(
        b,
        VELOCITY_FROM_COUNTS,
        "velocity_from_counts",
        Value::Boolean(s.velocity_from_counts),
        None,
        "dtheta and dtheta_m are backward differences of the quantized angles over the \
         step (docs/control-law.md (28)), as a driver without tachometers gives them; \
         false: the true velocities",
    );
    fixed_parameter(
        b,
        F_NOISE,
        "F_noise",
        Value::Real(s.force_noise),
        Some("N"),
        "standard deviation of the force sensor's white noise on each axis, independent \
         between steps (docs/control-law.md (29)); 0: none",
    )
    .bounds(Some(0.0), None);
    parameter_pair(b, F_BIAS, "F_bias", "N", s.force_bias, fixed, |i| {
        format!("constant offset of the force sensor, workspace {}", axis[i])
    });
    fixed_parameter(
        b,
        F_BANDWIDTH,
        "F_bandwidth",
        Value::Real(s.force_bandwidth),
        Some("Hz"),
        "cutoff of the force sensor's first-order low-pass (docs/control-law.md (29)); \
         0: unlimited",
    )
    .bounds(Some(0.0), None);
    fixed_parameter(
        b,
        SENSOR_DELAY,
        "sensor_delay",
        Value::Boolean(s.delay),
        None,
        "every reading one step late (a sensor bus delivering one period later)",
    );
    fixed_parameter(
        b,
        SENSOR_SEED,
        "sensor_seed",
        Value::Integer(s.seed as i32),
        None,
        "seed of the force noise: the same seed gives the same noise in every run",
    )
    .bounds(Some(0.0), Some(f64::from(i32::MAX)));
}

/// The model, for `documentation/index.html` (docs/control-law.md (1)–(7)).
const EQUATIONS_HTML: &str = r#"<h2>Model</h2>
<p>Spong's flexible-joint arm, built in Rapier (rapier2d-f64) as one reduced-coordinate multibody:
link 1 and link 2 on revolute joints, one rotor body per motor (on the ground; rotor 2 on link 1
when rotor2_on_link1), each motor-link coupling a torsional spring applied to both sides before
every physics step:</p>
<pre>
M(q) qddot + C(q, qdot) qdot + g(q) = K (theta_m - q) + J(q)^T F
I_M theta_m'' + K (theta_m - q) + b_m theta_m' = u
F = F_contact + F_ext,   F_contact = max(0, wall_k d - wall_c v.n) n
</pre>
<p>The outputs are what the robot's sensors give (ideal by default): angles through encoders of
enc_link and enc_motor counts per revolution, velocities true or from differences of the counts
(velocity_from_counts), the force through a first-order low-pass of F_bandwidth plus F_bias and
white noise of standard deviation F_noise (seeded by sensor_seed), all optionally one step late
(sensor_delay). p is the true tip.</p>
<p>d is the penetration depth of the end-effector ball into the wall as Rapier's narrow phase
reports it, n the wall's outward normal, v the tip velocity. The state advances by classical RK4
whose stage accelerations Rapier computes (substeps RK4 steps per millisecond, at least one per
communication step), each step split where the contact switches; u and F_ext are held over the
step. Outputs depend on the state only, except F, which includes F_ext at the same communication
point.</p>
"#;

/// One instance of the plant.
#[derive(Debug, Default)]
pub struct PlantFmu {
    /// Built from the parameters by `parameters_changed`, at rest in `theta_0`.
    plant: Option<RapierPlant>,
    /// The sensors, zeroed at `theta_0`; built with the plant.
    sensor: Option<Sensor>,
}

fn sensor_params_from(ctx: &Context<'_>) -> SensorParams {
    let v = &*ctx.values;
    SensorParams {
        link_counts: v.real2(ENC_LINK),
        motor_counts: v.real2(ENC_MOTOR),
        velocity_from_counts: v.boolean(VELOCITY_FROM_COUNTS),
        force_noise: v.real(F_NOISE),
        force_bias: v.real2(F_BIAS),
        force_bandwidth: v.real(F_BANDWIDTH),
        delay: v.boolean(SENSOR_DELAY),
        // The Integer's 32 bits, so that every value the master may set is a seed.
        seed: u64::from(v.integer(SENSOR_SEED) as u32),
    }
}

fn params_from(ctx: &Context<'_>) -> Result<PlantParams, ModelError> {
    let v = &*ctx.values;
    let substeps = v.integer(SUBSTEPS);
    let substeps = u32::try_from(substeps).map_err(|_| {
        ModelError::error(
            model::category::ERROR,
            format!("parameter `substeps` = {substeps} is invalid: must be at least 1"),
        )
    })?;
    Ok(PlantParams {
        arm: super::arm::read(v, L),
        theta_0: v.real2(THETA_0),
        b_m: v.real2(B_M),
        wall: v.boolean(WALL).then(|| Wall {
            point: v.real2(WALL_P),
            normal: v.real2(WALL_N),
            k: v.real(WALL_K),
            c: v.real(WALL_C),
        }),
        substeps,
        rotor2_on_link1: v.boolean(ROTOR2_ON_LINK1),
    })
}

fn status(message: impl Into<String>) -> ModelError {
    ModelError::error(model::category::ERROR, message)
}

impl PlantFmu {
    fn plant(&mut self) -> Result<&mut RapierPlant, ModelError> {
        self.plant
            .as_mut()
            .ok_or_else(|| status("the plant's parameters were never checked"))
    }

    fn parts(&mut self) -> Result<(&mut RapierPlant, &mut Sensor), ModelError> {
        match (self.plant.as_mut(), self.sensor.as_mut()) {
            (Some(p), Some(s)) => Ok((p, s)),
            _ => Err(status("the plant's parameters were never checked")),
        }
    }
}

impl Model for PlantFmu {
    fn parameters_changed(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        // Every parameter is fixed: this runs in initialization mode only, where the plant is at
        // rest in theta_0, so it is simply built anew.
        let refuse = |e: crate::model::ParamError| {
            status(format!(
                "{e}; set a valid value (docs/interface.md, section FlexibleJointArm)"
            ))
        };
        let params = params_from(ctx)?;
        let plant = RapierPlant::new(params).map_err(refuse)?;
        let sensor = Sensor::new(sensor_params_from(ctx), params.theta_0).map_err(refuse)?;
        self.plant = Some(plant);
        self.sensor = Some(sensor);
        Ok(())
    }

    fn update_outputs(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let f_ext = ctx.values.real2(F_EXT);
        let time = ctx.time;
        let (plant, sensor) = self.parts()?;
        // What the sensors read of the state at t and of the force with the push at t; a pure
        // function of the samples committed so far, so it can be asked again at the same t.
        let y = sensor.measure(time, &plant.truth(f_ext));
        super::arm::io::set_outputs(ctx.values, &y, plant.tip());
        Ok(())
    }

    fn do_step(&mut self, ctx: &mut Context<'_>, h: f64) -> Result<StepOutcome, ModelError> {
        let u = ctx.values.real2(U);
        let f_ext = ctx.values.real2(F_EXT);
        let time = ctx.time;
        let (plant, sensor) = self.parts()?;
        // The sample of t is what the sensors read before the step from t; it is committed only
        // once the step is taken, so that a discarded step retried leaves the encoders' counts
        // and the force filter's state as they were.
        let truth = plant.truth(f_ext);
        // The plant is left at t: the master may restore a state or change the inputs and retry.
        plant.try_step(u, f_ext, h).map_err(|e| {
            ModelError::discard(
                "logStatusDiscard",
                format!("the step from t = {time} s was not taken: {e}"),
            )
        })?;
        sensor.commit(time, &truth);
        Ok(StepOutcome::Complete)
    }

    fn save_state(&self, out: &mut Vec<u8>) {
        let mut section = |bytes: Option<Vec<u8>>| {
            let bytes = bytes.unwrap_or_default();
            out.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
            out.extend_from_slice(&bytes);
        };
        // The sensors' part first: its generator state is any 128 bits, so a damaged image is
        // caught by the plant's part, which ends the image.
        section(self.sensor.as_ref().map(Sensor::save_state));
        section(self.plant.as_ref().map(RapierPlant::save_state));
    }

    fn restore_state(
        &mut self,
        ctx: &mut Context<'_>,
        r: &mut Reader<'_>,
    ) -> Result<(), ModelError> {
        let m = r.u64().map_err(status)? as usize;
        let sensor = r.bytes(m).map_err(status)?;
        let n = r.u64().map_err(status)? as usize;
        let bytes = r.bytes(n).map_err(status)?;
        // The saved parameters are back in the values: a plant of them, then its state.
        self.parameters_changed(ctx)?;
        if n > 0 {
            self.plant()?.restore_state(bytes).map_err(status)?;
        }
        if m > 0 {
            let (_, s) = self.parts()?;
            s.restore_state(sensor).map_err(status)?;
        }
        Ok(())
    }

    fn reset(&mut self, _: &mut Context<'_>) -> Result<(), ModelError> {
        *self = PlantFmu::default();
        Ok(())
    }
}
