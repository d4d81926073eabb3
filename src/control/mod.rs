//! The corrected backstepping impedance law of docs/control-law.md (11)–(14) (paper eq. 10, 14, 16
//! with errata 1–3), with exact time derivatives along the model flow.
//!
//! `u` is a pure function of (t, q, q̇, θ_M, θ̇_M, F, Ḟ) and the parameters: q̈ and q⃛ come from the
//! model (docs/control-law.md (20), (21)), τ̇_d and τ̈_d from evaluating the first
//! law in second-order jets (`Dual2`) along the path q(t+s) = q + q̇ s + ½ q̈ s². The whole law is
//! generic over [`Scalar`], so a dual-number input gives exact directional derivatives of every
//! output (used by the FMU's `fmi2GetDirectionalDerivative` and by the closed-loop identity tests).

pub mod numerical;
pub mod online;
pub mod path;
pub mod stability;

pub use numerical::NumericalController;
pub use online::{Estimator, EstimatorParams, GainFilter, DEFAULT_GAIN_TIME_CONSTANT};
pub use path::{CosineLine, Path, PathFn};
pub use stability::{Class, MotorLoop, Radius, StabilityReport, STABLE_RADIUS};

use crate::model::{c, pairwise, positive, ArmParams, Mat2, ParamError, Scalar, Vec2};
use num_dual::{Dual, Dual2};

/// Below this |det J| / (l1 l2) = |sin q2| the arm counts as singular: J⁻¹ is replaced by the
/// damped inverse Jᵀ (J Jᵀ + λ² I)⁻¹ with λ² = λ₀² (1 − (|det J| / ε)²), which equals J⁻¹ at the
/// threshold and stays bounded at det J = 0. 0.05 is 2.9° from the stretched or folded arm.
pub const SINGULAR_SIN_Q2: f64 = 0.05;
/// λ₀ of the damped inverse (m): bounds ‖J⁻¹‖ by 1/(2 λ₀) = 50 rad/m at the singularity.
pub const DAMPING_LAMBDA0: f64 = 0.01;

/// The torque limits of the paper's robot's drives (N·m, after the gear): 8.4 for joint 1, 0.82
/// for joint 2 (Quanser data at 0.94 A; docs/control-law.md, "Defaults"), the HIL driver's
/// defaults and the controller's `u_max`. The paper's 3 N push asks about 0.91 N·m of joint 2,
/// so joint 2 saturates under it.
pub const DRIVE_LIMITS: [f64; 2] = [8.4, 0.82];

/// The torque limits of the paper's experiment as this project reproduces it (N·m): far above
/// anything it asks, so that its numbers are the law's and not the drives'. The runner's paper
/// scenario and the reference loop's default use them, and the summary reports where joint 2
/// goes beyond its drive.
pub const PAPER_U_MAX: [f64; 2] = [25.0, 25.0];

/// The gains of the law (paper section V).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Desired workspace damping `D_d` (N·s/m).
    pub d_d: [f64; 2],
    /// Desired workspace stiffness `K_d` (N/m).
    pub k_d: [f64; 2],
    /// Spring-torque error gain `K_tau` (1/s).
    pub k_tau: [f64; 2],
    /// Motor-velocity error gain `K_theta` (N·m·s/rad).
    pub k_theta: [f64; 2],
}

impl Default for Gains {
    /// The paper's gains ([`Gains::paper`]).
    fn default() -> Self {
        Gains::paper()
    }
}

impl Gains {
    /// The gains of the paper's experiment (section V).
    pub fn paper() -> Self {
        Gains {
            d_d: [7.0, 7.0],
            k_d: [35.0, 35.0],
            k_tau: [3.8, 3.8],
            k_theta: [4.5, 4.5],
        }
    }

    /// The gains the controller FMU and the SSP system ship with: the paper's, but K_θ2 = 2, so
    /// that joint 2's sampled motor loop is well damped at 1 ms whether the master feeds u
    /// through in the same step or one step later (K_θ2 h / I_M2 = 0.67 < 1 with the default
    /// I_M2 = 0.003 kg·m²; the paper's 4.5 gives 1.5, divergent behind a one-step delay;
    /// docs/control-law.md (24)). Free tracking stays below 1 mm.
    pub fn shipped() -> Self {
        Gains {
            k_theta: [4.5, 2.0],
            ..Gains::paper()
        }
    }
}

/// Which first law to use. Only [`FirstLaw::Corrected`] is the project's law; the printed one is
/// kept to show, in tests and studies, what errata 1 and 2 break.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FirstLaw {
    /// `τ_d = M q̈_r + C q̇_r + g − Jᵀ(D_d ΔṖ + K_d ΔP)` (first law, docs/control-law.md (12)).
    #[default]
    Corrected,
    /// The paper's eq. 10 as printed: `τ_d = Jᵀ[M_P P̈_d + D_P Ṗ + g_P − D_d ΔṖ − K_d ΔP]`,
    /// `D_P = J⁻ᵀ C J⁻¹`. Does not make V̇ negative semi-definite.
    PaperPrinted,
}

/// Everything the controller needs besides the measurements.
#[derive(Debug, Clone)]
pub struct ControllerParams {
    pub arm: ArmParams,
    pub gains: Gains,
    pub path: Path,
    /// Torque limit `u_max[i]` (N·m); the output is clipped to ±u_max and flagged.
    pub u_max: [f64; 2],
    pub first_law: FirstLaw,
}

impl Default for ControllerParams {
    fn default() -> Self {
        ControllerParams {
            arm: ArmParams::default(),
            gains: Gains::default(),
            path: Path::default(),
            u_max: DRIVE_LIMITS,
            first_law: FirstLaw::Corrected,
        }
    }
}

impl ControllerParams {
    pub fn validate(&self) -> Result<(), ParamError> {
        self.arm.validate()?;
        let g = &self.gains;
        pairwise(&[
            (positive, "D_d", g.d_d),
            (positive, "K_d", g.k_d),
            (positive, "K_tau", g.k_tau),
            (positive, "K_theta", g.k_theta),
            (positive, "u_max", self.u_max),
        ])?;
        self.path.validate(&self.arm)
    }
}

/// The measurements at one sample (the FMU's inputs): the arm's signals.
pub type Inputs = crate::model::Signals;

impl Inputs {
    /// The same measurements in any scalar type (no derivative parts).
    pub fn lift<T: Scalar>(&self) -> InputsOf<T> {
        InputsOf::from_array(self.to_array().map(c::<T>))
    }
}

/// [`Inputs`] over any scalar, for jets and dual numbers.
#[derive(Debug, Clone, Copy)]
pub struct InputsOf<T> {
    pub q: Vec2<T>,
    pub qd: Vec2<T>,
    pub theta_m: Vec2<T>,
    pub dtheta_m: Vec2<T>,
    pub f: Vec2<T>,
    pub df: Vec2<T>,
}

impl<T: Scalar> InputsOf<T> {
    pub fn from_array(a: [T; 12]) -> Self {
        InputsOf {
            q: Vec2([a[0], a[1]]),
            qd: Vec2([a[2], a[3]]),
            theta_m: Vec2([a[4], a[5]]),
            dtheta_m: Vec2([a[6], a[7]]),
            f: Vec2([a[8], a[9]]),
            df: Vec2([a[10], a[11]]),
        }
    }
}

/// Every term of the law at one sample, before the torque limit.
#[derive(Debug, Clone, Copy)]
pub struct LawTerms<T> {
    /// Motor torque command before clipping.
    pub u: Vec2<T>,
    pub p: Vec2<T>,
    pub p_d: Vec2<T>,
    pub tau_d: Vec2<T>,
    pub e_tau: Vec2<T>,
    /// Desired motor velocity θ̇_Md of the second law.
    pub dtheta_md: Vec2<T>,
    /// Motor velocity error e_θ = θ̇_M − θ̇_Md.
    pub e_theta: Vec2<T>,
    /// ΔP = P − P_d and ΔṖ = Ṗ − Ṗ_d.
    pub dp: Vec2<T>,
    pub dpd: Vec2<T>,
    /// Lyapunov function V (eq. 18).
    pub v: T,
    /// |det J| below the threshold: the damped inverse is in use.
    pub singular: bool,
}

/// The controller's outputs at one sample (the FMU's outputs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// Motor torque command, within ±u_max (N·m).
    pub u: [f64; 2],
    /// The command before the torque limit (N·m).
    pub u_unlimited: [f64; 2],
    pub p: [f64; 2],
    pub p_d: [f64; 2],
    pub tau_d: [f64; 2],
    pub e_tau: [f64; 2],
    pub e_theta: [f64; 2],
    pub dtheta_md: [f64; 2],
    pub v: f64,
    pub saturated: bool,
    pub singular: bool,
}

/// Why the controller gives no torque.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("input `{name}` = {value} is not finite; no torque is computed from it")]
    NonFiniteInput { name: &'static str, value: f64 },
    #[error("time t = {0} is not finite")]
    NonFiniteTime(f64),
    #[error("the law produced a non-finite `{name}` (state far outside the model's range)")]
    NonFiniteOutput { name: &'static str },
}

/// A warning about the sampled-data motor loop (docs/control-law.md (24), "Sampled-data caution").
#[derive(Debug, Clone, PartialEq)]
pub struct SamplingWarning {
    pub joint: usize,
    /// K_θ h / I_M.
    pub ratio: f64,
    /// The zero-order hold makes the motor loop unstable even with direct feedthrough.
    pub unstable: bool,
    /// The largest K_θ with K_θ h / I_M ≤ 1, well damped with either coupling.
    pub safe_k_theta: f64,
}

impl std::fmt::Display for SamplingWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let j = self.joint;
        if self.unstable {
            write!(
                f,
                "K_theta[{j}]*h/I_M[{j}] = {:.3} >= 2: the sampled motor loop of joint {j} is \
                 unstable at this step size; lower K_theta[{j}] or the step",
                self.ratio
            )
        } else {
            write!(
                f,
                "K_theta[{j}]*h/I_M[{j}] = {:.3} > 1: the sampled motor loop of joint {j} is poorly \
                 damped, stable only with direct feedthrough and divergent behind a one-step delay \
                 (Jacobi master); K_theta[{j}] <= {:.3} is safe in both",
                self.ratio, self.safe_k_theta
            )
        }
    }
}

/// The corrected backstepping impedance controller.
#[derive(Debug, Clone)]
pub struct Controller {
    params: ControllerParams,
}

/// Damped inverse of the Jacobian and whether the damping is active (see [`SINGULAR_SIN_Q2`]).
fn jacobian_inverse<S: Scalar>(arm: &ArmParams, j: &Mat2<S>) -> (Mat2<S>, bool) {
    let det = j.det();
    let eps = SINGULAR_SIN_Q2 * arm.l[0] * arm.l[1];
    let ratio = det.re().abs() / eps;
    if ratio >= 1.0 {
        return (j.inverse(), false);
    }
    let r = det * (1.0 / eps);
    let lambda2 = (S::one() - r * r) * (DAMPING_LAMBDA0 * DAMPING_LAMBDA0);
    let jt = j.transpose();
    let a = *j * jt + Mat2::identity() * lambda2;
    (jt * a.inverse(), true)
}

/// The first law and the terms the second needs, evaluated in any scalar (jets for τ̇_d, τ̈_d).
struct FirstLawTerms<S> {
    tau_d: Vec2<S>,
    /// J⁻¹ ΔṖ (= q̇ − q̇_r away from singularities).
    w: Vec2<S>,
    p: Vec2<S>,
    p_d: Vec2<S>,
    dp: Vec2<S>,
    dpd: Vec2<S>,
    mass: Mat2<S>,
    singular: bool,
}

impl Controller {
    pub fn new(params: ControllerParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Controller { params })
    }

    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// Replaces the gains, for gains that change while the law runs ([`GainFilter`]); the caller
    /// keeps them positive (a first-order filter between positive gains does).
    pub fn set_gains(&mut self, gains: Gains) {
        debug_assert!(
            gains
                .d_d
                .iter()
                .chain(&gains.k_d)
                .chain(&gains.k_tau)
                .chain(&gains.k_theta)
                .all(|g| *g > 0.0),
            "gains must stay positive: {gains:?}"
        );
        self.params.gains = gains;
    }

    /// K_θ h / I_M of each joint for the sample period h (docs/control-law.md (24)).
    pub fn sampling_ratios(&self, h: f64) -> [f64; 2] {
        std::array::from_fn(|i| self.params.gains.k_theta[i] * h / self.params.arm.i_m[i])
    }

    /// Warnings about K_θ h / I_M for the sample period h (docs/control-law.md (24)).
    pub fn sampling_check(&self, h: f64) -> Vec<SamplingWarning> {
        let ratios = self.sampling_ratios(h);
        (0..2)
            .filter_map(|i| {
                let ratio = ratios[i];
                (ratio > 1.0).then_some(SamplingWarning {
                    joint: i + 1,
                    ratio,
                    unstable: ratio >= 2.0,
                    safe_k_theta: self.params.arm.i_m[i] / h,
                })
            })
            .collect()
    }

    /// The arm at rest where the path starts (elbow up, q2 in (0, π), the branch of the
    /// default pose (0, π/2)): where the radius linearizes the law (docs/control-law.md (35)).
    pub fn start_inputs(&self) -> Inputs {
        let arm = &self.params.arm;
        let p: Vec2<f64> = self.params.path.eval(0.0)[0];
        let (l1, l2) = (arm.l[0], arm.l[1]);
        let c2 =
            ((p[0] * p[0] + p[1] * p[1] - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
        let q2 = c2.acos();
        let q1 = p[1].atan2(p[0]) - (l2 * q2.sin()).atan2(l1 + l2 * c2);
        Inputs {
            theta: [q1, q2],
            theta_m: [q1, q2],
            ..Inputs::default()
        }
    }

    /// Each joint's sampled motor loop at period h (docs/control-law.md (34)–(38)): measured
    /// rates, or the estimator's motor bandwidth `motor_cutoff`; `delay_steps` periods of delay
    /// in the loop (sensor, master coupling, extra). The coefficients of (35) are the law's
    /// exact derivatives at the start of the path, the arm at rest.
    pub fn motor_loops(
        &self,
        h: f64,
        motor_cutoff: Option<f64>,
        delay_steps: usize,
    ) -> [MotorLoop; 2] {
        let (arm, g) = (&self.params.arm, &self.params.gains);
        let base = self.start_inputs().to_array();
        // The law's derivative along one input (in `Inputs` order).
        let along = |input: usize| {
            let x = InputsOf::from_array(std::array::from_fn(|j| {
                Dual::new(base[j], f64::from(j == input))
            }));
            self.law(Dual::from(0.0), &x)
        };
        std::array::from_fn(|i| {
            let by_angle = along(4 + i);
            let by_rate = along(6 + i);
            let k_theta = g.k_theta[i];
            let c1 = -by_angle.dtheta_md[i].eps;
            MotorLoop {
                i_m: arm.i_m[i],
                k: arm.k[i],
                k_theta,
                b0: -by_rate.u[i].eps - k_theta,
                c1,
                a0: -by_angle.u[i].eps - k_theta * c1,
                h,
                motor_cutoff,
                delay_steps,
            }
        })
    }

    /// The spectral radius, class and proposals of each joint whose loop is not stable with
    /// margin (docs/control-law.md (39), (40)).
    pub fn stability_check(
        &self,
        h: f64,
        motor_cutoff: Option<f64>,
        delay_steps: usize,
    ) -> Vec<StabilityReport> {
        self.motor_loops(h, motor_cutoff, delay_steps)
            .into_iter()
            .enumerate()
            .filter_map(|(i, l)| StabilityReport::of(i + 1, l))
            .filter(|r| r.class != Class::Stable)
            .collect()
    }

    /// First law (docs/control-law.md (11), (12)), in any scalar:
    /// `q̇_r = J⁻¹ Ṗ_d`, `q̈_r = J⁻¹ (P̈_d − J̇ q̇_r)`,
    /// `τ_d = M q̈_r + C(q,q̇) q̇_r + g(q) − Jᵀ (D_d ΔṖ + K_d ΔP)`.
    fn first_law<S: Scalar>(
        &self,
        q: &Vec2<S>,
        qd: &Vec2<S>,
        pd: &[Vec2<S>; 3],
    ) -> FirstLawTerms<S> {
        let arm = &self.params.arm;
        let g = &self.params.gains;
        let j = arm.jacobian(q);
        let (jinv, singular) = jacobian_inverse(arm, &j);
        let p = arm.tip(q);
        let pdot = j * *qd;
        let dp = p - pd[0];
        let dpd = pdot - pd[1];
        let mass = arm.mass(q);
        let coriolis = arm.coriolis(q, qd);
        let impedance = j.transpose() * (dpd.scale(g.d_d) + dp.scale(g.k_d));
        let tau_d = match self.params.first_law {
            FirstLaw::Corrected => {
                let qd_r = jinv * pd[1];
                let qdd_r = jinv * (pd[2] - arm.jacobian_dot(q, qd) * qd_r);
                mass * qdd_r + coriolis * qd_r + arm.gravity(q) - impedance
            }
            // Jᵀ M_P P̈_d = M J⁻¹ P̈_d, Jᵀ D_P Ṗ = C J⁻¹ Ṗ = C q̇, Jᵀ g_P = g.
            FirstLaw::PaperPrinted => {
                mass * (jinv * pd[2]) + coriolis * (jinv * pdot) + arm.gravity(q) - impedance
            }
        };
        FirstLawTerms {
            tau_d,
            w: jinv * dpd,
            p,
            p_d: pd[0],
            dp,
            dpd,
            mass,
            singular,
        }
    }

    /// The whole law in any scalar type, before the torque limit.
    pub fn law<T: Scalar>(&self, t: T, x: &InputsOf<T>) -> LawTerms<T> {
        let arm = &self.params.arm;
        let gains = &self.params.gains;
        let k = arm.k;
        let kinv = [1.0 / k[0], 1.0 / k[1]];

        // q̈ along the model flow, and q⃛ as its derivative with θ̇_M and Ḟ (F̈ = 0).
        let qdd = arm.link_acceleration(&x.q, &x.qd, &x.theta_m, &x.f);
        let dual = |a: &Vec2<T>, b: &Vec2<T>| Vec2([Dual::new(a[0], b[0]), Dual::new(a[1], b[1])]);
        let qddd = arm
            .link_acceleration(
                &dual(&x.q, &x.qd),
                &dual(&x.qd, &qdd),
                &dual(&x.theta_m, &x.dtheta_m),
                &dual(&x.f, &x.df),
            )
            .map(|d| d.eps);

        // Second-order jets in time: value, first and second derivative.
        let jet = |a: &Vec2<T>, b: &Vec2<T>, cc: &Vec2<T>| {
            Vec2(std::array::from_fn(|i| Dual2::new(a[i], b[i], cc[i])))
        };
        let pd = self.params.path.eval(t);
        let pd_jets = [
            jet(&pd[0], &pd[1], &pd[2]),
            jet(&pd[1], &pd[2], &pd[3]),
            jet(&pd[2], &pd[3], &pd[4]),
        ];
        let first = self.first_law(&jet(&x.q, &x.qd, &qdd), &jet(&x.qd, &qdd, &qddd), &pd_jets);
        let tau_d = first.tau_d.map(|d| d.re);
        let dtau_d = first.tau_d.map(|d| d.v1);
        let ddtau_d = first.tau_d.map(|d| d.v2);
        let w = first.w.map(|d| d.re);
        let dw = first.w.map(|d| d.v1);

        // Spring torque τ = K(θ_M − q) and its error e_τ = τ − τ_d.
        let e_tau = arm.spring_torque(&x.q, &x.theta_m) - tau_d;
        let de_tau = (x.dtheta_m - x.qd).scale(k) - dtau_d;

        // Second law: θ̇_Md = q̇ + K⁻¹ (τ̇_d − K_τ e_τ − J⁻¹ ΔṖ), and its time derivative.
        let dtheta_md = x.qd + (dtau_d - e_tau.scale(gains.k_tau) - w).scale(kinv);
        let ddtheta_md = qdd + (ddtau_d - de_tau.scale(gains.k_tau) - dw).scale(kinv);
        let e_theta = x.dtheta_m - dtheta_md;

        // Third law (erratum 3): u = I_M θ̈_Md − K_θ e_θ + τ_d.
        let u = ddtheta_md.scale(arm.i_m) - e_theta.scale(gains.k_theta) + tau_d;

        // Lyapunov function (eq. 18), with ΔṖᵀ M_P ΔṖ = (J⁻¹ΔṖ)ᵀ M (J⁻¹ΔṖ).
        let mass = Mat2(first.mass.0.map(|r| r.map(|d| d.re)));
        let half = c::<T>(0.5);
        let ki_m = [k[0] * arm.i_m[0], k[1] * arm.i_m[1]];
        let dp = first.dp.map(|d| d.re);
        let v = (w.dot(&(mass * w))
            + dp.dot(&dp.scale(gains.k_d))
            + e_tau.dot(&e_tau)
            + e_theta.dot(&e_theta.scale(ki_m)))
            * half;

        LawTerms {
            u,
            p: first.p.map(|d| d.re),
            p_d: first.p_d.map(|d| d.re),
            tau_d,
            e_tau,
            dtheta_md,
            e_theta,
            dp,
            dpd: first.dpd.map(|d| d.re),
            v,
            singular: first.singular,
        }
    }

    /// Checks the measurements: a non-finite one yields an error, never a torque.
    pub fn check_inputs(t: f64, x: &Inputs) -> Result<(), ControlError> {
        if !t.is_finite() {
            return Err(ControlError::NonFiniteTime(t));
        }
        for (name, value) in x.named() {
            if !value.is_finite() {
                return Err(ControlError::NonFiniteInput { name, value });
            }
        }
        Ok(())
    }

    /// One evaluation of the law at time t, with the torque limit applied.
    pub fn evaluate(&self, t: f64, x: &Inputs) -> Result<Outputs, ControlError> {
        Self::check_inputs(t, x)?;
        let terms = self.law(t, &x.lift::<f64>());
        self.finish(&terms)
    }

    /// Applies the torque limit and refuses a non-finite result.
    pub(crate) fn finish(&self, terms: &LawTerms<f64>) -> Result<Outputs, ControlError> {
        let checks: [(&'static str, &[f64]); 6] = [
            ("u", &terms.u.0),
            ("tau_d", &terms.tau_d.0),
            ("e_tau", &terms.e_tau.0),
            ("p", &terms.p.0),
            ("p_d", &terms.p_d.0),
            ("V", std::slice::from_ref(&terms.v)),
        ];
        for (name, vals) in checks {
            if vals.iter().any(|v| !v.is_finite()) {
                return Err(ControlError::NonFiniteOutput { name });
            }
        }
        let (u, saturated) = self.limit(terms.u.0);
        Ok(Outputs {
            u,
            u_unlimited: terms.u.0,
            p: terms.p.0,
            p_d: terms.p_d.0,
            tau_d: terms.tau_d.0,
            e_tau: terms.e_tau.0,
            e_theta: terms.e_theta.0,
            dtheta_md: terms.dtheta_md.0,
            v: terms.v,
            saturated,
            singular: terms.singular,
        })
    }

    /// Clips to ±u_max; true when a limit is active.
    pub fn limit(&self, u: [f64; 2]) -> ([f64; 2], bool) {
        let m = self.params.u_max;
        let out = [u[0].clamp(-m[0], m[0]), u[1].clamp(-m[1], m[1])];
        (out, out != u)
    }
}
