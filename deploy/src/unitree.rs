//! The Go2's low-level messages ([`common::unitree`], re-exported here) and their conversions
//! to and from the controller's joint-order types.
//!
//! The codec lives in `common` because the simulated Go2 of `actor_worker` speaks it too; the
//! conversions to [`RobotLowState`], [`JointCommand`] and [`VelocityCommand`] are deploy's, as
//! extension traits on the shared message types.

pub use common::unitree::*;

use crate::controller::VelocityCommand;
use crate::robot_io::{JointCommand, RobotLowState};
use common::layout::NUM_JOINTS;

/// Deploy's view of a `LowState_`.
pub trait LowStateExt {
    /// What the controller reads: joint positions and velocities in joint order, the IMU
    /// quaternion (w, x, y, z) and gyroscope (base frame).
    fn to_robot_low_state(&self) -> RobotLowState;
    /// Writes `state` into the matching fields (joints in servo mode, zero output torque; the
    /// IMU quaternion and gyroscope). Other fields are left as they are.
    fn set_robot_low_state(&mut self, state: &RobotLowState);
}

impl LowStateExt for LowState {
    fn to_robot_low_state(&self) -> RobotLowState {
        RobotLowState {
            joint_pos_rad: self.joint_positions_rad(),
            joint_vel_rad_s: self.joint_velocities_rad_s(),
            imu_quaternion_wxyz: self.imu_state.quaternion,
            imu_gyroscope_rad_s: self.imu_state.gyroscope,
        }
    }

    fn set_robot_low_state(&mut self, state: &RobotLowState) {
        self.imu_state.quaternion = state.imu_quaternion_wxyz;
        self.imu_state.gyroscope = state.imu_gyroscope_rad_s;
        self.set_joint_measurements(
            &state.joint_pos_rad,
            &state.joint_vel_rad_s,
            &[0.0; NUM_JOINTS],
        );
    }
}

/// Deploy's view of a `LowCmd_`.
pub trait LowCmdExt: Sized {
    /// Writes one command per joint into its motor slot (servo mode); other slots keep what
    /// they hold. Call [`LowCmd::update_crc`] afterwards.
    fn set_joint_commands(&mut self, joints: &[JointCommand; NUM_JOINTS]);
    /// A complete Go2 command: [`LowCmd::go2_initial`] with `joints` in their slots and the
    /// CRC filled in — ready for `rt/lowcmd`.
    fn from_joint_commands(joints: &[JointCommand; NUM_JOINTS]) -> Self;
    /// The joint commands of the Go2's 12 slots, in joint order.
    fn joint_commands(&self) -> [JointCommand; NUM_JOINTS];
}

impl LowCmdExt for LowCmd {
    fn set_joint_commands(&mut self, joints: &[JointCommand; NUM_JOINTS]) {
        self.set_joint_motor_commands(&joints.map(|command| MotorCmd {
            mode: MOTOR_MODE_SERVO,
            q: command.position_rad,
            dq: command.velocity_rad_s,
            tau: command.torque_n_m,
            kp: command.kp_n_m_per_rad,
            kd: command.kd_n_m_s_per_rad,
            reserve: [0; 3],
        }));
    }

    fn from_joint_commands(joints: &[JointCommand; NUM_JOINTS]) -> Self {
        let mut command = Self::go2_initial();
        command.set_joint_commands(joints);
        command.update_crc();
        command
    }

    fn joint_commands(&self) -> [JointCommand; NUM_JOINTS] {
        self.joint_motor_commands().map(|motor| JointCommand {
            position_rad: motor.q,
            velocity_rad_s: motor.dq,
            kp_n_m_per_rad: motor.kp,
            kd_n_m_s_per_rad: motor.kd,
            torque_n_m: motor.tau,
        })
    }
}

/// The wireless remote as a velocity-command source.
pub trait WirelessRemoteExt {
    /// The velocity command of Unitree's convention: left stick forward → +v_x, left stick
    /// left → +v_y, right stick left → +ω_z (counter-clockwise), each scaled by `max` and
    /// zero inside `dead_zone` (fraction of full deflection).
    fn velocity_command(&self, max: &VelocityCommand, dead_zone: f32) -> VelocityCommand;
}

impl WirelessRemoteExt for WirelessRemote {
    fn velocity_command(&self, max: &VelocityCommand, dead_zone: f32) -> VelocityCommand {
        let shape = |value: f32| if value.abs() < dead_zone { 0.0 } else { value };
        VelocityCommand {
            lin_vel_x_m_s: shape(self.left_stick_y) * max.lin_vel_x_m_s,
            lin_vel_y_m_s: -shape(self.left_stick_x) * max.lin_vel_y_m_s,
            ang_vel_z_rad_s: -shape(self.right_stick_x) * max.ang_vel_z_rad_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_round_trip_through_the_slots() {
        let state = RobotLowState {
            joint_pos_rad: std::array::from_fn(|j| j as f32 * 0.1),
            joint_vel_rad_s: std::array::from_fn(|j| -(j as f32)),
            imu_quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            imu_gyroscope_rad_s: [0.1, 0.2, 0.3],
        };
        let mut message = LowState::default();
        message.set_robot_low_state(&state);
        assert_eq!(message.motor_state[7].q, 0.7);
        assert_eq!(message.to_robot_low_state(), state);

        let joints: [JointCommand; NUM_JOINTS] = std::array::from_fn(|j| JointCommand {
            position_rad: j as f32,
            velocity_rad_s: 0.0,
            kp_n_m_per_rad: 20.0,
            kd_n_m_s_per_rad: 0.5,
            torque_n_m: 0.0,
        });
        let command = LowCmd::from_joint_commands(&joints);
        assert_eq!(command.joint_commands(), joints);
        assert_eq!(command.motor_cmd[5].q, 5.0);
        assert_eq!(command.motor_cmd[15], MotorCmd::STOPPED);
        assert!(command.verify_crc().is_ok());
    }

    #[test]
    fn remote_sticks_give_unitree_convention_commands() {
        let remote = WirelessRemote {
            buttons: 0,
            left_stick_x: 0.5,
            left_stick_y: 1.0,
            right_stick_x: -0.25,
            right_stick_y: 0.0,
            left_trigger: 1.0,
        };
        let max = VelocityCommand {
            lin_vel_x_m_s: 1.0,
            lin_vel_y_m_s: 0.5,
            ang_vel_z_rad_s: 1.0,
        };
        assert_eq!(
            remote.velocity_command(&max, 0.05),
            VelocityCommand {
                lin_vel_x_m_s: 1.0,
                lin_vel_y_m_s: -0.25,
                ang_vel_z_rad_s: 0.25
            }
        );
        let centred = WirelessRemote {
            left_stick_y: 0.01,
            ..remote
        }
        .velocity_command(&max, 0.05);
        assert_eq!(centred.lin_vel_x_m_s, 0.0);
    }
}
