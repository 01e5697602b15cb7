//! What one world reports after a policy step: the contract between the physics
//! (`sim`) and the environment layer (`env`: observations and rewards).

use common::layout::{NUM_JOINTS, NUM_LEGS};

/// Body parts whose collisions the estimator predicts, in [`common::layout::COLLISION_NAMES`]
/// order: head, base, FR/FL/RR/RL hip.
pub const BODY_PARTS: usize = 6;
/// Leg parts whose contacts eq. 8 counts, per leg: foot, thigh, calf.
pub const LEG_PARTS: usize = 3;

/// The measured state of one robot, in SI units. World frame is z-up, x forward at reset.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotState {
    /// Base (trunk) origin in the world (m).
    pub base_position_m: [f32; 3],
    /// Base orientation, world-from-base unit quaternion (x, y, z, w).
    pub base_orientation_xyzw: [f32; 4],
    /// Base linear velocity in the world frame (m/s).
    pub base_lin_vel_world_m_s: [f32; 3],
    /// Base angular velocity in the world frame (rad/s).
    pub base_ang_vel_world_rad_s: [f32; 3],
    /// Joint positions (rad), Unitree order.
    pub joint_pos_rad: [f32; NUM_JOINTS],
    /// Joint velocities (rad/s), Unitree order.
    pub joint_vel_rad_s: [f32; NUM_JOINTS],
    /// Joint torques applied in the last substep (N·m), after clamping.
    pub joint_torque_n_m: [f32; NUM_JOINTS],
    /// Contact force on each foot, world frame (N), legs in Unitree order.
    pub foot_contact_force_world_n: [[f32; 3]; NUM_LEGS],
    /// Velocity of each foot centre, world frame (m/s).
    pub foot_velocity_world_m_s: [[f32; 3]; NUM_LEGS],
    /// Contact flags per leg part (foot, thigh, calf) for eq. 8.
    pub leg_part_contacts: [[bool; LEG_PARTS]; NUM_LEGS],
    /// Contact force on head, base and the 4 hips, world frame (N), for eq. 9.
    pub body_contact_force_world_n: [[f32; 3]; BODY_PARTS],
    /// Collision states c of head, base and the 4 hips (the estimator's targets).
    pub body_collisions: [bool; BODY_PARTS],
    /// External push force on the base, world frame (N), and its point in the base frame (m).
    pub external_force_world_n: [f32; 3],
    /// Point of the external push in the base frame (m).
    pub external_force_point_base_m: [f32; 3],
}

impl RobotState {
    /// The base's yaw (rad) from its world-from-base quaternion.
    pub fn yaw_rad(&self) -> f32 {
        let [x, y, z, w] = self.base_orientation_xyzw;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}
