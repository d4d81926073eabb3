//! Replaying a closed loop's torques into a plant: the accuracy measure of the Rapier plant
//! against the exact reference (issue 4), shared by its tests, its bench and `examples/replay.rs`.

use crate::closed_loop::{self, LoopConfig, LoopError, Push, Sample};
use crate::model::ParamError;
use crate::plant::{PlantParams, RapierPlant};

/// The paper's experiment (section V) on the reference loop at 1 ms for 5 s, with a push in x and
/// then one in y on the end effector, so that the replay exercises F_ext too.
pub fn paper_experiment() -> LoopConfig {
    LoopConfig {
        push: Push::paper(),
        ..LoopConfig::default()
    }
}

/// The reference loop's samples of [`paper_experiment`]: what every replay replays.
pub fn paper_samples() -> Result<Vec<Sample>, LoopError> {
    closed_loop::run(&paper_experiment())
}

/// How far a replay strayed from the reference, and what it cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayReport {
    pub substeps: u32,
    /// max over time and joints of |θ − θ_ref| (rad).
    pub max_theta: f64,
    /// max over time and joints of |(θ_M − θ) − (θ_M − θ)_ref| (rad), the spring deflection.
    pub max_deflection: f64,
    /// max over time and joints of |θ̇ − θ̇_ref| (rad/s).
    pub max_dtheta: f64,
    /// max over time and axes of |F − F_ref| (N), the sensor force (wall contact plus push).
    pub max_force: f64,
    /// Communication steps replayed.
    pub steps: usize,
    /// Wall-clock time of the plant's steps alone (s).
    pub seconds: f64,
    /// Mean wall-clock time of a step over the steps the machine did not interrupt (s): see
    /// [`undisturbed_mean`].
    pub undisturbed: f64,
}

impl ReplayReport {
    /// Cost of one communication step (s).
    pub fn per_step(&self) -> f64 {
        self.seconds / self.steps as f64
    }
}

/// The mean of per-step times over the steps that a busy machine did not interrupt. On a shared
/// machine a replay of a few tens of milliseconds is always preempted, but a step of about 10 µs
/// rarely is: a step slower than 5 times the median was interrupted and is left out (the dearest
/// step of a plant, one split at a contact switch, costs about 3 medians). On a quiet machine
/// this is the mean.
pub fn undisturbed_mean(times: &[f64]) -> f64 {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    let Some(&median) = sorted.get(sorted.len() / 2) else {
        return 0.0;
    };
    let kept: Vec<f64> = sorted.into_iter().filter(|&t| t <= 5.0 * median).collect();
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// Replays the samples' applied torques and pushes into a Rapier plant of these parameters (the
/// loop's own plant parameters but `substeps`) and compares its state with the reference state
/// the controller saw at every communication point.
pub fn replay(params: PlantParams, samples: &[Sample], h: f64) -> Result<ReplayReport, ParamError> {
    let mut plant = RapierPlant::new(params)?;
    let mut report = ReplayReport {
        substeps: params.substeps,
        max_theta: 0.0,
        max_deflection: 0.0,
        max_dtheta: 0.0,
        max_force: 0.0,
        steps: samples.len(),
        seconds: 0.0,
        undisturbed: 0.0,
    };
    let mut compare = |plant: &RapierPlant, s: &Sample| {
        let x = plant.state();
        let r = &s.inputs;
        for i in 0..2 {
            let defl = (x.theta_m[i] - x.q[i]) - (r.theta_m[i] - r.theta[i]);
            report.max_theta = report.max_theta.max((x.q[i] - r.theta[i]).abs());
            report.max_deflection = report.max_deflection.max(defl.abs());
            report.max_dtheta = report.max_dtheta.max((x.qd[i] - r.dtheta[i]).abs());
        }
        let f = plant.sensor_force(s.f_ext);
        for (f, f_ref) in f.iter().zip(&r.f) {
            report.max_force = report.max_force.max((f - f_ref).abs());
        }
    };
    let mut times = Vec::with_capacity(samples.len());
    for s in samples {
        compare(&plant, s);
        let t0 = std::time::Instant::now();
        plant.step(s.applied, s.f_ext, h);
        times.push(t0.elapsed().as_secs_f64());
    }
    report.seconds = times.iter().sum();
    report.undisturbed = undisturbed_mean(&times);
    Ok(report)
}
