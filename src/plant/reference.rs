//! The exact reference plant: Spong's reduced model (docs/control-law.md (1)–(2)) integrated by
//! classical RK4 at a fixed internal step, inputs held over each communication step.

use super::{ArmState, PlantParams};
use crate::model::{ParamError, Vec2};

#[derive(Debug, Clone)]
pub struct ReferencePlant {
    params: PlantParams,
    state: ArmState,
    time: f64,
}

impl ReferencePlant {
    pub fn new(params: PlantParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(ReferencePlant {
            state: ArmState::at_rest(params.theta_0),
            params,
            time: 0.0,
        })
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }
    pub fn state(&self) -> &ArmState {
        &self.state
    }
    pub fn set_state(&mut self, state: ArmState) {
        self.state = state;
    }
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The contact force of the wall on the robot in state x (zero without a wall).
    pub fn contact_force(&self, x: &ArmState) -> [f64; 2] {
        let Some(wall) = &self.params.wall else {
            return [0.0; 2];
        };
        let q = Vec2(x.q);
        let p = self.params.arm.tip(&q);
        let v = self.params.arm.jacobian(&q) * Vec2(x.qd);
        wall.force(p.0, v.0)
    }

    /// What the end-effector sensor measures: contact plus the push, acting on the robot.
    pub fn sensor_force(&self, f_ext: [f64; 2]) -> [f64; 2] {
        let fc = self.contact_force(&self.state);
        [fc[0] + f_ext[0], fc[1] + f_ext[1]]
    }

    /// The rate of [`Self::sensor_force`]: the contact's (docs/control-law.md (20)); the push
    /// is held over the step, so it has none within the plant.
    pub fn sensor_force_rate(&self, f_ext: [f64; 2]) -> [f64; 2] {
        let Some(wall) = &self.params.wall else {
            return [0.0; 2];
        };
        let x = &self.state;
        let fc = self.contact_force(x);
        let depth = wall.depth(self.tip());
        let f = [fc[0] + f_ext[0], fc[1] + f_ext[1]];
        super::contact_force_rate(&self.params.arm, wall, depth, x, f)
    }

    /// The truth the sensors see: the state, the sensor force and its rate.
    pub fn truth(&self, f_ext: [f64; 2]) -> super::sensor::Truth {
        super::sensor::Truth {
            state: self.state,
            f: self.sensor_force(f_ext),
            df: self.sensor_force_rate(f_ext),
        }
    }

    /// The tip position.
    pub fn tip(&self) -> [f64; 2] {
        self.params.arm.tip(&Vec2(self.state.q)).0
    }

    /// Paper eq. 1–2 as a first-order system.
    fn derivative(&self, x: &ArmState, u: [f64; 2], f_ext: [f64; 2]) -> ArmState {
        let arm = &self.params.arm;
        let fc = self.contact_force(x);
        let f = Vec2([fc[0] + f_ext[0], fc[1] + f_ext[1]]);
        let q = Vec2(x.q);
        let qd = Vec2(x.qd);
        let th = Vec2(x.theta_m);
        let thd = Vec2(x.dtheta_m);
        let qdd = arm.link_acceleration(&q, &qd, &th, &f);
        let thdd = arm.motor_acceleration(&q, &th, &thd, &Vec2(u), self.params.b_m);
        ArmState {
            q: x.qd,
            qd: qdd.0,
            theta_m: x.dtheta_m,
            dtheta_m: thdd.0,
        }
    }

    /// Advances by h with u and f_ext held, in `substeps` RK4 steps.
    pub fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) {
        let n = self.params.substeps;
        let dt = h / n as f64;
        let axpy = |x: &ArmState, k: &ArmState, a: f64| {
            let (xa, ka) = (x.to_array(), k.to_array());
            ArmState::from_array(std::array::from_fn(|i| xa[i] + a * ka[i]))
        };
        for _ in 0..n {
            let x = self.state;
            let k1 = self.derivative(&x, u, f_ext);
            let k2 = self.derivative(&axpy(&x, &k1, 0.5 * dt), u, f_ext);
            let k3 = self.derivative(&axpy(&x, &k2, 0.5 * dt), u, f_ext);
            let k4 = self.derivative(&axpy(&x, &k3, dt), u, f_ext);
            let (xa, a1, a2, a3, a4) = (
                x.to_array(),
                k1.to_array(),
                k2.to_array(),
                k3.to_array(),
                k4.to_array(),
            );
            self.state = ArmState::from_array(std::array::from_fn(|i| {
                xa[i] + dt / 6.0 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i])
            }));
        }
        self.time += h;
    }

    /// Total mechanical energy (no contact energy).
    pub fn energy(&self) -> f64 {
        let s = &self.state;
        self.params.arm.energy(s.q, s.qd, s.theta_m, s.dtheta_m)
    }
}
