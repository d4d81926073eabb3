//! The flexible-joint arm in Rapier (rapier2d-f64): the links on revolute joints of a
//! reduced-coordinate multibody, one rotor body per motor (grounded, turning about its locked
//! centre; rotor 2 a multibody link on link 1 in the complete model), each motor-link coupling a
//! torsional spring that this module applies itself, and the end effector a ball collider that
//! touches a wall made of colliders.
//!
//! Why it is built this way (issues 4 and 17, measured on Rapier 0.36):
//!
//! - Rapier's joint motors and multibody springs are implicit and add numerical damping
//!   (ζ ≈ ω·h/2): they are not the springs of the model (paper eq. 1–2, docs/control-law.md
//!   "Plant model"). The spring torques `τ = K (θ_M − q)` are therefore applied to both sides as
//!   body torques, and the multibody's default joint damping (0.1 per angular dof) is removed.
//! - Rapier's time step does not integrate. A physics step of length dt returns accelerations
//!   biased by O(dt): `Multibody::update_mass_matrix` adds dt times the linearised
//!   Coriolis/centrifugal matrix to the mass matrix it solves with. Every scheme built on that
//!   step (substeps, splittings, torque placement, Richardson) stays first order in the link
//!   angles. Rapier is kept as the engine of the bodies, the multibody joint, its kinematics,
//!   the colliders and the narrow phase, but as the evaluator of the dynamics only, and without
//!   its pipeline: each stage of a classical RK4 step (src/plant/rk4.rs) puts its state into the
//!   multibody, runs Rapier's forward kinematics, and takes from Rapier's body Jacobians, link
//!   poses and body mass properties the multibody's mass matrix M = Σ Jᵢᵀ Mᵢ Jᵢ and the
//!   generalized forces Σ Jᵢᵀ (Fᵢ − mᵢ J̇ᵢq̇) (gravity, the tip force, the velocity-product
//!   terms), with the springs and motors as joint forces, and solves M q̈ = f ([`Dynamics`]).
//!   That is the computation of Rapier's own `update_mass_matrix` and `update_acceleration` at
//!   dt = 0, which rapier2d 0.36 keeps crate-private; a whole physics step (broad and narrow
//!   phase, islands, solver) per stage cost four times as much (issue 28). The accelerations
//!   match eq. 1–2 to round-off (tests/plant.rs). The stage state is then put back, and the
//!   velocities are those of the communication point, with no leapfrog bookkeeping.
//! - The contact is a penalty spring-damper ([`super::Wall::force_at_depth`]) on the penetration
//!   depth that Rapier's narrow phase reports for the tip ball against the wall block, not
//!   Rapier's rigid contact (the tip collider is in no solver group): the wall then has a
//!   physical stiffness and the sensor force is smooth. The narrow phase detects at the poses
//!   where the last physics step left the colliders, not where the bodies have since been put;
//!   its depth is therefore brought to the current pose along the contact normal by the tip's
//!   motion since (exact for a flat wall and a ball). The narrow phase runs alone
//!   (`PhysicsWorld::detect_collisions`) once per RK4 step, at its start: the manifold is the
//!   only thing of the contact that a stage does not recompute. The force jumps at touch-down, so the
//!   contact mode is held over each step and the step is split where it switches
//!   (src/plant/rk4.rs).

use super::rk4::{self, Flow, Held, State};
use super::{ArmState, PlantParams, StepError};
use crate::model::ParamError;
use rapier2d_f64::prelude::*;
use serde::{Deserialize, Serialize};

/// The most RK4 steps one communication step may take (about 20 min of computing): a step
/// asking for more is refused, not run for hours.
pub const MAX_INTERNAL_STEPS: f64 = 1e8;

/// Radius of the end-effector ball (m). The wall block is set back by this much, so the ball
/// touches it exactly when the tip point P reaches the wall plane of [`Wall`].
pub const TIP_RADIUS: f64 = 0.01;
/// Half thickness and half length of the wall block (m): a slab much larger than the workspace.
const WALL_HALF_THICKNESS: f64 = 1.0;
const WALL_HALF_LENGTH: f64 = 10.0;

/// Handles into the Rapier world; they stay valid across a snapshot restore (same arenas).
#[derive(Debug, Clone, Copy)]
struct Handles {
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
    /// Tip collider's position when the narrow phase last ran (the start of the last physics
    /// step).
    tip_at_detection: [f64; 2],
    /// Angles of the grounded rotors, unwrapped (a body's rotation only knows them modulo 2π).
    rotor_angle: [f64; 2],
    /// The wall's contact mode, held over each RK4 step (src/plant/rk4.rs).
    contact: bool,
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
    dynamics: Dynamics,
}

/// Up to this many multibody links: the ground, the two links and, on the complete model, rotor 2.
const MAX_LINKS: usize = 4;

/// What a stage reads of Rapier's bodies that no stage changes: each multibody link's effective
/// mass and angular inertia, its centre of mass and the joint's anchor in its own frame, and the
/// inverse inertias of the grounded rotors. Read once, from Rapier, when the plant is made (the
/// parameters fix them); the stages then read only the multibody's kinematics.
#[derive(Debug, Clone, Copy)]
struct Dynamics {
    links: usize,
    mass: [Vector; MAX_LINKS],
    inertia: [f64; MAX_LINKS],
    local_com: [Vector; MAX_LINKS],
    local_anchor: [Vector; MAX_LINKS],
    parent: [Option<usize>; MAX_LINKS],
    /// Rapier's inverse inertia of a grounded rotor (0 for a carried one).
    rotor_inv_inertia: [f64; 2],
}

impl Dynamics {
    fn of(world: &PhysicsWorld, h: &Handles) -> Dynamics {
        let mb = world
            .multibody_joints
            .get_multibody(h.multibody)
            .expect("the arm's multibody");
        assert!(mb.num_links() <= MAX_LINKS, "the arm has at most 4 links");
        let mut d = Dynamics {
            links: mb.num_links(),
            mass: [Vector::ZERO; MAX_LINKS],
            inertia: [0.0; MAX_LINKS],
            local_com: [Vector::ZERO; MAX_LINKS],
            local_anchor: [Vector::ZERO; MAX_LINKS],
            parent: [None; MAX_LINKS],
            rotor_inv_inertia: [0.0; 2],
        };
        for (i, link) in mb.links().enumerate() {
            let mp = world.bodies[link.rigid_body_handle()].mass_properties();
            d.mass[i] = mp.effective_mass();
            d.inertia[i] = mp.effective_angular_inertia();
            d.local_com[i] = mp.local_mprops.local_com;
            d.local_anchor[i] = link.joint().data.local_frame2.translation;
            d.parent[i] = link.parent_id();
        }
        for i in 0..2 {
            if h.dofs[2 + i].is_none() {
                d.rotor_inv_inertia[i] = world.bodies[h.rotors[i]]
                    .mass_properties()
                    .local_mprops
                    .inv_principal_inertia;
            }
        }
        d
    }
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
        // The penalty contact needs the depth of the current pose, never recycled points. No
        // physics step integrates anything (only the one of zero length below, which takes in
        // the bodies as built), so the solver's and CCD's settings do not matter.
        world.integration_parameters.contact_recycling = false;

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

        world.gravity = Vector::new(0.0, -arm.g);
        let h = Handles {
            rotors: [rotor1, rotor2],
            tip,
            wall,
            multibody,
            dofs,
        };
        // A zero-length step takes in the bodies as built (their mass properties with them)
        // before the dynamics reads them.
        world.integration_parameters.dt = 0.0;
        world.step();
        let dynamics = Dynamics::of(&world, &h);
        let mut plant = RapierPlant {
            h,
            dynamics,
            world,
            own: Own {
                time: 0.0,
                tip_at_detection: [0.0; 2],
                rotor_angle: [0.0; 2],
                contact: false,
            },
            params,
        };
        // A grounded rotor's acceleration is its torque times its inverse inertia, which its body
        // holds ([`Dynamics`]): no collision or step needs it, so its body is disabled and only
        // holds the rotor's state.
        for i in 2..4 {
            if plant.h.dofs[i].is_none() {
                plant.world.bodies[plant.h.rotors[i - 2]].set_enabled(false);
            }
        }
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

    /// Generalized velocities q̇1, q̇2, θ̇_M1, θ̇_M2 as Rapier holds them.
    fn velocities(&self) -> [f64; 4] {
        let v = self.multibody().generalized_velocity();
        std::array::from_fn(|i| match self.h.dofs[i] {
            Some((_, k)) => v[k],
            None => self.world.bodies[self.h.rotors[i - 2]].angvel(),
        })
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

    /// Sets the state, the velocities those of the current instant, and the contact mode that
    /// this state has.
    pub fn set_state(&mut self, s: &ArmState) {
        self.put_state(&s.to_array());
        self.detect_here();
        self.own.contact = rk4::contact_at(&mut Held::at_rest(&mut *self), &s.to_array());
    }

    /// Puts a state (in the order of [`ArmState::to_array`]) into the multibody and the rotor
    /// bodies, and moves the bodies to it; the colliders stay where the last physics step left
    /// them.
    fn put_state(&mut self, x: &State) {
        self.put(x, false)
    }

    /// [`Self::put_state`], or for an RK4 stage (`stage`) only what the stage's dynamics and the
    /// plant's forces read: the multibody's coordinates, velocities and forward kinematics (link
    /// poses and body Jacobians). The bodies and the grounded rotors keep the state of the
    /// step's start until it ends.
    fn put(&mut self, x: &State, stage: bool) {
        let target = [x[0], x[1], x[4], x[5]];
        let v = [x[2], x[3], x[6], x[7]];
        let now = self.coords();
        let h = self.h;
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(h.multibody)
            .expect("the arm's multibody");
        // At most the 4 arm dofs (the ground is fixed).
        let mut disp = [0.0; 4];
        let mut vel = [0.0; 4];
        for i in 0..4 {
            if let Some((_, k)) = h.dofs[i] {
                disp[k] = target[i] - now[i];
                vel[k] = v[i];
            }
        }
        let n = mb.ndofs();
        mb.apply_displacements(&disp[..n]);
        mb.generalized_velocity_mut().copy_from_slice(&vel[..n]);
        mb.forward_kinematics(&self.world.bodies, false);
        if stage {
            return;
        }
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        for i in 2..4 {
            if h.dofs[i].is_none() {
                let rb = &mut self.world.bodies[h.rotors[i - 2]];
                rb.set_rotation(Rotation::from_angle(target[i]), true);
                rb.set_angvel(v[i], true);
                self.own.rotor_angle[i - 2] = target[i];
            }
        }
    }

    /// Makes the narrow phase detect at the multibody's pose: the tip collider is put where link
    /// 2's forward kinematics has it (a user change, which the narrow phase follows) and the
    /// collision pipeline runs alone, without a physics step.
    fn detect_here(&mut self) {
        let co = &self.world.colliders[self.h.tip];
        let on_link = self.link2_pose()
            * *co
                .position_wrt_parent()
                .expect("the tip collider rides on link 2");
        self.world.colliders[self.h.tip].set_position(on_link);
        self.world.detect_collisions(&(), &());
        self.own.tip_at_detection = self.tip_collider();
    }

    /// Where the narrow phase sees the tip: the centre of the tip collider.
    fn tip_collider(&self) -> [f64; 2] {
        let p = self.world.colliders[self.h.tip].translation();
        [p.x, p.y]
    }

    /// The tip position P (the centre of the end-effector ball), from link 2's pose.
    pub fn tip(&self) -> [f64; 2] {
        let p = self
            .link2_pose()
            .transform_point(Vector::new(self.params.arm.l[1], 0.0));
        [p.x, p.y]
    }

    /// Link 2's pose as the multibody's forward kinematics left it.
    fn link2_pose(&self) -> Pose {
        let id = self.h.dofs[1].expect("link 2 is a multibody link").0;
        *self
            .multibody()
            .link(id)
            .expect("arm link")
            .local_to_world()
    }

    /// The tip velocity Ṗ from the joint rates and the joint positions of the bodies.
    pub fn tip_velocity(&self) -> [f64; 2] {
        let v = self.velocities();
        let p = self.tip();
        let j2 = self.link2_pose().translation;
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

    /// ẋ at `x` with u and f_ext held and the contact mode `contact` held: paper eq. 1–2
    /// (docs/control-law.md, "Plant model") as Rapier's multibody gives them. The state goes into
    /// the multibody and its forward kinematics runs; then, over the links from the root, each
    /// link's centre-of-mass acceleration at q̈ = 0 (J̇ᵢq̇: the recursion of Rapier's own
    /// `update_acceleration`, ω × (ω × r) = −ω² r in the plane) and
    ///
    /// - the mass matrix M = Σ Jᵢᵀ diag(mᵢ, mᵢ, Iᵢ) Jᵢ, from Rapier's body Jacobians;
    /// - the generalized force f = Σ Jᵢᵀ (Fᵢ − mᵢ J̇ᵢq̇, τᵢ), Fᵢ gravity and, on link 2, the tip
    ///   force `fc + f_ext` (J(q)ᵀ F with its moment about the centre of mass);
    /// - plus the joint forces: the springs K (θ_M − q) on the links' joints and, on the complete
    ///   model, rotor 2's motor torque on its joint;
    ///
    /// and q̈ = M⁻¹ f (Cholesky: M is symmetric positive definite). A grounded rotor turns about
    /// its centre: I_M θ̈_M = u − K (θ_M − q) − b_m θ̇_M (paper eq. 2), in Rapier's inverse inertia.
    /// The bodies themselves are not touched: the caller puts the step's end over.
    fn rate(&mut self, x: &State, u: [f64; 2], f_ext: [f64; 2], contact: bool) -> State {
        use nalgebra::{Matrix3, Vector3};
        self.put(x, true);
        let fc = match (&self.params.wall, contact) {
            // The narrow phase's depth of the step's detection, brought to x.
            (Some(wall), true) => self
                .contact_depth()
                .map_or([0.0; 2], |d| wall.force_in_contact(d, self.tip_velocity())),
            _ => [0.0; 2],
        };
        let arm = self.params.arm;
        let tau = [arm.k[0] * (x[4] - x[0]), arm.k[1] * (x[5] - x[1])];
        let motor = |i: usize| u[i] - tau[i] - self.params.b_m[i] * x[6 + i];
        let d = &self.dynamics;
        let mb = self.multibody();
        let n = mb.ndofs();
        let qd = mb.generalized_velocity();
        let mut mass = Matrix3::<f64>::zeros();
        let mut f = Vector3::<f64>::zeros();
        // The joint forces (a generalized force on a revolute joint: a torque on its child and the
        // opposite on its parent).
        let joint = [tau[0], tau[1], 0.0, motor(1)];
        for (i, dof) in self.h.dofs.iter().enumerate() {
            if let Some((_, k)) = *dof {
                f[k] += joint[i];
            }
        }
        let gravity = self.world.gravity;
        let tip_force = Vector::new(fc[0] + f_ext[0], fc[1] + f_ext[1]);
        let link2 = self.h.dofs[1].expect("link 2 is a multibody link").0;
        let mut omega = [0.0; MAX_LINKS];
        let mut com = [Vector::ZERO; MAX_LINKS];
        let mut bias = [Vector::ZERO; MAX_LINKS];
        for (i, link) in mb.links().enumerate().take(d.links) {
            let j = mb.body_jacobian(i);
            let pose = link.local_to_world();
            com[i] = pose.transform_point(d.local_com[i]);
            omega[i] = (0..n).map(|c| j[(2, c)] * qd[c]).sum();
            if let Some(p) = d.parent[i] {
                let anchor = pose.transform_point(d.local_anchor[i]);
                bias[i] = bias[p]
                    - (anchor - com[p]) * (omega[p] * omega[p])
                    - (com[i] - anchor) * (omega[i] * omega[i]);
            }
            let m = d.mass[i];
            let mut force =
                Vector::new(m.x * (gravity.x - bias[i].x), m.y * (gravity.y - bias[i].y));
            let mut torque = 0.0;
            if i == link2 {
                let tip = pose.transform_point(Vector::new(arm.l[1], 0.0));
                force += tip_force;
                torque += (tip - com[i]).perp_dot(tip_force);
            }
            for a in 0..n {
                f[a] += j[(0, a)] * force.x + j[(1, a)] * force.y + j[(2, a)] * torque;
                for b in 0..n {
                    mass[(a, b)] += m.x * j[(0, a)] * j[(0, b)]
                        + m.y * j[(1, a)] * j[(1, b)]
                        + d.inertia[i] * j[(2, a)] * j[(2, b)];
                }
            }
        }
        // The unused dofs of the 3 × 3 system (the reduced model has 2) decouple.
        for a in n..3 {
            mass[(a, a)] = 1.0;
        }
        let qdd = mass
            .cholesky()
            .map_or(Vector3::repeat(f64::NAN), |c| c.solve(&f));
        let acc: [f64; 4] = std::array::from_fn(|i| match self.h.dofs[i] {
            Some((_, k)) => qdd[k],
            None => motor(i - 2) * d.rotor_inv_inertia[i - 2],
        });
        [x[2], x[3], acc[0], acc[1], x[6], x[7], acc[2], acc[3]]
    }

    /// ẋ at the current state, u and f_ext held, as the RK4 stages of [`Self::step`] see it:
    /// Rapier's accelerations (the check that they are paper eq. 1–2, tests/plant.rs). The
    /// state is left as it was.
    pub fn rate_at_state(&mut self, u: [f64; 2], f_ext: [f64; 2]) -> ArmState {
        let x = self.state().to_array();
        let dx = self.rate(&x, u, f_ext, self.own.contact);
        self.put_state(&x);
        ArmState::from_array(dx)
    }

    /// Advances by h with u and f_ext held (see [`Self::try_step`]). A step that cannot be taken
    /// leaves the plant where it was, and is logged: callers whose inputs may be out of range
    /// call [`Self::try_step`].
    pub fn step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) {
        if let Err(e) = self.try_step(u, f_ext, h) {
            log::error!("Rapier plant at t = {} s: {e}", self.own.time);
        }
    }

    /// Advances by h with u and f_ext held, in ⌈h / (1 ms / substeps)⌉ equal RK4 steps (at least
    /// one; none longer than 1 ms / substeps), each split where the wall's contact switches
    /// (src/plant/rk4.rs). On an error the plant is left where the step started.
    pub fn try_step(&mut self, u: [f64; 2], f_ext: [f64; 2], h: f64) -> Result<(), StepError> {
        if !(h.is_finite() && h > 0.0) {
            return Err(StepError::Length(h));
        }
        if !u.iter().chain(&f_ext).all(|v| v.is_finite()) {
            return Err(StepError::Inputs { u, f_ext });
        }
        let substeps = self.params.substeps;
        let n = rk4::internal_steps(h, substeps);
        if n > MAX_INTERNAL_STEPS {
            return Err(StepError::TooLong {
                h,
                substeps,
                steps: n,
                max: MAX_INTERNAL_STEPS,
            });
        }
        let dt = h / n;
        let start = self.state().to_array();
        let mut x = start;
        let mut contact = self.own.contact;
        let mut flow = Held {
            plant: &mut *self,
            u,
            f_ext,
        };
        let mut k = 0.0;
        let mut done = true;
        while k < n {
            if k > 0.0 {
                // The narrow phase at the start of each RK4 step (the first's ran at the end of
                // the last step, or when the state was set).
                flow.plant.put(&x, true);
                flow.plant.detect_here();
            }
            if rk4::step(&mut flow, &mut x, &mut contact, dt).is_none() {
                done = false;
                break;
            }
            k += 1.0;
        }
        if !done {
            // The stages stopped at the first non-finite value, before it reached Rapier.
            let contact = self.own.contact;
            self.put_state(&start);
            self.detect_here();
            self.own.contact = contact;
            return Err(StepError::NonFinite {
                t: self.own.time,
                h,
                u,
                f_ext,
            });
        }
        self.put_state(&x);
        self.detect_here();
        self.own.contact = contact;
        self.own.time += h;
        Ok(())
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
        self.same_structure(&world)?;
        // The pipelines are workspaces, not state: fresh ones (from deserialization) are exact.
        world.integration_parameters = self.world.integration_parameters;
        self.world = world;
        self.own = s.own;
        Ok(())
    }

    /// Whether a restored world has this plant's structure: its bodies, colliders and multibody
    /// where the handles say, the multibody's links and dofs as built. A state edited by its
    /// holder could otherwise restore with, say, fewer dofs than its links (found by the fuzz
    /// target fmu_state), and the next read would index past them.
    fn same_structure(&self, world: &PhysicsWorld) -> Result<(), String> {
        let bad = |what: &str| {
            Err(format!(
                "not a plant state: {what} differs from the plant's"
            ))
        };
        let h = &self.h;
        if world.bodies.len() != self.world.bodies.len()
            || world.colliders.len() != self.world.colliders.len()
            || h.rotors.iter().any(|&r| world.bodies.get(r).is_none())
            || world.colliders.get(h.tip).is_none()
            || h.wall.is_some_and(|w| world.colliders.get(w).is_none())
        {
            return bad("the set of bodies and colliders");
        }
        let (Some(mb), now) = (
            world.multibody_joints.get_multibody(h.multibody),
            self.multibody(),
        ) else {
            return bad("the multibody");
        };
        if mb.ndofs() != now.ndofs() || mb.num_links() != now.num_links() {
            return bad("the multibody's dofs");
        }
        let links_agree = mb.links().zip(now.links()).all(|(a, b)| {
            a.assembly_id() == b.assembly_id()
                && a.rigid_body_handle() == b.rigid_body_handle()
                && a.joint().ndofs() == b.joint().ndofs()
                && a.parent_id() == b.parent_id()
                && world.bodies.get(a.rigid_body_handle()).is_some()
        });
        if !links_agree || mb.damping().len() != now.damping().len() {
            return bad("the multibody's links");
        }
        Ok(())
    }
}

impl Flow for Held<&mut RapierPlant> {
    fn rate(&mut self, x: &State, contact: bool) -> Option<State> {
        Some(self.plant.rate(x, self.u, self.f_ext, contact))
    }

    fn contact_function(&mut self, x: &State) -> Option<f64> {
        let wall = self.plant.params.wall?;
        self.plant.put(x, true);
        // No manifold: the tip is farther from the wall than the prediction distance (2 cm).
        Some(self.plant.contact_depth().map_or(f64::NEG_INFINITY, |d| {
            wall.contact_function(d, self.plant.tip_velocity())
        }))
    }
}
