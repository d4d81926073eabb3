//! Scenario files (TOML): everything a run needs, every field optional with the paper's
//! experiment as the default, unknown fields rejected with their name.
//!
//! ```toml
//! name = "wall"
//! duration = 5.0          # s
//! step = 0.001            # communication step (s)
//! coupling = "direct"     # "direct" (Gauss-Seidel, the controller's feedthrough) or "delayed"
//! backend = "fmu"         # "fmu" (import the FMUs) or "reference" (the exact pure-Rust loop)
//!
//! [path]                  # the paper's cosine straight line, held at p_f after t_f
//! p_o = [0.343, 0.267]
//! p_f = [0.15, 0.40]
//! t_f = 5.0
//!
//! [gains]                 # the law's gains and torque limit
//! K_theta = [4.5, 2.0]
//!
//! [controller]            # the arm model inside the controller (docs/control-law.md defaults)
//! m_tip = 0.25
//!
//! [plant]                 # the simulated arm: the controller's model unless overridden
//! mass_scale = 1.2        # model mismatch: all masses and link inertias × 1.2
//! b_m = [4.0, 1.5]        # motor viscous friction, unmodelled by the law
//!
//! [plant.arm]             # arm-model fields for the plant only
//! m_tip = 0.3
//!
//! [wall]                  # present = on
//! p = [0.25, 0.0]
//! n = [1.0, 0.0]
//!
//! [[push]]                # pushes on the end effector, summed
//! start = 1.0
//! end = 2.5
//! force = [3.0, 0.0]
//! ramp = 0.2              # raised-cosine ramps (s); 0 is a step
//!
//! [sensor]                # what the robot measures (src/plant/sensor.rs); ideal when absent
//! enc_link = [4096, 4096]         # counts per revolution (0: ideal)
//! enc_motor = [40960, 40960]      # counts per revolution after the gear
//! velocity_from_counts = true     # velocities as differences of counts
//! F_noise = 0.02                  # N, standard deviation per axis
//! F_bias = [0.05, -0.05]          # N
//! F_bandwidth = 200.0             # Hz, first-order low-pass (0: unlimited)
//! delay = false                   # every reading one step late
//! seed = 1
//!
//! [estimator]             # the controller estimates rates instead of taking them
//! velocities = true
//! dF = true
//! cutoff_link = 30.0      # Hz, each channel's bandwidth (docs/control-law.md (31))
//! cutoff_motor = 150.0
//! cutoff_dF = 30.0
//!
//! [[gain_schedule]]       # new gain targets from t on, through the gain filter
//! t = 2.0                 # (gains.time_constant, s, default 0.1; 0: at once)
//! K_d = [100.0, 100.0]
//! ```

use crate::closed_loop::{Coupling, GainStep, Push, PushSegment};
use crate::control::{ControllerParams, CosineLine, EstimatorParams, Gains, Path, PAPER_U_MAX};
use crate::model::{finite, non_negative, positive, ArmParams, ParamError};
use crate::plant::{PlantParams, SensorParams, Wall};
use serde::Deserialize;

/// Which implementation runs the plant and the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The controller and plant FMUs, imported as a co-simulation master does.
    #[default]
    Fmu,
    /// The exact reference loop in pure Rust (RK4 plant), the oracle.
    Reference,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CouplingSpec {
    /// Direct feedthrough: the plant's outputs at t go into the controller, its u at t back.
    #[default]
    Direct,
    /// One-step delay, as a Jacobi master (libcosim) couples.
    Delayed,
}

impl From<CouplingSpec> for Coupling {
    fn from(c: CouplingSpec) -> Self {
        match c {
            CouplingSpec::Direct => Coupling::DirectFeedthrough,
            CouplingSpec::Delayed => Coupling::OneStepDelay,
        }
    }
}

/// Arm-model overrides; a missing field keeps the default (docs/interface.md names).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    pub l: Option<[f64; 2]>,
    pub m: Option<[f64; 2]>,
    pub lc: Option<[f64; 2]>,
    #[serde(rename = "I")]
    pub inertia: Option<[f64; 2]>,
    pub m_elbow: Option<f64>,
    pub m_tip: Option<f64>,
    pub g: Option<f64>,
    #[serde(rename = "K")]
    pub k: Option<[f64; 2]>,
    #[serde(rename = "I_M")]
    pub i_m: Option<[f64; 2]>,
}

impl ArmSpec {
    /// `a` with the fields given here in their place. A literal, not `..a`, so that a new arm
    /// parameter does not compile until a scenario can set it.
    fn apply(&self, a: ArmParams) -> ArmParams {
        ArmParams {
            l: self.l.unwrap_or(a.l),
            m: self.m.unwrap_or(a.m),
            lc: self.lc.unwrap_or(a.lc),
            inertia: self.inertia.unwrap_or(a.inertia),
            m_elbow: self.m_elbow.unwrap_or(a.m_elbow),
            m_tip: self.m_tip.unwrap_or(a.m_tip),
            g: self.g.unwrap_or(a.g),
            k: self.k.unwrap_or(a.k),
            i_m: self.i_m.unwrap_or(a.i_m),
        }
    }
}

/// The plant: the controller's arm model unless overridden, plus what only a plant has.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSpec {
    /// Arm-model overrides for the plant only (`[plant.arm]`).
    #[serde(default)]
    pub arm: ArmSpec,
    /// Scales every mass and link inertia (m, m_elbow, m_tip, I) of the plant: model mismatch.
    pub mass_scale: Option<f64>,
    /// Motor viscous friction (N·m·s/rad).
    pub b_m: Option<[f64; 2]>,
    /// Initial link angles (rad).
    pub theta_0: Option<[f64; 2]>,
    /// RK4 steps per millisecond of the plant (src/plant/mod.rs, `PlantParams::substeps`).
    pub substeps: Option<u32>,
    /// Rotor 2 carried by link 1 (the physical arm's complete model; Rapier plant).
    pub rotor2_on_link1: Option<bool>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathSpec {
    pub p_o: Option<[f64; 2]>,
    pub p_f: Option<[f64; 2]>,
    pub t_f: Option<f64>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainsSpec {
    #[serde(rename = "D_d")]
    pub d_d: Option<[f64; 2]>,
    #[serde(rename = "K_d")]
    pub k_d: Option<[f64; 2]>,
    #[serde(rename = "K_tau")]
    pub k_tau: Option<[f64; 2]>,
    #[serde(rename = "K_theta")]
    pub k_theta: Option<[f64; 2]>,
    /// Default: the paper's experiment's ([`PAPER_U_MAX`], far above the drives; the summary
    /// reports where a joint goes beyond its drive).
    pub u_max: Option<[f64; 2]>,
    /// The time constant of the filter through which changed gains reach the law (s).
    pub time_constant: Option<f64>,
}

/// The sensors of the plant (src/plant/sensor.rs); a missing field is ideal.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    pub enc_link: Option<[f64; 2]>,
    pub enc_motor: Option<[f64; 2]>,
    pub velocity_from_counts: Option<bool>,
    #[serde(rename = "F_noise")]
    pub f_noise: Option<f64>,
    #[serde(rename = "F_bias")]
    pub f_bias: Option<[f64; 2]>,
    #[serde(rename = "F_bandwidth")]
    pub f_bandwidth: Option<f64>,
    pub delay: Option<bool>,
    pub seed: Option<u32>,
}

/// The controller's estimator (docs/control-law.md (31)); off when absent.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorSpec {
    pub velocities: Option<bool>,
    #[serde(rename = "dF")]
    pub df: Option<bool>,
    pub cutoff_link: Option<f64>,
    pub cutoff_motor: Option<f64>,
    #[serde(rename = "cutoff_dF")]
    pub cutoff_force: Option<f64>,
}

/// New gain targets from `t` on; a missing gain keeps its previous target.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainStepSpec {
    pub t: f64,
    #[serde(rename = "D_d")]
    pub d_d: Option<[f64; 2]>,
    #[serde(rename = "K_d")]
    pub k_d: Option<[f64; 2]>,
    #[serde(rename = "K_tau")]
    pub k_tau: Option<[f64; 2]>,
    #[serde(rename = "K_theta")]
    pub k_theta: Option<[f64; 2]>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    /// A point of the wall surface (m).
    pub p: Option<[f64; 2]>,
    /// Outward normal.
    pub n: Option<[f64; 2]>,
    /// Contact stiffness (N/m).
    pub k: Option<f64>,
    /// Contact damping (N·s/m).
    pub c: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushSpec {
    pub start: f64,
    pub end: f64,
    /// Force on the end effector, workspace x and y (N).
    pub force: [f64; 2],
    #[serde(default)]
    pub ramp: f64,
}

/// A scenario file. Missing fields take the paper's experiment.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: Option<String>,
    pub description: Option<String>,
    pub duration: Option<f64>,
    pub step: Option<f64>,
    #[serde(default)]
    pub coupling: CouplingSpec,
    #[serde(default)]
    pub backend: Backend,
    #[serde(default)]
    pub path: PathSpec,
    #[serde(default)]
    pub gains: GainsSpec,
    #[serde(default)]
    pub controller: ArmSpec,
    #[serde(default)]
    pub plant: PlantSpec,
    pub wall: Option<WallSpec>,
    /// `push = []` for none; missing: the default push of the main job.
    pub push: Option<Vec<PushSpec>>,
    #[serde(default)]
    pub sensor: SensorSpec,
    #[serde(default)]
    pub estimator: EstimatorSpec,
    #[serde(default)]
    pub gain_schedule: Vec<GainStepSpec>,
}

/// A scenario with every default filled in and validated.
#[derive(Debug, Clone)]
pub struct RunSpec {
    pub name: String,
    pub controller: ControllerParams,
    pub plant: PlantParams,
    pub push: Push,
    pub coupling: Coupling,
    pub backend: Backend,
    pub step: f64,
    pub duration: f64,
    pub sensor: SensorParams,
    pub estimator: EstimatorParams,
    /// The controller's gain filter time constant (s).
    pub gain_time_constant: f64,
    pub gain_schedule: Vec<GainStep>,
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("scenario {path}: {message}")]
    Syntax { path: String, message: String },
    #[error("scenario {path}: {source}")]
    Invalid { path: String, source: ParamError },
}

/// The longest scenario or sweep file read (bytes): the shipped ones are under 3 kB, and a path
/// that names something else (a device, a FIFO, a huge file) must not hang or fill memory.
pub const MAX_FILE_LEN: u64 = 1 << 20;

/// The text of a scenario or sweep file: a regular file of at most [`MAX_FILE_LEN`] bytes.
pub(super) fn read_file(path: &std::path::Path) -> Result<String, ScenarioError> {
    use std::io::{Error, Read};
    let io = |source: Error| ScenarioError::Io {
        path: path.display().to_string(),
        source,
    };
    let f = std::fs::File::open(path).map_err(io)?;
    let meta = f.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(io(Error::other(
            "not a regular file: name a scenario's .toml file",
        )));
    }
    if meta.len() > MAX_FILE_LEN {
        return Err(io(Error::other(format!(
            "{} bytes, more than a scenario file's {MAX_FILE_LEN}: is this the right file?",
            meta.len()
        ))));
    }
    let mut text = String::new();
    f.take(MAX_FILE_LEN).read_to_string(&mut text).map_err(io)?;
    Ok(text)
}

impl Scenario {
    pub fn from_file(path: &std::path::Path) -> Result<RunSpec, ScenarioError> {
        let text = read_file(path)?;
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        Self::parse(&text, &path.display().to_string(), stem)
    }

    /// Parses and resolves a scenario; `origin` names it in errors.
    pub fn parse(
        text: &str,
        origin: &str,
        default_name: Option<String>,
    ) -> Result<RunSpec, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Syntax {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        let mut spec = s.resolve().map_err(|source| ScenarioError::Invalid {
            path: origin.to_string(),
            source,
        })?;
        if s.name.is_none() {
            if let Some(n) = default_name {
                spec.name = n;
            }
        }
        Ok(spec)
    }

    /// Fills in the defaults and checks every parameter.
    pub fn resolve(&self) -> Result<RunSpec, ParamError> {
        let arm = self.controller.apply(ArmParams::default());
        let mut line = CosineLine::default();
        if let Some(v) = self.path.p_o {
            line.p_o = v;
        }
        if let Some(v) = self.path.p_f {
            line.p_f = v;
        }
        if let Some(v) = self.path.t_f {
            line.t_f = v;
        }
        let mut gains = Gains::default();
        let g = &self.gains;
        gains.d_d = g.d_d.unwrap_or(gains.d_d);
        gains.k_d = g.k_d.unwrap_or(gains.k_d);
        gains.k_tau = g.k_tau.unwrap_or(gains.k_tau);
        gains.k_theta = g.k_theta.unwrap_or(gains.k_theta);
        let controller = ControllerParams {
            arm,
            gains,
            path: Path::Cosine(line),
            u_max: g.u_max.unwrap_or(PAPER_U_MAX),
            ..ControllerParams::default()
        };
        controller.validate()?;

        let mut plant_arm = self.plant.arm.apply(arm);
        if let Some(s) = self.plant.mass_scale {
            positive("plant.mass_scale", s)?;
            plant_arm.m = plant_arm.m.map(|m| m * s);
            plant_arm.inertia = plant_arm.inertia.map(|i| i * s);
            plant_arm.m_elbow *= s;
            plant_arm.m_tip *= s;
        }
        let defaults = PlantParams::default();
        let wall = self.wall.as_ref().map(|w| {
            let d = Wall::default();
            Wall {
                point: w.p.unwrap_or(d.point),
                normal: w.n.unwrap_or(d.normal),
                k: w.k.unwrap_or(d.k),
                c: w.c.unwrap_or(d.c),
            }
        });
        let plant = PlantParams {
            arm: plant_arm,
            theta_0: self.plant.theta_0.unwrap_or(defaults.theta_0),
            b_m: self.plant.b_m.unwrap_or(defaults.b_m),
            wall,
            substeps: self.plant.substeps.unwrap_or(defaults.substeps),
            rotor2_on_link1: self.plant.rotor2_on_link1.unwrap_or(false),
        };
        plant.validate()?;

        let push = match &self.push {
            None => Push::paper(),
            Some(list) => Push {
                segments: list
                    .iter()
                    .map(|p| PushSegment {
                        start: p.start,
                        end: p.end,
                        force: p.force,
                        ramp: p.ramp,
                    })
                    .collect(),
            },
        };
        push.validate()?;
        let sp = &self.sensor;
        let ideal = SensorParams::ideal();
        let sensor = SensorParams {
            link_counts: sp.enc_link.unwrap_or(ideal.link_counts),
            motor_counts: sp.enc_motor.unwrap_or(ideal.motor_counts),
            velocity_from_counts: sp.velocity_from_counts.unwrap_or(false),
            force_noise: sp.f_noise.unwrap_or(0.0),
            force_bias: sp.f_bias.unwrap_or([0.0; 2]),
            force_bandwidth: sp.f_bandwidth.unwrap_or(0.0),
            delay: sp.delay.unwrap_or(false),
            seed: u64::from(sp.seed.unwrap_or(0)),
        };
        sensor.validate()?;
        let off = EstimatorParams::default();
        let estimator = EstimatorParams {
            velocities: self.estimator.velocities.unwrap_or(off.velocities),
            force_rate: self.estimator.df.unwrap_or(off.force_rate),
            cutoff_link: self.estimator.cutoff_link.unwrap_or(off.cutoff_link),
            cutoff_motor: self.estimator.cutoff_motor.unwrap_or(off.cutoff_motor),
            cutoff_force: self.estimator.cutoff_force.unwrap_or(off.cutoff_force),
        };
        estimator.validate()?;
        let gain_time_constant = g
            .time_constant
            .unwrap_or(crate::control::DEFAULT_GAIN_TIME_CONSTANT);
        non_negative("gains.time_constant", gain_time_constant)?;
        let mut gain_schedule: Vec<GainStep> = Vec::new();
        let mut last = controller.gains;
        for (k, e) in self.gain_schedule.iter().enumerate() {
            finite(&format!("gain_schedule[{k}].t"), e.t)?;
            if gain_schedule.last().is_some_and(|p| p.t > e.t) {
                return Err(ParamError::new(
                    format!("gain_schedule[{k}].t"),
                    e.t,
                    "must not be before the previous entry's",
                ));
            }
            let gains = Gains {
                d_d: e.d_d.unwrap_or(last.d_d),
                k_d: e.k_d.unwrap_or(last.k_d),
                k_tau: e.k_tau.unwrap_or(last.k_tau),
                k_theta: e.k_theta.unwrap_or(last.k_theta),
            };
            ControllerParams {
                gains,
                ..controller.clone()
            }
            .validate()?;
            last = gains;
            gain_schedule.push(GainStep { t: e.t, gains });
        }

        let step = self.step.unwrap_or(1e-3);
        let duration = self.duration.unwrap_or(5.0);
        positive("step", step)?;
        positive("duration", duration)?;
        if duration / step > 1e8 {
            return Err(ParamError::new("step", step, "gives more than 1e8 steps"));
        }
        Ok(RunSpec {
            name: self.name.clone().unwrap_or_else(|| "paper".into()),
            controller,
            plant,
            push,
            coupling: self.coupling.into(),
            backend: self.backend,
            step,
            duration,
            sensor,
            estimator,
            gain_time_constant,
            gain_schedule,
        })
    }
}

impl Default for RunSpec {
    /// The main job: the paper's experiment with the default push, through the FMUs.
    fn default() -> Self {
        Scenario::default()
            .resolve()
            .expect("the defaults are valid")
    }
}
