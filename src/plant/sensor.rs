//! What a real robot measures: the one sensor model of the project, used by the FlexibleJointArm
//! FMU, the HIL driver's simulated robot and the reference loop (docs/control-law.md (27)–(30)).
//!
//! The paper's robot (a Quanser 2-link serial flexible-joint arm with a six-axis force sensor) has
//! encoders on the links and on the motors and a strain-gauge force sensor at the tip; nothing
//! measures a velocity or a force rate. The model, per sample k at time t_k:
//!
//! - **Encoders** (`link_counts`, `motor_counts`, counts per revolution after the gear; 0 is
//!   ideal): a mid-tread quantizer zeroed at the calibrated start pose θ₀,
//!   `x̃ = θ₀ + Δ round((x − θ₀)/Δ)`, `Δ = 2π / counts` (27). The error is within ±Δ/2, with
//!   standard deviation Δ/√12 when the arm moves over many counts. (A real incremental encoder
//!   counts edges, a floor; its constant Δ/2 offset is what the calibration at θ₀ removes.)
//! - **Velocities** (`velocity_from_counts`): the true ones, or the backward difference of the
//!   quantized positions over the sample interval, `ṽ_k = (x̃_k − x̃_{k−1}) / (t_k − t_{k−1})`
//!   (28), which is what a driver without tachometers reports; 0 at the first sample.
//! - **Force** (`force_bandwidth`, `force_bias`, `force_noise`): the true force through a
//!   first-order low-pass of cutoff f_F (the sensor's and its amplifier's dynamics), exactly
//!   discretized for the force held between samples, plus a constant bias and white Gaussian
//!   noise of standard deviation σ_F per axis, independent between samples (the converter's
//!   noise, after the filter):
//!   `y_k = y_{k−1} + (1 − e^{−2π f_F (t_k − t_{k−1})}) (F_k − y_{k−1})`, `y_0 = F_0`,
//!   `F̃_k = y_k + b + σ_F n_k` (29). So the bias and the noise are what they are stated to be
//!   whatever the bandwidth, and a step of F reaches 1 − e^{−1} of its height after
//!   1/(2π f_F) s.
//! - **Force rate** `dF`: exact where the model can give one: the true rate for an ideal force
//!   channel; for a band-limited one without noise the rate of its output,
//!   `2π f_F (F_k − y_k)` (30); for a noisy one none (0, which the controller reads as
//!   "unknown": docs/control-law.md (21)), since the difference of noisy samples is no
//!   measurement of a rate.
//! - **Delay** (`delay`): the reading of t_k is that of sample k − 1 (sample 0 at the first),
//!   a sensor bus that delivers one period late.
//!
//! `seed` makes the noise reproducible: a PCG generator (`rand_pcg::Pcg64Mcg`) seeded from it,
//! drawn once per sample and axis. Its state is part of [`Sensor::save_state`], so an FMU state
//! restored and stepped again gives the same noise.
//!
//! [`Sensor::measure`] is a pure function of the committed state and the truth at t_k (an FMU
//! evaluates its outputs as often as its master asks); [`Sensor::commit`] records sample k when
//! the step from t_k is taken. With [`SensorParams::ideal`] (the default) the reading is the
//! truth, bit for bit.

use super::ArmState;
use crate::model::{finite, non_negative, pairwise, ParamError, Signals};
use rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use std::f64::consts::TAU;

/// The sensor model's parameters (docs/interface.md, FlexibleJointArm, `enc_*` and `F_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorParams {
    /// Link encoder resolution, counts per revolution of the link (0: ideal).
    pub link_counts: [f64; 2],
    /// Motor encoder resolution, counts per revolution after the gear (0: ideal).
    pub motor_counts: [f64; 2],
    /// Velocities from differences of the quantized positions; false: the true velocities.
    pub velocity_from_counts: bool,
    /// Standard deviation of the force noise per axis (N).
    pub force_noise: f64,
    /// Constant force offset per axis (N).
    pub force_bias: [f64; 2],
    /// Bandwidth of the force sensor's first-order low-pass (Hz; 0: unlimited).
    pub force_bandwidth: f64,
    /// Deliver every reading one sample late.
    pub delay: bool,
    /// Seed of the noise generator.
    pub seed: u64,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self::ideal()
    }
}

impl SensorParams {
    /// Perfect signals: the reading is the truth (the project's behaviour before the model).
    pub fn ideal() -> Self {
        SensorParams {
            link_counts: [0.0; 2],
            motor_counts: [0.0; 2],
            velocity_from_counts: false,
            force_noise: 0.0,
            force_bias: [0.0; 2],
            force_bandwidth: 0.0,
            delay: false,
            seed: 0,
        }
    }

    /// The paper's robot as this project models it (docs/control-law.md, "Real signals"): 4096 counts
    /// per revolution on the links, 40960 after the gear on the motors, velocities from counts,
    /// a force sensor of 0.02 N noise, 200 Hz bandwidth and 5 mN of bias left after taring
    /// (`scenarios/realistic.toml`).
    pub fn paper_robot() -> Self {
        SensorParams {
            link_counts: [4096.0; 2],
            motor_counts: [40960.0; 2],
            velocity_from_counts: true,
            force_noise: 0.02,
            force_bias: [0.005, -0.005],
            force_bandwidth: 200.0,
            delay: false,
            seed: 1,
        }
    }

    pub fn is_ideal(&self) -> bool {
        *self
            == SensorParams {
                seed: self.seed,
                ..Self::ideal()
            }
    }

    /// Whether the force channel passes the true force unchanged but for the bias.
    fn force_ideal(&self) -> bool {
        self.force_noise == 0.0 && self.force_bandwidth == 0.0
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        pairwise(&[
            (non_negative, "enc_link", self.link_counts),
            (non_negative, "enc_motor", self.motor_counts),
            (finite, "F_bias", self.force_bias),
        ])?;
        non_negative("F_noise", self.force_noise)?;
        non_negative("F_bandwidth", self.force_bandwidth)?;
        for (name, c) in [
            ("enc_link", self.link_counts),
            ("enc_motor", self.motor_counts),
        ] {
            for (i, &c) in c.iter().enumerate() {
                if c > 0.0 && c < 4.0 {
                    return Err(ParamError::new(
                        format!("{name}[{}]", i + 1),
                        c,
                        "must be 0 (ideal) or at least 4 counts per revolution",
                    ));
                }
            }
        }
        Ok(())
    }

    /// The quantization step Δ = 2π / counts of each encoder (0 when ideal): (links, motors).
    pub fn steps(&self) -> ([f64; 2], [f64; 2]) {
        let step = |c: f64| if c > 0.0 { TAU / c } else { 0.0 };
        (self.link_counts.map(step), self.motor_counts.map(step))
    }
}

/// The truth at one sample: the arm's state and the force on the end effector with its rate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    pub state: ArmState,
    /// Force acting on the robot at the end effector, workspace frame (N).
    pub f: [f64; 2],
    /// Its rate (N/s).
    pub df: [f64; 2],
}

/// What is kept of the last committed sample.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Last {
    t: f64,
    /// Quantized positions (q, θ_M).
    q: [f64; 2],
    theta_m: [f64; 2],
    /// The low-pass state y.
    y: [f64; 2],
    /// What was read at that sample (before the delay).
    reading: Signals,
}

/// The sensors of one robot: parameters, the encoders' zero, and the state between samples.
#[derive(Debug, Clone)]
pub struct Sensor {
    params: SensorParams,
    /// The calibrated pose where the encoders read their zero (the plant's θ₀).
    zero: [f64; 2],
    rng: Pcg64Mcg,
    /// The noise of the sample to come, drawn when the previous one was committed.
    noise: [f64; 2],
    last: Option<Last>,
}

/// Quantizes x to the grid of step Δ through `zero` (docs/control-law.md (27)); Δ = 0 is ideal.
pub fn quantize(x: f64, zero: f64, step: f64) -> f64 {
    if step > 0.0 {
        zero + step * ((x - zero) / step).round()
    } else {
        x
    }
}

impl Sensor {
    /// Sensors zeroed at the pose `zero` (the links and the motors both read `zero` there).
    pub fn new(params: SensorParams, zero: [f64; 2]) -> Result<Self, ParamError> {
        params.validate()?;
        let mut s = Sensor {
            params,
            zero,
            rng: Pcg64Mcg::seed_from_u64(params.seed),
            noise: [0.0; 2],
            last: None,
        };
        s.noise = s.draw();
        Ok(s)
    }

    pub fn params(&self) -> &SensorParams {
        &self.params
    }

    fn draw(&mut self) -> [f64; 2] {
        let sigma = self.params.force_noise;
        if sigma == 0.0 {
            return [0.0; 2];
        }
        std::array::from_fn(|_| {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            sigma * n
        })
    }

    /// The reading of sample k at `t` and the new sample's memory, without committing it.
    fn evaluate(&self, t: f64, truth: &Truth) -> (Signals, Last) {
        let p = &self.params;
        let (dl, dm) = p.steps();
        let s = &truth.state;
        let q: [f64; 2] = std::array::from_fn(|i| quantize(s.q[i], self.zero[i], dl[i]));
        let theta_m: [f64; 2] =
            std::array::from_fn(|i| quantize(s.theta_m[i], self.zero[i], dm[i]));
        let dt = self.last.map(|l| t - l.t);
        // (28): backward differences of the counts; nothing to difference at the first sample
        // (or at a repeated one).
        let (qd, dtheta_m) = if p.velocity_from_counts {
            match (self.last, dt) {
                (Some(l), Some(dt)) if dt > 0.0 => (
                    std::array::from_fn(|i| (q[i] - l.q[i]) / dt),
                    std::array::from_fn(|i| (theta_m[i] - l.theta_m[i]) / dt),
                ),
                (Some(l), _) => (l.reading.dtheta, l.reading.dtheta_m),
                (None, _) => ([0.0; 2], [0.0; 2]),
            }
        } else {
            (s.qd, s.dtheta_m)
        };
        // (29): the first-order low-pass, exact for F held over the interval; settled on the
        // first sample.
        let y: [f64; 2] = match (self.last, dt) {
            (Some(l), Some(dt)) if p.force_bandwidth > 0.0 => {
                let a = -(-TAU * p.force_bandwidth * dt.max(0.0)).exp_m1();
                std::array::from_fn(|i| l.y[i] + a * (truth.f[i] - l.y[i]))
            }
            _ => truth.f,
        };
        let f = if p.force_ideal() && p.force_bias == [0.0; 2] {
            truth.f
        } else {
            std::array::from_fn(|i| y[i] + p.force_bias[i] + self.noise[i])
        };
        // (30): the rate where the sensor gives one.
        let df = if p.force_noise > 0.0 {
            [0.0; 2]
        } else if p.force_bandwidth > 0.0 {
            std::array::from_fn(|i| TAU * p.force_bandwidth * (truth.f[i] - y[i]))
        } else {
            truth.df
        };
        let reading = Signals {
            theta: q,
            dtheta: qd,
            theta_m,
            dtheta_m,
            f,
            df,
        };
        (
            reading,
            Last {
                t,
                q,
                theta_m,
                y,
                reading,
            },
        )
    }

    /// What the sensors deliver at `t` for this truth, given the samples committed so far: a
    /// pure function, so it may be asked again and again at the same sample.
    pub fn measure(&self, t: f64, truth: &Truth) -> Signals {
        let (now, _) = self.evaluate(t, truth);
        match (self.params.delay, self.last) {
            (true, Some(l)) => l.reading,
            _ => now,
        }
    }

    /// Records the sample at `t` (what [`Self::measure`] gives for it) and draws the next
    /// sample's noise.
    pub fn commit(&mut self, t: f64, truth: &Truth) {
        let (_, last) = self.evaluate(t, truth);
        self.last = Some(last);
        self.noise = self.draw();
    }

    /// [`Self::measure`] and [`Self::commit`] at once: a robot's driver reading once per tick.
    pub fn sample(&mut self, t: f64, truth: &Truth) -> Signals {
        let r = self.measure(t, truth);
        self.commit(t, truth);
        r
    }

    /// An exact image of the state between samples (the generator included).
    pub fn save_state(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let mut put = |x: f64| out.extend_from_slice(&x.to_bits().to_le_bytes());
        self.noise.iter().copied().for_each(&mut put);
        match &self.last {
            None => put(f64::NAN),
            Some(l) => {
                put(l.t);
                [l.q, l.theta_m, l.y]
                    .iter()
                    .flatten()
                    .copied()
                    .for_each(&mut put);
                l.reading.to_array().into_iter().for_each(&mut put);
            }
        }
        let mut rng = Vec::new();
        ciborium::into_writer(&self.rng, &mut rng).expect("a PCG state serializes");
        out.extend_from_slice(&(rng.len() as u32).to_le_bytes());
        out.extend_from_slice(&rng);
        out
    }

    /// Restores what [`Self::save_state`] wrote (for the same parameters).
    pub fn restore_state(&mut self, bytes: &[u8]) -> Result<(), String> {
        let mut c = Cursor(bytes);
        let mut get = || c.f64();
        let noise = [get()?, get()?];
        let t = get()?;
        let last = if t.is_nan() {
            None
        } else {
            let mut pair = || -> Result<[f64; 2], String> { Ok([get()?, get()?]) };
            let (q, theta_m, y) = (pair()?, pair()?, pair()?);
            let mut reading = [0.0; 12];
            for r in &mut reading {
                *r = get()?;
            }
            let reading = Signals::from_array(reading);
            Some(Last {
                t,
                q,
                theta_m,
                y,
                reading,
            })
        };
        let n = c.u32()? as usize;
        let rng: Pcg64Mcg = ciborium::from_reader(c.take(n)?)
            .map_err(|e| format!("the sensor's noise generator cannot be restored: {e}"))?;
        if !c.0.is_empty() {
            return Err("the sensor state has trailing bytes".into());
        }
        self.noise = noise;
        self.last = last;
        self.rng = rng;
        Ok(())
    }
}

/// A cursor over a saved state (the plant floor has no FMI reader).
struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if self.0.len() < n {
            return Err("the sensor state is truncated".into());
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Ok(a)
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_bits(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        )))
    }
}
