//! The simulated robot: a plant of this project (the Rapier arm or the reference RK4 model) behind
//! [`RobotDriver`], integrated one driver period at a time, so that every HIL session can be
//! rehearsed without the arm.

use super::driver::{RobotDriver, RobotError, RobotInfo, Sensors};
use crate::model::ArmParams;
use crate::plant::rapier::RapierPlant;
use crate::plant::{ArmState, ReferencePlant};

/// A plant that a simulated robot can wrap: the reference plant, the Rapier plant.
pub trait SimPlant: Send + 'static {
    fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64);
    fn arm_state(&self) -> ArmState;
    /// Force on the robot's end effector from its environment (a wall), without the push.
    fn contact_force(&self) -> [f64; 2];
    fn arm(&self) -> ArmParams;
    fn name(&self) -> &'static str;
}

impl SimPlant for ReferencePlant {
    fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) {
        ReferencePlant::step(self, u, f_ext, h)
    }
    fn arm_state(&self) -> ArmState {
        *self.state()
    }
    fn contact_force(&self) -> [f64; 2] {
        self.sensor_force([0.0; 2])
    }
    fn arm(&self) -> ArmParams {
        self.params().arm
    }
    fn name(&self) -> &'static str {
        "reference plant (RK4)"
    }
}

impl SimPlant for RapierPlant {
    fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) {
        RapierPlant::step(self, u, f_ext, h)
    }
    fn arm_state(&self) -> ArmState {
        self.state()
    }
    fn contact_force(&self) -> [f64; 2] {
        RapierPlant::contact_force(self)
    }
    fn arm(&self) -> ArmParams {
        self.params().arm
    }
    fn name(&self) -> &'static str {
        "Rapier plant"
    }
}

/// A simulated robot: a plant integrated one driver period at a time with the torque written
/// in that period, so that a session can be rehearsed without the arm.
pub struct SimRobot<P: SimPlant> {
    plant: P,
    u: [f64; 2],
    push: [f64; 2],
}

impl<P: SimPlant> SimRobot<P> {
    pub fn new(plant: P) -> Self {
        SimRobot {
            plant,
            u: [0.0; 2],
            push: [0.0; 2],
        }
    }
}

impl<P: SimPlant> RobotDriver for SimRobot<P> {
    fn info(&self) -> RobotInfo {
        RobotInfo {
            name: format!("simulated robot: {}", self.plant.name()),
            arm: self.plant.arm(),
            virtual_push: true,
        }
    }
    fn read(&mut self) -> Result<Sensors, RobotError> {
        let s = self.plant.arm_state();
        Ok(Sensors {
            q: s.q,
            qd: s.qd,
            theta_m: s.theta_m,
            dtheta_m: s.dtheta_m,
            force: self.plant.contact_force(),
        })
    }
    fn write_torque(&mut self, u: [f64; 2]) -> Result<(), RobotError> {
        self.u = u;
        Ok(())
    }
    fn disable(&mut self) {
        self.u = [0.0; 2];
        self.push = [0.0; 2];
    }
    fn set_push(&mut self, f: [f64; 2]) {
        self.push = f;
    }
    fn advance(&mut self, h: f64) {
        self.plant.step(self.u, self.push, h);
    }
}
