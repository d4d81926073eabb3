//! Plants of the flexible-joint arm: the exact reference (Spong's model integrated by RK4), which
//! is the oracle of every other plant, FMU and HIL test; and the Rapier arm.

pub mod rapier;
pub mod reference;
mod rk4;
pub mod sensor;

pub use rapier::RapierPlant;
pub use reference::ReferencePlant;
pub use sensor::{Sensor, SensorParams};

use crate::model::{finite, non_negative, positive, ArmParams, ParamError, Vec2};

/// An optional wall: a half-plane with a penalty contact (docs/interface.md `wall_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    /// A point of the wall surface, `wall_p` (m).
    pub point: [f64; 2],
    /// Its outward normal (toward free space), `wall_n`; normalised when used.
    pub normal: [f64; 2],
    /// Contact stiffness `wall_k` (N/m).
    pub k: f64,
    /// Contact damping `wall_c` (N·s/m).
    pub c: f64,
}

impl Default for Wall {
    /// A wall at x = 0.25 m facing +x: the paper's path (x from 0.343 to 0.15 m) runs into it.
    fn default() -> Self {
        Wall {
            point: [0.25, 0.0],
            normal: [1.0, 0.0],
            k: 1000.0,
            c: 10.0,
        }
    }
}

impl Wall {
    pub fn unit_normal(&self) -> [f64; 2] {
        let n = self.normal[0].hypot(self.normal[1]);
        [self.normal[0] / n, self.normal[1] / n]
    }

    /// Penetration depth of a point (m), positive inside the wall.
    pub fn depth(&self, p: [f64; 2]) -> f64 {
        let n = self.unit_normal();
        -((p[0] - self.point[0]) * n[0] + (p[1] - self.point[1]) * n[1])
    }

    /// The penalty contact force acting on the robot for a penetration `depth` and a velocity
    /// `v` of the contact point: `F = max(0, k d − c v·n) n` where `d > 0`, else 0; it never
    /// pulls.
    pub fn force_at_depth(&self, depth: f64, v: [f64; 2]) -> [f64; 2] {
        if self.contact_function(depth, v) > 0.0 {
            self.force_in_contact(depth, v)
        } else {
            [0.0; 2]
        }
    }

    /// The penalty law without its clamps, `(k d − c v·n) n`: what the wall applies while in
    /// contact. The plants hold the contact mode over each integration step and split the step
    /// where the mode switches, so that no RK4 stage sees the jump at touch-down (the damping
    /// term at zero depth) or the kink at lift-off; a stage slightly past a switch then sees
    /// this law continued, not the clamp.
    pub fn force_in_contact(&self, depth: f64, v: [f64; 2]) -> [f64; 2] {
        let n = self.unit_normal();
        let vn = v[0] * n[0] + v[1] * n[1];
        let mag = self.k * depth - self.c * vn;
        [mag * n[0], mag * n[1]]
    }

    /// The rate of [`Self::force_at_depth`] for a contact point moving at `v` with acceleration
    /// `a`: `Ḟ = (−k v·n − c a·n) n` while the contact pushes (ḋ = −v·n), 0 otherwise.
    pub fn force_rate_at_depth(&self, depth: f64, v: [f64; 2], a: [f64; 2]) -> [f64; 2] {
        let n = self.unit_normal();
        let vn = v[0] * n[0] + v[1] * n[1];
        if self.contact_function(depth, v) <= 0.0 {
            return [0.0; 2];
        }
        let an = a[0] * n[0] + a[1] * n[1];
        let rate = -self.k * vn - self.c * an;
        [rate * n[0], rate * n[1]]
    }

    /// The contact function `g = min(k d, k d − c v·n)` (N): positive exactly where
    /// [`Self::force_at_depth`] pushes, and continuous in the state, so that its zeros are the
    /// contact switches (touch-down at `d = 0`, lift-off where the clamp `k d − c v·n` reaches
    /// 0) that the plants locate.
    pub fn contact_function(&self, depth: f64, v: [f64; 2]) -> f64 {
        let n = self.unit_normal();
        let vn = v[0] * n[0] + v[1] * n[1];
        let kd = self.k * depth;
        kd.min(kd - self.c * vn)
    }

    /// The contact force on a point at p moving at v.
    pub fn force(&self, p: [f64; 2], v: [f64; 2]) -> [f64; 2] {
        self.force_at_depth(self.depth(p), v)
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        for i in 0..2 {
            finite(&format!("wall_p[{}]", i + 1), self.point[i])?;
            finite(&format!("wall_n[{}]", i + 1), self.normal[i])?;
        }
        positive("wall_n", self.normal[0].hypot(self.normal[1]))?;
        positive("wall_k", self.k)?;
        non_negative("wall_c", self.c)
    }
}

/// Parameters of a plant (docs/interface.md, FlexibleJointArm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    pub arm: ArmParams,
    /// Initial link angles `theta_0` (rad); the motors start there at rest, springs relaxed.
    pub theta_0: [f64; 2],
    /// Motor viscous friction `b_m` (N·m·s/rad); the law does not model it.
    pub b_m: [f64; 2],
    pub wall: Option<Wall>,
    /// `substeps`: RK4 steps per millisecond, the plant's accuracy against its cost. A step of
    /// length h takes ⌈h / (1 ms / substeps)⌉ equal RK4 steps (at least one), so that no
    /// internal step exceeds 1 ms / substeps whatever h is. The reference plant, the oracle,
    /// takes at least [`reference::MIN_SUBSTEPS`] per millisecond.
    pub substeps: u32,
    /// Rotor 2 carried by link 1 (the complete model of the physical arm); Rapier plant only.
    pub rotor2_on_link1: bool,
}

impl Default for PlantParams {
    fn default() -> Self {
        PlantParams {
            arm: ArmParams::default(),
            theta_0: [0.0, std::f64::consts::FRAC_PI_2],
            b_m: [0.0; 2],
            wall: None,
            // One RK4 step per millisecond already puts the Rapier plant within 1e-9 rad of the
            // exact model on the paper's replay (tests/plant.rs).
            substeps: 1,
            rotor2_on_link1: false,
        }
    }
}

impl PlantParams {
    pub fn validate(&self) -> Result<(), ParamError> {
        self.arm.validate()?;
        for i in 0..2 {
            finite(&format!("theta_0[{}]", i + 1), self.theta_0[i])?;
            non_negative(&format!("b_m[{}]", i + 1), self.b_m[i])?;
        }
        if let Some(w) = &self.wall {
            w.validate()?;
        }
        if self.substeps == 0 || self.substeps > 100_000 {
            return Err(ParamError::new(
                "substeps",
                self.substeps as f64,
                "must be between 1 and 100000",
            ));
        }
        Ok(())
    }
}

/// Why a plant step was not taken; the plant is left where the step started.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    #[error("a step of {0} s: a step must be positive and finite")]
    Length(f64),
    #[error("the held inputs are not finite: u = {u:?} N·m, F_ext = {f_ext:?} N")]
    Inputs { u: [f64; 2], f_ext: [f64; 2] },
    #[error(
        "a step of {h} s takes {steps:.3e} RK4 steps at substeps = {substeps}, more than the \
         {max:.0e} a step may take: take shorter communication steps or fewer substeps"
    )]
    TooLong {
        h: f64,
        substeps: u32,
        steps: f64,
        max: f64,
    },
    #[error(
        "the arm's state would no longer be finite within {h} s of t = {t} s (u = {u:?} N·m, \
         F_ext = {f_ext:?} N): the inputs are beyond what the model can integrate"
    )]
    NonFinite {
        t: f64,
        h: f64,
        u: [f64; 2],
        f_ext: [f64; 2],
    },
}

/// The state of the reduced flexible-joint model.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmState {
    pub q: [f64; 2],
    pub qd: [f64; 2],
    pub theta_m: [f64; 2],
    pub dtheta_m: [f64; 2],
}

impl ArmState {
    /// At rest in pose `theta_0` with relaxed springs.
    pub fn at_rest(theta_0: [f64; 2]) -> Self {
        ArmState {
            q: theta_0,
            qd: [0.0; 2],
            theta_m: theta_0,
            dtheta_m: [0.0; 2],
        }
    }

    pub fn to_array(&self) -> [f64; 8] {
        crate::model::flatten([self.q, self.qd, self.theta_m, self.dtheta_m])
    }

    pub fn from_array(a: [f64; 8]) -> Self {
        let [q, qd, theta_m, dtheta_m] = crate::model::pairs(a);
        ArmState {
            q,
            qd,
            theta_m,
            dtheta_m,
        }
    }
}

/// The rate of the wall's contact force on an arm in state `x` at penetration `depth`, with the
/// tip acceleration of the reduced model (docs/control-law.md (1), (20)) under the total force
/// `f` on the end effector: exact for the plant's contact model when the plant is the reduced
/// model (the default); a prediction of it otherwise (rotor 2 on link 1).
pub fn contact_force_rate(
    arm: &ArmParams,
    wall: &Wall,
    depth: f64,
    x: &ArmState,
    f: [f64; 2],
) -> [f64; 2] {
    let (q, qd) = (Vec2(x.q), Vec2(x.qd));
    let qdd = arm.link_acceleration(&q, &qd, &Vec2(x.theta_m), &Vec2(f));
    let j = arm.jacobian(&q);
    let v = j * qd;
    let a = j * qdd + arm.jacobian_dot(&q, &qd) * qd;
    wall.force_rate_at_depth(depth, v.0, a.0)
}
