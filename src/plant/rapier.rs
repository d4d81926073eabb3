//! The flexible-joint arm in Rapier (rapier2d-f64): the links on revolute joints of a
//! reduced-coordinate multibody, one rotor body per motor (grounded, turning about its locked
//! centre; rotor 2 a multibody link on link 1 in the complete model), each motor-link coupling a
//! torsional spring that this module applies itself, and the end effector a ball collider that
//! touches a wall made of colliders.
//!
//! Why it is built this way (issue 4, measured on Rapier 0.36):
//!
//! - Rapier's joint motors and multibody springs are implicit and add numerical damping
//!   (ζ ≈ ω·h/2): they are not the springs of the model of docs/control-law.md (1)–(2). The spring
//!   torques `τ = K (θ_M − q)` (paper eq. 1–2) are therefore applied to both sides as body
//!   torques, recomputed before every physics step, with `num_solver_iterations = 1` so that
//!   Rapier does not hold them across internal substeps (that injects energy). The multibody's
//!   default joint damping (0.1 per angular dof) is removed for the same reason.
//! - A physics step of Rapier is symplectic Euler: `v⁺ = v + dt a(q, v)`, `q⁺ = q + dt v⁺`. Read
//!   with the velocity living half a step behind the positions, that is the leapfrog (Störmer–Verlet,
//!   a Strang kick-drift-kick splitting whose consecutive half-kicks merged), second order for the
//!   forces that depend on positions, as the springs do. Two things keep the plant's outputs on that
//!   order, at no extra physics step: the first physics step of a communication step kicks with the
//!   mean of the previous and the new held inputs (each input then acts exactly over its own
//!   interval), and the velocities reported at a communication point are the stored half-step
//!   velocity plus half the last kick.
//! - Rapier treats the velocity-dependent forces of a multibody (Coriolis, centrifugal)
//!   semi-implicitly, at the end-of-step velocity: a first-order error that dominates the link
//!   angles. Each physics step therefore starts from the stored velocity minus half the last kick,
//!   which moves that evaluation near the middle of the step, and gives the half kick back to the
//!   velocities and positions afterwards. Measured on the replayed paper loop, this divides the
//!   error by 2.7; the link angles stay first order (the deflections are far below their budget).
//!   Friction and contact damping use the same half-kick velocity estimate.
//! - The contact is a penalty spring-damper ([`super::Wall::force_at_depth`]) on the penetration depth that
//!   Rapier's narrow phase reports for the tip ball against the wall block, not Rapier's rigid
//!   contact (the tip collider is in no solver group): the wall then has a physical stiffness and
//!   the sensor force is smooth. The narrow phase runs at the start of a physics step, so before the
//!   next one its depth is advanced along the contact normal by the tip's motion since; for a flat
//!   wall and a ball that is exact.

use super::{ArmState, PlantParams};
use crate::model::ParamError;
use rapier2d_f64::prelude::*;
use serde::{Deserialize, Serialize};

/// Radius of the end-effector ball (m). The wall block is set back by this much, so the ball
/// touches it exactly when the tip point P reaches the wall plane of [`Wall`].
pub const TIP_RADIUS: f64 = 0.01;
/// Half thickness and half length of the wall block (m): a slab much larger than the workspace.
const WALL_HALF_THICKNESS: f64 = 1.0;
const WALL_HALF_LENGTH: f64 = 10.0;

/// Handles into the Rapier world; they stay valid across a snapshot restore (same arenas).
#[derive(Debug, Clone, Copy)]
struct Handles {
    links: [RigidBodyHandle; 2],
    rotors: [RigidBodyHandle; 2],
    tip: ColliderHandle,
    wall: Option<ColliderHandle>,
    multibody: MultibodyIndex,
    /// Where q1, q2, θ_M1, θ_M2 live: a multibody link (its id, and its index in the generalized
    /// vectors), or `None` for a grounded rotor, a free body turning about its locked centre.
    dofs: [Option<(usize, usize)>; 4],
}

/// The plant's own state beside the Rapier world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Own {
    time: f64,
    /// The stored velocities are those of the communication point (after `new` or `set_state`),
    /// not half a physics step behind: the next kick covers half a step.
    synchronous: bool,
    prev_u: [f64; 2],
    prev_f_ext: [f64; 2],
    /// Velocity change of the last physics step per unit kick, in the order of `Handles::dofs`.
    dv: [f64; 4],
    /// Tip position when the narrow phase last ran (the start of the last physics step).
    tip_at_detection: [f64; 2],
    /// Angles of the grounded rotors, unwrapped (a body's rotation only knows them modulo 2π).
    rotor_angle: [f64; 2],
}

/// What a serialized snapshot holds.
#[derive(Serialize, Deserialize)]
struct Snapshot<W> {
    /// The parameters the snapshot was taken with (`Debug` text: exact for f64).
    params: String,
    own: Own,
    world: W,
}

/// The 2-link flexible-joint arm in Rapier, driven like [`super::ReferencePlant`].
pub struct RapierPlant {
    params: PlantParams,
    world: PhysicsWorld,
    h: Handles,
    own: Own,
}

impl std::fmt::Debug for RapierPlant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RapierPlant")
            .field("params", &self.params)
            .field("time", &self.own.time)
            .field("state", &self.state())
            .finish()
    }
}

/// A rigid body's mass properties from point masses and rods along its x axis.
/// `parts`: (mass, position along x, inertia about its own centre).
fn mass_along_x(parts: &[(f64, f64, f64)]) -> MassProperties {
    let m: f64 = parts.iter().map(|p| p.0).sum();
    let com = if m > 0.0 {
        parts.iter().map(|p| p.0 * p.1).sum::<f64>() / m
    } else {
        0.0
    };
    let inertia: f64 = parts
        .iter()
        .map(|&(mi, xi, ii)| ii + mi * (xi - com).powi(2))
        .sum();
    MassProperties::new(Vector::new(com, 0.0), m, inertia)
}

impl RapierPlant {
    pub fn new(params: PlantParams) -> Result<Self, ParamError> {
        params.validate()?;
        let arm = &params.arm;
        let mut world = PhysicsWorld::new();
        let ip = &mut world.integration_parameters;
        ip.num_solver_iterations = 1;
        // The penalty contact needs the depth of the current pose, never recycled points.
        ip.contact_recycling = false;
        // Nothing here is fast enough to tunnel; CCD would only shorten steps.
        ip.max_ccd_substeps = 0;

        let body = |b: RigidBodyBuilder| b.can_sleep(false).build();
        let ground = world.bodies.insert(body(RigidBodyBuilder::fixed()));
        let complete = params.rotor2_on_link1;
        // Link 1: a rod (m1 at lc1, I1) with the joint-2 drive lumped at the elbow (the
        // M(q) of docs/control-law.md (5)). With rotor 2 on link 1 that mass rides on
        // rotor 2 instead, at the same point.
        let elbow = if complete { 0.0 } else { arm.m_elbow };
        let link1 = world.bodies.insert(body(
            RigidBodyBuilder::dynamic().additional_mass_properties(mass_along_x(&[
                (arm.m[0], arm.lc[0], arm.inertia[0]),
                (elbow, arm.l[0], 0.0),
            ])),
        ));
        let link2 = world.bodies.insert(body(
            RigidBodyBuilder::dynamic().additional_mass_properties(mass_along_x(&[
                (arm.m[1], arm.lc[1], arm.inertia[1]),
                (arm.m_tip, arm.l[1], 0.0),
            ])),
        ));
        // Rotors spin about their centre: their mass only matters when they are carried (rotor
        // 2 on link 1, where it is the elbow mass). A grounded rotor (the reduced model's,
        // docs/control-law.md (2), I_M θ̈_M: it sees only its own spin) is a free body with
        // its translation locked rather than a multibody link: the same motion, and a
        // multibody half the size to solve.
        let rotor =
            |mass: f64, inertia: f64, grounded: bool| {
                let b = RigidBodyBuilder::dynamic()
                    .additional_mass_properties(MassProperties::new(Vector::ZERO, mass, inertia));
                body(if grounded { b.lock_translations() } else { b })
            };
        let rotor1 = world.bodies.insert(rotor(0.0, arm.i_m[0], true));
        let rotor2 = world.bodies.insert(if complete {
            rotor(arm.m_elbow, arm.i_m[1], false)
        } else {
            rotor(0.0, arm.i_m[1], true)
        });

        let elbow_anchor = Vector::new(arm.l[0], 0.0);
        let hinge = |anchor: Vector| {
            RevoluteJointBuilder::new()
                .local_anchor1(anchor)
                .contacts_enabled(false)
        };
        let mbj = &mut world.multibody_joints;
        let joint = "a multibody joint of the arm was refused";
        mbj.insert(ground, link1, hinge(Vector::ZERO), true)
            .expect(joint);
        mbj.insert(link1, link2, hinge(elbow_anchor), true)
            .expect(joint);
        if complete {
            mbj.insert(link1, rotor2, hinge(elbow_anchor), true)
                .expect(joint);
        }

        // The end effector: a ball at the tip of link 2, seen by the narrow phase only.
        let tip = world.colliders.insert_with_parent(
            ColliderBuilder::ball(TIP_RADIUS)
                .translation(Vector::new(arm.l[1], 0.0))
                .density(0.0)
                .solver_groups(InteractionGroups::none()),
            link2,
            &mut world.bodies,
        );
        let wall = params.wall.map(|w| {
            let n = w.unit_normal();
            let n = Vector::new(n[0], n[1]);
            // The block's outer face passes through wall_p − r n (see TIP_RADIUS).
            let face = Vector::new(w.point[0], w.point[1]) - n * TIP_RADIUS;
            let centre = face - n * WALL_HALF_THICKNESS;
            let holder = world
                .bodies
                .insert(RigidBodyBuilder::fixed().translation(centre));
            world.colliders.insert_with_parent(
                ColliderBuilder::cuboid(WALL_HALF_THICKNESS, WALL_HALF_LENGTH)
                    .rotation(n.y.atan2(n.x))
                    .solver_groups(InteractionGroups::none()),
                holder,
                &mut world.bodies,
            )
        });

        let link_of = |h: RigidBodyHandle| {
            *world
                .multibody_joints
                .rigid_body_link(h)
                .expect("every arm body is a multibody link")
        };
        let ids = [link1, link2].map(link_of);
        let rotor2_id = complete.then(|| link_of(rotor2).id);
        let multibody = ids[0].multibody;
        let mb = world
            .multibody_joints
            .get_multibody_mut(multibody)
            .expect("the arm's multibody");
        // A multibody starts with a free root; its first forward kinematics finds the ground
        // fixed and drops those dofs, which renumbers the generalized coordinates.
        mb.forward_kinematics(&world.bodies, true);
        mb.damping_mut().fill(0.0);
        let dof = |id: usize| Some((id, mb.link(id).expect("arm link").assembly_id()));
        let dofs = [
            dof(ids[0].id),
            dof(ids[1].id),
            None,
            rotor2_id.and_then(dof),
        ];

        let mut plant = RapierPlant {
            h: Handles {
                links: [link1, link2],
                rotors: [rotor1, rotor2],
                tip,
                wall,
                multibody,
                dofs,
            },
            world,
            own: Own {
                time: 0.0,
                synchronous: true,
                prev_u: [0.0; 2],
                prev_f_ext: [0.0; 2],
                dv: [0.0; 4],
                tip_at_detection: [0.0; 2],
                rotor_angle: [0.0; 2],
            },
            params,
        };
        plant.set_state(&ArmState::at_rest(params.theta_0));
        Ok(plant)
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// Time since the start (s): the sum of the steps taken.
    pub fn time(&self) -> f64 {
        self.own.time
    }

    fn multibody(&self) -> &Multibody {
        self.world
            .multibody_joints
            .get_multibody(self.h.multibody)
            .expect("the arm's multibody")
    }

    /// Joint coordinates q1, q2, θ_M1, θ_M2 as Rapier holds them.
    fn coords(&self) -> [f64; 4] {
        let mb = self.multibody();
        std::array::from_fn(|i| match self.h.dofs[i] {
            // The angle of a 2D revolute joint is its third spatial coordinate (after x, y).
            Some((id, _)) => mb.link(id).expect("arm link").joint().coords()[2],
            None => self.own.rotor_angle[i - 2],
        })
    }

    /// Generalized velocities as Rapier stores them (half a physics step behind, once stepped).
    fn stored_velocities(&self) -> [f64; 4] {
        let v = self.multibody().generalized_velocity();
        std::array::from_fn(|i| match self.h.dofs[i] {
            Some((_, k)) => v[k],
            None => self.world.bodies[self.h.rotors[i - 2]].angvel(),
        })
    }

    /// Angles of the grounded rotors' bodies, in (−π, π].
    fn rotor_body_angles(&self) -> [f64; 2] {
        self.h
            .rotors
            .map(|r| self.world.bodies[r].rotation().angle())
    }

    /// Velocities at the positions' time: the stored ones plus half the last kick.
    fn velocities(&self) -> [f64; 4] {
        let w = self.stored_velocities();
        if self.own.synchronous {
            return w;
        }
        std::array::from_fn(|i| w[i] + 0.5 * self.own.dv[i])
    }

    /// The state in the names of the reduced model (θ_M2 relative to link 1 on the complete model).
    pub fn state(&self) -> ArmState {
        let x = self.coords();
        let v = self.velocities();
        ArmState {
            q: [x[0], x[1]],
            qd: [v[0], v[1]],
            theta_m: [x[2], x[3]],
            dtheta_m: [v[2], v[3]],
        }
    }

    /// Sets the state; the velocities are taken as those of the current instant.
    pub fn set_state(&mut self, s: &ArmState) {
        let target = [s.q[0], s.q[1], s.theta_m[0], s.theta_m[1]];
        let now = self.coords();
        let h = self.h;
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(h.multibody)
            .expect("the arm's multibody");
        let mut disp = vec![0.0; mb.ndofs()];
        let mut vel = vec![0.0; mb.ndofs()];
        let v = [s.qd[0], s.qd[1], s.dtheta_m[0], s.dtheta_m[1]];
        for i in 0..4 {
            if let Some((_, k)) = h.dofs[i] {
                disp[k] = target[i] - now[i];
                vel[k] = v[i];
            }
        }
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().copy_from_slice(&vel);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        for i in 2..4 {
            if h.dofs[i].is_none() {
                let rb = &mut self.world.bodies[h.rotors[i - 2]];
                rb.set_rotation(Rotation::from_angle(target[i]), true);
                rb.set_angvel(v[i], true);
                self.own.rotor_angle[i - 2] = target[i];
            }
        }
        // A zero-length step moves the colliders and runs the narrow phase at the new pose.
        self.world.integration_parameters.dt = 0.0;
        self.world.step();
        self.own.synchronous = true;
        self.own.dv = [0.0; 4];
        self.own.prev_u = [0.0; 2];
        self.own.prev_f_ext = [0.0; 2];
        self.own.tip_at_detection = self.tip_collider();
    }

    /// Adds `dv` to the generalized velocities and `dq` to the joint coordinates of the
    /// multibody, in the order of `Handles::dofs`; a grounded rotor has no velocity-dependent
    /// force, so shifting it would change nothing and it is left alone. The bodies follow the
    /// coordinates at the start of the next physics step, or at [`Self::sync_bodies`]; between
    /// physics steps they lag by the tiny `dq`.
    fn shift(&mut self, dv: [f64; 4], dq: [f64; 4]) {
        let h = self.h;
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(h.multibody)
            .expect("the arm's multibody");
        let mut v = mb.generalized_velocity_mut();
        for (dof, dv) in h.dofs.iter().zip(dv) {
            if let Some((_, k)) = dof {
                v[*k] += dv;
            }
        }
        if dq != [0.0; 4] {
            let mut disp = [0.0; 4];
            for (dof, dq) in h.dofs.iter().zip(dq) {
                if let Some((_, k)) = dof {
                    disp[*k] = dq;
                }
            }
            mb.apply_displacements(&disp);
        }
    }

    /// Moves the bodies (and so the colliders) to the joint coordinates.
    fn sync_bodies(&mut self) {
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(self.h.multibody)
            .expect("the arm's multibody");
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
    }

    /// Where the narrow phase sees the tip: the centre of the tip collider.
    fn tip_collider(&self) -> [f64; 2] {
        let p = self.world.colliders[self.h.tip].translation();
        [p.x, p.y]
    }

    /// The tip position P (the centre of the end-effector ball), from link 2's pose.
    pub fn tip(&self) -> [f64; 2] {
        let rb = &self.world.bodies[self.h.links[1]];
        let p = rb
            .position()
            .transform_point(Vector::new(self.params.arm.l[1], 0.0));
        [p.x, p.y]
    }

    /// The tip velocity Ṗ from the joint rates and the joint positions of the bodies.
    pub fn tip_velocity(&self) -> [f64; 2] {
        let v = self.velocities();
        let p = self.tip();
        let j2 = self.world.bodies[self.h.links[1]].translation();
        // ω × r in the plane: ω (−r_y, r_x); link 2 turns at q̇1 + q̇2 about joint 2, joint 2
        // at q̇1 about the origin.
        let w12 = v[0] + v[1];
        [
            -v[0] * j2.y - w12 * (p[1] - j2.y),
            v[0] * j2.x + w12 * (p[0] - j2.x),
        ]
    }

    /// Penetration depth of the tip into the wall (m, positive inside) as the narrow phase
    /// reports it, brought to the current pose; `None` without a wall or without a manifold.
    pub fn contact_depth(&self) -> Option<f64> {
        let wall = self.h.wall?;
        let pair = self.world.narrow_phase.contact_pair(self.h.tip, wall)?;
        let PairContacts::Rigid(contacts) = &pair.contacts else {
            return None;
        };
        let wall_first = pair.collider1 == wall;
        let rot = self.world.colliders[wall].rotation();
        let tip = self.tip();
        let moved = Vector::new(
            tip[0] - self.own.tip_at_detection[0],
            tip[1] - self.own.tip_at_detection[1],
        );
        contacts
            .manifolds
            .iter()
            .flat_map(|m| {
                // The wall side's normal is the wall's outward normal, toward the ball.
                let n = rot * if wall_first { m.local_n1 } else { m.local_n2 };
                m.points.iter().map(move |c| c.dist + moved.dot(n))
            })
            .reduce(f64::min)
            .map(|dist| -dist)
    }

    /// The contact force of the wall on the robot (zero out of contact or without a wall).
    pub fn contact_force(&self) -> [f64; 2] {
        match (&self.params.wall, self.contact_depth()) {
            (Some(wall), Some(depth)) => wall.force_at_depth(depth, self.tip_velocity()),
            _ => [0.0; 2],
        }
    }

    /// What the end-effector sensor measures: contact plus the push, acting on the robot.
    pub fn sensor_force(&self, f_ext: [f64; 2]) -> [f64; 2] {
        let fc = self.contact_force();
        [fc[0] + f_ext[0], fc[1] + f_ext[1]]
    }

    /// The rate of [`Self::sensor_force`]: the contact's, with the reduced model's tip
    /// acceleration ([`super::contact_force_rate`]); the push is held over the step, so it has
    /// none within the plant.
    pub fn sensor_force_rate(&self, f_ext: [f64; 2]) -> [f64; 2] {
        match (&self.params.wall, self.contact_depth()) {
            (Some(wall), Some(depth)) => {
                let fc = wall.force_at_depth(depth, self.tip_velocity());
                let f = [fc[0] + f_ext[0], fc[1] + f_ext[1]];
                super::contact_force_rate(&self.params.arm, wall, depth, &self.state(), f)
            }
            _ => [0.0; 2],
        }
    }

    /// The truth the sensors see: the state, the sensor force and its rate.
    pub fn truth(&self, f_ext: [f64; 2]) -> super::sensor::Truth {
        super::sensor::Truth {
            state: self.state(),
            f: self.sensor_force(f_ext),
            df: self.sensor_force_rate(f_ext),
        }
    }

    /// Applies the torques and forces of one physics step: `state_weight` scales those that
    /// depend on the state (springs, friction, contact), `u` and `f_ext` are already weighted.
    fn apply_forces(&mut self, state_weight: f64, u: [f64; 2], f_ext: [f64; 2]) {
        let arm = self.params.arm;
        let x = self.coords();
        let v = self.velocities();
        let fc = self.contact_force();
        let tip = self.tip();
        // Generalized forces on q1, q2, θ_M1, θ_M2 (docs/control-law.md (1)–(2)).
        let tau = [arm.k[0] * (x[2] - x[0]), arm.k[1] * (x[3] - x[1])];
        let motor = |i: usize| u[i] + state_weight * (-tau[i] - self.params.b_m[i] * v[2 + i]);
        let q = [
            state_weight * tau[0],
            state_weight * tau[1],
            motor(0),
            motor(1),
        ];
        // A generalized force on a revolute joint is a torque on its child and the opposite on
        // its parent (nothing on the ground).
        let [link1, link2] = self.h.links;
        let [rotor1, rotor2] = self.h.rotors;
        let mut torque = [
            (link1, q[0] - q[1]),
            (link2, q[1]),
            (rotor1, q[2]),
            (rotor2, q[3]),
        ];
        if self.params.rotor2_on_link1 {
            torque[0].1 -= q[3];
        }
        for (h, t) in torque {
            let rb = &mut self.world.bodies[h];
            rb.reset_forces(false);
            rb.reset_torques(false);
            rb.add_torque(t, true);
        }
        let f = Vector::new(
            state_weight * fc[0] + f_ext[0],
            state_weight * fc[1] + f_ext[1],
        );
        self.world.bodies[link2].add_force_at_point(f, Vector::new(tip[0], tip[1]), true);
        self.world.gravity = Vector::new(0.0, -state_weight * arm.g);
    }

    /// Advances by h with u and f_ext held, in `substeps` physics steps.
    pub fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) {
        let n = self.params.substeps;
        let dt = h / n as f64;
        self.world.integration_parameters.dt = dt;
        let mean = |a: [f64; 2], b: [f64; 2]| [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
        for k in 0..n {
            let (weight, u_k, f_k) = if k > 0 {
                (1.0, u, f_ext)
            } else if self.own.synchronous {
                // A half kick: from the communication point to the middle of the physics step.
                (0.5, mean([0.0; 2], u), mean([0.0; 2], f_ext))
            } else {
                // The last half of the previous inputs' interval, then the first half of these.
                (
                    1.0,
                    mean(self.own.prev_u, u),
                    mean(self.own.prev_f_ext, f_ext),
                )
            };
            self.apply_forces(weight, u_k, f_k);
            // Rapier's multibody step treats the velocity-dependent forces (Coriolis, centrifugal)
            // semi-implicitly: it evaluates them at the end-of-step velocity, a first-order error
            // that dominates everything else here. Stepping from the stored velocity minus half
            // the last kick moves that evaluation to the middle, the communication-point velocity
            // of the leapfrog; the half kick is given back to the velocities and to the positions
            // afterwards, so the springs' kick-drift sequence is untouched.
            let half: [f64; 4] = if self.own.synchronous {
                [0.0; 4]
            } else {
                self.own.dv.map(|d| 0.5 * d)
            };
            let before = self.stored_velocities();
            self.shift(half.map(|d| -d), [0.0; 4]);
            self.own.tip_at_detection = self.tip_collider();
            let turned = self.rotor_body_angles();
            self.world.step();
            let turns = self.rotor_body_angles();
            for i in 0..2 {
                // One physics step turns a rotor by far less than π.
                let d = turns[i] - turned[i];
                let wrapped = d - std::f64::consts::TAU * (d / std::f64::consts::TAU).round();
                self.own.rotor_angle[i] += wrapped;
            }
            self.shift(half, half.map(|d| d * dt));
            let after = self.stored_velocities();
            self.own.dv = std::array::from_fn(|i| (after[i] - before[i]) / weight);
            self.own.synchronous = false;
        }
        self.sync_bodies();
        self.own.prev_u = u;
        self.own.prev_f_ext = f_ext;
        self.own.time += h;
    }

    /// Total mechanical energy (no contact energy): the energy of the model of docs/control-law.md
    /// (1)–(2), plus on the complete model the coupling of rotor 2's spin to link 1's.
    pub fn energy(&self) -> f64 {
        let s = self.state();
        let arm = &self.params.arm;
        let mut e = arm.energy(s.q, s.qd, s.theta_m, s.dtheta_m);
        if self.params.rotor2_on_link1 {
            let w = s.dtheta_m[1];
            e += 0.5 * arm.i_m[1] * ((s.qd[0] + w).powi(2) - w * w);
        }
        e
    }

    /// An exact binary image of the plant: the whole Rapier world and the plant's own state.
    pub fn save_state(&self) -> Vec<u8> {
        let mut out = Vec::new();
        ciborium::into_writer(
            &Snapshot {
                params: format!("{:?}", self.params),
                own: self.own,
                world: &self.world,
            },
            &mut out,
        )
        .expect("serializing into memory cannot fail");
        out
    }

    /// Restores what [`Self::save_state`] wrote, for a plant of the same parameters.
    pub fn restore_state(&mut self, bytes: &[u8]) -> Result<(), String> {
        let s: Snapshot<PhysicsWorld> =
            ciborium::from_reader(bytes).map_err(|e| format!("not a plant state: {e}"))?;
        if s.params != format!("{:?}", self.params) {
            return Err("the state was saved with other parameters".into());
        }
        let mut world = s.world;
        // The pipelines are workspaces, not state: fresh ones (from deserialization) are exact.
        world.integration_parameters = self.world.integration_parameters;
        self.world = world;
        self.own = s.own;
        Ok(())
    }
}
