//! Simulation and environment settings for the rollout workers (SPEC §2).

use super::ConfigError;
use serde::{Deserialize, Serialize};

/// Which terrain the environments are built on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainPreset {
    /// Flat ground (the flat-walking preset, SPEC §9).
    Flat,
    /// The crawl-space mix of Table II with its curriculum.
    CrawlMix,
}

/// How joint PD torques are applied (issue 3 measures both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActuatorModel {
    /// τ = Kp(q* − q) − Kd·q̇ computed every substep and applied as a joint force, clamped to
    /// the torque limits (what legged_gym does).
    ExplicitTorque,
    /// rapier's force-based joint motor: an implicit PD solved with the constraints.
    ImplicitMotor,
}

/// Simulation, command and episode settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Robot description file (TOML, see `actor_worker/robots/go2.toml`); empty means the
    /// embedded Go2. Default empty.
    pub robot_file: String,
    /// Terrain. Default `flat`.
    pub terrain: TerrainPreset,
    /// Actuator model. Default `explicit_torque`.
    pub actuator: ActuatorModel,
    /// PD stiffness Kp (N·m/rad). Default 20.
    pub kp_n_m_per_rad: f32,
    /// PD damping Kd (N·m·s/rad). Default 0.5.
    pub kd_n_m_s_per_rad: f32,
    /// Solver iterations of the physics pipeline. Default 1 (the multibody Go2 is stable
    /// with one; each extra iteration costs about as much as the first).
    pub solver_iterations: usize,
    /// Friction coefficient of the robot's colliders against terrain (terrain friction is 1
    /// and coefficients multiply, so this is the effective one; Table III randomizes the
    /// feet's in 0.4–1.0). Default 1.0 (legged_gym).
    pub contact_friction: f32,
    /// Episode length (s). Default 20.
    pub episode_length_s: f32,
    /// Commands are resampled this often within an episode (s). Default 10.
    pub command_resample_s: f32,
    /// Range of the forward command v_x (m/s). Default [−1, 1].
    pub command_lin_vel_x_m_s: [f32; 2],
    /// Range of the lateral command v_y (m/s). Default [−0.5, 0.5].
    pub command_lin_vel_y_m_s: [f32; 2],
    /// Range of the yaw-rate command ω_z (rad/s). Default [−1, 1].
    pub command_ang_vel_z_rad_s: [f32; 2],
    /// Fraction of environments given a zero command (teaches standing). Default 0.1.
    pub zero_command_fraction: f32,
    /// Sampled planar commands slower than this are set to zero (legged_gym zeroes small
    /// commands so that "walk very slowly" is not a separate, ill-posed task) (m/s).
    /// Default 0.1.
    pub command_min_lin_vel_m_s: f32,
    /// Terminate when the trunk touches the ground (flat preset, SPEC §9). Default true.
    pub terminate_on_trunk_contact: bool,
    /// At reset each joint starts at its default position plus uniform noise of ±this (rad),
    /// clamped to its range. Default 0.1.
    pub reset_joint_pos_noise_rad: f32,
    /// Terminate when |roll| or |pitch| exceeds this (rad). Default 1.0.
    pub terminate_tilt_rad: f32,
    /// Terminate when the base is lower than this above the terrain under it (m): the Go2
    /// trunk's half height is 0.057 m, so below 0.08 m it is lying on the ground or has
    /// fallen off or through the terrain. Crawling in a 0.22 m tunnel keeps it near 0.12 m.
    /// Default 0.08.
    pub terminate_base_height_m: f32,
    /// Step worlds on this many threads (1 = the calling thread). Default 1.
    pub threads: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            robot_file: String::new(),
            terrain: TerrainPreset::Flat,
            actuator: ActuatorModel::ExplicitTorque,
            kp_n_m_per_rad: 20.0,
            kd_n_m_s_per_rad: 0.5,
            solver_iterations: 1,
            contact_friction: 1.0,
            episode_length_s: 20.0,
            command_resample_s: 10.0,
            command_lin_vel_x_m_s: [-1.0, 1.0],
            command_lin_vel_y_m_s: [-0.5, 0.5],
            command_ang_vel_z_rad_s: [-1.0, 1.0],
            zero_command_fraction: 0.1,
            command_min_lin_vel_m_s: 0.1,
            terminate_on_trunk_contact: true,
            reset_joint_pos_noise_rad: 0.1,
            terminate_tilt_rad: 1.0,
            terminate_base_height_m: 0.08,
            threads: 1,
        }
    }
}

impl SimConfig {
    /// Range checks.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, reason: &str| {
            Err(ConfigError::OutOfRange {
                key: format!("sim.{key}"),
                reason: reason.to_owned(),
            })
        };
        if self.episode_length_s.is_nan() || self.episode_length_s <= 0.0 {
            return bad("episode_length_s", "must be positive");
        }
        for (key, range) in [
            ("command_lin_vel_x_m_s", self.command_lin_vel_x_m_s),
            ("command_lin_vel_y_m_s", self.command_lin_vel_y_m_s),
            ("command_ang_vel_z_rad_s", self.command_ang_vel_z_rad_s),
        ] {
            if range[0].is_nan() || range[1].is_nan() || range[0] > range[1] {
                return bad(key, "lower bound above upper bound");
            }
        }
        if !self.contact_friction.is_finite() || self.contact_friction < 0.0 {
            return bad("contact_friction", "must be finite and non-negative");
        }
        if !(0.0..=1.0).contains(&self.zero_command_fraction) {
            return bad("zero_command_fraction", "must lie in [0, 1]");
        }
        if self.command_resample_s.is_nan() || self.command_resample_s <= 0.0 {
            return bad("command_resample_s", "must be positive");
        }
        if self.command_min_lin_vel_m_s.is_nan() || self.command_min_lin_vel_m_s < 0.0 {
            return bad("command_min_lin_vel_m_s", "must be non-negative");
        }
        if self.reset_joint_pos_noise_rad.is_nan() || self.reset_joint_pos_noise_rad < 0.0 {
            return bad("reset_joint_pos_noise_rad", "must be non-negative");
        }
        if self.terminate_tilt_rad.is_nan() || self.terminate_tilt_rad <= 0.0 {
            return bad("terminate_tilt_rad", "must be positive");
        }
        if self.solver_iterations == 0 || self.threads == 0 {
            return bad(
                "solver_iterations",
                "solver iterations and threads must be at least 1",
            );
        }
        Ok(())
    }
}
