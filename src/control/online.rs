//! What the law needs between samples when the signals are those of a real robot, and when its
//! gains change while it runs: the estimator of velocities and force rate (docs/control-law.md
//! (31), (32)) and the gain smoothing (33).
//!
//! Both are state machines of the same shape, so that the FMU (which evaluates its outputs as
//! often as its master asks at one communication point) and the reference loop use them alike:
//! `estimate`/`current` are pure functions of the committed state and the sample at t_k;
//! `commit` records sample k when the step from t_k is taken.
//!
//! Neither integrates the command u: the estimator sees only measured positions and forces, and
//! the gain filter only the gain targets. With the law itself free of integrators
//! (docs/control-law.md, "Derivatives: exact, not numerical"), a torque limit that clips u winds
//! nothing up.

use super::{Gains, Inputs};
use crate::model::{non_negative, ParamError};
use std::f64::consts::TAU;

/// Which measurements the controller estimates instead of taking them as inputs, and the
/// bandwidth of each kind of channel.
///
/// The channels have bandwidths of their own because their loops do: the motor velocity closes
/// the fast loop (17) and must lag little, while the link velocity feeds θ̇_Md (13) with gain 1
/// and so K_θ times its noise reaches u; a link encoder's counts are ten times coarser than a
/// motor's (no gear in between), and the link loop (15) is a few hertz slow, so its channel is
/// filtered harder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorParams {
    /// q̇ and θ̇_M from the sampled q and θ_M (the `dtheta`, `dtheta_m` inputs are ignored).
    pub velocities: bool,
    /// Ḟ from the sampled F (the `dF` input is ignored).
    pub force_rate: bool,
    /// The observer's bandwidth f_o (Hz) on the link angles: its poles sit at −2π f_o, double.
    pub cutoff_link: f64,
    /// The same on the motor angles.
    pub cutoff_motor: f64,
    /// The same on the force.
    pub cutoff_force: f64,
}

impl Default for EstimatorParams {
    /// Off: the inputs are used as they come. The cutoffs are the ones used when it is switched
    /// on (docs/control-law.md, "Estimating velocities and force rate").
    fn default() -> Self {
        EstimatorParams {
            velocities: false,
            force_rate: false,
            cutoff_link: DEFAULT_CUTOFF_LINK,
            cutoff_motor: DEFAULT_CUTOFF_MOTOR,
            cutoff_force: DEFAULT_CUTOFF_FORCE,
        }
    }
}

/// The default bandwidth of the motor channels (Hz): fast enough for joint 2's motor loop at
/// the shipped K_θ2 = 2 (its poles need 2π f_o well above K_θ/(2 I_M) = 333 rad/s), slow enough
/// to average encoder counts (docs/control-law.md, "Estimating velocities and force rate").
pub const DEFAULT_CUTOFF_MOTOR: f64 = 150.0;
/// The default bandwidth of the link channels (Hz), well above the link loop's few hertz.
pub const DEFAULT_CUTOFF_LINK: f64 = 30.0;
/// The default bandwidth of the force channels (Hz).
pub const DEFAULT_CUTOFF_FORCE: f64 = 30.0;

impl EstimatorParams {
    pub fn is_off(&self) -> bool {
        !self.velocities && !self.force_rate
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        for (name, c) in [
            ("estimator_cutoff_link", self.cutoff_link),
            ("estimator_cutoff_motor", self.cutoff_motor),
            ("estimator_cutoff_dF", self.cutoff_force),
        ] {
            if !(c > 0.0 && c.is_finite()) {
                return Err(ParamError::new(name, c, "must be positive and finite"));
            }
        }
        Ok(())
    }

    /// The bandwidth of each channel, in [`Inputs`] order: q1, q2, θ_M1, θ_M2, F1, F2.
    pub fn cutoffs(&self) -> [f64; CHANNELS] {
        let (l, m, f) = (self.cutoff_link, self.cutoff_motor, self.cutoff_force);
        [l, l, m, m, f, f]
    }

    /// The lag of each channel's rate behind a steadily accelerating signal at sample interval
    /// h (s): `2/ω_o − h/2` to first order in ω_o h (docs/control-law.md (32)); see [`lag`].
    pub fn lags(&self, h: f64) -> [f64; CHANNELS] {
        self.cutoffs().map(|c| lag(c, h))
    }
}

/// The α-β gains of a critically damped observer with poles at 2π f_o, double, for interval
/// dt: `p = e^{−2π f_o dt}`, `α = 1 − p²`, `β = (1 − p)²` (docs/control-law.md (31)).
pub fn alpha_beta(cutoff: f64, dt: f64) -> (f64, f64) {
    let p = (-TAU * cutoff * dt).exp();
    (1.0 - p * p, (1.0 - p) * (1.0 - p))
}

/// The exact steady-state lag of the velocity estimate behind x = ½ a t² (the estimate reads
/// a (t − lag)): `h (α − β/2) / β` (docs/control-law.md (32)), ≈ 2/ω_o − h/2.
pub fn lag(cutoff: f64, h: f64) -> f64 {
    let (a, b) = alpha_beta(cutoff, h);
    h * (a - 0.5 * b) / b
}

/// One channel: the estimate of a signal and of its rate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Channel {
    x: f64,
    v: f64,
}

impl Channel {
    /// The α-β update (docs/control-law.md (31)): predict over dt, correct by the residual.
    fn update(&self, x: f64, dt: f64, cutoff: f64) -> Channel {
        if dt <= 0.0 {
            return *self;
        }
        let (a, b) = alpha_beta(cutoff, dt);
        let predicted = self.x + dt * self.v;
        let r = x - predicted;
        Channel {
            x: predicted + a * r,
            v: self.v + b / dt * r,
        }
    }
}

/// The estimator's channels, in [`Inputs`] order: q1, q2, θ_M1, θ_M2, F1, F2.
pub const CHANNELS: usize = 6;

/// Velocities and force rate from sampled positions and forces (docs/control-law.md (31)).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimator {
    params: EstimatorParams,
    /// The time and channels of the last committed sample.
    last: Option<(f64, [Channel; CHANNELS])>,
}

fn signals(x: &Inputs) -> [f64; CHANNELS] {
    [
        x.theta[0],
        x.theta[1],
        x.theta_m[0],
        x.theta_m[1],
        x.f[0],
        x.f[1],
    ]
}

impl Estimator {
    pub fn new(params: EstimatorParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Estimator { params, last: None })
    }

    pub fn params(&self) -> &EstimatorParams {
        &self.params
    }

    /// The channels at sample t: at the first, the signal at rest (the arm starts at rest, the
    /// force steady); then the α-β update from the last committed sample.
    fn channels(&self, t: f64, x: &Inputs) -> [Channel; CHANNELS] {
        let s = signals(x);
        match &self.last {
            None => s.map(|x| Channel { x, v: 0.0 }),
            Some((t0, c)) => {
                let f = self.params.cutoffs();
                std::array::from_fn(|i| c[i].update(s[i], t - t0, f[i]))
            }
        }
    }

    /// The inputs the law gets at t: `x` with the estimated rates in place of the measured ones
    /// where the estimator is on. A pure function of the committed samples and `x`.
    pub fn estimate(&self, t: f64, x: &Inputs) -> Inputs {
        if self.params.is_off() {
            return *x;
        }
        let c = self.channels(t, x);
        let mut y = *x;
        if self.params.velocities {
            y.dtheta = [c[0].v, c[1].v];
            y.dtheta_m = [c[2].v, c[3].v];
        }
        if self.params.force_rate {
            y.df = [c[4].v, c[5].v];
        }
        y
    }

    /// ∂v̂/∂x of each channel at sample t: how an estimated rate moves with its signal's sample,
    /// `β/dt` (31); 0 at the first sample, whose rates are zero.
    pub fn rate_gains(&self, t: f64) -> [f64; CHANNELS] {
        match &self.last {
            Some((t0, _)) if t > *t0 => {
                let dt = t - t0;
                self.params.cutoffs().map(|c| alpha_beta(c, dt).1 / dt)
            }
            _ => [0.0; CHANNELS],
        }
    }

    /// Records the sample at t.
    pub fn commit(&mut self, t: f64, x: &Inputs) {
        if self.params.is_off() {
            return;
        }
        self.last = Some((t, self.channels(t, x)));
    }

    /// Forgets every sample (fmi2Reset).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The committed state as 1 + 2·6 numbers (time NaN: no sample yet), for the FMU state.
    pub fn state(&self) -> [f64; 1 + 2 * CHANNELS] {
        let mut out = [f64::NAN; 1 + 2 * CHANNELS];
        if let Some((t, c)) = &self.last {
            out[0] = *t;
            for (i, ch) in c.iter().enumerate() {
                out[1 + 2 * i] = ch.x;
                out[2 + 2 * i] = ch.v;
            }
        }
        out
    }

    /// Restores what [`Self::state`] gave.
    pub fn set_state(&mut self, s: &[f64; 1 + 2 * CHANNELS]) {
        self.last = (!s[0].is_nan()).then(|| {
            (
                s[0],
                std::array::from_fn(|i| Channel {
                    x: s[1 + 2 * i],
                    v: s[2 + 2 * i],
                }),
            )
        });
    }
}

/// The gain filter's default time constant T_g (s): a stiffness step reaches the law over about
/// 0.1 s, and its first period carries h/T_g = 1 % of it at 1 ms (docs/control-law.md (33); the
/// order of franka's cartesian impedance example, whose filter of 0.005 per 1 ms sample is
/// T_g = 0.2 s).
pub const DEFAULT_GAIN_TIME_CONSTANT: f64 = 0.1;

/// The gains the law uses while their targets change: each follows its target through the
/// first-order filter `T_g Ġ + G = G*`, exact for the target held between samples (docs/control-
/// law.md (33)); T_g = 0 passes the target through.
#[derive(Debug, Clone, PartialEq)]
pub struct GainFilter {
    time_constant: f64,
    /// The time and the gains of the last committed sample.
    last: Option<(f64, Gains)>,
}

fn gains_array(g: &Gains) -> [f64; 8] {
    [
        g.d_d[0],
        g.d_d[1],
        g.k_d[0],
        g.k_d[1],
        g.k_tau[0],
        g.k_tau[1],
        g.k_theta[0],
        g.k_theta[1],
    ]
}

fn gains_from(a: [f64; 8]) -> Gains {
    Gains {
        d_d: [a[0], a[1]],
        k_d: [a[2], a[3]],
        k_tau: [a[4], a[5]],
        k_theta: [a[6], a[7]],
    }
}

impl GainFilter {
    pub fn new(time_constant: f64) -> Result<Self, ParamError> {
        non_negative("gain_time_constant", time_constant)?;
        if !time_constant.is_finite() {
            return Err(ParamError::new(
                "gain_time_constant",
                time_constant,
                "must be finite",
            ));
        }
        Ok(GainFilter {
            time_constant,
            last: None,
        })
    }

    pub fn time_constant(&self) -> f64 {
        self.time_constant
    }

    /// The gains at t for the targets `target`: the targets themselves at the first sample and
    /// when T_g = 0, else `G_k = G_{k−1} + (1 − e^{−(t_k − t_{k−1})/T_g}) (G* − G_{k−1})` (33).
    /// Between two sets of positive gains every G_k is positive.
    pub fn current(&self, t: f64, target: &Gains) -> Gains {
        match &self.last {
            Some((t0, g)) if self.time_constant > 0.0 => {
                let a = -(-(t - t0).max(0.0) / self.time_constant).exp_m1();
                let (g, s) = (gains_array(g), gains_array(target));
                gains_from(std::array::from_fn(|i| g[i] + a * (s[i] - g[i])))
            }
            _ => *target,
        }
    }

    /// Records the gains of sample t.
    pub fn commit(&mut self, t: f64, target: &Gains) {
        self.last = Some((t, self.current(t, target)));
    }

    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The committed state as 1 + 8 numbers (time NaN: no sample yet).
    pub fn state(&self) -> [f64; 9] {
        let mut out = [f64::NAN; 9];
        if let Some((t, g)) = &self.last {
            out[0] = *t;
            out[1..].copy_from_slice(&gains_array(g));
        }
        out
    }

    pub fn set_state(&mut self, s: &[f64; 9]) {
        self.last =
            (!s[0].is_nan()).then(|| (s[0], gains_from(s[1..].try_into().expect("8 gains"))));
    }
}
