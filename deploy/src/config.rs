//! The deploy section of the run config: gains, default pose, safety limits and the trusted
//! weights keys.

use common::layout::NUM_JOINTS;
use common::nn::PolicyContract;
use common::robot::JointContract;
use serde::{Deserialize, Serialize};

/// Deployment settings. Every default is stated on its field; joint arrays are in the
/// project's joint order (FR, FL, RR, RL × hip, thigh, calf).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeployConfig {
    /// Position gain of the policy's PD targets (N·m/rad). Default 20, the simulator's
    /// `sim.kp_n_m_per_rad` default (SPEC §7, as trained).
    pub kp_n_m_per_rad: f32,
    /// Velocity gain (N·m·s/rad). Default 0.5, the simulator's `sim.kd_n_m_s_per_rad`.
    pub kd_n_m_s_per_rad: f32,
    /// Default joint pose q₀ of eq. 2, target = q₀ + 0.25·a (rad). Default the robot
    /// description's (`common/robots/go2.toml`, which the simulator trains with: the legged_gym
    /// Go2 pose, hips ∓0.1 (right −0.1, left +0.1), thighs 0.8 front / 1.0 rear, calves −1.5).
    pub default_joint_pos_rad: [f32; NUM_JOINTS],
    /// Actions are clipped to ±this before they become targets and the next o_p's last
    /// action. Default [`common::proprioception::ACTION_CLIP`] (100, the rollout workers'
    /// clip).
    pub action_clip: f32,
    /// Joint position range [lower, upper] targets are clamped to (rad). Default the robot
    /// description's ranges (the Go2 MJCF's: hip ±1.0472, front thigh −1.5708…3.4907, rear
    /// thigh −0.5236…4.5379, calf −2.7227…−0.83776); a config may narrow them, never widen
    /// them.
    pub joint_pos_limits_rad: [[f32; 2]; NUM_JOINTS],
    /// Torque bound the PD estimate τ = kp(q* − q) − kd·q̇ must respect; targets are pulled
    /// in until it does (N·m). Default the robot description's motor limits (hip and thigh
    /// 23.7, calf 45.43); a config may lower them, never raise them.
    pub torque_limits_n_m: [f32; NUM_JOINTS],
    /// No fresh state for longer than this → damping (s). Default 0.05 (SPEC §7).
    pub watchdog_timeout_s: f64,
    /// Velocity gain of damping mode, with kp = 0 (N·m·s/rad). Default 1.0: enough to slow
    /// a fall, too little to fight a person handling the robot.
    pub damping_kd_n_m_s_per_rad: f32,
    /// Soft start from the measured pose to the default pose (s). Default 2.0.
    pub soft_start_duration_s: f64,
    /// kp at the start of the soft start, as a fraction of `kp_n_m_per_rad`; it ramps
    /// linearly to the full value. Default 0.2: soft enough that a wrong start pose does not
    /// snap the legs, stiff enough that a robot started standing does not fold first.
    pub soft_start_initial_kp_fraction: f32,
    /// A 50 Hz policy step runs on the first state within this of its 20 ms boundary (s).
    /// Default 0.0025: half the 200 Hz state period, so a jittery 200 Hz stream still gives
    /// every fourth state.
    pub policy_tick_tolerance_s: f64,
    /// Commands are clamped to ±this forward speed (m/s). Default 1.0 (the training range).
    pub max_lin_vel_x_m_s: f32,
    /// Lateral speed bound (m/s). Default 0.5 (the training range).
    pub max_lin_vel_y_m_s: f32,
    /// Yaw-rate bound (rad/s). Default 1.0 (the training range).
    pub max_ang_vel_z_rad_s: f32,
    /// Ed25519 public keys (64 hex digits each) whose signatures make weights acceptable.
    /// Default empty: every weights file is refused until a key is configured.
    pub trusted_weights_public_keys: Vec<String>,
    /// Verified policy versions kept for pinning and rollback. Default 4.
    pub retained_policy_versions: usize,
}

/// Largest accepted `watchdog_timeout_s` (s): beyond half a second without state the robot
/// would run 25 policy ticks blind before damping; the default is 0.05.
pub const MAX_WATCHDOG_TIMEOUT_S: f64 = 0.5;

/// Largest accepted `kp_n_m_per_rad` (N·m/rad): five times the trained 20, and above
/// Unitree's own stand-up examples (≤ 60); a larger gain is a typo, not a setting.
pub const MAX_KP_N_M_PER_RAD: f32 = 100.0;

/// Largest accepted `kd_n_m_s_per_rad` and `damping_kd_n_m_s_per_rad` (N·m·s/rad): twice
/// Unitree's examples' largest (5); more makes the PD loop itself shake the legs.
pub const MAX_KD_N_M_S_PER_RAD: f32 = 10.0;

impl Default for DeployConfig {
    /// Gains as trained (`common::config::SimConfig`'s defaults), pose and limits from the
    /// robot description the simulator reads (`common::robot`).
    fn default() -> Self {
        let go2 = JointContract::go2();
        let trained = common::config::SimConfig::default();
        Self {
            kp_n_m_per_rad: trained.kp_n_m_per_rad,
            kd_n_m_s_per_rad: trained.kd_n_m_s_per_rad,
            default_joint_pos_rad: go2.default_joint_pos_rad,
            action_clip: common::proprioception::ACTION_CLIP,
            joint_pos_limits_rad: go2.joint_ranges_rad,
            torque_limits_n_m: go2.torque_limits_n_m,
            watchdog_timeout_s: 0.05,
            damping_kd_n_m_s_per_rad: 1.0,
            soft_start_duration_s: 2.0,
            soft_start_initial_kp_fraction: 0.2,
            policy_tick_tolerance_s: 0.0025,
            max_lin_vel_x_m_s: 1.0,
            max_lin_vel_y_m_s: 0.5,
            max_ang_vel_z_rad_s: 1.0,
            trusted_weights_public_keys: Vec::new(),
            retained_policy_versions: 4,
        }
    }
}

impl DeployConfig {
    /// The settings this robot runs a policy under, to compare with the contract a policy
    /// file carries ([`PolicyContract`]): the controller's observation layout and action
    /// scale, and this config's clip, default pose and gains.
    pub fn policy_contract(&self) -> PolicyContract {
        PolicyContract::with_this_layout(
            self.action_clip,
            self.default_joint_pos_rad,
            self.kp_n_m_per_rad,
            self.kd_n_m_s_per_rad,
        )
    }
}

/// A deploy setting that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("deploy config: {field} {problem}")]
pub struct DeployConfigError {
    /// The offending key.
    pub field: String,
    /// What is wrong with it.
    pub problem: String,
}

fn problem(field: impl Into<String>, problem: impl Into<String>) -> DeployConfigError {
    DeployConfigError {
        field: field.into(),
        problem: problem.into(),
    }
}

impl DeployConfig {
    /// Checks every value before the robot is touched.
    ///
    /// # Errors
    /// The first offending field with what is wrong.
    pub fn validate(&self) -> Result<(), DeployConfigError> {
        // (key, value, upper bound): the upper bounds are what the Go2 can take, so that a
        // typo cannot reach the motors.
        for (field, value, max) in [
            (
                "kp_n_m_per_rad",
                self.kp_n_m_per_rad,
                Some(MAX_KP_N_M_PER_RAD),
            ),
            ("action_clip", self.action_clip, None),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(problem(
                    field,
                    format!("must be finite and positive, is {value}"),
                ));
            }
            if let Some(max) = max.filter(|&max| value > max) {
                return Err(problem(field, format!("must be at most {max}, is {value}")));
            }
        }
        for (field, value, max) in [
            (
                "kd_n_m_s_per_rad",
                self.kd_n_m_s_per_rad,
                Some(MAX_KD_N_M_S_PER_RAD),
            ),
            (
                "damping_kd_n_m_s_per_rad",
                self.damping_kd_n_m_s_per_rad,
                Some(MAX_KD_N_M_S_PER_RAD),
            ),
            ("max_lin_vel_x_m_s", self.max_lin_vel_x_m_s, None),
            ("max_lin_vel_y_m_s", self.max_lin_vel_y_m_s, None),
            ("max_ang_vel_z_rad_s", self.max_ang_vel_z_rad_s, None),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(problem(
                    field,
                    format!("must be finite and non-negative, is {value}"),
                ));
            }
            if let Some(max) = max.filter(|&max| value > max) {
                return Err(problem(field, format!("must be at most {max}, is {value}")));
            }
        }
        for (field, value, max) in [
            (
                "watchdog_timeout_s",
                self.watchdog_timeout_s,
                Some(MAX_WATCHDOG_TIMEOUT_S),
            ),
            ("soft_start_duration_s", self.soft_start_duration_s, None),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(problem(
                    field,
                    format!("must be finite and positive, is {value}"),
                ));
            }
            if let Some(max) = max.filter(|&max| value > max) {
                return Err(problem(field, format!("must be at most {max}, is {value}")));
            }
        }
        let fraction = self.soft_start_initial_kp_fraction;
        if !(0.0..=1.0).contains(&fraction) {
            return Err(problem(
                "soft_start_initial_kp_fraction",
                format!("must be in [0, 1], is {fraction}"),
            ));
        }
        let tolerance = self.policy_tick_tolerance_s;
        if !(tolerance.is_finite()
            && (0.0..f64::from(common::layout::POLICY_DT_S) / 2.0).contains(&tolerance))
        {
            return Err(problem(
                "policy_tick_tolerance_s",
                format!("must be in [0, 0.01), is {tolerance}"),
            ));
        }
        let go2 = JointContract::go2();
        for joint in 0..NUM_JOINTS {
            let name = common::layout::JOINT_NAMES[joint];
            let [lower, upper] = self.joint_pos_limits_rad[joint];
            if !(lower.is_finite() && upper.is_finite() && lower < upper) {
                return Err(problem(
                    format!("joint_pos_limits_rad[{joint}] ({name})"),
                    format!("must be finite with lower < upper, is [{lower}, {upper}]"),
                ));
            }
            let [hardware_lower, hardware_upper] = go2.joint_ranges_rad[joint];
            if lower < hardware_lower || upper > hardware_upper {
                return Err(problem(
                    format!("joint_pos_limits_rad[{joint}] ({name})"),
                    format!(
                        "[{lower}, {upper}] reaches outside the Go2's range \
                         [{hardware_lower}, {hardware_upper}]"
                    ),
                ));
            }
            let default = self.default_joint_pos_rad[joint];
            if !(lower..=upper).contains(&default) {
                return Err(problem(
                    format!("default_joint_pos_rad[{joint}] ({name})"),
                    format!("{default} is outside [{lower}, {upper}]"),
                ));
            }
            let torque = self.torque_limits_n_m[joint];
            let motor_limit = go2.torque_limits_n_m[joint];
            if !(torque.is_finite() && torque > 0.0 && torque <= motor_limit) {
                return Err(problem(
                    format!("torque_limits_n_m[{joint}] ({name})"),
                    format!("must be in (0, {motor_limit}] (the motor's limit), is {torque}"),
                ));
            }
        }
        if self.retained_policy_versions < 2 {
            return Err(problem(
                "retained_policy_versions",
                "must be at least 2 (active and previous)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_toml() {
        let config = DeployConfig::default();
        assert_eq!(config.validate(), Ok(()));
        let text = toml::to_string(&config).expect("serialise");
        assert_eq!(
            toml::from_str::<DeployConfig>(&text).expect("parse"),
            config
        );
        assert_eq!(toml::from_str::<DeployConfig>("").expect("empty"), config);
        assert!(
            toml::from_str::<DeployConfig>("kp = 3.0").is_err(),
            "unknown keys are refused"
        );
    }

    #[test]
    fn invalid_values_name_their_field() {
        let mut config = DeployConfig::default();
        config.joint_pos_limits_rad[2] = [-0.5, -1.0];
        assert!(config
            .validate()
            .expect_err("range")
            .field
            .contains("FR_calf"));
        let mut config = DeployConfig::default();
        config.default_joint_pos_rad[7] = 5.0;
        assert!(config
            .validate()
            .expect_err("default")
            .field
            .contains("RR_thigh"));
        let config = DeployConfig {
            watchdog_timeout_s: 0.0,
            ..DeployConfig::default()
        };
        assert_eq!(
            config.validate().expect_err("watchdog").field,
            "watchdog_timeout_s"
        );
        let config = DeployConfig {
            kp_n_m_per_rad: f32::NAN,
            ..DeployConfig::default()
        };
        assert_eq!(config.validate().expect_err("kp").field, "kp_n_m_per_rad");
    }

    #[test]
    fn values_beyond_what_the_go2_takes_are_refused() {
        let refused = |config: DeployConfig| config.validate().expect_err("out of range");
        let error = refused(DeployConfig {
            kp_n_m_per_rad: 200.0,
            ..DeployConfig::default()
        });
        assert_eq!(error.field, "kp_n_m_per_rad");
        assert!(error.problem.contains("at most 100"), "{error}");
        for (field, config) in [
            (
                "kd_n_m_s_per_rad",
                DeployConfig {
                    kd_n_m_s_per_rad: 50.0,
                    ..DeployConfig::default()
                },
            ),
            (
                "damping_kd_n_m_s_per_rad",
                DeployConfig {
                    damping_kd_n_m_s_per_rad: 11.0,
                    ..DeployConfig::default()
                },
            ),
            (
                "watchdog_timeout_s",
                DeployConfig {
                    watchdog_timeout_s: 5.0,
                    ..DeployConfig::default()
                },
            ),
        ] {
            assert_eq!(refused(config).field, field);
        }
        let mut config = DeployConfig::default();
        config.torque_limits_n_m[5] = 60.0;
        let error = refused(config);
        assert!(error.field.contains("FL_calf"), "{error}");
        assert!(error.problem.contains("45.43"), "{error}");
        // Narrower ranges and lower torques are fine; wider ranges are not.
        let mut config = DeployConfig::default();
        config.torque_limits_n_m[0] = 10.0;
        config.joint_pos_limits_rad[0] = [-0.5, 0.5];
        assert_eq!(config.validate(), Ok(()));
        config.joint_pos_limits_rad[0] = [-2.0, 0.5];
        let error = refused(config);
        assert!(error.field.contains("FR_hip"), "{error}");
        assert!(error.problem.contains("outside the Go2's range"), "{error}");
        // The bounds themselves are accepted.
        let config = DeployConfig {
            kp_n_m_per_rad: MAX_KP_N_M_PER_RAD,
            kd_n_m_s_per_rad: MAX_KD_N_M_S_PER_RAD,
            watchdog_timeout_s: MAX_WATCHDOG_TIMEOUT_S,
            ..DeployConfig::default()
        };
        assert_eq!(config.validate(), Ok(()));
    }

    /// The default joint ranges and torque limits are those of the Go2 MJCF.
    #[test]
    fn limits_equal_the_reference_mjcf() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/reference/go2_mjcf/go2.xml"
        );
        let Ok(xml) = std::fs::read_to_string(path) else {
            println!("skipped: reference folder absent");
            return;
        };
        // `<default class="NAME">` followed (before the next class) by `range="a b"` /
        // `ctrlrange="a b"`.
        let attribute = |class: &str, key: &str| -> Option<[f32; 2]> {
            let start = xml.find(&format!("class=\"{class}\""))?;
            let rest = &xml[start..];
            let end = rest[1..].find("class=").map_or(rest.len(), |e| e + 1);
            let section = &rest[..end];
            let at = section.find(&format!(" {key}=\""))? + key.len() + 3;
            let mut values = section[at..]
                .split('"')
                .next()?
                .split_whitespace()
                .map(|v| v.parse().ok());
            Some([values.next()??, values.next()??])
        };
        let config = DeployConfig::default();
        let classes = [
            "abduction",
            "front_hip",
            "knee",
            "abduction",
            "front_hip",
            "knee",
            "abduction",
            "back_hip",
            "knee",
            "abduction",
            "back_hip",
            "knee",
        ];
        for (joint, class) in classes.iter().enumerate() {
            assert_eq!(
                Some(config.joint_pos_limits_rad[joint]),
                attribute(class, "range"),
                "joint {joint} ({class})"
            );
        }
        let torque = |class: &str| attribute(class, "ctrlrange").map(|[_, upper]| upper);
        assert_eq!(Some(config.torque_limits_n_m[0]), torque("go2"));
        assert_eq!(Some(config.torque_limits_n_m[2]), torque("knee"));
    }
}
