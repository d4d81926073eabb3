//! The margin of each joint's sampled motor loop as it is configured (docs/control-law.md
//! (34)–(38)): the fast part of the law's motor stage (17) with the rotor I_M and the spring K it
//! assumes, held by a zero-order hold over h, its velocity measured or estimated by the α-β
//! observer (31), behind the loop's delays (sensor, master coupling, an HIL session's command
//! delay). The loop is linear and time-invariant, so its spectral radius decides it: the largest
//! |z| of the discrete state matrix (38), from nalgebra's real Schur form.
//!
//! (24) was the special case without estimator and with at most one delay; it looked at
//! K_θ h / I_M alone, which misses the estimator's lag (the paper's K_θ2 = 4.5 with estimated
//! rates at the default cutoffs has a pole at |z| ≈ 1.004 near 130 Hz, although
//! K_θ h / I_M = 1.5 < 2 says "stable with direct feedthrough").

use super::online::alpha_beta;
use nalgebra::DMatrix;

/// Below this radius a joint's motor loop is stable with margin: its slowest fast mode shrinks
/// by at least 5 % per period, an e-fold within 20 periods (docs/control-law.md (39)).
pub const STABLE_RADIUS: f64 = 0.95;

/// The longest delay (periods) the radius is computed for: more makes no sense for a 1 kHz
/// motor loop, and it bounds the matrix at 2 + 2 + 17 rows.
pub const MAX_DELAY_STEPS: usize = 16;

/// What the radius is computed from, for one joint (docs/control-law.md (34)–(37)).
///
/// The law's command is affine in K_θ, and near a state its motor-stage part is
/// `u ≈ −(K_θ + b₀) θ̇_M − (K_θ c₁ + a₀) θ_M` (35): b₀, c₁, a₀ are the law's own partial
/// derivatives (I_M θ̈_Md and θ̇_Md through e_τ, q̈ and q⃛ of (20), (21)), taken in dual numbers
/// by [`super::Controller::motor_loops`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorLoop {
    /// Reflected rotor inertia I_M (kg·m²).
    pub i_m: f64,
    /// Joint stiffness K (N·m/rad): the spring the rotor drives, the link held (36).
    pub k: f64,
    /// Motor-velocity gain K_θ (N·m·s/rad).
    pub k_theta: f64,
    /// b₀ of (35): velocity gain besides K_θ (N·m·s/rad), I_M K_τ and the q⃛ terms.
    pub b0: f64,
    /// c₁ of (35): −∂θ̇_Md/∂θ_M (1/s), K_τ and the q̈ terms.
    pub c1: f64,
    /// a₀ of (35): −I_M ∂θ̈_Md/∂θ_M (N·m/rad).
    pub a0: f64,
    /// The sample period h (s).
    pub h: f64,
    /// The estimator's motor bandwidth f_o (Hz) when it estimates θ̇_M; None: measured.
    pub motor_cutoff: Option<f64>,
    /// The loop's delay in whole periods: sensor delay + master coupling + extra (37).
    pub delay_steps: usize,
}

/// The class of a joint's sampled motor loop (docs/control-law.md (39)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Class {
    /// radius ≤ [`STABLE_RADIUS`].
    Stable,
    /// [`STABLE_RADIUS`] < radius < 1: stable, but a perturbation rings for more than 20 periods.
    PoorlyDamped,
    /// radius ≥ 1: a perturbation grows; behind a torque limit, the motor chatters.
    Unstable,
}

impl Class {
    /// The class of a radius; NaN (no radius) is unstable.
    pub fn of(radius: f64) -> Class {
        if radius.is_nan() || radius >= 1.0 {
            Class::Unstable
        } else if radius > STABLE_RADIUS {
            Class::PoorlyDamped
        } else {
            Class::Stable
        }
    }

    /// 0, 1, 2: for the FMU state and the output `stability_class`.
    pub fn code(self) -> u8 {
        self as u8
    }

    pub fn from_code(c: u8) -> Option<Class> {
        [Class::Stable, Class::PoorlyDamped, Class::Unstable]
            .get(usize::from(c))
            .copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Class::Stable => "stable",
            Class::PoorlyDamped => "poorly damped",
            Class::Unstable => "unstable",
        }
    }
}

/// The spectral radius of a loop and where its largest pole sits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Radius {
    /// max |z| over the eigenvalues of (38).
    pub radius: f64,
    /// The frequency of that pole, |arg z| / (2π h) (Hz): 1/(2h) for an alternating pole.
    pub frequency: f64,
}

impl MotorLoop {
    /// The velocity gain of (35), b = K_θ + b₀.
    pub fn velocity_gain(&self) -> f64 {
        self.k_theta + self.b0
    }

    /// The position gain of (35), a = K_θ c₁ + a₀.
    pub fn position_gain(&self) -> f64 {
        self.k_theta * self.c1 + self.a0
    }

    fn valid(&self) -> bool {
        let pos = |x: f64| x > 0.0 && x.is_finite();
        pos(self.i_m)
            && pos(self.k_theta)
            && self.k >= 0.0
            && [self.k, self.b0, self.c1, self.a0]
                .iter()
                .all(|x| x.is_finite())
            && pos(self.h)
            && self.motor_cutoff.is_none_or(pos)
            && self.delay_steps <= MAX_DELAY_STEPS
    }

    /// The slow root of the continuous motor stage I_M s² + b s + (a + K) = 0 (39), when both
    /// roots are real: the stage's share of the link-side loops (16), which sampling leaves
    /// where it is; None when the stage itself oscillates.
    pub fn slow_root(&self) -> Option<f64> {
        let (b, c) = (self.velocity_gain(), self.position_gain() + self.k);
        let disc = b * b - 4.0 * self.i_m * c;
        (disc >= 0.0 && b > 0.0).then(|| {
            // The root of smaller magnitude, written without cancellation.
            -2.0 * c / (b + disc.sqrt())
        })
    }

    /// The discrete state matrix of the loop (38), state
    /// (θ, ω, [d, v̂ when estimated], u_k, …, u_{k−n}).
    pub fn matrix(&self) -> DMatrix<f64> {
        let n = self.delay_steps;
        let est = self.motor_cutoff.map(|f| alpha_beta(f, self.h));
        let e = usize::from(est.is_some()) * 2;
        let dim = 2 + e + n + 1;
        let (h, im) = (self.h, self.i_m);
        let (b, a) = (self.velocity_gain(), self.position_gain());
        // (36): the rotor on its spring under the held command, exactly over h.
        let w = (self.k / im).sqrt();
        let (phi, gamma) = if w * h > 1e-6 {
            let (s, c) = (w * h).sin_cos();
            (
                [[c, s / w], [-w * s, c]],
                [(1.0 - c) / (im * w * w), s / (im * w)],
            )
        } else {
            ([[1.0, h], [0.0, 1.0]], [0.5 * h * h / im, h / im])
        };
        let buf = 2 + e;
        let mut m = DMatrix::zeros(dim, dim);
        for i in 0..2 {
            m[(i, 0)] = phi[i][0];
            m[(i, 1)] = phi[i][1];
            m[(i, buf + n)] = gamma[i];
        }
        // The new command's row (35): u' = −a θ' − b v̂' (estimated) or − b ω' (measured).
        let mut u_row: Vec<f64> = (0..dim).map(|j| -a * m[(0, j)]).collect();
        if let Some((alpha, beta)) = est {
            // (31) in the observer's error d = θ − x̂: the next residual is
            // ρ = θ' − θ + d − h v̂, and d' = (1 − α) ρ, v̂' = v̂ + (β/h) ρ.
            let rho: Vec<f64> = (0..dim)
                .map(|j| m[(0, j)] - f64::from(j == 0) + f64::from(j == 2) - h * f64::from(j == 3))
                .collect();
            for j in 0..dim {
                m[(2, j)] = (1.0 - alpha) * rho[j];
                m[(3, j)] = f64::from(j == 3) + beta / h * rho[j];
                u_row[j] -= b * m[(3, j)];
            }
        } else {
            for (j, u) in u_row.iter_mut().enumerate() {
                *u -= b * m[(1, j)];
            }
        }
        for (j, x) in u_row.into_iter().enumerate() {
            m[(buf, j)] = x;
        }
        // The delay line: u_{k−i} moves one place on.
        for i in 1..=n {
            m[(buf + i, buf + i - 1)] = 1.0;
        }
        m
    }

    /// The spectral radius of (38) without the slow mode of (39); None for parameters it is not
    /// defined for (a gain or a period that is not positive and finite, a delay beyond
    /// [`MAX_DELAY_STEPS`]).
    pub fn radius(&self) -> Option<Radius> {
        if !self.valid() {
            return None;
        }
        let mut eig: Vec<_> = self
            .matrix()
            .schur()
            .complex_eigenvalues()
            .iter()
            .copied()
            .collect();
        if let Some(s) = self.slow_root() {
            let zs = (s * self.h).exp();
            let slow = (0..eig.len())
                .min_by(|&i, &j| (eig[i] - zs).norm().total_cmp(&(eig[j] - zs).norm()))?;
            eig.swap_remove(slow);
        }
        let z = eig.iter().max_by(|a, b| a.norm().total_cmp(&b.norm()))?;
        let radius = z.norm();
        radius.is_finite().then(|| Radius {
            radius,
            frequency: z.arg().abs() / (std::f64::consts::TAU * self.h),
        })
    }

    /// The largest K_θ at which this loop is stable with margin ([`STABLE_RADIUS`]), by bisection
    /// on the radius (docs/control-law.md (40)); None when even a tiny K_θ is not.
    pub fn largest_stable_k_theta(&self) -> Option<f64> {
        let ok = |k: f64| {
            MotorLoop {
                k_theta: k,
                ..*self
            }
            .radius()
            .is_some_and(|r| r.radius <= STABLE_RADIUS)
        };
        // The gains stable with margin form an interval: below it the motor stage itself
        // oscillates on its spring and position gain, above it sampling and delay destabilize.
        // From a stable gain search up for its end; from an unstable one, down a geometric grid
        // (3 % apart, to 1/1000 of the gain) for the largest stable gain below.
        let k0 = self.k_theta;
        let (mut lo, mut hi) = if ok(k0) {
            let mut hi = 2.0 * k0;
            while ok(hi) {
                if hi > 1e9 {
                    return Some(hi);
                }
                hi *= 2.0;
            }
            (hi / 2.0, hi)
        } else {
            let below = (1..=240).map(|i| k0 * 0.97_f64.powi(i)).find(|&k| ok(k))?;
            (below, below / 0.97)
        };
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if ok(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(lo)
    }

    /// The smallest motor cutoff at which this loop is stable with margin at its K_θ, by
    /// bisection between the current cutoff and the Nyquist frequency 1/(2h); None when the
    /// rates are measured, or when no cutoff up to 1/(2h) is enough.
    pub fn smallest_stable_cutoff(&self) -> Option<f64> {
        let f0 = self.motor_cutoff?;
        let ok = |f: f64| {
            MotorLoop {
                motor_cutoff: Some(f),
                ..*self
            }
            .radius()
            .is_some_and(|r| r.radius <= STABLE_RADIUS)
        };
        let nyquist = 0.5 / self.h;
        let (mut lo, mut hi) = (f0.min(nyquist), nyquist);
        if ok(lo) {
            return Some(lo);
        }
        if !ok(hi) {
            return None;
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if ok(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }
}

/// The result of the check for one joint: its radius, class and what would make it stable.
#[derive(Debug, Clone, PartialEq)]
pub struct StabilityReport {
    pub joint: usize,
    pub config: MotorLoop,
    pub radius: Radius,
    pub class: Class,
    /// The largest K_θ stable with margin at the current cutoff, step and delay.
    pub k_theta_max: Option<f64>,
    /// The smallest motor cutoff stable with margin at the current gain (estimated rates only).
    pub cutoff_min: Option<f64>,
}

impl StabilityReport {
    /// The radius and class of a joint, with the proposals when it is not stable.
    pub fn of(joint: usize, config: MotorLoop) -> Option<StabilityReport> {
        let radius = config.radius()?;
        let class = Class::of(radius.radius);
        let (k_theta_max, cutoff_min) = if class == Class::Stable {
            (None, None)
        } else {
            (
                config.largest_stable_k_theta(),
                config.smallest_stable_cutoff(),
            )
        };
        Some(StabilityReport {
            joint,
            config,
            radius,
            class,
            k_theta_max,
            cutoff_min,
        })
    }
}

impl std::fmt::Display for StabilityReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let j = self.joint;
        let c = &self.config;
        let rates = match c.motor_cutoff {
            Some(fo) => format!("estimated rates at estimator_cutoff_motor = {fo} Hz"),
            None => "measured rates".to_string(),
        };
        write!(
            f,
            "the sampled motor loop of joint {j} is {} (spectral radius {:.4}, pole near {:.0} Hz; \
             K_theta[{j}] = {}, h = {} s, {rates}, {} period(s) of delay)",
            self.class.name(),
            self.radius.radius,
            self.radius.frequency,
            c.k_theta,
            c.h,
            c.delay_steps
        )?;
        if self.class == Class::Stable {
            return Ok(());
        }
        write!(f, "; stable with margin (radius <= {STABLE_RADIUS}) at")?;
        let mut any = false;
        if let Some(k) = self.k_theta_max {
            write!(f, " K_theta[{j}] <= {:.3}", floor3(k))?;
            any = true;
        }
        if let Some(fo) = self.cutoff_min {
            let or = if any { " or" } else { "" };
            write!(f, "{or} estimator_cutoff_motor >= {:.0} Hz", fo.ceil())?;
            any = true;
        }
        if !any {
            write!(
                f,
                " no K_theta or cutoff at this step and delay: shorten the step"
            )?;
        }
        Ok(())
    }
}

/// Rounds down to three decimals, so that the printed proposal is itself stable.
fn floor3(x: f64) -> f64 {
    (x * 1e3).floor() / 1e3
}
