//! Unitree's CRC32 over a message packed as its C struct.
//!
//! The robot checks `LowCmd_.crc` (and fills `LowState_.crc`) with Unitree's `crc32_core`:
//! the message is laid out as the C struct of the SDK (natural alignment: each field at a
//! multiple of its size, each struct at a multiple of its widest field, little-endian), read
//! as 32-bit little-endian words, and every word but the last (the `crc` field itself) is fed
//! most-significant bit first into a CRC with polynomial 0x04C11DB7, initial value
//! 0xFFFFFFFF, no reflection and no final XOR. Feeding a word MSB-first is feeding its
//! big-endian bytes, so this is CRC-32/MPEG-2 over the byte-swapped words; it is computed
//! here a byte at a time from a table.
//!
//! The C layouts differ from the CDR layout (CDR aligns fields, not structs), so the packing
//! is written out below with its offsets.

use super::messages::{LowCmd, LowState, MotorCmd, MotorState, MOTOR_SLOTS};

/// Generator polynomial (MSB-first form).
pub const CRC32_POLYNOMIAL: u32 = 0x04C1_1DB7;
/// Initial register value.
pub const CRC32_INITIAL: u32 = 0xFFFF_FFFF;

/// Size of the C struct `LowCmd_` (bytes); the CRC covers the first 202 of its 203 words.
pub const LOW_CMD_C_SIZE: usize = 812;
/// Size of the C struct `LowState_` (bytes).
pub const LOW_STATE_C_SIZE: usize = 1180;
/// Size of the C struct `MotorCmd_`: mode (1) + 3 padding + 5 × f32 + 3 × u32.
pub const MOTOR_CMD_C_SIZE: usize = 36;
/// Size of the C struct `MotorState_`: mode (1) + 3 padding + 7 × f32 + temperature (1) +
/// 3 padding + lost (u32) + 2 × u32.
pub const MOTOR_STATE_C_SIZE: usize = 48;

/// Byte offsets of the C struct `LowCmd_` (sizeof 812, alignment 4).
pub mod low_cmd_offsets {
    /// `uint8 head[2]`.
    pub const HEAD: usize = 0;
    /// `uint8 level_flag`.
    pub const LEVEL_FLAG: usize = 2;
    /// `uint8 frame_reserve`.
    pub const FRAME_RESERVE: usize = 3;
    /// `uint32 sn[2]`.
    pub const SN: usize = 4;
    /// `uint32 version[2]`.
    pub const VERSION: usize = 12;
    /// `uint16 bandwidth`, followed by 2 bytes of padding.
    pub const BANDWIDTH: usize = 20;
    /// `MotorCmd_ motor_cmd[20]`, 36 bytes each.
    pub const MOTOR_CMD: usize = 24;
    /// `BmsCmd_ bms_cmd`: off (1 byte), then 3 reserved bytes.
    pub const BMS_CMD: usize = 744;
    /// `uint8 wireless_remote[40]`.
    pub const WIRELESS_REMOTE: usize = 748;
    /// `uint8 led[12]`.
    pub const LED: usize = 788;
    /// `uint8 fan[2]`.
    pub const FAN: usize = 800;
    /// `uint8 gpio`, followed by 1 byte of padding.
    pub const GPIO: usize = 802;
    /// `uint32 reserve`.
    pub const RESERVE: usize = 804;
    /// `uint32 crc` (the last word, not covered by the CRC).
    pub const CRC: usize = 808;
}

/// Byte offsets of the C struct `LowState_` (sizeof 1180, alignment 4).
pub mod low_state_offsets {
    /// `uint8 head[2]`.
    pub const HEAD: usize = 0;
    /// `uint8 level_flag`.
    pub const LEVEL_FLAG: usize = 2;
    /// `uint8 frame_reserve`.
    pub const FRAME_RESERVE: usize = 3;
    /// `uint32 sn[2]`.
    pub const SN: usize = 4;
    /// `uint32 version[2]`.
    pub const VERSION: usize = 12;
    /// `uint16 bandwidth`, followed by 2 bytes of padding.
    pub const BANDWIDTH: usize = 20;
    /// `IMUState_ imu_state` (56): quaternion +0, gyroscope +16, accelerometer +28, rpy +40,
    /// temperature +52, 3 bytes of padding.
    pub const IMU_STATE: usize = 24;
    /// `MotorState_ motor_state[20]`, 48 bytes each.
    pub const MOTOR_STATE: usize = 80;
    /// `BmsState_ bms_state` (44): version_high +0, version_low +1, status +2, soc +3,
    /// current +4, cycle +8, bq_ntc +10, mcu_ntc +12, cell_vol +14.
    pub const BMS_STATE: usize = 1040;
    /// `int16 foot_force[4]`.
    pub const FOOT_FORCE: usize = 1084;
    /// `int16 foot_force_est[4]`.
    pub const FOOT_FORCE_EST: usize = 1092;
    /// `uint32 tick`.
    pub const TICK: usize = 1100;
    /// `uint8 wireless_remote[40]`.
    pub const WIRELESS_REMOTE: usize = 1104;
    /// `uint8 bit_flag`, followed by 3 bytes of padding.
    pub const BIT_FLAG: usize = 1144;
    /// `float adc_reel`.
    pub const ADC_REEL: usize = 1148;
    /// `uint8 temperature_ntc1`.
    pub const TEMPERATURE_NTC1: usize = 1152;
    /// `uint8 temperature_ntc2`, followed by 2 bytes of padding.
    pub const TEMPERATURE_NTC2: usize = 1153;
    /// `float power_v`.
    pub const POWER_V: usize = 1156;
    /// `float power_a`.
    pub const POWER_A: usize = 1160;
    /// `uint16 fan_frequency[4]`.
    pub const FAN_FREQUENCY: usize = 1164;
    /// `uint32 reserve`.
    pub const RESERVE: usize = 1172;
    /// `uint32 crc`.
    pub const CRC: usize = 1176;
}

const fn crc_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut byte = 0;
    while byte < 256 {
        let mut register = (byte as u32) << 24;
        let mut bit = 0;
        while bit < 8 {
            register = if register & 0x8000_0000 != 0 {
                (register << 1) ^ CRC32_POLYNOMIAL
            } else {
                register << 1
            };
            bit += 1;
        }
        table[byte] = register;
        byte += 1;
    }
    table
}

const CRC_TABLE: [u32; 256] = crc_table();

/// CRC-32/MPEG-2 (MSB-first, polynomial 0x04C11DB7, no reflection, no final XOR) of
/// `bytes`, continuing from `register`.
pub fn crc32_msb_first_update(mut register: u32, bytes: &[u8]) -> u32 {
    for &byte in bytes {
        let index = ((register >> 24) ^ u32::from(byte)) as usize;
        register = (register << 8) ^ CRC_TABLE[index];
    }
    register
}

/// Unitree's `crc32_core` over the C-struct bytes `packed`: every complete little-endian
/// 32-bit word but the last, each fed MSB-first.
pub fn unitree_crc32(packed: &[u8]) -> u32 {
    let words = packed.len() / 4;
    let covered = words.saturating_sub(1);
    packed
        .chunks_exact(4)
        .take(covered)
        .fold(CRC32_INITIAL, |register, word| {
            crc32_msb_first_update(register, &[word[3], word[2], word[1], word[0]])
        })
}

/// Little-endian writes into a fixed C-struct image.
struct CImage<const N: usize> {
    bytes: [u8; N],
}

impl<const N: usize> CImage<N> {
    fn new() -> Self {
        Self { bytes: [0; N] }
    }
    fn put(&mut self, offset: usize, value: &[u8]) {
        self.bytes[offset..offset + value.len()].copy_from_slice(value);
    }
    fn put_u32s(&mut self, offset: usize, values: &[u32]) {
        for (i, value) in values.iter().enumerate() {
            self.put(offset + 4 * i, &value.to_le_bytes());
        }
    }
    fn put_f32s(&mut self, offset: usize, values: &[f32]) {
        for (i, value) in values.iter().enumerate() {
            self.put(offset + 4 * i, &value.to_le_bytes());
        }
    }
    fn put_u16s(&mut self, offset: usize, values: &[u16]) {
        for (i, value) in values.iter().enumerate() {
            self.put(offset + 2 * i, &value.to_le_bytes());
        }
    }
}

fn pack_motor_cmd(image: &mut CImage<LOW_CMD_C_SIZE>, at: usize, motor: &MotorCmd) {
    image.put(at, &[motor.mode]);
    image.put_f32s(at + 4, &[motor.q, motor.dq, motor.tau, motor.kp, motor.kd]);
    image.put_u32s(at + 24, &motor.reserve);
}

/// `command` packed as the SDK's C struct `LowCmd_` (see [`low_cmd_offsets`]).
pub fn pack_low_cmd_c_struct(command: &LowCmd) -> [u8; LOW_CMD_C_SIZE] {
    use low_cmd_offsets as at;
    let mut image = CImage::<LOW_CMD_C_SIZE>::new();
    image.put(at::HEAD, &command.head);
    image.put(at::LEVEL_FLAG, &[command.level_flag]);
    image.put(at::FRAME_RESERVE, &[command.frame_reserve]);
    image.put_u32s(at::SN, &command.sn);
    image.put_u32s(at::VERSION, &command.version);
    image.put_u16s(at::BANDWIDTH, &[command.bandwidth]);
    for (slot, motor) in command.motor_cmd.iter().enumerate() {
        pack_motor_cmd(&mut image, at::MOTOR_CMD + slot * MOTOR_CMD_C_SIZE, motor);
    }
    image.put(at::BMS_CMD, &[command.bms_cmd.off]);
    image.put(at::BMS_CMD + 1, &command.bms_cmd.reserve);
    image.put(at::WIRELESS_REMOTE, &command.wireless_remote);
    image.put(at::LED, &command.led);
    image.put(at::FAN, &command.fan);
    image.put(at::GPIO, &[command.gpio]);
    image.put_u32s(at::RESERVE, &[command.reserve, command.crc]);
    image.bytes
}

fn pack_motor_state(image: &mut CImage<LOW_STATE_C_SIZE>, at: usize, motor: &MotorState) {
    image.put(at, &[motor.mode]);
    image.put_f32s(
        at + 4,
        &[
            motor.q,
            motor.dq,
            motor.ddq,
            motor.tau_est,
            motor.q_raw,
            motor.dq_raw,
            motor.ddq_raw,
        ],
    );
    image.put(at + 32, &[motor.temperature]);
    image.put_u32s(at + 36, &[motor.lost, motor.reserve[0], motor.reserve[1]]);
}

/// `state` packed as the SDK's C struct `LowState_` (see [`low_state_offsets`]).
pub fn pack_low_state_c_struct(state: &LowState) -> [u8; LOW_STATE_C_SIZE] {
    use low_state_offsets as at;
    let mut image = CImage::<LOW_STATE_C_SIZE>::new();
    image.put(at::HEAD, &state.head);
    image.put(at::LEVEL_FLAG, &[state.level_flag]);
    image.put(at::FRAME_RESERVE, &[state.frame_reserve]);
    image.put_u32s(at::SN, &state.sn);
    image.put_u32s(at::VERSION, &state.version);
    image.put_u16s(at::BANDWIDTH, &[state.bandwidth]);
    let imu = &state.imu_state;
    image.put_f32s(at::IMU_STATE, &imu.quaternion);
    image.put_f32s(at::IMU_STATE + 16, &imu.gyroscope);
    image.put_f32s(at::IMU_STATE + 28, &imu.accelerometer);
    image.put_f32s(at::IMU_STATE + 40, &imu.rpy);
    image.put(at::IMU_STATE + 52, &[imu.temperature]);
    for (slot, motor) in state.motor_state.iter().enumerate().take(MOTOR_SLOTS) {
        pack_motor_state(
            &mut image,
            at::MOTOR_STATE + slot * MOTOR_STATE_C_SIZE,
            motor,
        );
    }
    let bms = &state.bms_state;
    image.put(
        at::BMS_STATE,
        &[bms.version_high, bms.version_low, bms.status, bms.soc],
    );
    image.put(at::BMS_STATE + 4, &bms.current.to_le_bytes());
    image.put_u16s(at::BMS_STATE + 8, &[bms.cycle]);
    image.put(at::BMS_STATE + 10, &bms.bq_ntc);
    image.put(at::BMS_STATE + 12, &bms.mcu_ntc);
    image.put_u16s(at::BMS_STATE + 14, &bms.cell_vol);
    for (i, force) in state
        .foot_force
        .iter()
        .chain(&state.foot_force_est)
        .enumerate()
    {
        image.put(at::FOOT_FORCE + 2 * i, &force.to_le_bytes());
    }
    image.put_u32s(at::TICK, &[state.tick]);
    image.put(at::WIRELESS_REMOTE, &state.wireless_remote);
    image.put(at::BIT_FLAG, &[state.bit_flag]);
    image.put_f32s(at::ADC_REEL, &[state.adc_reel]);
    image.put(
        at::TEMPERATURE_NTC1,
        &[state.temperature_ntc1, state.temperature_ntc2],
    );
    image.put_f32s(at::POWER_V, &[state.power_v, state.power_a]);
    image.put_u16s(at::FAN_FREQUENCY, &state.fan_frequency);
    image.put_u32s(at::RESERVE, &[state.reserve, state.crc]);
    image.bytes
}

/// A received message's `crc` disagrees with its contents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("crc mismatch: message carries {carried:#010x}, contents give {computed:#010x}")]
pub struct CrcMismatch {
    /// The `crc` field as received.
    pub carried: u32,
    /// The CRC of the contents.
    pub computed: u32,
}

macro_rules! crc_methods {
    ($ty:ty, $pack:ident) => {
        impl $ty {
            /// Unitree's CRC32 of this message (its `crc` field excluded).
            pub fn compute_crc(&self) -> u32 {
                unitree_crc32(&$pack(self))
            }

            /// Sets `crc` to [`Self::compute_crc`]; call after the last change, before sending.
            pub fn update_crc(&mut self) {
                self.crc = self.compute_crc();
            }

            /// Checks `crc` as the receiving side does.
            ///
            /// # Errors
            /// [`CrcMismatch`] with both values.
            pub fn verify_crc(&self) -> Result<(), CrcMismatch> {
                let computed = self.compute_crc();
                if computed == self.crc {
                    Ok(())
                } else {
                    Err(CrcMismatch {
                        carried: self.crc,
                        computed,
                    })
                }
            }
        }
    };
}

crc_methods!(LowCmd, pack_low_cmd_c_struct);
crc_methods!(LowState, pack_low_state_c_struct);
