//! Planned end-effector paths: the paper's cosine-blended straight line (section V) and a general
//! path given as position and its first four time derivatives.

use crate::model::{c, ArmParams, ParamError, Scalar, Vec2};
use std::fmt::Debug;
use std::sync::Arc;

/// A planned path given by the user: at time t, `[P_d, Ṗ_d, P̈_d, P⃛_d, P⁗_d]`.
///
/// The law needs up to the fourth derivative (θ̈_Md contains τ̈_d, which contains P⁗_d).
pub trait PathFn: Send + Sync + Debug {
    fn eval(&self, t: f64) -> [[f64; 2]; 5];
}

/// The paper's straight line from `p_o` to `p_f` with the cosine blend
/// `X_d = X_o + ½ (X_f − X_o)(1 − cos(π t / t_f))` (same for Y), held at `p_f` after `t_f`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CosineLine {
    pub p_o: [f64; 2],
    pub p_f: [f64; 2],
    pub t_f: f64,
}

impl Default for CosineLine {
    /// The default path (docs/control-law.md (25), "Defaults"): from f(0, π/2) =
    /// (0.343, 0.267) m to (0.15, 0.40) m in 5 s.
    fn default() -> Self {
        CosineLine {
            p_o: [0.343, 0.267],
            p_f: [0.15, 0.40],
            t_f: 5.0,
        }
    }
}

#[derive(Debug, Clone)]
pub enum Path {
    Cosine(CosineLine),
    Custom(Arc<dyn PathFn>),
}

impl Default for Path {
    fn default() -> Self {
        Path::Cosine(CosineLine::default())
    }
}

impl CosineLine {
    /// Position and four derivatives, exact in any scalar type (including a dual time).
    fn eval<T: Scalar>(&self, t: T) -> [Vec2<T>; 5] {
        let hold = |p: [f64; 2]| {
            [
                Vec2::from_f64(p),
                Vec2::zero(),
                Vec2::zero(),
                Vec2::zero(),
                Vec2::zero(),
            ]
        };
        if t.re() >= self.t_f {
            return hold(self.p_f);
        }
        if t.re() < 0.0 {
            return hold(self.p_o);
        }
        let w = std::f64::consts::PI / self.t_f;
        let (s, co) = (t * w).sin_cos();
        let half = |i: usize| 0.5 * (self.p_f[i] - self.p_o[i]);
        let axis = |k: usize| {
            Vec2(std::array::from_fn(|i| {
                let a = half(i);
                match k {
                    0 => (T::one() - co) * a + self.p_o[i],
                    1 => s * (a * w),
                    2 => co * (a * w * w),
                    3 => s * (-a * w.powi(3)),
                    _ => co * (-a * w.powi(4)),
                }
            }))
        };
        std::array::from_fn(axis)
    }
}

impl Path {
    /// `[P_d, Ṗ_d, P̈_d, P⃛_d, P⁗_d]` at t.
    ///
    /// For a custom path and a dual-valued t, each derivative's own derivative is the next one
    /// (exact to first order); the fifth derivative is not known and taken as zero, so only the
    /// cosine line gives exact time derivatives of the motor torque itself.
    pub fn eval<T: Scalar>(&self, t: T) -> [Vec2<T>; 5] {
        match self {
            Path::Cosine(line) => line.eval(t),
            Path::Custom(f) => {
                let tr = t.re();
                let d = f.eval(tr);
                let dt = t - c::<T>(tr);
                std::array::from_fn(|k| {
                    let base = Vec2::from_f64(d[k]);
                    if k < 4 {
                        base + Vec2::from_f64(d[k + 1]) * dt
                    } else {
                        base
                    }
                })
            }
        }
    }

    /// Checks the cosine line's parameters and that the whole line lies in the arm's annulus
    /// `|l1 − l2| ≤ |P| ≤ l1 + l2`.
    pub fn validate(&self, arm: &ArmParams) -> Result<(), ParamError> {
        let Path::Cosine(line) = self else {
            return Ok(());
        };
        for i in 0..2 {
            crate::model::finite(&format!("p_o[{}]", i + 1), line.p_o[i])?;
            crate::model::finite(&format!("p_f[{}]", i + 1), line.p_f[i])?;
        }
        crate::model::positive("t_f", line.t_f)?;
        let reach = arm.l[0] + arm.l[1];
        let inner = (arm.l[0] - arm.l[1]).abs();
        let norm = |p: [f64; 2]| p[0].hypot(p[1]);
        for (name, p) in [("p_o", line.p_o), ("p_f", line.p_f)] {
            let r = norm(p);
            if r > reach {
                return Err(ParamError::new(
                    format!("{name}[1]"),
                    p[0],
                    "the point is out of the arm's reach (|p| > l1 + l2)",
                ));
            }
        }
        // The distance from the origin is smallest at the foot of the perpendicular, if it falls
        // inside the segment, else at an end.
        let d = [line.p_f[0] - line.p_o[0], line.p_f[1] - line.p_o[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let s = if len2 > 0.0 {
            (-(line.p_o[0] * d[0] + line.p_o[1] * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let closest = [line.p_o[0] + s * d[0], line.p_o[1] + s * d[1]];
        if norm(closest) < inner {
            return Err(ParamError::new(
                "p_f[1]",
                line.p_f[0],
                "the line from p_o to p_f passes inside the arm's inner radius |l1 − l2|",
            ));
        }
        Ok(())
    }
}
