//! Which Go2 motor slot drives which joint, and the conversions between the wire messages
//! and the controller's joint-order types.
//!
//! Unitree numbers the motors FR_0, FR_1, FR_2, FL_0, … RL_2 (leg, then hip/thigh/calf): the
//! project's joint order ([`common::layout::JOINT_NAMES`]) is the same, so the table is the
//! identity; it is written out so that a robot with another numbering changes one table.

use super::messages::{LowCmd, LowState, MotorCmd, MOTOR_MODE_SERVO, MOTOR_SLOTS};
use crate::controller::{JointCommand, RobotLowState};
use common::layout::NUM_JOINTS;

/// One row of the joint ↔ motor table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JointMotor {
    /// Joint name as in [`common::layout::JOINT_NAMES`].
    pub joint_name: &'static str,
    /// Unitree's motor name (leg and 0 = hip, 1 = thigh, 2 = calf).
    pub unitree_name: &'static str,
    /// Slot in `LowState_.motor_state` / `LowCmd_.motor_cmd`.
    pub motor_index: usize,
}

/// Motor slot of each joint, in the project's joint order.
pub const GO2_JOINT_MOTORS: [JointMotor; NUM_JOINTS] = [
    JointMotor {
        joint_name: "FR_hip",
        unitree_name: "FR_0",
        motor_index: 0,
    },
    JointMotor {
        joint_name: "FR_thigh",
        unitree_name: "FR_1",
        motor_index: 1,
    },
    JointMotor {
        joint_name: "FR_calf",
        unitree_name: "FR_2",
        motor_index: 2,
    },
    JointMotor {
        joint_name: "FL_hip",
        unitree_name: "FL_0",
        motor_index: 3,
    },
    JointMotor {
        joint_name: "FL_thigh",
        unitree_name: "FL_1",
        motor_index: 4,
    },
    JointMotor {
        joint_name: "FL_calf",
        unitree_name: "FL_2",
        motor_index: 5,
    },
    JointMotor {
        joint_name: "RR_hip",
        unitree_name: "RR_0",
        motor_index: 6,
    },
    JointMotor {
        joint_name: "RR_thigh",
        unitree_name: "RR_1",
        motor_index: 7,
    },
    JointMotor {
        joint_name: "RR_calf",
        unitree_name: "RR_2",
        motor_index: 8,
    },
    JointMotor {
        joint_name: "RL_hip",
        unitree_name: "RL_0",
        motor_index: 9,
    },
    JointMotor {
        joint_name: "RL_thigh",
        unitree_name: "RL_1",
        motor_index: 10,
    },
    JointMotor {
        joint_name: "RL_calf",
        unitree_name: "RL_2",
        motor_index: 11,
    },
];

// The table must address distinct, existing slots.
const _: () = {
    let mut seen = [false; MOTOR_SLOTS];
    let mut joint = 0;
    while joint < NUM_JOINTS {
        let slot = GO2_JOINT_MOTORS[joint].motor_index;
        assert!(
            slot < MOTOR_SLOTS && !seen[slot],
            "motor slots must be distinct and < 20"
        );
        seen[slot] = true;
        joint += 1;
    }
};

impl LowState {
    /// What the controller reads: joint positions and velocities in joint order, the IMU
    /// quaternion (w, x, y, z) and gyroscope (base frame).
    pub fn to_robot_low_state(&self) -> RobotLowState {
        let mut state = RobotLowState {
            joint_pos_rad: [0.0; NUM_JOINTS],
            joint_vel_rad_s: [0.0; NUM_JOINTS],
            imu_quaternion_wxyz: self.imu_state.quaternion,
            imu_gyroscope_rad_s: self.imu_state.gyroscope,
        };
        for (joint, entry) in GO2_JOINT_MOTORS.iter().enumerate() {
            let motor = &self.motor_state[entry.motor_index];
            state.joint_pos_rad[joint] = motor.q;
            state.joint_vel_rad_s[joint] = motor.dq;
        }
        state
    }

    /// Writes `state` into the matching fields (the simulated robot's side): joint
    /// positions and velocities into their motor slots (servo mode), the IMU quaternion and
    /// gyroscope. Other fields are left as they are.
    pub fn set_robot_low_state(&mut self, state: &RobotLowState) {
        self.imu_state.quaternion = state.imu_quaternion_wxyz;
        self.imu_state.gyroscope = state.imu_gyroscope_rad_s;
        for (joint, entry) in GO2_JOINT_MOTORS.iter().enumerate() {
            let motor = &mut self.motor_state[entry.motor_index];
            motor.mode = MOTOR_MODE_SERVO;
            motor.q = state.joint_pos_rad[joint];
            motor.dq = state.joint_vel_rad_s[joint];
        }
    }
}

impl LowCmd {
    /// Writes one command per joint into its motor slot (servo mode); other slots keep
    /// what they hold. Call [`LowCmd::update_crc`] afterwards.
    pub fn set_joint_commands(&mut self, joints: &[JointCommand; NUM_JOINTS]) {
        for (command, entry) in joints.iter().zip(&GO2_JOINT_MOTORS) {
            self.motor_cmd[entry.motor_index] = MotorCmd {
                mode: MOTOR_MODE_SERVO,
                q: command.position_rad,
                dq: command.velocity_rad_s,
                tau: command.torque_n_m,
                kp: command.kp_n_m_per_rad,
                kd: command.kd_n_m_s_per_rad,
                reserve: [0; 3],
            };
        }
    }

    /// A complete Go2 command: [`LowCmd::go2_initial`] with `joints` in their slots and the
    /// CRC filled in — ready for `rt/lowcmd`.
    pub fn from_joint_commands(joints: &[JointCommand; NUM_JOINTS]) -> Self {
        let mut command = Self::go2_initial();
        command.set_joint_commands(joints);
        command.update_crc();
        command
    }

    /// The joint commands of the Go2's 12 slots, in joint order (the simulated robot's side).
    pub fn joint_commands(&self) -> [JointCommand; NUM_JOINTS] {
        GO2_JOINT_MOTORS.map(|entry| {
            let motor = &self.motor_cmd[entry.motor_index];
            JointCommand {
                position_rad: motor.q,
                velocity_rad_s: motor.dq,
                kp_n_m_per_rad: motor.kp,
                kd_n_m_s_per_rad: motor.kd,
                torque_n_m: motor.tau,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::layout::{JOINT_NAMES, LEG_NAMES};

    #[test]
    fn table_follows_layout_and_unitree_numbering() {
        for (joint, entry) in GO2_JOINT_MOTORS.iter().enumerate() {
            assert_eq!(entry.joint_name, JOINT_NAMES[joint]);
            // Unitree: leg l, part p (0 hip, 1 thigh, 2 calf) is motor 3l + p.
            let leg = LEG_NAMES
                .iter()
                .position(|l| entry.unitree_name.starts_with(l));
            let part: usize = entry.unitree_name[3..].parse().expect("part digit");
            assert_eq!(
                leg.map(|l| 3 * l + part),
                Some(entry.motor_index),
                "{entry:?}"
            );
        }
    }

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
        assert_eq!(
            message.motor_state[12].q, 0.0,
            "unused slots stay untouched"
        );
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
}
