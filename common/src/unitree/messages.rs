//! The Go2 low-level messages, field for field as in Unitree's `.msg` files
//! (`unitree_go/msg/*.msg`, DDS types `unitree_go::msg::dds_::<Name>_`).
//!
//! Field names are Unitree's, so a field can be looked up in their documentation; units are
//! given on each field. Temperatures (and the battery NTC readings) are `uint8` as in
//! Unitree's SDK IDL and on the robot, where the ROS `.msg` says `int8` (same wire size).
//! Of the 20 motor slots the Go2 uses the first 12 (see [`super::joints`]).

use super::codec::{FieldVisitor, UnitreeMessage};

/// `IMUState`: the base IMU.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ImuState {
    /// Orientation quaternion (w, x, y, z) of the base in the world frame.
    pub quaternion: [f32; 4],
    /// Angular velocity in the base frame (rad/s).
    pub gyroscope: [f32; 3],
    /// Specific force in the base frame (m/s²).
    pub accelerometer: [f32; 3],
    /// Roll, pitch, yaw (rad).
    pub rpy: [f32; 3],
    /// IMU temperature (°C).
    pub temperature: u8,
}

impl UnitreeMessage for ImuState {
    const MSG_NAME: &'static str = "IMUState";
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
        v.primitive_array("quaternion", &mut self.quaternion);
        v.primitive_array("gyroscope", &mut self.gyroscope);
        v.primitive_array("accelerometer", &mut self.accelerometer);
        v.primitive_array("rpy", &mut self.rpy);
        v.primitive("temperature", &mut self.temperature);
    }
}

/// `MotorState`: one motor's measurements.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MotorState {
    /// Motor mode (0x01 = FOC servo).
    pub mode: u8,
    /// Joint position (rad).
    pub q: f32,
    /// Joint velocity (rad/s).
    pub dq: f32,
    /// Joint acceleration (rad/s²).
    pub ddq: f32,
    /// Estimated output torque (N·m).
    pub tau_est: f32,
    /// Unfiltered position (rad).
    pub q_raw: f32,
    /// Unfiltered velocity (rad/s).
    pub dq_raw: f32,
    /// Unfiltered acceleration (rad/s²).
    pub ddq_raw: f32,
    /// Motor temperature (°C).
    pub temperature: u8,
    /// Lost-frame counter.
    pub lost: u32,
    /// Reserved.
    pub reserve: [u32; 2],
}

impl UnitreeMessage for MotorState {
    const MSG_NAME: &'static str = "MotorState";
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
        v.primitive("mode", &mut self.mode);
        v.primitive("q", &mut self.q);
        v.primitive("dq", &mut self.dq);
        v.primitive("ddq", &mut self.ddq);
        v.primitive("tau_est", &mut self.tau_est);
        v.primitive("q_raw", &mut self.q_raw);
        v.primitive("dq_raw", &mut self.dq_raw);
        v.primitive("ddq_raw", &mut self.ddq_raw);
        v.primitive("temperature", &mut self.temperature);
        v.primitive("lost", &mut self.lost);
        v.primitive_array("reserve", &mut self.reserve);
    }
}

/// `BmsState`: the battery.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BmsState {
    /// Firmware version, high byte.
    pub version_high: u8,
    /// Firmware version, low byte.
    pub version_low: u8,
    /// Status flags.
    pub status: u8,
    /// State of charge (%).
    pub soc: u8,
    /// Current (mA; negative when discharging).
    pub current: i32,
    /// Charge cycles.
    pub cycle: u16,
    /// Charge-IC NTC temperatures (°C).
    pub bq_ntc: [u8; 2],
    /// MCU NTC temperatures (°C).
    pub mcu_ntc: [u8; 2],
    /// Cell voltages (mV).
    pub cell_vol: [u16; 15],
}

impl UnitreeMessage for BmsState {
    const MSG_NAME: &'static str = "BmsState";
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
        v.primitive("version_high", &mut self.version_high);
        v.primitive("version_low", &mut self.version_low);
        v.primitive("status", &mut self.status);
        v.primitive("soc", &mut self.soc);
        v.primitive("current", &mut self.current);
        v.primitive("cycle", &mut self.cycle);
        v.primitive_array("bq_ntc", &mut self.bq_ntc);
        v.primitive_array("mcu_ntc", &mut self.mcu_ntc);
        v.primitive_array("cell_vol", &mut self.cell_vol);
    }
}

/// Number of motor slots in `LowState_` and `LowCmd_`.
pub const MOTOR_SLOTS: usize = 20;
/// Length of the raw wireless-remote bytes.
pub const WIRELESS_REMOTE_LEN: usize = 40;

/// `LowState_` (topic `rt/lowstate`, 500 Hz on the robot): everything the robot measures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowState {
    /// Frame head.
    pub head: [u8; 2],
    /// Control level (0xFF = low level).
    pub level_flag: u8,
    /// Reserved.
    pub frame_reserve: u8,
    /// Serial number.
    pub sn: [u32; 2],
    /// Firmware version.
    pub version: [u32; 2],
    /// Bandwidth.
    pub bandwidth: u16,
    /// Base IMU.
    pub imu_state: ImuState,
    /// Motors; the Go2 uses slots 0–11.
    pub motor_state: [MotorState; MOTOR_SLOTS],
    /// Battery.
    pub bms_state: BmsState,
    /// Foot force sensors (raw).
    pub foot_force: [i16; 4],
    /// Estimated foot forces (raw).
    pub foot_force_est: [i16; 4],
    /// Robot clock (ms).
    pub tick: u32,
    /// Raw wireless-remote bytes (see [`super::remote`]).
    pub wireless_remote: [u8; WIRELESS_REMOTE_LEN],
    /// Status bits.
    pub bit_flag: u8,
    /// Reel ADC.
    pub adc_reel: f32,
    /// Board NTC 1 (°C).
    pub temperature_ntc1: u8,
    /// Board NTC 2 (°C).
    pub temperature_ntc2: u8,
    /// Bus voltage (V).
    pub power_v: f32,
    /// Bus current (A).
    pub power_a: f32,
    /// Fan speeds.
    pub fan_frequency: [u16; 4],
    /// Reserved.
    pub reserve: u32,
    /// Unitree CRC32 of the message packed as the C struct (see [`super::crc`]).
    pub crc: u32,
}

impl Default for LowState {
    fn default() -> Self {
        Self {
            head: [0; 2],
            level_flag: 0,
            frame_reserve: 0,
            sn: [0; 2],
            version: [0; 2],
            bandwidth: 0,
            imu_state: ImuState::default(),
            motor_state: [MotorState::default(); MOTOR_SLOTS],
            bms_state: BmsState::default(),
            foot_force: [0; 4],
            foot_force_est: [0; 4],
            tick: 0,
            wireless_remote: [0; WIRELESS_REMOTE_LEN],
            bit_flag: 0,
            adc_reel: 0.0,
            temperature_ntc1: 0,
            temperature_ntc2: 0,
            power_v: 0.0,
            power_a: 0.0,
            fan_frequency: [0; 4],
            reserve: 0,
            crc: 0,
        }
    }
}

impl UnitreeMessage for LowState {
    const MSG_NAME: &'static str = "LowState";
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
        v.primitive_array("head", &mut self.head);
        v.primitive("level_flag", &mut self.level_flag);
        v.primitive("frame_reserve", &mut self.frame_reserve);
        v.primitive_array("sn", &mut self.sn);
        v.primitive_array("version", &mut self.version);
        v.primitive("bandwidth", &mut self.bandwidth);
        v.message("imu_state", &mut self.imu_state);
        v.message_array("motor_state", &mut self.motor_state);
        v.message("bms_state", &mut self.bms_state);
        v.primitive_array("foot_force", &mut self.foot_force);
        v.primitive_array("foot_force_est", &mut self.foot_force_est);
        v.primitive("tick", &mut self.tick);
        v.primitive_array("wireless_remote", &mut self.wireless_remote);
        v.primitive("bit_flag", &mut self.bit_flag);
        v.primitive("adc_reel", &mut self.adc_reel);
        v.primitive("temperature_ntc1", &mut self.temperature_ntc1);
        v.primitive("temperature_ntc2", &mut self.temperature_ntc2);
        v.primitive("power_v", &mut self.power_v);
        v.primitive("power_a", &mut self.power_a);
        v.primitive_array("fan_frequency", &mut self.fan_frequency);
        v.primitive("reserve", &mut self.reserve);
        v.primitive("crc", &mut self.crc);
    }
}

/// `MotorCmd`: one motor's command. The driver applies
/// τ = tau + kp·(q − q_measured) + kd·(dq − dq_measured).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MotorCmd {
    /// Motor mode: [`MOTOR_MODE_SERVO`] to drive it, 0 to leave it passive.
    pub mode: u8,
    /// Target position (rad); [`POSITION_STOP_RAD`] disables the position loop.
    pub q: f32,
    /// Target velocity (rad/s); [`VELOCITY_STOP_RAD_S`] disables the velocity loop.
    pub dq: f32,
    /// Feed-forward torque (N·m).
    pub tau: f32,
    /// Position gain (N·m/rad).
    pub kp: f32,
    /// Velocity gain (N·m·s/rad).
    pub kd: f32,
    /// Reserved.
    pub reserve: [u32; 3],
}

/// `MotorCmd.mode` that enables a motor (FOC servo), as Unitree's Go2 examples set it.
pub const MOTOR_MODE_SERVO: u8 = 0x01;
/// Unitree's `PosStopF`: a target position that disables the position loop.
pub const POSITION_STOP_RAD: f32 = 2.146e9;
/// Unitree's `VelStopF`: a target velocity that disables the velocity loop.
pub const VELOCITY_STOP_RAD_S: f32 = 16000.0;

impl MotorCmd {
    /// Unitree's initial motor command: servo mode, both loops disabled, zero gains/torque.
    pub const STOPPED: MotorCmd = MotorCmd {
        mode: MOTOR_MODE_SERVO,
        q: POSITION_STOP_RAD,
        dq: VELOCITY_STOP_RAD_S,
        tau: 0.0,
        kp: 0.0,
        kd: 0.0,
        reserve: [0; 3],
    };
}

impl UnitreeMessage for MotorCmd {
    const MSG_NAME: &'static str = "MotorCmd";
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
        v.primitive("mode", &mut self.mode);
        v.primitive("q", &mut self.q);
        v.primitive("dq", &mut self.dq);
        v.primitive("tau", &mut self.tau);
        v.primitive("kp", &mut self.kp);
        v.primitive("kd", &mut self.kd);
        v.primitive_array("reserve", &mut self.reserve);
    }
}

/// `BmsCmd`: battery command.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BmsCmd {
    /// Non-zero switches the battery off.
    pub off: u8,
    /// Reserved.
    pub reserve: [u8; 3],
}

impl UnitreeMessage for BmsCmd {
    const MSG_NAME: &'static str = "BmsCmd";
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
        v.primitive("off", &mut self.off);
        v.primitive_array("reserve", &mut self.reserve);
    }
}

/// `LowCmd_` head bytes of the Go2 (Unitree's examples: 0xFE 0xEF).
pub const GO2_HEAD: [u8; 2] = [0xFE, 0xEF];
/// `level_flag` of low-level control (Unitree's `LOWLEVEL`).
pub const LOW_LEVEL_FLAG: u8 = 0xFF;

/// `LowCmd_` (topic `rt/lowcmd`): motor commands. The robot drops a command whose `crc`
/// does not match (see [`super::crc`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowCmd {
    /// Frame head ([`GO2_HEAD`]).
    pub head: [u8; 2],
    /// Control level ([`LOW_LEVEL_FLAG`]).
    pub level_flag: u8,
    /// Reserved.
    pub frame_reserve: u8,
    /// Serial number.
    pub sn: [u32; 2],
    /// Version.
    pub version: [u32; 2],
    /// Bandwidth.
    pub bandwidth: u16,
    /// Motor commands; the Go2 uses slots 0–11.
    pub motor_cmd: [MotorCmd; MOTOR_SLOTS],
    /// Battery command.
    pub bms_cmd: BmsCmd,
    /// Raw wireless-remote bytes.
    pub wireless_remote: [u8; WIRELESS_REMOTE_LEN],
    /// LED bytes.
    pub led: [u8; 12],
    /// Fan bytes.
    pub fan: [u8; 2],
    /// GPIO.
    pub gpio: u8,
    /// Reserved.
    pub reserve: u32,
    /// Unitree CRC32 of the message packed as the C struct (see [`super::crc`]).
    pub crc: u32,
}

impl Default for LowCmd {
    /// All zeros (what a DDS reader starts from); see [`LowCmd::go2_initial`] for a command
    /// to send.
    fn default() -> Self {
        Self {
            head: [0; 2],
            level_flag: 0,
            frame_reserve: 0,
            sn: [0; 2],
            version: [0; 2],
            bandwidth: 0,
            motor_cmd: [MotorCmd::default(); MOTOR_SLOTS],
            bms_cmd: BmsCmd::default(),
            wireless_remote: [0; WIRELESS_REMOTE_LEN],
            led: [0; 12],
            fan: [0; 2],
            gpio: 0,
            reserve: 0,
            crc: 0,
        }
    }
}

impl LowCmd {
    /// Unitree's Go2 low-level initial command (their `InitLowCmd`): head 0xFE 0xEF, level
    /// 0xFF, every motor [`MotorCmd::STOPPED`], CRC filled in.
    pub fn go2_initial() -> Self {
        let mut command = Self {
            head: GO2_HEAD,
            level_flag: LOW_LEVEL_FLAG,
            motor_cmd: [MotorCmd::STOPPED; MOTOR_SLOTS],
            ..Self::default()
        };
        command.update_crc();
        command
    }
}

impl UnitreeMessage for LowCmd {
    const MSG_NAME: &'static str = "LowCmd";
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
        v.primitive_array("head", &mut self.head);
        v.primitive("level_flag", &mut self.level_flag);
        v.primitive("frame_reserve", &mut self.frame_reserve);
        v.primitive_array("sn", &mut self.sn);
        v.primitive_array("version", &mut self.version);
        v.primitive("bandwidth", &mut self.bandwidth);
        v.message_array("motor_cmd", &mut self.motor_cmd);
        v.message("bms_cmd", &mut self.bms_cmd);
        v.primitive_array("wireless_remote", &mut self.wireless_remote);
        v.primitive_array("led", &mut self.led);
        v.primitive_array("fan", &mut self.fan);
        v.primitive("gpio", &mut self.gpio);
        v.primitive("reserve", &mut self.reserve);
        v.primitive("crc", &mut self.crc);
    }
}

macro_rules! cdr_methods {
    ($ty:ty) => {
        impl $ty {
            /// The CDR_LE payload (encapsulation header included) as DDS sends it.
            pub fn to_cdr(&self) -> Vec<u8> {
                super::codec::encode_cdr(self)
            }

            /// Decodes a CDR payload (encapsulation header included).
            ///
            /// # Errors
            /// [`super::CdrError`] for any short or malformed payload; never panics.
            pub fn from_cdr(payload: &[u8]) -> Result<Self, super::CdrError> {
                super::codec::decode_cdr(payload)
            }
        }
    };
}

cdr_methods!(LowState);
cdr_methods!(LowCmd);
