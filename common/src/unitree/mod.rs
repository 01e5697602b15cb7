//! The Go2's low-level DDS messages (`rt/lowstate` from the robot, `rt/lowcmd` to it) exactly
//! as the robot puts them on the wire: XCDR1 codec, Unitree's CRC32, the joint ↔ motor table
//! and the wireless remote. Shared by deploy (which drives a robot) and the simulated Go2 of
//! `actor_worker` (which is one). No I/O: the bus links hand payloads in and out.

pub mod codec;
pub mod crc;
pub mod joints;
pub mod messages;
pub mod remote;

#[cfg(test)]
mod tests;

pub use codec::{
    decode_cdr, encode_cdr, encode_cdr_into, ros2msg_definition, CdrError, UnitreeMessage,
};
pub use crc::{unitree_crc32, CrcMismatch};
pub use joints::{JointMotor, GO2_JOINT_MOTORS};
pub use messages::{
    BmsCmd, BmsState, ImuState, LowCmd, LowState, MotorCmd, MotorState, GO2_HEAD, LOW_LEVEL_FLAG,
    MOTOR_MODE_SERVO, MOTOR_SLOTS, POSITION_STOP_RAD, VELOCITY_STOP_RAD_S, WIRELESS_REMOTE_LEN,
};
pub use remote::{RemoteButton, WirelessRemote};
