//! Building a [`super::Go2World`]'s rapier world from data: the terrain as fixed colliders,
//! and the robot of a [`RobotDescription`] as a multibody (reduced-coordinate) articulation,
//! a free-floating base and 12 revolute joints, each link with its mass properties and its
//! colliders tagged with the part they belong to ([`ContactSlot`]).

use super::contacts::ContactSlot;
use super::description::{
    rotation_from_rpy, JointDescription, LinkDescription, RobotDescription, ShapeDescription,
};
use super::terrain::TerrainCollider;
use super::SimError;
use common::layout::NUM_JOINTS;
use rapier3d::prelude::*;

/// Collision group of the robot's colliders.
const ROBOT_GROUP: Group = Group::GROUP_1;
/// Collision group of the terrain.
const TERRAIN_GROUP: Group = Group::GROUP_2;

/// The groups of a robot collider, or of a query that should see the terrain only: robot
/// colliders meet terrain and never each other, as in legged_gym.
pub(super) fn robot_groups() -> InteractionGroups {
    InteractionGroups::new(ROBOT_GROUP, TERRAIN_GROUP, InteractionTestMode::And)
}

/// The joint-space handles of one actuated joint.
#[derive(Debug, Clone, Copy)]
pub(super) struct JointSlot {
    /// Multibody handle of the joint (for motor settings).
    pub handle: MultibodyJointHandle,
    /// Link index of the child body inside the multibody.
    pub link_id: usize,
    /// Index of the joint's degree of freedom in the generalized coordinates.
    pub dof: usize,
    /// The child link's rigid body.
    pub child: RigidBodyHandle,
    /// The parent link's rigid body.
    pub parent: RigidBodyHandle,
    /// Rotation axis in the child frame.
    pub axis_child: Vector,
    /// Position range [lower, upper] (rad).
    pub range_rad: [f32; 2],
}

/// The robot as inserted into a world.
#[derive(Debug, Clone, Copy)]
pub(super) struct Articulation {
    /// The multibody holding every link.
    pub multibody: MultibodyIndex,
    /// The floating base.
    pub base: RigidBodyHandle,
    /// Every robot body: base first, then the 12 joint children in Unitree order.
    pub bodies: [RigidBodyHandle; NUM_JOINTS + 1],
    /// The 12 actuated joints, Unitree order.
    pub joints: [JointSlot; NUM_JOINTS],
}

/// Inserts `terrain` as fixed colliders (friction 1, coefficients multiply, no restitution).
///
/// # Errors
/// [`SimError::InvalidTerrain`] for a piece that cannot be built, with its index.
pub(super) fn insert_terrain(
    physics: &mut PhysicsWorld,
    terrain: &[TerrainCollider],
) -> Result<(), SimError> {
    let terrain_groups =
        InteractionGroups::new(TERRAIN_GROUP, ROBOT_GROUP, InteractionTestMode::And);
    let ground = physics.insert_body(RigidBodyBuilder::fixed());
    for (index, piece) in terrain.iter().enumerate() {
        let collider = piece
            .to_collider_builder(index)?
            .collision_groups(terrain_groups)
            .friction(1.0)
            .friction_combine_rule(CoefficientCombineRule::Multiply)
            .restitution(0.0);
        physics
            .colliders
            .insert_with_parent(collider, ground, &mut physics.bodies);
    }
    Ok(())
}

/// Inserts `robot` with its base at `base_pose` and every joint at zero, links touching
/// terrain with `friction`; self-contacts off.
///
/// # Errors
/// [`SimError::InvalidDescription`] when the joints do not form one 12-joint tree.
pub(super) fn insert_robot(
    physics: &mut PhysicsWorld,
    robot: &RobotDescription,
    base_pose: Pose,
    friction: f32,
) -> Result<Articulation, SimError> {
    let base = insert_link(physics, &robot.base, base_pose, None, friction);
    let mut bodies = [base; NUM_JOINTS + 1];
    let mut pending = Vec::with_capacity(NUM_JOINTS);
    for (leg_index, leg) in robot.legs.iter().enumerate() {
        let mut parent = base;
        let mut parent_pose = base_pose;
        for (joint_index, joint) in leg.joints().into_iter().enumerate() {
            let origin = joint_origin(joint);
            let child_pose = parent_pose * origin;
            let child = insert_link(physics, &joint.link, child_pose, Some(leg_index), friction);
            let axis_child = Vector::from_array(joint.axis).normalize();
            let frame_rotation = GenericJoint::complete_ang_frame(axis_child);
            let data = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(origin * Pose::from_rotation(frame_rotation))
                .local_frame2(Pose::from_rotation(frame_rotation))
                .limits(JointAxis::AngX, joint.range_rad)
                .contacts_enabled(false)
                .build();
            let handle = physics
                .multibody_joints
                .insert(parent, child, data, true)
                .ok_or_else(|| {
                    SimError::InvalidDescription(format!("joint {} closes a loop", joint.name))
                })?;
            let slot = leg_index * 3 + joint_index;
            bodies[slot + 1] = child;
            pending.push((handle, child, parent, axis_child, joint.range_rad));
            parent = child;
            parent_pose = child_pose;
        }
    }

    let mut joints = Vec::with_capacity(NUM_JOINTS);
    let mut multibody = None;
    for (handle, child, parent, axis_child, range_rad) in pending {
        let link = physics
            .multibody_joints
            .rigid_body_link(child)
            .copied()
            .ok_or_else(|| {
                SimError::InvalidDescription(
                    "a leg link is not part of the articulation".to_owned(),
                )
            })?;
        multibody = Some(link.multibody);
        let dof = physics
            .multibody_joints
            .get_multibody(link.multibody)
            .and_then(|mb| mb.link(link.id))
            .map(|l| l.assembly_id())
            .ok_or_else(|| SimError::InvalidDescription("articulation link missing".to_owned()))?;
        joints.push(JointSlot {
            handle,
            link_id: link.id,
            dof,
            child,
            parent,
            axis_child,
            range_rad,
        });
    }
    let multibody =
        multibody.ok_or_else(|| SimError::InvalidDescription("robot without joints".to_owned()))?;
    let joints: [JointSlot; NUM_JOINTS] = joints
        .try_into()
        .map_err(|_| SimError::InvalidDescription("expected 12 joints".to_owned()))?;
    if let Some(mb) = physics.multibody_joints.get_multibody_mut(multibody) {
        mb.set_self_contacts_enabled(false);
    }
    Ok(Articulation {
        multibody,
        base,
        bodies,
        joints,
    })
}

/// Mass properties from a mass (kg), a centre of mass in the body frame (m) and the inertia
/// about it, `[ixx, iyy, izz, ixy, ixz, iyz]` (kg·m², body frame).
pub(super) fn mass_properties(
    mass_kg: f32,
    com_m: [f32; 3],
    inertia_kg_m2: [f32; 6],
) -> MassProperties {
    let [ixx, iyy, izz, ixy, ixz, iyz] = inertia_kg_m2;
    let inertia = Matrix::from_cols(
        Vector::new(ixx, ixy, ixz),
        Vector::new(ixy, iyy, iyz),
        Vector::new(ixz, iyz, izz),
    );
    MassProperties::with_inertia_matrix(Vector::from_array(com_m), mass_kg, inertia)
}

/// The joint frame in the parent link frame.
fn joint_origin(joint: &JointDescription) -> Pose {
    Pose::from_parts(
        Vector::from_array(joint.origin_m),
        rotation_from_rpy(joint.origin_rpy_rad),
    )
}

/// Inserts one link body with its mass properties and colliders.
fn insert_link(
    physics: &mut PhysicsWorld,
    link: &LinkDescription,
    pose: Pose,
    leg: Option<usize>,
    friction: f32,
) -> RigidBodyHandle {
    let body = RigidBodyBuilder::dynamic()
        .pose(pose)
        .additional_mass_properties(mass_properties(
            link.mass_kg,
            link.com_m,
            link.inertia_kg_m2,
        ))
        .can_sleep(false);
    let handle = physics.insert_body(body);
    let groups = robot_groups();
    for collider in &link.colliders {
        let rotation = rotation_from_rpy(collider.rpy_rad);
        let position = Vector::from_array(collider.position_m);
        let builder = match collider.shape {
            ShapeDescription::Box {
                half_extents_m: [hx, hy, hz],
            } => ColliderBuilder::cuboid(hx, hy, hz),
            ShapeDescription::Sphere { radius_m } => ColliderBuilder::ball(radius_m),
            ShapeDescription::Cylinder {
                radius_m,
                half_length_m,
            } => ColliderBuilder::cylinder(half_length_m, radius_m),
            ShapeDescription::Capsule { a_m, b_m, radius_m } => {
                ColliderBuilder::capsule_from_endpoints(
                    Vector::from_array(a_m),
                    Vector::from_array(b_m),
                    radius_m,
                )
            }
        };
        // rapier's cylinders run along y, the description's along z.
        let shape_rotation = match collider.shape {
            ShapeDescription::Cylinder { .. } => {
                rotation * Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2)
            }
            _ => rotation,
        };
        let slot = ContactSlot::new(collider.part, leg);
        let builder = builder
            .position(Pose::from_parts(position, shape_rotation))
            .density(0.0)
            .collision_groups(groups)
            .friction(friction)
            .friction_combine_rule(CoefficientCombineRule::Multiply)
            .restitution(0.0)
            .user_data(slot.user_data());
        physics
            .colliders
            .insert_with_parent(builder, handle, &mut physics.bodies);
    }
    handle
}
