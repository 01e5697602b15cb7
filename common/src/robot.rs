//! The robot's joint-level contract, read by the simulator and by deploy from one file
//! (`common/robots/go2.toml`, issue 20): the default pose q₀ of eq. 2, the joint ranges and
//! the motor limits. The simulator reads the whole file (links, inertias, colliders:
//! `actor_worker::sim::RobotDescription`, which validates every key); this is the part a
//! robot controller needs, so that a trained policy and the robot it runs on cannot disagree
//! on where its action offsets start or how far a joint may go.

use crate::layout::{NUM_JOINTS, NUM_LEGS};
use serde::Deserialize;

/// The Go2 description shipped with the project, embedded so that no process needs files.
pub const GO2_DESCRIPTION_TOML: &str = include_str!("../robots/go2.toml");

/// A robot description file that does not give the joint contract.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotFileError {
    /// Not TOML of the description's shape (missing key, wrong type).
    #[error("robot description {origin}: {message}")]
    Parse {
        /// Where the text came from.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// Not four legs of three joints.
    #[error("robot description {origin}: {legs} legs, expected {NUM_LEGS}")]
    LegCount {
        /// Where the text came from.
        origin: String,
        /// Legs found.
        legs: usize,
    },
}

/// Per joint, in the project's joint order (FR, FL, RR, RL × hip, thigh, calf).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointContract {
    /// Default position q₀, the origin of the policy's action offsets (eq. 2) (rad).
    pub default_joint_pos_rad: [f32; NUM_JOINTS],
    /// Position range [lower, upper] (rad).
    pub joint_ranges_rad: [[f32; 2]; NUM_JOINTS],
    /// Motor torque limit, symmetric (N·m).
    pub torque_limits_n_m: [f32; NUM_JOINTS],
    /// Motor velocity limit (rad/s).
    pub velocity_limits_rad_s: [f32; NUM_JOINTS],
}

/// The keys of one joint this contract reads (the file holds more).
#[derive(Deserialize)]
struct JointKeys {
    range_rad: [f32; 2],
    default_position_rad: f32,
    torque_limit_n_m: f32,
    velocity_limit_rad_s: f32,
}

#[derive(Deserialize)]
struct LegKeys {
    hip: JointKeys,
    thigh: JointKeys,
    calf: JointKeys,
}

#[derive(Deserialize)]
struct FileKeys {
    legs: Vec<LegKeys>,
}

impl JointContract {
    /// The shipped Go2's ([`GO2_DESCRIPTION_TOML`]).
    ///
    /// # Panics
    /// Never for the shipped file (a test parses it); the text is part of the binary.
    pub fn go2() -> Self {
        Self::from_description_toml(GO2_DESCRIPTION_TOML, "embedded go2.toml")
            .expect("the embedded go2.toml gives the joint contract (tested)")
    }

    /// The contract of a robot description's text; `origin` names it in errors.
    ///
    /// # Errors
    /// [`RobotFileError`] when the text lacks a joint key or has not four legs.
    pub fn from_description_toml(text: &str, origin: &str) -> Result<Self, RobotFileError> {
        let file: FileKeys = toml::from_str(text).map_err(|e| RobotFileError::Parse {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        if file.legs.len() != NUM_LEGS {
            return Err(RobotFileError::LegCount {
                origin: origin.to_owned(),
                legs: file.legs.len(),
            });
        }
        let joints: Vec<&JointKeys> = file
            .legs
            .iter()
            .flat_map(|leg| [&leg.hip, &leg.thigh, &leg.calf])
            .collect();
        let each = |f: &dyn Fn(&JointKeys) -> f32| -> [f32; NUM_JOINTS] {
            std::array::from_fn(|j| f(joints[j]))
        };
        Ok(Self {
            default_joint_pos_rad: each(&|j| j.default_position_rad),
            joint_ranges_rad: std::array::from_fn(|j| joints[j].range_rad),
            torque_limits_n_m: each(&|j| j.torque_limit_n_m),
            velocity_limits_rad_s: each(&|j| j.velocity_limit_rad_s),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_go2_contract_is_legged_gyms_pose_and_the_mjcf_limits() {
        let go2 = JointContract::go2();
        assert_eq!(
            go2.default_joint_pos_rad,
            [-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5]
        );
        assert_eq!(go2.torque_limits_n_m[..3], [23.7, 23.7, 45.43]);
        assert_eq!(go2.joint_ranges_rad[2], [-2.7227, -0.83776]);
        for joint in 0..NUM_JOINTS {
            let [lower, upper] = go2.joint_ranges_rad[joint];
            assert!(lower < go2.default_joint_pos_rad[joint]);
            assert!(go2.default_joint_pos_rad[joint] < upper);
        }
    }

    #[test]
    fn a_file_without_the_joint_keys_is_refused_with_its_name() {
        let text = GO2_DESCRIPTION_TOML.replacen("torque_limit_n_m", "torque_limit", 1);
        let error = JointContract::from_description_toml(&text, "my.toml").expect_err("refused");
        assert!(error.to_string().contains("my.toml"), "{error}");
        assert!(error.to_string().contains("torque_limit_n_m"), "{error}");
    }
}
