//! Which Go2 motor slot drives which joint, and joint-order access to the wire messages
//! (the project's joint order is [`crate::layout::JOINT_NAMES`]).
//!
//! Unitree numbers the motors FR_0, FR_1, FR_2, FL_0, … RL_2 (leg, then hip/thigh/calf): the
//! project's joint order ([`crate::layout::JOINT_NAMES`]) is the same, so the table is the
//! identity; it is written out so that a robot with another numbering changes one table.

use super::messages::{LowCmd, LowState, MotorCmd, MOTOR_MODE_SERVO, MOTOR_SLOTS};
use crate::layout::NUM_JOINTS;

/// One row of the joint ↔ motor table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JointMotor {
    /// Joint name as in [`crate::layout::JOINT_NAMES`].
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
    /// Joint positions q (rad) in joint order, read from their motor slots.
    pub fn joint_positions_rad(&self) -> [f32; NUM_JOINTS] {
        GO2_JOINT_MOTORS.map(|entry| self.motor_state[entry.motor_index].q)
    }

    /// Joint velocities q̇ (rad/s) in joint order.
    pub fn joint_velocities_rad_s(&self) -> [f32; NUM_JOINTS] {
        GO2_JOINT_MOTORS.map(|entry| self.motor_state[entry.motor_index].dq)
    }

    /// Writes measured joint positions, velocities and output torques (joint order) into
    /// their motor slots, in servo mode (the robot's side). Other slots and fields are left
    /// as they are.
    pub fn set_joint_measurements(
        &mut self,
        joint_pos_rad: &[f32; NUM_JOINTS],
        joint_vel_rad_s: &[f32; NUM_JOINTS],
        joint_torque_n_m: &[f32; NUM_JOINTS],
    ) {
        for (joint, entry) in GO2_JOINT_MOTORS.iter().enumerate() {
            let motor = &mut self.motor_state[entry.motor_index];
            motor.mode = MOTOR_MODE_SERVO;
            motor.q = joint_pos_rad[joint];
            motor.dq = joint_vel_rad_s[joint];
            motor.tau_est = joint_torque_n_m[joint];
            motor.q_raw = joint_pos_rad[joint];
            motor.dq_raw = joint_vel_rad_s[joint];
        }
    }
}

impl LowCmd {
    /// Writes one motor command per joint (joint order) into its slot; other slots keep
    /// what they hold. Call [`LowCmd::update_crc`] afterwards.
    pub fn set_joint_motor_commands(&mut self, commands: &[MotorCmd; NUM_JOINTS]) {
        for (command, entry) in commands.iter().zip(&GO2_JOINT_MOTORS) {
            self.motor_cmd[entry.motor_index] = *command;
        }
    }

    /// The motor commands of the Go2's 12 joints, in joint order (the robot's side).
    pub fn joint_motor_commands(&self) -> [MotorCmd; NUM_JOINTS] {
        GO2_JOINT_MOTORS.map(|entry| self.motor_cmd[entry.motor_index])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::{JOINT_NAMES, LEG_NAMES};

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
    fn joint_order_accessors_round_trip_through_the_slots() {
        let q: [f32; NUM_JOINTS] = std::array::from_fn(|j| j as f32 * 0.1);
        let dq: [f32; NUM_JOINTS] = std::array::from_fn(|j| -(j as f32));
        let tau: [f32; NUM_JOINTS] = std::array::from_fn(|j| 2.0 * j as f32);
        let mut message = LowState::default();
        message.set_joint_measurements(&q, &dq, &tau);
        assert_eq!(message.motor_state[7].q, 0.7);
        assert_eq!(message.motor_state[7].tau_est, 14.0);
        assert_eq!(message.motor_state[7].mode, MOTOR_MODE_SERVO);
        assert_eq!(
            message.motor_state[12].q, 0.0,
            "unused slots stay untouched"
        );
        assert_eq!(message.joint_positions_rad(), q);
        assert_eq!(message.joint_velocities_rad_s(), dq);

        let commands: [MotorCmd; NUM_JOINTS] = std::array::from_fn(|j| MotorCmd {
            mode: MOTOR_MODE_SERVO,
            q: j as f32,
            dq: 0.0,
            tau: 0.5,
            kp: 20.0,
            kd: 0.5,
            reserve: [0; 3],
        });
        let mut command = LowCmd::go2_initial();
        command.set_joint_motor_commands(&commands);
        command.update_crc();
        assert_eq!(command.joint_motor_commands(), commands);
        assert_eq!(command.motor_cmd[5].q, 5.0);
        assert_eq!(command.motor_cmd[15], MotorCmd::STOPPED);
        assert!(command.verify_crc().is_ok());
    }
}
