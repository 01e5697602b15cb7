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

/// Most curriculum levels a configuration may ask for (the episode statistics count episodes
/// per level in fixed arrays).
pub const MAX_CURRICULUM_LEVELS: usize = 32;

/// The critic's privileged view of the surroundings (the paper's variants, SPEC §3, §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PrivilegedView {
    /// PPL: polar point clouds, 720 ground + 720 space ranges (eq. 4–6).
    PolarPointCloud,
    /// "w/o PCT": the same rays as Cartesian points (x, y, z in the base frame), 2160 + 2160.
    CartesianPointCloud,
    /// The baseline: legged_gym's 17 × 11 = 187 terrain heights under the robot (ground only).
    ElevationMap,
    /// DIS: four 16 × 16 depth images (front, rear, left, right, 90° fields of view), split
    /// at the horizon into ground and space halves of 512 depths.
    DepthImages,
}

impl PrivilegedView {
    /// Every view, in the order of the enum.
    pub const ALL: [Self; 4] = [
        Self::PolarPointCloud,
        Self::CartesianPointCloud,
        Self::ElevationMap,
        Self::DepthImages,
    ];

    /// The view as a config spells it (`sim.privileged_view`).
    pub const fn name(self) -> &'static str {
        match self {
            Self::PolarPointCloud => "polar_point_cloud",
            Self::CartesianPointCloud => "cartesian_point_cloud",
            Self::ElevationMap => "elevation_map",
            Self::DepthImages => "depth_images",
        }
    }

    /// Values per environment and step in the view's two halves, (ground, space): what the
    /// worker writes, the chunk carries and the ground and space encoders take.
    pub const fn half_dims(self) -> (usize, usize) {
        use crate::layout::{CARTESIAN_HALF_DIM, DEPTH_HALF_DIM, ELEVATION_MAP_DIM, SCAN_HALF_DIM};
        match self {
            Self::PolarPointCloud => (SCAN_HALF_DIM, SCAN_HALF_DIM),
            Self::CartesianPointCloud => (CARTESIAN_HALF_DIM, CARTESIAN_HALF_DIM),
            Self::ElevationMap => (ELEVATION_MAP_DIM, 0),
            Self::DepthImages => (DEPTH_HALF_DIM, DEPTH_HALF_DIM),
        }
    }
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
    /// Robot description file (TOML, see `common/robots/go2.toml`); empty means the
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
    /// Range of the commanded speed along a crawl course, the same for every traversal (m/s).
    /// Under exp(−4‖v − v_cmd‖²) a robot standing still earns exp(−4 v_cmd²): 0.37–0.96 of
    /// the term for the lateral range |v_y| ≤ 0.5 and 0.38 on average for |v_x| ≤ 1, which
    /// with no collision or regularization penalty to pay makes standing the crawl runs'
    /// optimum sideways and backward. A range such as [0.5, 1.0] pays a standing robot
    /// 0.02–0.37 (0.14 on average) in every traversal. Absent (the default): |v_x| range
    /// forward and backward, |v_y| range sideways, at least `command_min_lin_vel_m_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub course_speed_m_s: Option<[f32; 2]>,
    /// On crawl courses the robot spawns turned from its traversal's heading by a uniform
    /// angle in ±this (rad), and the heading control (ω_z = 0.5 × yaw error) turns it back.
    /// With 0 the heading error is 0 from the start, so a robot standing still earns the
    /// whole yaw-rate tracking term. legged_gym samples the heading itself; here it must
    /// still point through the tunnel, so the offset is in the spawn pose. Pinned
    /// (evaluation) courses never turn the robot. Tried at π/2 against the crawl runs'
    /// standing optimum (issue #6) and not adopted: the error is turned away within seconds,
    /// after which standing earns the term again (BENCHMARKS.md). Default 0 (the paper).
    pub course_spawn_yaw_offset_rad: f32,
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
    /// Take the privileged scans (`privileged_view`) every step. `terrain = "crawl_mix"`
    /// always takes them; this switch adds them on flat ground. Default false.
    pub scans: bool,
    /// What the scans are: the critic's privileged view of the terrain (the paper's variants,
    /// SPEC §8). Default `polar_point_cloud` (PPL).
    pub privileged_view: PrivilegedView,
    /// Difficulty levels L spanning Table II's ranges (its easiest to its hardest). Default
    /// 10 (legged_gym).
    pub curriculum_levels: usize,
    /// Entry levels E below Table II's easiest, for a policy that cannot walk yet: level 0
    /// has no obstacle (a flat ramp, zero-height steps, ceilings a standing Go2 clears), the
    /// next levels close evenly on Table II's easiest, which is level E; Table II's levels
    /// are E..E + L. Legged_gym's level 0 is flat for the same reason. Default 0 (level 0 is
    /// Table II's easiest).
    pub curriculum_entry_levels: usize,
    /// New environments start at a uniform level in 0..=this (legged_gym's
    /// `max_init_terrain_level`), counted from level 0 including entry levels. Default 0.
    pub curriculum_initial_max_level: usize,
    /// Give every crawl environment one traversal for good (forward, backward, left or right
    /// side first, in the proportions of `traversal_shares`: a quarter each by default), so
    /// that its level is that traversal's own. With a traversal drawn per episode, the level
    /// is shared by the four and set by those that cross, and the others are drawn at heights
    /// they fail at (issue 16). Curriculum counts are then kept per `"<kind>/<traversal>"`. Default false (the
    /// paper's one level per robot, a traversal per episode).
    pub curriculum_per_traversal: bool,
    /// With `curriculum_per_traversal`: the shares of each kind's environments that keep
    /// each traversal, in the order forward, backward, left side first, right side first
    /// (weights, normalised by their sum). A traversal that lags the others (issue 16: right
    /// side first) can be given more of the batch. Default `[1, 1, 1, 1]`: a quarter each.
    pub traversal_shares: [f32; 4],
    /// Demote an environment whose episode ended by a fall (tilt, base too low, trunk
    /// contact) before it crossed, however far it got. Without it a robot that walks half
    /// of a 2–3 m course and falls in the tunnel keeps its level, since the demotion rule
    /// (legged_gym's, half the commanded distance, capped at the course) asks for half the
    /// course only. Default false (the distance rule alone).
    pub curriculum_demote_on_fall: bool,
    /// Sample the robot's parameters of Table III at every reset and push the robot.
    /// Default false (the flat preset).
    pub domain_randomization: bool,
    /// With domain randomization, a new random push starts this often (s). Default 8.
    pub push_interval_s: f32,
    /// A push lasts this long (s). Default 0.2.
    pub push_duration_s: f32,
    /// Largest horizontal push force (N); the vertical one is a third of it. Default 40.
    pub push_max_force_n: f32,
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
            course_speed_m_s: None,
            course_spawn_yaw_offset_rad: 0.0,
            terminate_on_trunk_contact: true,
            reset_joint_pos_noise_rad: 0.1,
            terminate_tilt_rad: 1.0,
            terminate_base_height_m: 0.08,
            threads: 1,
            scans: false,
            privileged_view: PrivilegedView::PolarPointCloud,
            curriculum_levels: 10,
            curriculum_entry_levels: 0,
            curriculum_initial_max_level: 0,
            curriculum_per_traversal: false,
            traversal_shares: [1.0; 4],
            curriculum_demote_on_fall: false,
            domain_randomization: false,
            push_interval_s: 8.0,
            push_duration_s: 0.2,
            push_max_force_n: 40.0,
        }
    }
}

impl SimConfig {
    /// Whether the environments take the privileged scans every step: always on the crawl
    /// mix, on flat ground when `scans` asks.
    pub fn takes_scans(&self) -> bool {
        self.scans || self.terrain == TerrainPreset::CrawlMix
    }

    /// Privileged-view values per environment and step that the run's chunks carry,
    /// (ground, space): the view's [`PrivilegedView::half_dims`] when the environments take
    /// scans, else none. Worker and learner both hold chunks to it.
    pub fn scan_dims(&self) -> (usize, usize) {
        if self.takes_scans() {
            self.privileged_view.half_dims()
        } else {
            (0, 0)
        }
    }

    /// Every curriculum level, entry levels and Table II's: E + L.
    pub fn total_curriculum_levels(&self) -> usize {
        self.curriculum_entry_levels + self.curriculum_levels
    }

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
        if let Some([slowest, fastest]) = self.course_speed_m_s {
            if !(slowest.is_finite() && fastest.is_finite() && 0.0 < slowest && slowest <= fastest)
            {
                return bad(
                    "course_speed_m_s",
                    "must be [slowest, fastest] with 0 < slowest <= fastest",
                );
            }
        }
        if !(0.0..=std::f32::consts::PI).contains(&self.course_spawn_yaw_offset_rad) {
            return bad("course_spawn_yaw_offset_rad", "must lie in [0, π]");
        }
        if self.reset_joint_pos_noise_rad.is_nan() || self.reset_joint_pos_noise_rad < 0.0 {
            return bad("reset_joint_pos_noise_rad", "must be non-negative");
        }
        if self.terminate_tilt_rad.is_nan() || self.terminate_tilt_rad <= 0.0 {
            return bad("terminate_tilt_rad", "must be positive");
        }
        if self.curriculum_levels == 0
            || self.total_curriculum_levels() > MAX_CURRICULUM_LEVELS
            || self.curriculum_initial_max_level >= self.total_curriculum_levels()
        {
            return bad(
                "curriculum_levels",
                "needs at least 1 level, at most 32 with curriculum_entry_levels, and \
                 curriculum_initial_max_level below their sum",
            );
        }
        let total_share: f32 = self.traversal_shares.iter().sum();
        if !(self
            .traversal_shares
            .iter()
            .all(|share| share.is_finite() && *share >= 0.0)
            && total_share.is_finite()
            && total_share > 0.0)
        {
            return bad(
                "traversal_shares",
                "must be four finite, non-negative weights with a positive sum",
            );
        }
        for (key, value) in [
            ("push_interval_s", self.push_interval_s),
            ("push_duration_s", self.push_duration_s),
            ("push_max_force_n", self.push_max_force_n),
        ] {
            if !value.is_finite() || value < 0.0 {
                return bad(key, "must be finite and non-negative");
            }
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
