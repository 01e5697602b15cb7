//! The simulated Go2 (SPEC §7): the rapier Go2 speaking the robot's own low-level protocol on
//! the robot's keys, so deploy can be tested sim-in-the-loop over the real bus.
//!
//! - [`SimulatedGo2`] (no I/O): one [`Go2World`] stepped one 5 ms physics substep at a time
//!   with the torques of a model of the Go2's motor drivers ([`MotorDrivers`]), and the
//!   `LowState_` the robot would report after each substep.
//! - [`run`]: steps it at 200 Hz real time (sleeping to the wall clock), publishes each
//!   `LowState_` (CDR) on `[<scope>/]rt/lowstate` and applies every valid `LowCmd_` from
//!   `[<scope>/]rt/lowcmd`, as zenoh-bridge-dds would carry them for a real Go2.
//!
//! What differs from the real robot: states come at 200 Hz (the Go2 sends 500 Hz); the foot
//! force fields carry the simulated normal force in newtons (the robot's are raw sensor
//! counts); temperatures, battery, remote and serial fields are zero; the terrain is flat
//! ground; before the first command the motors are passive, as on a robot whose sport mode
//! has been released.

use crate::sim::{Go2World, RobotDescription, SimError, TerrainCollider, GRAVITY_M_S2};
use common::bus::{open_session, zenoh_error};
use common::config::{ActuatorModel, BusConfig, SimConfig};
use common::keys::RobotKeys;
use common::layout::{NUM_JOINTS, PHYSICS_DT_S};
use common::proprioception::world_to_base;
use common::unitree::{
    CdrError, CrcMismatch, LowCmd, LowState, MotorCmd, GO2_HEAD, LOW_LEVEL_FLAG, MOTOR_MODE_SERVO,
    POSITION_STOP_RAD, VELOCITY_STOP_RAD_S,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// `LowState_.tick` advance per physics step (ms): the 5 ms of [`PHYSICS_DT_S`].
pub const TICK_MS_PER_STEP: u64 = 5;

/// The Go2's motor drivers as the robot's firmware runs them: each motor applies
/// τ = kp·(q* − q) + kd·(q̇* − q̇) + τ_ff from its latest command, clamped to the torque
/// limit, and holds that command until the next one.
///
/// A motor not in servo mode ([`MOTOR_MODE_SERVO`]) is passive (τ = 0); a target position at
/// or beyond [`POSITION_STOP_RAD`] disables the position term, and a target velocity at or
/// beyond [`VELOCITY_STOP_RAD_S`] the velocity term (Unitree's `PosStopF` / `VelStopF`).
#[derive(Debug, Clone, PartialEq)]
pub struct MotorDrivers {
    commands: [MotorCmd; NUM_JOINTS],
    torque_limits_n_m: [f32; NUM_JOINTS],
}

impl MotorDrivers {
    /// Passive drivers (mode 0 on every motor) with these torque limits (joint order).
    pub fn new(torque_limits_n_m: [f32; NUM_JOINTS]) -> Self {
        Self {
            commands: [MotorCmd::default(); NUM_JOINTS],
            torque_limits_n_m,
        }
    }

    /// Takes the 12 joint commands of a `LowCmd_` (held until the next call).
    pub fn command(&mut self, commands: [MotorCmd; NUM_JOINTS]) {
        self.commands = commands;
    }

    /// The commands being held, joint order.
    pub fn commands(&self) -> &[MotorCmd; NUM_JOINTS] {
        &self.commands
    }

    /// The torques (N·m, joint order) for measured positions `joint_pos_rad` and velocities
    /// `joint_vel_rad_s`. Non-finite command terms contribute nothing.
    pub fn torques(
        &self,
        joint_pos_rad: &[f32; NUM_JOINTS],
        joint_vel_rad_s: &[f32; NUM_JOINTS],
    ) -> [f32; NUM_JOINTS] {
        std::array::from_fn(|joint| {
            let command = &self.commands[joint];
            if command.mode != MOTOR_MODE_SERVO {
                return 0.0;
            }
            let mut torque = 0.0;
            if command.q.abs() < POSITION_STOP_RAD {
                torque += command.kp * (command.q - joint_pos_rad[joint]);
            }
            if command.dq.abs() < VELOCITY_STOP_RAD_S {
                torque += command.kd * (command.dq - joint_vel_rad_s[joint]);
            }
            torque += command.tau;
            let limit = self.torque_limits_n_m[joint];
            if torque.is_finite() {
                torque.clamp(-limit, limit)
            } else {
                0.0
            }
        })
    }
}

/// Why a `LowCmd_` payload was not applied.
#[derive(Debug, thiserror::Error)]
pub enum LowCmdRefused {
    /// The payload is not a `LowCmd_` (short, malformed, wrong encapsulation).
    #[error("malformed LowCmd_: {0}")]
    Malformed(#[from] CdrError),
    /// The CRC does not match the message (the robot drops such commands).
    #[error("LowCmd_ CRC mismatch: {0}")]
    BadCrc(#[from] CrcMismatch),
}

/// Counts of what the simulated robot received and did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimRobotCounters {
    /// Physics substeps taken (= `LowState_` messages produced).
    pub steps: u64,
    /// `LowCmd_` messages applied.
    pub low_cmd_applied: u64,
    /// `LowCmd_` refused for a bad CRC.
    pub low_cmd_bad_crc: u64,
    /// `LowCmd_` refused as malformed.
    pub low_cmd_malformed: u64,
    /// Real-time loop iterations that started more than one period late (the schedule was
    /// restarted from the wall clock then).
    pub overruns: u64,
}

/// The Go2 in simulation, without I/O (see the module docs).
pub struct SimulatedGo2 {
    world: Go2World,
    drivers: MotorDrivers,
    low_state: LowState,
    previous_base_lin_vel_world_m_s: [f32; 3],
    previous_joint_vel_rad_s: [f32; NUM_JOINTS],
    counters: SimRobotCounters,
}

impl SimulatedGo2 {
    /// The robot standing at its home pose on flat ground, motors passive. `sim` gives the
    /// physics settings (solver iterations, friction); its actuator model is replaced by
    /// explicit torques, since the motor drivers compute them.
    ///
    /// # Errors
    /// [`SimError`] when the world cannot be built.
    pub fn new(robot: &RobotDescription, sim: &SimConfig) -> Result<Self, SimError> {
        let config = SimConfig {
            actuator: ActuatorModel::ExplicitTorque,
            ..sim.clone()
        };
        let world = Go2World::new(robot, &config, &[TerrainCollider::flat_ground()])?;
        let mut robot_sim = Self {
            drivers: MotorDrivers::new(robot.torque_limits_n_m()),
            world,
            low_state: LowState {
                head: GO2_HEAD,
                level_flag: LOW_LEVEL_FLAG,
                ..LowState::default()
            },
            previous_base_lin_vel_world_m_s: [0.0; 3],
            previous_joint_vel_rad_s: [0.0; NUM_JOINTS],
            counters: SimRobotCounters::default(),
        };
        let pose = robot.default_joint_pos_rad();
        robot_sim.reset([0.0, 0.0, robot.standing_height_m(&pose)], &pose);
        Ok(robot_sim)
    }

    /// Puts the base at `base_position_m` (level, yaw 0) with joints at `joint_pos_rad`, at
    /// rest; the motors become passive and the `LowState_` is refreshed (tick unchanged).
    pub fn reset(&mut self, base_position_m: [f32; 3], joint_pos_rad: &[f32; NUM_JOINTS]) {
        self.world.reset(base_position_m, 0.0, joint_pos_rad);
        self.drivers.command([MotorCmd::default(); NUM_JOINTS]);
        self.previous_base_lin_vel_world_m_s = [0.0; 3];
        self.previous_joint_vel_rad_s = [0.0; NUM_JOINTS];
        self.refresh_low_state();
    }

    /// Decodes a `LowCmd_` payload, checks its CRC and hands its joint commands to the motor
    /// drivers. A refused payload changes nothing (the drivers keep the previous command)
    /// and is counted.
    ///
    /// # Errors
    /// [`LowCmdRefused`] for a malformed payload or a CRC mismatch.
    pub fn receive_low_cmd(&mut self, payload: &[u8]) -> Result<(), LowCmdRefused> {
        let command = match LowCmd::from_cdr(payload) {
            Ok(command) => command,
            Err(error) => {
                self.counters.low_cmd_malformed += 1;
                return Err(error.into());
            }
        };
        if let Err(error) = command.verify_crc() {
            self.counters.low_cmd_bad_crc += 1;
            return Err(error.into());
        }
        self.drivers.command(command.joint_motor_commands());
        self.counters.low_cmd_applied += 1;
        Ok(())
    }

    /// One 5 ms physics substep with the motor drivers' torques from the current state, then
    /// the new `LowState_` (tick + 5 ms).
    pub fn step(&mut self) {
        let state = self.world.state();
        let torques = self
            .drivers
            .torques(&state.joint_pos_rad, &state.joint_vel_rad_s);
        self.previous_base_lin_vel_world_m_s = state.base_lin_vel_world_m_s;
        self.previous_joint_vel_rad_s = state.joint_vel_rad_s;
        self.world.step_physics_with_torques(&torques);
        self.counters.steps += 1;
        // The robot's millisecond clock, wrapping like the Go2's u32.
        self.low_state.tick = (self.counters.steps.wrapping_mul(TICK_MS_PER_STEP)) as u32;
        self.refresh_low_state();
    }

    /// Fills the `LowState_` from the world's state and updates its CRC.
    fn refresh_low_state(&mut self) {
        let state = self.world.state();
        let [x, y, z, w] = state.base_orientation_xyzw;
        let orientation_wxyz = [w, x, y, z];
        let dt = PHYSICS_DT_S;
        let acceleration_world: [f32; 3] = std::array::from_fn(|i| {
            (state.base_lin_vel_world_m_s[i] - self.previous_base_lin_vel_world_m_s[i]) / dt
        });
        // An accelerometer measures specific force: acceleration minus gravity (0, 0, −g).
        let specific_force_world = [
            acceleration_world[0],
            acceleration_world[1],
            acceleration_world[2] + GRAVITY_M_S2,
        ];
        let imu = &mut self.low_state.imu_state;
        imu.quaternion = orientation_wxyz;
        imu.gyroscope = world_to_base(orientation_wxyz, state.base_ang_vel_world_rad_s);
        imu.accelerometer = world_to_base(orientation_wxyz, specific_force_world);
        imu.rpy = roll_pitch_yaw(&orientation_wxyz);
        self.low_state.set_joint_measurements(
            &state.joint_pos_rad,
            &state.joint_vel_rad_s,
            &state.joint_torque_n_m,
        );
        for (joint, entry) in common::unitree::GO2_JOINT_MOTORS.iter().enumerate() {
            let ddq = (state.joint_vel_rad_s[joint] - self.previous_joint_vel_rad_s[joint]) / dt;
            let motor = &mut self.low_state.motor_state[entry.motor_index];
            motor.ddq = ddq;
            motor.ddq_raw = ddq;
        }
        // Legs in Unitree order (FR, FL, RR, RL); the normal (world z) force in newtons.
        let foot_force: [i16; 4] = state
            .foot_contact_force_world_n
            .map(|force| force[2].round().clamp(0.0, f32::from(i16::MAX)) as i16);
        self.low_state.foot_force = foot_force;
        self.low_state.foot_force_est = foot_force;
        self.low_state.update_crc();
    }

    /// The latest `LowState_`, CRC filled in.
    pub fn low_state(&self) -> &LowState {
        &self.low_state
    }

    /// The simulated world (ground truth for tests).
    pub fn world(&self) -> &Go2World {
        &self.world
    }

    /// The motor drivers.
    pub fn drivers(&self) -> &MotorDrivers {
        &self.drivers
    }

    /// What was received and done so far.
    pub fn counters(&self) -> SimRobotCounters {
        self.counters
    }
}

/// Roll, pitch, yaw (rad; intrinsic Z-Y-X, as the Go2's `rpy`) of a quaternion (w, x, y, z).
fn roll_pitch_yaw(q_wxyz: &[f32; 4]) -> [f32; 3] {
    let [w, x, y, z] = *q_wxyz;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// How to run the simulated Go2 on the bus.
#[derive(Debug, Clone)]
pub struct SimRobotOptions {
    /// The Zenoh session (peer mode, endpoints, scouting).
    pub bus: BusConfig,
    /// The robot's keys (`[<scope>/]rt/lowstate`, `[<scope>/]rt/lowcmd`).
    pub keys: RobotKeys,
    /// Physics settings and robot file (the actuator model is always explicit torques).
    pub sim: SimConfig,
    /// Stop after this long (s); `None` runs until `stop` is set.
    pub duration_s: Option<f64>,
    /// Set to end the run (Ctrl-C handler, tests).
    pub stop: Arc<AtomicBool>,
}

impl SimRobotOptions {
    /// Default physics, no time limit, on `bus` with `keys`.
    pub fn new(bus: BusConfig, keys: RobotKeys) -> Self {
        Self {
            bus,
            keys,
            sim: SimConfig::default(),
            duration_s: None,
            stop: Arc::new(AtomicBool::new(false)),
        }
    }
}

/// Logs the first refused command of a run and then every 1000th (a stream of bad commands
/// must not flood the log).
fn log_refused(counters: &SimRobotCounters, error: &LowCmdRefused) {
    let refused = counters.low_cmd_bad_crc + counters.low_cmd_malformed;
    if refused == 1 || refused.is_multiple_of(1000) {
        tracing::warn!(%error, refused, "refused a LowCmd_");
    }
}

/// Runs the simulated Go2 at 200 Hz real time until `duration_s` passes or `stop` is set
/// (see the module docs); returns the counters.
///
/// # Errors
/// When the robot description, the world or the Zenoh session cannot be set up, or a
/// publication fails.
pub fn run(options: SimRobotOptions) -> anyhow::Result<SimRobotCounters> {
    let robot = RobotDescription::from_config(&options.sim)?;
    let mut sim_robot = SimulatedGo2::new(&robot, &options.sim)?;
    let session = open_session(&options.bus, &[])?;
    let low_state_key = options.keys.low_state();
    let low_cmd_key = options.keys.low_cmd();
    let publisher = session
        .declare_publisher(low_state_key.clone())
        .express(true)
        .wait()
        .map_err(zenoh_error)?;
    let low_cmd = session
        .declare_subscriber(low_cmd_key.clone())
        .wait()
        .map_err(zenoh_error)?;
    tracing::info!(
        low_state = %low_state_key,
        low_cmd = %low_cmd_key,
        "simulated Go2 running at 200 Hz"
    );
    let period = Duration::from_secs_f32(PHYSICS_DT_S);
    let start = Instant::now();
    let mut next_step = start;
    loop {
        if options.stop.load(Ordering::Relaxed)
            || options
                .duration_s
                .is_some_and(|limit| start.elapsed().as_secs_f64() >= limit)
        {
            break;
        }
        while let Ok(Some(sample)) = low_cmd.try_recv() {
            if let Err(error) = sim_robot.receive_low_cmd(&sample.payload().to_bytes()) {
                log_refused(&sim_robot.counters(), &error);
            }
        }
        sim_robot.step();
        publisher
            .put(sim_robot.low_state().to_cdr())
            .wait()
            .map_err(zenoh_error)?;
        next_step += period;
        let now = Instant::now();
        if next_step > now {
            std::thread::sleep(next_step - now);
        } else if now - next_step > period {
            sim_robot.counters.overruns += 1;
            next_step = now;
        }
    }
    let counters = sim_robot.counters();
    tracing::info!(?counters, "simulated Go2 stopped");
    Ok(counters)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::pd_torques;
    use crate::sim::PdGains;
    use common::layout::SUBSTEPS_PER_POLICY_STEP;

    fn servo(q: f32, dq: f32, kp: f32, kd: f32, tau: f32) -> MotorCmd {
        MotorCmd {
            mode: MOTOR_MODE_SERVO,
            q,
            dq,
            tau,
            kp,
            kd,
            reserve: [0; 3],
        }
    }

    #[test]
    fn motor_driver_law_by_hand() {
        let mut drivers = MotorDrivers::new([23.7; NUM_JOINTS]);
        let q = [0.1; NUM_JOINTS];
        let dq = [2.0; NUM_JOINTS];
        assert_eq!(
            drivers.torques(&q, &dq),
            [0.0; NUM_JOINTS],
            "passive at start"
        );
        let mut commands = [MotorCmd::default(); NUM_JOINTS];
        commands[0] = servo(0.6, 1.0, 20.0, 0.5, 1.5); // 20·0.5 + 0.5·(−1) + 1.5 = 11
        commands[1] = servo(5.0, 0.0, 20.0, 0.5, 0.0); // 97 → clamped 23.7
        commands[2] = servo(POSITION_STOP_RAD, 0.0, 20.0, 1.0, 0.0); // damping: −2
        commands[3] = servo(POSITION_STOP_RAD, VELOCITY_STOP_RAD_S, 0.0, 0.0, 0.7); // ff only
        commands[4] = servo(f32::NAN, 0.0, 20.0, 0.5, 0.0); // NaN target: velocity term only, −1
        commands[5] = MotorCmd {
            mode: 0,
            ..servo(0.6, 0.0, 20.0, 0.5, 3.0)
        };
        drivers.command(commands);
        let torques = drivers.torques(&q, &dq);
        assert!((torques[0] - 11.0).abs() < 1e-5, "{}", torques[0]);
        assert_eq!(torques[1], 23.7);
        assert!((torques[2] + 2.0).abs() < 1e-6);
        assert!((torques[3] - 0.7).abs() < 1e-6);
        assert!((torques[4] + 1.0).abs() < 1e-6);
        assert_eq!(torques[5], 0.0, "not in servo mode: passive");
    }

    /// Four substeps with the drivers' PD (kp 20, kd 0.5, targets held) are the world's own
    /// policy step: the explicit-torque path adds nothing and loses nothing.
    #[test]
    fn driver_substeps_equal_the_world_pd_step() {
        let robot = RobotDescription::go2();
        let pose = robot.default_joint_pos_rad();
        let targets: [f32; NUM_JOINTS] = std::array::from_fn(|j| pose[j] + 0.05 * j as f32);
        let mut reference = Go2World::new(
            &robot,
            &SimConfig::default(),
            &[TerrainCollider::flat_ground()],
        )
        .expect("world");
        let height = robot.standing_height_m(&pose);
        reference.reset([0.0, 0.0, height], 0.0, &pose);
        let mut sim_robot = SimulatedGo2::new(&robot, &SimConfig::default()).expect("robot");
        let command = LowCmd {
            motor_cmd: std::array::from_fn(|slot| {
                if slot < NUM_JOINTS {
                    servo(targets[slot], 0.0, 20.0, 0.5, 0.0)
                } else {
                    MotorCmd::STOPPED
                }
            }),
            ..LowCmd::go2_initial()
        };
        let mut command = command;
        command.update_crc();
        sim_robot
            .receive_low_cmd(&command.to_cdr())
            .expect("valid command");
        for _ in 0..25 {
            reference.step(&targets);
            for _ in 0..SUBSTEPS_PER_POLICY_STEP {
                sim_robot.step();
            }
            let (expected, actual) = (reference.state(), sim_robot.world().state());
            for j in 0..NUM_JOINTS {
                assert!(
                    (expected.joint_pos_rad[j] - actual.joint_pos_rad[j]).abs() < 1e-5,
                    "joint {j}: {} vs {}",
                    expected.joint_pos_rad[j],
                    actual.joint_pos_rad[j]
                );
            }
            let torques = pd_torques(
                &PdGains::uniform(20.0, 0.5),
                &robot.torque_limits_n_m(),
                &targets,
                &sim_robot.world().state().joint_pos_rad,
                &sim_robot.world().state().joint_vel_rad_s,
            );
            assert_eq!(
                sim_robot.drivers().torques(
                    &sim_robot.world().state().joint_pos_rad,
                    &sim_robot.world().state().joint_vel_rad_s
                ),
                torques
            );
        }
    }

    /// Held at the default pose, the robot stands, and its `LowState_` says so: level IMU in
    /// Unitree's (w, x, y, z) order, 1 g upward specific force, the weight on the feet, the
    /// joints in their slots, a 5 ms tick and a valid CRC, through the CDR round trip.
    #[test]
    fn standing_low_state_reads_as_the_robot_would_report_it() {
        let robot = RobotDescription::go2();
        let pose = robot.default_joint_pos_rad();
        let mut sim_robot = SimulatedGo2::new(&robot, &SimConfig::default()).expect("robot");
        let mut command = LowCmd::go2_initial();
        command.set_joint_motor_commands(&pose.map(|q| servo(q, 0.0, 40.0, 1.0, 0.0)));
        command.update_crc();
        sim_robot.receive_low_cmd(&command.to_cdr()).expect("valid");
        for _ in 0..400 {
            sim_robot.step();
        }
        let state = LowState::from_cdr(&sim_robot.low_state().to_cdr()).expect("decode");
        assert_eq!(state.verify_crc(), Ok(()));
        assert_eq!(state.tick, 2000);
        let [w, x, y, z] = state.imu_state.quaternion;
        assert!(w > 0.999 && x.abs() < 0.02 && y.abs() < 0.03 && z.abs() < 0.02);
        let [ax, ay, az] = state.imu_state.accelerometer;
        assert!((az - GRAVITY_M_S2).abs() < 0.5 && ax.abs() < 0.5 && ay.abs() < 0.5);
        assert!(state.imu_state.gyroscope.iter().all(|g| g.abs() < 0.05));
        let weight_n = robot.total_mass_kg() * GRAVITY_M_S2;
        let on_feet: f32 = state.foot_force.iter().map(|&f| f32::from(f)).sum();
        assert!(
            (on_feet - weight_n).abs() < 0.1 * weight_n,
            "{on_feet} N on the feet, weight {weight_n} N"
        );
        let measured = state.joint_positions_rad();
        for j in 0..NUM_JOINTS {
            // The stance load sags the joints under this PD (the calves most).
            assert!(
                (measured[j] - pose[j]).abs() < 0.2,
                "joint {j}: {} vs {}",
                measured[j],
                pose[j]
            );
            assert_eq!(state.motor_state[j].mode, MOTOR_MODE_SERVO);
        }
        assert!(sim_robot.world().state().base_position_m[2] > 0.2);
    }

    #[test]
    fn bad_crc_and_malformed_commands_are_refused_and_counted() {
        let robot = RobotDescription::go2();
        let mut sim_robot = SimulatedGo2::new(&robot, &SimConfig::default()).expect("robot");
        let mut command = LowCmd::go2_initial();
        command.set_joint_motor_commands(&[servo(0.5, 0.0, 20.0, 0.5, 0.0); NUM_JOINTS]);
        command.update_crc();
        let mut tampered = command;
        tampered.motor_cmd[0].kp = 200.0;
        assert!(matches!(
            sim_robot.receive_low_cmd(&tampered.to_cdr()),
            Err(LowCmdRefused::BadCrc(_))
        ));
        let payload = command.to_cdr();
        for bad in [&payload[..10], &[][..], &payload[..payload.len() - 1]] {
            assert!(matches!(
                sim_robot.receive_low_cmd(bad),
                Err(LowCmdRefused::Malformed(_))
            ));
        }
        assert_eq!(sim_robot.drivers().commands()[0], MotorCmd::default());
        sim_robot.receive_low_cmd(&payload).expect("valid");
        assert_eq!(sim_robot.drivers().commands()[0].kp, 20.0);
        let counters = sim_robot.counters();
        assert_eq!(
            (
                counters.low_cmd_applied,
                counters.low_cmd_bad_crc,
                counters.low_cmd_malformed
            ),
            (1, 1, 3)
        );
    }

    #[test]
    fn imu_frames_by_hand() {
        // Yawed 90° (counter-clockwise about z): world +x is base −y.
        let half = std::f32::consts::FRAC_PI_4;
        let q = [half.cos(), 0.0, 0.0, half.sin()];
        let v = world_to_base(q, [1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-6 && (v[1] + 1.0).abs() < 1e-6 && v[2].abs() < 1e-6);
        let [roll, pitch, yaw] = roll_pitch_yaw(&q);
        assert!(roll.abs() < 1e-6 && pitch.abs() < 1e-6);
        assert!((yaw - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        // Pitched nose-down by 0.3 rad (positive pitch about y): gravity leans forward.
        let q = [(0.15f32).cos(), 0.0, (0.15f32).sin(), 0.0];
        let g = world_to_base(q, [0.0, 0.0, -1.0]);
        assert!((g[0] - 0.3f32.sin()).abs() < 1e-6, "{g:?}");
        assert!((roll_pitch_yaw(&q)[1] - 0.3).abs() < 1e-6);
    }
}
