//! The exact reference plant: Spong's reduced model (paper eq. 1–2, docs/control-law.md "Plant
//! model") integrated by classical RK4, inputs held over each communication step, each step split
//! where the wall's contact switches (src/plant/rk4.rs). It is the oracle of the Rapier plant,
//! whose accuracy is about 1e-9 rad at one RK4 step per millisecond: the reference must be far
//! below that, so it never takes fewer than [`MIN_SUBSTEPS`] per millisecond.

use super::rk4::{self, Flow, Held, State};
use super::{ArmState, PlantParams};
use crate::model::{ParamError, Vec2};

/// RK4 steps per millisecond the reference takes at least (more if `substeps` asks): at 0.2 ms it
/// is within 1e-11 rad of itself at 40 per millisecond on the paper's replay, with or without the
/// wall (measured; the wall only since the steps are split at its switches).
pub const MIN_SUBSTEPS: u32 = 5;

#[derive(Debug, Clone)]
pub struct ReferencePlant {
    params: PlantParams,
    state: ArmState,
    time: f64,
    /// The wall's contact mode, held over each step (src/plant/rk4.rs).
    contact: bool,
}

impl ReferencePlant {
    pub fn new(params: PlantParams) -> Result<Self, ParamError> {
        params.validate()?;
        let mut plant = ReferencePlant {
            state: ArmState::at_rest(params.theta_0),
            params,
            time: 0.0,
            contact: false,
        };
        plant.set_state(plant.state);
        Ok(plant)
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }
    pub fn state(&self) -> &ArmState {
        &self.state
    }
    pub fn set_state(&mut self, state: ArmState) {
        self.state = state;
        self.contact = rk4::contact_at(&mut Held::at_rest(&*self), &state.to_array());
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

    /// Paper eq. 1–2 as a first-order system (docs/control-law.md, "Plant model"), with the
    /// wall's force by the held contact mode: [`super::Wall::force_in_contact`] or none.
    fn derivative(&self, x: &ArmState, u: [f64; 2], f_ext: [f64; 2], contact: bool) -> ArmState {
        let arm = &self.params.arm;
        let fc = match (&self.params.wall, contact) {
            (Some(wall), true) => {
                let q = Vec2(x.q);
                let v = arm.jacobian(&q) * Vec2(x.qd);
                wall.force_in_contact(wall.depth(arm.tip(&q).0), v.0)
            }
            _ => [0.0; 2],
        };
        let f = Vec2([fc[0] + f_ext[0], fc[1] + f_ext[1]]);
        let q = Vec2(x.q);
        let qd = Vec2(x.qd);
        let th = Vec2(x.theta_m);
        let thd = Vec2(x.dtheta_m);
        // Paper eq. 1: M q̈ + C q̇ + g = K (θ_M − q) + Jᵀ F.
        let qdd = arm.link_acceleration(&q, &qd, &th, &f);
        // Paper eq. 2, with the plant's motor friction: I_M θ̈_M = u − K (θ_M − q) − b_m θ̇_M.
        let thdd = arm.motor_acceleration(&q, &th, &thd, &Vec2(u), self.params.b_m);
        ArmState {
            q: x.qd,
            qd: qdd.0,
            theta_m: x.dtheta_m,
            dtheta_m: thdd.0,
        }
    }

    /// Advances by h with u and f_ext held, in ⌈h / (1 ms / max(substeps, [`MIN_SUBSTEPS`]))⌉
    /// equal RK4 steps, each split where the wall's contact switches.
    pub fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) {
        let n = rk4::internal_steps(h, self.params.substeps.max(MIN_SUBSTEPS));
        let dt = h / n;
        let mut x = self.state.to_array();
        let mut contact = self.contact;
        let mut flow = Held {
            plant: &*self,
            u,
            f_ext,
        };
        // Out of the finite range the reference has nothing to hold on to: its state turns
        // non-finite, as the model's would, and a caller sees it in the state.
        let mut k = 0.0;
        while k < n {
            if rk4::step(&mut flow, &mut x, &mut contact, dt).is_none() {
                x = [f64::NAN; 8];
                break;
            }
            k += 1.0;
        }
        self.state = ArmState::from_array(x);
        self.contact = contact;
        self.time += h;
    }

    /// Total mechanical energy (no contact energy).
    pub fn energy(&self) -> f64 {
        let s = &self.state;
        self.params.arm.energy(s.q, s.qd, s.theta_m, s.dtheta_m)
    }
}

impl Flow for Held<&ReferencePlant> {
    fn rate(&mut self, x: &State, contact: bool) -> Option<State> {
        let dx = self
            .plant
            .derivative(&ArmState::from_array(*x), self.u, self.f_ext, contact);
        Some(dx.to_array())
    }

    fn contact_function(&mut self, x: &State) -> Option<f64> {
        let wall = self.plant.params.wall.as_ref()?;
        let arm = &self.plant.params.arm;
        let q = Vec2([x[0], x[1]]);
        let v = arm.jacobian(&q) * Vec2([x[2], x[3]]);
        Some(wall.contact_function(wall.depth(arm.tip(&q).0), v.0))
    }
}
