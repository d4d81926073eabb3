//! The closed loop in pure Rust: the controller sampled at a fixed period with a zero-order hold,
//! against the exact reference plant, with direct feedthrough or a one-step delay. This is the
//! oracle for the Rapier plant, the FMUs and the HIL link.

pub mod replay;

use crate::control::{
    ControlError, Controller, ControllerParams, Estimator, EstimatorParams, GainFilter, Gains,
    Inputs, Outputs,
};
use crate::model::{positive, ParamError};
use crate::plant::{PlantParams, ReferencePlant, Sensor, SensorParams};

/// How the controller's command reaches the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Coupling {
    /// The plant gets the command computed from its own outputs at the same communication point
    /// (a Gauss-Seidel master, or the controller FMU's direct feedthrough honoured).
    #[default]
    DirectFeedthrough,
    /// The plant gets the command of the previous communication point (a Jacobi master).
    OneStepDelay,
}

/// One push on the end effector: `force` between `start` and `end`, reached through
/// raised-cosine ramps of length `ramp` (0 for a step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PushSegment {
    pub start: f64,
    pub end: f64,
    pub force: [f64; 2],
    pub ramp: f64,
}

impl PushSegment {
    /// Envelope in [0, 1] and its time derivative.
    fn envelope(&self, t: f64) -> (f64, f64) {
        if t < self.start || t >= self.end {
            return (0.0, 0.0);
        }
        let r = self.ramp.min(0.5 * (self.end - self.start));
        if r <= 0.0 {
            return (1.0, 0.0);
        }
        let w = std::f64::consts::PI / r;
        let blend = |s: f64| (0.5 * (1.0 - (w * s).cos()), 0.5 * w * (w * s).sin());
        if t < self.start + r {
            blend(t - self.start)
        } else if t > self.end - r {
            let (e, de) = blend(self.end - t);
            (e, -de)
        } else {
            (1.0, 0.0)
        }
    }
}

/// A push profile: the sum of its segments.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Push {
    pub segments: Vec<PushSegment>,
}

impl Push {
    pub fn none() -> Self {
        Push::default()
    }

    /// The main job's hand on the sensor: 3 N along x in mid-path, then 2 N along −y, each with
    /// 0.2 s raised-cosine ramps (the paper touched the sensor "at random"; these are fixed so
    /// runs compare).
    pub fn paper() -> Self {
        Push {
            segments: vec![
                PushSegment {
                    start: 1.0,
                    end: 2.5,
                    force: [3.0, 0.0],
                    ramp: 0.2,
                },
                PushSegment {
                    start: 3.0,
                    end: 4.0,
                    force: [0.0, -2.0],
                    ramp: 0.2,
                },
            ],
        }
    }

    /// A single step push.
    pub fn constant(force: [f64; 2], start: f64, end: f64) -> Self {
        Push {
            segments: vec![PushSegment {
                start,
                end,
                force,
                ramp: 0.0,
            }],
        }
    }

    /// The force and its rate at t.
    pub fn at(&self, t: f64) -> ([f64; 2], [f64; 2]) {
        let mut f = [0.0; 2];
        let mut df = [0.0; 2];
        for s in &self.segments {
            let (e, de) = s.envelope(t);
            for i in 0..2 {
                f[i] += e * s.force[i];
                df[i] += de * s.force[i];
            }
        }
        (f, df)
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        for (k, s) in self.segments.iter().enumerate() {
            let name = |f: &str| format!("push[{k}].{f}");
            crate::model::finite(&name("start"), s.start)?;
            crate::model::finite(&name("end"), s.end)?;
            crate::model::non_negative(&name("ramp"), s.ramp)?;
            for i in 0..2 {
                crate::model::finite(&name(&format!("force[{}]", i + 1)), s.force[i])?;
            }
            if s.end < s.start {
                return Err(ParamError::new(
                    name("end"),
                    s.end,
                    "must not be before start",
                ));
            }
        }
        Ok(())
    }
}

/// New gain targets from time `t` on (a scenario's `[[gain_schedule]]`): they reach the law
/// through the controller's gain filter (docs/control-law.md (33)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainStep {
    pub t: f64,
    pub gains: Gains,
}

/// The gain targets at t: the base gains, then each step whose time has come, in order.
pub fn gains_at(base: &Gains, schedule: &[GainStep], t: f64) -> Gains {
    schedule
        .iter()
        .take_while(|s| s.t <= t)
        .last()
        .map_or(*base, |s| s.gains)
}

/// A closed-loop experiment on the reference plant.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    pub controller: ControllerParams,
    pub plant: PlantParams,
    pub push: Push,
    pub coupling: Coupling,
    /// Controller sample period (s).
    pub h: f64,
    pub duration: f64,
    /// Give the controller the push's exact rate as Ḟ (otherwise Ḟ is the plant's: the
    /// contact's rate, 0 without a wall: the push is held over each step).
    pub force_rate: bool,
    /// What the robot's sensors make of the state and the force (ideal by default).
    pub sensor: SensorParams,
    /// The controller's estimator of velocities and force rate (off by default).
    pub estimator: EstimatorParams,
    /// The time constant of the controller's gain filter (s; 0: gains change at once; default
    /// [`crate::control::DEFAULT_GAIN_TIME_CONSTANT`], as the FMU's).
    pub gain_time_constant: f64,
    /// Gain targets changed during the run, sorted by time.
    pub gain_schedule: Vec<GainStep>,
}

impl Default for LoopConfig {
    /// The paper's experiment (section V) without a push: 1 ms, 5 s, with its torque limits
    /// ([`crate::control::PAPER_U_MAX`], not the drives').
    fn default() -> Self {
        LoopConfig {
            controller: ControllerParams {
                u_max: crate::control::PAPER_U_MAX,
                ..ControllerParams::default()
            },
            plant: PlantParams::default(),
            push: Push::none(),
            coupling: Coupling::DirectFeedthrough,
            h: 1e-3,
            duration: 5.0,
            force_rate: false,
            sensor: SensorParams::default(),
            estimator: EstimatorParams::default(),
            gain_time_constant: crate::control::DEFAULT_GAIN_TIME_CONSTANT,
            gain_schedule: Vec::new(),
        }
    }
}

/// One communication point of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    /// The measurements the controller saw at t.
    pub inputs: Inputs,
    pub outputs: Outputs,
    /// The torque the plant integrates over [t, t + h].
    pub applied: [f64; 2],
    /// The push at t.
    pub f_ext: [f64; 2],
}

#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("at t = {t:.3} s the controller refused: {source}")]
    Control { t: f64, source: ControlError },
}

/// Runs the loop; the samples run from t = 0 to the last point before `duration`.
pub fn run(cfg: &LoopConfig) -> Result<Vec<Sample>, LoopError> {
    match run_partial(cfg) {
        (samples, None) => Ok(samples),
        (_, Some(e)) => Err(e),
    }
}

/// Like [`run`], but keeps the samples up to a failure (a diverging loop in a sweep).
pub fn run_partial(cfg: &LoopConfig) -> (Vec<Sample>, Option<LoopError>) {
    let mut samples = Vec::new();
    let err = run_into(cfg, &mut samples).err();
    (samples, err)
}

fn run_into(cfg: &LoopConfig, samples: &mut Vec<Sample>) -> Result<(), LoopError> {
    positive("h", cfg.h)?;
    positive("duration", cfg.duration)?;
    cfg.push.validate()?;
    let mut controller = Controller::new(cfg.controller.clone())?;
    for s in &cfg.gain_schedule {
        Controller::new(ControllerParams {
            gains: s.gains,
            ..cfg.controller.clone()
        })?;
    }
    let base = cfg.controller.gains;
    let mut plant = ReferencePlant::new(cfg.plant)?;
    let mut sensor = Sensor::new(cfg.sensor, cfg.plant.theta_0)?;
    let mut estimator = Estimator::new(cfg.estimator)?;
    let mut gain_filter = GainFilter::new(cfg.gain_time_constant)?;
    let n = (cfg.duration / cfg.h).round() as usize;
    samples.reserve(n);
    let mut previous: Option<[f64; 2]> = None;
    for k in 0..n {
        let t = k as f64 * cfg.h;
        let (f_ext, df_ext) = cfg.push.at(t);
        let mut truth = plant.truth(f_ext);
        if cfg.force_rate {
            for (df, d) in truth.df.iter_mut().zip(df_ext) {
                *df += d;
            }
        }
        let inputs = sensor.measure(t, &truth);
        let target = gains_at(&base, &cfg.gain_schedule, t);
        controller.set_gains(gain_filter.current(t, &target));
        let outputs = controller
            .evaluate(t, &estimator.estimate(t, &inputs))
            .map_err(|source| LoopError::Control { t, source })?;
        let applied = match cfg.coupling {
            Coupling::DirectFeedthrough => outputs.u,
            Coupling::OneStepDelay => previous.unwrap_or(outputs.u),
        };
        previous = Some(outputs.u);
        sensor.commit(t, &truth);
        estimator.commit(t, &inputs);
        gain_filter.commit(t, &target);
        plant.step(applied, f_ext, cfg.h);
        samples.push(Sample {
            t,
            inputs,
            outputs,
            applied,
            f_ext,
        });
    }
    Ok(())
}

/// The controller's inputs from the plant's state and sensor, ideal: the exact state, the
/// force, and `df` as its rate.
pub fn measure(plant: &ReferencePlant, f_ext: [f64; 2], df: [f64; 2]) -> Inputs {
    let s = plant.state();
    Inputs {
        theta: s.q,
        dtheta: s.qd,
        theta_m: s.theta_m,
        dtheta_m: s.dtheta_m,
        f: plant.sensor_force(f_ext),
        df,
    }
}

/// Largest |ΔP| = |P − P_d| over the samples with `t` in [from, to).
pub fn max_tracking_error(samples: &[Sample], from: f64, to: f64) -> f64 {
    samples
        .iter()
        .filter(|s| s.t >= from && s.t < to)
        .map(|s| (s.outputs.p[0] - s.outputs.p_d[0]).hypot(s.outputs.p[1] - s.outputs.p_d[1]))
        .fold(0.0, f64::max)
}
