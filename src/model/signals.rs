//! The arm's measured signals at one sample: one type for what the sensors deliver (the sensor
//! model's reading, a robot's to the HIL driver), the plant FMUs' outputs of these names and the
//! controller's inputs (docs/interface.md), so that a reading reaches the law without a copy
//! field by field.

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
    /// The twelve signals in FMU order, with their docs/interface.md names.
    pub fn named(&self) -> [(&'static str, f64); 12] {
        [
            ("theta[1]", self.theta[0]),
            ("theta[2]", self.theta[1]),
            ("dtheta[1]", self.dtheta[0]),
            ("dtheta[2]", self.dtheta[1]),
            ("theta_m[1]", self.theta_m[0]),
            ("theta_m[2]", self.theta_m[1]),
            ("dtheta_m[1]", self.dtheta_m[0]),
            ("dtheta_m[2]", self.dtheta_m[1]),
            ("F[1]", self.f[0]),
            ("F[2]", self.f[1]),
            ("dF[1]", self.df[0]),
            ("dF[2]", self.df[1]),
        ]
    }

    pub fn to_array(&self) -> [f64; 12] {
        self.named().map(|(_, v)| v)
    }

    pub fn from_array(a: [f64; 12]) -> Self {
        Signals {
            theta: [a[0], a[1]],
            dtheta: [a[2], a[3]],
            theta_m: [a[4], a[5]],
            dtheta_m: [a[6], a[7]],
            f: [a[8], a[9]],
            df: [a[10], a[11]],
        }
    }

    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}
