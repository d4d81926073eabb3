//! The arm's measured signals at one sample: one type for what the sensors deliver (the sensor
//! model's reading, a robot's to the HIL driver), the plant FMUs' outputs of these names and the
//! controller's inputs (docs/interface.md), so that a reading reaches the law without a copy
//! field by field.

use super::{flatten, pairs};

/// The measurements at one sample, in the controller FMU's input order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Signals {
    /// Link angles q (rad).
    pub theta: [f64; 2],
    /// Link velocities q̇ (rad/s).
    pub dtheta: [f64; 2],
    /// Motor angles after the gear θ_M (rad).
    pub theta_m: [f64; 2],
    /// Motor velocities θ̇_M (rad/s).
    pub dtheta_m: [f64; 2],
    /// Force on the end effector, workspace frame (N).
    pub f: [f64; 2],
    /// Its rate Ḟ (N/s); 0 where the sensor gives none, which the controller reads as unknown.
    pub df: [f64; 2],
}

impl Default for Signals {
    /// The arm's default pose (0, π/2) at rest with relaxed springs (docs/interface.md).
    fn default() -> Self {
        let pose = [0.0, std::f64::consts::FRAC_PI_2];
        Signals {
            theta: pose,
            dtheta: [0.0; 2],
            theta_m: pose,
            dtheta_m: [0.0; 2],
            f: [0.0; 2],
            df: [0.0; 2],
        }
    }
}

impl Signals {
    /// The FMU names of [`Signals::to_array`]'s values (docs/interface.md).
    pub const NAMES: [&'static str; 12] = [
        "theta[1]",
        "theta[2]",
        "dtheta[1]",
        "dtheta[2]",
        "theta_m[1]",
        "theta_m[2]",
        "dtheta_m[1]",
        "dtheta_m[2]",
        "F[1]",
        "F[2]",
        "dF[1]",
        "dF[2]",
    ];

    /// The twelve signals in FMU order, with their names.
    pub fn named(&self) -> [(&'static str, f64); 12] {
        let v = self.to_array();
        std::array::from_fn(|i| (Self::NAMES[i], v[i]))
    }

    pub fn to_array(&self) -> [f64; 12] {
        let s = self;
        flatten([s.theta, s.dtheta, s.theta_m, s.dtheta_m, s.f, s.df])
    }

    pub fn from_array(a: [f64; 12]) -> Self {
        let [theta, dtheta, theta_m, dtheta_m, f, df] = pairs(a);
        Signals {
            theta,
            dtheta,
            theta_m,
            dtheta_m,
            f,
            df,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}
