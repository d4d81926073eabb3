//! The 2-link planar flexible-joint arm of docs/control-law.md (1)–(7) (Spong's reduced model,
//! paper eq. 1–2): kinematics, the link-side inertia, Coriolis and gravity terms, and the motor
//! side.
//!
//! Every function is generic over [`Scalar`], so the same expressions evaluate in `f64`, in dual
//! numbers and in jets; nothing here is differentiated by hand except the Jacobian, whose
//! correctness is tested against finite differences of P.

pub mod mat2;
pub mod signals;

pub use mat2::{c, Mat2, Scalar, Vec2};
use num_dual::Dual;
pub use signals::Signals;

/// The pairs (one value per joint or axis) one after the other, as the FMUs order them.
pub fn flatten<const N: usize, const M: usize>(pairs: [[f64; 2]; N]) -> [f64; M] {
    const { assert!(M == 2 * N) };
    std::array::from_fn(|i| pairs[i / 2][i % 2])
}

/// The inverse of [`flatten`].
pub fn pairs<const N: usize, const M: usize>(a: [f64; M]) -> [[f64; 2]; N] {
    const { assert!(M == 2 * N) };
    std::array::from_fn(|k| [a[2 * k], a[2 * k + 1]])
}

/// An invalid parameter, named as in docs/interface.md.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("parameter `{name}` = {value} is invalid: {reason}")]
pub struct ParamError {
    pub name: String,
    pub value: f64,
    pub reason: &'static str,
}

impl ParamError {
    pub fn new(name: impl Into<String>, value: f64, reason: &'static str) -> Self {
        ParamError {
            name: name.into(),
            value,
            reason,
        }
    }
}

/// Checks `value > 0` and finite.
pub fn positive(name: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(name, value, "must be positive and finite"))
    }
}

/// Checks `value ≥ 0` and finite.
pub fn non_negative(name: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(
            name,
            value,
            "must be zero or positive, and finite",
        ))
    }
}

/// A check of one value, naming it in its error.
pub type Check = fn(&str, f64) -> Result<(), ParamError>;

/// Checks each pair with its check, component by component (`name[1]` of every pair, then
/// `name[2]`), so that the error names the first bad one in docs/interface.md's order.
pub fn pairwise(pairs: &[(Check, &str, [f64; 2])]) -> Result<(), ParamError> {
    for i in 0..2 {
        for (check, name, v) in pairs {
            check(&format!("{name}[{}]", i + 1), v[i])?;
        }
    }
    Ok(())
}

/// Checks that `value` is finite.
pub fn finite(name: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ParamError::new(name, value, "must be finite"))
    }
}

/// Physical parameters of the arm (docs/interface.md names; defaults from docs/control-law.md,
/// "Defaults").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmParams {
    /// Link lengths `l[i]` (m).
    pub l: [f64; 2],
    /// Link masses `m[i]` (kg).
    pub m: [f64; 2],
    /// Distance from joint i to the centre of mass of link i, `lc[i]` (m).
    pub lc: [f64; 2],
    /// Link inertia about its centre of mass, `I[i]` (kg·m²).
    pub inertia: [f64; 2],
    /// Mass lumped at the elbow (the joint-2 drive), `m_elbow` (kg).
    pub m_elbow: f64,
    /// Mass at the tip (force sensor and tool), `m_tip` (kg).
    pub m_tip: f64,
    /// Gravity along −y, `g` (m/s²); 0 for the horizontal arm of the paper.
    pub g: f64,
    /// Joint spring stiffness `K[i]` (N·m/rad).
    pub k: [f64; 2],
    /// Motor inertia reflected through the gear, `I_M[i]` (kg·m²).
    pub i_m: [f64; 2],
}

impl Default for ArmParams {
    fn default() -> Self {
        let l = [0.343, 0.267];
        let m = [0.8, 0.3];
        ArmParams {
            l,
            m,
            lc: [0.17, 0.13],
            inertia: [m[0] * l[0] * l[0] / 12.0, m[1] * l[1] * l[1] / 12.0],
            m_elbow: 1.5,
            m_tip: 0.25,
            g: 0.0,
            k: [9.0, 4.0],
            i_m: [0.0635, 0.0030],
        }
    }
}

impl ArmParams {
    /// Every parameter positive and finite where it must be; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ParamError> {
        pairwise(&[
            (positive, "l", self.l),
            (positive, "m", self.m),
            (positive, "lc", self.lc),
            (positive, "I", self.inertia),
            (positive, "K", self.k),
            (positive, "I_M", self.i_m),
        ])?;
        non_negative("m_elbow", self.m_elbow)?;
        non_negative("m_tip", self.m_tip)?;
        finite("g", self.g)?;
        Ok(())
    }

    /// The three inertia constants of M(q): `M11 = a + 2b c2`, `M12 = d + b c2`, `M22 = d`
    /// (docs/control-law.md (5)).
    fn inertia_constants(&self) -> (f64, f64, f64) {
        let [l1, l2] = self.l;
        let [m1, m2] = self.m;
        let [lc1, lc2] = self.lc;
        let [i1, i2] = self.inertia;
        let mt = self.m_tip;
        let a = m1 * lc1 * lc1
            + i1
            + self.m_elbow * l1 * l1
            + m2 * (l1 * l1 + lc2 * lc2)
            + i2
            + mt * (l1 * l1 + l2 * l2);
        let b = m2 * l1 * lc2 + mt * l1 * l2;
        let d = m2 * lc2 * lc2 + i2 + mt * l2 * l2;
        (a, b, d)
    }

    /// End-effector position `P = f(q)`.
    pub fn tip<S: Scalar>(&self, q: &Vec2<S>) -> Vec2<S> {
        let [l1, l2] = self.l;
        let q12 = q[0] + q[1];
        Vec2::new(
            q[0].cos() * l1 + q12.cos() * l2,
            q[0].sin() * l1 + q12.sin() * l2,
        )
    }

    /// Jacobian `J = ∂P/∂q`.
    pub fn jacobian<S: Scalar>(&self, q: &Vec2<S>) -> Mat2<S> {
        let [l1, l2] = self.l;
        let q12 = q[0] + q[1];
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = q12.sin_cos();
        Mat2::new(
            -(s1 * l1 + s12 * l2),
            -(s12 * l2),
            c1 * l1 + c12 * l2,
            c12 * l2,
        )
    }

    /// `J̇ = dJ/dt` along `q̇`.
    pub fn jacobian_dot<S: Scalar>(&self, q: &Vec2<S>, qd: &Vec2<S>) -> Mat2<S> {
        let [l1, l2] = self.l;
        let q12 = q[0] + q[1];
        let w12 = qd[0] + qd[1];
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = q12.sin_cos();
        Mat2::new(
            -(c1 * qd[0] * l1 + c12 * w12 * l2),
            -(c12 * w12 * l2),
            -(s1 * qd[0] * l1 + s12 * w12 * l2),
            -(s12 * w12 * l2),
        )
    }

    /// Link-side inertia matrix `M(q)`.
    pub fn mass<S: Scalar>(&self, q: &Vec2<S>) -> Mat2<S> {
        let (a, b, d) = self.inertia_constants();
        let c2 = q[1].cos();
        let m12 = c2 * b + d;
        Mat2::new(c2 * (2.0 * b) + a, m12, m12, c(d))
    }

    /// Coriolis and centrifugal matrix `C(q, q̇)` from the Christoffel symbols of M, so that
    /// `Ṁ − 2C` is skew-symmetric: `C_ij = Σ_k ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i) q̇_k`.
    /// The partial derivatives of M come from dual numbers over [`Self::mass`] itself.
    pub fn coriolis<S: Scalar>(&self, q: &Vec2<S>, qd: &Vec2<S>) -> Mat2<S> {
        let dm: [Mat2<S>; 2] = std::array::from_fn(|k| {
            let qk = Vec2(std::array::from_fn(|i| {
                let eps = if i == k { S::one() } else { S::zero() };
                Dual::new(q[i], eps)
            }));
            let m = self.mass(&qk);
            Mat2(std::array::from_fn(|i| {
                std::array::from_fn(|j| m.0[i][j].eps)
            }))
        });
        let half = c::<S>(0.5);
        Mat2(std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                (0..2)
                    .map(|k| (dm[k].0[i][j] + dm[j].0[i][k] - dm[i].0[j][k]) * half * qd[k])
                    .fold(S::zero(), |acc, x| acc + x)
            })
        }))
    }

    /// Gravity torque `g(q) = ∂U/∂q`, U = g · Σ mass · (its y-coordinate).
    pub fn gravity<S: Scalar>(&self, q: &Vec2<S>) -> Vec2<S> {
        let [l1, l2] = self.l;
        let [m1, m2] = self.m;
        let [lc1, lc2] = self.lc;
        let outer = m2 * lc2 + self.m_tip * l2;
        let inner = m1 * lc1 + (self.m_elbow + m2 + self.m_tip) * l1;
        let c1 = q[0].cos();
        let c12 = (q[0] + q[1]).cos();
        Vec2::new((c1 * inner + c12 * outer) * self.g, c12 * (outer * self.g))
    }

    /// Potential energy of gravity, U(q).
    pub fn gravity_potential(&self, q: [f64; 2]) -> f64 {
        let [l1, l2] = self.l;
        let [m1, m2] = self.m;
        let [lc1, lc2] = self.lc;
        let s1 = q[0].sin();
        let s12 = (q[0] + q[1]).sin();
        self.g
            * ((m1 * lc1 + (self.m_elbow + m2 + self.m_tip) * l1) * s1
                + (m2 * lc2 + self.m_tip * l2) * s12)
    }

    /// Spring torque on the links `τ = K (θ_M − q)`.
    pub fn spring_torque<S: Scalar>(&self, q: &Vec2<S>, theta_m: &Vec2<S>) -> Vec2<S> {
        (*theta_m - *q).scale(self.k)
    }

    /// Link acceleration along the model flow (paper eq. 1):
    /// `q̈ = M⁻¹ ( K(θ_M − q) + Jᵀ F − C q̇ − g )` (docs/control-law.md (20)).
    pub fn link_acceleration<S: Scalar>(
        &self,
        q: &Vec2<S>,
        qd: &Vec2<S>,
        theta_m: &Vec2<S>,
        f: &Vec2<S>,
    ) -> Vec2<S> {
        let rhs = self.spring_torque(q, theta_m) + self.jacobian(q).transpose() * *f
            - self.coriolis(q, qd) * *qd
            - self.gravity(q);
        self.mass(q).solve(&rhs)
    }

    /// Motor acceleration (paper eq. 2), with optional motor viscous friction `b_m` (not in the
    /// law): `I_M θ̈_M = u − K(θ_M − q) − b_m θ̇_M`.
    pub fn motor_acceleration<S: Scalar>(
        &self,
        q: &Vec2<S>,
        theta_m: &Vec2<S>,
        dtheta_m: &Vec2<S>,
        u: &Vec2<S>,
        b_m: [f64; 2],
    ) -> Vec2<S> {
        let net = *u - self.spring_torque(q, theta_m) - dtheta_m.scale(b_m);
        net.scale([1.0 / self.i_m[0], 1.0 / self.i_m[1]])
    }

    /// Total mechanical energy: link and motor kinetic energy, spring and gravity potential.
    pub fn energy(&self, q: [f64; 2], qd: [f64; 2], theta_m: [f64; 2], dtheta_m: [f64; 2]) -> f64 {
        let qv = Vec2(q);
        let qdv = Vec2(qd);
        let link = 0.5 * qdv.dot(&(self.mass(&qv) * qdv));
        let motor: f64 = (0..2)
            .map(|i| 0.5 * self.i_m[i] * dtheta_m[i].powi(2))
            .sum();
        let spring: f64 = (0..2)
            .map(|i| 0.5 * self.k[i] * (theta_m[i] - q[i]).powi(2))
            .sum();
        link + motor + spring + self.gravity_potential(q)
    }
}
