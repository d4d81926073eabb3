//! The simulated robot: a plant of this project (the Rapier arm or the reference RK4 model) behind
//! [`RobotDriver`], integrated one driver period at a time, so that every HIL session can be
//! rehearsed without the arm.

use super::driver::{RobotDriver, RobotError, RobotInfo, Sensors};
use crate::model::ArmParams;
use crate::plant::rapier::RapierPlant;
use crate::plant::sensor::Truth;
use crate::plant::{ArmState, ReferencePlant, Sensor, SensorParams};

/// A plant that a simulated robot can wrap: the reference plant, the Rapier plant.
pub trait SimPlant: Send + 'static {
    /// One period with u and f_ext held; an error where the plant cannot integrate it (its
    /// state would leave the finite numbers), the plant then left where it was.
    fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) -> Result<(), String>;
    fn arm_state(&self) -> ArmState;
    /// Force on the robot's end effector from its environment (a wall), without the push.
    fn contact_force(&self) -> [f64; 2];
    fn arm(&self) -> ArmParams;
    fn name(&self) -> &'static str;
    /// The same plant at its initial state (the recovery from a state that left the finite
    /// numbers).
    fn rebuilt(&self) -> Result<Self, String>
    where
        Self: Sized;
}

impl SimPlant for ReferencePlant {
    fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) -> Result<(), String> {
        // The oracle steps whatever comes: a state that overflowed reads as not finite.
        ReferencePlant::step(self, u, f_ext, h);
        Ok(())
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
    fn rebuilt(&self) -> Result<Self, String> {
        ReferencePlant::new(*self.params()).map_err(|e| e.to_string())
    }
}

impl SimPlant for RapierPlant {
    fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) -> Result<(), String> {
        RapierPlant::try_step(self, u, f_ext, h).map_err(|e| e.to_string())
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
    fn rebuilt(&self) -> Result<Self, String> {
        RapierPlant::new(*self.params()).map_err(|e| e.to_string())
    }
}

/// Beyond these an arm's simulated state has overflowed (rad, rad/s): a thousand radians of
/// winding, ten thousand radians a second.
const MAX_ANGLE: f64 = 1e3;
const MAX_RATE: f64 = 1e4;

/// A simulated robot: a plant integrated one driver period at a time with the torque written
/// in that period, so that a session can be rehearsed without the arm. Its sensors are the
/// project's sensor model (src/plant/sensor.rs), ideal unless given; it reads the contact force
/// only, since the adapter adds the virtual push to the force it reports.
pub struct SimRobot<P: SimPlant> {
    plant: P,
    u: [f64; 2],
    push: [f64; 2],
    sensor: Sensor,
    /// Time since start, summed over the driver's periods (the sensor's sample times).
    t: f64,
    /// Why the plant refused a period: every read fails until [`RobotDriver::recover`], as a
    /// robot's sensors that stopped answering would.
    failed: Option<String>,
}

impl<P: SimPlant> SimRobot<P> {
    /// With ideal sensors, zeroed at the plant's initial pose.
    pub fn new(plant: P) -> Self {
        let zero = plant.arm_state().q;
        let sensor = Sensor::new(SensorParams::ideal(), zero).expect("ideal sensors are valid");
        Self::with_sensor(plant, sensor)
    }

    /// With these sensors (zero them at the plant's initial pose).
    pub fn with_sensor(plant: P, sensor: Sensor) -> Self {
        SimRobot {
            plant,
            u: [0.0; 2],
            push: [0.0; 2],
            sensor,
            t: 0.0,
            failed: None,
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
        if let Some(why) = &self.failed {
            return Err(RobotError(format!("the simulated arm stopped: {why}")));
        }
        // Once per tick: the sample is taken and committed at once. The driver reports no force
        // rate, so the truth's is not needed, and the reading's is 0 as a robot's is.
        let truth = Truth {
            state: self.plant.arm_state(),
            f: self.plant.contact_force(),
            df: [0.0; 2],
        };
        Ok(Sensors {
            df: [0.0; 2],
            ..self.sensor.sample(self.t, &truth)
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
        if self.failed.is_none() {
            self.failed = self.plant.step(self.u, self.push, h).err();
        }
        self.t += h;
    }
    /// A simulated arm whose state overflowed (pushed past what its integrator holds: values
    /// that are not finite, or beyond any motion of an arm) or whose plant refused a period
    /// starts again at its initial pose, so
    /// that re-arming clears the fault without a restart. A sane state is left alone.
    fn recover(&mut self) -> Result<(), RobotError> {
        let s = self.plant.arm_state();
        let sane = |v: &[f64; 2], bound: f64| v.iter().all(|x| x.is_finite() && x.abs() < bound);
        let ok = sane(&s.q, MAX_ANGLE)
            && sane(&s.theta_m, MAX_ANGLE)
            && sane(&s.qd, MAX_RATE)
            && sane(&s.dtheta_m, MAX_RATE)
            && sane(&self.plant.contact_force(), f64::INFINITY);
        if !ok || self.failed.is_some() {
            self.plant = self.plant.rebuilt().map_err(RobotError)?;
            self.u = [0.0; 2];
            self.push = [0.0; 2];
            self.failed = None;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::PlantParams;

    #[test]
    fn an_overflowed_simulated_arm_recovers_at_its_initial_pose() {
        let mut r = SimRobot::new(ReferencePlant::new(PlantParams::default()).unwrap());
        let rest = r.read().unwrap();
        r.set_push([1e300, 0.0]);
        for _ in 0..10 {
            r.advance(1e-3);
        }
        let broken = r.read().unwrap();
        assert!(
            ![broken.theta, broken.dtheta]
                .iter()
                .flatten()
                .all(|v| v.is_finite()),
            "a 1e300 N push overflows the arm: {broken:?}"
        );
        r.recover().unwrap();
        assert_eq!(r.read().unwrap(), rest);
    }

    #[test]
    fn a_rapier_arm_that_refuses_a_period_fails_its_reads_until_recovered() {
        let mut r = SimRobot::new(RapierPlant::new(PlantParams::default()).unwrap());
        let rest = r.read().unwrap();
        r.set_push([1e300, 0.0]);
        for _ in 0..3 {
            r.advance(1e-3);
        }
        let e = r.read().unwrap_err();
        assert!(e.0.contains("no longer be finite"), "{e:?}");
        r.recover().unwrap();
        assert_eq!(r.read().unwrap(), rest);
    }
}
