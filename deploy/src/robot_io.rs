//! What crosses the boundary between the controller and the robot, in joint order: the low
//! state read from it and the motor commands sent to it. The controller, the safety
//! supervisor, the Unitree bridge and the recorder all speak these; they live apart so that
//! none of them imports another for its types.

use common::layout::NUM_JOINTS;
use common::proprioception::ProprioceptiveState;

/// What the controller reads from the robot, in joint order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotLowState {
    /// Joint positions (rad).
    pub joint_pos_rad: [f32; NUM_JOINTS],
    /// Joint velocities (rad/s).
    pub joint_vel_rad_s: [f32; NUM_JOINTS],
    /// Base orientation in the world frame, (w, x, y, z) as the Go2 IMU reports it.
    pub imu_quaternion_wxyz: [f32; 4],
    /// Base angular velocity in the base frame (rad/s).
    pub imu_gyroscope_rad_s: [f32; 3],
}

impl RobotLowState {
    /// Unit gravity direction in the base frame, R(q)ᵀ·(0, 0, −1): (0, 0, −1) when level
    /// ([`common::proprioception::projected_gravity`]).
    pub fn projected_gravity(&self) -> [f32; 3] {
        common::proprioception::projected_gravity(self.imu_quaternion_wxyz)
    }

    /// What o_p is made of: the gyroscope is already in the base frame.
    pub fn proprioceptive_state(&self) -> ProprioceptiveState {
        ProprioceptiveState {
            base_ang_vel_rad_s: self.imu_gyroscope_rad_s,
            projected_gravity: self.projected_gravity(),
            joint_pos_rad: self.joint_pos_rad,
            joint_vel_rad_s: self.joint_vel_rad_s,
        }
    }
}

/// One motor's command, what `LowCmd_.motor_cmd[i]` carries: the driver applies
/// τ = torque + kp·(position − q) + kd·(velocity − q̇).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointCommand {
    /// Target position q* (rad).
    pub position_rad: f32,
    /// Target velocity (rad/s).
    pub velocity_rad_s: f32,
    /// Position gain (N·m/rad).
    pub kp_n_m_per_rad: f32,
    /// Velocity gain (N·m·s/rad).
    pub kd_n_m_s_per_rad: f32,
    /// Feed-forward torque (N·m).
    pub torque_n_m: f32,
}
