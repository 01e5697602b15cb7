//! One rapier world holding one quadruped on static terrain: the unit an environment steps.
//!
//! The robot is a multibody (reduced-coordinate) articulation: a free-floating base and 12
//! revolute joints, so joints never drift apart and one solver iteration suffices. Physics runs
//! at [`PHYSICS_DT_S`] (200 Hz); a policy step holds the joint targets for
//! [`SUBSTEPS_PER_POLICY_STEP`] substeps with the PD loop evaluated every substep.

use super::actuator::{pd_torques, ActuatorModel, PdGains};
use super::articulation::{
    insert_robot, insert_terrain, mass_properties, robot_groups, Articulation, JointSlot,
};
use super::contacts::{ContactSlot, ContactSums};
use super::description::{JointDescription, RobotDescription};
use super::state::RobotState;
use super::terrain::TerrainCollider;
use super::SimError;
use common::config::SimConfig;
use common::layout::{NUM_JOINTS, NUM_LEGS, PHYSICS_DT_S, POLICY_DT_S, SUBSTEPS_PER_POLICY_STEP};
use rapier3d::prelude::*;

/// Standard gravity (m/s²), along −z.
pub const GRAVITY_M_S2: f32 = 9.81;

/// Natural frequency of robot–terrain contacts (rapier's default is 60 Hz, damping ratio 10).
/// 100 Hz halves the penetration of a 0.3 m drop (2.8 mm instead of 5.3 mm at the feet) and
/// leaves 1.5 mm under the standing load; it stays well below the 200 Hz step rate.
pub const TERRAIN_CONTACT_FREQUENCY_HZ: f32 = 100.0;

/// A Go2 (or any [`RobotDescription`] quadruped) on static terrain, stepped at 200 Hz.
///
/// Contact quantities in [`RobotState`] cover the whole policy step: forces are the contact
/// impulses summed over its 4 substeps divided by the policy dt (the mean force, world frame,
/// on the robot part), and a part's contact flag is set when its force exceeded
/// [`super::CONTACT_FORCE_THRESHOLD_N`] in any substep. The robot's links never collide with each
/// other (collision groups: robot colliders only meet terrain), as in legged_gym.
pub struct Go2World {
    physics: PhysicsWorld,
    multibody: MultibodyIndex,
    base: RigidBodyHandle,
    /// Every robot body: base first, then the 12 joint children in Unitree order.
    robot_bodies: [RigidBodyHandle; NUM_JOINTS + 1],
    joints: [JointSlot; NUM_JOINTS],
    /// Foot sphere centre in the calf frame, per leg.
    foot_offsets: [Vector; NUM_LEGS],
    actuator: ActuatorModel,
    gains: PdGains,
    torque_limits_n_m: [f32; NUM_JOINTS],
    targets_rad: [f32; NUM_JOINTS],
    /// Whether each joint's limit constraint is currently handed to the solver.
    limit_active: [bool; NUM_JOINTS],
    external_force_world: Vector,
    external_point_base: Vector,
    /// Contact impulses and touch flags over the current policy step.
    contacts: ContactSums,
    state: RobotState,
    time_s: f64,
}

impl Go2World {
    /// Builds the world: the robot at its home pose on `terrain` (use [`Go2World::reset`] to
    /// place it).
    ///
    /// # Errors
    /// [`SimError::InvalidDescription`] for a description that does not validate,
    /// [`SimError::InvalidTerrain`] for a terrain collider that cannot be built.
    pub fn new(
        robot: &RobotDescription,
        config: &SimConfig,
        terrain: &[TerrainCollider],
    ) -> Result<Self, SimError> {
        robot.validate()?;
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -GRAVITY_M_S2);
        let params = &mut physics.integration_parameters;
        params.dt = PHYSICS_DT_S;
        params.num_solver_iterations = config.solver_iterations.max(1);
        params.static_contact_softness.natural_frequency = TERRAIN_CONTACT_FREQUENCY_HZ;
        // Recycling would keep a pair's contact points for up to 5 cm of relative motion: cheap
        // for resting piles, but feet roll and slide, and stale points would corrupt the
        // contact forces and flags the rewards read. Measured cost of fresh contacts: none.
        params.contact_recycling = false;

        insert_terrain(&mut physics, terrain)?;
        let home = robot.home_pose;
        let base_pose = Pose::from_translation(Vector::new(0.0, 0.0, home.base_height_m));
        let Articulation {
            multibody,
            base,
            bodies: robot_bodies,
            joints,
        } = insert_robot(&mut physics, robot, base_pose, config.contact_friction)?;

        let foot_offsets = robot.foot_positions_in_calf_m().map(Vector::from_array);
        let mut world = Self {
            physics,
            multibody,
            base,
            robot_bodies,
            joints,
            foot_offsets,
            actuator: config.actuator,
            gains: PdGains::uniform(config.kp_n_m_per_rad, config.kd_n_m_s_per_rad),
            torque_limits_n_m: robot.torque_limits_n_m(),
            targets_rad: home.joint_pos_rad,
            limit_active: [true; NUM_JOINTS],
            external_force_world: Vector::ZERO,
            external_point_base: Vector::ZERO,
            contacts: ContactSums::new(),
            state: RobotState::default(),
            time_s: 0.0,
        };
        let joint_array = |f: fn(&JointDescription) -> f32| -> [f32; NUM_JOINTS] {
            let mut out = [0.0; NUM_JOINTS];
            for (slot, joint) in out.iter_mut().zip(robot.joints()) {
                *slot = f(joint);
            }
            out
        };
        world.set_joint_dynamics(
            &joint_array(|j| j.damping_n_m_s_per_rad),
            &joint_array(|j| j.friction_n_m),
            &joint_array(|j| j.armature_kg_m2),
        );
        world.configure_motors();
        // Build the broad phase and the scene-query structures before the first step.
        world.physics.detect_collisions(&(), &());
        world.reset([0.0, 0.0, home.base_height_m], 0.0, &home.joint_pos_rad);
        Ok(world)
    }

    /// Puts the base at `base_position_m` with yaw `yaw_rad`, joints at `joint_pos_rad`, zero
    /// velocities; clears the external force and the contact accumulators and refreshes the
    /// state. The joint targets become `joint_pos_rad`.
    pub fn reset(&mut self, base_position_m: [f32; 3], yaw_rad: f32, joint_pos_rad: &[f32; 12]) {
        let pose = Pose::from_parts(
            Vector::from_array(base_position_m),
            Rotation::from_rotation_z(yaw_rad),
        );
        let physics = &mut self.physics;
        if let Some(base) = physics.bodies.get_mut(self.base) {
            base.set_position(pose, true);
        }
        for &handle in &self.robot_bodies {
            if let Some(body) = physics.bodies.get_mut(handle) {
                body.set_linvel(Vector::ZERO, true);
                body.set_angvel(Vector::ZERO, true);
                body.reset_forces(true);
                body.reset_torques(true);
            }
        }
        if let Some(mb) = physics.multibody_joints.get_multibody_mut(self.multibody) {
            let mut displacement = vec![0.0; mb.ndofs()];
            for (joint, target) in self.joints.iter().zip(joint_pos_rad) {
                if let Some(link) = mb.link(joint.link_id) {
                    displacement[joint.dof] = target - link.joint().coords()[3];
                }
            }
            mb.apply_displacements(&displacement);
            mb.generalized_velocity_mut().fill(0.0);
            mb.forward_kinematics(&physics.bodies, true);
            mb.update_rigid_bodies(&mut physics.bodies, true);
        }
        self.targets_rad = *joint_pos_rad;
        self.external_force_world = Vector::ZERO;
        self.external_point_base = Vector::ZERO;
        self.contacts.clear();
        self.configure_motors();
        self.refresh_state(&[0.0; NUM_JOINTS]);
    }

    /// One policy step: holds the joint targets for 4 substeps, PD each substep, then
    /// refreshes the state.
    pub fn step(&mut self, joint_targets_rad: &[f32; 12]) {
        self.targets_rad = *joint_targets_rad;
        if self.actuator == ActuatorModel::ImplicitMotor {
            self.configure_motors();
        }
        self.contacts.clear();
        let mut torques = [0.0; NUM_JOINTS];
        for _ in 0..SUBSTEPS_PER_POLICY_STEP {
            torques = self.substep();
        }
        if self.actuator == ActuatorModel::ImplicitMotor {
            // The motor's impulse is internal to the solver: report the PD law evaluated on the
            // post-step state, which is what the implicit motor drives (clamped the same way).
            let (pos, vel) = self.joint_positions_and_velocities();
            torques = pd_torques(
                &self.gains,
                &self.torque_limits_n_m,
                &self.targets_rad,
                &pos,
                &vel,
            );
        }
        self.refresh_state(&torques);
    }

    /// The state after the last [`Go2World::step`] or [`Go2World::reset`].
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// One physics substep ([`PHYSICS_DT_S`], 5 ms) driven by the given joint torques
    /// (N·m, Unitree order) instead of the world's own PD loop: for the simulated Go2
    /// (`sim_robot`), whose motor-driver model computes the torques from each `LowCmd_`.
    ///
    /// Torques are clamped to the robot's torque limits (non-finite ones read 0). A world
    /// built with [`ActuatorModel::ImplicitMotor`] is switched to explicit torques first (its
    /// rapier motors removed), and stays so. The state is refreshed after the substep: joint
    /// torques are those applied, contact forces are this substep's impulses over
    /// [`PHYSICS_DT_S`] (not a policy-step mean), and the external force is applied as in
    /// [`Go2World::step`].
    pub fn step_physics_with_torques(&mut self, joint_torques_n_m: &[f32; NUM_JOINTS]) {
        if self.actuator != ActuatorModel::ExplicitTorque {
            self.actuator = ActuatorModel::ExplicitTorque;
            self.configure_motors();
        }
        let (pos, _) = self.joint_positions_and_velocities();
        self.update_limit_constraints(&pos);
        let limits = self.torque_limits_n_m;
        let torques: [f32; NUM_JOINTS] = std::array::from_fn(|i| {
            let torque = joint_torques_n_m[i];
            if torque.is_finite() {
                torque.clamp(-limits[i], limits[i])
            } else {
                0.0
            }
        });
        self.contacts.clear();
        self.apply_forces_and_step(Some(&torques));
        self.refresh_state(&torques);
        // refresh_state divides the impulses by the policy dt; they span one substep here.
        let substeps = POLICY_DT_S / PHYSICS_DT_S;
        let state = &mut self.state;
        for force in state
            .foot_contact_force_world_n
            .iter_mut()
            .chain(state.body_contact_force_world_n.iter_mut())
        {
            force
                .iter_mut()
                .for_each(|component| *component *= substeps);
        }
    }

    /// Sets the external push (SPEC §2, a privileged critic input): `force_world_n` applied at
    /// `point_base_m` (base frame) on the base, held every substep until changed or reset.
    pub fn set_external_force(&mut self, force_world_n: [f32; 3], point_base_m: [f32; 3]) {
        self.external_force_world = Vector::from_array(force_world_n);
        self.external_point_base = Vector::from_array(point_base_m);
        self.state.external_force_world_n = force_world_n;
        self.state.external_force_point_base_m = point_base_m;
    }

    /// Sets per-joint PD gains (domain randomization of Table III scales them ×0.8–1.2).
    pub fn set_pd_gains(&mut self, gains: PdGains) {
        self.gains = gains;
        self.configure_motors();
    }

    /// The PD gains in use.
    pub fn pd_gains(&self) -> &PdGains {
        &self.gains
    }

    /// Sets per-joint viscous damping (N·m·s/rad), dry friction (N·m) and armature (kg·m²),
    /// Unitree order (domain randomization hooks, Table III). The free base gets no damping
    /// (rapier adds 0.1 to every multibody angular DoF by default; this overwrites it).
    pub fn set_joint_dynamics(
        &mut self,
        damping_n_m_s_per_rad: &[f32; NUM_JOINTS],
        friction_n_m: &[f32; NUM_JOINTS],
        armature_kg_m2: &[f32; NUM_JOINTS],
    ) {
        if let Some(mb) = self
            .physics
            .multibody_joints
            .get_multibody_mut(self.multibody)
        {
            mb.damping_mut().fill(0.0);
            mb.frictions_mut().fill(0.0);
            mb.armature_mut().fill(0.0);
            for (i, joint) in self.joints.iter().enumerate() {
                mb.damping_mut()[joint.dof] = damping_n_m_s_per_rad[i].max(0.0);
                mb.frictions_mut()[joint.dof] = friction_n_m[i].max(0.0);
                mb.armature_mut()[joint.dof] = armature_kg_m2[i].max(0.0);
            }
        }
    }

    /// Sets the friction coefficient of the robot's feet (domain randomization, Table III:
    /// 0.4–1.0). Terrain friction is 1 and coefficients multiply, so this is the effective one.
    pub fn set_foot_friction(&mut self, friction: f32) {
        let bodies = &self.physics.bodies;
        let colliders = &mut self.physics.colliders;
        for leg in 0..NUM_LEGS {
            let Some(calf) = bodies.get(self.joints[leg * 3 + 2].child) else {
                continue;
            };
            for &handle in calf.colliders() {
                if let Some(collider) = colliders.get_mut(handle) {
                    if matches!(
                        ContactSlot::of_collider(collider.user_data),
                        Some(ContactSlot::Foot(_))
                    ) {
                        collider.set_friction(friction);
                    }
                }
            }
        }
    }

    /// Replaces the mass properties of robot body `body` (0 = base, 1 + j = the child link of
    /// joint j in Unitree order): mass (kg), centre of mass in the body frame (m) and inertia
    /// about the centre of mass `[ixx, iyy, izz, ixy, ixz, iyz]` (kg·m², body frame) — the
    /// domain-randomization hook of Table III (base mass and CoM, link mass, CoM and inertia).
    /// Takes effect at once; an index past the 13 bodies or a non-positive mass is ignored.
    pub fn set_body_mass_properties(
        &mut self,
        body: usize,
        mass_kg: f32,
        com_m: [f32; 3],
        inertia_kg_m2: [f32; 6],
    ) {
        let Some(&handle) = self.robot_bodies.get(body) else {
            return;
        };
        if !(mass_kg > 0.0 && mass_kg.is_finite()) {
            return;
        }
        let properties = mass_properties(mass_kg, com_m, inertia_kg_m2);
        let physics = &mut self.physics;
        if let Some(rigid_body) = physics.bodies.get_mut(handle) {
            rigid_body.set_additional_mass_properties(properties, true);
            rigid_body.recompute_mass_properties_from_colliders(&physics.colliders);
        }
    }

    /// The mass properties rapier uses for robot body `body` (numbering of
    /// [`Go2World::set_body_mass_properties`]), in the body frame.
    pub fn body_mass_properties(&self, body: usize) -> Option<MassProperties> {
        let handle = *self.robot_bodies.get(body)?;
        let rigid_body = self.physics.bodies.get(handle)?;
        Some(rigid_body.mass_properties().local_mprops)
    }

    /// Per-joint dry friction (N·m) and armature (kg·m²) in use, Unitree order.
    pub fn joint_friction_and_armature(&self) -> ([f32; NUM_JOINTS], [f32; NUM_JOINTS]) {
        let mut friction = [0.0; NUM_JOINTS];
        let mut armature = [0.0; NUM_JOINTS];
        if let Some(mb) = self.physics.multibody_joints.get_multibody(self.multibody) {
            for (i, joint) in self.joints.iter().enumerate() {
                friction[i] = mb.frictions()[joint.dof];
                armature[i] = mb.armature()[joint.dof];
            }
        }
        (friction, armature)
    }

    /// Foot sphere centres in the world frame (m), legs in Unitree order.
    pub fn foot_positions_world_m(&self) -> [[f32; 3]; NUM_LEGS] {
        std::array::from_fn(|leg| {
            let calf = self.joints[leg * 3 + 2].child;
            self.physics.bodies.get(calf).map_or([0.0; 3], |body| {
                body.position()
                    .transform_point(self.foot_offsets[leg])
                    .to_array()
            })
        })
    }

    /// Distance (m) along the unit `direction_world` from `origin_world_m` to the first
    /// terrain surface within `max_range_m`, ignoring the robot; `None` on a miss. This is the
    /// primitive of the polar point clouds (SPEC §3).
    pub fn cast_terrain_ray(
        &self,
        origin_world_m: [f32; 3],
        direction_world: [f32; 3],
        max_range_m: f32,
    ) -> Option<f32> {
        let ray = Ray::new(
            Vector::from_array(origin_world_m),
            Vector::from_array(direction_world),
        );
        let filter = QueryFilter::default().groups(robot_groups());
        self.physics
            .cast_ray(&ray, max_range_m, true, filter)
            .map(|(_, distance)| distance)
    }

    /// World poses of the robot's links, base first, then the 12 joint children in Unitree
    /// order (hip, thigh, calf per leg): (position m, orientation x, y, z, w). The links of
    /// [`RobotDescription`] in the same order, for drawing the robot (scene recording).
    pub fn link_poses_world(&self) -> [([f32; 3], [f32; 4]); NUM_JOINTS + 1] {
        std::array::from_fn(|index| {
            self.physics.bodies.get(self.robot_bodies[index]).map_or(
                ([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
                |body| {
                    let pose = body.position();
                    let q = pose.rotation;
                    (pose.translation.to_array(), [q.x, q.y, q.z, q.w])
                },
            )
        })
    }

    /// The joint targets held in the current step (rad).
    pub fn joint_targets_rad(&self) -> &[f32; NUM_JOINTS] {
        &self.targets_rad
    }

    /// Simulated time since construction (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The underlying rapier world (read-only), for scene queries such as the point-cloud rays.
    pub fn physics(&self) -> &PhysicsWorld {
        &self.physics
    }

    /// The physics pipeline's counters (enable rapier's `profiler` feature for timings).
    pub fn counters(&self) -> &rapier3d::counters::Counters {
        &self.physics.physics_pipeline.counters
    }

    /// Applies motor settings: the force-based motor for [`ActuatorModel::ImplicitMotor`], no
    /// motor for [`ActuatorModel::ExplicitTorque`].
    fn configure_motors(&mut self) {
        for (i, joint) in self.joints.iter().enumerate() {
            let Some((mb, link_id)) = self.physics.multibody_joints.get_mut(joint.handle) else {
                continue;
            };
            let Some(link) = mb.link_mut(link_id) else {
                continue;
            };
            let data = &mut link.joint.data;
            match self.actuator {
                ActuatorModel::ImplicitMotor => {
                    data.set_motor_model(JointAxis::AngX, MotorModel::ForceBased);
                    data.set_motor(
                        JointAxis::AngX,
                        self.targets_rad[i],
                        0.0,
                        self.gains.kp_n_m_per_rad[i],
                        self.gains.kd_n_m_s_per_rad[i],
                    );
                    data.set_motor_max_force(JointAxis::AngX, self.torque_limits_n_m[i]);
                }
                ActuatorModel::ExplicitTorque => {
                    // No motor constraint at all (a zero-gain motor would still cost solver work).
                    data.motor_axes = JointAxesMask::empty();
                }
            }
        }
    }

    fn joint_positions_and_velocities(&self) -> ([f32; NUM_JOINTS], [f32; NUM_JOINTS]) {
        let mut pos = [0.0; NUM_JOINTS];
        let mut vel = [0.0; NUM_JOINTS];
        if let Some(mb) = self.physics.multibody_joints.get_multibody(self.multibody) {
            let velocities = mb.generalized_velocity();
            for (i, joint) in self.joints.iter().enumerate() {
                if let Some(link) = mb.link(joint.link_id) {
                    pos[i] = link.joint().coords()[3];
                }
                vel[i] = velocities[joint.dof];
            }
        }
        (pos, vel)
    }

    /// One physics substep; returns the torques applied (explicit model) or zeros.
    fn substep(&mut self) -> [f32; NUM_JOINTS] {
        let (pos, vel) = self.joint_positions_and_velocities();
        self.update_limit_constraints(&pos);
        let torques = match self.actuator {
            ActuatorModel::ExplicitTorque => pd_torques(
                &self.gains,
                &self.torque_limits_n_m,
                &self.targets_rad,
                &pos,
                &vel,
            ),
            ActuatorModel::ImplicitMotor => [0.0; NUM_JOINTS],
        };
        let explicit = self.actuator == ActuatorModel::ExplicitTorque;
        self.apply_forces_and_step(explicit.then_some(&torques));
        torques
    }

    /// Clears the robot's forces, applies `joint_torques_n_m` (equal and opposite on child
    /// and parent, `None` under the implicit motor) and the external push, then steps the
    /// physics by one substep and gathers its contacts.
    fn apply_forces_and_step(&mut self, joint_torques_n_m: Option<&[f32; NUM_JOINTS]>) {
        let bodies = &mut self.physics.bodies;
        for &handle in &self.robot_bodies {
            if let Some(body) = bodies.get_mut(handle) {
                body.reset_forces(false);
                body.reset_torques(false);
            }
        }
        for (joint, &torque) in self
            .joints
            .iter()
            .zip(joint_torques_n_m.into_iter().flatten())
        {
            let Some(child) = bodies.get_mut(joint.child) else {
                continue;
            };
            let axis_world = *child.rotation() * joint.axis_child;
            child.add_torque(axis_world * torque, false);
            if let Some(parent) = bodies.get_mut(joint.parent) {
                parent.add_torque(axis_world * -torque, false);
            }
        }
        if self.external_force_world != Vector::ZERO {
            if let Some(base) = bodies.get_mut(self.base) {
                let point = base.position().transform_point(self.external_point_base);
                base.add_force_at_point(self.external_force_world, point, false);
            }
        }
        self.physics.step();
        self.time_s += f64::from(PHYSICS_DT_S);
        self.contacts.accumulate(&self.physics);
    }

    /// Hands a joint's limit constraint to the solver only while the joint is past its limit.
    ///
    /// rapier's multibody limit is one-sided and reactive: a joint inside its range gets a
    /// constraint with zero impulse bounds, which changes nothing but still costs a mass-matrix
    /// solve and solver work. Leaving those out is exact and saves 12 constraints per substep.
    fn update_limit_constraints(&mut self, joint_pos_rad: &[f32; NUM_JOINTS]) {
        for (i, joint) in self.joints.iter().enumerate() {
            let [lower, upper] = joint.range_rad;
            let outside = joint_pos_rad[i] < lower || joint_pos_rad[i] > upper;
            if outside == self.limit_active[i] {
                continue;
            }
            let Some((mb, link_id)) = self.physics.multibody_joints.get_mut(joint.handle) else {
                continue;
            };
            let Some(link) = mb.link_mut(link_id) else {
                continue;
            };
            if outside {
                link.joint.data.set_limits(JointAxis::AngX, joint.range_rad);
            } else {
                link.joint.data.limit_axes = JointAxesMask::empty();
            }
            self.limit_active[i] = outside;
        }
    }

    /// Recomputes [`RobotState`] from the bodies, joints and contact sums.
    fn refresh_state(&mut self, torques: &[f32; NUM_JOINTS]) {
        let (pos, vel) = self.joint_positions_and_velocities();
        let bodies = &self.physics.bodies;
        let state = &mut self.state;
        if let Some(base) = bodies.get(self.base) {
            let pose = base.position();
            let origin = pose.translation;
            state.base_position_m = origin.to_array();
            let q = pose.rotation;
            state.base_orientation_xyzw = [q.x, q.y, q.z, q.w];
            state.base_lin_vel_world_m_s = base.velocity_at_point(origin).to_array();
            state.base_ang_vel_world_rad_s = base.angvel().to_array();
        }
        state.joint_pos_rad = pos;
        state.joint_vel_rad_s = vel;
        state.joint_torque_n_m = *torques;
        for leg in 0..NUM_LEGS {
            let calf = self.joints[leg * 3 + 2].child;
            if let Some(body) = bodies.get(calf) {
                let foot = body.position().transform_point(self.foot_offsets[leg]);
                state.foot_velocity_world_m_s[leg] = body.velocity_at_point(foot).to_array();
            }
        }
        self.contacts.write_into(state);
        state.external_force_world_n = self.external_force_world.to_array();
        state.external_force_point_base_m = self.external_point_base.to_array();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn world_with(
        actuator: ActuatorModel,
        terrain: &[TerrainCollider],
    ) -> (Go2World, RobotDescription) {
        let robot = RobotDescription::go2();
        let config = SimConfig {
            actuator,
            ..SimConfig::default()
        };
        let world = Go2World::new(&robot, &config, terrain).expect("world builds");
        (world, robot)
    }

    fn flat() -> Vec<TerrainCollider> {
        vec![TerrainCollider::flat_ground()]
    }

    /// Spawns standing at the default pose with the feet just touching flat ground.
    fn standing_world() -> (Go2World, RobotDescription) {
        let (mut world, robot) = world_with(ActuatorModel::ExplicitTorque, &flat());
        let pose = robot.default_joint_pos_rad();
        world.reset([0.0, 0.0, robot.standing_height_m(&pose)], 0.0, &pose);
        (world, robot)
    }

    fn weight_n(robot: &RobotDescription) -> f32 {
        robot.total_mass_kg() * GRAVITY_M_S2
    }

    /// Menagerie Go2 joint damping (N·m·s/rad), identified for the real motors.
    const MENAGERIE_JOINT_DAMPING: f32 = 2.0;

    /// Steps `seconds` at the default pose; returns base heights and xy after each step.
    fn stand(world: &mut Go2World, robot: &RobotDescription, seconds: usize) -> Vec<[f32; 3]> {
        let pose = robot.default_joint_pos_rad();
        let steps = seconds * (1.0 / POLICY_DT_S).round() as usize;
        (0..steps)
            .map(|_| {
                world.step(&pose);
                world.state().base_position_m
            })
            .collect()
    }

    /// Asserts the height stays within 5 mm of its final value from `settle_s` on, creeps less
    /// than 0.5 mm over the last 5 s, and the base does not slide.
    fn assert_settled(trajectory: &[[f32; 3]], settle_s: usize) {
        let steps_per_s = (1.0 / POLICY_DT_S).round() as usize;
        let last = *trajectory.last().expect("steps");
        let settled = &trajectory[settle_s * steps_per_s..];
        let worst = settled
            .iter()
            .map(|p| (p[2] - last[2]).abs())
            .fold(0.0_f32, f32::max);
        println!(
            "standing height {:.4} m, worst deviation after {settle_s} s {:.2} mm",
            last[2],
            worst * 1e3
        );
        assert!(worst < 0.005, "height moved {worst} m after {settle_s} s");
        let tail = &trajectory[trajectory.len() - 5 * steps_per_s..];
        let (low, high) = tail.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
            (lo.min(p[2]), hi.max(p[2]))
        });
        assert!(
            high - low < 5e-4,
            "height creeps {} m over the last 5 s",
            high - low
        );
        let first = settled[0];
        let slide = ((last[0] - first[0]).powi(2) + (last[1] - first[1]).powi(2)).sqrt();
        assert!(slide < 0.03, "base slid {slide} m");
        assert!(
            last[2] > 0.2 && last[2] < 0.35,
            "standing height {}",
            last[2]
        );
    }

    #[test]
    fn standing_settles_within_5_mm_after_1_s_and_holds_for_10_s() {
        // With the menagerie's identified joint damping the stance is well damped.
        let (mut world, robot) = standing_world();
        world.set_joint_dynamics(
            &[MENAGERIE_JOINT_DAMPING; NUM_JOINTS],
            &[0.0; NUM_JOINTS],
            &[0.0; NUM_JOINTS],
        );
        let trajectory = stand(&mut world, &robot, 11);
        assert_settled(&trajectory, 1);
        let s = world.state();
        assert!(
            s.body_collisions.iter().all(|c| !c),
            "only the feet touch: {:?}",
            s.body_collisions
        );
        for leg in 0..NUM_LEGS {
            assert_eq!(s.leg_part_contacts[leg], [true, false, false], "leg {leg}");
        }
    }

    #[test]
    fn undamped_stance_settles_after_its_slow_sway_decays() {
        // legged_gym's setting (no joint damping, only Kd = 0.5): the drop onto the legs
        // excites a lightly damped fore-aft sway (period ≈ 2 s, Kp 20 is barely stiffer than
        // gravity's tipping), which has decayed below 5 mm after 3 s and then holds.
        let (mut world, robot) = standing_world();
        let trajectory = stand(&mut world, &robot, 13);
        assert_settled(&trajectory, 3);
    }

    #[test]
    fn standing_contact_forces_carry_the_weight() {
        let (mut world, robot) = standing_world();
        let pose = robot.default_joint_pos_rad();
        for _ in 0..150 {
            world.step(&pose);
        }
        let s = world.state();
        let total = s
            .foot_contact_force_world_n
            .iter()
            .fold([0.0; 3], |acc, f| {
                [acc[0] + f[0], acc[1] + f[1], acc[2] + f[2]]
            });
        let weight = weight_n(&robot);
        println!(
            "foot forces {:?}, weight {weight}",
            s.foot_contact_force_world_n
        );
        assert!(
            (total[2] - weight).abs() < 0.02 * weight,
            "vertical {} vs weight {weight}",
            total[2]
        );
        assert!(
            total[0].abs() < 1.0 && total[1].abs() < 1.0,
            "net horizontal force {total:?}"
        );
        for force in s.foot_contact_force_world_n {
            assert!(
                force[2] > 0.1 * weight / 4.0,
                "every foot carries load: {force:?}"
            );
        }
    }

    #[test]
    fn friction_balances_a_horizontal_push() {
        let (mut world, robot) = standing_world();
        world.set_joint_dynamics(
            &[MENAGERIE_JOINT_DAMPING; NUM_JOINTS],
            &[0.0; NUM_JOINTS],
            &[0.0; NUM_JOINTS],
        );
        let pose = robot.default_joint_pos_rad();
        for _ in 0..50 {
            world.step(&pose);
        }
        let push = [15.0, -10.0, 0.0];
        world.set_external_force(push, [0.0, 0.0, 0.0]);
        for _ in 0..150 {
            world.step(&pose);
        }
        let s = world.state();
        assert_eq!(s.external_force_world_n, push);
        let total = s
            .foot_contact_force_world_n
            .iter()
            .fold([0.0; 2], |acc, f| [acc[0] + f[0], acc[1] + f[1]]);
        println!("friction {total:?} against push {push:?}");
        assert!(
            (total[0] + push[0]).abs() < 1.0 && (total[1] + push[1]).abs() < 1.0,
            "{total:?}"
        );
    }

    #[test]
    fn mass_matrix_over_ancestor_columns_equals_the_dense_assembly() {
        // vendor/rapier3d assembles the multibody mass matrix over each link's ancestor
        // columns only (PATCHES.md). Here the real Go2 falls, kicks and is pushed through
        // random joint targets, and at every checked step the patched assembly is compared
        // with upstream's dense one on the same state.
        let (mut world, robot) = world_with(ActuatorModel::ExplicitTorque, &flat());
        let pose = robot.default_joint_pos_rad();
        world.reset([0.0, 0.0, robot.standing_height_m(&pose) + 0.2], 0.4, &pose);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst: f32 = 0.0;
        let mut largest_entry: f32 = 0.0;
        for step in 0..120 {
            let targets: [f32; NUM_JOINTS] =
                std::array::from_fn(|j| pose[j] + rng.random_range(-0.6..0.6));
            if step == 40 {
                world.set_external_force([60.0, -40.0, 20.0], [0.1, 0.05, 0.0]);
            }
            world.step(&targets);
            if step % 6 == 0 {
                let physics = &mut world.physics;
                let multibody = physics
                    .multibody_joints
                    .get_multibody_mut(world.multibody)
                    .expect("the robot's multibody");
                let error = multibody.ancestor_column_assembly_error(PHYSICS_DT_S, &physics.bodies);
                worst = worst.max(error);
                let lu = multibody.inv_augmented_mass();
                largest_entry = largest_entry.max(lu.u().amax());
            }
        }
        println!("largest difference {worst:e} (largest U entry {largest_entry:.3})");
        assert!(largest_entry > 0.0, "the mass matrix was assembled");
        assert!(
            worst <= 1e-5 * largest_entry.max(1.0),
            "ancestor-column assembly differs from the dense one by {worst}"
        );
    }

    #[test]
    fn drop_from_30_cm_lands_without_penetration_and_recovers() {
        let (mut world, robot) = world_with(ActuatorModel::ExplicitTorque, &flat());
        let pose = robot.default_joint_pos_rad();
        let standing = robot.standing_height_m(&pose);
        world.reset([0.0, 0.0, standing + 0.3], 0.0, &pose);
        let radii = robot.foot_radii_m();
        let mut deepest_foot = f32::MAX;
        let mut deepest_trunk = f32::MAX;
        let trunk_half_extents = [0.1881, 0.04675, 0.057];
        for _ in 0..150 {
            world.step(&pose);
            for (foot, radius) in world.foot_positions_world_m().iter().zip(radii) {
                deepest_foot = deepest_foot.min(foot[2] - radius);
            }
            let s = world.state();
            let [qx, qy, qz, qw] = s.base_orientation_xyzw;
            let rotation = Rotation::from_xyzw(qx, qy, qz, qw);
            let origin = Vector::from_array(s.base_position_m);
            for corner in 0..8 {
                let sign = |bit: usize| if corner & (1 << bit) == 0 { -1.0 } else { 1.0 };
                let local = Vector::new(
                    sign(0) * trunk_half_extents[0],
                    sign(1) * trunk_half_extents[1],
                    sign(2) * trunk_half_extents[2],
                );
                deepest_trunk = deepest_trunk.min((origin + rotation * local).z);
            }
        }
        let s = world.state();
        println!(
            "deepest foot {deepest_foot:.4} m, trunk {deepest_trunk:.4} m, final height {:.4}",
            s.base_position_m[2]
        );
        assert!(
            deepest_foot > -0.005,
            "feet went {deepest_foot} m into the ground"
        );
        assert!(
            deepest_trunk > -0.005,
            "trunk went {deepest_trunk} m into the ground"
        );
        // Recovered: upright, standing near the standing height, at rest.
        let [qx, qy, qz, qw] = s.base_orientation_xyzw;
        let up = Rotation::from_xyzw(qx, qy, qz, qw) * Vector::Z;
        // The soft (Kp 20) front legs fold on impact and the front feet slide back under the
        // trunk, so the robot comes to rest slightly nose-down.
        assert!(up.z > 0.94, "base tilted: up = {up:?}");
        assert!(
            s.base_position_m[2] > 0.2,
            "did not stand up: {}",
            s.base_position_m[2]
        );
        let speed = Vector::from_array(s.base_lin_vel_world_m_s).length();
        assert!(speed < 0.05, "still moving at {speed} m/s");
    }

    fn state_bits(state: &RobotState) -> Vec<u32> {
        let mut bits = Vec::new();
        let mut push = |values: &[f32]| bits.extend(values.iter().map(|v| v.to_bits()));
        push(&state.base_position_m);
        push(&state.base_orientation_xyzw);
        push(&state.base_lin_vel_world_m_s);
        push(&state.base_ang_vel_world_rad_s);
        push(&state.joint_pos_rad);
        push(&state.joint_vel_rad_s);
        push(&state.joint_torque_n_m);
        for force in &state.foot_contact_force_world_n {
            push(force);
        }
        for velocity in &state.foot_velocity_world_m_s {
            push(velocity);
        }
        for force in &state.body_contact_force_world_n {
            push(force);
        }
        bits
    }

    #[test]
    fn same_inputs_give_bit_identical_trajectories() {
        let run = |seed: u64| {
            let (mut world, robot) = standing_world();
            let default_pose = robot.default_joint_pos_rad();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut trajectory = Vec::new();
            for step in 0..200 {
                let targets: [f32; NUM_JOINTS] =
                    std::array::from_fn(|i| default_pose[i] + rng.random_range(-0.3..=0.3));
                if step == 100 {
                    world.set_external_force([20.0, 5.0, 0.0], [0.1, 0.0, 0.05]);
                }
                world.step(&targets);
                trajectory.push(state_bits(world.state()));
            }
            trajectory
        };
        let a = run(7);
        let b = run(7);
        assert!(a == b, "two worlds with the same inputs diverged");
        let c = run(8);
        assert!(a != c, "different targets must give a different trajectory");
    }

    #[test]
    fn random_targets_keep_the_explicit_pd_stable() {
        // The benchmark's load: targets redrawn in default ± 0.3 rad every policy step, 10 s.
        let (mut world, robot) = standing_world();
        let default_pose = robot.default_joint_pos_rad();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut fastest_joint = 0.0_f32;
        for _ in 0..500 {
            let targets: [f32; NUM_JOINTS] =
                std::array::from_fn(|i| default_pose[i] + rng.random_range(-0.3..=0.3));
            world.step(&targets);
            let s = world.state();
            assert!(s
                .joint_pos_rad
                .iter()
                .chain(&s.base_position_m)
                .all(|v| v.is_finite()));
            fastest_joint = s
                .joint_vel_rad_s
                .iter()
                .fold(fastest_joint, |m, v| m.max(v.abs()));
        }
        let s = world.state();
        let [qx, qy, qz, qw] = s.base_orientation_xyzw;
        let up = Rotation::from_xyzw(qx, qy, qz, qw) * Vector::Z;
        assert!(
            up.z > 0.9 && s.base_position_m[2] > 0.2,
            "fell: up {up:?}, z {}",
            s.base_position_m[2]
        );
        assert!(fastest_joint < 30.0, "joint speed {fastest_joint} rad/s");
    }

    #[test]
    fn reset_places_base_and_joints() {
        let (mut world, robot) = standing_world();
        let pose = robot.default_joint_pos_rad();
        for _ in 0..20 {
            world.step(&robot.home_pose.joint_pos_rad);
        }
        let yaw = 0.7_f32;
        world.reset([1.0, -2.0, 0.4], yaw, &pose);
        let s = world.state();
        assert_eq!(s.base_position_m, [1.0, -2.0, 0.4]);
        let [qx, qy, qz, qw] = s.base_orientation_xyzw;
        let forward = Rotation::from_xyzw(qx, qy, qz, qw) * Vector::X;
        assert!((forward.y.atan2(forward.x) - yaw).abs() < 1e-5);
        for (q, expected) in s.joint_pos_rad.iter().zip(pose) {
            assert!((q - expected).abs() < 1e-5, "{q} vs {expected}");
        }
        assert!(s.joint_vel_rad_s.iter().all(|v| *v == 0.0));
        assert_eq!(s.base_lin_vel_world_m_s, [0.0; 3]);
        // Feet follow the joints: with a level base, FR's foot is front-right, below the base.
        let feet = world.foot_positions_world_m();
        let body = Rotation::from_rotation_z(-yaw);
        let fr = body * (Vector::from_array(feet[0]) - Vector::new(1.0, -2.0, 0.4));
        assert!(
            fr.x > 0.1 && fr.y < -0.05 && fr.z < -0.2,
            "FR foot in base frame {fr:?}"
        );
    }

    #[test]
    fn joint_limits_stop_the_motors_in_flight() {
        // In free fall (no contacts), every joint is driven 0.8 rad past a limit at full torque.
        // rapier's multibody limits are reactive (they engage once a joint has crossed), so a
        // joint hitting its stop at speed overshoots by about one substep of travel and the
        // saturated motor makes it chatter there; the stop still bounds the excursion.
        let (mut world, robot) = world_with(ActuatorModel::ExplicitTorque, &flat());
        let pose = robot.default_joint_pos_rad();
        world.reset([0.0, 0.0, 3.0], 0.0, &pose);
        let ranges = robot.joint_ranges_rad();
        let targets: [f32; NUM_JOINTS] = std::array::from_fn(|i| match i % 3 {
            1 => ranges[i][1] + 0.8,
            _ => ranges[i][0] - 0.8,
        });
        let mut worst = 0.0_f32;
        for _ in 0..30 {
            world.step(&targets);
            for (q, [lower, upper]) in world.state().joint_pos_rad.iter().zip(ranges) {
                worst = worst.max(lower - q).max(q - upper);
            }
        }
        let s = world.state();
        println!(
            "worst limit overshoot {worst:.4} rad, q {:?}",
            s.joint_pos_rad
        );
        assert!(s.base_position_m[2] > 1.0, "still in the air");
        assert!(worst < 0.35, "a joint went {worst} rad past its limit");
        for (q, [lower, upper]) in s.joint_pos_rad.iter().zip(ranges) {
            assert!(
                *q > lower - 0.35 && *q < upper + 0.35,
                "{q} far outside [{lower}, {upper}]"
            );
        }
    }

    #[test]
    fn joint_torques_are_the_clamped_pd_law() {
        let (mut world, robot) = standing_world();
        // A target far from the pose saturates the calves.
        let mut targets = robot.default_joint_pos_rad();
        targets[2] += 3.0;
        world.step(&targets);
        let s = world.state();
        assert!(s
            .joint_torque_n_m
            .iter()
            .zip(robot.torque_limits_n_m())
            .all(|(t, l)| t.abs() <= l));
        assert_eq!(s.joint_torque_n_m[2], 45.43);
    }

    #[test]
    fn ceiling_on_the_trunk_sets_the_base_collision_state() {
        // A tunnel ceiling 2 cm below the top of a standing trunk, over its rear half.
        let robot = RobotDescription::go2();
        let pose = robot.default_joint_pos_rad();
        let (mut probe, _) = standing_world();
        let height = stand(&mut probe, &robot, 2).last().expect("steps")[2];
        let settled_joints = probe.state().joint_pos_rad;
        let ceiling_bottom = height + 0.057 - 0.02;
        let terrain = [
            TerrainCollider::flat_ground(),
            TerrainCollider::Box {
                center_m: [-0.12, 0.0, ceiling_bottom + 0.05],
                half_extents_m: [0.06, 0.3, 0.05],
                yaw_rad: 0.0,
            },
        ];
        let (mut world, _) = world_with(ActuatorModel::ExplicitTorque, &terrain);
        world.reset([0.0, 0.0, height], 0.0, &settled_joints);
        for _ in 0..100 {
            world.step(&pose);
        }
        let s = world.state();
        assert!(
            s.body_collisions[1],
            "base (trunk) contact: {:?}",
            s.body_collisions
        );
        assert!(
            !s.body_collisions[0],
            "the head is clear: {:?}",
            s.body_collisions
        );
        assert!(
            s.body_contact_force_world_n[1][2] < -1.0,
            "ceiling pushes down: {:?}",
            s.body_contact_force_world_n[1]
        );
    }

    #[test]
    fn box_step_and_height_field_carry_the_robot() {
        let terrains = [
            TerrainCollider::Box {
                center_m: [0.0, 0.0, 0.05],
                half_extents_m: [2.0, 2.0, 0.05],
                yaw_rad: 0.3,
            },
            TerrainCollider::HeightField {
                center_m: [0.0, 0.0],
                spacing_m: 0.5,
                rows: 5,
                columns: 5,
                heights_m: vec![0.1; 25],
            },
        ];
        for terrain in terrains {
            let (mut world, robot) = world_with(
                ActuatorModel::ExplicitTorque,
                std::slice::from_ref(&terrain),
            );
            let pose = robot.default_joint_pos_rad();
            world.reset([0.0, 0.0, 0.1 + robot.standing_height_m(&pose)], 0.0, &pose);
            for _ in 0..100 {
                world.step(&pose);
            }
            let z = world.state().base_position_m[2];
            assert!(z > 0.3 && z < 0.42, "{terrain:?}: base at {z}");
        }
    }

    #[test]
    fn terrain_rays_see_the_height_field_the_right_way_round() {
        // Heights rise with x (columns) and with y (rows): h = 0.1·column + 0.01·row.
        let (rows, columns) = (3, 4);
        let heights_m = (0..rows)
            .flat_map(|row| (0..columns).map(move |column| 0.1 * column as f32 + 0.01 * row as f32))
            .collect();
        let terrain = TerrainCollider::HeightField {
            center_m: [1.0, 2.0],
            spacing_m: 1.0,
            rows,
            columns,
            heights_m,
        };
        let (world, _) = world_with(ActuatorModel::ExplicitTorque, &[terrain]);
        // Sample (column 3, row 2) sits at x = 1 + 1.5, y = 2 + 1.
        let distance = world
            .cast_terrain_ray([2.5, 3.0, 5.0], [0.0, 0.0, -1.0], 10.0)
            .expect("hit");
        assert!(
            (5.0 - distance - 0.32).abs() < 1e-4,
            "height {}",
            5.0 - distance
        );
        let distance = world
            .cast_terrain_ray([-0.5, 1.0, 5.0], [0.0, 0.0, -1.0], 10.0)
            .expect("hit");
        assert!((5.0 - distance).abs() < 1e-4, "height {}", 5.0 - distance);
        // The robot itself is not terrain.
        assert!(world
            .cast_terrain_ray([0.0, 0.0, 1.0], [0.0, 0.0, -1.0], 0.95)
            .is_none());
    }

    #[test]
    fn triangle_mesh_terrain_is_hit_where_it_lies() {
        // A 1 m square at z = 0.2 made of two triangles, beside the flat ground.
        let terrain = [
            TerrainCollider::flat_ground(),
            TerrainCollider::TriMesh {
                vertices_m: vec![
                    [2.0, 0.0, 0.2],
                    [3.0, 0.0, 0.2],
                    [3.0, 1.0, 0.2],
                    [2.0, 1.0, 0.2],
                ],
                triangles: vec![[0, 1, 2], [0, 2, 3]],
            },
        ];
        let (world, _) = world_with(ActuatorModel::ExplicitTorque, &terrain);
        let down = [0.0, 0.0, -1.0];
        let on_mesh = world
            .cast_terrain_ray([2.5, 0.5, 1.0], down, 5.0)
            .expect("hit");
        assert!((on_mesh - 0.8).abs() < 1e-4, "{on_mesh}");
        let beside = world
            .cast_terrain_ray([3.5, 0.5, 1.0], down, 5.0)
            .expect("hit");
        assert!((beside - 1.0).abs() < 1e-4, "{beside}");
        let bad = [TerrainCollider::TriMesh {
            vertices_m: vec![[0.0; 3]],
            triangles: vec![[0, 1, 2]],
        }];
        let robot = RobotDescription::go2();
        assert!(Go2World::new(&robot, &SimConfig::default(), &bad).is_err());
    }

    #[test]
    fn implicit_motor_model_runs_and_reports_bounded_torques() {
        let (mut world, robot) = world_with(ActuatorModel::ImplicitMotor, &flat());
        let pose = robot.default_joint_pos_rad();
        world.reset([0.0, 0.0, robot.standing_height_m(&pose)], 0.0, &pose);
        for _ in 0..50 {
            world.step(&pose);
        }
        let s = world.state();
        assert!(
            s.base_position_m[2] > 0.2,
            "implicit motor holds the robot for 1 s"
        );
        assert!(s
            .joint_torque_n_m
            .iter()
            .zip(robot.torque_limits_n_m())
            .all(|(t, l)| t.abs() <= l));
    }

    #[test]
    fn worlds_can_move_between_threads() {
        fn assert_send<T: Send>() {}
        assert_send::<Go2World>();
    }

    #[test]
    fn foot_friction_sets_only_the_feet() {
        let (mut world, _) = standing_world();
        world.set_foot_friction(0.4);
        let mut feet = 0;
        for (_, collider) in world.physics().colliders.iter() {
            match ContactSlot::of_collider(collider.user_data) {
                Some(ContactSlot::Foot(_)) => {
                    feet += 1;
                    assert_eq!(collider.friction(), 0.4);
                }
                Some(_) => assert_eq!(collider.friction(), 1.0),
                None => {}
            }
        }
        assert_eq!(feet, NUM_LEGS);
    }

    #[test]
    fn invalid_terrain_is_refused_with_its_index() {
        let robot = RobotDescription::go2();
        let terrain = [
            TerrainCollider::flat_ground(),
            TerrainCollider::Box {
                center_m: [0.0; 3],
                half_extents_m: [1.0, -1.0, 1.0],
                yaw_rad: 0.0,
            },
        ];
        let err = Go2World::new(&robot, &SimConfig::default(), &terrain)
            .err()
            .expect("refused");
        assert!(
            matches!(err, SimError::InvalidTerrain { index: 1, .. }),
            "{err}"
        );
    }
}
