//! The Go2's low-level DDS messages (`rt/lowstate` in, `rt/lowcmd` out) exactly as the robot
//! puts them on the wire: XCDR1 codec, Unitree's CRC32, the joint ↔ motor table and the
//! wireless remote. No I/O: the bus link hands payloads in and out.

pub mod codec;
pub mod crc;
pub mod joints;
pub mod messages;
pub mod remote;

#[cfg(test)]
mod tests;

pub use codec::{decode_cdr, encode_cdr, encode_cdr_into, CdrError, UnitreeMessage};
pub use crc::{unitree_crc32, CrcMismatch};
pub use joints::{JointMotor, GO2_JOINT_MOTORS};
pub use messages::{
    BmsCmd, BmsState, ImuState, LowCmd, LowState, MotorCmd, MotorState, MOTOR_SLOTS,
};
pub use remote::{RemoteButton, WirelessRemote};
